//! Experiment configuration: one TOML file per row of the paper's table.
//!
//! Every field has a default; unknown keys are errors (a typo must not
//! silently train the wrong experiment). The resolved config is saved in
//! each run directory.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use slamdoom_agent::learner::LearnerConfig;
use slamdoom_agent::replay::PerConfig;
use slamdoom_doom::EnvConfig;
pub use slamdoom_encode::InputConfig;

/// A whole experiment.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Experiment name (default "experiment"); runs go to runs/<name>-s<seed>.
    pub name: String,
    /// Root seed: environments, exploration, replay and weights derive from it.
    pub seed: u64,
    /// The game (scenario, resolution, frame skip, actions, reward).
    pub env: EnvConfig,
    /// What the network sees.
    pub input: InputConfig,
    /// The learner (network head, targets, optimiser).
    pub learner: LearnerConfig,
    /// Replay memory.
    pub replay: ReplayConfig,
    /// The training loop.
    pub train: TrainConfig,
}

/// Replay memory settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Transitions kept (default 500,000: 7.1 GB with FPV + map planes,
    /// 3.5 GB FPV only, at 84x84; fits this 24 GiB machine with room for
    /// the engines).
    pub capacity: usize,
    /// n of n-step returns (default 1: plain DQN).
    pub n_step: usize,
    /// Proportional prioritised replay (default off).
    pub prioritized: Option<PerConfig>,
    /// What an episode cut short by the time limit (or an engine crash)
    /// stores (default `bootstrap`: its last transitions bootstrap from the
    /// last state seen; `terminal`: stored as a death, as DeepMind's 2015
    /// code and so the paper did).
    pub truncation: Truncation,
}

/// How the replay stores an episode cut short rather than ended.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Truncation {
    /// Not an end of the game's value: bootstrap (Gymnasium's `truncated`).
    #[default]
    Bootstrap,
    /// As a termination: no bootstrap (the 2015 DQN code's rule).
    Terminal,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self { capacity: 500_000, n_step: 1, prioritized: None, truncation: Truncation::Bootstrap }
    }
}

/// The training loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Environment steps in all (default 10,000,000).
    pub total_steps: u64,
    /// Steps of random play before learning (default 50,000).
    pub learning_starts: u64,
    /// Environment steps per update (default 4).
    pub train_every: u64,
    /// Exploration at the start (default 1.0).
    pub eps_start: f64,
    /// Exploration after the decay (default 0.1).
    pub eps_end: f64,
    /// Steps over which exploration decays linearly (default 1,000,000).
    pub eps_decay_steps: u64,
    /// Parallel games (default 2, the best on 2 cores).
    pub workers: usize,
    /// Steps between evaluations (default 100,000; 0 = never during training).
    pub eval_every: u64,
    /// Episodes per periodic evaluation (default 10).
    pub eval_episodes: u32,
    /// Exploration during evaluation (default 0.05).
    pub eval_eps: f64,
    /// Steps between checkpoints (default 50,000).
    pub checkpoint_every: u64,
    /// Save the replay memory with each checkpoint, so that a resumed run
    /// samples what the uninterrupted one would have (default true; only
    /// the chunks written since the last checkpoint are rewritten).
    pub checkpoint_replay: bool,
    /// Torch intra-op threads (default 0: every core).
    pub threads: usize,
    /// Rewards are multiplied by this before they are stored (default 1.0;
    /// e.g. 0.01 for `basic`, whose rewards are in the hundreds). Logged and
    /// evaluated rewards are never scaled.
    pub reward_scale: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            total_steps: 10_000_000,
            learning_starts: 50_000,
            train_every: 4,
            eps_start: 1.0,
            eps_end: 0.1,
            eps_decay_steps: 1_000_000,
            workers: 2,
            eval_every: 100_000,
            eval_episodes: 10,
            eval_eps: 0.05,
            checkpoint_every: 50_000,
            checkpoint_replay: true,
            threads: 0,
            reward_scale: 1.0,
        }
    }
}

/// Settings of type `T` from a TOML file (`what` names them in errors:
/// "reading config F", "in config F"): the fields given, the defaults for
/// the others where `T` has them; an unknown key is an error that names it.
pub(crate) fn read_toml<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {what} {}", path.display()))?;
    parse_toml(&text).with_context(|| format!("in {what} {}", path.display()))
}

/// Settings of type `T` from TOML text (see [`read_toml`]).
pub(crate) fn parse_toml<T: serde::de::DeserializeOwned>(text: &str) -> Result<T> {
    Ok(toml::from_str(text)?)
}

impl Config {
    /// Reads and validates a TOML file.
    pub fn load(path: &Path) -> Result<Self> {
        let cfg: Config = read_toml(path, "config")?;
        cfg.validate().with_context(|| format!("in config {}", path.display()))?;
        Ok(cfg)
    }

    /// Checks what serde cannot.
    pub fn validate(&self) -> Result<()> {
        if self.input.channels() == 0 {
            bail!("input needs the FPV, a map, or both");
        }
        if self.input.stack == 0 {
            bail!("input.stack must be at least 1");
        }
        if self.train.workers == 0 || self.train.train_every == 0 {
            bail!("train.workers and train.train_every must be at least 1");
        }
        if self.replay.n_step == 0 || self.replay.capacity < 1000 {
            bail!("replay.n_step must be >= 1 and replay.capacity >= 1000");
        }
        self.env.validate()?;
        self.input.render.validate()?;
        Ok(())
    }

    /// What in the schedules does not fit the run's budget: a target network
    /// never refreshed, exploration or the importance-sampling exponent
    /// still annealing at the end, learning starting late. Empty when all
    /// fit; `slamdoom train` warns with each line.
    pub fn schedule_problems(&self) -> Vec<String> {
        let (t, total) = (&self.train, self.train.total_steps);
        let mut out = Vec::new();
        let target = self.learner.target_update_steps;
        if t.learning_starts.saturating_add(target) >= total {
            out.push(format!(
                "the target network is never refreshed: learning starts at step {} and the first copy is due \
                 {target} steps later, past total_steps {total}",
                t.learning_starts
            ));
        }
        if t.eps_decay_steps > total {
            let end = slamdoom_agent::schedule::linear(t.eps_start, t.eps_end, t.eps_decay_steps, total);
            out.push(format!(
                "exploration decays over {} steps but the run has {total}: epsilon ends at {end:.2}, not {}",
                t.eps_decay_steps, t.eps_end
            ));
        }
        if let Some(per) = &self.replay.prioritized
            && per.beta_steps > total
        {
            out.push(format!(
                "prioritised replay's beta reaches 1 after {} steps but the run has {total}",
                per.beta_steps
            ));
        }
        if t.learning_starts > total / 5 {
            out.push(format!("learning starts at step {} of {total}: after a fifth of the run", t.learning_starts));
        }
        out
    }

    /// The environment configuration with exactly the buffers the input
    /// needs: the oracle maps the labels (visible objects) and the sectors;
    /// the reconstructed ones the depth, and the sectors only to start each
    /// episode (they never read them).
    pub fn env_config(&self) -> EnvConfig {
        self.input.env_config(&self.env)
    }

    /// Input planes of the network.
    pub fn in_channels(&self) -> usize {
        self.input.channels() * self.input.stack
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_keys_are_rejected_and_defaults_fill_the_rest() {
        let err = toml::from_str::<Config>("name = 'x'\n[train]\ntotal_stepz = 5\n").expect_err("typo");
        assert!(err.to_string().contains("total_stepz"), "{err}");
        let c: Config = toml::from_str("name = 'osm'\n[input.map]\nkind = 'oracle'\n").expect("parses");
        assert_eq!(c.in_channels(), 8);
        assert!(c.env_config().buffers.labels && c.env_config().buffers.sectors);
        assert!(!Config::default().env_config().buffers.labels);
        let no_input: Config = toml::from_str("[input]\nfpv = false\n").expect("parses");
        assert!(no_input.validate().is_err());
    }
}

#[cfg(test)]
mod shipped_configs {
    use super::*;

    /// Every TOML in configs/ and configs/screens/ parses, validates, and has
    /// schedules that fit its budget (a target refresh that happens,
    /// exploration and beta done by the end, learning from early on).
    #[test]
    fn all_configs_load_with_schedules_that_fit_their_budget() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let mut n = 0;
        for dir in [root.clone(), root.join("screens")] {
            for e in std::fs::read_dir(&dir).expect("configs/") {
                let p = e.expect("entry").path();
                if p.extension().is_some_and(|x| x == "toml") {
                    let cfg = Config::load(&p).unwrap_or_else(|err| panic!("{}: {err:#}", p.display()));
                    let problems = cfg.schedule_problems();
                    assert!(problems.is_empty(), "{}: {problems:?}", p.display());
                    n += 1;
                }
            }
        }
        assert!(n >= 11, "only {n} configs");
    }

    #[test]
    fn schedules_that_outlast_the_run_are_reported() {
        let c: Config =
            toml::from_str("[train]\ntotal_steps = 30000\nlearning_starts = 5000\neps_decay_steps = 25000\n")
                .expect("parses");
        assert_eq!(c.schedule_problems(), Vec::<String>::new(), "10k-step copies from 5k: refreshed at 10k, 20k, 30k");
        let c: Config = toml::from_str(
            "[train]\ntotal_steps = 500000\nlearning_starts = 50000\n[replay.prioritized]\nalpha = 0.6\n",
        )
        .expect("parses");
        let p = c.schedule_problems();
        assert_eq!(p.len(), 2, "{p:?}");
        assert!(p[0].contains("epsilon ends at 0.55"), "{p:?}");
        assert!(p[1].contains("beta reaches 1 after 1000000"), "{p:?}");
        let c: Config = toml::from_str("[train]\ntotal_steps = 12000\nlearning_starts = 2000\neps_decay_steps = 100\n")
            .expect("parses");
        assert!(c.schedule_problems()[0].contains("never refreshed"), "{:?}", c.schedule_problems());
    }
}
