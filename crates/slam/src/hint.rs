//! Motion priors from the commanded action.
//!
//! Doom turns by a fixed angle per tic while a turn key is held, slowly for
//! the first tics (ZDoom's `G_BuildTiccmd`: `angleturn` 640 units per tic,
//! 320 while `turnheld < SLOWTURNTICS`; a full circle is 65536 units). At
//! frame skip 4 a held turn gives 7.03°, 12.30°, then 14.06° per step. The
//! numbers are checked against the engine's pose in `tests/engine.rs`.
//!
//! An episode's first tics drop the input: after `new_episode` the engine
//! executes the commands from the 8th tic on, while `turnheld` counts from
//! the first, so at frame skip 4 a turn held from the start turns 0°,
//! 3.52° (one fast tic), then 14.06° per step, and a walk's first step
//! does not move ([`TurnModel::start_lag_tics`]; measured on deathmatch,
//! checked in `tests/engine.rs`).
//!
//! It moves the same way every tic: a held move key adds a thrust along
//! the heading to the momentum (vanilla `P_Thrust`: forwardmove 25 x 2048
//! / 65536 = 0.78125 units per tic, sidemove 24: 0.75), the player moves
//! by the momentum, then friction scales it by 0.90625. Walking from rest
//! therefore covers 0.78, 9.6, 17.3, 22.5, ... units per step at frame
//! skip 4 towards 33.3, and slides 25.8, 17.4, 11.7, ... after the key is
//! released (ratio 0.90625^4 = 0.6745): measured on deathmatch with the
//! pose variables, and checked in `tests/engine.rs`. [`simulate`] runs
//! these tics from a momentum estimate, so the tracker can predict where a
//! step ends across turns and stops (`TrackerConfig::doom_physics`, on
//! by default; its field documentation says what it was measured to do).

/// A prior on the motion of one step, handed to
/// [`crate::Tracker::track`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionHint {
    /// Expected yaw change over the step, radians (counter-clockwise, so
    /// turn_left is positive).
    pub dyaw: f64,
    /// Expected factor on the translational velocity: 1 while a move key
    /// is held; Doom's friction otherwise (0.90625 per tic, 0.67 per step
    /// at frame skip 4: the player slides to a stop).
    pub speed: f64,
    /// Thrust per tic in the body frame (forward, left), map units per
    /// tic², from the move keys held ([`THRUST_FORWARD`], [`THRUST_SIDE`]).
    pub thrust: [f64; 2],
    /// Game tics the step lasts (0: no physics prediction).
    pub tics: u32,
}

/// Momentum a held forward (or backward) key adds per tic: vanilla
/// forwardmove 0x19 x 2048 / 65536 map units.
pub const THRUST_FORWARD: f64 = 25.0 * 2048.0 / 65536.0;

/// Momentum a held strafe key adds per tic: sidemove 0x18 x 2048 / 65536.
pub const THRUST_SIDE: f64 = 24.0 * 2048.0 / 65536.0;

/// Runs a step's tics of Doom's player physics from the world momentum
/// `v0` (map units per tic, after the last tic's friction) and the heading
/// `yaw0`, turning `hint.dyaw` evenly over the tics. Returns the step's
/// displacement (world x, y) and the momentum after it. Walls are not
/// known here: a blocked player moves less, and the tracker's measurement
/// corrects the momentum ([`momentum_gain`]).
pub fn simulate(v0: [f64; 2], yaw0: f64, hint: &MotionHint) -> ([f64; 2], [f64; 2]) {
    let (mut v, mut d) = (v0, [0.0; 2]);
    for k in 0..hint.tics {
        add_thrust(&mut v, yaw0, hint, k);
        d[0] += v[0];
        d[1] += v[1];
        v[0] *= FRICTION;
        v[1] *= FRICTION;
    }
    (d, v)
}

/// Adds the thrust of tic `k` of the step (the heading turned evenly from
/// `yaw0` over its `hint.tics`) to the world momentum `v`.
pub(crate) fn add_thrust(v: &mut [f64; 2], yaw0: f64, hint: &MotionHint, k: u32) {
    let yaw = yaw0 + hint.dyaw * (k + 1) as f64 / hint.tics.max(1) as f64;
    let (c, s) = (yaw.cos(), yaw.sin());
    v[0] += hint.thrust[0] * c - hint.thrust[1] * s;
    v[1] += hint.thrust[0] * s + hint.thrust[1] * c;
}

/// How much of a step's displacement error (measured minus simulated) the
/// momentum after it should take: an error δ in the starting momentum moves
/// the step by δ (1 + F + ... + F^(n-1)) and the momentum after it by δ F^n,
/// so the gain is F^n / (1 + F + ... + F^(n-1)) (0.194 at 4 tics).
pub fn momentum_gain(tics: u32) -> f64 {
    let sum: f64 = (0..tics).map(|k| FRICTION.powi(k as i32)).sum();
    if sum == 0.0 { 0.0 } else { FRICTION.powi(tics as i32) / sum }
}

/// Doom's ground friction per tic (`FRICTION` = 0xe800 / 0x10000).
pub const FRICTION: f64 = 0.90625;

impl MotionHint {
    /// A hint with a yaw change and the velocity kept (no physics).
    pub fn turn(dyaw: f64) -> Self {
        Self { dyaw, speed: 1.0, thrust: [0.0; 2], tics: 0 }
    }
}

/// Predicts each step's yaw change from the action names, keeping the
/// count of tics a turn key has been held.
#[derive(Clone, Debug, PartialEq)]
pub struct TurnModel {
    /// Game tics per step.
    pub frame_skip: u32,
    /// Tics of slow turning at the start of a held turn (ZDoom: 5, i.e.
    /// `turnheld < 6` after its increment).
    pub slow_tics: u32,
    /// Degrees per tic while turning slowly (320 / 65536 of a circle).
    pub slow_deg: f64,
    /// Degrees per tic at full speed (640 / 65536 of a circle).
    pub fast_deg: f64,
    /// Tics at an episode's start whose input the engine drops (7).
    pub start_lag_tics: u32,
    held: u32,
    /// Tics since the episode started.
    since_start: u32,
}

impl TurnModel {
    /// The engine's model at a frame skip, at the start of an episode.
    pub fn new(frame_skip: u32) -> Self {
        Self {
            frame_skip,
            slow_tics: 5,
            slow_deg: 320.0 * 360.0 / 65536.0,
            fast_deg: 640.0 * 360.0 / 65536.0,
            start_lag_tics: 7,
            held: 0,
            since_start: 0,
        }
    }

    /// Direction of an action: +1 turn left, -1 turn right, 0 no turn.
    pub fn direction(action: &str) -> i32 {
        if action.starts_with("turn_left") {
            1
        } else if action.starts_with("turn_right") {
            -1
        } else {
            0
        }
    }

    /// A new episode: forgets the held turn, and the next steps start with
    /// the engine's dropped tics.
    pub fn reset(&mut self) {
        self.held = 0;
        self.since_start = 0;
    }

    /// Whether an action holds a move key (forward, backward, strafe).
    pub fn moves(action: &str) -> bool {
        ["forward", "backward", "strafe", "move"].iter().any(|m| action.starts_with(m))
    }

    /// The thrust per tic (forward, left) of an action's move key, by its
    /// name (the paper's action names: `forward`, `backward`,
    /// `strafe_left`, `strafe_right`, with or without `_attack`).
    pub fn thrust(action: &str) -> [f64; 2] {
        if action.starts_with("forward") {
            [THRUST_FORWARD, 0.0]
        } else if action.starts_with("backward") {
            [-THRUST_FORWARD, 0.0]
        } else if action.starts_with("strafe_left") || action.starts_with("move_left") {
            [0.0, THRUST_SIDE]
        } else if action.starts_with("strafe_right") || action.starts_with("move_right") {
            [0.0, -THRUST_SIDE]
        } else {
            [0.0; 2]
        }
    }

    /// The hint for a step that executes `action`; advances the model.
    pub fn hint(&mut self, action: &str) -> MotionHint {
        // The tics of this step the engine executes (the last ones, at an
        // episode's start).
        let dropped = self.start_lag_tics.saturating_sub(self.since_start).min(self.frame_skip);
        let tics = self.frame_skip - dropped;
        self.since_start = self.since_start.saturating_add(self.frame_skip);
        let speed = if Self::moves(action) && tics > 0 { 1.0 } else { FRICTION.powi(self.frame_skip as i32) };
        let thrust = Self::thrust(action);
        let dir = Self::direction(action);
        if dir == 0 {
            self.held = 0;
            return MotionHint { dyaw: 0.0, speed, thrust, tics };
        }
        let mut deg = 0.0;
        for tic in 0..self.frame_skip {
            self.held += 1;
            if tic >= dropped {
                deg += if self.held <= self.slow_tics { self.slow_deg } else { self.fast_deg };
            }
        }
        MotionHint { dyaw: dir as f64 * deg.to_radians(), speed, thrust, tics }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_start_drops_seven_tics() {
        let mut m = TurnModel::new(4);
        let d = |h: MotionHint| h.dyaw.to_degrees();
        let first = m.hint("turn_left");
        assert_eq!((first.dyaw, first.tics), (0.0, 0));
        // turnheld counted the dropped tics: the one executed is fast.
        let second = m.hint("turn_left");
        assert!((d(second) - 3.515625).abs() < 1e-9 && second.tics == 1);
        assert!((d(m.hint("turn_left")) - 14.0625).abs() < 1e-9);
        m.reset();
        assert_eq!(m.hint("forward").tics, 0);
        assert_eq!(m.hint("forward").tics, 1);
        assert_eq!(m.hint("forward").tics, 4);
    }

    #[test]
    fn ramp_then_full_speed() {
        let mut m = TurnModel::new(4);
        let d = |h: MotionHint| h.dyaw.to_degrees();
        // Past the episode's dropped tics.
        m.hint("forward");
        m.hint("forward");
        assert!((d(m.hint("turn_left")) - 7.03125).abs() < 1e-9);
        assert!((d(m.hint("turn_left")) - 12.3046875).abs() < 1e-9);
        assert!((d(m.hint("turn_left")) - 14.0625).abs() < 1e-9);
        // Switching direction keeps the key held (either key counts).
        assert!((d(m.hint("turn_right")) + 14.0625).abs() < 1e-9);
        assert_eq!(m.hint("forward"), MotionHint { dyaw: 0.0, speed: 1.0, thrust: [THRUST_FORWARD, 0.0], tics: 4 });
        assert!((m.hint("attack").speed - 0.90625f64.powi(4)).abs() < 1e-12);
        assert!((d(m.hint("turn_right_attack")) + 7.03125).abs() < 1e-9);
    }

    /// The engine's walk, measured (deathmatch, frame skip 4, pose
    /// variables): from rest after the first step's lag, 0.781, 9.571,
    /// 17.305, 22.521, 26.039 units per step; released at 32.644 units per
    /// step, it slides 25.755, 17.372, 11.718.
    #[test]
    fn simulated_walk_matches_the_engine() {
        let fwd = MotionHint { dyaw: 0.0, speed: 1.0, thrust: [THRUST_FORWARD, 0.0], tics: 4 };
        // The step that moved 0.781 held the key for its last tic only.
        let (d, mut v) = simulate([0.0; 2], 0.0, &MotionHint { tics: 1, ..fwd });
        assert!((d[0] - 0.781).abs() < 1e-3);
        for want in [9.571, 17.305, 22.521, 26.039] {
            let (d, v1) = simulate(v, 0.0, &fwd);
            assert!((d[0] - want).abs() < 0.01, "{} vs {want}", d[0]);
            assert!(d[1].abs() < 1e-12);
            v = v1;
        }
        // Terminal speed: thrust / (1 - F) per tic.
        for _ in 0..40 {
            v = simulate(v, 0.0, &fwd).1;
        }
        let (d, _) = simulate(v, 0.0, &fwd);
        assert!((d[0] - 4.0 * THRUST_FORWARD / (1.0 - FRICTION)).abs() < 0.05);
        // Released: each step slides F^4 of the one before.
        let idle = MotionHint { thrust: [0.0; 2], ..fwd };
        let (a, v2) = simulate(v, 0.0, &idle);
        let (b, _) = simulate(v2, 0.0, &idle);
        assert!((b[0] / a[0] - FRICTION.powi(4)).abs() < 1e-9);
        // Heading: thrust follows the yaw (facing +y moves along +y).
        let (d, _) = simulate([0.0; 2], std::f64::consts::FRAC_PI_2, &fwd);
        assert!(d[0].abs() < 1e-9 && d[1] > 0.0);
    }

    #[test]
    fn momentum_gain_undoes_a_start_momentum_error() {
        let fwd = MotionHint { dyaw: 0.1, speed: 1.0, thrust: [THRUST_FORWARD, 0.0], tics: 4 };
        let truth = [3.0, -1.0];
        let guess = [1.0, 1.0];
        let (dt, vt) = simulate(truth, 0.2, &fwd);
        let (dg, vg) = simulate(guess, 0.2, &fwd);
        let g = momentum_gain(4);
        assert!((g - 0.194).abs() < 1e-3);
        for i in 0..2 {
            assert!((vg[i] + g * (dt[i] - dg[i]) - vt[i]).abs() < 1e-9);
        }
    }
}
