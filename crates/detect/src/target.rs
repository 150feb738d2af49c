//! Training targets, the loss, and decoding of the network's outputs.
//!
//! Each object is a peak of 1 at its centre cell in its class's heatmap,
//! spread by an elliptical Gaussian whose σ follows the box (σ = 0.54·w/6,
//! 0.54·h/6, as TTFNet), plus its size and sub-cell centre offset at that
//! cell. Difficult objects set no peak and switch the heatmap loss off over
//! their box, for their class. Loss: CenterNet's penalty-reduced focal loss
//! on the heatmaps, L1 on sizes (weight 0.1) and offsets (weight 1), all
//! normalised by the number of objects.
//!
//! With a box-quality head, every cell whose centre lies inside an object's
//! box (the centre cell always) also learns, for that object's class, the
//! IoU between the box the network regresses at that cell and the object's
//! box (binary cross-entropy to the IoU, the boxes detached; a cell inside
//! several boxes of a class belongs to the one whose centre is nearest
//! relative to its size). Decoding can then rank a cell's box by how good
//! the box is, not only by how close the cell is to a centre.

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::ap::Detection;
use crate::boxes::{BBox, GtBox};
use crate::model::Outputs;

/// Gaussian spread relative to the box (TTFNet's α).
const ALPHA: f32 = 0.54;

/// Dense targets for a batch, as flat host buffers.
#[derive(Debug, Clone)]
pub struct Targets {
    /// Batch size.
    pub batch: usize,
    /// Classes.
    pub classes: usize,
    /// Output height.
    pub h: usize,
    /// Output width.
    pub w: usize,
    /// Heatmaps `[B, C, H, W]`.
    pub heatmap: Vec<f32>,
    /// Heatmap loss weight `[B, C, H, W]` (0 over difficult objects).
    pub weight: Vec<f32>,
    /// Sizes in cells `[B, 2, H, W]`, set at centres.
    pub size: Vec<f32>,
    /// Centre offsets `[B, 2, H, W]`, set at centres.
    pub offset: Vec<f32>,
    /// 1 at object centres `[B, 1, H, W]`.
    pub centres: Vec<f32>,
    /// Objects with a centre.
    pub objects: usize,
    /// The box each cell belongs to for the quality loss, per class, as
    /// edges x0, y0, x1, y1 in cells `[B, C, 4, H, W]`.
    pub quality_box: Vec<f32>,
    /// 1 where a cell belongs to an object of that class `[B, C, H, W]`.
    pub quality_mask: Vec<f32>,
}

impl Targets {
    /// Encodes boxes given in input pixels, one list per image, on an
    /// `h x w` output grid of `stride` input pixels per cell.
    pub fn encode(boxes: &[Vec<GtBox>], classes: usize, h: usize, w: usize, stride: usize) -> Self {
        let b = boxes.len();
        let plane = h * w;
        let mut t = Targets {
            batch: b,
            classes,
            h,
            w,
            heatmap: vec![0.0; b * classes * plane],
            weight: vec![1.0; b * classes * plane],
            size: vec![0.0; b * 2 * plane],
            offset: vec![0.0; b * 2 * plane],
            centres: vec![0.0; b * plane],
            objects: 0,
            quality_box: vec![0.0; b * classes * 4 * plane],
            quality_mask: vec![0.0; b * classes * plane],
        };
        // Per class cell: the assigned object's normalised squared distance.
        let mut nearest = vec![f32::INFINITY; b * classes * plane];
        let s = stride as f32;
        for (i, list) in boxes.iter().enumerate() {
            for g in list {
                let hm = (i * classes + g.class) * plane;
                let bb = g.bbox.scaled(1.0 / s);
                if g.difficult {
                    let (x0, x1) = (bb.x0.floor().max(0.0) as usize, (bb.x1.ceil() as usize).min(w));
                    let (y0, y1) = (bb.y0.floor().max(0.0) as usize, (bb.y1.ceil() as usize).min(h));
                    for y in y0..y1 {
                        t.weight[hm + y * w + x0..hm + y * w + x1.max(x0)].iter_mut().for_each(|v| *v = 0.0);
                    }
                    continue;
                }
                let (cx, cy) = bb.centre();
                let (ix, iy) =
                    ((cx.floor() as isize).clamp(0, w as isize - 1), (cy.floor() as isize).clamp(0, h as isize - 1));
                let (sx, sy) = ((ALPHA * bb.width() / 6.0).max(0.05), (ALPHA * bb.height() / 6.0).max(0.05));
                let (rx, ry) = ((3.0 * sx).ceil() as isize, (3.0 * sy).ceil() as isize);
                for y in (iy - ry).max(0)..=(iy + ry).min(h as isize - 1) {
                    for x in (ix - rx).max(0)..=(ix + rx).min(w as isize - 1) {
                        let (dx, dy) = ((x - ix) as f32, (y - iy) as f32);
                        let v = (-(dx * dx) / (2.0 * sx * sx) - (dy * dy) / (2.0 * sy * sy)).exp();
                        let k = hm + y as usize * w + x as usize;
                        t.heatmap[k] = t.heatmap[k].max(v);
                    }
                }
                let c = iy as usize * w + ix as usize;
                // Quality cells: centres inside the box, and the centre cell.
                let (qx0, qx1) =
                    ((bb.x0 - 0.5).ceil().max(0.0) as usize, ((bb.x1 - 0.5).floor() + 1.0).max(0.0) as usize);
                let (qy0, qy1) =
                    ((bb.y0 - 0.5).ceil().max(0.0) as usize, ((bb.y1 - 0.5).floor() + 1.0).max(0.0) as usize);
                let cells = (qy0..qy1.min(h)).flat_map(|y| (qx0..qx1.min(w)).map(move |x| (x, y)));
                let qb = (i * classes + g.class) * 4 * plane;
                for (x, y) in cells.chain(std::iter::once((ix as usize, iy as usize))) {
                    let (dx, dy) =
                        ((x as f32 + 0.5 - cx) / bb.width().max(1e-3), (y as f32 + 0.5 - cy) / bb.height().max(1e-3));
                    let k = y * w + x;
                    let d = if k == c { -1.0 } else { dx * dx + dy * dy };
                    if d < nearest[hm + k] {
                        nearest[hm + k] = d;
                        t.quality_mask[hm + k] = 1.0;
                        for (e, v) in [bb.x0, bb.y0, bb.x1, bb.y1].into_iter().enumerate() {
                            t.quality_box[qb + e * plane + k] = v;
                        }
                    }
                }
                t.heatmap[hm + c] = 1.0;
                t.weight[hm + c] = 1.0;
                let r = i * 2 * plane;
                t.size[r + c] = bb.width();
                t.size[r + plane + c] = bb.height();
                t.offset[r + c] = cx - ix as f32;
                t.offset[r + plane + c] = cy - iy as f32;
                if t.centres[i * plane + c] == 0.0 {
                    t.objects += 1;
                }
                t.centres[i * plane + c] = 1.0;
            }
        }
        t
    }

    fn tensor(&self, v: &[f32], c: usize, dev: Device) -> Tensor {
        Tensor::from_slice(v).view([self.batch as i64, c as i64, self.h as i64, self.w as i64]).to_device(dev)
    }
}

/// The loss terms (scalars) and their weighted sum.
#[derive(Debug)]
pub struct Loss {
    /// Weighted total, the one to minimise.
    pub total: Tensor,
    /// Focal heatmap loss.
    pub heatmap: f64,
    /// Size L1.
    pub size: f64,
    /// Offset L1.
    pub offset: f64,
    /// 1 - GIoU of the regressed boxes (0 when its weight is 0).
    pub giou: f64,
    /// Box-quality cross-entropy (0 without the quality head or weight).
    pub quality: f64,
}

/// Binary cross-entropy, averaged over the cells that belong to an object,
/// of the quality logits `q` `[B, C, H, W]` against the IoU between the
/// box regressed at each cell (sizes and offsets `[B, 2, H, W]` in cells,
/// detached) and the cell's object box (`t.quality_box`).
fn quality_loss(q: &Tensor, size: &Tensor, offset: &Tensor, t: &Targets) -> Tensor {
    let dev = q.device();
    let (b, c, h, w) = (t.batch as i64, t.classes as i64, t.h as i64, t.w as i64);
    let gx = Tensor::arange(w, (Kind::Float, dev)).view([1, 1, 1, w]);
    let gy = Tensor::arange(h, (Kind::Float, dev)).view([1, 1, h, 1]);
    let (size, offset) = (size.detach().clamp_min(0.0), offset.detach());
    let (cx, cy) = (gx + offset.narrow(1, 0, 1), gy + offset.narrow(1, 1, 1));
    let (hw, hh) = (size.narrow(1, 0, 1) * 0.5, size.narrow(1, 1, 1) * 0.5);
    let (px0, py0, px1, py1) = (&cx - &hw, &cy - &hh, &cx + &hw, &cy + &hh);
    let tb = Tensor::from_slice(&t.quality_box).view([b, c, 4, h, w]).to_device(dev);
    let (tx0, ty0, tx1, ty1) = (tb.select(2, 0), tb.select(2, 1), tb.select(2, 2), tb.select(2, 3));
    let inter = intersection([&px0, &py0, &px1, &py1], [&tx0, &ty0, &tx1, &ty1]);
    let union = (&px1 - &px0) * (&py1 - &py0) + (&tx1 - &tx0) * (&ty1 - &ty0) - &inter + 1e-6;
    let iou = (inter / union).clamp(0.0, 1.0);
    let mask = t.tensor(&t.quality_mask, t.classes, dev);
    let bce = q.binary_cross_entropy_with_logits::<Tensor>(&iou, None, None, tch::Reduction::None);
    (bce * &mask).sum(Kind::Float) / mask.sum(Kind::Float).clamp_min(1.0)
}

/// Intersection areas of two sets of boxes given by their edges x0, y0,
/// x1, y1 (broadcasting tensors).
fn intersection(p: [&Tensor; 4], t: [&Tensor; 4]) -> Tensor {
    let iw = (p[2].minimum(t[2]) - p[0].maximum(t[0])).clamp_min(0.0);
    let ih = (p[3].minimum(t[3]) - p[1].maximum(t[1])).clamp_min(0.0);
    iw * ih
}

/// 1 - GIoU (Rezatofighi et al. 2019) per cell of the boxes that sizes
/// `[B, 2, H, W]` and offsets `[B, 2, H, W]` (both in cells) describe
/// around each cell, `[B, 1, H, W]`.
fn giou_loss(size: &Tensor, offset: &Tensor, t_size: &Tensor, t_offset: &Tensor) -> Tensor {
    let edges = |s: &Tensor, o: &Tensor| {
        let s = s.clamp_min(0.0);
        let (w, h) = (s.narrow(1, 0, 1), s.narrow(1, 1, 1));
        let (x, y) = (o.narrow(1, 0, 1), o.narrow(1, 1, 1));
        (&x - &w * 0.5, &y - &h * 0.5, &x + &w * 0.5, &y + &h * 0.5, &w * &h)
    };
    let (px0, py0, px1, py1, pa) = edges(size, offset);
    let (tx0, ty0, tx1, ty1, ta) = edges(t_size, t_offset);
    let inter = intersection([&px0, &py0, &px1, &py1], [&tx0, &ty0, &tx1, &ty1]);
    let union = pa + ta - &inter + 1e-6;
    let hull = (px1.maximum(&tx1) - px0.minimum(&tx0)) * (py1.maximum(&ty1) - py0.minimum(&ty0)) + 1e-6;
    let giou = &inter / &union - (&hull - &union) / &hull;
    giou.ones_like() - giou
}

/// The loss weights beyond the heatmap, size and offset terms.
#[derive(Clone, Copy, Debug, Default)]
pub struct LossWeights {
    /// GIoU term on the regressed boxes (0: none).
    pub giou: f64,
    /// Box-quality term, when the network has the head (0: none).
    pub quality: f64,
}

/// The training loss of `out` against `t`, weighted by `wt`.
pub fn loss(out: &Outputs, t: &Targets, wt: LossWeights) -> Loss {
    let dev = out.heatmap.device();
    let gt = t.tensor(&t.heatmap, t.classes, dev);
    let weight = t.tensor(&t.weight, t.classes, dev);
    let centres = t.tensor(&t.centres, 1, dev);
    let n = (t.objects.max(1)) as f64;
    let x = &out.heatmap;
    let p = x.sigmoid();
    let pos = gt.eq(1.0).to_kind(Kind::Float);
    let neg = 1.0 - &pos;
    // log p and log(1 - p) from the logits: stable where p saturates.
    let pos_l = x.log_sigmoid() * (p.ones_like() - &p).square() * &pos;
    let neg_l = (-x).log_sigmoid() * p.square() * (gt.ones_like() - &gt).pow_tensor_scalar(4) * &neg * &weight;
    let focal = -(pos_l.sum(Kind::Float) + neg_l.sum(Kind::Float)) / n;
    let l1 = |pred: &Tensor, v: &[f32]| ((pred - t.tensor(v, 2, dev)).abs() * &centres).sum(Kind::Float) / n;
    let offset = l1(&out.offset, &t.offset);
    // Sizes: L1 in cells at weight 0.1 (CenterNet).
    let size = l1(&out.size, &t.size);
    let mut total = &focal + 0.1 * &size + &offset;
    let mut giou = 0.0;
    if wt.giou > 0.0 {
        let (ts, to) = (t.tensor(&t.size, 2, dev), t.tensor(&t.offset, 2, dev));
        let g = (giou_loss(&out.size, &out.offset, &ts, &to) * &centres).sum(Kind::Float) / n;
        giou = g.double_value(&[]);
        total += wt.giou * g;
    }
    let mut quality = 0.0;
    if let Some(q) = &out.quality
        && wt.quality > 0.0
    {
        let ql = quality_loss(q, &out.size, &out.offset, t);
        quality = ql.double_value(&[]);
        total += wt.quality * ql;
    }
    Loss {
        heatmap: focal.double_value(&[]),
        size: size.double_value(&[]),
        offset: offset.double_value(&[]),
        giou,
        quality,
        total,
    }
}

/// How decoding removes the many cells that fire around one object.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Suppression {
    /// Cells that are local maxima of their class heatmap over 3x3
    /// (CenterNet's NMS-free decoding; it drops one of two objects in
    /// neighbouring cells).
    Peaks,
    /// Greedy per-class box NMS: the best-scoring cells, whether or not a
    /// neighbour scores higher, each dropped when it overlaps a better box
    /// of its class by IoU above `iou`.
    Greedy {
        /// IoU above which the worse box goes.
        iou: f32,
    },
    /// Soft-NMS (Bodla et al. 2017, Gaussian): each kept box scales the
    /// scores of the other boxes of its class by exp(-IoU² / `sigma`)
    /// instead of removing them, so that one of two heavily overlapping
    /// objects (a pile of pickups, one monster behind another) stays in
    /// the ranking, lower.
    Soft {
        /// Gaussian width (the paper's 0.5 is the default).
        sigma: f32,
    },
}

/// Decodes image `i` of a batch into at most `k` detections scoring at
/// least `min_score`, best first, in output cells times `cell` (frame
/// pixels per output cell: the network's stride times the frame/input
/// factor), suppressed as `how` says.
pub fn decode(out: &Outputs, i: i64, k: usize, min_score: f32, cell: f32, how: Suppression) -> Vec<Detection> {
    suppress(candidates(out, i, k, min_score, cell, how), k, min_score, how)
}

/// The boxes [`decode`] chooses among for image `i`, before suppression:
/// with [`Suppression::Peaks`] the (at most `k`) 3x3 peaks, otherwise the
/// `k` × 4 best cells of any class (a peak's neighbours are candidates
/// too), each with its regressed box; those scoring under `min_score` are
/// left out. Best first.
pub fn candidates(out: &Outputs, i: i64, k: usize, min_score: f32, cell: f32, how: Suppression) -> Vec<Detection> {
    let heat = out.heatmap.get(i).sigmoid();
    let s = heat.size();
    let (c, h, w) = (s[0], s[1], s[2]);
    let (peaks, take) = match how {
        Suppression::Peaks => {
            let pooled = heat.unsqueeze(0).max_pool2d([3, 3], [1, 1], [1, 1], [1, 1], false).squeeze_dim(0);
            (&heat * heat.eq_tensor(&pooled).to_kind(Kind::Float), k)
        }
        Suppression::Greedy { .. } | Suppression::Soft { .. } => (heat, k * NMS_CANDIDATES),
    };
    let kk = (take as i64).min(c * h * w);
    let (scores, idx) = peaks.flatten(0, -1).topk(kk, 0, true, true);
    let scores = Vec::<f32>::try_from(&scores).unwrap_or_default();
    let idx = Vec::<i64>::try_from(&idx).unwrap_or_default();
    let size = Vec::<f32>::try_from(&out.size.get(i).flatten(0, -1)).unwrap_or_default();
    let off = Vec::<f32>::try_from(&out.offset.get(i).flatten(0, -1)).unwrap_or_default();
    let plane = (h * w) as usize;
    // The candidates, best first.
    let mut cands: Vec<Detection> = Vec::with_capacity(scores.len());
    for (&sc, &ix) in scores.iter().zip(&idx) {
        if sc < min_score {
            break;
        }
        let ix = ix as usize;
        let (class, at) = (ix / plane, ix % plane);
        let (y, x) = ((at / w as usize) as f32, (at % w as usize) as f32);
        let (Some(&bw), Some(&bh), Some(&ox), Some(&oy)) =
            (size.get(at), size.get(plane + at), off.get(at), off.get(plane + at))
        else {
            continue;
        };
        let bbox = BBox::around((x + ox, y + oy), (bw.max(0.0), bh.max(0.0)), cell);
        cands.push(Detection { class, score: sc, bbox });
    }
    if how == Suppression::Peaks {
        cands.truncate(k);
    }
    cands
}

/// Suppresses `cands` (any order) as `how` says into at most `k`
/// detections scoring at least `min_score`, best first (peaks are only
/// sorted and cut).
pub fn suppress(mut cands: Vec<Detection>, k: usize, min_score: f32, how: Suppression) -> Vec<Detection> {
    cands.retain(|d| d.score >= min_score);
    cands.sort_by(|a, b| b.score.total_cmp(&a.score));
    match how {
        Suppression::Peaks => {
            cands.truncate(k);
            cands
        }
        Suppression::Greedy { iou } => {
            let mut dets: Vec<Detection> = Vec::new();
            for d in cands {
                if dets.len() >= k {
                    break;
                }
                if !dets.iter().any(|o| o.class == d.class && o.bbox.iou(&d.bbox) > iou) {
                    dets.push(d);
                }
            }
            dets
        }
        Suppression::Soft { sigma } => soft_nms(cands, k, min_score, |_| sigma),
    }
}

/// Gaussian Soft-NMS of `cands` (any order) with a σ of its own for each
/// class (`sigmas[class]`; a class past the end takes the last σ): at most
/// `k` detections scoring at least `min_score`, best first. A box only
/// decays boxes of its own class, so each class's detections, and its AP,
/// depend on its own σ alone (see [`crate::tune`](mod@crate::tune)).
pub fn suppress_per_class(mut cands: Vec<Detection>, k: usize, min_score: f32, sigmas: &[f32]) -> Vec<Detection> {
    cands.retain(|d| d.score >= min_score);
    cands.sort_by(|a, b| b.score.total_cmp(&a.score));
    let last = sigmas.last().copied().unwrap_or(0.5);
    soft_nms(cands, k, min_score, |c| sigmas.get(c).copied().unwrap_or(last))
}

/// Gaussian Soft-NMS over `cands`: repeatedly keeps the best remaining
/// box and decays the others of its class by the Gaussian of `sigma(its
/// class)`; stops at `k` boxes or when the best falls under `min_score`.
fn soft_nms(mut cands: Vec<Detection>, k: usize, min_score: f32, sigma: impl Fn(usize) -> f32) -> Vec<Detection> {
    let mut dets = Vec::new();
    while dets.len() < k && !cands.is_empty() {
        let best = (0..cands.len()).fold(0, |b, j| if cands[j].score > cands[b].score { j } else { b });
        let m = cands.swap_remove(best);
        if m.score < min_score {
            break;
        }
        let sigma = sigma(m.class);
        for d in cands.iter_mut().filter(|d| d.class == m.class) {
            let o = m.bbox.iou(&d.bbox);
            d.score *= (-o * o / sigma).exp();
        }
        dets.push(m);
    }
    dets
}

/// With box NMS, cells considered per detection kept (a peak's
/// neighbours are candidates too).
const NMS_CANDIDATES: usize = 4;

#[cfg(test)]
mod tests {
    use super::*;

    fn gt(class: usize, x0: f32, y0: f32, x1: f32, y1: f32, difficult: bool) -> GtBox {
        GtBox { class, bbox: BBox { x0, y0, x1, y1 }, pixels: 100, difficult }
    }

    #[test]
    fn encode_puts_one_peak_with_size_and_offset() {
        // Box 16..48 x 8..24 in input pixels -> cells 4..12 x 2..6, centre
        // (8, 4): peak at cell (8, 4), size 8 x 4, offset 0.
        let t = Targets::encode(&[vec![gt(1, 16.0, 8.0, 48.0, 24.0, false)]], 2, 10, 16, 4);
        let plane = 160;
        let hm1 = &t.heatmap[plane..2 * plane];
        assert_eq!(hm1[4 * 16 + 8], 1.0);
        assert_eq!(hm1.iter().filter(|&&v| v == 1.0).count(), 1);
        assert!(t.heatmap[..plane].iter().all(|&v| v == 0.0), "other class untouched");
        assert!(hm1[4 * 16 + 9] > 0.0 && hm1[4 * 16 + 9] < 1.0, "Gaussian spread");
        assert_eq!((t.size[4 * 16 + 8], t.size[plane + 4 * 16 + 8]), (8.0, 4.0));
        assert_eq!((t.offset[4 * 16 + 8], t.offset[plane + 4 * 16 + 8]), (0.0, 0.0));
        assert_eq!(t.objects, 1);
        // At output stride 2 the same box lands at cell (16, 8), 16 x 8
        // cells, with the same Gaussian in input pixels (twice the cells).
        let t2 = Targets::encode(&[vec![gt(1, 16.0, 8.0, 48.0, 24.0, false)]], 2, 20, 32, 2);
        let (plane2, c2) = (640, 8 * 32 + 16);
        assert_eq!(t2.heatmap[plane2 + c2], 1.0);
        assert_eq!((t2.size[c2], t2.size[plane2 + c2]), (16.0, 8.0));
        assert!((t2.heatmap[plane2 + c2 + 2] - hm1[4 * 16 + 9]).abs() < 1e-6, "two fine cells = one coarse cell");
    }

    #[test]
    fn quality_cells_are_the_box_cells_each_given_its_nearest_object() {
        // Box 4..12 x 4..8 input pixels at stride 4 -> cells 1..3 x 1..2:
        // cell centres inside it are x 1, 2 and y 1.
        let t = Targets::encode(&[vec![gt(0, 4.0, 4.0, 12.0, 8.0, false)]], 2, 4, 6, 4);
        let plane = 24;
        let on: Vec<usize> = (0..2 * plane).filter(|&k| t.quality_mask[k] == 1.0).collect();
        assert_eq!(on, vec![7, 8], "cells (1, 1) and (2, 1) of class 0");
        for k in [7, 8] {
            let edges: Vec<f32> = (0..4).map(|e| t.quality_box[e * plane + k]).collect();
            assert_eq!(edges, vec![1.0, 1.0, 3.0, 2.0]);
        }
        // Two overlapping boxes of a class, cells 0..4 and 2..6 of row 0
        // (centres 2 and 4): cells 0-2 are nearer the first centre, 3-5
        // the second; cell 2 is nearer the first (0.5 vs 1.5 cells).
        let pair = vec![gt(0, 0.0, 0.0, 16.0, 4.0, false), gt(0, 8.0, 0.0, 24.0, 4.0, false)];
        let t = Targets::encode(&[pair], 1, 1, 8, 4);
        let x0: Vec<f32> = (0..8).map(|k| t.quality_box[k]).collect();
        let mask: Vec<f32> = t.quality_mask.clone();
        assert_eq!(mask, vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0]);
        assert_eq!(x0, vec![0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0, 0.0]);
        // An object's centre cell is its own even where a larger box's
        // centre is nearer relative to its size: a sliver at cells
        // 4.0..4.2 (its centre cell 4, whose middle is 2 sliver widths off)
        // inside 0..7 (centre cell 3, cell 4 one seventh of it off).
        let nested = vec![gt(0, 0.0, 0.0, 28.0, 4.0, false), gt(0, 16.0, 0.0, 16.8, 4.0, false)];
        let t = Targets::encode(&[nested], 1, 1, 8, 4);
        assert_eq!(t.quality_box[4], 4.0, "cell 4 belongs to the sliver");
        assert_eq!((t.quality_box[3], t.quality_box[5]), (0.0, 0.0), "cells 3 and 5 to the large box");
        // Difficult objects set no quality cells.
        let t = Targets::encode(&[vec![gt(0, 4.0, 4.0, 12.0, 8.0, true)]], 1, 4, 6, 4);
        assert!(t.quality_mask.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn quality_loss_is_the_cross_entropy_to_the_regressed_boxes_iou() {
        // One object, cells 1..3 of a 1x4 row (centre 2): at cell 1 the
        // network regresses a box twice its width (IoU 1/2), at cell 2 its
        // exact box; cells 0 and 3 are outside it and do not count.
        let t = Targets::encode(&[vec![gt(0, 4.0, 0.0, 12.0, 4.0, false)]], 1, 1, 4, 4);
        assert_eq!(t.quality_mask, vec![0.0, 1.0, 1.0, 0.0]);
        let size = Tensor::from_slice(&[4.0f32, 2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 1.0]).view([1, 2, 1, 4]);
        let offset = Tensor::from_slice(&[0.0f32, 1.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.5]).view([1, 2, 1, 4]);
        // Cell 1: centre 2, width 4 -> IoU 2/4; cell 2: centre 2, width 2
        // -> IoU 1. Logits 0 (p = 1/2) and 20 (p ~ 1).
        let q = Tensor::from_slice(&[0.0f32, 0.0, 20.0, 0.0]).view([1, 1, 1, 4]);
        let l = quality_loss(&q, &size, &offset, &t).double_value(&[]);
        // (ln 2 + ~0) / 2 cells.
        assert!((l - std::f64::consts::LN_2 / 2.0).abs() < 1e-4, "{l}");
        // Through `loss`: weighted in, and 0 with weight 0 or no head.
        let out = |quality| Outputs {
            heatmap: Tensor::zeros([1, 1, 1, 4], (Kind::Float, Device::Cpu)),
            size: size.shallow_clone(),
            offset: offset.shallow_clone(),
            quality,
            features: None,
        };
        let with = loss(&out(Some(q.shallow_clone())), &t, LossWeights { quality: 2.0, ..LossWeights::default() });
        let without = loss(&out(None), &t, LossWeights { quality: 2.0, ..LossWeights::default() });
        assert!((with.quality - l).abs() < 1e-6);
        let gap = with.total.double_value(&[]) - without.total.double_value(&[]);
        assert!((gap - 2.0 * l).abs() < 1e-4, "{gap}");
        assert_eq!(loss(&out(Some(q)), &t, LossWeights::default()).quality, 0.0);
    }

    #[test]
    fn difficult_boxes_only_mask_the_loss() {
        let t = Targets::encode(&[vec![gt(0, 0.0, 0.0, 8.0, 8.0, true)]], 1, 10, 16, 4);
        assert!(t.heatmap.iter().all(|&v| v == 0.0));
        assert_eq!(t.objects, 0);
        // Cells 0..2 x 0..2 are switched off.
        assert_eq!(t.weight.iter().filter(|&&v| v == 0.0).count(), 4);
        assert_eq!(t.weight[0], 0.0);
        assert_eq!(t.weight[2], 1.0);
    }

    #[test]
    fn giou_loss_has_known_values() {
        let cell = |a: f32, b: f32| Tensor::from_slice(&[a, b]).view([1, 2, 1, 1]);
        let l = |o: (f32, f32)| giou_loss(&cell(2.0, 2.0), &cell(0.0, 0.0), &cell(2.0, 2.0), &cell(o.0, o.1));
        assert!(l((0.0, 0.0)).double_value(&[0, 0, 0, 0]).abs() < 1e-5, "same box");
        // Shifted by half its width: IoU 2/6, hull = union -> 1 - 1/3.
        assert!((l((1.0, 0.0)).double_value(&[0, 0, 0, 0]) - 2.0 / 3.0).abs() < 1e-5);
        // Disjoint, a gap of 1: IoU 0, hull 10, union 8 -> 1 + 0.2.
        assert!((l((3.0, 0.0)).double_value(&[0, 0, 0, 0]) - 1.2).abs() < 1e-5);
    }

    #[test]
    fn box_nms_keeps_neighbouring_objects_that_peaks_merge() {
        // Two pickups side by side: centres (20, 12) and (25, 12) input
        // pixels -> cells 5 and 6 of row 3, IoU 3/13 with each other.
        let boxes = vec![gt(0, 16.0, 8.0, 24.0, 16.0, false), gt(0, 21.0, 8.0, 29.0, 16.0, false)];
        let (h, w) = (30usize, 40usize);
        let t = Targets::encode(std::slice::from_ref(&boxes), 1, h, w, 4);
        let mut heat = t.heatmap.clone();
        heat[3 * w + 6] = 0.8;
        let p = Tensor::from_slice(&heat).view([1, 1, h as i64, w as i64]).clamp(1e-6, 1.0 - 1e-6);
        let out = Outputs {
            heatmap: (&p / (p.ones_like() - &p)).log(),
            size: Tensor::from_slice(&t.size).view([1, 2, h as i64, w as i64]),
            offset: Tensor::from_slice(&t.offset).view([1, 2, h as i64, w as i64]),
            quality: None,
            features: None,
        };
        let peaks = decode(&out, 0, 10, 0.7, 4.0, Suppression::Peaks);
        assert_eq!(peaks.len(), 1, "the 3x3 maximum hides the weaker neighbour: {peaks:?}");
        let nms = decode(&out, 0, 10, 0.7, 4.0, Suppression::Greedy { iou: 0.5 });
        assert_eq!(nms.len(), 2, "{nms:?}");
        for g in &boxes {
            assert!(nms.iter().any(|d| d.bbox.iou(&g.bbox) > 0.99), "{g:?} not in {nms:?}");
        }
        // Two boxes of one object from neighbouring cells: NMS keeps one.
        let mut size = t.size.clone();
        let mut off = t.offset.clone();
        let plane = h * w;
        size[3 * w + 6] = size[3 * w + 5];
        size[plane + 3 * w + 6] = size[plane + 3 * w + 5];
        off[3 * w + 6] = off[3 * w + 5] - 1.0;
        off[plane + 3 * w + 6] = off[plane + 3 * w + 5];
        let dup = Outputs {
            size: Tensor::from_slice(&size).view([1, 2, h as i64, w as i64]),
            offset: Tensor::from_slice(&off).view([1, 2, h as i64, w as i64]),
            ..out
        };
        let one = decode(&dup, 0, 10, 0.7, 4.0, Suppression::Greedy { iou: 0.5 });
        assert_eq!(one.len(), 1, "{one:?}");
        assert!((one[0].score - 1.0).abs() < 1e-3, "the better box stays: {one:?}");
        // Soft-NMS decays the duplicate (IoU 1: by e^-2) under the floor.
        let soft = decode(&dup, 0, 10, 0.7, 4.0, Suppression::Soft { sigma: 0.5 });
        assert_eq!(soft.len(), 1, "{soft:?}");
    }

    #[test]
    fn soft_nms_decays_overlapping_boxes_of_a_class_by_a_gaussian() {
        let det =
            |class, score, x0: f32| Detection { class, score, bbox: BBox { x0, y0: 0.0, x1: x0 + 10.0, y1: 10.0 } };
        // B overlaps A by IoU 80/120; C is B's box in another class; D is
        // far away under the floor.
        let cands = vec![det(0, 0.9, 0.0), det(0, 0.8, 2.0), det(1, 0.7, 2.0), det(0, 0.05, 50.0)];
        let kept = soft_nms(cands.clone(), 10, 0.1, |_| 0.5);
        let got: Vec<(usize, f32)> = kept.iter().map(|d| (d.class, d.score)).collect();
        let b = 0.8 * (-(2.0f32 / 3.0).powi(2) / 0.5).exp();
        assert_eq!(got.len(), 3, "{got:?}");
        assert_eq!((got[0], got[1]), ((0, 0.9), (1, 0.7)), "{got:?}");
        assert!(got[2].0 == 0 && (got[2].1 - b).abs() < 1e-6 && (b - 0.3289).abs() < 1e-3, "{got:?}");
        // At most k boxes.
        assert_eq!(soft_nms(cands, 1, 0.1, |_| 0.5).len(), 1);
    }

    #[test]
    fn per_class_soft_nms_decays_each_class_by_its_own_sigma() {
        let det =
            |class, score, x0: f32| Detection { class, score, bbox: BBox { x0, y0: 0.0, x1: x0 + 10.0, y1: 10.0 } };
        // The same overlapping pair (IoU 2/3) in both classes.
        let cands = vec![det(0, 0.9, 0.0), det(0, 0.8, 2.0), det(1, 0.9, 0.0), det(1, 0.8, 2.0)];
        let o2 = (2.0f32 / 3.0).powi(2);
        let second =
            |dets: &[Detection], class| dets.iter().filter(|d| d.class == class).nth(1).map_or(0.0, |d| d.score);
        let got = suppress_per_class(cands.clone(), 10, 0.001, &[0.1, 0.7]);
        assert!((second(&got, 0) - 0.8 * (-o2 / 0.1).exp()).abs() < 1e-6, "{got:?}");
        assert!((second(&got, 1) - 0.8 * (-o2 / 0.7).exp()).abs() < 1e-6, "{got:?}");
        // One σ for all classes is plain Soft-NMS; a class past the end of
        // the list takes its last σ.
        let plain = suppress(cands.clone(), 10, 0.01, Suppression::Soft { sigma: 0.3 });
        assert_eq!(suppress_per_class(cands.clone(), 10, 0.01, &[0.3, 0.3]), plain);
        assert_eq!(suppress_per_class(cands, 10, 0.01, &[0.3]), plain);
    }

    #[test]
    fn decoding_perfect_outputs_gives_the_boxes_back() {
        let boxes = vec![gt(0, 16.0, 8.0, 48.0, 24.0, false), gt(1, 100.0, 50.0, 110.0, 71.0, false)];
        // Targets and outputs that match them exactly on an h x w grid.
        let perfect = |stride: usize, h: usize, w: usize| {
            let t = Targets::encode(std::slice::from_ref(&boxes), 2, h, w, stride);
            // Logits that make the targets' probabilities (peaks 1 -> large).
            let p = Tensor::from_slice(&t.heatmap).view([1, 2, h as i64, w as i64]).clamp(1e-6, 1.0 - 1e-6);
            let logits = (&p / (p.ones_like() - &p)).log();
            let sz = Tensor::from_slice(&t.size).view([1, 2, h as i64, w as i64]);
            let off = Tensor::from_slice(&t.offset).view([1, 2, h as i64, w as i64]);
            (t, Outputs { heatmap: logits, size: sz, offset: off, quality: None, features: None })
        };
        // A 160x120 input of a 320x240 frame, at output stride 4 and 2.
        for (stride, h, w) in [(4usize, 30usize, 40usize), (2, 60, 80)] {
            let (_, out) = perfect(stride, h, w);
            let d = decode(&out, 0, 10, 0.5, 2.0 * stride as f32, Suppression::Peaks);
            assert_eq!(d.len(), 2, "stride {stride}: {d:?}");
            for g in &boxes {
                let m = d.iter().find(|x| x.class == g.class).expect("class found");
                let want = g.bbox.scaled(2.0);
                assert!(m.bbox.iou(&want) > 0.99, "stride {stride}: {:?} vs {want:?}", m.bbox);
            }
        }
        let (h, w) = (30usize, 40usize);
        let (t, out) = perfect(4, h, w);
        // And the loss of perfect outputs is small next to a blank network's.
        let l = loss(&out, &t, LossWeights::default());
        let blank = Outputs {
            heatmap: Tensor::full([1, 2, h as i64, w as i64], -2.19, (Kind::Float, Device::Cpu)),
            size: Tensor::zeros([1, 2, h as i64, w as i64], (Kind::Float, Device::Cpu)),
            offset: Tensor::zeros([1, 2, h as i64, w as i64], (Kind::Float, Device::Cpu)),
            quality: None,
            features: None,
        };
        let lb = loss(&blank, &t, LossWeights::default());
        assert!(l.total.double_value(&[]) < 0.05 * lb.total.double_value(&[]), "{l:?} vs {lb:?}");
        assert!(l.size < 1e-6 && l.offset < 1e-6);
    }
}
