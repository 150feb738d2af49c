//! The learner's optimisers, written out so that their state is a set of
//! named tensors that checkpoints save and load like the weights (tch's
//! built-in optimisers keep their state out of reach).
//!
//! RMSProp as DeepMind's DQN used it (centered: the running mean of the
//! gradient is subtracted inside the square root):
//!
//!   g_avg  <- a g_avg + (1 - a) g
//!   sq_avg <- a sq_avg + (1 - a) g^2
//!   p      <- p - lr g / sqrt(sq_avg - g_avg^2 + eps)      (centered)
//!   p      <- p - lr g / (sqrt(sq_avg) + eps)              (plain)
//!
//! Adam (Kingma and Ba 2015) as Rainbow, Dopamine and CleanRL train DQN
//! with it, bias-corrected, on step count t:
//!
//!   m <- b1 m + (1 - b1) g,   v <- b2 v + (1 - b2) g^2
//!   p <- p - lr (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)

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

/// Adam settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdamConfig {
    /// Learning rate (default 6.25e-5, Rainbow's; CleanRL uses 1e-4).
    pub lr: f64,
    /// Decay of the first moment (default 0.9).
    pub beta1: f64,
    /// Decay of the second moment (default 0.999).
    pub beta2: f64,
    /// Added to the root of the second moment (default 4.8e-3: Rainbow's
    /// 1.5e-4 for a loss averaged over the batch, times the batch of 32,
    /// since this learner differentiates the batch's sum).
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self { lr: 6.25e-5, beta1: 0.9, beta2: 0.999, eps: 4.8e-3 }
    }
}

/// Which optimiser the learner uses, with its settings. In TOML:
/// `[learner.optimizer]` with `kind = "rmsprop"` (the default, the paper's)
/// or `kind = "adam"`, and the chosen one's settings beside it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum OptimizerConfig {
    /// DeepMind's RMSProp (Mnih et al. 2015).
    Rmsprop(RmsPropConfig),
    /// Adam.
    Adam(AdamConfig),
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        OptimizerConfig::Rmsprop(RmsPropConfig::default())
    }
}

impl OptimizerConfig {
    /// The learning rate.
    pub fn lr(&self) -> f64 {
        match self {
            OptimizerConfig::Rmsprop(c) => c.lr,
            OptimizerConfig::Adam(c) => c.lr,
        }
    }
}

/// An optimiser over the trainable variables of one `VarStore`.
pub enum Optimizer {
    /// RMSProp.
    RmsProp(RmsProp),
    /// Adam.
    Adam(Adam),
}

impl Optimizer {
    /// The optimiser `cfg` names, tracking every variable of `vs`.
    pub fn new(vs: &nn::VarStore, cfg: &OptimizerConfig) -> Self {
        match cfg {
            OptimizerConfig::Rmsprop(c) => Optimizer::RmsProp(RmsProp::new(vs, c.clone())),
            OptimizerConfig::Adam(c) => Optimizer::Adam(Adam::new(vs, c.clone())),
        }
    }

    /// The parameters, in the order [`Optimizer::step_with`] takes gradients.
    pub fn parameters(&self) -> Vec<Tensor> {
        match self {
            Optimizer::RmsProp(o) => o.parameters(),
            Optimizer::Adam(o) => o.parameters(),
        }
    }

    /// One update with gradients in [`Optimizer::parameters`] order.
    pub fn step_with(&mut self, grads: &[Tensor]) {
        match self {
            Optimizer::RmsProp(o) => o.step_with(grads),
            Optimizer::Adam(o) => o.step_with(grads),
        }
    }

    /// The state as named tensors (for safetensors checkpoints).
    pub fn named_state(&self) -> Vec<(String, Tensor)> {
        match self {
            Optimizer::RmsProp(o) => o.named_state(),
            Optimizer::Adam(o) => o.named_state(),
        }
    }

    /// Restores the state saved by [`Optimizer::named_state`].
    pub fn load_state(&mut self, named: &[(String, Tensor)]) -> Result<(), String> {
        match self {
            Optimizer::RmsProp(o) => o.load_state(named),
            Optimizer::Adam(o) => o.load_state(named),
        }
    }
}

/// Adam's state for the trainable variables of one `VarStore`.
pub struct Adam {
    cfg: AdamConfig,
    params: Vec<(String, Tensor)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Steps taken (a 1-element f64 tensor, so that it checkpoints with the
    /// moments).
    t: Tensor,
}

impl Adam {
    /// Tracks every variable of `vs` (sorted by name, so the order is stable).
    pub fn new(vs: &nn::VarStore, cfg: AdamConfig) -> Self {
        let mut params: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let m = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let v = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let t = Tensor::zeros([1], (tch::Kind::Double, tch::Device::Cpu));
        Self { cfg, params, m, v, t }
    }

    /// The parameters, in the order [`Adam::step_with`] takes gradients.
    pub fn parameters(&self) -> Vec<Tensor> {
        self.params.iter().map(|(_, p)| p.shallow_clone()).collect()
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.t.double_value(&[0]) as u64
    }

    /// One update with gradients in [`Adam::parameters`] order; undefined
    /// gradients are skipped.
    pub fn step_with(&mut self, grads: &[Tensor]) {
        let c = &self.cfg;
        let t = self.steps() + 1;
        let _ = self.t.fill_(t as f64);
        // The bias corrections folded into the step size and epsilon:
        // lr * m_hat / (sqrt(v_hat) + eps) = lr_t * m / (sqrt(v) + eps_t).
        let (bc1, bc2) = (1.0 - c.beta1.powi(t as i32), 1.0 - c.beta2.powi(t as i32));
        let lr_t = c.lr * bc2.sqrt() / bc1;
        let eps_t = c.eps * bc2.sqrt();
        tch::no_grad(|| {
            for (i, ((_, p), g)) in self.params.iter_mut().zip(grads).enumerate() {
                if !g.defined() {
                    continue;
                }
                let _ = self.m[i].lerp_(g, 1.0 - c.beta1);
                let _ = self.v[i].lerp_(&g.square(), 1.0 - c.beta2);
                let denom = self.v[i].sqrt().g_add_scalar_(eps_t);
                let _ = p.addcdiv_(&(&self.m[i] * -lr_t), &denom);
            }
        });
    }

    /// The state as named tensors (for safetensors checkpoints).
    pub fn named_state(&self) -> Vec<(String, Tensor)> {
        let mut v = vec![("adam_t".to_owned(), self.t.shallow_clone())];
        for (i, (name, _)) in self.params.iter().enumerate() {
            v.push((format!("m/{name}"), self.m[i].shallow_clone()));
            v.push((format!("v/{name}"), self.v[i].shallow_clone()));
        }
        v
    }

    /// Restores the state saved by [`Adam::named_state`].
    pub fn load_state(&mut self, named: &[(String, Tensor)]) -> Result<(), String> {
        let find = |k: &str| named.iter().find(|(n, _)| n == k).map(|(_, t)| t);
        let t = find("adam_t").ok_or("optimiser state misses adam_t (saved by another optimiser?)")?;
        let t = t.to_kind(tch::Kind::Double).to_device(tch::Device::Cpu);
        for (i, (name, _)) in self.params.iter().enumerate() {
            let m = find(&format!("m/{name}")).ok_or_else(|| format!("optimiser state misses m/{name}"))?;
            let v = find(&format!("v/{name}")).ok_or_else(|| format!("optimiser state misses v/{name}"))?;
            tch::no_grad(|| {
                self.m[i].copy_(m);
                self.v[i].copy_(v);
            });
        }
        tch::no_grad(|| self.t.copy_(&t));
        Ok(())
    }
}

/// RMSProp's state for the trainable variables of one `VarStore`.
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
            let sq = find(format!("sq/{name}"))
                .ok_or_else(|| format!("optimiser state misses sq/{name} (saved by another optimiser?)"))?;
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
    fn adam_known_answer_and_state_round_trip() {
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var("w", &[1], nn::Init::Const(1.0));
        let cfg = AdamConfig { lr: 0.1, beta1: 0.5, beta2: 0.75, eps: 0.01 };
        let mut opt = Adam::new(&vs, cfg.clone());
        let grads = |w: &Tensor| Tensor::run_backward(&[(w * 2.0).sum(Kind::Float)], &[w], false, false);
        // Step 1, g = 2: m = 1, v = 1; m_hat = 2, v_hat = 4;
        // p = 1 - 0.1 * 2 / (2 + 0.01).
        opt.step_with(&grads(&w));
        let e1 = 1.0 - 0.1 * 2.0 / (2.0 + 0.01);
        assert!((w.double_value(&[0]) - e1).abs() < 1e-6, "{}", w.double_value(&[0]));
        // Step 2, g = 2: m = 1.5, v = 0.75 + 1 = 1.75; m_hat = 1.5 / 0.75 = 2,
        // v_hat = 1.75 / (1 - 0.5625) = 4; p -= 0.1 * 2 / (2 + 0.01).
        opt.step_with(&grads(&w));
        let e2 = e1 - 0.1 * 2.0 / ((1.75f64 / 0.4375).sqrt() + 0.01);
        assert!((w.double_value(&[0]) - e2).abs() < 1e-6);
        assert_eq!(opt.steps(), 2);
        // A second optimiser loaded with the state takes the same third step.
        let vs2 = nn::VarStore::new(Device::Cpu);
        let w2 = vs2.root().var("w", &[1], nn::Init::Const(w.double_value(&[0])));
        let mut opt2 = Adam::new(&vs2, cfg);
        opt2.load_state(&opt.named_state()).expect("load");
        assert_eq!(opt2.steps(), 2);
        opt.step_with(&grads(&w));
        opt2.step_with(&grads(&w2));
        assert!((w.double_value(&[0]) - w2.double_value(&[0])).abs() < 1e-9);
        // RMSProp's state is refused by Adam, and the reverse.
        let rms = RmsProp::new(&vs, RmsPropConfig::default());
        assert!(opt2.load_state(&rms.named_state()).is_err());
        let mut rms = RmsProp::new(&vs, RmsPropConfig::default());
        assert!(rms.load_state(&opt2.named_state()).is_err());
    }

    #[test]
    fn optimizer_config_reads_its_kind_from_toml() {
        #[derive(Deserialize)]
        struct L {
            optimizer: OptimizerConfig,
        }
        let l: L = toml::from_str("[optimizer]\nkind = 'adam'\nlr = 1e-4\n").expect("adam");
        assert_eq!(l.optimizer, OptimizerConfig::Adam(AdamConfig { lr: 1e-4, ..Default::default() }));
        let l: L = toml::from_str("[optimizer]\nkind = 'rmsprop'\n").expect("rmsprop");
        assert_eq!(l.optimizer, OptimizerConfig::default());
        assert!(toml::from_str::<L>("[optimizer]\nkind = 'adam'\nlrr = 1e-4\n").is_err(), "a typo is refused");
        assert!(toml::from_str::<L>("[optimizer]\nkind = 'sgd'\n").is_err());
        assert!(toml::from_str::<L>("[optimizer]\nlr = 1e-4\n").is_err(), "the kind is required");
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
