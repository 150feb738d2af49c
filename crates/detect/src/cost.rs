//! What the network costs: its convolutions and multiply-adds per pass
//! (recorded from a real forward pass, [`crate::model::record_convs`], so
//! the count follows the network as it is built), and timed passes as
//! detection and training run them. `slamdoom bench detector` puts these
//! next to the same convolutions in PyTorch and the CPU's matrix-multiply
//! rate, which says how far a speed target is from what the arithmetic
//! allows.

use std::time::Instant;

use slamdoom_core::objects::ObjectClass;
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

use crate::Result;
use crate::adamw::{AdamW, FusedAdamW};
use crate::detector::{Detector, DetectorMeta};
use crate::model::{ConvSpec, record_convs};
use crate::train::{TrainConfig, fresh_meta};

/// Frame size of `slamdoom detect dataset`'s default.
const FRAME: [usize; 2] = [320, 240];

/// The description of the detector `slamdoom detect train` builds with
/// `cfg` on frames of the dataset command's default size and the paper's
/// five classes (untrained: a network's speed does not depend on its
/// weights).
pub fn default_meta(cfg: &TrainConfig) -> DetectorMeta {
    let classes = ObjectClass::ALL.iter().map(|c| c.name().to_string()).collect();
    fresh_meta(cfg, classes, FRAME[0], FRAME[1])
}

/// Random input bytes for `batch` images of the detector's planes at
/// `width` x `height`.
fn input(det: &Detector, batch: i64, [width, height]: [usize; 2]) -> Tensor {
    let c = det.meta.in_channels() as i64;
    Tensor::randint(256, [batch, c, height as i64, width as i64], (Kind::Uint8, det.vs.device()))
}

/// The detector's input size at detection.
fn detection_size(det: &Detector) -> [usize; 2] {
    det.input_size()
}

/// The convolutions of one inference pass (as detection runs it: batch
/// norms folded, no gradients) over `batch` inputs at the detection size;
/// the flip test is a batch of 2.
pub fn inference_convs(det: &Detector, batch: i64) -> Vec<ConvSpec> {
    let x = input(det, batch, detection_size(det));
    record_convs(|| tch::no_grad(|| det.net.forward(&x, false))).1
}

/// The convolutions of one training forward pass over `batch` inputs of
/// `size` (training runs crops, `TrainConfig::crop`).
pub fn training_convs(det: &Detector, batch: i64, size: [usize; 2]) -> Vec<ConvSpec> {
    let x = input(det, batch, size);
    record_convs(|| tch::no_grad(|| det.net.forward(&x, true))).1
}

/// Sum of the multiply-adds of `convs`.
pub fn multiply_adds(convs: &[ConvSpec]) -> u64 {
    convs.iter().map(ConvSpec::multiply_adds).sum()
}

/// Median of `v` (NaN when empty).
fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median ms of `iters` inference passes of the network over `batch`
/// inputs at the detection size (after 3 untimed ones): the network alone,
/// as [`Detector::detect`] runs it (without the resampling, the decoding
/// and the second stage).
pub fn time_inference(det: &Detector, batch: i64, iters: usize) -> f64 {
    let x = input(det, batch, detection_size(det));
    let mut v = Vec::with_capacity(iters);
    for i in 0..iters + 3 {
        let t0 = Instant::now();
        let out = tch::no_grad(|| det.net.forward(&x, false));
        // Reading one value waits for the pass (a no-op on the CPU,
        // where tch runs synchronously; it keeps a GPU honest).
        let _ = out.heatmap.double_value(&[0, 0, 0, 0]);
        if i >= 3 {
            v.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    median(&mut v)
}

/// Median ms of `iters` training steps (after 2 untimed ones) of the
/// network alone: a forward pass in training mode over `batch` inputs of
/// `size`, the backward pass of a loss summing every output, and an AdamW
/// step, which is the network's part of one `detect train` iteration (the
/// trainer adds augmentation, targets and the losses' own arithmetic).
/// Changes the detector's weights: time a throwaway one.
pub fn time_training_step(det: &Detector, batch: i64, size: [usize; 2], iters: usize) -> Result<f64> {
    let mut opt = AdamW::new(&det.vs, 1e-4, 0.01)?;
    let x = input(det, batch, size);
    let mut v = Vec::with_capacity(iters);
    for i in 0..iters + 2 {
        let t0 = Instant::now();
        let out = det.net.forward(&x, true);
        let mut loss = out.heatmap.sum(Kind::Float) + out.size.sum(Kind::Float) + out.offset.sum(Kind::Float);
        if let Some(q) = &out.quality {
            loss += q.sum(Kind::Float);
        }
        opt.backward_step(&(loss * 1e-6))?;
        if i >= 2 {
            v.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok(median(&mut v))
}

/// Median ms of one AdamW step over `det`'s trainable variables (the
/// gradients fixed, random): the fused optimiser training uses, then
/// libtorch's (tch's `nn::AdamW`), alternating `iters` times each.
pub fn time_optimizer_steps(det: &Detector, iters: usize) -> Result<(f64, f64)> {
    let vars = det.vs.trainable_variables();
    // Gradients in `.grad`, where libtorch's optimiser reads them.
    let loss = vars
        .iter()
        .map(|v| (v * v.randn_like()).sum(Kind::Float))
        .fold(Tensor::zeros([], (Kind::Float, Device::Cpu)), |a, b| a + b);
    loss.backward();
    let grads: Vec<Tensor> = vars.iter().map(|v| v.grad()).collect();
    let mut fused = FusedAdamW::new(vars, 1e-9, 0.01)?;
    let mut torch = nn::AdamW { wd: 0.01, ..Default::default() }.build(&det.vs, 1e-9)?;
    let (mut a, mut b) = (Vec::with_capacity(iters), Vec::with_capacity(iters));
    for i in 0..iters + 2 {
        let t0 = Instant::now();
        fused.step_with(&grads)?;
        let t1 = Instant::now();
        torch.step();
        if i >= 2 {
            a.push((t1 - t0).as_secs_f64() * 1e3);
            b.push(t1.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok((median(&mut a), median(&mut b)))
}

/// A fresh detector of `meta` on the CPU with its batch norms folded, as
/// [`Detector::load`] leaves a checkpoint.
pub fn fresh_detector(meta: DetectorMeta) -> Result<Detector> {
    let mut d = Detector::new(meta, Device::Cpu)?;
    d.net.fuse();
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_known_convolution_counts_its_multiply_adds() {
        // 3 -> 16 channels, 3x3 at stride 2 on 8x8: 16 x 4 x 4 outputs of
        // 3 x 3 x 3 products each.
        let spec = ConvSpec {
            input: [1, 3, 8, 8],
            weight: [16, 3, 3, 3],
            output: [1, 16, 4, 4],
            stride: 2,
            padding: 1,
            dilation: 1,
            groups: 1,
            bias: false,
        };
        assert_eq!(spec.multiply_adds(), 16 * 4 * 4 * 27);
        // A depthwise 3x3 over 8 channels: one input channel per output.
        let dw =
            ConvSpec { input: [1, 8, 4, 4], weight: [8, 1, 3, 3], output: [1, 8, 4, 4], groups: 8, ..spec.clone() };
        assert_eq!(dw.multiply_adds(), 8 * 16 * 9);
    }

    #[test]
    fn the_count_follows_the_network_and_its_input() {
        let cfg = TrainConfig::default();
        let det = fresh_detector(default_meta(&cfg)).expect("default detector");
        let one = inference_convs(&det, 1);
        let two = inference_convs(&det, 2);
        assert!(!one.is_empty());
        assert_eq!(one.len(), two.len());
        // A batch of two costs twice one.
        assert_eq!(multiply_adds(&two), 2 * multiply_adds(&one));
        // The first layer reads the input planes (RGB-D by default) at the
        // detection size, stride 2, and makes 16 x 1.5 = 24 channels.
        let c2 = &one[0];
        assert_eq!(c2.input, [1, det.meta.in_channels() as i64, 168, 224]);
        assert_eq!(c2.weight, [24, det.meta.in_channels() as i64, 3, 3]);
        assert_eq!(c2.output, [1, 24, 84, 112]);
        assert_eq!(c2.multiply_adds(), 24 * 84 * 112 * 4 * 9);
        // Fully convolutional: half the width and height, a quarter of the
        // work (on sizes every stride divides: 168 rows make 10.5 at
        // stride 16, padded to 11).
        let train = training_convs(&det, 1, [128, 96]);
        let train_full = training_convs(&det, 1, [256, 192]);
        let (small, full) = (multiply_adds(&train), multiply_adds(&train_full));
        assert_eq!(small * 4, full, "{small} x 4 != {full}");
        // Training runs the layers inference runs.
        assert_eq!(train_full.len(), one.len());
    }

    #[test]
    fn the_module_docs_count_is_the_width_1_network_at_160x120() {
        // lib.rs and model.rs say ~115 M multiply-adds for the width-1
        // RGB network at 160x120 without the context block and quality head.
        let cfg = TrainConfig {
            width: 1.0,
            input: None,
            crop: None,
            context: false,
            depth: false,
            quality_weight: 0.0,
            ..TrainConfig::default()
        };
        let det = fresh_detector(default_meta(&cfg)).expect("width-1 detector");
        assert_eq!(detection_size(&det), [160, 120]);
        let m = multiply_adds(&inference_convs(&det, 1)) as f64 / 1e6;
        assert!((105.0..125.0).contains(&m), "{m} M multiply-adds");
    }
}
