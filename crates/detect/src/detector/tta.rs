//! Test-time augmentation: the input sizes a detector detects at (its own,
//! and a multi-scale test's further ones, each with its resampler) and
//! the flip test (the frame and its mirror in one batch of two).

use tch::Tensor;

use crate::dataset::AreaResize;
use crate::error::Result;
use crate::model::{CenterNet, Outputs};

use super::meta::DetectorMeta;

/// One input size a detector detects at.
pub(super) struct InputSize {
    /// Input width.
    pub(super) w: usize,
    /// Input height.
    pub(super) h: usize,
    /// Frame pixels per output cell at this size.
    pub(super) cell: f32,
    /// The resampler of the frames to this size (`None`: averaged down by
    /// the detector's factor).
    pub(super) resize: Option<AreaResize>,
}

impl InputSize {
    /// The detector `meta` describes at input size `input` (area-resampled;
    /// `None`: the size it was trained for). Fails on a size the network
    /// cannot take.
    pub(super) fn of(meta: &DetectorMeta, input: Option<[usize; 2]>) -> Result<Self> {
        let at = DetectorMeta { input: input.or(meta.input), ..meta.clone() };
        at.validate()?;
        Ok(Self { w: at.input_width(), h: at.input_height(), cell: at.cell(), resize: at.resizer() })
    }
}

/// The network's outputs for a batch of one image `x`, with the flip test
/// when `flip_test` is on (the image and its mirror in one batch of two,
/// merged by [`Outputs::merge_flipped`]); no gradients.
pub(super) fn forward(net: &CenterNet, x: &Tensor, flip_test: bool) -> Outputs {
    tch::no_grad(|| {
        if flip_test {
            net.forward(&Tensor::cat(&[x, &x.flip([3])], 0), false).merge_flipped()
        } else {
            net.forward(x, false)
        }
    })
}

#[cfg(test)]
mod tests {
    use tch::Device;

    use super::super::tests::{frame, meta};
    use super::super::{DetectOptions, Detector};

    #[test]
    fn a_multi_scale_test_pools_the_candidates_of_every_size() {
        let mut det = Detector::new(meta(), Device::Cpu).expect("a detector");
        let (w, h, rgb) = (64, 48, frame());
        let cands = |d: &mut Detector| d.scored_candidates(&rgb, None, w, h, 30, 0.0, false).expect("candidates").dets;
        let own = cands(&mut det);
        det.configure(DetectOptions { extra_sizes: vec![[64, 48]], ..DetectOptions::default() }).expect("a size");
        assert_eq!(det.options().extra_sizes, vec![[64, 48]]);
        let pooled = cands(&mut det);
        assert_eq!(det.input_size(), [32, 24], "the detector's own size");
        det.configure(DetectOptions { input: Some([64, 48]), ..DetectOptions::default() }).expect("the frame size");
        let other = cands(&mut det);
        assert!(!own.is_empty() && !other.is_empty());
        assert_ne!(own, other, "the two sizes see different boxes");
        assert_eq!(pooled.len(), own.len() + other.len());
        assert_eq!(&pooled[..own.len()], own.as_slice(), "the own size's candidates first");
        assert_eq!(&pooled[own.len()..], other.as_slice(), "then the further size's");
    }

    #[test]
    fn a_multi_scale_test_refuses_sizes_the_frames_do_not_fit() {
        let mut det = Detector::new(meta(), Device::Cpu).expect("a detector");
        let with = |sizes: &[[usize; 2]]| DetectOptions { extra_sizes: sizes.to_vec(), ..DetectOptions::default() };
        det.configure(with(&[[64, 48]])).expect("a further size");
        assert!(det.configure(with(&[[32, 32]])).is_err(), "another aspect ratio");
        assert!(det.configure(with(&[[128, 96]])).is_err(), "larger than the frames");
        assert_eq!(det.options().extra_sizes, vec![[64, 48]], "nothing changed");
    }
}
