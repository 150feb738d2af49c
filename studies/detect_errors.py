#!/usr/bin/env python3
"""Where a detector's map50 goes: an error breakdown of `slamdoom detect eval --dump`.

Usage: python3 studies/detect_errors.py DUMP.jsonl DATA_DIR > errors.json

Standard library only. Reads the detections of every evaluated frame (the
dump) and the dataset's ground truth (DATA_DIR/index.jsonl), recomputes
map50 as the evaluator does (PASCAL VOC all-point AP at IoU 0.5, difficult
objects neither required nor penalised) and then with one kind of error
repaired at a time, in the spirit of TIDE (Bolya et al. 2020):

- fix_localisation: a detection overlapping an object of its class by IoU
  0.1-0.5 takes that object's box;
- fix_classification: a detection overlapping no object of its class by 0.5
  but one of another class takes that class;
- remove_background: detections overlapping no object (IoU < 0.1) go;
- fix_both: localisation, then classification.

The gain of each repair is what that error costs. It also sorts the
objects that have no detection of their class at IoU 0.5 (score >= 0.3) but
one at 0.1-0.5 by what that detection covers: `merge_same` (the union of the
object and another of its class, better than the object alone), `merge_other`
(the same with another class's object), `bigger` (contains the object),
`inside` (lies within it) or `shifted`; of the `merge_same` objects,
`merge_same_overlapping` counts those whose partner's box overlaps or touches
theirs.
"""

import itertools
import json
import sys

CLASSES = ["monster", "health", "hg_weapon", "hg_ammo", "other"]


def iou(a, b):
    ix = max(0.0, min(a["x1"], b["x1"]) - max(a["x0"], b["x0"]))
    iy = max(0.0, min(a["y1"], b["y1"]) - max(a["y0"], b["y0"]))
    inter = ix * iy
    union = (a["x1"] - a["x0"]) * (a["y1"] - a["y0"]) + (b["x1"] - b["x0"]) * (b["y1"] - b["y0"]) - inter
    return inter / union if union > 0 else 0.0


def union_box(a, b):
    return {k: (min if k in ("x0", "y0") else max)(a[k], b[k]) for k in ("x0", "y0", "x1", "y1")}


def average_precision(frames, cls):
    """All-point AP at IoU 0.5 for one class; frames: [(objects, detections)]."""
    records, positives = [], 0
    for fi, (objects, dets) in enumerate(frames):
        positives += sum(1 for o in objects if o["class"] == cls and not o["difficult"])
        records += [(d["score"], fi, d["bbox"]) for d in dets if d["class"] == cls]
    if positives == 0:
        return None
    records.sort(key=lambda r: -r[0])
    taken, hits = set(), []
    for _, fi, box in records:
        objs = [(j, o) for j, o in enumerate(frames[fi][0]) if o["class"] == cls]
        best, bj = max(((iou(box, o["bbox"]), j) for j, o in objs), default=(0.0, -1))
        if best >= 0.5:
            if frames[fi][0][bj]["difficult"]:
                continue
            hits.append(0 if (fi, bj) in taken else 1)
            taken.add((fi, bj))
        else:
            hits.append(0)
    cum = list(itertools.accumulate(hits))
    precision = [c / (i + 1) for i, c in enumerate(cum)]
    for i in range(len(precision) - 2, -1, -1):
        precision[i] = max(precision[i], precision[i + 1])
    ap, last = 0.0, 0.0
    for c, p in zip(cum, precision):
        r = c / positives
        if r > last:
            ap, last = ap + (r - last) * p, r
    return ap


def best_match(box, objects, pred):
    return max(((iou(box, o["bbox"]), o) for o in objects if pred(o)), default=(0.0, None), key=lambda t: t[0])


def fix_localisation(objects, dets):
    for d in dets:
        v, o = best_match(d["bbox"], objects, lambda o: o["class"] == d["class"])
        if 0.1 <= v < 0.5:
            d["bbox"] = dict(o["bbox"])
    return dets


def fix_classification(objects, dets):
    for d in dets:
        if best_match(d["bbox"], objects, lambda o: o["class"] == d["class"])[0] >= 0.5:
            continue
        v, o = best_match(d["bbox"], objects, lambda o: o["class"] != d["class"])
        if v >= 0.5:
            d["class"] = o["class"]
    return dets


def remove_background(objects, dets):
    return [d for d in dets if best_match(d["bbox"], objects, lambda o: True)[0] >= 0.1]


def gap(a, b):
    """Pixels between two boxes along the axis that separates them most (<= 0: they overlap or touch)."""
    return max(b["x0"] - a["x1"], a["x0"] - b["x1"], b["y0"] - a["y1"], a["y0"] - b["y1"])


def localisation_misses(pairs):
    kinds = dict.fromkeys(["merge_same", "merge_same_overlapping", "merge_other", "bigger", "inside", "shifted"], 0)
    for objects, dets in pairs:
        dets = [d for d in dets if d["score"] >= 0.3]
        for gi, g in enumerate(objects):
            if g["difficult"]:
                continue
            v, d = best_match(g["bbox"], dets, lambda d: d["class"] == g["class"])
            if not 0.1 <= v < 0.5:
                continue
            b, gb = d["bbox"], g["bbox"]
            merged = max(
                ((iou(b, union_box(gb, o["bbox"])), o["class"] == g["class"], o) for j, o in enumerate(objects) if j != gi),
                default=(0.0, False, None),
                key=lambda m: m[:2],
            )
            if merged[0] > max(v, 0.5):
                kinds["merge_same" if merged[1] else "merge_other"] += 1
                if merged[1] and gap(gb, merged[2]["bbox"]) <= 0:
                    kinds["merge_same_overlapping"] += 1
            elif b["x0"] <= gb["x0"] + 1 and b["y0"] <= gb["y0"] + 1 and b["x1"] >= gb["x1"] - 1 and b["y1"] >= gb["y1"] - 1:
                kinds["bigger"] += 1
            elif b["x0"] >= gb["x0"] - 1 and b["y0"] >= gb["y0"] - 1 and b["x1"] <= gb["x1"] + 1 and b["y1"] <= gb["y1"] + 1:
                kinds["inside"] += 1
            else:
                kinds["shifted"] += 1
    return kinds


def load(dump, data):
    """The dataset's boxes by frame (DATA_DIR/index.jsonl) and the dumped frames; exits if they do not match."""
    truth = {}
    with open(f"{data}/index.jsonl") as f:
        for line in f:
            r = json.loads(line)
            truth[r["frame"]] = r["boxes"]
    with open(dump) as f:
        frames = [json.loads(line) for line in f]
    missing = [fr["frame"] for fr in frames if fr["frame"] not in truth]
    if missing:
        sys.exit(f"{len(missing)} dumped frames are not in {data} (first: {missing[0]}): another dataset?")
    return truth, frames


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__.strip().splitlines()[2])
    dump, data = sys.argv[1], sys.argv[2]
    truth, frames = load(dump, data)

    def scored(repair=None):
        pairs = []
        for fr in frames:
            dets = [dict(d, bbox=dict(d["bbox"])) for d in fr["detections"]]
            objects = truth[fr["frame"]]
            pairs.append((objects, repair(objects, dets) if repair else dets))
        aps = {name: average_precision(pairs, c) for c, name in enumerate(CLASSES)}
        present = [a for a in aps.values() if a is not None]
        return {"map50": round(sum(present) / len(present), 4), "ap50": {k: v and round(v, 4) for k, v in aps.items()}}

    report = {
        "dump": dump,
        "frames": len(frames),
        "as_is": scored(),
        "fix_localisation": scored(fix_localisation),
        "fix_classification": scored(fix_classification),
        "remove_background": scored(remove_background),
        "fix_both": scored(lambda o, d: fix_classification(o, fix_localisation(o, d))),
        "localisation_misses_at_0.3": localisation_misses([(truth[fr["frame"]], fr["detections"]) for fr in frames]),
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
