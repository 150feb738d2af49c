#!/usr/bin/env python3
"""Does detecting at several input sizes and merging help? An offline study
on dumped candidates.

Usage: python3 studies/detect_multiscale_study.py DATA_DIR CANDS_1.jsonl CANDS_2.jsonl [...] > study.json

Each CANDS file comes from `cargo run --release -p slamdoom-detect --example
dump_candidates -- MODEL DATA CANDS.jsonl [all] input=WxH`: the same frames
of DATA_DIR detected at one input size (the candidates `detect` rescores
and suppresses, with the second stage's IoU). Needs numpy (the project venv
has it) and `detect_decoding_study.py` next to this file, whose decoding and
AP it uses.

Every candidate is scored as `detect` scores it by default (sigmoid(logit
s + logit IoU + 2), s alone without a stage). Then per frame:

- single: each size alone, Gaussian Soft-NMS at sigma 0.3 (what
  `detect_decoding_study.py` calls as_detect);
- concat: the candidates of every size pooled, then Soft-NMS (sigma 0.3,
  0.5);
- wbf: each size's Soft-NMS output fused across sizes by weighted box
  fusion (Solovyev et al. 2019): boxes of a class, best first, join the
  first cluster whose fused box they overlap by IoU > thr; a cluster's box
  is the score-weighted mean of its boxes, its score their mean score
  times min(boxes, sizes) / sizes, so a box only one size found is
  demoted.
"""

import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from detect_decoding_study import MIN_SCORE, TOP_K, iou_matrix, logit, mean_ap, soft_nms, load  # noqa: E402


def scored(c):
    """`detect`'s default score of each candidate of one frame."""
    cls, s, b, q = c
    if len(q) and (q >= 0).all():
        return 1 / (1 + np.exp(-(logit(s) + logit(q) + 2.0)))
    return s


def suppressed(cls, sc, b, sigma):
    k, ks = soft_nms(cls, sc, b, sigma)
    return cls[k], ks, b[k]


def wbf(parts, sizes, thr):
    """Weighted box fusion of one frame's per-size detections."""
    cls = np.concatenate([p[0] for p in parts])
    sc = np.concatenate([p[1] for p in parts])
    bx = np.concatenate([p[2] for p in parts]).reshape(-1, 4)
    out_c, out_s, out_b = [], [], []
    for c in np.unique(cls):
        idx = np.nonzero(cls == c)[0]
        idx = idx[np.argsort(-sc[idx], kind="stable")]
        fused, members = [], []
        for i in idx:
            j = -1
            if fused:
                o = iou_matrix(bx[i][None, :], np.array(fused))[0]
                best = int(np.argmax(o))
                if o[best] > thr:
                    j = best
            if j < 0:
                fused.append(bx[i].copy())
                members.append([i])
            else:
                members[j].append(i)
                m = np.array(members[j])
                w = sc[m]
                fused[j] = (bx[m] * w[:, None]).sum(0) / w.sum()
        for f, m in zip(fused, members):
            out_c.append(c)
            out_s.append(sc[m].mean() * min(len(m), sizes) / sizes)
            out_b.append(f)
    if not out_c:
        return np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, 4))
    out_c, out_s, out_b = np.array(out_c), np.array(out_s), np.array(out_b)
    order = np.argsort(-out_s, kind="stable")[:TOP_K]
    order = order[out_s[order] >= MIN_SCORE]
    return out_c[order], out_s[order], out_b[order]


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    data, dumps = sys.argv[1], sys.argv[2:]
    loaded = [load(d, data) for d in dumps]
    frames = loaded[0][0]
    n = len(frames)
    for fr, _ in loaded[1:]:
        if len(fr) != n:
            sys.exit("the dumps hold different frames")
    cands = [c for _, c in loaded]
    scores = [[scored(c) for c in cs] for cs in cands]
    out = {"data": data, "dumps": dumps, "frames": n}
    per_size = []
    for d, cs, ss in zip(dumps, cands, scores):
        dets = [suppressed(c[0], s, c[2], 0.3) for c, s in zip(cs, ss)]
        per_size.append(dets)
        out.setdefault("single", {})[d] = mean_ap(frames, dets)
        print("single", d, out["single"][d], file=sys.stderr)
    for sigma in (0.3, 0.5):
        dets = []
        for f in range(n):
            cls = np.concatenate([cs[f][0] for cs in cands])
            b = np.concatenate([cs[f][2] for cs in cands]).reshape(-1, 4)
            s = np.concatenate([ss[f] for ss in scores])
            dets.append(suppressed(cls, s, b, sigma))
        out.setdefault("concat", {})[f"sigma {sigma}"] = mean_ap(frames, dets)
        print("concat", sigma, out["concat"][f"sigma {sigma}"], file=sys.stderr)
    for thr in (0.55, 0.7):
        dets = [wbf([p[f] for p in per_size], len(dumps), thr) for f in range(n)]
        out.setdefault("wbf", {})[f"iou {thr}"] = mean_ap(frames, dets)
        print("wbf", thr, out["wbf"][f"iou {thr}"], file=sys.stderr)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
