//! `EnvPool`: K games in K worker processes, stepped in parallel.
//!
//! A pool step sends every action first and then gathers every reply, so
//! the engines run at the same time on different cores while the caller
//! waits once. Finished episodes are reset in place (with the next seed of
//! that slot) and their first observation is handed back beside the
//! terminal step. A worker that crashes or hangs is killed, restarted, and
//! given a new episode; the other slots are not disturbed.

use crate::env::{Env, EnvConfig, Step};
use crate::python::PythonEnv;
use crate::{Error, Result};
use slamdoom_core::Observation;

/// What one slot of a pool step produced.
#[derive(Clone, Debug)]
pub struct PoolStep {
    /// The step itself. When `crashed`, the old episode is lost: `obs` is
    /// the first observation of the replacement episode, `done` is true and
    /// `stats` is `None` (treat it as a truncation, not a death).
    pub step: Step,
    /// When the episode ended: the first observation of the next one.
    pub next_obs: Option<Observation>,
    /// The worker crashed and was restarted during this step.
    pub crashed: bool,
}

impl PoolStep {
    /// The step of a slot whose worker crashed: the replacement episode's
    /// first observation `obs` as both the step's and the next episode's,
    /// no reward, done, no statistics.
    fn crashed(obs: Observation) -> Self {
        let step = Step { obs: obs.clone(), reward: 0.0, engine_reward: 0.0, done: true, stats: None };
        PoolStep { step, next_obs: Some(obs), crashed: true }
    }
}

/// Seed of episode `episode` in slot `slot` of a pool rooted at `root`
/// (SplitMix64 of the three: distinct, reproducible, 63 bits).
pub fn episode_seed(root: u64, slot: usize, episode: u64) -> u64 {
    let mut z = root ^ ((slot as u64) << 40) ^ episode.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (z ^ (z >> 31)) >> 1
}

/// K games stepped together.
pub struct EnvPool {
    envs: Vec<Env>,
    cfg: EnvConfig,
    py: PythonEnv,
    root_seed: u64,
    episodes: Vec<u64>,
    restarts: usize,
    sent: Vec<bool>,
}

impl EnvPool {
    /// Starts `workers` games (in parallel) with one root seed.
    pub fn new(cfg: EnvConfig, workers: usize, root_seed: u64) -> Result<Self> {
        if workers == 0 {
            return Err(Error::Config("a pool needs at least one worker".into()));
        }
        let py = PythonEnv::locate()?;
        let envs = std::thread::scope(|s| {
            let handles: Vec<_> = (0..workers).map(|_| s.spawn(|| Env::with_python(cfg.clone(), &py))).collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|_| Err(Error::Config("worker start-up thread panicked".into()))))
                .collect::<Result<Vec<_>>>()
        })?;
        Ok(Self { envs, cfg, py, root_seed, episodes: vec![0; workers], restarts: 0, sent: Vec::new() })
    }

    /// Number of games.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// True when the pool has no games (never: `new` refuses zero).
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Number of worker restarts so far.
    pub fn restarts(&self) -> usize {
        self.restarts
    }

    /// Number of actions of the (shared) action set.
    pub fn num_actions(&self) -> usize {
        self.envs[0].num_actions()
    }

    /// The games, for inspection (action set, info, sectors).
    pub fn envs(&self) -> &[Env] {
        &self.envs
    }

    /// Episodes started so far in each slot (their seeds are
    /// [`episode_seed`] of the root, the slot and this count).
    pub fn episodes_started(&self) -> &[u64] {
        &self.episodes
    }

    /// Continues each slot's seed sequence after `started` episodes (a
    /// resumed run's games then get the seeds the interrupted run would
    /// have given next, not the first ones again). Extra entries are
    /// ignored; missing slots keep their count.
    pub fn continue_episodes(&mut self, started: &[u64]) {
        for (e, &s) in self.episodes.iter_mut().zip(started) {
            *e = s;
        }
    }

    fn next_seed(&mut self, slot: usize) -> u64 {
        SlotSeeds { root: self.root_seed, slot, episodes: &mut self.episodes[slot] }.next()
    }

    /// Restarts the seed sequence at `root_seed` (episode 0 of every slot):
    /// what follows is what a pool made with this seed would play.
    pub fn reseed(&mut self, root_seed: u64) {
        self.root_seed = root_seed;
        self.episodes.iter_mut().for_each(|e| *e = 0);
    }

    /// Starts a new episode in every slot.
    pub fn reset_all(&mut self) -> Result<Vec<Observation>> {
        for i in 0..self.envs.len() {
            let seed = self.next_seed(i);
            if let Err(e) = self.envs[i].send_reset(seed) {
                self.recover(i, e)?;
            }
        }
        let mut out = Vec::with_capacity(self.envs.len());
        for i in 0..self.envs.len() {
            let obs = match self.envs[i].recv_reset() {
                Ok(o) => o,
                Err(e) => self.recover(i, e)?,
            };
            out.push(obs);
        }
        Ok(out)
    }

    /// Steps every slot with its action; finished episodes are reset.
    pub fn step(&mut self, actions: &[usize]) -> Result<Vec<PoolStep>> {
        self.send_step(actions)?;
        self.recv_step()
    }

    /// First half of [`EnvPool::step`]: sends every action and returns at
    /// once, so the caller can work (e.g. a learner update) while the
    /// engines run. Must be followed by [`EnvPool::recv_step`].
    pub fn send_step(&mut self, actions: &[usize]) -> Result<()> {
        if actions.len() != self.envs.len() {
            return Err(Error::Config(format!("{} actions for {} games", actions.len(), self.envs.len())));
        }
        let n = self.envs.len();
        self.sent = vec![false; n];
        for (i, &a) in actions.iter().enumerate() {
            match self.envs[i].send_step(a) {
                Ok(()) => self.sent[i] = true,
                Err(e) if e.is_crash() => {}
                Err(e) => {
                    // Drain what was already sent so the protocol stays in step.
                    for j in 0..i {
                        if self.sent[j] {
                            let _ = self.envs[j].recv_step();
                        }
                    }
                    self.sent.clear();
                    return Err(e);
                }
            }
        }
        Ok(())
    }

    /// Second half of [`EnvPool::step`]: gathers the replies, resets
    /// finished episodes and restarts crashed workers.
    pub fn recv_step(&mut self) -> Result<Vec<PoolStep>> {
        let n = self.envs.len();
        if self.sent.len() != n {
            return Err(Error::Config("recv_step without send_step".into()));
        }
        let sent = std::mem::take(&mut self.sent);
        let mut first_err = None;
        let mut out: Vec<Option<PoolStep>> = (0..n).map(|_| None).collect();
        let mut to_reset = Vec::new();
        for i in 0..n {
            if !sent[i] {
                continue;
            }
            match self.envs[i].recv_step() {
                Ok(step) => {
                    if step.done {
                        to_reset.push(i);
                    }
                    out[i] = Some(PoolStep { step, next_obs: None, crashed: false });
                }
                Err(e) if e.is_crash() => {}
                Err(e) => {
                    first_err.get_or_insert(e);
                }
            }
        }
        if let Some(e) = first_err {
            return Err(e);
        }
        for &i in &to_reset {
            let seed = self.next_seed(i);
            if let Err(e) = self.envs[i].send_reset(seed) {
                let obs = self.recover(i, e)?;
                if let Some(ps) = out[i].as_mut() {
                    ps.next_obs = Some(obs);
                }
            }
        }
        for &i in &to_reset {
            if out[i].as_ref().is_some_and(|ps| ps.next_obs.is_some()) {
                continue;
            }
            let obs = match self.envs[i].recv_reset() {
                Ok(o) => o,
                Err(e) => self.recover(i, e)?,
            };
            if let Some(ps) = out[i].as_mut() {
                ps.next_obs = Some(obs);
            }
        }
        let mut steps = Vec::with_capacity(n);
        for (i, slot) in out.into_iter().enumerate() {
            match slot {
                Some(ps) => steps.push(ps),
                None => {
                    // This worker crashed while stepping: replace it.
                    steps.push(PoolStep::crashed(self.restart(i)?));
                }
            }
        }
        Ok(steps)
    }

    /// Steps every slot on a thread of its own and runs `then` on that
    /// thread with the slot's context and its result, as soon as that slot
    /// has it: one slot's `then` (e.g. encoding its frame) overlaps the
    /// other engines still running, instead of waiting for all of them as
    /// [`EnvPool::step`] does. Finished episodes are reset and crashed
    /// workers restarted on the slot's thread, with the same seeds
    /// [`EnvPool::step`] would give. Returns `then`'s results in slot order;
    /// a slot's error (other than a crash) is the pool's error, the other
    /// slots having completed their step.
    pub fn step_each<C: Send, R: Send>(
        &mut self,
        actions: &[usize],
        contexts: &mut [C],
        then: impl Fn(&mut C, PoolStep) -> R + Sync,
    ) -> Result<Vec<R>> {
        let n = self.envs.len();
        if actions.len() != n || contexts.len() != n {
            return Err(Error::Config(format!(
                "{} actions and {} contexts for {n} games",
                actions.len(),
                contexts.len()
            )));
        }
        let (cfg, py, root) = (&self.cfg, &self.py, self.root_seed);
        let then = &then;
        let run = |slot: usize, env: &mut Env, episodes: &mut u64, ctx: &mut C, action: usize| -> Result<(R, bool)> {
            let mut seq = SlotSeeds { root, slot, episodes };
            let (ps, restarted) = step_slot(env, &mut seq, cfg, py, action)?;
            Ok((then(ctx, ps), restarted))
        };
        let run = &run;
        let mut slots = self.envs.iter_mut().zip(self.episodes.iter_mut()).zip(contexts.iter_mut()).zip(actions);
        let first = slots.next();
        let outcomes: Vec<Result<(R, bool)>> = std::thread::scope(|s| {
            // Slots 1.. on threads of their own, slot 0 on this one (a spawn
            // fewer per step).
            let handles: Vec<_> = slots
                .enumerate()
                .map(|(i, (((env, episodes), ctx), &action))| s.spawn(move || run(i + 1, env, episodes, ctx, action)))
                .collect();
            let mut all = Vec::with_capacity(n);
            if let Some((((env, episodes), ctx), &action)) = first {
                all.push(run(0, env, episodes, ctx, action));
            }
            all.extend(
                handles
                    .into_iter()
                    .map(|h| h.join().unwrap_or_else(|_| Err(Error::Config("a pool slot's thread panicked".into())))),
            );
            all
        });
        let mut out = Vec::with_capacity(n);
        for o in outcomes {
            let (r, restarted) = o?;
            self.restarts += usize::from(restarted);
            out.push(r);
        }
        Ok(out)
    }

    /// Handles an error of slot `i`: a crash restarts it and returns the
    /// first observation of a fresh episode; anything else is returned.
    fn recover(&mut self, i: usize, e: Error) -> Result<Observation> {
        if e.is_crash() { self.restart(i) } else { Err(e) }
    }

    fn restart(&mut self, i: usize) -> Result<Observation> {
        replace_worker(&mut self.envs[i], i, &self.cfg, &self.py)?;
        self.restarts += 1;
        let seed = self.next_seed(i);
        self.envs[i].reset(seed)
    }
}

/// One slot's seed sequence, borrowed from its pool.
struct SlotSeeds<'a> {
    root: u64,
    slot: usize,
    episodes: &'a mut u64,
}

impl SlotSeeds<'_> {
    fn next(&mut self) -> u64 {
        let s = episode_seed(self.root, self.slot, *self.episodes);
        *self.episodes += 1;
        s
    }
}

/// One slot's part of [`EnvPool::step_each`]: the step, the next episode
/// when it ended, a restart when the worker crashed (`true` beside the
/// step then).
fn step_slot(
    env: &mut Env,
    seeds: &mut SlotSeeds<'_>,
    cfg: &EnvConfig,
    py: &PythonEnv,
    action: usize,
) -> Result<(PoolStep, bool)> {
    let restart = |env: &mut Env, seeds: &mut SlotSeeds<'_>| -> Result<Observation> {
        replace_worker(env, seeds.slot, cfg, py)?;
        env.reset(seeds.next())
    };
    match env.step(action) {
        Ok(step) if step.done => match env.reset(seeds.next()) {
            Ok(next) => Ok((PoolStep { step, next_obs: Some(next), crashed: false }, false)),
            Err(e) if e.is_crash() => {
                let next = restart(env, seeds)?;
                Ok((PoolStep { step, next_obs: Some(next), crashed: false }, true))
            }
            Err(e) => Err(e),
        },
        Ok(step) => Ok((PoolStep { step, next_obs: None, crashed: false }, false)),
        Err(e) if e.is_crash() => Ok((PoolStep::crashed(restart(env, seeds)?), true)),
        Err(e) => Err(e),
    }
}

/// Replaces slot `slot`'s crashed worker with a fresh one (the old `Env`
/// and its process group are dropped by the assignment); the caller starts
/// the slot's next episode on it.
fn replace_worker(env: &mut Env, slot: usize, cfg: &EnvConfig, py: &PythonEnv) -> Result<()> {
    tracing::warn!(slot, pid = env.worker_pid(), "engine worker crashed; restarting it");
    *env = Env::with_python(cfg.clone(), py)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_seeds_are_distinct_and_reproducible() {
        let mut seen = std::collections::HashSet::new();
        for slot in 0..4 {
            for ep in 0..100 {
                assert!(seen.insert(episode_seed(7, slot, ep)));
            }
        }
        assert_eq!(episode_seed(7, 1, 2), episode_seed(7, 1, 2));
        assert_ne!(episode_seed(7, 1, 2), episode_seed(8, 1, 2));
    }
}
