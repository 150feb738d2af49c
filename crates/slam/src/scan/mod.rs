//! 2-D scan matching against a map of the walls seen so far: a Doom prior
//! beyond ORB-SLAM2.
//!
//! Doom's walls are vertical and its camera never pitches or rolls, so the
//! depth buffer's horizon rows are a laser scan at eye height: one range per
//! image column, on every frame, whatever the texture. Features need texture
//! and depth under them (a frame facing a bare or far wall gives ORB too few
//! points), but a scan needs only walls in range. Each frame's scan is
//! aligned to a grid map built from the scans of earlier frames (Hector
//! SLAM's scan-to-map idea, with point-to-line residuals as in
//! Censi's PL-ICP), starting from the feature tracker's pose or, when that
//! failed, its prediction; a soft prior towards that start keeps
//! degenerate scans (a straight corridor constrains no motion along it)
//! from sliding. Aligning to the map, not to the previous scan, is what keeps
//! the error from growing while the player stays in mapped space.
//!
//! Range quantisation: the buffer gives walls in steps of ~7.14 units (240
//! rows). Every map cell holds the mean of all points that fell in it, from
//! many distances and angles, so the map averages the steps out; one scan's
//! steps are independent from wall to wall and mostly average out in the
//! least squares.

mod extract;
mod map;

use serde::{Deserialize, Serialize};

pub use self::extract::{WallDirection, extract, wall_direction, wrap_quarter};
pub use self::map::{Alignment, ScanMap, pinned_shift, to_world};

/// Scan-matching settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScanConfig {
    /// Rows above and below the horizon row read for each column.
    pub half_band: usize,
    /// Columns between two scan points.
    pub column_step: usize,
    /// Map cell side, map units.
    pub cell: f64,
    /// Association radius around a scan point, in cells.
    pub search_cells: i32,
    /// Half side, in cells, of the neighbourhood whose cell means give a
    /// wall's direction.
    pub normal_cells: i32,
    /// A neighbourhood is a line when its smaller covariance eigenvalue is
    /// under this fraction of the larger.
    pub line_ratio: f64,
    /// Gauss-Newton iterations.
    pub iterations: usize,
    /// Standard deviation of a point-to-line residual, map units.
    pub sigma: f64,
    /// Residuals over this many sigmas are outliers.
    pub outlier_sigmas: f64,
    /// Matched points needed to accept an alignment. Default 30: most
    /// frames the tracker lost had scans of 25-38 points, all matched.
    /// With [`ScanConfig::min_support`] keeping the scans of one wall from
    /// sliding along it, 30 instead of 40 over deathmatch seeds 1-60 (2,000
    /// steps) raised the tracked fraction 0.968 → 0.981 and cut the
    /// re-initialisations 1,024 → 397, runs within 8 units 44 → 47, mean /
    /// median ATE 7.44 / 5.77 → 7.39 / 5.82, better in 16 runs, worse in 11
    /// (`results/slam-scan-min-matches-30-seeds1-60.json`); 24 before
    /// `min_support` had doubled the mean ATE.
    pub min_matches: usize,
    /// Fraction of the scan that must match.
    pub min_match_fraction: f64,
    /// Manhattan-world yaw prior: when the walls a scan sees run along two
    /// perpendicular directions, their direction in the world must be the
    /// level's (`manhattan_frame_deg`, mod 90°); the yaw is pulled towards
    /// it. For levels whose walls are mostly axis-aligned, as Doom's
    /// deathmatch map entirely is.
    pub manhattan: bool,
    /// The level's Manhattan direction in the world (degrees, mod 90) when
    /// it is known; `None`: the direction the first frame that shows one
    /// clearly measures, at that frame's pose, whose yaw error it then
    /// keeps for the whole run. Default `Some(0.0)`, the map's axes: Doom
    /// levels are drawn on the editor's grid, and on deathmatch 99.8% of
    /// the wall length lies within 0.1° of an axis (engine test
    /// `deathmatch_walls_lie_on_the_axes`), while the first clear frame's
    /// direction was 0.02-0.97° off on seeds 1-5, 14, 20 and 33, most of it
    /// the pose's yaw error at that frame.
    #[serde(with = "crate::optional")]
    pub manhattan_frame_deg: Option<f64>,
    /// Fraction of the Manhattan yaw error corrected per frame.
    pub manhattan_gain: f64,
    /// Larger errors (degrees) are taken as a non-Manhattan view and ignored
    /// (but see `manhattan_streak`).
    pub manhattan_max_deg: f64,
    /// A larger error that this many scans in a row show alike (within
    /// `manhattan_streak_tol_deg`) is the yaw's, not the walls': the yaw is
    /// set right at once and the local map, built at the wrong yaw, turns
    /// with it about the current position. 0: off (a yaw more than
    /// `manhattan_max_deg` off stays off). Default 8: on deathmatch seeds
    /// 1-40 it fired in 7 runs and lowered the ATE in 6 (seed 4: 166 → 72,
    /// seed 33: 169 → 35; seed 6: 439 → 466), mean 76.7 → 71.1
    /// (`results/slam-manhattan-streak-seeds1-40.json`); runs where the
    /// yaw never went more than 10° off are unchanged.
    pub manhattan_streak: u32,
    /// How closely the errors of such a streak must agree, degrees.
    pub manhattan_streak_tol_deg: f64,
    /// Least agreement of the wall directions with one Manhattan frame
    /// (1: every wall on it).
    pub manhattan_min_strength: f64,
    /// Least length of fitted walls in the scan, map units.
    pub manhattan_min_length: f64,
    /// A frame neither the features nor the scan from the prediction could
    /// place is aligned again from the last frame's position (a velocity
    /// gone wrong walks the prediction through walls). Default off: it
    /// mends the runaway it targets (engine test: a player sliding along
    /// the wall it walked into ends 499.9 units off without, 1.9 with) and
    /// over deathmatch seeds 1-60 the mean ATE went 57.8 → 56.2 and the
    /// median 24.8 → 26.2, better in 10 runs and worse in 11 (seed 1:
    /// 16.5 → 34.2; seed 24: 86.8 → 18.9;
    /// `results/slam-scan-retry-seeds1-60.json`): no gain.
    pub retry_from_last: bool,
    /// Prior towards the start pose when the feature tracker solved it:
    /// position and yaw standard deviations (units, degrees); the wall
    /// loop's confirmation of a correction uses it.
    pub tracked_prior: (f64, f64),
    /// The same when the start is only a prediction or a rebuilt map's
    /// pose (every frame the scan places).
    pub predicted_prior: (f64, f64),
    /// An alignment that turns the pose more than this from the start
    /// (degrees) is not accepted. The start's yaw comes from the turn
    /// keys' exact model (14.06 degrees a step) and rarely errs by more
    /// than a few degrees, while a scan matched to the wrong walls can
    /// turn it much further against its prior, with a hundred points
    /// outweighing it (deathmatch seed 24, step 967-968: 17 then 46
    /// degrees off, which the Manhattan prior cannot see at 45). Default
    /// 10; on top of [`crate::track::AliasCheck::free_path`] over
    /// deathmatch seeds 1-60 it changed 5 runs by over half a unit (seed 51
    /// 75.7 → 17.3, seed 4 88.4 → 14.8, seed 27 57.4 → 61.9), mean ATE 28.7 →
    /// 26.5, yaw RMSE 1.52° → 0.92°
    /// (`results/slam-free-path-turn-gate-seeds1-60.json`).
    #[serde(with = "crate::optional")]
    pub max_turn_deg: Option<f64>,
    /// An alignment moves the position from the start only along the
    /// directions its matches pin as firmly as this many points on a wall
    /// square to them would ([`Alignment::support`]'s eigenvalues); along a
    /// weaker one the start's position is kept. A scan of one long wall
    /// fixes the distance to it, not the place along it, and a wrong
    /// association can slide it there far past what the player moved
    /// (deathmatch seed 27, step 1568: eigenvalues 41.0 and 0.0, a 38-unit
    /// slide while the player stood still; engine test
    /// `a_scan_does_not_slide_the_pose_along_the_one_wall_it_sees`).
    /// `None`: off. Default 1 (less than one point's worth: only what no
    /// match pins at all): over deathmatch seeds 1-60 (2,000 steps) mean /
    /// median ATE 8.2 / 5.8 → 7.4 / 5.8, runs within 8 41 → 44, bad steps
    /// 723 → 440, tracked 0.966 → 0.968, better in 12 runs, worse in 2
    /// (`results/slam-scan-min-support-seeds1-60.json`). At 8 it also
    /// kept the prediction where the scan's weak (3-5 point) corrections
    /// were right, against a physics that ran a blocked player on: mean
    /// 9.7 → 13.7 on seeds 1-24 (`slam-loop-visit-check-seeds1-60.json`).
    #[serde(with = "crate::optional")]
    pub min_support: Option<f64>,
}

impl Default for ScanConfig {
    fn default() -> Self {
        Self {
            half_band: 3,
            column_step: 2,
            cell: 4.0,
            search_cells: 3,
            normal_cells: 3,
            line_ratio: 0.5,
            iterations: 12,
            sigma: 3.0,
            outlier_sigmas: 3.0,
            min_matches: 30,
            min_match_fraction: 0.4,
            manhattan: true,
            manhattan_frame_deg: Some(0.0),
            manhattan_gain: 0.3,
            manhattan_max_deg: 10.0,
            manhattan_streak: 8,
            manhattan_streak_tol_deg: 3.0,
            manhattan_min_strength: 0.8,
            manhattan_min_length: 100.0,
            retry_from_last: false,
            tracked_prior: (8.0, 2.0),
            predicted_prior: (40.0, 4.0),
            max_turn_deg: Some(10.0),
            min_support: Some(1.0),
        }
    }
}
