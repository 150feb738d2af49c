//! A second stage: each candidate box rescored by the features inside it
//! (a small RoI head, as Fast R-CNN's, on the detector's top pyramid
//! level).
//!
//! Why: with the quality head, the default detector loses 1,099 of the
//! objects of its 4,887 held-out frames (score ≥ 0.3) to a box spanning
//! them and a neighbour of their class, and 961 of those have a correct
//! box too, ranked lower (median score 0.19; `studies/detect_merge_rescue.py`
//! on its `slamdoom detect eval --dump`, `results/detect-merge-rescue.json`). A cell's quality logit is read at one cell; this
//! head reads a 5x5 grid of bilinear samples spread over the whole box
//! (enlarged by a quarter, so its edges show), and a box spanning two
//! objects shows both. It predicts, per class, the IoU the box has with
//! the best object of that class (as IoU-Net, Jiang et al. 2018), and a
//! detection's score is multiplied by that IoU to a power.
//!
//! Measured on the default detector's 4,887 held-out frames, with a head
//! that also regressed four edge corrections (L1 to the assigned object,
//! IoU targets of the corrected box; 3,000 iterations): moving the edges
//! lowered map50 from 0.8958 to 0.8896 (the detector's GIoU-trained boxes
//! are finer than a 5x5 grid of stride-4 features), so the head scores
//! boxes and leaves them where they are.
//!
//! Measured without gain and removed (`results/detect.md`): the head also
//! reading an 8x8 grid of samples of the network's input image over the
//! box (`results/detect-roi-pixels.json`, and 0.9302 against 0.9314 held
//! out with a 5,000-iteration stage, `results/detect-roi-length-zen5.json`),
//! and learning whether a box's IoU reaches 0.5 instead of the IoU
//! (`results/detect-roi-target-screen.json`: map50 0.7067 against 0.7071).
//!
//! It is trained after the detector, on its candidates, with the detector
//! frozen (see [`crate::roi_train`]), so one detector's map50 with and
//! without it compares the same boxes.

use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Kind, Tensor};

use crate::ap::Detection;
use crate::boxes::{BBox, GtBox};
use crate::error::{Error, Result};

/// Samples per side of a box's grid.
pub const SIDE: i64 = 5;
/// The sampled span around a box, relative to its size.
pub const CONTEXT: f32 = 1.25;
/// Channels the features are reduced to (1x1 convolution) before sampling.
const REDUCED: i64 = 32;
/// Width of the two hidden layers.
const HIDDEN: i64 = 192;
/// A candidate overlapping a difficult object of its class by at least
/// this IoU, and more than any other object of its class, is ignored.
pub const IGNORE_IOU: f32 = 0.3;

/// One box for the head: its image in the batch, class, and extent in
/// output cells.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoiBox {
    /// Image index in the feature batch.
    pub image: usize,
    /// Class index.
    pub class: usize,
    /// Box in output cells.
    pub bbox: BBox,
}

/// What the head says about a batch of boxes.
#[derive(Debug)]
pub struct RoiOutputs {
    /// IoU logits per class `[N, classes]`: the IoU the box is expected to
    /// have with the best object of that class.
    pub iou: Tensor,
}

impl RoiOutputs {
    /// Each box's IoU logit for its own class, `[N, 1]`.
    pub fn own_class(&self, boxes: &[RoiBox]) -> Tensor {
        let classes: Vec<i64> = boxes.iter().map(|b| b.class as i64).collect();
        let idx = Tensor::from_slice(&classes).view([boxes.len() as i64, 1]).to_device(self.iou.device());
        self.iou.gather(1, &idx, false)
    }
}

/// The head: 1x1 reduction, sampling, two hidden layers, outputs.
#[derive(Debug)]
pub struct RoiHead {
    reduce: nn::Conv2D,
    fc1: nn::Linear,
    fc2: nn::Linear,
    out: nn::Linear,
}

impl RoiHead {
    /// A head under `p` reading `features` channels, for `classes`
    /// classes. Its outputs start at zero: IoU 0.5 for every box.
    pub fn new(p: &nn::Path, features: i64, classes: i64) -> Self {
        let zero = nn::LinearConfig { ws_init: nn::Init::Const(0.0), bs_init: Some(nn::Init::Const(0.0)), bias: true };
        let inputs = REDUCED * SIDE * SIDE + 2;
        Self {
            reduce: nn::conv2d(p / "reduce", features, REDUCED, 1, Default::default()),
            fc1: nn::linear(p / "fc1", inputs, HIDDEN, Default::default()),
            fc2: nn::linear(p / "fc2", HIDDEN, HIDDEN, Default::default()),
            out: nn::linear(p / "out", HIDDEN, classes, zero),
        }
    }

    /// The head's outputs for `boxes` on `features` `[B, F, H, W]`, in
    /// the boxes' order.
    ///
    /// It computes in the features' precision: f32, or bf16 as a bf16
    /// network hands them over, with the convolution and the hidden layers
    /// in bf16 (the f32 weights cast at use, as the network's own) and the
    /// sampling and the outputs in f32. In bf16 a second-stage training
    /// iteration (16 frames, the frozen detector's pass included) took
    /// 38.5 ms instead of 43.7 (415 against 366 frames/s, the same day),
    /// and map50 moved by at most 0.0004 on two detectors
    /// (`results/detect-adamw-roi-bf16-zen5.json`).
    pub fn forward(&self, features: &Tensor, boxes: &[RoiBox]) -> RoiOutputs {
        let kind = features.kind();
        let at = |t: &Tensor| t.to_kind(kind);
        let bias = |b: &Option<Tensor>| b.as_ref().map(at);
        let r = &self.reduce;
        // Laid out as NCHW before the ReLU, as the sampler's gradient
        // arrives: the ReLU's backward pass over a channels-last map with
        // an NCHW gradient took ~3 ms at 16 frames, 0.1 ms with both alike
        // (the same head in PyTorch, `torch.profiler`).
        let reduced = features
            .conv2d(&at(&r.ws), bias(&r.bs).as_ref(), [1, 1], [0, 0], [1, 1], 1) // `nn::conv2d`'s defaults
            .contiguous()
            .relu()
            .to_kind(Kind::Float);
        let mut parts = vec![sample(&reduced, boxes, SIDE)];
        let dev = features.device();
        let sizes: Vec<f32> =
            boxes.iter().flat_map(|b| [b.bbox.width().max(0.25).ln(), b.bbox.height().max(0.25).ln()]).collect();
        parts.push(Tensor::from_slice(&sizes).view([boxes.len() as i64, 2]).to_device(dev));
        let x = Tensor::cat(&parts, 1).to_kind(kind);
        // `nn::Linear`'s own operation, on the weights cast.
        let linear = |l: &nn::Linear, x: &Tensor| x.linear(&at(&l.ws), bias(&l.bs).as_ref());
        let hidden = linear(&self.fc2, &linear(&self.fc1, &x).relu()).relu();
        RoiOutputs { iou: linear(&self.out, &hidden).to_kind(Kind::Float) }
    }
}

/// Bilinear samples of `features` `[B, C, H, W]` on each box's
/// `side` x `side` grid (cell centres of the box enlarged by [`CONTEXT`]
/// about its centre; zero outside the map), `[N, C·side²]` in the boxes'
/// order, channel-major; boxes in `features`' cells.
///
/// One sampler call reads the whole batch: each image's boxes in a row of
/// the grid, rows padded to the busiest image's count with points far
/// outside the map (they read zeros and pass no gradient), instead of a
/// call per image; the samples and the gradients are the same bits (a
/// retrained second stage's weights were byte-identical), and the second
/// stage's head, backward pass and step took 14.7 ms instead of 15.7 (one
/// run of each).
pub fn sample(features: &Tensor, boxes: &[RoiBox], side: i64) -> Tensor {
    let s = features.size();
    let (b, c, h, w) = (s[0], s[1], s[2] as f32, s[3] as f32);
    let dev = features.device();
    if boxes.is_empty() {
        return Tensor::zeros([0, c * side * side], (features.kind(), dev));
    }
    // Each box's place in its image's row.
    let mut count = vec![0i64; b.max(0) as usize];
    let rank: Vec<i64> = boxes
        .iter()
        .map(|r| {
            let k = count[r.image];
            count[r.image] += 1;
            k
        })
        .collect();
    let most = count.iter().copied().max().unwrap_or(0);
    let per_box = (side * side * 2) as usize;
    // Outside [-1, 1] by more than a cell: all four corners are padding.
    let mut grid = vec![-3f32; b as usize * most as usize * per_box];
    for (r, &k) in boxes.iter().zip(&rank) {
        let bb = &r.bbox;
        let (cx, cy) = bb.centre();
        let (sw, sh) = (bb.width() * CONTEXT, bb.height() * CONTEXT);
        let at = (r.image * most as usize + k as usize) * per_box;
        let cell = &mut grid[at..at + per_box];
        for i in 0..side {
            let y = cy + sh * ((i as f32 + 0.5) / side as f32 - 0.5);
            for j in 0..side {
                let x = cx + sw * ((j as f32 + 0.5) / side as f32 - 0.5);
                // align_corners = false: -1 and 1 are the map's outer edges.
                let q = 2 * (i * side + j) as usize;
                cell[q] = 2.0 * x / w - 1.0;
                cell[q + 1] = 2.0 * y / h - 1.0;
            }
        }
    }
    let grid = Tensor::from_slice(&grid).view([b, most * side, side, 2]).to_device(dev).to_kind(features.kind());
    let got = features.grid_sampler_2d(&grid, 0, 0, false); // [B, C, most·side, side]
    let rows = got.view([b, c, most, side, side]).permute([0, 2, 1, 3, 4]).reshape([b * most, c * side * side]);
    let pick: Vec<i64> = boxes.iter().zip(&rank).map(|(r, &k)| r.image as i64 * most + k).collect();
    rows.index_select(0, &Tensor::from_slice(&pick).to_device(dev))
}

/// The IoU target of a candidate box `b` of class `class` among the
/// ground truth `gts` (same units): its best IoU with a non-difficult
/// object of its class, or `None` (ignored: neither rewarded nor
/// penalised, as the AP treats it) when it overlaps a difficult object of
/// its class by at least [`IGNORE_IOU`] and more than any other.
pub fn iou_target(class: usize, b: &BBox, gts: &[GtBox]) -> Option<f32> {
    let best = |difficult: bool| {
        gts.iter().filter(|g| g.class == class && g.difficult == difficult).map(|g| b.iou(&g.bbox)).fold(0.0, f32::max)
    };
    let (easy, hard) = (best(false), best(true));
    if hard >= IGNORE_IOU && hard > easy { None } else { Some(easy) }
}

/// The IoU a box must reach with an object to count as found at the
/// evaluation's threshold (AP@0.5).
pub const HIT_IOU: f32 = 0.5;

/// The loss of the head's outputs `out` on `boxes` (in cells) whose images'
/// ground truth (in cells) is `gts`: binary cross-entropy of each box's
/// class logit against its [`iou_target`], averaged over the boxes not
/// ignored. Returns the loss and its value.
pub fn loss(out: &RoiOutputs, boxes: &[RoiBox], gts: &[Vec<GtBox>]) -> (Tensor, f64) {
    let dev = out.iou.device();
    let n = boxes.len() as i64;
    let (mut target, mut weight) = (vec![0f32; boxes.len()], vec![0f32; boxes.len()]);
    for (k, b) in boxes.iter().enumerate() {
        let g = gts.get(b.image).map_or(&[][..], |v| v.as_slice());
        if let Some(t) = iou_target(b.class, &b.bbox, g) {
            (target[k], weight[k]) = (t, 1.0);
        }
    }
    let t = |v: &[f32]| Tensor::from_slice(v).view([n, 1]).to_device(dev);
    let logit = out.own_class(boxes);
    let w = t(&weight);
    let bce = logit.binary_cross_entropy_with_logits::<Tensor>(&t(&target), None, None, tch::Reduction::None);
    let bce = (bce * &w).sum(Kind::Float) / w.sum(Kind::Float).clamp_min(1.0);
    let v = bce.double_value(&[]);
    (bce, v)
}

/// The head's IoU (in 0..1) of each detection in `cands` (boxes in frame
/// pixels, `cell` frame pixels per output cell) of one image whose
/// features are `features` `[1, F, H, W]`, with the object of the
/// detection's own class.
///
/// With the flip test, the features are the image's own: averaging the
/// IoU with the one read at the mirrored box in the mirror image's
/// features made map50 0.9047 against 0.9046 for 2 ms more a detection
/// (the default detector, 4,887 held-out frames), so it is not done.
pub fn ious(head: &RoiHead, features: &Tensor, cands: &[Detection], cell: f32) -> Result<Vec<f32>> {
    if cands.is_empty() {
        return Ok(Vec::new());
    }
    let boxes: Vec<RoiBox> =
        cands.iter().map(|d| RoiBox { image: 0, class: d.class, bbox: d.bbox.scaled(1.0 / cell) }).collect();
    let out = tch::no_grad(|| head.forward(features, &boxes));
    let iou = out.own_class(&boxes).sigmoid().to_device(tch::Device::Cpu);
    let iou = Vec::<f32>::try_from(&iou.flatten(0, -1))?;
    Ok(iou.into_iter().map(|q| q.max(0.0)).collect())
}

/// How the second stage's IoU `q` of a candidate enters its score `s`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoiScore {
    /// `s × q^power` (0: the score is kept): the stage can only lower a
    /// score.
    Power(f64),
    /// `σ(logit s + weight · logit q + offset)`: the odds multiplied by the
    /// stage's odds to the `weight` and by `e^offset`, so a confident stage
    /// raises a score too. The offset leaves the order of the candidates
    /// as it is; it makes Soft-NMS harsher on confident duplicates (a score
    /// near 1 decayed by a factor drops further in the order than a middling
    /// one). Weight 0 and offset 0 keep the score.
    Logit {
        /// Exponent of the stage's odds.
        weight: f64,
        /// Added to the logit.
        offset: f64,
    },
}

impl RoiScore {
    /// The score of a candidate scoring `s` to which the stage gives IoU `q`.
    pub fn apply(&self, s: f32, q: f32) -> f32 {
        match *self {
            RoiScore::Power(0.0) => s,
            RoiScore::Power(p) => s * q.max(0.0).powf(p as f32),
            RoiScore::Logit { weight, offset } if weight == 0.0 && offset == 0.0 => s,
            RoiScore::Logit { weight, offset } => {
                let logit = |p: f32| {
                    let p = f64::from(p).clamp(1e-6, 1.0 - 1e-6);
                    (p / (1.0 - p)).ln()
                };
                (1.0 / (1.0 + (-(logit(s) + weight * logit(q) + offset)).exp())) as f32
            }
        }
    }

    /// Whether scoring needs the stage's IoU at all.
    pub fn uses_iou(&self) -> bool {
        match *self {
            RoiScore::Power(p) => p != 0.0,
            RoiScore::Logit { weight, offset } => weight != 0.0 || offset != 0.0,
        }
    }

    /// Checks that the numbers are finite and the power or weight at least 0.
    pub fn validate(&self) -> Result<()> {
        let ok = match *self {
            RoiScore::Power(p) => p >= 0.0 && p.is_finite(),
            RoiScore::Logit { weight, offset } => weight >= 0.0 && weight.is_finite() && offset.is_finite(),
        };
        if ok {
            Ok(())
        } else {
            Err(Error::Config(format!("second-stage scoring {self:?} (finite, power or weight >= 0)")))
        }
    }
}

/// Rescores each candidate in `cands` by its IoU from [`ious`] as its
/// class's scoring in `scores` (indexed by class) says; a class beyond
/// `scores` keeps its score.
pub fn rescore(cands: &mut [Detection], ious: &[f32], scores: &[RoiScore]) {
    for (c, &q) in cands.iter_mut().zip(ious) {
        if let Some(s) = scores.get(c.class) {
            c.score = s.apply(c.score, q);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;
    use tch::nn::OptimizerConfig;

    fn bb(x0: f32, y0: f32, x1: f32, y1: f32) -> BBox {
        BBox { x0, y0, x1, y1 }
    }

    fn gt(class: usize, b: BBox, difficult: bool) -> GtBox {
        GtBox { class, bbox: b, pixels: 100, difficult }
    }

    #[test]
    fn sampling_reads_the_enlarged_box_at_its_grid_points() {
        // Channel 0 holds each cell's column, channel 1 its row, on a 6 x
        // 10 map: bilinear sampling at continuous x reads x - 0.5 (cell c's
        // centre is at c + 0.5).
        let (h, w) = (6, 10);
        let col = Tensor::arange(w, (Kind::Float, Device::Cpu)).view([1, 1, 1, w]).expand([1, 1, h, w], false);
        let row = Tensor::arange(h, (Kind::Float, Device::Cpu)).view([1, 1, h, 1]).expand([1, 1, h, w], false);
        let f = Tensor::cat(&[col, row], 1).contiguous();
        // Box x 2..6 (centre 4, 5 cells wide enlarged), y 1..5 (centre 3):
        // grid x = 2, 3, 4, 5, 6 and y = 1, 2, 3, 4, 5.
        let b = RoiBox { image: 0, class: 0, bbox: bb(2.0, 1.0, 6.0, 5.0) };
        let s = sample(&f, &[b], SIDE);
        assert_eq!(s.size(), vec![1, 2 * SIDE * SIDE]);
        let v = Vec::<f32>::try_from(&s.flatten(0, -1)).expect("values");
        let xs: Vec<f32> = v[..5].to_vec();
        assert!(xs.iter().zip([1.5, 2.5, 3.5, 4.5, 5.5]).all(|(a, b)| (a - b).abs() < 1e-5), "{xs:?}");
        let ys: Vec<f32> = (0..5).map(|i| v[25 + 5 * i]).collect();
        assert!(ys.iter().zip([0.5, 1.5, 2.5, 3.5, 4.5]).all(|(a, b)| (a - b).abs() < 1e-5), "{ys:?}");
        // Two images, boxes out of image order: each row is its own box.
        let f2 = Tensor::cat(&[&f, &(&f + 100.0)], 0);
        let corner = RoiBox { image: 1, class: 0, bbox: bb(0.0, 0.0, 2.0, 2.0) };
        let in_second = RoiBox { image: 1, ..b };
        let s2 = sample(&f2, &[in_second, b, corner], SIDE);
        let first = |k: i64| s2.get(k).double_value(&[0]);
        assert!((first(0) - 101.5).abs() < 1e-4 && (first(1) - 1.5).abs() < 1e-4, "{} {}", first(0), first(1));
        // Box 0..2 enlarged: its first sample is at the map's corner (0, 0),
        // between cell (0, 0) (value 100) and three zero-padded cells.
        assert!((first(2) - 25.0).abs() < 1e-4, "{}", first(2));
    }

    #[test]
    fn iou_targets_count_as_the_ap_does() {
        let gts = vec![gt(0, bb(0.0, 0.0, 10.0, 10.0), false), gt(0, bb(20.0, 0.0, 30.0, 10.0), true)];
        // On the first object: its IoU (90 / 110).
        let t = iou_target(0, &bb(1.0, 0.0, 11.0, 10.0), &gts).expect("a target");
        assert!((t - 90.0 / 110.0).abs() < 1e-6, "{t}");
        // On the difficult one: ignored.
        assert_eq!(iou_target(0, &bb(20.0, 0.0, 29.0, 10.0), &gts), None);
        // Another class, or nowhere near: 0.
        assert_eq!(iou_target(1, &bb(1.0, 0.0, 11.0, 10.0), &gts), Some(0.0));
        assert_eq!(iou_target(0, &bb(50.0, 50.0, 60.0, 60.0), &gts), Some(0.0));
        // Between both, nearer the object (IoU 1/3 against 1/7 with the
        // difficult one): the object's IoU.
        let t = iou_target(0, &bb(5.0, 0.0, 15.0, 10.0), &gts).expect("a target");
        assert!((t - 1.0 / 3.0).abs() < 1e-6, "{t}");
    }

    #[test]
    fn a_head_handed_bf16_features_computes_in_bf16_and_answers_in_f32() {
        tch::manual_seed(5);
        let vs = nn::VarStore::new(Device::Cpu);
        let head = RoiHead::new(&vs.root(), 8, 2);
        // Outputs away from the zero they start at.
        tch::no_grad(|| head.out.ws.shallow_clone().copy_(&head.out.ws.randn_like()));
        let f = Tensor::randn([2, 8, 6, 10], (Kind::Float, Device::Cpu)).to_kind(Kind::BFloat16);
        let boxes = [
            RoiBox { image: 1, class: 0, bbox: bb(1.0, 1.0, 5.0, 4.0) },
            RoiBox { image: 0, class: 1, bbox: bb(3.0, 2.0, 8.0, 5.0) },
        ];
        let wide = head.forward(&f.to_kind(Kind::Float), &boxes).iou;
        let narrow = head.forward(&f, &boxes).iou;
        assert_eq!(narrow.kind(), Kind::Float, "the outputs are f32 either way");
        let diff = (&wide - &narrow).abs().max().double_value(&[]);
        let scale = wide.abs().max().double_value(&[]);
        assert!(diff > 0.0, "bf16 arithmetic rounds differently from f32");
        assert!(diff < 0.05 * scale.max(1.0), "bf16 and f32 agree to bf16's precision: {diff} of {scale}");
    }

    #[test]
    fn a_fresh_head_says_half_and_its_loss_is_the_cross_entropy() {
        let vs = nn::VarStore::new(Device::Cpu);
        let head = RoiHead::new(&vs.root(), 8, 2);
        let f = Tensor::randn([1, 8, 6, 10], (Kind::Float, Device::Cpu));
        let boxes = [
            RoiBox { image: 0, class: 0, bbox: bb(1.0, 1.0, 5.0, 5.0) },
            RoiBox { image: 0, class: 1, bbox: bb(1.0, 1.0, 5.0, 5.0) },
        ];
        let out = head.forward(&f, &boxes);
        assert_eq!(out.iou.size(), vec![2, 2]);
        assert!(out.iou.abs().max().double_value(&[]) == 0.0, "zero-initialised outputs");
        // Box 0 is exact on its object (target 1), box 1's class has none
        // (target 0): both at logit 0, each costs ln 2.
        let gts = vec![vec![gt(0, bb(1.0, 1.0, 5.0, 5.0), false)]];
        let (_, bce) = loss(&out, &boxes, &gts);
        assert!((bce - std::f64::consts::LN_2).abs() < 1e-5, "{bce}");
        // Half its object (IoU 0.5): -(0.5 ln 0.5 + 0.5 ln 0.5) = ln 2 too;
        // at logit 0 any target costs ln 2, so train one step and check
        // that the exact box's IoU rises and the wrong class's falls.
        let mut opt = tch::nn::Adam::default().build(&vs, 1e-2).expect("optimiser");
        for _ in 0..20 {
            let (l, _) = loss(&head.forward(&f, &boxes), &boxes, &gts);
            opt.backward_step(&l);
        }
        let p = head.forward(&f, &boxes).iou.sigmoid();
        assert!(p.double_value(&[0, 0]) > 0.6 && p.double_value(&[1, 1]) < 0.4, "{p}");
        // Applied: scores times the IoU (the fresh head's 0.5).
        let fresh = RoiHead::new(&nn::VarStore::new(Device::Cpu).root(), 8, 2);
        let mut dets = vec![Detection { class: 0, score: 0.8, bbox: bb(4.0, 4.0, 20.0, 20.0) }];
        let q = ious(&fresh, &f, &dets, 4.0).expect("ious");
        assert_eq!(q, vec![0.5]);
        rescore(&mut dets, &q, &[RoiScore::Power(1.0)]);
        assert!((dets[0].score - 0.4).abs() < 1e-6 && dets[0].bbox == bb(4.0, 4.0, 20.0, 20.0), "{dets:?}");
        rescore(&mut dets, &q, &[RoiScore::Power(0.0)]);
        assert!((dets[0].score - 0.4).abs() < 1e-6, "power 0 keeps the score");
        // Each class its own scoring.
        let mut two = vec![dets[0], Detection { class: 1, ..dets[0] }];
        rescore(&mut two, &[0.5, 0.25], &[RoiScore::Power(2.0), RoiScore::Power(0.5)]);
        assert!((two[0].score - 0.1).abs() < 1e-6 && (two[1].score - 0.2).abs() < 1e-6, "{two:?}");
    }

    #[test]
    fn logit_scoring_multiplies_the_odds() {
        let logit = |w, o| RoiScore::Logit { weight: w, offset: o };
        // s = 0.2 (odds 1/4), q = 0.8 (odds 4): odds 1 -> 0.5; with offset
        // ln 3: odds 3 -> 0.75; weight 2: odds 4 -> 0.8.
        assert!((logit(1.0, 0.0).apply(0.2, 0.8) - 0.5).abs() < 1e-6);
        assert!((logit(1.0, 3f64.ln()).apply(0.2, 0.8) - 0.75).abs() < 1e-6);
        assert!((logit(2.0, 0.0).apply(0.2, 0.8) - 0.8).abs() < 1e-6);
        // A confident stage raises a score; weight and offset 0 keep it.
        assert!(logit(1.0, 2.0).apply(0.3, 0.7) > 0.3);
        assert_eq!(logit(0.0, 0.0).apply(0.3, 0.7), 0.3);
        assert!(!logit(0.0, 0.0).uses_iou() && logit(0.0, 1.0).uses_iou() && !RoiScore::Power(0.0).uses_iou());
        // The offset keeps the order: a higher logit sum stays higher.
        let (a, b) = (logit(1.0, 0.0).apply(0.6, 0.5), logit(1.0, 0.0).apply(0.3, 0.7));
        let (a2, b2) = (logit(1.0, 2.0).apply(0.6, 0.5), logit(1.0, 2.0).apply(0.3, 0.7));
        assert_eq!(a > b, a2 > b2);
        // Saturated inputs stay finite.
        assert!((logit(1.0, 2.0).apply(1.0, 1.0) - 1.0).abs() < 1e-5 && logit(1.0, 2.0).apply(0.0, 0.0) < 1e-5);
        assert!(RoiScore::Power(-1.0).validate().is_err() && logit(1.0, f64::NAN).validate().is_err());
        assert!(logit(1.0, -2.0).validate().is_ok());
    }
}
