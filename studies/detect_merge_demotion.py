#!/usr/bin/env python3
"""Would demoting merged boxes help? A decoding experiment on `slamdoom detect eval --dump`.

Usage: python3 studies/detect_merge_demotion.py DUMP.jsonl DATA_DIR [TU,R,F,PMAX ...] > out.txt

Standard library only (it reuses studies/detect_errors.py's AP). Most boxes
the detector misplaces span two objects of one class (`merge_same` in
detect_errors.py). This rescores a dump: a detection whose box is nearly the
union of two other detections of its class (IoU >= TU with their union box),
each scoring at least R times its score and no larger than PMAX times its
area, and which overlap each other by IoU < 0.5, has its score multiplied by
F. It prints map50 and the per-class AP as dumped, then for each setting
(a small grid by default). Tune it on a dataset of episodes the detector
never saw (e.g. `slamdoom detect dataset --seed 1001 --episodes 20
--val-every 0 --out /tmp/dettune`, evaluated with `--all --dump`).
"""

import itertools
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from detect_errors import CLASSES, average_precision, iou, load, union_box  # noqa: E402


def area(b):
    return max(0.0, b["x1"] - b["x0"]) * max(0.0, b["y1"] - b["y0"])


def demote(dets, tu, r, f, pmax):
    out = []
    for c in {d["class"] for d in dets}:
        ds = [d for d in dets if d["class"] == c]
        for i, d in enumerate(ds):
            s = d["score"]
            parts = [o for j, o in enumerate(ds) if j != i and o["score"] >= r * s and area(o["bbox"]) <= pmax * area(d["bbox"])]
            merged = any(
                iou(a["bbox"], b["bbox"]) < 0.5 and iou(d["bbox"], union_box(a["bbox"], b["bbox"])) >= tu
                for a, b in itertools.combinations(parts, 2)
            )
            out.append(dict(d, score=s * f) if merged else d)
    return out


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__.strip().splitlines()[2])
    truth, frames = load(sys.argv[1], sys.argv[2])

    def score(fn):
        pairs = [(truth[fr["frame"]], fn(fr["detections"])) for fr in frames]
        aps = [average_precision(pairs, c) for c in range(len(CLASSES))]
        present = [a for a in aps if a is not None]
        return round(sum(present) / len(present), 4), [a and round(a, 4) for a in aps]

    print("classes", CLASSES)
    print("as dumped", score(lambda d: d), flush=True)
    grid = [(tu, r, f, 0.8) for tu in (0.6, 0.75) for r in (0.2, 0.5) for f in (0.2, 0.5)]
    if len(sys.argv) > 3:
        grid = [tuple(map(float, g.split(","))) for g in sys.argv[3:]]
    for tu, r, f, pmax in grid:
        print(f"tu {tu} r {r} f {f} pmax {pmax}", score(lambda d: demote(d, tu, r, f, pmax)), flush=True)


if __name__ == "__main__":
    main()
