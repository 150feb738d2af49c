//! Average precision as PASCAL VOC (2010 on) computes it: detections of a
//! class over all images sorted by score, greedily matched to the unmatched
//! ground truth of highest IoU, and the area under the all-point
//! interpolated precision-recall curve. Difficult ground truth is neither
//! required nor, when detected, counted against the detector.

use serde::Serialize;

use crate::boxes::{BBox, GtBox};

/// One detection in one image.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Detection {
    /// Class index.
    pub class: usize,
    /// Confidence.
    pub score: f32,
    /// Box in the ground truth's coordinates.
    pub bbox: BBox,
}

/// AP of one class.
#[derive(Clone, Debug, Serialize)]
pub struct ClassAp {
    /// Average precision; `None` when the class has no (non-difficult)
    /// ground truth at all.
    pub ap: Option<f64>,
    /// Non-difficult ground-truth objects.
    pub positives: usize,
    /// Detections considered.
    pub detections: usize,
}

/// AP@`iou` of class `class` over images given as (ground truth,
/// detections) pairs.
pub fn class_ap(images: &[(&[GtBox], &[Detection])], class: usize, iou: f32) -> ClassAp {
    let positives: usize =
        images.iter().map(|(g, _)| g.iter().filter(|b| b.class == class && !b.difficult).count()).sum();
    // (score, image, detection index)
    let mut dets: Vec<(f32, usize, BBox)> = Vec::new();
    for (i, (_, d)) in images.iter().enumerate() {
        dets.extend(d.iter().filter(|d| d.class == class).map(|d| (d.score, i, d.bbox)));
    }
    dets.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut matched: Vec<Vec<bool>> = images.iter().map(|(g, _)| vec![false; g.len()]).collect();
    let (mut tp, mut fp) = (Vec::with_capacity(dets.len()), Vec::with_capacity(dets.len()));
    for &(_, img, b) in &dets {
        let gts = images[img].0;
        let mut best = (0.0f32, usize::MAX);
        for (j, g) in gts.iter().enumerate() {
            if g.class == class {
                let o = b.iou(&g.bbox);
                if o > best.0 {
                    best = (o, j);
                }
            }
        }
        if best.1 != usize::MAX && best.0 >= iou {
            if gts[best.1].difficult {
                continue; // ignored
            }
            if !matched[img][best.1] {
                matched[img][best.1] = true;
                tp.push(1.0);
                fp.push(0.0);
                continue;
            }
        }
        tp.push(0.0);
        fp.push(1.0);
    }
    let considered = tp.len();
    if positives == 0 {
        return ClassAp { ap: None, positives, detections: considered };
    }
    let (mut ctp, mut cfp) = (0.0f64, 0.0f64);
    let mut recall = Vec::with_capacity(considered);
    let mut precision = Vec::with_capacity(considered);
    for (t, f) in tp.iter().zip(&fp) {
        ctp += t;
        cfp += f;
        recall.push(ctp / positives as f64);
        precision.push(ctp / (ctp + cfp));
    }
    ClassAp { ap: Some(all_point_ap(&recall, &precision)), positives, detections: considered }
}

/// Area under the precision envelope (precision made non-increasing in
/// recall), summed where recall changes: VOC's all-point interpolation.
pub fn all_point_ap(recall: &[f64], precision: &[f64]) -> f64 {
    let mut r = Vec::with_capacity(recall.len() + 2);
    let mut p = Vec::with_capacity(precision.len() + 2);
    r.push(0.0);
    p.push(0.0);
    r.extend_from_slice(recall);
    p.extend_from_slice(precision);
    r.push(1.0);
    p.push(0.0);
    for i in (0..p.len() - 1).rev() {
        p[i] = p[i].max(p[i + 1]);
    }
    (1..r.len()).filter(|&i| r[i] != r[i - 1]).map(|i| (r[i] - r[i - 1]) * p[i]).sum()
}

/// AP per class and their mean over the classes that have ground truth.
pub fn mean_ap(images: &[(&[GtBox], &[Detection])], classes: usize, iou: f32) -> (Vec<ClassAp>, f64) {
    let per: Vec<ClassAp> = (0..classes).map(|c| class_ap(images, c, iou)).collect();
    let with: Vec<f64> = per.iter().filter_map(|c| c.ap).collect();
    let m = if with.is_empty() { f64::NAN } else { with.iter().sum::<f64>() / with.len() as f64 };
    (per, m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x0: f32, y0: f32, x1: f32, y1: f32) -> BBox {
        BBox { x0, y0, x1, y1 }
    }
    fn gt(class: usize, bbox: BBox) -> GtBox {
        GtBox { class, bbox, pixels: 100, difficult: false }
    }
    fn det(class: usize, score: f32, bbox: BBox) -> Detection {
        Detection { class, score, bbox }
    }

    #[test]
    fn perfect_detections_give_one() {
        let g = [gt(0, b(0., 0., 10., 10.)), gt(1, b(20., 20., 30., 30.))];
        let d = [det(0, 0.9, b(0., 0., 10., 10.)), det(1, 0.8, b(21., 20., 30., 30.))];
        let (per, m) = mean_ap(&[(&g, &d)], 2, 0.5);
        assert_eq!(per[0].ap, Some(1.0));
        assert_eq!(per[1].ap, Some(1.0));
        assert_eq!(m, 1.0);
    }

    #[test]
    fn a_false_positive_between_two_hits() {
        // Two objects in two images; ranked: hit (0.9), miss (0.8), hit (0.7).
        // Precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1: envelope 1 up to
        // recall 1/2, then 2/3: AP = 0.5 * 1 + 0.5 * 2/3 = 5/6.
        let g1 = [gt(0, b(0., 0., 10., 10.))];
        let g2 = [gt(0, b(50., 50., 60., 60.))];
        let d1 = [det(0, 0.9, b(0., 0., 10., 10.)), det(0, 0.8, b(100., 100., 110., 110.))];
        let d2 = [det(0, 0.7, b(50., 50., 60., 61.))];
        let r = class_ap(&[(&g1, &d1), (&g2, &d2)], 0, 0.5);
        assert!((r.ap.unwrap() - 5.0 / 6.0).abs() < 1e-12, "{r:?}");
        assert_eq!((r.positives, r.detections), (2, 3));
    }

    #[test]
    fn duplicates_and_low_iou_are_false_positives_and_misses_cost_recall() {
        let g = [gt(0, b(0., 0., 10., 10.)), gt(0, b(40., 0., 50., 10.))];
        // The first object found twice (the second is a duplicate), the
        // second only with IoU 1/3 (box twice as wide: 100 / 300 < 0.5).
        let d = [det(0, 0.9, b(0., 0., 10., 10.)), det(0, 0.8, b(0., 0., 10., 10.)), det(0, 0.7, b(40., 0., 60., 15.))];
        let r = class_ap(&[(&g, &d)], 0, 0.5);
        // Recall reaches 1/2 at precision 1 and never more: AP = 0.5.
        assert!((r.ap.unwrap() - 0.5).abs() < 1e-12, "{r:?}");
    }

    #[test]
    fn difficult_objects_are_ignored_both_ways() {
        let mut hard = gt(0, b(40., 0., 44., 4.));
        hard.difficult = true;
        let g = [gt(0, b(0., 0., 10., 10.)), hard];
        // Detecting the difficult one neither helps nor hurts.
        let d = [det(0, 0.95, b(40., 0., 44., 4.)), det(0, 0.9, b(0., 0., 10., 10.))];
        let r = class_ap(&[(&g, &d)], 0, 0.5);
        assert_eq!(r.ap, Some(1.0));
        assert_eq!((r.positives, r.detections), (1, 1));
        // Not detecting it costs nothing either.
        let r = class_ap(&[(&g, &d[1..])], 0, 0.5);
        assert_eq!(r.ap, Some(1.0));
    }

    #[test]
    fn classes_do_not_match_across_and_empty_classes_are_left_out() {
        let g = [gt(0, b(0., 0., 10., 10.))];
        let d = [det(1, 0.9, b(0., 0., 10., 10.))];
        let (per, m) = mean_ap(&[(&g, &d)], 3, 0.5);
        assert_eq!(per[0].ap, Some(0.0));
        assert_eq!(per[1].ap, None, "no ground truth of class 1");
        assert_eq!(per[2].ap, None);
        assert_eq!(m, 0.0);
    }

    #[test]
    fn all_point_interpolation_known_curve() {
        // Recall 0.2 0.4 0.4 0.6 with precision 1 0.5 0.67 0.5: envelope
        // 1, 0.67, 0.67, 0.5 -> 0.2*1 + 0.2*0.67 + 0.2*0.5.
        let ap = all_point_ap(&[0.2, 0.4, 0.4, 0.6], &[1.0, 0.5, 0.67, 0.5]);
        assert!((ap - (0.2 + 0.2 * 0.67 + 0.2 * 0.5)).abs() < 1e-12, "{ap}");
    }
}
