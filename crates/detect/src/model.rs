//! The network: a small CenterNet-style detector (Zhou et al. 2019,
//! "Objects as Points").
//!
//! ```text
//! input 3 x H x W (4 planes with the depth buffer, the default; any
//!   multiple of 8; 224x168 at detection and 160x120 training crops by
//!   default), bytes scaled to [-0.5, 0.5]
//! C2  conv3x3/2 16                      H/2
//! C4  conv3x3/2 32, conv3x3 32          H/4
//! C8  conv3x3/2 64, conv3x3 64          H/8
//! C16 conv3x3/2 128, conv3x3 128        H/16
//!     (+ conv3x3 dilation 2 128, added: the context block, on by default)
//! P8  = conv3x3 64 (up(1x1 C16) + 1x1 C8)
//! P4  = conv3x3 48 (up(1x1 P8) + 1x1 C4)
//! head conv3x3 48 -> 1x1: 5 class heatmaps, 2 sizes, 2 centre offsets (H/4)
//!      (+ 1x1: 5 box-quality logits, the quality head, on by default)
//!      (option `box_head`: a second conv3x3 48 on P4 feeds the sizes,
//!      offsets and quality, the first one the heatmaps alone)
//! ```
//! Every conv is followed by batch norm and ReLU (the 1x1 laterals and the
//! final 1x1 outputs excepted). At width 1 (the channels above) about
//! 0.39 M parameters and ~115 M multiply-adds at 160x120; the default width
//! 1.5 multiplies every channel count by 1.5 (with the context block,
//! the quality head and the depth plane: 573 M multiply-adds a pass at
//! 224x168, as [`crate::cost`] counts them from a forward pass).
//!
//! Measured without gain and removed (`results/detect.md`): a
//! space-to-depth input and a full-resolution stem on it, output stride 2
//! (a P2 level), depthwise separable stride-1 layers, ln(size) regression
//! and an auxiliary segmentation head.

use serde::Serialize;
use tch::nn::{self, ModuleT};
use tch::{Kind, Tensor};

/// Output stride of the heatmaps relative to the input: input pixels per
/// output cell.
pub const STRIDE: i64 = 4;

/// Heatmap logit bias at initialisation: sigmoid = 0.1, CenterNet's prior,
/// so that the focal loss starts from few confident background errors.
const PRIOR_BIAS: f64 = -2.19;

/// Image bytes (u8, or float in [0, 255]) as the network reads them: f32 in
/// [-0.5, 0.5].
pub fn input_scale(x: &Tensor) -> Tensor {
    x.to_kind(Kind::Float) / 255.0 - 0.5
}

/// The same NCHW tensor with NHWC strides (PyTorch's `channels_last`):
/// oneDNN's CPU convolutions run ~30% faster on it (measured on this
/// network: a training step 637 -> 455 ms, batch-1 inference 8.5 -> 7.5 ms
/// on one core, in PyTorch). tch has no memory-format API; a permute to
/// NHWC, made contiguous, and permuted back gives that layout.
pub fn channels_last(t: &Tensor) -> Tensor {
    t.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// Moves every 4-D variable (convolution weights) of `vs` to channels-last.
pub fn weights_channels_last(vs: &nn::VarStore) {
    for (_, mut v) in vs.variables() {
        if v.dim() == 4 {
            tch::no_grad(|| v.set_data(&channels_last(&v)));
        }
    }
}

/// One convolution the network ran, as [`record_convs`] saw it: enough to
/// count its multiply-adds and to run the same convolution elsewhere (the
/// PyTorch reference of `slamdoom bench detector`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ConvSpec {
    /// Input shape, NCHW.
    pub input: [i64; 4],
    /// Weight shape: output channels, input channels per group, kernel
    /// height, kernel width.
    pub weight: [i64; 4],
    /// Output shape, NCHW.
    pub output: [i64; 4],
    /// Stride (both axes).
    pub stride: i64,
    /// Zero padding (both axes).
    pub padding: i64,
    /// Dilation (both axes).
    pub dilation: i64,
    /// Groups (the input channels for a depthwise convolution).
    pub groups: i64,
    /// Whether the convolution adds a bias.
    pub bias: bool,
}

impl ConvSpec {
    /// Multiply-adds: every output element sums input channels per group
    /// x kernel height x kernel width products.
    pub fn multiply_adds(&self) -> u64 {
        let out: i64 = self.output.iter().product();
        let per: i64 = self.weight[1..].iter().product();
        (out * per) as u64
    }
}

thread_local! {
    /// The convolutions of this thread's forward passes while
    /// [`record_convs`] runs (`None`: not recording, the usual case).
    static RECORDED: std::cell::RefCell<Option<Vec<ConvSpec>>> = const { std::cell::RefCell::new(None) };
}

/// Runs `f` and returns, beside its result, every convolution the
/// network's forward passes ran on this thread meanwhile, in order.
pub fn record_convs<R>(f: impl FnOnce() -> R) -> (R, Vec<ConvSpec>) {
    let before = RECORDED.with(|r| r.replace(Some(Vec::new())));
    let out = f();
    let specs = RECORDED.with(|r| r.replace(before)).unwrap_or_default();
    (out, specs)
}

/// Shape of a 4-d tensor as an array (zeros for another rank).
fn shape4(t: &Tensor) -> [i64; 4] {
    t.size().try_into().unwrap_or([0; 4])
}

/// Every convolution of the network goes through here, so that
/// [`record_convs`] sees it.
#[allow(clippy::too_many_arguments)]
fn conv(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    stride: [i64; 2],
    padding: [i64; 2],
    dilation: [i64; 2],
    groups: i64,
) -> Tensor {
    let y = x.conv2d(w, b, stride, padding, dilation, groups);
    RECORDED.with(|r| {
        if let Some(v) = r.borrow_mut().as_mut() {
            v.push(ConvSpec {
                input: shape4(x),
                weight: shape4(w),
                output: shape4(&y),
                stride: stride[0],
                padding: padding[0],
                dilation: dilation[0],
                groups,
                bias: b.is_some(),
            });
        }
    });
    y
}

#[derive(Debug)]
struct ConvBn {
    conv: nn::Conv2D,
    bn: nn::BatchNorm,
    stride: i64,
    /// Dilation of the 3x3 convolution, and its padding (which keeps the
    /// size at stride 1).
    dilation: i64,
    /// Inference weights and bias with the batch norm folded in.
    fused: Option<(Tensor, Tensor)>,
}

impl ConvBn {
    fn new(p: &nn::Path, i: i64, o: i64, stride: i64) -> Self {
        Self::dilated(p, i, o, stride, 1)
    }

    /// A 3x3 convolution with holes of `dilation` (padded to keep the size).
    fn dilated(p: &nn::Path, i: i64, o: i64, stride: i64, dilation: i64) -> Self {
        let cfg = nn::ConvConfig { stride, padding: dilation, dilation, bias: false, ..Default::default() };
        Self {
            conv: nn::conv2d(p / "conv", i, o, 3, cfg),
            bn: nn::batch_norm2d(p / "bn", o, Default::default()),
            stride,
            dilation,
            fused: None,
        }
    }

    /// `x` in f32 or bf16; the convolution computes in `x`'s type (the
    /// weights cast to it), the batch norm keeps f32 statistics either way.
    fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        let (s, d) = ([self.stride; 2], [self.dilation; 2]);
        match (&self.fused, train) {
            (Some((w, b)), false) => conv(x, &w.to_kind(x.kind()), Some(&b.to_kind(x.kind())), s, d, d, 1).relu(),
            _ => {
                let y = conv(x, &self.conv.ws.to_kind(x.kind()), None, s, d, d, 1);
                self.bn.forward_t(&y, train).relu()
            }
        }
    }

    /// Folds the batch norm's running statistics into the convolution:
    /// W' = W γ/σ, b' = β - μ γ/σ per output channel (σ = sqrt(var + ε)),
    /// kept in `kind` (f32, or bf16 for mixed-precision inference).
    fn fuse(&mut self, kind: Kind) {
        let Some(beta) = self.bn.bs.as_ref() else { return };
        let Some(gamma) = self.bn.ws.as_ref() else { return };
        let f = tch::no_grad(|| {
            let k = gamma / (&self.bn.running_var + 1e-5).sqrt();
            let w = &self.conv.ws * k.view([-1, 1, 1, 1]);
            let b = beta - &self.bn.running_mean * &k;
            (w.detach().to_kind(kind), b.detach().to_kind(kind))
        });
        self.fused = Some(f);
    }

    fn unfuse(&mut self) {
        self.fused = None;
    }
}

/// The shape of a [`CenterNet`]: the choices [`CenterNet::with_options`]
/// builds from (the defaults: width 1, no context block).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Arch {
    /// Every layer's channels scaled by `width` (rounded to multiples of
    /// 8; compute grows with its square).
    pub width: f64,
    /// A residual 3x3 convolution of dilation 2 at stride 16 that widens
    /// the receptive field (~87 to ~150 input pixels) for objects that
    /// fill a large part of a larger input.
    pub context: bool,
}

impl Default for Arch {
    fn default() -> Self {
        Self { width: 1.0, context: false }
    }
}

/// The detector network.
#[derive(Debug)]
pub struct CenterNet {
    c2: ConvBn,
    c4a: ConvBn,
    c4b: ConvBn,
    c8a: ConvBn,
    c8b: ConvBn,
    c16a: ConvBn,
    c16b: ConvBn,
    /// Optional context block: a dilated 3x3 at stride 16 added to `c16b`.
    ctx: Option<ConvBn>,
    lat16: nn::Conv2D,
    lat8: nn::Conv2D,
    p8: ConvBn,
    lat8p: nn::Conv2D,
    lat4: nn::Conv2D,
    p4: ConvBn,
    head: ConvBn,
    hm: nn::Conv2D,
    reg: nn::Conv2D,
    /// Optional box-quality head (see [`CenterNet::with_quality`]).
    quality: Option<nn::Conv2D>,
    /// Optional separate 3x3 layer feeding the box outputs (see
    /// [`CenterNet::with_box_head`]); without it `head` feeds all outputs.
    box_head: Option<ConvBn>,
    classes: i64,
    /// Compute in bfloat16 (mixed precision; see [`CenterNet::set_bf16`]).
    bf16: bool,
}

/// The network's raw outputs.
#[derive(Debug)]
pub struct Outputs {
    /// Class heatmap logits `[B, classes, H/s, W/s]` (s: the output
    /// stride, [`STRIDE`]).
    pub heatmap: Tensor,
    /// Box width and height in output cells `[B, 2, H/s, W/s]`.
    pub size: Tensor,
    /// Sub-cell offset of the centre `[B, 2, H/s, W/s]`.
    pub offset: Tensor,
    /// Box-quality logits `[B, classes, H/s, W/s]`: the IoU the network
    /// expects between the box it regresses at a cell and the object of
    /// that class the cell belongs to (`None` without the quality head).
    pub quality: Option<Tensor>,
    /// The features the head reads (the top pyramid level, `[B, F, H/s,
    /// W/s]`, in the network's precision: bf16 from a bf16 network), for
    /// a second stage that looks at each box's cells (see [`crate::roi`]);
    /// `None` where no stage needs them.
    pub features: Option<Tensor>,
}

impl Outputs {
    /// Merges the outputs of a batch of 2B, B images followed by their B
    /// mirror images in the same order (flip test): the heatmap
    /// probabilities, box sizes and centre offsets averaged with the
    /// mirror's, mirrored back. B images out, as logits again.
    ///
    /// A centre at `j + o` cells in the mirror (width `w` cells) lies at
    /// `w - j - o = (w - 1 - j) + (1 - o)` in the image: the mirrored
    /// column's offset is `1 - o` from the same cell.
    pub fn merge_flipped(&self) -> Outputs {
        let b = self.heatmap.size()[0] / 2;
        let mirror = |t: &Tensor| t.narrow(0, b, b).flip([3]);
        let first = |t: &Tensor| t.narrow(0, 0, b);
        let p = (first(&self.heatmap).sigmoid() + mirror(&self.heatmap).sigmoid()) * 0.5;
        let (off, moff) = (first(&self.offset), mirror(&self.offset));
        let ox = (off.narrow(1, 0, 1) + moff.narrow(1, 0, 1).ones_like() - moff.narrow(1, 0, 1)) * 0.5;
        let oy = (off.narrow(1, 1, 1) + moff.narrow(1, 1, 1)) * 0.5;
        let quality = self.quality.as_ref().map(|q| ((first(q).sigmoid() + mirror(q).sigmoid()) * 0.5).logit(1e-6));
        Outputs {
            heatmap: p.logit(1e-6),
            size: (first(&self.size) + mirror(&self.size)) * 0.5,
            offset: Tensor::cat(&[ox, oy], 1),
            quality,
            // The image's own features: a box and its mirror do not read
            // the same cells the same way round.
            features: self.features.as_ref().map(first),
        }
    }

    /// The same outputs with each cell's class score multiplied by its
    /// expected box quality to the power `power` (IoU-aware scoring, as
    /// Wu et al. 2020's IoU-aware RetinaNet: a cell whose box is poor, say
    /// one spanning two neighbouring objects, ranks below a cell with a
    /// good box). Without a quality head, or at power 0, the scores stay.
    pub fn rescored(self, power: f64) -> Outputs {
        match &self.quality {
            Some(q) if power > 0.0 => {
                let p = self.heatmap.sigmoid() * q.sigmoid().pow_tensor_scalar(power);
                Outputs { heatmap: p.logit(1e-6), ..self }
            }
            _ => self,
        }
    }
}

impl CenterNet {
    /// Builds the network under `p` for `classes` classes and
    /// `in_channels` input planes (3 for RGB, 4 for RGB-D).
    pub fn new(p: &nn::Path, classes: i64, in_channels: i64) -> Self {
        Self::with_width(p, classes, in_channels, 1.0)
    }

    /// The same network with every layer's channels scaled by `width`
    /// (rounded to multiples of 8; compute grows with its square).
    pub fn with_width(p: &nn::Path, classes: i64, in_channels: i64, width: f64) -> Self {
        Self::with_options(p, classes, in_channels, &Arch { width, ..Arch::default() })
    }

    /// The network `arch` describes (see [`Arch`] for each choice).
    pub fn with_options(p: &nn::Path, classes: i64, in_channels: i64, arch: &Arch) -> Self {
        let Arch { width, context } = *arch;
        let ch = |c: i64| (((c as f64 * width) / 8.0).round() as i64).max(1) * 8;
        let (c2, c4, c8, c16, f8, f4) = (ch(16), ch(32), ch(64), ch(128), ch(64), ch(48));
        let same = |name: &str, i, o| ConvBn::new(&(p / name), i, o, 1);
        let one = |name: &str, i, o| nn::conv2d(p / name, i, o, 1, Default::default());
        let hm_cfg = nn::ConvConfig {
            bs_init: nn::Init::Const(PRIOR_BIAS),
            ws_init: nn::Init::Randn { mean: 0.0, stdev: 0.01 },
            ..Default::default()
        };
        let net = Self {
            c2: ConvBn::new(&(p / "c2"), in_channels, c2, 2),
            c4a: ConvBn::new(&(p / "c4a"), c2, c4, 2),
            c4b: same("c4b", c4, c4),
            c8a: ConvBn::new(&(p / "c8a"), c4, c8, 2),
            c8b: same("c8b", c8, c8),
            c16a: ConvBn::new(&(p / "c16a"), c8, c16, 2),
            c16b: same("c16b", c16, c16),
            ctx: context.then(|| ConvBn::dilated(&(p / "ctx"), c16, c16, 1, 2)),
            lat16: one("lat16", c16, f8),
            lat8: one("lat8", c8, f8),
            p8: same("p8", f8, f8),
            lat8p: one("lat8p", f8, f4),
            lat4: one("lat4", c4, f4),
            p4: same("p4", f4, f4),
            head: same("head", f4, f4),
            hm: nn::conv2d(p / "hm", f4, classes, 1, hm_cfg),
            reg: one("reg", f4, 4),
            quality: None,
            box_head: None,
            classes,
            bf16: false,
        };
        // The auxiliary segmentation head that followed `reg` (a 1x1 to
        // classes + 1 logits, measured without gain and removed) drew its
        // initial weights from the generator here: the same draws,
        // discarded, keep each seed's initial weights of the layers made
        // after it (the quality head, the box head, the second stage) as
        // they were, and so every training of the defaults as it was.
        let _ = Tensor::zeros([classes + 1, f4, 1, 1], (Kind::Float, p.device())).uniform_(-1.0, 1.0);
        net
    }

    /// Adds a box-quality head under `p`: a 1x1 convolution from the head's
    /// features to one logit per class and cell, trained to predict the
    /// IoU of the cell's regressed box with its object (see
    /// `target::loss`) and used to rescore detections
    /// ([`Outputs::rescored`]).
    pub fn with_quality(mut self, p: &nn::Path) -> Self {
        let fh = self.reg.ws.size()[1];
        self.quality = Some(nn::conv2d(p / "quality", fh, self.classes, 1, Default::default()));
        self
    }

    /// Channels of the features the head reads ([`Outputs::features`]).
    pub fn head_channels(&self) -> i64 {
        self.reg.ws.size()[1]
    }

    /// Whether the network has a box-quality head.
    pub fn has_quality(&self) -> bool {
        self.quality.is_some()
    }

    /// Gives the box outputs (sizes, offsets and the quality head) their
    /// own 3x3 layer under `p`, beside the one feeding the class heatmap: a
    /// decoupled head (as YOLOX's), so that the features saying where an
    /// object's edges lie need not also say which class it is.
    pub fn with_box_head(mut self, p: &nn::Path) -> Self {
        let fh = self.reg.ws.size()[1];
        self.box_head = Some(ConvBn::new(&(p / "box_head"), fh, fh, 1));
        self
    }

    /// Whether the box outputs have their own 3x3 layer.
    pub fn has_box_head(&self) -> bool {
        self.box_head.is_some()
    }

    fn blocks(&mut self) -> Vec<&mut ConvBn> {
        let mut v: Vec<&mut ConvBn> = vec![
            &mut self.c2,
            &mut self.c4a,
            &mut self.c4b,
            &mut self.c8a,
            &mut self.c8b,
            &mut self.c16a,
            &mut self.c16b,
            &mut self.p8,
            &mut self.p4,
            &mut self.head,
        ];
        v.extend(self.ctx.iter_mut());
        v.extend(self.box_head.iter_mut());
        v
    }

    /// Folds every batch norm into its convolution for inference (the same
    /// outputs with one operation less per layer). Training forwards keep
    /// using the unfused layers; call [`CenterNet::unfuse`] after changing
    /// the weights.
    pub fn fuse(&mut self) {
        let kind = self.kind();
        self.blocks().into_iter().for_each(|b| b.fuse(kind));
    }

    /// Computes in bfloat16 from now on (mixed precision: the weights, the
    /// batch norms' statistics and the outputs stay f32; worth it only on a
    /// CPU with native bf16, see `slamdoom_core::precision`). Folded
    /// inference weights are dropped: fuse again after.
    pub fn set_bf16(&mut self, on: bool) {
        self.bf16 = on;
        self.unfuse();
    }

    /// Whether the network computes in bfloat16.
    pub fn is_bf16(&self) -> bool {
        self.bf16
    }

    fn kind(&self) -> Kind {
        if self.bf16 { Kind::BFloat16 } else { Kind::Float }
    }

    /// Drops the folded inference weights.
    pub fn unfuse(&mut self) {
        self.blocks().into_iter().for_each(ConvBn::unfuse);
    }

    /// Number of classes.
    pub fn classes(&self) -> i64 {
        self.classes
    }

    /// Forward pass on a u8 (or float in [0, 255]) batch `[B, C, H, W]`.
    pub fn forward(&self, x: &Tensor, train: bool) -> Outputs {
        let x = input_scale(x).to_kind(self.kind());
        let x = channels_last(&x);
        // A 1x1 convolution in the input's type.
        let one = |c: &nn::Conv2D, x: &Tensor| {
            let b = c.bs.as_ref().map(|b| b.to_kind(x.kind()));
            conv(x, &c.ws.to_kind(x.kind()), b.as_ref(), [1, 1], [0, 0], [1, 1], 1)
        };
        let c2 = self.c2.forward(&x, train);
        let c4 = self.c4b.forward(&self.c4a.forward(&c2, train), train);
        let c8 = self.c8b.forward(&self.c8a.forward(&c4, train), train);
        let c16 = self.c16b.forward(&self.c16a.forward(&c8, train), train);
        let c16 = match &self.ctx {
            Some(ctx) => &c16 + ctx.forward(&c16, train),
            None => c16,
        };
        let up = |t: &Tensor, like: &Tensor| {
            let s = like.size();
            t.upsample_nearest2d([s[2], s[3]], None, None)
        };
        let p8 = self.p8.forward(&(up(&one(&self.lat16, &c16), &c8) + one(&self.lat8, &c8)), train);
        let p4 = self.p4.forward(&(up(&one(&self.lat8p, &p8), &c4) + one(&self.lat4, &c4)), train);
        let h = self.head.forward(&p4, train);
        let hb = self.box_head.as_ref().map(|b| b.forward(&p4, train));
        let hb = hb.as_ref().unwrap_or(&h);
        let f32 = |t: Tensor| t.to_kind(Kind::Float);
        let reg = f32(one(&self.reg, hb));
        Outputs {
            heatmap: f32(one(&self.hm, &h)),
            size: reg.narrow(1, 0, 2),
            offset: reg.narrow(1, 2, 2),
            quality: self.quality.as_ref().map(|q| f32(one(q, hb))),
            features: Some(p4),
        }
    }
}

impl ModuleT for CenterNet {
    /// The heatmap logits alone (for `ModuleT` users).
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        self.forward(xs, train).heatmap
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn merging_mirrored_pairs_gives_the_originals_back() {
        // A batch of three images, then their three mirrors.
        let h = Tensor::randn([3, 5, 6, 8], (Kind::Float, Device::Cpu));
        let sz = Tensor::rand([3, 2, 6, 8], (Kind::Float, Device::Cpu)) * 5.0;
        let off = Tensor::rand([3, 2, 6, 8], (Kind::Float, Device::Cpu));
        let pair = |t: &Tensor| Tensor::cat(&[t.shallow_clone(), t.flip([3])], 0);
        // The mirror's x offsets are 1 - x from the mirrored cell.
        let moff = Tensor::cat(&[off.narrow(1, 0, 1).ones_like() - off.narrow(1, 0, 1), off.narrow(1, 1, 1)], 1);
        let offsets = Tensor::cat(&[off.shallow_clone(), moff.flip([3])], 0);
        let o = Outputs { heatmap: pair(&h), size: pair(&sz), offset: offsets, quality: None, features: None };
        let m = o.merge_flipped();
        assert_eq!(m.heatmap.size(), vec![3, 5, 6, 8]);
        let close = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]) < 1e-4;
        assert!(close(&m.heatmap.sigmoid(), &h.sigmoid()));
        assert!(close(&m.size, &sz) && close(&m.offset, &off));
        // A peak seen only in the mirror lands, mirrored back, at half weight.
        let one = Tensor::full([2, 1, 1, 4], -20.0, (Kind::Float, Device::Cpu));
        let _ = one.get(1).get(0).get(0).get(0).fill_(20.0);
        let z = Tensor::zeros([2, 2, 1, 4], (Kind::Float, Device::Cpu));
        let o = Outputs { heatmap: one, size: z.shallow_clone(), offset: z, quality: None, features: None };
        let p = o.merge_flipped().heatmap.sigmoid();
        assert!((p.double_value(&[0, 0, 0, 3]) - 0.5).abs() < 1e-4 && p.double_value(&[0, 0, 0, 0]) < 1e-4);
    }

    #[test]
    fn rescoring_multiplies_the_score_by_the_quality_and_flips_average_it() {
        let logit = |p: f32| (p / (1.0 - p)).ln();
        let cell = |v: f32| Tensor::from_slice(&[logit(v)]).view([1, 1, 1, 1]);
        let z = Tensor::zeros([1, 2, 1, 1], (Kind::Float, Device::Cpu));
        let o = |q: Option<Tensor>| Outputs {
            heatmap: cell(0.8),
            size: z.shallow_clone(),
            offset: z.shallow_clone(),
            quality: q,
            features: None,
        };
        let score = |o: Outputs| o.heatmap.sigmoid().double_value(&[0, 0, 0, 0]);
        assert!((score(o(Some(cell(0.5))).rescored(1.0)) - 0.4).abs() < 1e-5);
        assert!((score(o(Some(cell(0.25))).rescored(0.5)) - 0.4).abs() < 1e-5);
        assert!((score(o(Some(cell(0.5))).rescored(0.0)) - 0.8).abs() < 1e-5);
        assert!((score(o(None).rescored(1.0)) - 0.8).abs() < 1e-5);
        // The flip test averages the quality probabilities, mirrored back.
        let q = Tensor::from_slice(&[logit(0.2), logit(0.9), logit(0.6), logit(0.4)]).view([2, 1, 1, 2]);
        let zz = Tensor::zeros([2, 2, 1, 2], (Kind::Float, Device::Cpu));
        let pair = Outputs {
            heatmap: Tensor::zeros([2, 1, 1, 2], (Kind::Float, Device::Cpu)),
            size: zz.shallow_clone(),
            offset: zz,
            quality: Some(q),
            features: None,
        };
        let m = pair.merge_flipped().quality.expect("quality kept").sigmoid();
        // Column 0: (0.2 + 0.4) / 2; column 1: (0.9 + 0.6) / 2.
        assert!(
            (m.double_value(&[0, 0, 0, 0]) - 0.3).abs() < 1e-5 && (m.double_value(&[0, 0, 0, 1]) - 0.75).abs() < 1e-5
        );
    }

    #[test]
    fn the_quality_head_adds_one_output_per_class_and_folds() {
        let (vs, vs0) = (nn::VarStore::new(Device::Cpu), nn::VarStore::new(Device::Cpu));
        let mut net = CenterNet::new(&vs.root(), 5, 3).with_quality(&vs.root());
        let _plain = CenterNet::new(&vs0.root(), 5, 3);
        assert!(net.has_quality());
        let count = |v: &nn::VarStore| v.trainable_variables().iter().map(|t| t.numel() as i64).sum::<i64>();
        assert_eq!(count(&vs) - count(&vs0), 48 * 5 + 5);
        let x = Tensor::rand([2, 3, 120, 160], (Kind::Float, Device::Cpu)) * 255.0;
        let (a, b, _) = folding_difference(&mut net, &x);
        let (qa, qb) = (a.quality.expect("quality"), b.quality.expect("quality"));
        assert_eq!(qa.size(), vec![2, 5, 30, 40]);
        let diff = (&qa - &qb).abs().max().double_value(&[]);
        assert!(diff < 1e-4 * qa.abs().max().double_value(&[]).max(1.0), "{diff}");
    }

    #[test]
    fn the_box_head_feeds_the_box_outputs_alone_and_folds() {
        let (vs, vs0) = (nn::VarStore::new(Device::Cpu), nn::VarStore::new(Device::Cpu));
        let mut net = CenterNet::new(&vs.root(), 5, 3).with_quality(&vs.root()).with_box_head(&vs.root());
        let plain = CenterNet::new(&vs0.root(), 5, 3).with_quality(&vs0.root());
        assert!(net.has_box_head() && !plain.has_box_head());
        let count = |v: &nn::VarStore| v.trainable_variables().iter().map(|t| t.numel() as i64).sum::<i64>();
        // One 3x3 48 -> 48 convolution (no bias) and its batch norm.
        assert_eq!(count(&vs) - count(&vs0), 48 * 48 * 9 + 2 * 48);
        let x = Tensor::rand([2, 3, 120, 160], (Kind::Float, Device::Cpu)) * 255.0;
        // Zeroing the box head's weights leaves the heatmap as it was and
        // changes the sizes and the quality: they read the box head alone.
        let before = tch::no_grad(|| net.forward(&x, false));
        tch::no_grad(|| {
            for (name, mut t) in vs.variables() {
                if name.starts_with("box_head") && name.ends_with("weight") && t.dim() == 4 {
                    let _ = t.zero_();
                }
            }
        });
        let after = tch::no_grad(|| net.forward(&x, false));
        assert!(before.heatmap.allclose(&after.heatmap, 0.0, 0.0, false));
        let moved = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
        assert!(moved(&before.size, &after.size) > 1e-4);
        assert!(moved(before.quality.as_ref().expect("q"), after.quality.as_ref().expect("q")) > 1e-4);
        let (a, b, _) = folding_difference(&mut net, &x);
        let diff = (&a.size - &b.size).abs().max().double_value(&[]);
        assert!(diff < 1e-4 * a.size.abs().max().double_value(&[]).max(1.0), "{diff}");
    }

    #[test]
    fn output_shapes_follow_the_stride() {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = CenterNet::new(&vs.root(), 5, 3);
        let x = Tensor::zeros([2, 3, 120, 160], (Kind::Uint8, Device::Cpu));
        let o = net.forward(&x, false);
        assert_eq!(o.heatmap.size(), vec![2, 5, 30, 40]);
        assert_eq!(o.size.size(), vec![2, 2, 30, 40]);
        assert_eq!(o.offset.size(), vec![2, 2, 30, 40]);
        // The prior: every heatmap starts near sigmoid(-2.19) = 0.1.
        let p = o.heatmap.sigmoid().mean(Kind::Float).double_value(&[]);
        assert!((p - 0.1).abs() < 0.02, "{p}");
        let params: i64 = vs.trainable_variables().iter().map(|t| t.numel() as i64).sum();
        assert!((300_000..450_000).contains(&params), "{params} parameters");
    }

    #[test]
    fn context_block_keeps_the_grid_and_folds_like_the_rest() {
        let (vs, vs0) = (nn::VarStore::new(Device::Cpu), nn::VarStore::new(Device::Cpu));
        let mut net = CenterNet::with_options(&vs.root(), 5, 3, &Arch { context: true, ..Arch::default() });
        let _plain = CenterNet::with_options(&vs0.root(), 5, 3, &Arch::default());
        let count = |v: &nn::VarStore| v.trainable_variables().iter().map(|t| t.numel() as i64).sum::<i64>();
        // One 3x3 128 -> 128 convolution (no bias) and its batch norm.
        assert_eq!(count(&vs) - count(&vs0), 128 * 128 * 9 + 2 * 128);
        // A 192x144 input (the resampled size): a 48x36 output grid.
        let x = Tensor::rand([2, 3, 144, 192], (Kind::Float, Device::Cpu)) * 255.0;
        let (a, _, diff) = folding_difference(&mut net, &x);
        assert_eq!(a.heatmap.size(), vec![2, 5, 36, 48]);
        assert!(diff < 1e-4, "the folded dilated block differs by {diff} of the largest logit");
    }

    /// A few training forwards (moving the batch-norm statistics off 0 / 1),
    /// then the unfolded and the folded inference outputs and the largest
    /// heatmap difference folding makes, relative to the largest logit (or 1).
    fn folding_difference(net: &mut CenterNet, x: &Tensor) -> (Outputs, Outputs, f64) {
        for _ in 0..3 {
            let _ = net.forward(x, true);
        }
        let a = tch::no_grad(|| net.forward(x, false));
        net.fuse();
        let b = tch::no_grad(|| net.forward(x, false));
        let diff = (&a.heatmap - &b.heatmap).abs().max().double_value(&[]);
        let scale = a.heatmap.abs().max().double_value(&[]).max(1.0);
        (a, b, diff / scale)
    }

    #[test]
    fn folded_batch_norm_gives_the_same_outputs() {
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = CenterNet::new(&vs.root(), 5, 3);
        let x = Tensor::rand([2, 3, 120, 160], (Kind::Float, Device::Cpu)) * 255.0;
        // A few training forwards move the running statistics off 0 / 1.
        for _ in 0..3 {
            let _ = net.forward(&x, true);
        }
        let a = tch::no_grad(|| net.forward(&x, false));
        net.fuse();
        let b = tch::no_grad(|| net.forward(&x, false));
        let diff = (&a.heatmap - &b.heatmap).abs().max().double_value(&[]);
        let scale = a.heatmap.abs().max().double_value(&[]);
        assert!(diff < 1e-4 * scale.max(1.0), "max difference {diff} (scale {scale})");
        let d2 = (&a.size - &b.size).abs().max().double_value(&[]);
        assert!(d2 < 1e-4 * a.size.abs().max().double_value(&[]).max(1.0), "{d2}");
        // Mixed precision, fused and not, in training and inference mode:
        // the same outputs within bf16's ~3 digits, in f32.
        net.set_bf16(true);
        let c = tch::no_grad(|| net.forward(&x, false));
        net.fuse();
        let d = tch::no_grad(|| net.forward(&x, false));
        let t = net.forward(&x, true);
        for (o, what) in [(&c, "bf16"), (&d, "bf16 fused")] {
            assert_eq!(o.heatmap.kind(), Kind::Float);
            let diff = (&a.heatmap - &o.heatmap).abs().max().double_value(&[]);
            assert!(diff < 0.05 * scale.max(1.0), "{what}: max difference {diff} (scale {scale})");
        }
        assert_eq!(t.heatmap.kind(), Kind::Float);
        t.heatmap.sum(Kind::Float).backward();
        let grads: Vec<Tensor> = vs.trainable_variables().iter().map(|v| v.grad()).filter(|g| g.defined()).collect();
        assert!(grads.len() > 20, "{} gradients", grads.len());
        let g = grads.iter().map(|g| g.abs().sum(Kind::Float).double_value(&[])).sum::<f64>();
        assert!(g.is_finite() && g > 0.0, "gradients reach the f32 weights: {g}");
    }
}
