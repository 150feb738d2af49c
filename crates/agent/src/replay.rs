//! Experience replay that stores every u8 frame once and builds frame
//! stacks by index (no duplicated stacks), with n-step returns and optional
//! proportional prioritisation.
//!
//! Layout: one ring per environment stream (so that frames of parallel games
//! never interleave inside a stack), each slot holding the observation frame
//! the action was taken at, the action, the reward, whether the slot starts
//! an episode (`first`) and how the episode ended with this action, if it did
//! ([`EpisodeEnd`]). The transition of slot t is
//! (stack(t), a_t, R_t^(n), stack(t+m), gamma^m) where R^(n) sums up to n
//! rewards discounted by gamma and stops early at the episode's end:
//!
//! - a **termination** (death, the scenario's goal) at slot T: the rewards up
//!   to and including r_T, and no bootstrap (gamma^m = 0);
//! - a **truncation** (time limit, engine crash) at slot T, which says
//!   nothing about the value of what would have come next (Gymnasium's
//!   `terminated`/`truncated` split): a slot t < T stops before T and
//!   bootstraps from stack(T), the last state seen, with gamma^(T-t), which is
//!   exact; slot T itself, whose next state the engine never shows (ViZDoom
//!   has no state after the time limit), bootstraps from stack(T) with gamma.
//!
//! Stacks never cross an episode start: older positions repeat the first
//! frame of the episode. A slot is sampleable once the frame n steps later
//! has been written (or the episode ended before that), and, once its ring
//! has wrapped, only if its whole stack is still in the ring: the oldest
//! `stack - 1` slots of a wrapped ring are never drawn (their earlier frames
//! were overwritten by the newest ones).
//!
//! Memory per transition: `frame_bytes + 7` bytes (action u8, reward f32,
//! two flags, plus the sum-tree leaf when prioritised); 84x84 FPV is 7,063 B,
//! FPV + map 14,119 B.

use serde::{Deserialize, Serialize};
use slamdoom_core::rng::Rng;

use crate::sumtree::SumTree;

mod persist;
pub use persist::ReplayIndex;

/// Slots per checkpoint chunk (57 MB of 84x84 FPV frames): a checkpoint
/// rewrites only the chunks written since the one before.
const CHUNK_SLOTS: usize = 8192;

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

/// How an episode stood after an action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum EpisodeEnd {
    /// The episode goes on.
    Running,
    /// A real end (death, the scenario's goal): the future is worth 0.
    Terminated,
    /// Cut short (time limit, engine crash): the future is unknown, so the
    /// target bootstraps from the last state seen.
    Truncated,
}

impl EpisodeEnd {
    /// True unless the episode goes on.
    pub fn is_end(self) -> bool {
        self != EpisodeEnd::Running
    }

    fn code(self) -> u8 {
        match self {
            EpisodeEnd::Running => 0,
            EpisodeEnd::Terminated => 1,
            EpisodeEnd::Truncated => 2,
        }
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
    /// gamma^m of the bootstrap, 0 where the episode terminated within the n
    /// steps.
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
    /// [`EpisodeEnd::code`] of each slot.
    end: Vec<u8>,
    /// Per stream: next physical position, number of slots filled, and
    /// whether the ring has overwritten a slot (its oldest slots may then
    /// lack the start of their stack).
    head: Vec<usize>,
    len: Vec<usize>,
    wrapped: Vec<bool>,
    tree: Option<(SumTree, PerConfig)>,
    /// Checkpointing: slots per chunk, the chunks written since the last
    /// save, and the file each chunk was last saved to.
    chunk_slots: usize,
    dirty: Vec<bool>,
    saved: Vec<Option<String>>,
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
            end: vec![0; cap],
            head: vec![0; streams],
            len: vec![0; streams],
            wrapped: vec![false; streams],
            tree: per.map(|c| (SumTree::new(cap), c)),
            chunk_slots: CHUNK_SLOTS,
            dirty: vec![false; streams * per_stream.div_ceil(CHUNK_SLOTS)],
            saved: vec![None; streams * per_stream.div_ceil(CHUNK_SLOTS)],
        }
    }

    /// Chunks per stream ring.
    fn chunks_per_stream(&self) -> usize {
        self.per_stream.div_ceil(self.chunk_slots)
    }

    /// The same memory with `slots` slots per checkpoint chunk (tests use
    /// small chunks to exercise several).
    #[cfg(test)]
    fn with_chunk_slots(mut self, slots: usize) -> Self {
        self.chunk_slots = slots;
        let n = self.head.len() * self.chunks_per_stream();
        self.dirty = vec![false; n];
        self.saved = vec![None; n];
        self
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
    /// at, the action, its reward, how the episode stood after it, and
    /// whether the frame is the first of its episode.
    pub fn push(&mut self, stream: usize, frame: &[u8], action: usize, reward: f32, end: EpisodeEnd, first: bool) {
        assert_eq!(frame.len(), self.frame_bytes, "frame size");
        let pos = self.head[stream];
        let s = self.slot(stream, pos);
        if self.len[stream] == self.per_stream {
            self.wrapped[stream] = true;
        }
        self.frames[s * self.frame_bytes..(s + 1) * self.frame_bytes].copy_from_slice(frame);
        self.actions[s] = action as u8;
        self.rewards[s] = reward;
        self.end[s] = end.code();
        self.first[s] = first;
        let chunk = stream * self.chunks_per_stream() + pos / self.chunk_slots;
        self.dirty[chunk] = true;
        self.head[stream] = (pos + 1) % self.per_stream;
        self.len[stream] = (self.len[stream] + 1).min(self.per_stream);
        let (n, stream_len, per) = (self.n_step, self.len[stream], self.per_stream);
        let (oldest, wrapped, stack) = (self.head[stream], self.wrapped[stream], self.stack);
        if let Some((tree, _)) = self.tree.as_mut() {
            // The new slot is not sampleable yet; the one n steps back now is
            // (and so is any slot whose episode ended after it: its later
            // slots are never read).
            tree.set(s, 0.0);
            if stream_len > n {
                let back = (pos + per - n) % per;
                let p = tree.max_priority();
                tree.set(stream * per + back, p);
            }
            // Once wrapped, the oldest stack - 1 slots (the head is the
            // oldest now) may have lost the start of their stacks: never draw
            // them (on the first wrap all of them become so at once).
            if wrapped {
                for k in 0..stack - 1 {
                    tree.set(stream * per + (oldest + k) % per, 0.0);
                }
            }
        }
    }

    /// Logical index (0 = oldest) of a stream's first sampleable slot: 0
    /// until the ring wraps, then `stack - 1` (see the module docs).
    fn first_valid(&self, stream: usize) -> usize {
        if self.wrapped[stream] { self.stack - 1 } else { 0 }
    }

    /// Number of sampleable slots in a stream.
    fn valid(&self, stream: usize) -> usize {
        self.len[stream].saturating_sub(self.n_step).saturating_sub(self.first_valid(stream))
    }

    /// Physical position of the oldest slot of a stream.
    fn oldest(&self, stream: usize) -> usize {
        (self.head[stream] + self.per_stream - self.len[stream]) % self.per_stream
    }

    /// True when a batch can be drawn.
    pub fn can_sample(&self) -> bool {
        (0..self.head.len()).any(|s| self.valid(s) > 0)
    }

    /// Copies the stack ending at slot (stream, pos) into `out`, channel
    /// major: for each channel, the `stack` frames oldest first.
    fn write_stack(&self, stream: usize, pos: usize, out: &mut [u8]) {
        // Positions of the stack, newest last, stopping at an episode start
        // and at the oldest slot in the ring: `older` counts the slots
        // written before `pos` that are still there (its distance from the
        // oldest slot, not the ring's fill, which would reach across the
        // ring to the newest frames once it is full).
        let mut positions = vec![pos; self.stack];
        let mut p = pos;
        let mut older = (pos + self.per_stream - self.oldest(stream)) % self.per_stream;
        for k in (0..self.stack - 1).rev() {
            let s = self.slot(stream, p);
            if !self.first[s] && older > 0 {
                p = (p + self.per_stream - 1) % self.per_stream;
                older -= 1;
            }
            positions[k] = p;
        }
        let frames = positions.iter().map(|&pp| {
            let s = self.slot(stream, pp);
            &self.frames[s * self.frame_bytes..(s + 1) * self.frame_bytes]
        });
        slamdoom_core::stack::write_stack(frames, self.channels, out);
    }

    /// The n-step return, bootstrap discount and the position of the
    /// bootstrap state from slot (stream, pos), by the rules of the module
    /// docs.
    fn n_step_target(&self, stream: usize, pos: usize) -> (f32, f32, usize) {
        let mut ret = 0.0;
        let mut g = 1.0;
        let mut p = pos;
        for k in 0..self.n_step {
            let s = self.slot(stream, p);
            let end = self.end[s];
            if end == EpisodeEnd::Truncated.code() && k > 0 {
                // Stop before the cut: bootstrap from its state, exactly.
                return (ret, g, p);
            }
            ret += g * self.rewards[s];
            g *= self.gamma;
            if end == EpisodeEnd::Terminated.code() {
                return (ret, 0.0, (p + 1) % self.per_stream);
            }
            if end == EpisodeEnd::Truncated.code() {
                // The cut slot itself: no later state exists; the last seen.
                return (ret, g, p);
            }
            p = (p + 1) % self.per_stream;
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
                    // Logical index (0 = oldest) to a physical position.
                    let k = k + self.first_valid(stream);
                    (stream, (self.oldest(stream) + k) % self.per_stream, 1.0)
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

    fn term(ends: bool) -> EpisodeEnd {
        if ends { EpisodeEnd::Terminated } else { EpisodeEnd::Running }
    }

    #[test]
    fn a_termination_zeroes_the_bootstrap_and_a_truncation_keeps_it() {
        // gamma 0.5, n = 3, reward 1 a step; one episode of steps 1..=4 that
        // ends at step 4 either way, then the next episode's steps 5, 6.
        for cut in [EpisodeEnd::Terminated, EpisodeEnd::Truncated] {
            let mut r = mem(100, 1, 3, None);
            for t in 1..=6u8 {
                let end = if t == 4 { cut } else { EpisodeEnd::Running };
                r.push(0, &[t], 0, 1.0, end, t == 1 || t == 5);
            }
            // Step 1: three full steps either way, bootstrap from step 4.
            assert_eq!(r.n_step_target(0, 0), (1.75, 0.125, 3), "{cut:?}");
            if cut == EpisodeEnd::Terminated {
                // Rewards up to and including the death, no future.
                assert_eq!(r.n_step_target(0, 1), (1.75, 0.0, 4));
                assert_eq!(r.n_step_target(0, 2), (1.5, 0.0, 4));
                assert_eq!(r.n_step_target(0, 3), (1.0, 0.0, 4));
            } else {
                // Stop before the cut and bootstrap from its state (step 4's
                // frame), gamma^(4 - t): the exact target.
                assert_eq!(r.n_step_target(0, 1), (1.5, 0.25, 3));
                assert_eq!(r.n_step_target(0, 2), (1.0, 0.5, 3));
                // The cut step itself: its reward, then its own state (the
                // last one seen) discounted once.
                assert_eq!(r.n_step_target(0, 3), (1.0, 0.5, 3));
            }
        }
        // One-step DQN: a time-out's last transition bootstraps, a death's
        // does not; the sampled batch says so with the stacks it builds.
        for cut in [EpisodeEnd::Terminated, EpisodeEnd::Truncated] {
            let mut r = Replay::new(100, 1, 1, 1, 2, 1, 0.5, None);
            for t in 1..=4u8 {
                let end = if t == 2 { cut } else { EpisodeEnd::Running };
                r.push(0, &[t], 0, 1.0, end, t == 1 || t == 3);
            }
            let mut rng = Rng::new(5);
            let b = r.sample(200, &mut rng, 0);
            for i in 0..200 {
                let (s, ns) = (&b.states[2 * i..2 * i + 2], &b.next_states[2 * i..2 * i + 2]);
                match s {
                    [1, 1] => assert_eq!((ns, b.discounts[i]), (&[1u8, 2][..], 0.5)),
                    [1, 2] if cut == EpisodeEnd::Terminated => assert_eq!(b.discounts[i], 0.0),
                    [1, 2] => assert_eq!((ns, b.discounts[i]), (&[1u8, 2][..], 0.5)),
                    [3, 3] => assert_eq!((ns, b.discounts[i]), (&[3u8, 4][..], 0.5)),
                    other => panic!("unexpected state {other:?}"),
                }
                assert_eq!(b.returns[i], 1.0);
            }
        }
    }

    #[test]
    fn oldest_slots_after_a_wrap_keep_their_own_frames() {
        // Ring of 10, stack 4, 25 steps of one episode: slots hold steps
        // 15..=24. The old code counted the ring's fill instead of a slot's
        // distance from the oldest, so the stack of step 15 reached across the
        // ring to steps 22, 23, 24.
        for per in [None, Some(PerConfig::default())] {
            let prioritised = per.is_some();
            let mut r = mem(10, 4, 1, per);
            for t in 0..25u8 {
                r.push(0, &[t], 0, 0.0, EpisodeEnd::Running, t == 0);
            }
            let pos_of = |t: u8| (t % 10) as usize;
            let mut out = [0u8; 4];
            for (t, want) in
                [(15, [15, 15, 15, 15]), (16, [15, 15, 15, 16]), (17, [15, 15, 16, 17]), (18, [15, 16, 17, 18])]
            {
                r.write_stack(0, pos_of(t), &mut out);
                assert_eq!(out, want, "stack of step {t}");
            }
            // Steps 15, 16, 17 lost the start of their stacks: never drawn.
            // Everything drawn is the exact stack of steps t-3..=t and its
            // next state t-2..=t+1, frame by frame.
            let mut rng = Rng::new(4);
            let mut seen = std::collections::BTreeSet::new();
            for _ in 0..20 {
                let b = r.sample(16, &mut rng, 0);
                for (s, n) in b.states.chunks(4).zip(b.next_states.chunks(4)) {
                    let t = s[3];
                    assert!((18..=23).contains(&t), "prioritised {prioritised}: step {t} drawn: {s:?}");
                    assert_eq!(s, [t - 3, t - 2, t - 1, t], "prioritised {prioritised}");
                    assert_eq!(n, [t - 2, t - 1, t, t + 1], "prioritised {prioritised}");
                    seen.insert(t);
                }
            }
            assert_eq!(seen.len(), 6, "prioritised {prioritised}: {seen:?}");
            // An episode start inside the ring still stops the stack there.
            r.push(0, &[25], 0, 0.0, EpisodeEnd::Running, true);
            r.write_stack(0, pos_of(25), &mut out);
            assert_eq!(out, [25, 25, 25, 25]);
            r.write_stack(0, pos_of(16), &mut out);
            assert_eq!(out, [16, 16, 16, 16], "step 16 is the oldest now");
        }
    }

    #[test]
    fn stacks_are_built_by_index_and_stop_at_episode_starts() {
        let mut r = mem(100, 4, 1, None);
        // Episode A: steps 1..=5 (done at 5); episode B: 6..=8.
        for t in 1..=8u8 {
            r.push(0, &[t], 0, t as f32, term(t == 5), t == 1 || t == 6);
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
            r.push(0, &[t], 0, 1.0, term(t == 4), t == 1 || t == 5);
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
            r.push(0, &[t], (t % 3) as usize, 0.0, EpisodeEnd::Running, t == 1);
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
            r.push(0, &[t], 0, 0.0, EpisodeEnd::Running, t == 0);
            r.push(1, &[100 + t], 0, 0.0, EpisodeEnd::Running, t == 0);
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
            r.push(0, &[t], 0, 0.0, EpisodeEnd::Running, t == 0);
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
