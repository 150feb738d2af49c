//! The DQN learner: online and target networks, the Bellman target, one
//! update per call. Pure maths; the trainer (in the CLI) owns the loop.
//!
//! Target of transition (s, a, R^(n), s', gamma^m):
//!   y = R^(n) + gamma^m * Q_target(s', argmax_a' Q(s', a'))   (double DQN)
//!   y = R^(n) + gamma^m * max_a' Q_target(s', a')             (DQN)
//! with gamma^m = 0 when the episode ended inside the n steps. The loss is
//! the Huber loss of Q(s, a) - y (Mnih et al.'s error clipping), weighted
//! by the importance weights of prioritised replay (1 otherwise).

use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Reduction, Tensor, nn};

use crate::optim::{Optimizer, OptimizerConfig};
use crate::qnet::{Bf16Weights, INPUT, QNet, channels_last, weights_channels_last};
use crate::replay::Batch;
use crate::{Error, Result};
pub use slamdoom_core::precision::{Precision, cpu_has_native_bf16};

/// Learner settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// Discount (default 0.99).
    pub gamma: f64,
    /// Minibatch size (default 32).
    pub batch_size: usize,
    /// Double DQN targets (van Hasselt et al. 2016; default false).
    pub double: bool,
    /// Dueling head (Wang et al. 2016; default false).
    pub dueling: bool,
    /// Huber loss threshold (default 1.0).
    pub huber_delta: f64,
    /// Agent (environment) steps between copies of the online network into
    /// the target network (default 10,000): DeepMind's `target_q`, which
    /// their code counts in agent steps (`numSteps % target_q`), as Dopamine
    /// counts its `target_update_period`. At one update per 4 steps, 10,000
    /// steps are 2,500 updates. The trainer calls
    /// [`Learner::sync_target_if_due`] with its step count.
    pub target_update_steps: u64,
    /// The optimiser (default DeepMind's RMSProp; `kind = "adam"` for Adam).
    pub optimizer: OptimizerConfig,
    /// Arithmetic of the update's hidden layers (default `auto`: bf16 mixed
    /// precision on a CPU with native bf16, f32 elsewhere). Acting and
    /// evaluation compute in f32 either way.
    pub precision: Precision,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            batch_size: 32,
            double: false,
            dueling: false,
            huber_delta: 1.0,
            target_update_steps: 10_000,
            optimizer: OptimizerConfig::default(),
            precision: Precision::default(),
        }
    }
}

/// What one update measured.
#[derive(Clone, Debug, Default)]
pub struct UpdateStats {
    /// Mean (weighted) Huber loss over the batch.
    pub loss: f64,
    /// Mean Q(s, a) over the batch.
    pub mean_q: f64,
    /// |TD error| per transition (for priorities).
    pub td_abs: Vec<f32>,
}

/// The Bellman targets of a batch: `y = R + discount * Q_target(s', a*)`,
/// with `a*` the online network's argmax at `s'` when `q_next_online` is
/// given (double DQN) and the target network's own otherwise (DQN).
/// `returns` and `discounts` are `[n]` (the n-step return and
/// gamma^m, 0 at a terminal), the Q-values `[n, actions]`.
pub fn bellman_targets(
    returns: &Tensor,
    discounts: &Tensor,
    q_next_target: &Tensor,
    q_next_online: Option<&Tensor>,
) -> Tensor {
    let next = match q_next_online {
        Some(qo) => q_next_target.gather(1, &qo.argmax(1, true), false).squeeze_dim(1),
        None => q_next_target.max_dim(1, false).0,
    };
    returns + discounts * next
}

/// Online + target networks and their optimiser.
pub struct Learner {
    cfg: LearnerConfig,
    device: Device,
    in_channels: i64,
    actions: i64,
    vs: nn::VarStore,
    online: QNet,
    target_vs: nn::VarStore,
    target: QNet,
    opt: Optimizer,
    updates: u64,
    /// `step / target_update_steps` at the last target copy.
    synced_period: u64,
    /// The target network's hidden weights in bf16 (mixed precision only),
    /// cast once per target sync.
    target_bf16: Option<Bf16Weights>,
}

impl Learner {
    /// A fresh learner for `in_channels` input planes and `actions` outputs.
    pub fn new(cfg: LearnerConfig, in_channels: usize, actions: usize, device: Device) -> Result<Self> {
        let (c, a) = (in_channels as i64, actions as i64);
        let vs = nn::VarStore::new(device);
        let online = QNet::new(&vs.root(), c, a, cfg.dueling);
        let mut target_vs = nn::VarStore::new(device);
        let target = QNet::new(&target_vs.root(), c, a, cfg.dueling);
        weights_channels_last(&vs);
        weights_channels_last(&target_vs);
        target_vs.copy(&vs)?;
        target_vs.freeze();
        let opt = Optimizer::new(&vs, &cfg.optimizer);
        let mut l = Self {
            cfg,
            device,
            in_channels: c,
            actions: a,
            vs,
            online,
            target_vs,
            target,
            opt,
            updates: 0,
            synced_period: 0,
            target_bf16: None,
        };
        l.cast_target();
        Ok(l)
    }

    /// Whether updates compute in bf16.
    pub fn uses_bf16(&self) -> bool {
        self.cfg.precision.uses_bf16(self.device == Device::Cpu)
    }

    fn cast_target(&mut self) {
        self.target_bf16 = self.uses_bf16().then(|| tch::no_grad(|| self.target.bf16_weights()));
    }

    /// The device the networks live on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// Updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The configuration.
    pub fn config(&self) -> &LearnerConfig {
        &self.cfg
    }

    fn states(&self, bytes: &[u8], n: usize) -> Tensor {
        channels_last(
            &Tensor::from_slice(bytes).view([n as i64, self.in_channels, INPUT, INPUT]).to_device(self.device),
        )
    }

    /// Greedy actions and the max Q of a batch of u8 states.
    pub fn greedy(&self, states: &[u8], n: usize) -> (Vec<usize>, Vec<f32>) {
        tch::no_grad(|| {
            let q = self.online.forward(&self.states(states, n));
            let (best, arg) = q.max_dim(1, false);
            let arg: Vec<i64> = Vec::try_from(arg.to_device(Device::Cpu)).unwrap_or_default();
            let best: Vec<f32> = Vec::try_from(best.to_device(Device::Cpu).to_kind(Kind::Float)).unwrap_or_default();
            (arg.into_iter().map(|a| a as usize).collect(), best)
        })
    }

    /// One gradient step on a batch (the target network is copied by
    /// [`Learner::sync_target_if_due`], on the trainer's step count).
    pub fn update(&mut self, b: &Batch) -> Result<UpdateStats> {
        let n = b.actions.len();
        let dev = self.device;
        let s = self.states(&b.states, n);
        let ns = self.states(&b.next_states, n);
        let a = Tensor::from_slice(&b.actions).to_device(dev).unsqueeze(1);
        let ret = Tensor::from_slice(&b.returns).to_device(dev);
        let disc = Tensor::from_slice(&b.discounts).to_device(dev);
        let w = Tensor::from_slice(&b.weights).to_device(dev);
        let bf16 = self.target_bf16.is_some();
        let online = |x: &Tensor| if bf16 { self.online.forward_bf16(x, None) } else { self.online.forward(x) };
        let y = tch::no_grad(|| {
            let qt = match &self.target_bf16 {
                Some(w) => self.target.forward_bf16(&ns, Some(w)),
                None => self.target.forward(&ns),
            };
            let qo = self.cfg.double.then(|| online(&ns));
            bellman_targets(&ret, &disc, &qt, qo.as_ref())
        });
        let q = online(&s).gather(1, &a, false).squeeze_dim(1);
        let per = q.huber_loss(&y, Reduction::None, self.cfg.huber_delta) * &w;
        // The gradient is of the SUM over the batch, as in DeepMind's DQN
        // (each sample's clipped TD error is backpropagated as is): their
        // RMSProp epsilon of 0.01 inside the square root is sized for
        // gradients of that scale; with a mean loss the steps would be ~32x
        // smaller and learning stalls. The logged loss is the mean.
        let loss = per.sum(Kind::Float);
        let loss_v = loss.double_value(&[]) / n as f64;
        if !loss_v.is_finite() {
            return Err(Error::NonFinite { update: self.updates, loss: loss_v });
        }
        // Gradients as fresh tensors (no zeroing + accumulating into .grad).
        let params = self.opt.parameters();
        let grads = Tensor::f_run_backward(&[&loss], &params, false, false)?;
        self.opt.step_with(&grads);
        self.updates += 1;
        let td: Vec<f32> = Vec::try_from((&q - &y).abs().detach().to_device(Device::Cpu)).unwrap_or_default();
        Ok(UpdateStats { loss: loss_v, mean_q: q.mean(Kind::Float).double_value(&[]), td_abs: td })
    }

    /// Copies the online network into the target network when `env_step`
    /// has crossed a multiple of `target_update_steps` since the last copy
    /// (the trainer advances by one step per game, so it may step over the
    /// multiple itself). Returns whether it copied.
    pub fn sync_target_if_due(&mut self, env_step: u64) -> Result<bool> {
        let period = env_step / self.cfg.target_update_steps.max(1);
        if period <= self.synced_period {
            return Ok(false);
        }
        self.synced_period = period;
        self.sync_target()?;
        Ok(true)
    }

    /// Copies the online weights into the target network.
    pub fn sync_target(&mut self) -> Result<()> {
        self.target_vs.copy(&self.vs)?;
        self.cast_target();
        Ok(())
    }

    /// Writes the online and target weights and the optimiser state to one
    /// safetensors file (atomically: a temporary file renamed into place).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (k, t) in self.vs.variables() {
            named.push((format!("online/{k}"), t));
        }
        for (k, t) in self.target_vs.variables() {
            named.push((format!("target/{k}"), t));
        }
        for (k, t) in self.opt.named_state() {
            named.push((format!("opt/{k}"), t));
        }
        let cpu: Vec<(String, Tensor)> =
            named.into_iter().map(|(k, t)| (k, t.to_device(Device::Cpu).contiguous())).collect();
        let tmp = path.with_extension("safetensors.tmp");
        Tensor::write_safetensors(&cpu, &tmp)?;
        std::fs::rename(&tmp, path).map_err(|e| Error::Io { path: path.to_path_buf(), source: e })?;
        Ok(())
    }

    /// Writes only the online network's weights, in f16, to one safetensors
    /// file (atomically): a compact agent to publish and evaluate (a third
    /// of the f32 weights alone; no target network, no optimiser state).
    pub fn export(&self, path: &Path) -> Result<()> {
        let named: Vec<(String, Tensor)> = self
            .vs
            .variables()
            .into_iter()
            .map(|(k, t)| (format!("online/{k}"), t.to_device(Device::Cpu).to_kind(Kind::Half).contiguous()))
            .collect();
        let tmp = path.with_extension("safetensors.tmp");
        Tensor::write_safetensors(&named, &tmp)?;
        std::fs::rename(&tmp, path).map_err(|e| Error::Io { path: path.to_path_buf(), source: e })?;
        Ok(())
    }

    /// Loads what [`Learner::save`] wrote, or what [`Learner::export`]
    /// wrote (the online weights alone: the target network becomes their
    /// copy and the optimiser starts afresh); the shapes must match.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        if !path.exists() {
            return Err(Error::MissingCheckpoint(path.to_path_buf()));
        }
        let named = Tensor::read_safetensors(path)?;
        let pick = |prefix: &str| -> Vec<(String, Tensor)> {
            named
                .iter()
                .filter_map(|(k, t)| k.strip_prefix(prefix).map(|s| (s.to_owned(), t.shallow_clone())))
                .collect()
        };
        load_into(&mut self.vs, &pick("online/"))?;
        let target = pick("target/");
        if target.is_empty() {
            self.target_vs.copy(&self.vs)?;
        } else {
            load_into(&mut self.target_vs, &target)?;
            self.opt.load_state(&pick("opt/")).map_err(Error::Checkpoint)?;
        }
        self.cast_target();
        Ok(())
    }

    /// Progress restored from a trainer state: the updates done and the
    /// environment step of the checkpoint (the target network saved with it
    /// is the copy of that step's period).
    pub fn set_progress(&mut self, updates: u64, env_step: u64) {
        self.updates = updates;
        self.synced_period = env_step / self.cfg.target_update_steps.max(1);
    }

    /// Input planes and actions, for checks against a config.
    pub fn shape(&self) -> (usize, usize) {
        (self.in_channels as usize, self.actions as usize)
    }
}

fn load_into(vs: &mut nn::VarStore, named: &[(String, Tensor)]) -> Result<()> {
    let vars = vs.variables();
    for (k, dst) in vars {
        let src = named.iter().find(|(n, _)| *n == k).map(|(_, t)| t).ok_or_else(|| {
            Error::Checkpoint(format!("checkpoint lacks variable '{k}' (different network configuration?)"))
        })?;
        if src.size() != dst.size() {
            return Err(Error::Checkpoint(format!(
                "variable '{k}' has shape {:?} in the checkpoint but {:?} here",
                src.size(),
                dst.size()
            )));
        }
        let mut d = dst;
        tch::no_grad(|| d.copy_(src));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::RmsPropConfig;
    use crate::replay::Batch;

    fn batch(n: usize, c: usize) -> Batch {
        let sb = c * 84 * 84;
        Batch {
            states: (0..n * sb).map(|i| (i % 251) as u8).collect(),
            next_states: (0..n * sb).map(|i| (i % 241) as u8).collect(),
            actions: (0..n).map(|i| (i % 3) as i64).collect(),
            returns: (0..n).map(|i| i as f32 * 0.1).collect(),
            discounts: (0..n).map(|i| if i % 2 == 0 { 0.99 } else { 0.0 }).collect(),
            weights: vec![1.0; n],
            slots: (0..n).collect(),
        }
    }

    #[test]
    fn target_known_answer_without_bootstrap() {
        // All discounts zero: y = R, so after many updates Q(s, a) -> R.
        let cfg = LearnerConfig {
            optimizer: OptimizerConfig::Rmsprop(RmsPropConfig { lr: 1e-3, ..Default::default() }),
            ..Default::default()
        };
        let mut l = Learner::new(cfg, 4, 3, Device::Cpu).expect("learner");
        let mut b = batch(4, 4);
        b.discounts = vec![0.0; 4];
        b.returns = vec![1.0, -1.0, 0.5, 2.0];
        let mut last = f64::INFINITY;
        // 600 updates: after 300 the loss was above 1e-3 in 1 of 10 runs
        // (0.0018 and 0.0043 seen; the initial weights are random), after
        // 600 it was below 5e-6 in all 10.
        for _ in 0..600 {
            last = l.update(&b).expect("update").loss;
        }
        assert!(last < 1e-3, "loss {last}");
        let st = l.update(&b).expect("update");
        assert!(st.td_abs.iter().all(|&e| e < 0.1), "{:?}", st.td_abs);
    }

    /// Whether the target network's weights equal the online network's.
    fn target_is_online(l: &Learner) -> bool {
        let online = l.vs.variables();
        l.target_vs.variables().iter().all(|(k, t)| online.get(k).is_some_and(|o| o.equal(t)))
    }

    #[test]
    fn target_is_copied_every_target_update_steps_agent_steps() {
        // Two games (the step advances by 2), one update per 4 steps, a copy
        // every 100 steps = 25 updates: the target equals the online network
        // exactly while no update has happened since the last copy, and the
        // copies fall at steps 100, 200, 300, 400.
        let cfg = LearnerConfig { target_update_steps: 100, ..Default::default() };
        let mut l = Learner::new(cfg, 4, 3, Device::Cpu).expect("learner");
        let b = batch(4, 4);
        let (mut since_copy, mut copies) = (0, Vec::new());
        for step in (2..=400u64).step_by(2) {
            if step % 4 == 0 {
                l.update(&b).expect("update");
                since_copy += 1;
            }
            if l.sync_target_if_due(step).expect("sync") {
                copies.push(step);
                since_copy = 0;
            }
            assert_eq!(target_is_online(&l), since_copy == 0, "step {step}, {since_copy} updates since the copy");
        }
        assert_eq!(copies, vec![100, 200, 300, 400]);
        assert_eq!(l.updates(), 100);
        // Stepping over a multiple (e.g. from 499 to 501) still copies once;
        // a resumed learner does not copy again within its period.
        assert!(!l.sync_target_if_due(499).expect("sync"));
        assert!(l.sync_target_if_due(501).expect("sync"));
        assert!(!l.sync_target_if_due(502).expect("sync"));
        l.set_progress(150, 650);
        assert!(!l.sync_target_if_due(699).expect("sync"));
        assert!(l.sync_target_if_due(700).expect("sync"));
    }

    #[test]
    fn bellman_targets_known_answers() {
        let t = |v: &[f32]| Tensor::from_slice(v);
        let qt = t(&[1.0, 5.0, 2.0, 3.0, 0.0, 4.0]).view([2, 3]);
        // The online net prefers action 0 in the first state, 2 in the second.
        let qo = t(&[9.0, 0.0, 0.0, 0.0, 0.0, 9.0]).view([2, 3]);
        let (ret, disc) = (t(&[0.5, -1.0]), t(&[0.9, 0.0]));
        // DQN: 0.5 + 0.9 * max(1, 5, 2) = 5.0; the terminal keeps its return.
        let dqn = Vec::<f32>::try_from(bellman_targets(&ret, &disc, &qt, None)).expect("values");
        assert_eq!(dqn, vec![5.0, -1.0]);
        // Double DQN: the target's value of the online argmax, 0.5 + 0.9 * 1.
        let ddqn = Vec::<f32>::try_from(bellman_targets(&ret, &disc, &qt, Some(&qo))).expect("values");
        assert!((ddqn[0] - 1.4).abs() < 1e-6 && ddqn[1] == -1.0, "{ddqn:?}");
        // And the learner runs with double targets.
        let mut l = Learner::new(LearnerConfig { double: true, ..Default::default() }, 4, 3, Device::Cpu).expect("l");
        l.update(&batch(2, 4)).expect("update runs with double targets");
    }

    #[test]
    fn mixed_precision_matches_f32_and_learns() {
        // The same weights give the same Q-values in bf16 within a few
        // percent of their scale, for both heads (bf16 keeps ~3 significant
        // digits a value; the dueling head's Q = V + A - mean A subtracts
        // rounded terms: 2.25% of |Q| was seen once from random weights, so
        // the bound is 4%).
        for dueling in [false, true] {
            let cfg = LearnerConfig { dueling, precision: Precision::Bf16, ..Default::default() };
            let l = Learner::new(cfg, 4, 3, Device::Cpu).expect("learner");
            let x = l.states(&batch(8, 4).states, 8);
            let (q32, q16) = tch::no_grad(|| (l.online.forward(&x), l.online.forward_bf16(&x, None)));
            assert_eq!(q16.kind(), Kind::Float);
            let err = (&q32 - &q16).abs().max().double_value(&[]);
            let scale = q32.abs().max().double_value(&[]);
            assert!(err <= 0.04 * scale + 1e-4, "dueling {dueling}: |dQ| {err} vs |Q| {scale}");
            // The frozen target's cached cast gives the online net's answer
            // right after a sync.
            let qt = tch::no_grad(|| l.target.forward_bf16(&x, l.target_bf16.as_ref()));
            assert!(qt.allclose(&q16, 0.0, 0.0, false));
        }
        // Gradients reach the f32 weights: the known-answer regression of
        // `target_known_answer_without_bootstrap` converges in bf16 too.
        let cfg = LearnerConfig {
            optimizer: OptimizerConfig::Rmsprop(RmsPropConfig { lr: 1e-3, ..Default::default() }),
            precision: Precision::Bf16,
            ..Default::default()
        };
        let mut l = Learner::new(cfg, 4, 3, Device::Cpu).expect("learner");
        assert!(l.uses_bf16());
        let mut b = batch(4, 4);
        b.discounts = vec![0.0; 4];
        b.returns = vec![1.0, -1.0, 0.5, 2.0];
        let first = l.update(&b).expect("update").loss;
        let mut last = first;
        for _ in 0..300 {
            last = l.update(&b).expect("update").loss;
        }
        assert!(last < 1e-2 && last < first / 20.0, "loss {first} -> {last}");
    }

    #[test]
    fn checkpoint_round_trip_restores_weights_and_optimiser() {
        let dir = std::env::temp_dir().join(format!("slamdoom-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp dir");
        let path = dir.join("model.safetensors");
        let mut a = Learner::new(LearnerConfig { dueling: true, ..Default::default() }, 8, 5, Device::Cpu).expect("a");
        let b = batch(4, 8);
        a.update(&b).expect("update");
        a.save(&path).expect("save");
        let mut c = Learner::new(LearnerConfig { dueling: true, ..Default::default() }, 8, 5, Device::Cpu).expect("c");
        c.load(&path).expect("load");
        let s = &b.states;
        assert_eq!(a.greedy(s, 4), c.greedy(s, 4));
        // Same optimiser state: the next update moves both the same way.
        let (la, lc) = (a.update(&b).expect("a").loss, c.update(&b).expect("c").loss);
        assert!((la - lc).abs() < 1e-9);
        assert_eq!(a.greedy(s, 4), c.greedy(s, 4));
        // The exported f16 agent acts as the f32 one, within f16's rounding.
        let agent = dir.join("agent.safetensors");
        c.export(&agent).expect("export");
        let mut e = Learner::new(LearnerConfig { dueling: true, ..Default::default() }, 8, 5, Device::Cpu).expect("e");
        e.load(&agent).expect("load exported");
        let x = c.states(s, 4);
        let (qc, qe) = tch::no_grad(|| (c.online.forward(&x), e.online.forward(&x)));
        let scale = qc.abs().max().double_value(&[]);
        assert!((&qc - &qe).abs().max().double_value(&[]) <= 0.01 * scale + 1e-4);
        assert!(std::fs::metadata(&agent).expect("agent").len() * 5 < std::fs::metadata(&path).expect("ckpt").len());
        // Shape mismatch and missing file are clear errors.
        let mut wrong = Learner::new(LearnerConfig::default(), 4, 5, Device::Cpu).expect("wrong");
        assert!(matches!(wrong.load(&path), Err(Error::Checkpoint(_))));
        assert!(matches!(wrong.load(&dir.join("nope.safetensors")), Err(Error::MissingCheckpoint(_))));
        let _ = std::fs::remove_dir_all(dir);
    }
}
