//! Are the boxes the network regresses at objects' centre cells right?
//!
//! `cargo run --release -p slamdoom-detect --example centre_boxes -- MODEL_DIR DATA_DIR [EVERY]`
//! reads every EVERY-th held-out frame (default 1), runs the detector's
//! dense outputs (flip test merged, quality rescored) and, for every
//! non-difficult object, reads the box at the cell its centre falls in (the
//! cell the size head is trained at). It prints, as JSON, how often that
//! box overlaps its object by IoU >= 0.5, split by whether the object's box
//! intersects another object of its class (clutter), and, for the objects
//! the decoded detections miss at IoU 0.5, whether the centre cell's box
//! would have been right (a decoding loss) or not (a regression loss).
//! Then the false positives at score >= 0.3 (VOC matching at IoU 0.5 in
//! score order): duplicates of a found object, or boxes placed wrong, by
//! their best IoU with an object of their class, by the distance from their
//! centre to the nearest centre of such an object (in output cells), and
//! how many are merges (the union of two objects of their class fits them
//! at IoU >= 0.5, better than either object).

use std::path::PathBuf;

use slamdoom_detect::eval::{EVAL_MIN_SCORE, EVAL_TOP_K};
use slamdoom_detect::{BBox, Dataset, Detector, Split, Suppression};
use tch::Device;

#[derive(Default, serde::Serialize)]
struct Tally {
    objects: usize,
    centre_iou50: usize,
    best_of_3x3_iou50: usize,
    detected50: usize,
    missed: usize,
    missed_centre_iou50: usize,
    missed_centre_score_sum: f64,
    detected_centre_score_sum: f64,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let model = PathBuf::from(args.first().ok_or("MODEL_DIR DATA_DIR [EVERY]")?);
    let data = PathBuf::from(args.get(1).ok_or("MODEL_DIR DATA_DIR [EVERY]")?);
    let every: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1);
    tch::set_num_threads(2);
    let mut det = Detector::load(&model, Device::Cpu)?;
    let ds = Dataset::open(&data)?;
    let cell = det.cell();
    let how: Suppression = det.nms();
    let (mut clutter, mut alone) = (Tally::default(), Tally::default());
    // False positives at score >= 0.3, by the distance (cells) from the
    // detection's centre to the nearest centre of an object of its class:
    // < 0.5, 0.5-1, 1-2, >= 2 or no such object; and how many are merges.
    let mut fp_by_dist = [0usize; 4];
    let mut fp_merge = 0usize;
    let mut fp_merge_by_dist = [0usize; 4];
    let mut fp_duplicates = 0usize;
    let mut fp_iou_bins = [0usize; 5];
    for r in ds.split(Some(Split::Val)).into_iter().step_by(every.max(1)) {
        let rgb = ds.load_rgb(r)?;
        let depth = if det.meta.depth { Some(ds.load_depth(r)?) } else { None };
        let out = det.outputs(&rgb, depth.as_deref(), ds.meta.width, ds.meta.height)?;
        let dets = slamdoom_detect::target::decode(&out, 0, EVAL_TOP_K, EVAL_MIN_SCORE, cell, how);
        let heat = Vec::<f32>::try_from(&out.heatmap.get(0).sigmoid().flatten(0, -1))?;
        let size = Vec::<f32>::try_from(&out.size.get(0).flatten(0, -1))?;
        let off = Vec::<f32>::try_from(&out.offset.get(0).flatten(0, -1))?;
        let s = out.heatmap.size();
        let (h, w) = (s[2] as usize, s[3] as usize);
        let plane = h * w;
        // The box regressed at a cell, as `decode` reads it.
        let box_at = |x: usize, y: usize| {
            let at = y * w + x;
            let centre = (x as f32 + off[at], y as f32 + off[plane + at]);
            BBox::around(centre, (size[at].max(0.0), size[plane + at].max(0.0)), cell)
        };
        let mut taken = vec![false; r.boxes.len()];
        for d in dets.iter().filter(|d| d.score >= 0.3) {
            let best = r
                .boxes
                .iter()
                .enumerate()
                .filter(|(_, g)| g.class == d.class)
                .map(|(k, g)| (g.bbox.iou(&d.bbox), k))
                .fold((0.0f32, usize::MAX), |a, b| if b.0 > a.0 { b } else { a });
            if best.0 >= 0.5 {
                if r.boxes[best.1].difficult || !taken[best.1] {
                    taken[best.1] = true;
                    continue;
                }
                fp_duplicates += 1;
            } else {
                fp_iou_bins[((best.0 * 10.0) as usize).min(4)] += 1;
            }
            let (dx, dy) = d.bbox.centre();
            let near = r
                .boxes
                .iter()
                .filter(|g| g.class == d.class)
                .map(|g| {
                    let (gx, gy) = g.bbox.centre();
                    (gx - dx).hypot(gy - dy) / cell
                })
                .fold(f32::INFINITY, f32::min);
            let bin = if near < 0.5 {
                0
            } else if near < 1.0 {
                1
            } else if near < 2.0 {
                2
            } else {
                3
            };
            fp_by_dist[bin] += 1;
            let same: Vec<&BBox> = r.boxes.iter().filter(|g| g.class == d.class).map(|g| &g.bbox).collect();
            let merge = same.iter().enumerate().any(|(a, ga)| {
                same.iter().skip(a + 1).any(|gb| {
                    let u =
                        BBox { x0: ga.x0.min(gb.x0), y0: ga.y0.min(gb.y0), x1: ga.x1.max(gb.x1), y1: ga.y1.max(gb.y1) };
                    let iu = u.iou(&d.bbox);
                    iu >= 0.5 && iu > ga.iou(&d.bbox) && iu > gb.iou(&d.bbox)
                })
            });
            if merge {
                fp_merge += 1;
                fp_merge_by_dist[bin] += 1;
            }
        }
        for (j, g) in r.boxes.iter().enumerate().filter(|(_, g)| !g.difficult) {
            let crowded = r
                .boxes
                .iter()
                .enumerate()
                .any(|(k, o)| k != j && o.class == g.class && !o.difficult && o.bbox.iou(&g.bbox) > 0.0);
            let t = if crowded { &mut clutter } else { &mut alone };
            let (gx, gy) = g.bbox.centre();
            let cx = (gx / cell).floor().clamp(0.0, w as f32 - 1.0) as usize;
            let cy = (gy / cell).floor().clamp(0.0, h as f32 - 1.0) as usize;
            let centre = box_at(cx, cy).iou(&g.bbox);
            let mut best = 0.0f32;
            for y in cy.saturating_sub(1)..(cy + 2).min(h) {
                for x in cx.saturating_sub(1)..(cx + 2).min(w) {
                    best = best.max(box_at(x, y).iou(&g.bbox));
                }
            }
            let score = heat[g.class * plane + cy * w + cx] as f64;
            let found = dets.iter().any(|d| d.class == g.class && d.score >= 0.3 && d.bbox.iou(&g.bbox) >= 0.5);
            t.objects += 1;
            t.centre_iou50 += usize::from(centre >= 0.5);
            t.best_of_3x3_iou50 += usize::from(best >= 0.5);
            if found {
                t.detected50 += 1;
                t.detected_centre_score_sum += score;
            } else {
                t.missed += 1;
                t.missed_centre_iou50 += usize::from(centre >= 0.5);
                t.missed_centre_score_sum += score;
            }
        }
    }
    let report = serde_json::json!({
        "model": model.display().to_string(),
        "data": data.display().to_string(),
        "every": every,
        "note": "per non-difficult val object: the box regressed at its centre cell; detected50 = a decoded detection of its class with score >= 0.3 and IoU >= 0.5; score sums are of the rescored centre-cell score. fp_*: detections at score >= 0.3 matching no object of their class at IoU 0.5 in score order",
        "clutter": clutter,
        "fp_at_03_by_centre_distance_cells": {"lt_0.5": fp_by_dist[0], "0.5_1": fp_by_dist[1], "1_2": fp_by_dist[2], "ge_2_or_none": fp_by_dist[3]},
        "fp_merges": fp_merge,
        "fp_duplicates": fp_duplicates,
        "fp_not_duplicate_by_best_iou": {"0_0.1": fp_iou_bins[0], "0.1_0.2": fp_iou_bins[1], "0.2_0.3": fp_iou_bins[2], "0.3_0.4": fp_iou_bins[3], "0.4_0.5": fp_iou_bins[4]},
        "fp_merges_by_centre_distance_cells": {"lt_0.5": fp_merge_by_dist[0], "0.5_1": fp_merge_by_dist[1], "1_2": fp_merge_by_dist[2], "ge_2_or_none": fp_merge_by_dist[3]},
        "alone": alone,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
