#!/usr/bin/env python3
"""Can a candidate's neighbours tell a right box from a wrong one? An
offline study of a relational rescoring of the detector's candidates.

Usage: python3 scripts/detect_relation_study.py FIT.jsonl FIT_DATA TEST.jsonl TEST_DATA > study.json

Both .jsonl files come from `cargo run --release -p slamdoom-detect
--example dump_candidates -- MODEL DATA OUT.jsonl [all]` (per frame, the
candidates `detect` rescores and suppresses: class, heatmap x quality score
s, box, the second stage's IoU q). Needs numpy and torch (the project venv
has both).

`detect` scores a candidate sigmoid(logit s + logit q + 2) and suppresses
with Soft-NMS; each candidate is judged alone. Here each candidate also gets
features of the other candidates of its frame, computed from their boxes
and scores only (so a detector could compute them after its second stage):

- the best IoU with a same-class candidate scoring higher, and that one's
  score margin;
- how many same-class candidates lie inside it (a box spanning two objects
  holds two smaller ones), the best score among them, and the best pair of
  them that do not overlap each other;
- the best score of a same-class candidate it lies inside;
- the summed score of its same-class cluster (IoU > 0.5) and the best score
  of another class's candidate on the same place;
- its size, its class, and the frame's number of confident candidates.

A small MLP (2 x 64) learns from those, on the FIT frames, the probability
that the candidate overlaps a non-difficult object of its class by IoU >=
0.5 (candidates on difficult objects ignored, as the AP ignores them); the
rescored candidates go through the same Soft-NMS (sigma 0.3) and AP as
`detect eval`. The offset added to the MLP's logit is chosen on the FIT
frames. The same MLP on the current score's two inputs alone (logit s,
logit q) is the control: what the relations add is the gap between the two.
"""

import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detect_decoding_study import (  # noqa: E402
    CLASSES,
    iou_matrix,
    load,
    logit,
    mean_ap,
    soft_nms,
    true_iou,
)

SIGMA = 0.3


def current_logit(s, q):
    """The logit of `detect`'s score: logit s + logit q + 2."""
    return logit(s) + logit(np.clip(q, 0, 1)) + 2.0


def features(cls, s, b, q):
    """Per-candidate features [n, F] of one frame's candidates."""
    n = len(cls)
    z = current_logit(s, q)
    p = 1 / (1 + np.exp(-z))
    w = np.clip(b[:, 2] - b[:, 0], 0.5, None)
    h = np.clip(b[:, 3] - b[:, 1], 0.5, None)
    area = w * h
    if n == 0:
        return np.zeros((0, 21))
    o = iou_matrix(b, b)
    x0 = np.maximum(b[:, None, 0], b[None, :, 0])
    y0 = np.maximum(b[:, None, 1], b[None, :, 1])
    x1 = np.minimum(b[:, None, 2], b[None, :, 2])
    y1 = np.minimum(b[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    same = (cls[:, None] == cls[None, :]) & ~np.eye(n, dtype=bool)
    other = cls[:, None] != cls[None, :]
    higher = z[None, :] > z[:, None]
    # j inside i: most of j within i, j clearly smaller.
    inside = same & (inter >= 0.7 * area[None, :]) & (area[None, :] < 0.6 * area[:, None])
    pj = np.broadcast_to(p[None, :], (n, n))
    sh = same & higher
    best_higher_iou = np.where(sh, o, 0).max(axis=1)
    close_higher = sh & (o > 0.5)
    margin = np.where(close_higher, z[None, :] - z[:, None], 0).max(axis=1)
    n_inside = np.where(inside, pj, 0).sum(axis=1)
    best_inside = np.where(inside, pj, 0).max(axis=1)
    pair = np.zeros(n)
    for i in np.nonzero(inside.any(axis=1))[0]:
        idx = np.nonzero(inside[i])[0]
        if len(idx) < 2:
            continue
        sub = o[np.ix_(idx, idx)] < 0.2
        pp = np.minimum(p[idx][:, None], p[idx][None, :])
        pair[i] = np.where(sub, pp, 0).max()
    container = np.where(inside.T, pj, 0).max(axis=1)
    cluster = np.where(same & (o > 0.5), pj, 0).sum(axis=1)
    rival = np.where(other & (o > 0.5), pj, 0).max(axis=1)
    rival_higher = (other & (o > 0.5) & higher).any(axis=1).astype(float)
    dense = np.full(n, float((p > 0.3).sum()))
    onehot = np.eye(len(CLASSES))[cls]
    cols = [
        logit(s),
        logit(np.clip(q, 0, 1)),
        z,
        np.log(w),
        np.log(h),
        best_higher_iou,
        np.clip(margin, -10, 10),
        np.log1p(n_inside),
        best_inside,
        pair,
        container,
        np.log1p(cluster),
        rival,
        rival_higher,
        np.log1p(dense),
    ]
    return np.concatenate([np.stack(cols, axis=1), onehot, np.ones((n, 1))], axis=1)


def targets(frame, cls, b):
    """Hit (IoU >= 0.5 with a non-difficult object of its class) and weight
    (0 where the best same-class overlap, >= 0.3, is a difficult object)."""
    gb, gc, gd = frame
    easy = true_iou(frame, cls, b)
    hard = np.zeros(len(cls))
    if len(gb) and len(cls):
        o = iou_matrix(b, gb)
        hard = np.where((cls[:, None] == gc[None, :]) & gd[None, :], o, 0.0).max(axis=1)
    weight = ~((hard >= 0.3) & (hard > easy))
    return (easy >= 0.5).astype(np.float32), weight.astype(np.float32)


def table(frames, cand):
    xs, ys, ws = [], [], []
    for fr, (cls, s, b, q) in zip(frames, cand):
        xs.append(features(cls, s, b, q))
        y, w = targets(fr, cls, b)
        ys.append(y)
        ws.append(w)
    return xs, ys, ws


def fit(x, y, w, cols, seed=1, epochs=8):
    """An MLP on columns `cols` of x; returns a function of a feature table."""
    torch.manual_seed(seed)
    xt = torch.tensor(x[:, cols], dtype=torch.float32)
    mu, sd = xt.mean(0), xt.std(0).clamp_min(1e-3)
    net = torch.nn.Sequential(
        torch.nn.Linear(len(cols), 64), torch.nn.ReLU(), torch.nn.Linear(64, 64), torch.nn.ReLU(), torch.nn.Linear(64, 1)
    )
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    yt, wt = torch.tensor(y), torch.tensor(w)
    n = len(xt)
    steps = epochs * (n // 4096 + 1)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    for _ in range(epochs):
        perm = torch.randperm(n)
        for k in range(0, n, 4096):
            i = perm[k : k + 4096]
            out = net((xt[i] - mu) / sd).squeeze(1)
            loss = (torch.nn.functional.binary_cross_entropy_with_logits(out, yt[i], reduction="none") * wt[i]).sum()
            loss = loss / wt[i].sum().clamp_min(1)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()

    def apply(xf):
        with torch.no_grad():
            return net((torch.tensor(xf[:, cols], dtype=torch.float32) - mu) / sd).squeeze(1).numpy().astype(np.float64)

    return apply


def decode(cand, zs):
    dets = []
    for (cls, _, b, _), z in zip(cand, zs):
        sc = 1 / (1 + np.exp(-z))
        k, ks = soft_nms(cls, sc, b, SIGMA)
        dets.append((cls[k], ks, b[k]))
    return dets


def main():
    fit_c, fit_d, test_c, test_d = sys.argv[1:5]
    sets = {}
    for name, c, d in (("fit", fit_c, fit_d), ("test", test_c, test_d)):
        frames, cand = load(c, d)
        xs, ys, ws = table(frames, cand)
        sets[name] = (frames, cand, xs, ys, ws)
        print(f"{name}: {len(frames)} frames, {sum(len(x) for x in xs)} candidates", file=sys.stderr)
    frames, cand, xs, ys, ws = sets["fit"]
    x, y, w = np.concatenate(xs), np.concatenate(ys), np.concatenate(ws)
    nfeat = x.shape[1]
    report = {"sigma": SIGMA, "fit_frames": len(frames), "test_frames": len(sets["test"][0])}
    for name in ("fit", "test"):
        fr, ca, _, _, _ = sets[name]
        report[f"current_{name}"] = mean_ap(fr, decode(ca, [current_logit(c[1], c[3]) for c in ca]))
        print(f"current {name}: {report[f'current_{name}'][0]}", file=sys.stderr)
    variants = {"control_s_q": [0, 1], "relations": list(range(nfeat))}
    for vname, cols in variants.items():
        model = fit(x, y, w, cols)
        row = {}
        best = None
        for off in (-1.0, 0.0, 1.0, 2.0):
            fr, ca, xf, _, _ = sets["fit"]
            m = mean_ap(fr, decode(ca, [model(t) + off for t in xf]))[0]
            row[f"fit_offset_{off:g}"] = m
            if best is None or m > best[1]:
                best = (off, m)
        fr, ca, xf, _, _ = sets["test"]
        row["offset_chosen_on_fit"] = best[0]
        row["test"] = mean_ap(fr, decode(ca, [model(t) + best[0] for t in xf]))
        report[vname] = row
        print(f"{vname}: {row}", file=sys.stderr)
    json.dump(report, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
