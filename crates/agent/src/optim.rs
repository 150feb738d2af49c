//! RMSProp as DeepMind's DQN used it (centered: the running mean of the
//! gradient is subtracted inside the square root), written out so that its
//! state is a set of named tensors that checkpoints save and load like the
//! weights (tch's built-in optimisers keep their state out of reach).
//!
//!   g_avg  <- a g_avg + (1 - a) g
//!   sq_avg <- a sq_avg + (1 - a) g^2
//!   p      <- p - lr g / sqrt(sq_avg - g_avg^2 + eps)      (centered)
//!   p      <- p - lr g / (sqrt(sq_avg) + eps)              (plain)

use serde::{Deserialize, Serialize};
use tch::{Tensor, nn};

/// RMSProp settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RmsPropConfig {
    /// Learning rate (default 2.5e-4, Mnih et al. 2015).
    pub lr: f64,
    /// Decay of the running averages (default 0.95).
    pub alpha: f64,
    /// Added under the square root (default 0.01).
    pub eps: f64,
    /// Subtract the mean gradient (DeepMind's variant; default true).
    pub centered: bool,
}

impl Default for RmsPropConfig {
    fn default() -> Self {
        Self { lr: 2.5e-4, alpha: 0.95, eps: 0.01, centered: true }
    }
}

/// Optimiser state for the trainable variables of one `VarStore`.
pub struct RmsProp {
    cfg: RmsPropConfig,
    params: Vec<(String, Tensor)>,
    sq: Vec<Tensor>,
    g_avg: Vec<Tensor>,
}

impl RmsProp {
    /// Tracks every variable of `vs` (sorted by name, so the order is stable).
    pub fn new(vs: &nn::VarStore, cfg: RmsPropConfig) -> Self {
        let mut params: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let sq = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let g_avg = params.iter().map(|(_, p)| p.zeros_like()).collect();
        Self { cfg, params, sq, g_avg }
    }

    /// Zeroes the gradients.
    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            p.zero_grad();
        }
    }

    /// Applies one update from the current gradients.
    pub fn step(&mut self) {
        let grads: Vec<Tensor> = self.params.iter().map(|(_, p)| p.grad()).collect();
        self.step_with(&grads);
    }

    /// The parameters, in the order [`RmsProp::step_with`] takes gradients.
    pub fn parameters(&self) -> Vec<Tensor> {
        self.params.iter().map(|(_, p)| p.shallow_clone()).collect()
    }

    /// One update with gradients given in [`RmsProp::parameters`] order
    /// (e.g. from `Tensor::run_backward`, which hands back fresh gradient
    /// tensors: no zeroing and accumulating into `.grad`, like PyTorch's
    /// `zero_grad(set_to_none=True)`). Undefined gradients are skipped.
    pub fn step_with(&mut self, grads: &[Tensor]) {
        let (a, lr, eps) = (self.cfg.alpha, self.cfg.lr, self.cfg.eps);
        tch::no_grad(|| {
            for (i, ((_, p), g)) in self.params.iter_mut().zip(grads).enumerate() {
                if !g.defined() {
                    continue;
                }
                // In place where possible: the first FC layer alone holds
                // 1.6 M weights, so every pass over the state costs.
                let _ = self.sq[i].lerp_(&g.square(), 1.0 - a);
                let denom = if self.cfg.centered {
                    let _ = self.g_avg[i].lerp_(g, 1.0 - a);
                    // sqrt(sq - g_avg² + eps), built in one buffer.
                    let mut d = self.g_avg[i].square();
                    let _ = d.neg_().g_add_(&self.sq[i]).g_add_scalar_(eps).sqrt_();
                    d
                } else {
                    self.sq[i].sqrt().g_add_scalar_(eps)
                };
                let _ = p.addcdiv_(&(g * -lr), &denom);
            }
        });
    }

    /// The state as named tensors (for safetensors checkpoints).
    pub fn named_state(&self) -> Vec<(String, Tensor)> {
        let mut v = Vec::new();
        for (i, (name, _)) in self.params.iter().enumerate() {
            v.push((format!("sq/{name}"), self.sq[i].shallow_clone()));
            v.push((format!("gavg/{name}"), self.g_avg[i].shallow_clone()));
        }
        v
    }

    /// Restores the state saved by [`RmsProp::named_state`].
    pub fn load_state(&mut self, named: &[(String, Tensor)]) -> Result<(), String> {
        let find = |k: String| named.iter().find(|(n, _)| *n == k).map(|(_, t)| t);
        for (i, (name, _)) in self.params.iter().enumerate() {
            let sq = find(format!("sq/{name}")).ok_or_else(|| format!("optimiser state misses sq/{name}"))?;
            let ga = find(format!("gavg/{name}")).ok_or_else(|| format!("optimiser state misses gavg/{name}"))?;
            tch::no_grad(|| {
                self.sq[i].copy_(sq);
                self.g_avg[i].copy_(ga);
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn one_step_known_answer() {
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var("w", &[1], nn::Init::Const(1.0));
        let cfg = RmsPropConfig { lr: 0.1, alpha: 0.5, eps: 0.01, centered: true };
        let mut opt = RmsProp::new(&vs, cfg);
        opt.zero_grad();
        (&w * 2.0).sum(Kind::Float).backward(); // g = 2
        opt.step();
        // sq = 0.5*4 = 2, g_avg = 0.5*2 = 1, denom = sqrt(2 - 1 + 0.01)
        let expect = 1.0 - 0.1 * 2.0 / (1.01f64).sqrt();
        assert!((w.double_value(&[0]) - expect).abs() < 1e-6);
        let st = opt.named_state();
        assert_eq!(st.len(), 2);
        assert!((st[0].1.double_value(&[0]) - 2.0).abs() < 1e-6);
        // A second step with g = 2: sq = 0.5*2 + 0.5*4 = 3, g_avg = 1.5,
        // denominator sqrt(3 - 2.25 + 0.01).
        opt.zero_grad();
        (&w * 2.0).sum(Kind::Float).backward();
        opt.step();
        let expect2 = expect - 0.1 * 2.0 / (0.76f64).sqrt();
        assert!((w.double_value(&[0]) - expect2).abs() < 1e-6);
    }

    #[test]
    fn plain_rmsprop_known_answer() {
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var("w", &[1], nn::Init::Const(1.0));
        let cfg = RmsPropConfig { lr: 0.1, alpha: 0.5, eps: 0.01, centered: false };
        let mut opt = RmsProp::new(&vs, cfg);
        opt.zero_grad();
        (&w * 2.0).sum(Kind::Float).backward();
        opt.step();
        // sq = 0.5 * 4 = 2; step = lr g / (sqrt(sq) + eps).
        let expect = 1.0 - 0.1 * 2.0 / (2f64.sqrt() + 0.01);
        assert!((w.double_value(&[0]) - expect).abs() < 1e-6);
    }
}
