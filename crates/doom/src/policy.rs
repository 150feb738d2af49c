//! Scripted policies: `random`, and `explore`, a wall-avoiding walker that
//! the perception evaluations (SLAM, fusion, detector data) share.

use slamdoom_core::Observation;

use crate::ActionSet;

pub use slamdoom_core::rng::Rng;

/// A policy that picks an action from an observation.
pub trait Policy {
    /// The next action index.
    fn act(&mut self, obs: &Observation) -> usize;
    /// Called at the start of each episode.
    fn reset(&mut self) {}
}

/// Uniformly random actions.
pub struct RandomPolicy {
    rng: Rng,
    n: usize,
}

impl RandomPolicy {
    /// A random policy over `n` actions.
    pub fn new(n: usize, seed: u64) -> Self {
        Self { rng: Rng::new(seed), n }
    }
}

impl Policy for RandomPolicy {
    fn act(&mut self, _obs: &Observation) -> usize {
        self.rng.below(self.n)
    }
}

/// Walks like a player: forward while the way ahead is open, turning toward
/// the more open side when a wall comes close (read from the depth buffer),
/// with occasional random turns and strafes, and a get-unstuck manoeuvre when
/// the position stops changing. Needs the depth buffer and the paper's
/// action set (or any set with forward, turn_left, turn_right).
pub struct ExplorePolicy {
    rng: Rng,
    forward: usize,
    left: usize,
    right: usize,
    strafe: Option<usize>,
    /// Remaining steps of a committed turn, and its action.
    turning: (u32, usize),
    last_pos: Option<(f64, f64)>,
    still: u32,
    last_action: Option<usize>,
}

/// Depth byte under which a wall is "close" (d 12 ~ 91 map units at 240 rows).
const CLOSE: u8 = 12;

impl ExplorePolicy {
    /// Builds the policy for an action set; `None` if the set lacks the moves.
    pub fn new(set: &ActionSet, seed: u64) -> Option<Self> {
        Some(Self {
            rng: Rng::new(seed),
            forward: set.index_of("forward")?,
            left: set.index_of("turn_left")?,
            right: set.index_of("turn_right")?,
            strafe: set.index_of("strafe_left"),
            turning: (0, 0),
            last_pos: None,
            still: 0,
            last_action: None,
        })
    }

    /// Mean depth of a column band over the middle rows.
    fn band(depth: &[u8], w: usize, h: usize, x0: usize, x1: usize) -> (f64, u8) {
        let (mut sum, mut n, mut min) = (0u64, 0u64, u8::MAX);
        for y in h * 2 / 5..h * 3 / 5 {
            for &d in &depth[y * w + x0..y * w + x1] {
                if d > 0 {
                    sum += d as u64;
                    n += 1;
                    min = min.min(d);
                }
            }
        }
        (if n == 0 { 0.0 } else { sum as f64 / n as f64 }, min)
    }
}

impl Policy for ExplorePolicy {
    fn reset(&mut self) {
        self.turning = (0, 0);
        self.last_pos = None;
        self.still = 0;
        self.last_action = None;
    }

    fn act(&mut self, obs: &Observation) -> usize {
        let pos = (obs.pose.x, obs.pose.y);
        if let Some(lp) = self.last_pos {
            // Only walking can get stuck: turning in place never moves, and
            // counting it made the policy turn forever.
            let moved = (pos.0 - lp.0).hypot(pos.1 - lp.1);
            self.still = if self.last_action != Some(self.forward) || moved >= 1.0 { 0 } else { self.still + 1 };
        }
        self.last_pos = Some(pos);
        let a = self.choose(obs);
        self.last_action = Some(a);
        a
    }
}

impl ExplorePolicy {
    fn choose(&mut self, obs: &Observation) -> usize {
        if self.turning.0 > 0 {
            self.turning.0 -= 1;
            return self.turning.1;
        }
        let Some(depth) = obs.depth.as_deref() else { return self.forward };
        let (w, h) = (obs.width, obs.height);
        let (_, centre_min) = Self::band(depth, w, h, w * 2 / 5, w * 3 / 5);
        let (left_mean, _) = Self::band(depth, w, h, 0, w / 3);
        let (right_mean, _) = Self::band(depth, w, h, w * 2 / 3, w);
        let toward_open = if left_mean >= right_mean { self.left } else { self.right };
        if self.still >= 6 {
            self.still = 0;
            let dir = if self.rng.unit() < 0.5 { self.left } else { self.right };
            self.turning = (5 + self.rng.below(6) as u32, dir);
            return dir;
        }
        if centre_min < CLOSE {
            self.turning = (2 + self.rng.below(5) as u32, toward_open);
            return toward_open;
        }
        let r = self.rng.unit();
        if r < 0.04 {
            let dir = if self.rng.unit() < 0.5 { self.left } else { self.right };
            self.turning = (1 + self.rng.below(4) as u32, dir);
            return dir;
        }
        if let Some(s) = self.strafe.filter(|_| r < 0.06) {
            return s;
        }
        self.forward
    }
}
