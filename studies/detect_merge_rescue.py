#!/usr/bin/env python3
"""Of the objects a detector loses to a merged box, how many it also found with a correct box, ranked lower.

Usage: python3 studies/detect_merge_rescue.py DUMP.jsonl DATA_DIR > rescue.json

Standard library only; the dump is `slamdoom detect eval --dump`'s. An
object counts as lost to a merge as in `detect_errors.py`'s `merge_same`:
no detection of its class at IoU >= 0.5 among those scoring >= 0.3, and the
best of those at IoU 0.1-0.5 fits the union of the object and another of its
class better than the object. For each such object it reports whether any
detection of its class (at any score kept in the dump) overlaps it by IoU >=
0.5, and the score of the best-scoring one. If most do, what loses them is
the ranking, not the box regression.
"""

import json
import sys

from detect_errors import best_match, iou, load, union_box


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__.strip().splitlines()[2])
    truth, frames = load(sys.argv[1], sys.argv[2])
    lost, rescued, scores = 0, 0, []
    for fr in frames:
        objects, dets = truth[fr["frame"]], fr["detections"]
        high = [d for d in dets if d["score"] >= 0.3]
        for gi, g in enumerate(objects):
            if g["difficult"]:
                continue
            v, d = best_match(g["bbox"], high, lambda d: d["class"] == g["class"])
            if not 0.1 <= v < 0.5:
                continue
            partners = [o for j, o in enumerate(objects) if j != gi and o["class"] == g["class"]]
            merged = max((iou(d["bbox"], union_box(g["bbox"], o["bbox"])) for o in partners), default=0.0)
            if merged <= max(v, 0.5):
                continue
            lost += 1
            good = [x["score"] for x in dets if x["class"] == g["class"] and iou(g["bbox"], x["bbox"]) >= 0.5]
            if good:
                rescued += 1
                scores.append(max(good))
    scores.sort()
    median = scores[len(scores) // 2] if scores else None
    print(json.dumps({"dump": sys.argv[1], "frames": len(frames), "lost_to_a_merge_at_0.3": lost,
                      "with_a_correct_box_ranked_lower": rescued, "median_score_of_that_box": median and round(median, 3)},
                     indent=1))


if __name__ == "__main__":
    main()
