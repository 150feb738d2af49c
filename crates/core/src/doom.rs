//! The player's geometry in Doom, in map units: one set of constants for
//! the tracker, the fusion and the ground-truth maps (`docs/vizdoom-facts.md`).

/// The tallest step the player climbs (Doom's `MAXSTEPHEIGHT`): a rise or
/// drop of more is a wall on a map, and an object whose top is higher
/// blocks the way.
pub const STEP_HEIGHT: f64 = 24.0;

/// The player's height (`PLAYER->height`): an opening lower than this
/// cannot be passed, and an object reaching higher than the step but not
/// over the head blocks the way.
pub const PLAYER_HEIGHT: f64 = 56.0;

/// The eye (the camera) above the player's floor (`VIEWHEIGHT`), standing
/// still; walking bobs it by a few units.
pub const EYE_HEIGHT: f64 = 41.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_eye_is_above_the_step_and_under_the_head() {
        const { assert!(STEP_HEIGHT < EYE_HEIGHT && EYE_HEIGHT < PLAYER_HEIGHT) };
    }
}
