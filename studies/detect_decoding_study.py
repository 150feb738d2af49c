#!/usr/bin/env python3
"""Offline studies of the detector's decoding on dumped candidates.

Usage: python3 studies/detect_decoding_study.py CANDS.jsonl DATA_DIR > study.json

CANDS.jsonl comes from `cargo run --release -p slamdoom-detect --example
dump_candidates -- MODEL DATA CANDS.jsonl [all]`: per frame, the candidates
`detect` rescores and suppresses (class, heatmap x quality score, box, the
second stage's IoU). Needs numpy (the project venv has it).

It first decodes them as `detect` does (score sigmoid(logit s + logit IoU +
2), Gaussian Soft-NMS at sigma 0.3, at most 100 boxes scoring >= 0.01: the
map50 `slamdoom detect eval` prints) and as it did before (s x IoU^0.5);
then it scores what-ifs:

- logit: other weights and offsets of the odds form, and the offset without
  the stage (weight 0);
- iou_guided: each kept box replaced by the candidate of its cluster (same
  class, IoU > tau with it) the stage gives the highest IoU, at the kept
  box's score (IoU-guided NMS, Jiang et al. 2018), before the usual decay;

- oracle_iou: the stage's IoU replaced by the candidate's true IoU with the
  best non-difficult object of its class (what a perfect second stage would
  give, at several powers);
- stage_iou: how well the stage predicts the true IoU (mean absolute error,
  Pearson correlation, AUC of telling IoU >= 0.5 from below), and, among
  the candidates scoring >= 0.05 that touch an object of their class, the
  AUC of the stage, of the first stage's score and of their product;
- candidate_recall: the share of non-difficult objects that some candidate
  of their class overlaps by IoU >= 0.5 (no decoding can find the rest);
"""

import json
import sys

import numpy as np

CLASSES = ["monster", "health", "hg_weapon", "hg_ammo", "other"]
TOP_K, MIN_SCORE = 100, 0.01


def iou_matrix(a, b):
    """IoU of every box in a [n, 4] with every box in b [m, 4]."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area = lambda z: (z[:, 2] - z[:, 0]) * (z[:, 3] - z[:, 1])
    union = area(a)[:, None] + area(b)[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def soft_nms(cls, score, boxes, sigma):
    """Indices kept and their decayed scores, best first, as `detect` does."""
    score = score.copy()
    alive = score >= MIN_SCORE
    kept, kept_scores = [], []
    ious = iou_matrix(boxes, boxes)
    while len(kept) < TOP_K and alive.any():
        m = int(np.argmax(np.where(alive, score, -1.0)))
        if score[m] < MIN_SCORE:
            break
        kept.append(m)
        kept_scores.append(score[m])
        alive[m] = False
        same = alive & (cls == cls[m])
        o = ious[m]
        score = np.where(same, score * np.exp(-o * o / sigma), score)
    return np.array(kept, dtype=int), np.array(kept_scores)


def average_precision(frames, dets, c):
    """VOC all-point AP@0.5 of class c; frames: [(gt boxes, gt classes, difficult)], dets: [(cls, scores, boxes)]."""
    positives = sum(int(((g[1] == c) & ~g[2]).sum()) for g in frames)
    if positives == 0:
        return None
    rec = []
    for fi, (dc, ds, db) in enumerate(dets):
        sel = dc == c
        for s, b in zip(ds[sel], db[sel]):
            rec.append((s, fi, b))
    rec.sort(key=lambda r: -r[0])
    taken = set()
    hits = np.zeros(len(rec))
    keep = np.ones(len(rec), dtype=bool)
    for i, (_, fi, b) in enumerate(rec):
        gb, gc, gd = frames[fi]
        idx = np.nonzero(gc == c)[0]
        if len(idx) == 0:
            continue
        o = iou_matrix(b[None, :], gb[idx])[0]
        j = int(np.argmax(o))
        if o[j] >= 0.5:
            k = int(idx[j])
            if gd[k]:
                keep[i] = False
                continue
            if (fi, k) not in taken:
                hits[i] = 1
                taken.add((fi, k))
    hits = hits[keep]
    cum = np.cumsum(hits)
    prec = cum / np.arange(1, len(hits) + 1)
    prec = np.maximum.accumulate(prec[::-1])[::-1]
    rec_ = cum / positives
    prev = np.concatenate([[0.0], rec_[:-1]])
    return float(((rec_ - prev) * prec).sum())


def mean_ap(frames, dets):
    per = {CLASSES[c]: average_precision(frames, dets, c) for c in range(len(CLASSES))}
    vals = [v for v in per.values() if v is not None]
    return round(sum(vals) / len(vals), 4), {k: (None if v is None else round(v, 4)) for k, v in per.items()}


def load(cands, data):
    truth = {}
    with open(f"{data}/index.jsonl") as f:
        for line in f:
            r = json.loads(line)
            truth[r["frame"]] = r["boxes"]
    frames, cand = [], []
    with open(cands) as f:
        for line in f:
            r = json.loads(line)
            g = truth[r["frame"]]
            gb = np.array([[b["bbox"][k] for k in ("x0", "y0", "x1", "y1")] for b in g]).reshape(-1, 4)
            gc = np.array([b["class"] for b in g], dtype=int)
            gd = np.array([bool(b["difficult"]) for b in g], dtype=bool)
            frames.append((gb, gc, gd))
            c = np.array(r["c"], dtype=np.float64).reshape(-1, 7)
            cand.append((c[:, 0].astype(int), c[:, 1], c[:, 2:6], c[:, 6]))
    return frames, cand


def auc(score, hit):
    """Probability that a random hit outranks a random miss (ties broken by order)."""
    order = np.argsort(score, kind="stable")
    ranks = np.empty(len(score))
    ranks[order] = np.arange(1, len(score) + 1)
    n1, n0 = int(hit.sum()), int((~hit).sum())
    return float((ranks[hit].sum() - n1 * (n1 + 1) / 2) / max(n1 * n0, 1))


def true_iou(frame, cls, boxes):
    """Each candidate's IoU with the best non-difficult object of its class."""
    gb, gc, gd = frame
    out = np.zeros(len(cls))
    if len(gb) == 0 or len(cls) == 0:
        return out
    o = iou_matrix(boxes, gb)
    same = (cls[:, None] == gc[None, :]) & ~gd[None, :]
    return np.where(same, o, 0.0).max(axis=1)


def logit(p):
    p = np.clip(p, 1e-6, 1 - 1e-6)
    return np.log(p / (1 - p))


def decode(cand, qs, power, sigma, odds=None, guided=None):
    """Soft-NMS of every frame; scores s x q^power, or with odds = (weight,
    offset) sigmoid(logit s + weight logit q + offset); guided = tau for
    IoU-guided representatives."""
    dets = []
    for (cls, s, b, _), q in zip(cand, qs):
        if odds is not None:
            sc = 1 / (1 + np.exp(-(logit(s) + odds[0] * logit(q) + odds[1])))
        else:
            sc = s * np.power(np.clip(q, 0, None), power) if power else s
        k, ks = soft_nms(cls, sc, b, sigma) if guided is None else guided_nms(cls, sc, q, b, sigma, guided)
        dets.append((cls[k], ks, b[k]))
    return dets


def guided_nms(cls, score, q, boxes, sigma, tau):
    """Soft-NMS whose kept box is the cluster member of best stage IoU."""
    score = score.copy()
    alive = score >= MIN_SCORE
    ious = iou_matrix(boxes, boxes)
    kept, kept_scores = [], []
    while len(kept) < TOP_K and alive.any():
        m = int(np.argmax(np.where(alive, score, -1.0)))
        if score[m] < MIN_SCORE:
            break
        cluster = alive & (cls == cls[m]) & (ious[m] > tau)
        cluster[m] = True
        idx = np.nonzero(cluster)[0]
        r = int(idx[np.argmax(q[idx])])
        kept.append(r)
        kept_scores.append(score[m])
        alive[r] = False
        same = alive & (cls == cls[r])
        o = ious[r]
        score = np.where(same, score * np.exp(-o * o / sigma), score)
    return np.array(kept, dtype=int), np.array(kept_scores)


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    frames, cand = load(sys.argv[1], sys.argv[2])
    out = {"candidates": sys.argv[1], "frames": len(frames)}
    pred = [c[3] for c in cand]
    out["as_detect"] = mean_ap(frames, decode(cand, pred, None, 0.3, odds=(1.0, 2.0)))
    print("as detect", out["as_detect"], file=sys.stderr)
    out["power_0.5"] = mean_ap(frames, decode(cand, pred, 0.5, 0.3))
    print("power 0.5", out["power_0.5"], file=sys.stderr)
    out["logit"] = {}
    for w, o, sg in ((0.75, 2.0, 0.3), (1.25, 2.0, 0.3), (0.0, 0.0, 0.5), (0.0, 2.0, 0.5)):
        key = f"weight {w} offset {o} sigma {sg}"
        out["logit"][key] = mean_ap(frames, decode(cand, pred, None, sg, odds=(w, o)))
        print("logit", key, out["logit"][key], file=sys.stderr)
    out["iou_guided"] = {}
    for tau in (0.4, 0.6):
        key = f"power 0.5 sigma 0.3 tau {tau}"
        out["iou_guided"][key] = mean_ap(frames, decode(cand, pred, 0.5, 0.3, guided=tau))
        print("iou guided", key, out["iou_guided"][key], file=sys.stderr)
    truth = [true_iou(f, c[0], c[2]) for f, c in zip(frames, cand)]
    found = total = 0
    for f, c, t in zip(frames, cand, truth):
        gb, gc, gd = f
        o = iou_matrix(c[2], gb) if len(c[0]) else np.zeros((0, len(gb)))
        for j in range(len(gb)):
            if gd[j]:
                continue
            total += 1
            found += int(((c[0] == gc[j]) & (o[:, j] >= 0.5)).any()) if len(c[0]) else 0
    out["candidate_recall"] = round(found / max(total, 1), 4)
    print("candidate recall", out["candidate_recall"], file=sys.stderr)
    q = np.concatenate([c[3] for c in cand])
    t = np.concatenate(truth)
    if (q >= 0).all() and len(q) > 1:
        # How well the stage predicts the IoU: error, correlation, and how
        # often it ranks a right box (IoU >= 0.5) above a wrong one (AUC).
        s = np.concatenate([c[1] for c in cand])
        near = (s >= 0.05) & (t > 0.1)
        out["stage_iou"] = {
            "candidates": int(len(q)),
            "mae": round(float(np.abs(q - t).mean()), 4),
            "pearson": round(float(np.corrcoef(q, t)[0, 1]), 4),
            "auc_iou50": round(auc(q, t >= 0.5), 4),
            # Candidates scoring >= 0.05 that touch an object of their
            # class (IoU > 0.1): who tells the right boxes from the wrong.
            "near_objects": int(near.sum()),
            "near_auc_stage": round(auc(q[near], t[near] >= 0.5), 4),
            "near_auc_first_stage": round(auc(s[near], t[near] >= 0.5), 4),
            "near_auc_product_0.5": round(auc(s[near] * np.sqrt(q[near]), t[near] >= 0.5), 4),
        }
        print("stage iou", out["stage_iou"], file=sys.stderr)
    out["oracle_iou"] = {}
    for power in (0.5, 1.0, 2.0, 4.0):
        for sigma in (0.3, 0.5):
            key = f"power {power} sigma {sigma}"
            out["oracle_iou"][key] = mean_ap(frames, decode(cand, truth, power, sigma))
            print("oracle iou", key, out["oracle_iou"][key], file=sys.stderr)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
