//! AdamW written as one pass over each variable's memory, for training on
//! the CPU, and the weight average's update written the same way.
//!
//! Why not tch's `nn::AdamW`: libtorch's C++ optimiser runs about eight
//! tensor operations per variable, each a pass over its memory and a
//! dispatch, and tch has no fused or "foreach" variant. For the default
//! detector (88 variables, 1.4 M weights) that took 1.74 ms of a ~57 ms
//! training step; PyTorch's `fused=True` AdamW takes 0.58 ms on the same
//! shapes. Here the gradient and both moments are read once and the
//! weight and the moments written once (`slamdoom bench detector` times
//! both optimisers in the same call).
//!
//! The update is libtorch's AdamW (decoupled weight decay, Loshchilov &
//! Hutter 2019), at step `t` of each variable:
//!
//! ```text
//! p <- p (1 - lr wd)
//! m <- b1 m + (1 - b1) g
//! v <- b2 v + (1 - b2) g²
//! p <- p - lr / (1 - b1^t) · m / (sqrt(v) / sqrt(1 - b2^t) + eps)
//! ```
//!
//! in f32, with no fused multiply-adds, so every CPU computes the same
//! bits. Off the CPU (or for a variable that is not a dense f32 tensor)
//! [`AdamW`] is tch's own.

use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use crate::error::{Error, Result};

/// AdamW's fixed settings (tch's defaults, which the detector always
/// trained with).
const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

/// AdamW on the trainable variables of one `VarStore`: [`FusedAdamW`] when
/// every one is a dense f32 CPU tensor, tch's otherwise.
pub enum AdamW {
    /// One pass per variable (CPU).
    Fused(FusedAdamW),
    /// libtorch's (any device).
    Torch(nn::Optimizer),
}

impl AdamW {
    /// AdamW over `vs`'s trainable variables at learning rate `lr` and
    /// decoupled weight decay `wd`.
    pub fn new(vs: &nn::VarStore, lr: f64, wd: f64) -> Result<Self> {
        let vars = vs.trainable_variables();
        if vs.device() == Device::Cpu && vars.iter().all(|v| dense_f32(v).is_some()) {
            Ok(Self::Fused(FusedAdamW::new(vars, lr, wd)?))
        } else {
            Ok(Self::Torch(nn::AdamW { wd, ..Default::default() }.build(vs, lr)?))
        }
    }

    /// Sets the learning rate of the next steps.
    pub fn set_lr(&mut self, lr: f64) {
        match self {
            Self::Fused(f) => f.lr = lr,
            Self::Torch(o) => o.set_lr(lr),
        }
    }

    /// Back-propagates `loss` to the variables and takes one step.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        match self {
            Self::Fused(f) => f.backward_step(loss),
            Self::Torch(o) => {
                o.backward_step(loss);
                Ok(())
            }
        }
    }
}

/// One variable and its moments, in the variable's memory order.
struct Slot {
    var: Tensor,
    m: Vec<f32>,
    v: Vec<f32>,
    steps: u64,
}

/// AdamW over dense f32 CPU tensors, one pass over each per step (see the
/// module's docs).
pub struct FusedAdamW {
    slots: Vec<Slot>,
    /// Learning rate of the next step.
    pub lr: f64,
    wd: f64,
}

impl FusedAdamW {
    /// AdamW over `vars` (each a dense f32 CPU tensor that requires its
    /// gradient) at learning rate `lr` and weight decay `wd`.
    pub fn new(vars: Vec<Tensor>, lr: f64, wd: f64) -> Result<Self> {
        let mut slots = Vec::with_capacity(vars.len());
        for var in vars {
            let Some(n) = dense_f32(&var) else {
                return Err(Error::Config(format!(
                    "the fused AdamW takes dense f32 CPU tensors, not a {:?} {:?} tensor of strides {:?}",
                    var.kind(),
                    var.device(),
                    var.stride()
                )));
            };
            slots.push(Slot { var, m: vec![0.0; n], v: vec![0.0; n], steps: 0 });
        }
        Ok(Self { slots, lr, wd })
    }

    /// Back-propagates `loss` to the variables (their gradients handed
    /// back, not accumulated into `.grad`) and takes one step.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let vars: Vec<&Tensor> = self.slots.iter().map(|s| &s.var).collect();
        let grads = Tensor::f_run_backward(&[loss], &vars, false, false)?;
        self.step_with(&grads)
    }

    /// One step with `grads` in the variables' order; a variable whose
    /// gradient is undefined (unused by the loss) is left as it is, its
    /// step count too, as libtorch's AdamW leaves it.
    pub fn step_with(&mut self, grads: &[Tensor]) -> Result<()> {
        if grads.len() != self.slots.len() {
            return Err(Error::Config(format!("{} gradients for {} variables", grads.len(), self.slots.len())));
        }
        tch::no_grad(|| {
            for (s, g) in self.slots.iter_mut().zip(grads) {
                if !g.defined() {
                    continue;
                }
                // The gradient in the variable's own memory order.
                let laid;
                let g = if g.kind() == Kind::Float && g.device() == Device::Cpu && same_layout(g, &s.var) {
                    g
                } else {
                    let mut c = s.var.empty_like();
                    c.f_copy_(g)?;
                    laid = c;
                    &laid
                };
                let n = s.m.len();
                if dense_f32(g) != Some(n) || dense_f32(&s.var) != Some(n) {
                    return Err(Error::Config("a variable or its gradient changed its memory layout".into()));
                }
                s.steps += 1;
                let k = Constants::at(self.lr, self.wd, s.steps);
                // SAFETY: both tensors are dense f32 CPU tensors of `n`
                // elements (checked just above), so each data pointer
                // starts `n` f32s in memory order; the variable and its
                // gradient are distinct allocations (autograd hands back
                // a fresh gradient, or `laid` is a fresh copy), and no
                // other reference reads or writes them during the call
                // (no torch work runs meanwhile).
                let (p, g) = unsafe {
                    (
                        std::slice::from_raw_parts_mut(s.var.data_ptr() as *mut f32, n),
                        std::slice::from_raw_parts(g.data_ptr() as *const f32, n),
                    )
                };
                update(p, g, &mut s.m, &mut s.v, &k);
            }
            Ok(())
        })
    }
}

/// The step's scalars, in f32.
struct Constants {
    decay: f32,
    b1: f32,
    c1: f32,
    b2: f32,
    c2: f32,
    step: f32,
    inv_sqrt_bc2: f32,
    eps: f32,
}

impl Constants {
    /// At step `t` (from 1) with learning rate `lr` and weight decay `wd`.
    fn at(lr: f64, wd: f64, t: u64) -> Self {
        let t = t.min(i32::MAX as u64) as i32;
        let (bc1, bc2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        Self {
            decay: (1.0 - lr * wd) as f32,
            b1: BETA1 as f32,
            c1: (1.0 - BETA1) as f32,
            b2: BETA2 as f32,
            c2: (1.0 - BETA2) as f32,
            step: (lr / bc1) as f32,
            inv_sqrt_bc2: (1.0 / bc2.sqrt()) as f32,
            eps: EPS as f32,
        }
    }
}

/// The update over one variable's elements, dispatched to the widest
/// vector instructions this CPU has (the same arithmetic in each: IEEE
/// operations one by one, so the same bits).
fn update(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: &Constants) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (detected just above).
            return unsafe { update_avx512(p, g, m, v, k) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (detected just above).
            return unsafe { update_avx2(p, g, m, v, k) };
        }
    }
    update_scalar(p, g, m, v, k);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn update_avx512(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: &Constants) {
    update_scalar(p, g, m, v, k);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn update_avx2(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: &Constants) {
    update_scalar(p, g, m, v, k);
}

/// The loop the compiler vectorises at each caller's width.
#[inline(always)]
fn update_scalar(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: &Constants) {
    let n = p.len();
    let (g, m, v) = (&g[..n], &mut m[..n], &mut v[..n]);
    for i in 0..n {
        let gi = g[i];
        let mi = k.b1 * m[i] + k.c1 * gi;
        let vi = k.b2 * v[i] + k.c2 * (gi * gi);
        m[i] = mi;
        v[i] = vi;
        p[i] = p[i] * k.decay - k.step * mi / (vi.sqrt() * k.inv_sqrt_bc2 + k.eps);
    }
}

/// Moves the average `avg` towards `value` (same shape and memory layout):
/// `avg <- d avg + (1 - d) value`, one pass when both are dense f32 CPU
/// tensors of the same strides; `false` (nothing done) otherwise. The
/// arithmetic is that of `avg.mul_(d); avg.add_(value * (1 - d))` in f32,
/// so the bits are too.
pub fn blend_into(avg: &Tensor, value: &Tensor, d: f64) -> bool {
    let Some(n) = dense_f32(avg) else { return false };
    if dense_f32(value) != Some(n) || !same_layout(avg, value) || avg.data_ptr() == value.data_ptr() {
        return false;
    }
    let (a, b) = (d as f32, (1.0 - d) as f32);
    // SAFETY: both are dense f32 CPU tensors of `n` elements and the same
    // strides (checked above), in distinct memory; nothing else touches
    // them during the loop.
    let (s, v) = unsafe {
        (
            std::slice::from_raw_parts_mut(avg.data_ptr() as *mut f32, n),
            std::slice::from_raw_parts(value.data_ptr() as *const f32, n),
        )
    };
    for (s, &v) in s.iter_mut().zip(v) {
        *s = *s * a + v * b;
    }
    true
}

/// Whether `a` and `b` hold their elements in the same memory order: the
/// same sizes, and the same strides wherever a size is above 1 (a
/// dimension of size 1 has no order: a 1x1 convolution's channels-last
/// weight and its contiguous gradient are alike).
fn same_layout(a: &Tensor, b: &Tensor) -> bool {
    let size = a.size();
    size == b.size() && a.stride().iter().zip(b.stride()).zip(&size).all(|((x, y), &n)| n <= 1 || *x == y)
}

/// The element count of `t` when it is a dense f32 CPU tensor (its
/// elements fill its memory with no gaps or overlaps, in any order of
/// dimensions: contiguous, channels-last, ...).
pub fn dense_f32(t: &Tensor) -> Option<usize> {
    if !t.defined() || t.device() != Device::Cpu || t.kind() != Kind::Float {
        return None;
    }
    let mut dims: Vec<(i64, i64)> = t.size().into_iter().zip(t.stride()).filter(|&(s, _)| s != 1).collect();
    if dims.iter().any(|&(s, _)| s == 0) {
        return None;
    }
    dims.sort_by_key(|&(_, st)| st);
    let mut expect = 1i64;
    for (size, stride) in dims {
        if stride != expect {
            return None;
        }
        expect *= size;
    }
    usize::try_from(expect).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two variables (one channels-last) trained by both optimisers on
    /// the same loss: the weights agree to f32 rounding after 20 steps.
    #[test]
    fn matches_libtorch_adamw() {
        let make = || {
            let vs = nn::VarStore::new(Device::Cpu);
            tch::manual_seed(7);
            let w = vs.root().randn("w", &[6, 5, 3, 3], 0.0, 1.0);
            let b = vs.root().randn("b", &[6], 0.0, 1.0);
            tch::no_grad(|| w.shallow_clone().set_data(&crate::model::channels_last(&w)));
            (vs, w, b)
        };
        let (vs_a, wa, ba) = make();
        let (vs_b, wb, bb) = make();
        assert!(!wa.is_contiguous() && dense_f32(&wa) == Some(270), "the weight is channels-last and dense");
        let mut fused = AdamW::new(&vs_a, 1e-2, 0.05).expect("optimiser");
        assert!(matches!(fused, AdamW::Fused(_)));
        let mut torch = nn::AdamW { wd: 0.05, ..Default::default() }.build(&vs_b, 1e-2).expect("optimiser");
        let x = Tensor::randn([2, 5, 7, 7], (Kind::Float, Device::Cpu));
        let loss = |w: &Tensor, b: &Tensor| {
            let y = x.conv2d(w, Some(b), [1, 1], [1, 1], [1, 1], 1);
            (&y * &y).mean(Kind::Float) + b.sum(Kind::Float)
        };
        for step in 0..20 {
            let lr = 1e-2 * (1.0 - step as f64 / 40.0);
            fused.set_lr(lr);
            torch.set_lr(lr);
            fused.backward_step(&loss(&wa, &ba)).expect("step");
            torch.backward_step(&loss(&wb, &bb));
        }
        for (a, b) in [(&wa, &wb), (&ba, &bb)] {
            let diff = (a - b).abs().max().double_value(&[]);
            let scale = b.abs().max().double_value(&[]).max(1.0);
            assert!(diff < 1e-5 * scale, "fused and libtorch AdamW differ by {diff}");
        }
        assert!(!wa.is_contiguous(), "the weight keeps its layout");
    }

    #[test]
    fn first_step_known_answer() {
        // t = 1: m = 0.1 g, v = 0.001 g², so the step is lr · sign(g)
        // (up to eps) after the decay p (1 - lr wd).
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var_copy("w", &Tensor::from_slice(&[1.0f32, -2.0, 0.5]));
        let mut opt = FusedAdamW::new(vs.trainable_variables(), 0.1, 0.5).expect("optimiser");
        let g = Tensor::from_slice(&[3.0f32, -0.25, 0.0]);
        opt.step_with(&[g]).expect("step");
        let got = Vec::<f32>::try_from(&w).expect("floats");
        let want = [1.0 * 0.95 - 0.1, -2.0 * 0.95 + 0.1, 0.5 * 0.95];
        for (a, b) in got.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{got:?} against {want:?}");
        }
        // An undefined gradient leaves the variable alone.
        opt.step_with(&[Tensor::new()]).expect("step");
        assert_eq!(Vec::<f32>::try_from(&w).expect("floats"), got);
        assert!(opt.step_with(&[]).is_err(), "a gradient count that does not match is an error");
    }

    #[test]
    fn a_gradient_in_another_layout_is_laid_out_as_its_variable() {
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().zeros("w", &[2, 3, 2, 2]);
        tch::no_grad(|| w.shallow_clone().set_data(&crate::model::channels_last(&w)));
        let mut opt = FusedAdamW::new(vs.trainable_variables(), 0.1, 0.0).expect("optimiser");
        // A contiguous gradient: +1 on one element, -1 on another.
        let g = Tensor::zeros([2, 3, 2, 2], (Kind::Float, Device::Cpu));
        let _ = g.get(0).get(1).get(0).get(1).fill_(1.0);
        let _ = g.get(1).get(2).get(1).get(0).fill_(-1.0);
        opt.step_with(&[g]).expect("step");
        assert!((w.double_value(&[0, 1, 0, 1]) + 0.1).abs() < 1e-6);
        assert!((w.double_value(&[1, 2, 1, 0]) - 0.1).abs() < 1e-6);
        assert!((w.abs().sum(Kind::Float).double_value(&[]) - 0.2).abs() < 1e-6, "the other elements stay at zero");
    }

    #[test]
    fn blend_matches_the_two_tensor_operations_bit_for_bit() {
        let avg = Tensor::randn([1000], (Kind::Float, Device::Cpu));
        let value = Tensor::randn([1000], (Kind::Float, Device::Cpu));
        let d = 0.9993;
        let want = &avg * d + &value * (1.0 - d);
        assert!(blend_into(&avg, &value, d));
        assert_eq!(Vec::<f32>::try_from(&avg).expect("f"), Vec::<f32>::try_from(&want).expect("f"));
        assert!(!blend_into(&avg, &avg, d), "an average is not blended into itself");
        assert!(!blend_into(&avg, &value.to_kind(Kind::Double), d), "f32 only");
    }

    #[test]
    fn layouts_differ_only_where_a_dimension_has_an_order() {
        let t = Tensor::zeros([4, 3, 1, 1], (Kind::Float, Device::Cpu));
        // The same memory with other strides on the size-1 dimensions.
        let odd = t.as_strided([4, 3, 1, 1], [3, 1, 7, 9], None);
        assert_ne!(odd.stride(), t.stride());
        assert!(same_layout(&odd, &t), "the elements lie in the same order");
        assert_eq!(dense_f32(&odd), Some(12));
        let wide = Tensor::zeros([4, 3, 2, 2], (Kind::Float, Device::Cpu));
        assert!(!same_layout(&crate::model::channels_last(&wide), &wide));
        assert!(!same_layout(&t, &t.view([4, 3, 1])), "different sizes");
    }

    #[test]
    fn dense_layouts_are_recognised() {
        let t = Tensor::zeros([2, 3, 4, 5], (Kind::Float, Device::Cpu));
        assert_eq!(dense_f32(&t), Some(120));
        assert_eq!(dense_f32(&crate::model::channels_last(&t)), Some(120));
        assert_eq!(dense_f32(&t.narrow(3, 0, 2)), None, "a slice leaves gaps");
        assert_eq!(dense_f32(&t.to_kind(Kind::BFloat16)), None);
        assert_eq!(dense_f32(&Tensor::zeros([1, 1], (Kind::Float, Device::Cpu))), Some(1));
    }
}
