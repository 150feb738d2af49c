//! A rescoring of each candidate by its neighbours (`slamdoom detect tune
//! --relations`): after the second stage, before Soft-NMS.
//!
//! Why: the first stage and the second ([`crate::roi`]) judge each
//! candidate alone. The errors left are mostly relations between
//! candidates: a box spanning two objects of its class holds two smaller,
//! confident boxes of that class that do not overlap each other; a right
//! box of a small pickup lies inside a wrong, larger one; a monster's box
//! also carries another class's confident box on the same place. Learning
//! NMS from such features is Hosang et al.'s "Learning non-maximum
//! suppression" (2017) in miniature; here the features are computed by
//! hand from the candidates' boxes and scores ([`features`]) and a small
//! MLP (two hidden layers of [`HIDDEN`]) adds a correction to the default
//! score's logit z = logit s + logit q + 2, fitted so that σ(z +
//! correction) is the probability that the candidate overlaps an object
//! of its class by IoU ≥ 0.5, the quantity AP@0.5 ranks by. Its last
//! layer starts at zero, so the fit starts from the default scoring. A
//! detection's score becomes `σ(z + correction + offset)`; Soft-NMS then
//! runs as before.
//!
//! It is fitted as the decoding is tuned, on frames apart from the
//! training and held-out ones (the tuning episodes of [`mod@crate::tune`]):
//! neither the frames the detector learnt from nor those that score it
//! choose it. The MLP is small enough to run in plain Rust at detection
//! ([`Relations::rescore`]: ~5.5 k multiply-adds a candidate, a few
//! hundred candidates a frame).

use serde::{Deserialize, Serialize};
use slamdoom_core::rng::Rng;
use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use crate::ap::Detection;
use crate::boxes::GtBox;
use crate::error::{Error, Result};
use crate::roi::{HIT_IOU, iou_target};

/// Width of the MLP's two hidden layers.
pub const HIDDEN: usize = 64;
/// Features of a candidate before the class one-hot ([`features`]).
pub const BASE_FEATURES: usize = 15;
/// The offset the first stage's and second stage's logits are summed
/// with in the candidate's own score feature: the default scoring
/// ([`crate::detector::DEFAULT_ROI_SCORE`]).
const SCORE_OFFSET: f32 = 2.0;
/// Narrowest side a box's size features read (frame pixels).
const MIN_SIDE: f32 = 0.5;
/// A same-class candidate lies inside another when this share of its area
/// is within it ...
const INSIDE_SHARE: f32 = 0.7;
/// ... and its area is below this share of the other's.
const INSIDE_AREA: f32 = 0.6;
/// Two candidates inside a third "do not overlap" below this IoU.
const APART_IOU: f32 = 0.2;
/// Candidates on the same place: IoU above this.
const CLUSTER_IOU: f32 = 0.5;
/// A candidate counts as confident for the frame's density from this
/// probability.
const CONFIDENT: f32 = 0.3;
/// Rows of a fitting batch.
const BATCH: usize = 1024;

fn logit(p: f32) -> f32 {
    let p = p.clamp(1e-6, 1.0 - 1e-6);
    (p / (1.0 - p)).ln()
}

pub(crate) fn sigmoid(z: f32) -> f32 {
    1.0 / (1.0 + (-z).exp())
}

/// The features of each of one frame's candidates `cands` (scores of the
/// first stage, boxes in frame pixels), whose second-stage IoUs are
/// `ious`, for a detector of `classes` classes: [`BASE_FEATURES`] values
/// then the class one-hot, in this order:
///
/// - \[0\] logit of the first stage's score s, \[1\] logit of the stage's
///   IoU q, \[2\] z = logit s + logit q + 2 (the default score's logit;
///   p = σ(z) in what follows);
/// - \[3\], \[4\] ln width, ln height;
/// - \[5\] the best IoU with a same-class candidate of higher z, \[6\] the
///   largest z margin of such a candidate overlapping it by IoU > 0.5 (0 if
///   none; at most 10);
/// - \[7\] ln(1 + Σp) over the same-class candidates inside it (70% of
///   their area within it, their area below 60% of its), \[8\] the best p
///   of them, \[9\] the best min(p, p') of two of them that overlap each
///   other by IoU below 0.2 (a box spanning two objects);
/// - \[10\] the best p of a same-class candidate it lies inside;
/// - \[11\] ln(1 + Σp) over the same-class candidates overlapping it by
///   IoU > 0.5;
/// - \[12\] the best p of another class's candidate overlapping it by
///   more than IoU 0.5, \[13\] 1 if one of those has a higher z;
/// - \[14\] ln(1 + the frame's candidates with p > 0.3).
pub fn features(cands: &[Detection], ious: &[f32], classes: usize) -> Vec<Vec<f32>> {
    let n = cands.len();
    let z: Vec<f32> =
        cands.iter().zip(ious).map(|(c, &q)| logit(c.score) + logit(q.clamp(0.0, 1.0)) + SCORE_OFFSET).collect();
    let p: Vec<f32> = z.iter().map(|&v| sigmoid(v)).collect();
    let side = |v: f32| v.max(MIN_SIDE);
    let area: Vec<f32> = cands.iter().map(|c| side(c.bbox.width()) * side(c.bbox.height())).collect();
    let dense = (p.iter().filter(|&&v| v > CONFIDENT).count() as f32).ln_1p();
    // Pairwise overlaps: n is at most a few hundred.
    let mut iou = vec![0f32; n * n];
    let mut inside = vec![false; n * n]; // [i * n + j]: j inside i
    for i in 0..n {
        for j in 0..n {
            if i == j {
                continue;
            }
            let (a, b) = (&cands[i].bbox, &cands[j].bbox);
            iou[i * n + j] = a.iou(b);
            let iw = (a.x1.min(b.x1) - a.x0.max(b.x0)).max(0.0);
            let ih = (a.y1.min(b.y1) - a.y0.max(b.y0)).max(0.0);
            inside[i * n + j] = cands[i].class == cands[j].class
                && iw * ih >= INSIDE_SHARE * area[j]
                && area[j] < INSIDE_AREA * area[i];
        }
    }
    (0..n)
        .map(|i| {
            let c = &cands[i];
            let mut f = vec![0f32; BASE_FEATURES + classes];
            let (mut n_inside, mut best_inside, mut container, mut cluster) = (0f32, 0f32, 0f32, 0f32);
            let (mut rival, mut rival_higher) = (0f32, 0f32);
            let mut mine = Vec::new();
            for j in (0..n).filter(|&j| j != i) {
                let o = iou[i * n + j];
                if cands[j].class == c.class {
                    if z[j] > z[i] {
                        f[5] = f[5].max(o);
                        if o > CLUSTER_IOU {
                            f[6] = f[6].max((z[j] - z[i]).min(10.0));
                        }
                    }
                    if inside[i * n + j] {
                        n_inside += p[j];
                        best_inside = best_inside.max(p[j]);
                        mine.push(j);
                    }
                    if inside[j * n + i] {
                        container = container.max(p[j]);
                    }
                    if o > CLUSTER_IOU {
                        cluster += p[j];
                    }
                } else if o > CLUSTER_IOU {
                    rival = rival.max(p[j]);
                    if z[j] > z[i] {
                        rival_higher = 1.0;
                    }
                }
            }
            let mut pair = 0f32;
            for (a, &j) in mine.iter().enumerate() {
                for &k in &mine[a + 1..] {
                    if iou[j * n + k] < APART_IOU {
                        pair = pair.max(p[j].min(p[k]));
                    }
                }
            }
            f[0] = logit(c.score);
            f[1] = logit(ious[i].clamp(0.0, 1.0));
            f[2] = z[i];
            f[3] = side(c.bbox.width()).ln();
            f[4] = side(c.bbox.height()).ln();
            f[7] = n_inside.ln_1p();
            f[8] = best_inside;
            f[9] = pair;
            f[10] = container;
            f[11] = cluster.ln_1p();
            f[12] = rival;
            f[13] = rival_higher;
            f[14] = dense;
            if let Some(slot) = f.get_mut(BASE_FEATURES + c.class) {
                *slot = 1.0;
            }
            f
        })
        .collect()
}

/// One fully connected layer: `weight` row-major `[outputs, inputs]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dense {
    /// Inputs.
    pub inputs: usize,
    /// Outputs.
    pub outputs: usize,
    /// Weights, `outputs` rows of `inputs`.
    pub weight: Vec<f32>,
    /// Biases, one per output.
    pub bias: Vec<f32>,
}

impl Dense {
    fn forward(&self, x: &[f32], out: &mut Vec<f32>) {
        out.clear();
        out.extend(
            self.weight
                .chunks_exact(self.inputs)
                .zip(&self.bias)
                .map(|(row, b)| row.iter().zip(x).map(|(w, v)| w * v).sum::<f32>() + b),
        );
    }

    fn validate(&self) -> bool {
        self.weight.len() == self.inputs * self.outputs && self.bias.len() == self.outputs && self.inputs > 0
    }
}

/// The fitted rescoring: feature standardisation, the MLP, the offset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Relations {
    /// Classes the features' one-hot spans.
    pub classes: usize,
    /// Mean of each feature over the fitting candidates.
    pub mean: Vec<f32>,
    /// Standard deviation of each (at least 1e-3).
    pub scale: Vec<f32>,
    /// The layers, input first; ReLU between them.
    pub layers: Vec<Dense>,
    /// Added to the MLP's logit (chosen on the fitting frames).
    pub offset: f32,
    /// Frames it was fitted on.
    pub frames: usize,
    /// The further detectors of the ensemble whose candidates it was
    /// fitted on pooled with the detector's own (their checkpoint
    /// directories, see `Detector::add_partner`; empty: the detector
    /// alone). It rescores only that ensemble's candidates.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub partners: Vec<String>,
}

impl Relations {
    /// Checks the shapes fit together (a hand-edited or truncated
    /// checkpoint gives an error, not a panic).
    pub fn validate(&self, classes: usize) -> Result<()> {
        let f = BASE_FEATURES + classes;
        let chained = self.layers.windows(2).all(|w| w[0].outputs == w[1].inputs);
        let ok = self.classes == classes
            && self.mean.len() == f
            && self.scale.len() == f
            && self.layers.first().is_some_and(|l| l.inputs == f)
            && self.layers.last().is_some_and(|l| l.outputs == 1)
            && self.layers.iter().all(Dense::validate)
            && chained
            && self.offset.is_finite();
        if ok {
            Ok(())
        } else {
            Err(Error::Checkpoint(format!("the relations rescoring does not fit {f} features of {classes} classes")))
        }
    }

    /// Each candidate's logit, z plus the MLP's correction (offset not
    /// added).
    pub fn logits(&self, feats: &[Vec<f32>]) -> Vec<f32> {
        let (mut a, mut b) = (Vec::with_capacity(HIDDEN), Vec::with_capacity(HIDDEN));
        feats
            .iter()
            .map(|f| {
                a.clear();
                a.extend(f.iter().zip(&self.mean).zip(&self.scale).map(|((v, m), s)| (v - m) / s));
                for (k, layer) in self.layers.iter().enumerate() {
                    layer.forward(&a, &mut b);
                    if k + 1 < self.layers.len() {
                        b.iter_mut().for_each(|v| *v = v.max(0.0));
                    }
                    std::mem::swap(&mut a, &mut b);
                }
                f.get(2).copied().unwrap_or(0.0) + a.first().copied().unwrap_or(0.0)
            })
            .collect()
    }

    /// Sets each candidate's score to `σ(logit + offset)`; `ious` are the
    /// second stage's, in the candidates' order.
    pub fn rescore(&self, cands: &mut [Detection], ious: &[f32]) {
        self.rescore_at(cands, ious, self.offset);
    }

    /// [`Relations::rescore`] at another offset.
    pub fn rescore_at(&self, cands: &mut [Detection], ious: &[f32], offset: f32) {
        let z = self.logits(&features(cands, ious, self.classes));
        for (c, z) in cands.iter_mut().zip(z) {
            c.score = sigmoid(z + offset);
        }
    }
}

/// Each candidate's target and weight: 1 for the candidate of highest z
/// (feature 2 of `feats`) among those whose best object of their class,
/// at IoU ≥ 0.5, is the same non-difficult object (the one AP@0.5 counts
/// as found), 0 for the others, weight 0 for a candidate on a difficult
/// object ([`iou_target`]).
fn hit_targets(cands: &[Detection], feats: &[Vec<f32>], gts: &[GtBox]) -> Vec<(f32, f32)> {
    let best_object = |c: &Detection| {
        gts.iter()
            .enumerate()
            .filter(|(_, g)| g.class == c.class && !g.difficult)
            .map(|(k, g)| (k, c.bbox.iou(&g.bbox)))
            .filter(|&(_, o)| o >= HIT_IOU)
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(k, _)| k)
    };
    let objects: Vec<Option<usize>> = cands.iter().map(best_object).collect();
    let z = |i: usize| feats.get(i).and_then(|f| f.get(2)).copied().unwrap_or(f32::NEG_INFINITY);
    let mut first: Vec<Option<usize>> = vec![None; gts.len()];
    for (i, o) in objects.iter().enumerate() {
        if let Some(k) = *o
            && first[k].is_none_or(|j| z(i) > z(j))
        {
            first[k] = Some(i);
        }
    }
    cands
        .iter()
        .zip(&objects)
        .enumerate()
        .map(|(i, (c, o))| match iou_target(c.class, &c.bbox, gts) {
            None => (0.0, 0.0),
            Some(_) => (f32::from(u8::from(o.is_some_and(|k| first[k] == Some(i)))), 1.0),
        })
        .collect()
}

/// One frame to fit on: its candidates (first-stage scores), the second
/// stage's IoU of each, and its ground truth (same units as the boxes).
pub struct FitFrame<'a> {
    /// Candidates, before any rescoring.
    pub cands: &'a [Detection],
    /// The second stage's IoU of each.
    pub ious: &'a [f32],
    /// Ground truth.
    pub gts: &'a [GtBox],
}

/// Fits the rescoring on `frames` for `classes` classes: binary
/// cross-entropy against whether each candidate overlaps a non-difficult
/// object of its class by IoU ≥ 0.5 (candidates on difficult objects
/// ignored, as [`iou_target`] ignores them) of z plus the MLP's
/// correction, Adam at 2e-3 with a cosine decay over `epochs` passes of
/// batches of 1,024. The offset is left at 0: the caller chooses it.
pub fn fit(frames: &[FitFrame], classes: usize, epochs: usize, seed: u64) -> Result<Relations> {
    let f = BASE_FEATURES + classes;
    let (mut xs, mut ys, mut ws) = (Vec::new(), Vec::new(), Vec::new());
    for fr in frames {
        if fr.cands.len() != fr.ious.len() {
            return Err(Error::Config("every candidate needs the second stage's IoU".into()));
        }
        let feats = features(fr.cands, fr.ious, classes);
        for (y, w) in hit_targets(fr.cands, &feats, fr.gts) {
            ys.push(y);
            ws.push(w);
        }
        xs.extend(feats.into_iter().flatten());
    }
    let n = ys.len();
    if n == 0 || !ys.iter().zip(&ws).any(|(y, w)| *y > 0.0 && *w > 0.0) {
        return Err(Error::Dataset("no candidate on an object to fit the relations rescoring on".into()));
    }
    tch::manual_seed(seed as i64);
    let x = Tensor::from_slice(&xs).view([n as i64, f as i64]);
    let mean = x.mean_dim(0, false, Kind::Float);
    let scale = x.std_dim(0, true, false).clamp_min(1e-3);
    let base = x.select(1, 2);
    let x = (&x - &mean) / &scale;
    let y = Tensor::from_slice(&ys);
    let w = Tensor::from_slice(&ws);
    let vs = nn::VarStore::new(Device::Cpu);
    let root = vs.root();
    let h = HIDDEN as i64;
    let zero = nn::LinearConfig { ws_init: nn::Init::Const(0.0), bs_init: Some(nn::Init::Const(0.0)), bias: true };
    let net = nn::seq()
        .add(nn::linear(&root / "l1", f as i64, h, Default::default()))
        .add_fn(|t| t.relu())
        .add(nn::linear(&root / "l2", h, h, Default::default()))
        .add_fn(|t| t.relu())
        .add(nn::linear(&root / "l3", h, 1, zero));
    let lr = 2e-3;
    let mut opt = nn::Adam::default().build(&vs, lr)?;
    let per_epoch = n.div_ceil(BATCH);
    let total = (epochs.max(1) * per_epoch) as f64;
    let mut order: Vec<i64> = (0..n as i64).collect();
    let mut rng = Rng::new(seed);
    let mut step = 0f64;
    for _ in 0..epochs.max(1) {
        for i in (1..n).rev() {
            order.swap(i, rng.below(i + 1));
        }
        for chunk in order.chunks(BATCH) {
            let idx = Tensor::from_slice(chunk);
            let (xb, yb, wb) = (x.index_select(0, &idx), y.index_select(0, &idx), w.index_select(0, &idx));
            let out = net.forward(&xb).squeeze_dim(1) + base.index_select(0, &idx);
            let bce = out.binary_cross_entropy_with_logits::<Tensor>(&yb, None, None, tch::Reduction::None);
            let loss = (bce * &wb).sum(Kind::Float) / wb.sum(Kind::Float).clamp_min(1.0);
            opt.set_lr(lr * 0.5 * (1.0 + (std::f64::consts::PI * step / total).cos()));
            opt.backward_step(&loss);
            step += 1.0;
        }
    }
    let vars = vs.variables();
    let get = |name: &str| -> Result<Vec<f32>> {
        let t = vars.get(name).ok_or_else(|| Error::Config(format!("no variable {name}")))?;
        Ok(Vec::<f32>::try_from(&t.detach().flatten(0, -1))?)
    };
    let dense = |name: &str, inputs: usize, outputs: usize| -> Result<Dense> {
        Ok(Dense { inputs, outputs, weight: get(&format!("{name}.weight"))?, bias: get(&format!("{name}.bias"))? })
    };
    let rel = Relations {
        classes,
        mean: Vec::<f32>::try_from(&mean)?,
        scale: Vec::<f32>::try_from(&scale)?,
        layers: vec![dense("l1", f, HIDDEN)?, dense("l2", HIDDEN, HIDDEN)?, dense("l3", HIDDEN, 1)?],
        offset: 0.0,
        frames: frames.len(),
        partners: Vec::new(),
    };
    rel.validate(classes)?;
    Ok(rel)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boxes::BBox;

    fn det(class: usize, score: f32, x0: f32, x1: f32) -> Detection {
        Detection { class, score, bbox: BBox { x0, y0: 0.0, x1, y1: 10.0 } }
    }

    /// A box spanning two objects of class 0, the two objects' own boxes,
    /// and a class-1 box on the spanning one.
    fn frame() -> (Vec<Detection>, Vec<f32>) {
        let cands =
            vec![det(0, 0.8, 0.0, 20.0), det(0, 0.5, 0.0, 9.0), det(0, 0.4, 11.0, 20.0), det(1, 0.3, 0.0, 20.0)];
        (cands, vec![0.5, 0.9, 0.9, 0.2])
    }

    #[test]
    fn features_of_a_spanning_box_and_its_neighbours() {
        let (c, q) = frame();
        let f = features(&c, &q, 5);
        assert_eq!(f.len(), 4);
        assert!(f.iter().all(|r| r.len() == BASE_FEATURES + 5));
        let close = |a: f32, b: f32| (a - b).abs() < 1e-3;
        // z = logit s + logit q + 2: 3.386, 4.197, 3.792, -0.234; p = σ(z).
        let (p0, p1, p2, p3) = (0.96729f32, 0.98520f32, 0.97797f32, 0.44178f32);
        assert!(close(f[0][2], 3.3863) && close(f[1][2], 4.1972) && close(f[3][2], -0.2336));
        // The spanning box: both smaller boxes score higher, each IoU 90/200.
        assert!(close(f[0][5], 0.45) && close(f[0][6], 0.0));
        // Both lie inside it (90 of their 90 within, 90 < 0.6 x 200), apart.
        assert!(close(f[0][7], (p1 + p2).ln_1p()) && close(f[0][8], p1) && close(f[0][9], p2));
        assert!(close(f[0][10], 0.0));
        // ... and it contains them.
        assert!(close(f[1][10], p0) && close(f[2][10], p0) && close(f[1][7], 0.0) && close(f[1][9], 0.0));
        // The class-1 box on the same place: a rival of lower z for box 0,
        // one of higher z for box 3.
        assert!(close(f[0][12], p3) && close(f[0][13], 0.0));
        assert!(close(f[3][12], p0) && close(f[3][13], 1.0));
        // No same-class neighbour overlaps a box by IoU > 0.5: no cluster.
        assert!(f.iter().all(|r| close(r[11], 0.0)));
        // All four have p > 0.3; sizes; one-hot.
        assert!(f.iter().all(|r| close(r[14], 5f32.ln())));
        assert!(close(f[1][3], 9f32.ln()) && close(f[1][4], 10f32.ln()));
        assert_eq!(&f[3][BASE_FEATURES..], &[0.0, 1.0, 0.0, 0.0, 0.0]);
    }

    /// An MLP whose correction is z itself: relu(z) - relu(-z).
    fn doubles_z(classes: usize) -> Relations {
        let f = BASE_FEATURES + classes;
        let mut w1 = vec![0f32; 2 * f];
        w1[2] = 1.0;
        w1[f + 2] = -1.0;
        Relations {
            classes,
            mean: vec![0.0; f],
            scale: vec![1.0; f],
            layers: vec![
                Dense { inputs: f, outputs: 2, weight: w1, bias: vec![0.0; 2] },
                Dense { inputs: 2, outputs: 2, weight: vec![1.0, 0.0, 0.0, 1.0], bias: vec![0.0; 2] },
                Dense { inputs: 2, outputs: 1, weight: vec![1.0, -1.0], bias: vec![0.0] },
            ],
            offset: 0.0,
            frames: 0,
            partners: Vec::new(),
        }
    }

    #[test]
    fn the_logit_is_z_plus_the_correction() {
        let r = doubles_z(5);
        r.validate(5).expect("valid");
        let (mut c, q) = frame();
        let z: Vec<f32> = c.iter().zip(&q).map(|(d, &q)| logit(d.score) + logit(q) + 2.0).collect();
        r.rescore(&mut c, &q);
        for (d, z) in c.iter().zip(&z) {
            assert!((d.score - sigmoid(2.0 * z)).abs() < 1e-5, "{} vs {}", d.score, sigmoid(2.0 * z));
        }
        // With no correction (last layer zero) and offset 0: the default
        // scoring, σ(logit s + logit q + 2).
        let mut zero = doubles_z(5);
        zero.layers[2].weight = vec![0.0, 0.0];
        let mut c2 = frame().0;
        zero.rescore_at(&mut c2, &q, 1.0);
        for (d, z) in c2.iter().zip(&z) {
            assert!((d.score - sigmoid(z + 1.0)).abs() < 1e-5);
        }
    }

    #[test]
    fn shapes_that_do_not_fit_are_an_error() {
        let r = doubles_z(5);
        assert!(r.validate(4).is_err());
        let mut bad = r.clone();
        bad.layers[1].weight.pop();
        assert!(bad.validate(5).is_err());
        let mut bad = r;
        bad.offset = f32::NAN;
        assert!(bad.validate(5).is_err());
    }

    #[test]
    fn the_fit_learns_that_boxes_spanning_two_objects_miss() {
        // Every frame: two objects of class 0 side by side, their own boxes
        // (hits) scored below the box spanning both (a miss: IoU 0.45).
        let gts = vec![
            GtBox { class: 0, bbox: BBox { x0: 0.0, y0: 0.0, x1: 9.0, y1: 10.0 }, pixels: 90, difficult: false },
            GtBox { class: 0, bbox: BBox { x0: 11.0, y0: 0.0, x1: 20.0, y1: 10.0 }, pixels: 90, difficult: false },
        ];
        let (c, q) = frame();
        let (c, q) = (c[..3].to_vec(), q[..3].to_vec());
        let frames: Vec<FitFrame> = (0..64).map(|_| FitFrame { cands: &c, ious: &q, gts: &gts }).collect();
        let r = fit(&frames, 5, 200, 7).expect("fit");
        r.validate(5).expect("valid");
        let z = r.logits(&features(&c, &q, 5));
        assert!(z[1] > 0.0 && z[2] > 0.0 && z[0] < 0.0, "logits {z:?}");
    }
}
