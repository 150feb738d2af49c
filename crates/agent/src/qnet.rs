//! The paper's Q-network (Mnih et al. 2015 "Nature" architecture), with an
//! optional dueling head (Wang et al. 2016).
//!
//! conv 32 8x8/4 -> conv 64 4x4/2 -> conv 64 3x3/1 -> FC 512 -> |A|, ReLU
//! after every hidden layer. Input: u8 `[B, C, 84, 84]`, scaled to [0, 1]
//! inside the network; C = 4 (FPV stack), 8 (FPV + map stacks) or 4 (maps).

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// Side of the square input planes.
pub const INPUT: i64 = 84;

/// A Q-network whose variables live in a `VarStore` path.
#[derive(Debug)]
pub struct QNet {
    c1: nn::Conv2D,
    c2: nn::Conv2D,
    c3: nn::Conv2D,
    fc: nn::Linear,
    out: nn::Linear,
    value: Option<(nn::Linear, nn::Linear)>,
}

impl QNet {
    /// Builds the network under `p` (stable names c1, c2, c3, fc, out and,
    /// for dueling, v_fc, v_out: checkpoints refer to them).
    pub fn new(p: &nn::Path, in_channels: i64, actions: i64, dueling: bool) -> Self {
        let conv =
            |name: &str, i, o, k, s| nn::conv2d(p / name, i, o, k, nn::ConvConfig { stride: s, ..Default::default() });
        let flat = 64 * 7 * 7;
        Self {
            c1: conv("c1", in_channels, 32, 8, 4),
            c2: conv("c2", 32, 64, 4, 2),
            c3: conv("c3", 64, 64, 3, 1),
            fc: nn::linear(p / "fc", flat, 512, Default::default()),
            out: nn::linear(p / "out", 512, actions, Default::default()),
            value: dueling.then(|| {
                (
                    nn::linear(p / "v_fc", flat, 512, Default::default()),
                    nn::linear(p / "v_out", 512, 1, Default::default()),
                )
            }),
        }
    }

    /// Q-values `[B, |A|]` of a u8 (or float in [0, 255]) batch. Any
    /// memory layout works; channels-last input (see [`channels_last`]) with
    /// channels-last weights is the fast one on CPU.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let x = x.to_kind(Kind::Float) / 255.0;
        let h = self.c1.forward(&x).relu();
        let h = self.c2.forward(&h).relu();
        let h = self.c3.forward(&h).relu().flatten(1, -1);
        let value_fc = self.value.as_ref().map(|(vfc, _)| vfc.forward(&h).relu());
        self.head(self.fc.forward(&h).relu(), value_fc)
    }

    /// The same Q-values with the hidden layers computed in bfloat16
    /// (mixed precision: the weights stay f32 and get the gradients; the
    /// output layers, whose Q-values must resolve rewards of 0.01, stay f32).
    /// On CPUs with AMX or AVX512-BF16, oneDNN runs these convolutions and
    /// products 2-3x faster than in f32. `cast` holds weights already cast
    /// by [`QNet::bf16_weights`] (the frozen target network); without it
    /// they are cast here, inside the autograd graph.
    pub fn forward_bf16(&self, x: &Tensor, cast: Option<&Bf16Weights>) -> Tensor {
        let own;
        let w = match cast {
            Some(w) => w,
            None => {
                own = self.bf16_weights();
                &own
            }
        };
        let [c1, c2, c3, fc] = &w.layers;
        let conv = |x: &Tensor, (wt, b): &Layer, s: i64| x.conv2d(wt, b.as_ref(), [s, s], [0, 0], [1, 1], 1);
        let x = x.to_kind(Kind::BFloat16) / 255.0;
        let h = conv(&x, c1, 4).relu();
        let h = conv(&h, c2, 2).relu();
        let h = conv(&h, c3, 1).relu().flatten(1, -1);
        let f = h.linear(&fc.0, fc.1.as_ref()).relu().to_kind(Kind::Float);
        let value_fc = w.value_fc.as_ref().map(|(wt, b)| h.linear(wt, b.as_ref()).relu().to_kind(Kind::Float));
        self.head(f, value_fc)
    }

    /// The hidden layers' weights cast to bfloat16 (differentiable casts).
    pub fn bf16_weights(&self) -> Bf16Weights {
        let cast =
            |w: &Tensor, b: &Option<Tensor>| (w.to_kind(Kind::BFloat16), b.as_ref().map(|b| b.to_kind(Kind::BFloat16)));
        Bf16Weights {
            layers: [
                cast(&self.c1.ws, &self.c1.bs),
                cast(&self.c2.ws, &self.c2.bs),
                cast(&self.c3.ws, &self.c3.bs),
                cast(&self.fc.ws, &self.fc.bs),
            ],
            value_fc: self.value.as_ref().map(|(vfc, _)| cast(&vfc.ws, &vfc.bs)),
        }
    }

    /// The output layer(s) on the first FC's activations `f` and, for a
    /// dueling network, the value stream's FC activations.
    fn head(&self, f: Tensor, value_fc: Option<Tensor>) -> Tensor {
        let adv = self.out.forward(&f);
        match (&self.value, value_fc) {
            (Some((_, vout)), Some(vf)) => {
                let v = vout.forward(&vf);
                // Q = V + A - mean(A): identifiable, as in Wang et al.
                v + &adv - adv.mean_dim(-1, true, Kind::Float)
            }
            _ => adv,
        }
    }
}

/// A Q-network's hidden-layer weights and biases in bfloat16 (see
/// [`QNet::forward_bf16`]).
#[derive(Debug)]
pub struct Bf16Weights {
    layers: [Layer; 4],
    value_fc: Option<Layer>,
}

/// One layer's weight and bias.
type Layer = (Tensor, Option<Tensor>);

/// The same NCHW tensor with NHWC strides (PyTorch's `channels_last`).
/// oneDNN's CPU convolutions run faster on that layout: a Nature-DQN update
/// at batch 32 measured 55.7 -> 46.1 ms in PyTorch on this machine (same
/// run, 2 threads). tch has no memory-format API; a permute to NHWC, made
/// contiguous, and permuted back gives that layout. Element-wise ops and
/// `zeros_like` keep it; `copy_` into such a tensor keeps it too.
pub fn channels_last(t: &Tensor) -> Tensor {
    t.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// Moves every 4-D variable (convolution weights) of `vs` to channels-last.
/// Call it before an optimiser takes the variables.
pub fn weights_channels_last(vs: &nn::VarStore) {
    for (_, mut v) in vs.variables() {
        if v.dim() == 4 {
            tch::no_grad(|| v.set_data(&channels_last(&v)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn shapes_and_parameter_counts() {
        let vs = nn::VarStore::new(Device::Cpu);
        let q = QNet::new(&vs.root(), 4, 13, false);
        let x = Tensor::zeros([2, 4, INPUT, INPUT], (Kind::Uint8, Device::Cpu));
        assert_eq!(q.forward(&x).size(), vec![2, 13]);
        // The paper: first layer 4 -> 8 channels adds 8*8*4*32 = 8192 weights
        // (77,824 -> 86,016 counted over the convolutions' weights and FC).
        let conv1 = |c: i64| 8 * 8 * c * 32;
        assert_eq!(conv1(8) - conv1(4), 86_016 - 77_824);
        let vs8 = nn::VarStore::new(Device::Cpu);
        let q8 = QNet::new(&vs8.root(), 8, 13, true);
        let x8 = Tensor::zeros([3, 8, INPUT, INPUT], (Kind::Uint8, Device::Cpu));
        assert_eq!(q8.forward(&x8).size(), vec![3, 13]);
        let n = |vs: &nn::VarStore| vs.trainable_variables().iter().map(|t| t.numel()).sum::<usize>();
        assert_eq!(n(&vs8) - n(&vs), 8 * 8 * 4 * 32 + 64 * 7 * 7 * 512 + 512 + 512 + 1);
    }
}
