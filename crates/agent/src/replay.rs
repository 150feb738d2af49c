//! Experience replay that stores every u8 frame once and builds frame
//! stacks by index (no duplicated stacks), with n-step returns and optional
//! proportional prioritisation.
//!
//! Layout: one ring per environment stream (so that frames of parallel games
//! never interleave inside a stack), each slot holding the observation frame
//! the action was taken at, the action, the reward and two flags:
//! `first` (the slot starts an episode) and `done` (the episode ended with
//! this action). The transition of slot t is
//! (stack(t), a_t, R_t^(n), stack(t+m), done) where R^(n) sums up to n
//! rewards discounted by gamma, stopping early at `done` (m <= n steps).
//!
//! Stacks never cross an episode start: older positions repeat the first
//! frame of the episode. A slot is sampleable once the frame n steps later
//! has been written (or the episode ended before that).
//!
//! Memory per transition: `frame_bytes + 7` bytes (action u8, reward f32,
//! two flags, plus the sum-tree leaf when prioritised); 84x84 FPV is 7,063 B,
//! FPV + map 14,119 B.

use serde::{Deserialize, Serialize};
use slamdoom_core::rng::Rng;

use crate::sumtree::SumTree;

/// Prioritised replay settings (Schaul et al. 2016, proportional variant).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerConfig {
    /// Priority exponent alpha (default 0.6).
    pub alpha: f64,
    /// Initial importance-sampling exponent beta (default 0.4), annealed
    /// linearly to 1 over `beta_steps` environment steps.
    pub beta0: f64,
    /// Environment steps over which beta reaches 1 (default 1,000,000).
    pub beta_steps: u64,
    /// Added to |TD error| so no transition starves (default 1e-6).
    pub eps: f64,
}

impl Default for PerConfig {
    fn default() -> Self {
        Self { alpha: 0.6, beta0: 0.4, beta_steps: 1_000_000, eps: 1e-6 }
    }
}

/// One sampled minibatch, ready to become tensors.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// States, u8, `[B, channels * stack, H, W]` flattened.
    pub states: Vec<u8>,
    /// Next states (n steps later), same layout.
    pub next_states: Vec<u8>,
    /// Actions.
    pub actions: Vec<i64>,
    /// n-step discounted returns.
    pub returns: Vec<f32>,
    /// gamma^m of the bootstrap, 0 where the episode ended within the n steps.
    pub discounts: Vec<f32>,
    /// Importance-sampling weights (all 1 without prioritisation).
    pub weights: Vec<f32>,
    /// Global slot ids, for `update_priorities`.
    pub slots: Vec<usize>,
}

/// The replay memory.
pub struct Replay {
    frame_bytes: usize,
    channels: usize,
    stack: usize,
    n_step: usize,
    gamma: f32,
    per_stream: usize,
    frames: Vec<u8>,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    first: Vec<bool>,
    done: Vec<bool>,
    /// Per stream: next physical position, number of slots filled.
    head: Vec<usize>,
    len: Vec<usize>,
    tree: Option<(SumTree, PerConfig)>,
}

impl Replay {
    /// A memory of `capacity` slots split over `streams` rings; each frame is
    /// `channels` planes of `frame_bytes / channels` bytes.
    #[allow(clippy::too_many_arguments)] // each is one documented dimension
    pub fn new(
        capacity: usize,
        streams: usize,
        frame_bytes: usize,
        channels: usize,
        stack: usize,
        n_step: usize,
        gamma: f32,
        per: Option<PerConfig>,
    ) -> Self {
        assert!(streams > 0 && channels > 0 && stack > 0 && n_step > 0 && frame_bytes.is_multiple_of(channels));
        let per_stream = (capacity / streams).max(stack + n_step + 1);
        let cap = per_stream * streams;
        Self {
            frame_bytes,
            channels,
            stack,
            n_step,
            gamma,
            per_stream,
            // vec![0; n] is calloc: pages are touched only when written.
            frames: vec![0; cap * frame_bytes],
            actions: vec![0; cap],
            rewards: vec![0.0; cap],
            first: vec![false; cap],
            done: vec![false; cap],
            head: vec![0; streams],
            len: vec![0; streams],
            tree: per.map(|c| (SumTree::new(cap), c)),
        }
    }

    /// Total slots.
    pub fn capacity(&self) -> usize {
        self.per_stream * self.head.len()
    }

    /// Slots filled, all streams together.
    pub fn len(&self) -> usize {
        self.len.iter().sum()
    }

    /// True when nothing was pushed.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes of one state (all stacked channels).
    pub fn state_bytes(&self) -> usize {
        self.frame_bytes * self.stack
    }

    fn slot(&self, stream: usize, pos: usize) -> usize {
        stream * self.per_stream + pos
    }

    /// Records one step of stream `stream`: the frame the action was taken
    /// at, the action, its reward, whether the episode ended with it, and
    /// whether the frame is the first of its episode.
    pub fn push(&mut self, stream: usize, frame: &[u8], action: usize, reward: f32, done: bool, first: bool) {
        assert_eq!(frame.len(), self.frame_bytes, "frame size");
        let pos = self.head[stream];
        let s = self.slot(stream, pos);
        self.frames[s * self.frame_bytes..(s + 1) * self.frame_bytes].copy_from_slice(frame);
        self.actions[s] = action as u8;
        self.rewards[s] = reward;
        self.done[s] = done;
        self.first[s] = first;
        self.head[stream] = (pos + 1) % self.per_stream;
        self.len[stream] = (self.len[stream] + 1).min(self.per_stream);
        let (n, streams_len) = (self.n_step, self.len[stream]);
        if let Some((tree, _)) = self.tree.as_mut() {
            // The new slot is not sampleable yet; the one n steps back now is
            // (and so is any slot whose episode ended after it: its later
            // slots are never read).
            tree.set(s, 0.0);
            if streams_len > n {
                let back = (pos + self.per_stream - n) % self.per_stream;
                let p = tree.max_priority();
                tree.set(stream * self.per_stream + back, p);
            }
        }
    }

    /// Number of sampleable slots in a stream.
    fn valid(&self, stream: usize) -> usize {
        self.len[stream].saturating_sub(self.n_step)
    }

    /// True when a batch can be drawn.
    pub fn can_sample(&self) -> bool {
        (0..self.head.len()).any(|s| self.valid(s) > 0)
    }

    /// Copies the stack ending at slot (stream, pos) into `out`, channel
    /// major: for each channel, the `stack` frames oldest first.
    fn write_stack(&self, stream: usize, pos: usize, out: &mut [u8]) {
        let plane = self.frame_bytes / self.channels;
        // Positions of the stack, newest last, stopping at an episode start.
        let mut positions = vec![pos; self.stack];
        let mut p = pos;
        let mut filled = self.len[stream];
        for k in (0..self.stack - 1).rev() {
            let s = self.slot(stream, p);
            if !self.first[s] && filled > 1 {
                p = (p + self.per_stream - 1) % self.per_stream;
                filled -= 1;
            }
            positions[k] = p;
        }
        for c in 0..self.channels {
            for (k, &pp) in positions.iter().enumerate() {
                let s = self.slot(stream, pp);
                let src = &self.frames[s * self.frame_bytes + c * plane..s * self.frame_bytes + (c + 1) * plane];
                let dst = (c * self.stack + k) * plane;
                out[dst..dst + plane].copy_from_slice(src);
            }
        }
    }

    /// The n-step return, bootstrap discount and next position from slot
    /// (stream, pos).
    fn n_step_target(&self, stream: usize, pos: usize) -> (f32, f32, usize) {
        let mut ret = 0.0;
        let mut g = 1.0;
        let mut p = pos;
        for _ in 0..self.n_step {
            let s = self.slot(stream, p);
            ret += g * self.rewards[s];
            g *= self.gamma;
            p = (p + 1) % self.per_stream;
            if self.done[s] {
                return (ret, 0.0, p);
            }
        }
        (ret, g, p)
    }

    /// Draws a batch of `size` transitions. `env_step` anneals beta.
    pub fn sample(&mut self, size: usize, rng: &mut Rng, env_step: u64) -> Batch {
        let sb = self.state_bytes();
        let mut b = Batch {
            states: vec![0; size * sb],
            next_states: vec![0; size * sb],
            actions: Vec::with_capacity(size),
            returns: Vec::with_capacity(size),
            discounts: Vec::with_capacity(size),
            weights: Vec::with_capacity(size),
            slots: Vec::with_capacity(size),
        };
        let total_valid: usize = (0..self.head.len()).map(|s| self.valid(s)).sum();
        assert!(total_valid > 0, "sample called before can_sample");
        for i in 0..size {
            let (stream, pos, w) = match &self.tree {
                None => {
                    // Uniform over valid slots of all streams.
                    let mut k = rng.below(total_valid);
                    let mut stream = 0;
                    while k >= self.valid(stream) {
                        k -= self.valid(stream);
                        stream += 1;
                    }
                    // Logical index k (0 = oldest) to a physical position.
                    let oldest = (self.head[stream] + self.per_stream - self.len[stream]) % self.per_stream;
                    (stream, (oldest + k) % self.per_stream, 1.0)
                }
                Some((tree, cfg)) => {
                    // Stratified: one draw in each of `size` equal segments.
                    let seg = tree.total() / size as f64;
                    let leaf = tree.find(seg * (i as f64 + rng.unit()));
                    let p = tree.get(leaf) / tree.total();
                    let beta = cfg.beta0 + (1.0 - cfg.beta0) * (env_step as f64 / cfg.beta_steps as f64).min(1.0);
                    let w = (total_valid as f64 * p).powf(-beta);
                    (leaf / self.per_stream, leaf % self.per_stream, w)
                }
            };
            self.write_stack(stream, pos, &mut b.states[i * sb..(i + 1) * sb]);
            let (ret, disc, next) = self.n_step_target(stream, pos);
            self.write_stack(stream, next, &mut b.next_states[i * sb..(i + 1) * sb]);
            let s = self.slot(stream, pos);
            b.actions.push(self.actions[s] as i64);
            b.returns.push(ret);
            b.discounts.push(disc);
            b.weights.push(w as f32);
            b.slots.push(s);
        }
        // Normalise importance weights by their max (Schaul et al.).
        let m = b.weights.iter().copied().fold(0.0f32, f32::max);
        if m > 0.0 {
            b.weights.iter_mut().for_each(|w| *w /= m);
        }
        b
    }

    /// Sets new priorities from absolute TD errors (prioritised replay only).
    pub fn update_priorities(&mut self, slots: &[usize], td_abs: &[f32]) {
        if let Some((tree, cfg)) = self.tree.as_mut() {
            for (&s, &e) in slots.iter().zip(td_abs) {
                // A slot may have become invalid since sampling (overwritten).
                if tree.get(s) > 0.0 {
                    let e = if e.is_finite() { e as f64 } else { 1.0 };
                    tree.set(s, (e + cfg.eps).powf(cfg.alpha));
                }
            }
        }
    }

    #[cfg(test)]
    fn newest(&self, stream: usize, back: usize) -> usize {
        (self.head[stream] + self.per_stream - 1 - back) % self.per_stream
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One channel, 1-byte frames whose value is the step number.
    fn mem(cap: usize, stack: usize, n: usize, per: Option<PerConfig>) -> Replay {
        Replay::new(cap, 1, 1, 1, stack, n, 0.5, per)
    }

    #[test]
    fn stacks_are_built_by_index_and_stop_at_episode_starts() {
        let mut r = mem(100, 4, 1, None);
        // Episode A: steps 1..=5 (done at 5); episode B: 6..=8.
        for t in 1..=8u8 {
            r.push(0, &[t], 0, t as f32, t == 5, t == 1 || t == 6);
        }
        let mut out = [0u8; 4];
        let pos_of = |t: u8| (t - 1) as usize;
        r.write_stack(0, pos_of(5), &mut out);
        assert_eq!(out, [2, 3, 4, 5]);
        r.write_stack(0, pos_of(2), &mut out);
        assert_eq!(out, [1, 1, 1, 2], "repeat the episode's first frame");
        r.write_stack(0, pos_of(7), &mut out);
        assert_eq!(out, [6, 6, 6, 7], "never reach into the previous episode");
        assert_eq!(r.newest(0, 0), pos_of(8));
    }

    #[test]
    fn n_step_returns_known_answers() {
        let mut r = mem(100, 1, 3, None);
        for t in 1..=6u8 {
            r.push(0, &[t], 0, 1.0, t == 4, t == 1 || t == 5);
        }
        // From step 1: 1 + 0.5 + 0.25, bootstrap 0.125 from step 4's frame.
        assert_eq!(r.n_step_target(0, 0), (1.75, 0.125, 3));
        // From step 3: rewards of 3 and 4, then done: no bootstrap.
        assert_eq!(r.n_step_target(0, 2), (1.5, 0.0, 4));
    }

    #[test]
    fn only_slots_with_their_future_written_are_sampled() {
        let mut r = mem(100, 2, 2, None);
        for t in 1..=5u8 {
            r.push(0, &[t], (t % 3) as usize, 0.0, false, t == 1);
        }
        let mut rng = Rng::new(1);
        let b = r.sample(500, &mut rng, 0);
        // Newest valid is step 3 (its next state is step 5's frame).
        let seen: std::collections::BTreeSet<u8> = b.states.chunks(2).map(|s| s[1]).collect();
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), vec![1, 2, 3]);
        for (s, n) in b.states.chunks(2).zip(b.next_states.chunks(2)) {
            assert_eq!(n[1], s[1] + 2);
        }
    }

    #[test]
    fn ring_wraps_and_streams_do_not_mix() {
        let mut r = Replay::new(20, 2, 1, 1, 3, 1, 0.9, None);
        for t in 0..25u8 {
            r.push(0, &[t], 0, 0.0, false, t == 0);
            r.push(1, &[100 + t], 0, 0.0, false, t == 0);
        }
        assert_eq!(r.len(), 20);
        let mut rng = Rng::new(2);
        let b = r.sample(300, &mut rng, 0);
        for s in b.states.chunks(3) {
            let stream1 = s[2] >= 100;
            assert!(s.iter().all(|&v| (v >= 100) == stream1), "stack mixes streams: {s:?}");
            assert!(s[2] >= 15 && s[2] != 24 && s[2] != 124, "overwritten or too-new slot sampled: {s:?}");
        }
    }

    #[test]
    fn prioritised_sampling_prefers_high_td_and_weights_compensate() {
        let mut r = mem(100, 1, 1, Some(PerConfig::default()));
        for t in 0..11u8 {
            r.push(0, &[t], 0, 0.0, false, t == 0);
        }
        // Ten valid slots (0..=9). Make slot 3 ten times more likely.
        let slots: Vec<usize> = (0..10).collect();
        let mut td = vec![1.0f32; 10];
        td[3] = 10f32.powf(1.0 / 0.6);
        r.update_priorities(&slots, &td);
        let mut rng = Rng::new(3);
        let mut hits = 0;
        let mut w3 = 0.0;
        let draws = 200;
        for _ in 0..draws {
            let b = r.sample(19, &mut rng, 0);
            for (i, &s) in b.slots.iter().enumerate() {
                if s == 3 {
                    hits += 1;
                    w3 = b.weights[i];
                }
            }
        }
        let frac = hits as f64 / (draws * 19) as f64;
        assert!((frac - 10.0 / 19.0).abs() < 0.03, "slot 3 drawn {frac}");
        assert!(w3 < 0.5, "the frequent slot gets a small weight: {w3}");
    }
}
