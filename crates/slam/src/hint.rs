//! Motion priors from the commanded action.
//!
//! Doom turns by a fixed angle per tic while a turn key is held, slowly for
//! the first tics (ZDoom's `G_BuildTiccmd`: `angleturn` 640 units per tic,
//! 320 while `turnheld < SLOWTURNTICS`; a full circle is 65536 units). At
//! frame skip 4 a held turn gives 7.03°, 12.30°, then 14.06° per step. The
//! numbers are checked against the engine's pose in `tests/engine.rs`.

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
}

/// Doom's ground friction per tic (`FRICTION` = 0xe800 / 0x10000).
pub const FRICTION: f64 = 0.90625;

impl MotionHint {
    /// A hint with a yaw change and the velocity kept.
    pub fn turn(dyaw: f64) -> Self {
        Self { dyaw, speed: 1.0 }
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
    held: u32,
}

impl TurnModel {
    /// The engine's model at a frame skip.
    pub fn new(frame_skip: u32) -> Self {
        Self { frame_skip, slow_tics: 5, slow_deg: 320.0 * 360.0 / 65536.0, fast_deg: 640.0 * 360.0 / 65536.0, held: 0 }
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

    /// Forgets the held turn (a new episode).
    pub fn reset(&mut self) {
        self.held = 0;
    }

    /// Whether an action holds a move key (forward, backward, strafe).
    pub fn moves(action: &str) -> bool {
        ["forward", "backward", "strafe", "move"].iter().any(|m| action.starts_with(m))
    }

    /// The hint for a step that executes `action`; advances the model.
    pub fn hint(&mut self, action: &str) -> MotionHint {
        let speed = if Self::moves(action) { 1.0 } else { FRICTION.powi(self.frame_skip as i32) };
        let dir = Self::direction(action);
        if dir == 0 {
            self.held = 0;
            return MotionHint { dyaw: 0.0, speed };
        }
        let mut deg = 0.0;
        for _ in 0..self.frame_skip {
            self.held += 1;
            deg += if self.held <= self.slow_tics { self.slow_deg } else { self.fast_deg };
        }
        MotionHint { dyaw: dir as f64 * deg.to_radians(), speed }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_then_full_speed() {
        let mut m = TurnModel::new(4);
        let d = |h: MotionHint| h.dyaw.to_degrees();
        assert!((d(m.hint("turn_left")) - 7.03125).abs() < 1e-9);
        assert!((d(m.hint("turn_left")) - 12.3046875).abs() < 1e-9);
        assert!((d(m.hint("turn_left")) - 14.0625).abs() < 1e-9);
        // Switching direction keeps the key held (either key counts).
        assert!((d(m.hint("turn_right")) + 14.0625).abs() < 1e-9);
        assert_eq!(m.hint("forward"), MotionHint { dyaw: 0.0, speed: 1.0 });
        assert!((m.hint("attack").speed - 0.90625f64.powi(4)).abs() < 1e-12);
        assert!((d(m.hint("turn_right_attack")) + 7.03125).abs() < 1e-9);
    }
}
