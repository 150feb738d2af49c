//! One god-mode episode of deathmatch walked by the explore policy, frame
//! by frame: what the diagnostics in `examples/` measure their rules on.

use slamdoom_core::Observation;
use slamdoom_doom::policy::{ExplorePolicy, Policy};
use slamdoom_doom::{Buffers, Env, EnvConfig};

use crate::{Error, Result};

/// An explore run: the engine, the policy and the current frame.
pub struct ExploreRun {
    env: Env,
    policy: ExplorePolicy,
    obs: Observation,
    started: bool,
}

impl ExploreRun {
    /// Starts the engine with `buffers` (god mode: one long episode) and
    /// the episode and policy with `seed`.
    pub fn start(buffers: Buffers, seed: u64) -> Result<Self> {
        let mut env = Env::new(EnvConfig { buffers, god_mode: true, ..EnvConfig::default() })?;
        let policy = ExplorePolicy::new(env.action_set(), seed).ok_or(Error::NoExploreActions)?;
        let obs = env.reset(seed)?;
        Ok(Self { env, policy, obs, started: false })
    }

    /// The next frame: the episode's first on the first call, then one
    /// policy step each; `None` once the episode has ended.
    pub fn next_frame(&mut self) -> Result<Option<&Observation>> {
        if self.started {
            let s = self.env.step(self.policy.act(&self.obs))?;
            if s.done {
                return Ok(None);
            }
            self.obs = s.obs;
        }
        self.started = true;
        Ok(Some(&self.obs))
    }

    /// Stops the engine.
    pub fn close(self) {
        self.env.close();
    }
}
