//! The tracker's settings: [`TrackerConfig`] and its sub-configs
//! ([`ScanReach`], [`Collide`], [`AliasCheck`], [`PhysicsBlend`]).
//!
//! All are serde structs that refuse unknown fields and take their
//! defaults for the fields left out, so a TOML file can give only the
//! settings it changes. TOML has no null: an optional setting (`Option`)
//! is turned off by `false` and given by its value or table (`{}` for a
//! sub-config's defaults; see `crate::optional`).

use serde::{Deserialize, Serialize};

use crate::loop_closing::LoopConfig;
use crate::orb::OrbConfig;
use crate::reloc::RelocConfig;
use crate::scan::ScanConfig;
use crate::solve::{NoiseModel, RansacConfig};
use crate::wall_loop::WallLoopConfig;

#[cfg(doc)]
use super::Tracker;

/// Tracker settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Feature extraction.
    pub orb: OrbConfig,
    /// Noise model of the inlier test.
    pub noise: NoiseModel,
    /// RANSAC.
    pub ransac: RansacConfig,
    /// Search window around the predicted projection, level-0 pixels
    /// (scaled by the level's scale; ORB-SLAM2's motion-model search: 15).
    pub radius: f64,
    /// Window of the retry when the first search finds too few matches.
    pub wide_radius: f64,
    /// Window of the second search around the solved pose.
    pub local_radius: f64,
    /// Largest Hamming distance of a match (ORB-SLAM2's TH_HIGH: 100,
    /// TH_LOW: 50).
    pub max_hamming: u32,
    /// Best-to-second-best ratio test.
    pub ratio: f32,
    /// Inliers needed to call a frame tracked.
    pub min_inliers: usize,
    /// Keyframes whose points form the local map.
    pub keyframe_window: usize,
    /// A keyframe is inserted when inliers fall under this fraction of the
    /// last keyframe's.
    pub keyframe_ratio: f64,
    /// ... or under this count.
    pub keyframe_min_inliers: usize,
    /// New map points per keyframe (closest first).
    pub new_points: usize,
    /// Standard deviation of the action's yaw prior, degrees.
    pub yaw_prior_sigma_deg: f64,
    /// Consecutive lost frames after which the local map is rebuilt.
    pub reinit_after: u32,
    /// RANSAC seed.
    pub seed: u64,
    /// Scan matching of the horizon rows against a wall map after the
    /// feature step ([`crate::scan`]); `None`: features only.
    #[serde(with = "crate::optional")]
    pub scan: Option<ScanConfig>,
    /// Relocalisation against a database of earlier keyframes
    /// ([`crate::reloc`]) after [`Tracker::kidnapped`]; `None`: off.
    #[serde(with = "crate::optional")]
    pub reloc: Option<RelocConfig>,
    /// Loop closing against the keyframe database with a pose graph
    /// ([`crate::loop_closing`]); needs `reloc` (the database). `None`: off.
    #[serde(with = "crate::optional")]
    pub loops: Option<LoopConfig>,
    /// Loop detection by the walls ([`crate::wall_loop`]): the recent
    /// scans matched against an earlier visit's, a match adding a loop edge
    /// to the same pose graph; needs `scan` and `loops`. `None`: off.
    /// Default on: on deathmatch (2,000 steps) it closes 0-39 loops a run
    /// (the features close 0-5), and over seeds 1-60 the mean ATE went
    /// from 61.5 to 57.8 and the median from 34.3 to 24.8, better in 32
    /// runs and worse in 19 (`results/slam-wall-loops-seeds1-60.json`).
    /// Not on every set: seeds 1-20 (on which earlier changes were tuned)
    /// went 61.2 / 30.0 → 82.7 / 42.7, seeds 21-40 81.0 / 54.1 → 62.0 /
    /// 26.6, seeds 41-60 42.3 / 21.7 → 28.6 / 16.1. The failures it does
    /// not mend (aliased corridors, runaway dead reckoning) jump further
    /// than its 64-unit search reaches. Cost: a try (one call in ten) took
    /// 12.8 / 15.0 ms median and 99 / 110 ms at most on seed 1, on a machine
    /// whose ORB extraction ran 8-11 ms; track p95 20.4 / 26.0 ms against
    /// 16.5 / 19.9 without (`results/slam-wall-loops-timing.json`) when
    /// the try ran inside `track`. With [`TrackerConfig::loop_thread`] it
    /// runs on a thread of its own: track p95 19.1 / 18.1 against 27.4 /
    /// 25.7 inline (`results/slam-wall-loop-thread-timing.json`).
    #[serde(with = "crate::optional")]
    pub wall_loops: Option<WallLoopConfig>,
    /// Predict translation with Doom's player physics from the action's
    /// thrust ([`crate::hint::simulate`]) instead of a constant velocity.
    /// Default on, with [`TrackerConfig::hint_yaw`] (measured together;
    /// see there): a constant velocity carries a scan's wrong jump into the
    /// next prediction (seed 4, step 235: 90 units through a wall, then
    /// 96, 61 and 44 more), the physics' thrust does not. Measured alone,
    /// long before the scan's gates and the colliding physics (seeds 1-5,
    /// 2,000 steps), it had raised the ATE (44.9 / 30.3 / 20.4 / 48.8 /
    /// 7.6 → 20.6 / 89.2 / 29.8 / 197.9 / 4.8): the explore policy keeps
    /// walking into walls and monsters that stop it.
    pub doom_physics: bool,
    /// A frame neither the features nor the scan placed is dead-reckoned
    /// by Doom's physics for the held keys ([`crate::hint::simulate`],
    /// from the momentum the placed frames measured) instead of at the
    /// last velocity, which a bad step or a stop keeps going (a player
    /// standing still was dead-reckoned 20-40 units a frame on seed 21).
    /// Default on: over the 884 lost frames of deathmatch seeds 1-10 the
    /// physics' step was the closer to the engine's by over 2 units in 114
    /// and the last velocity's in 33 (mean step error 3.05 → 2.28 units),
    /// and over seeds 1-60 (2,000 steps) the mean ATE went 57.8 → 43.0 and
    /// the median 24.8 → 17.9, better in 33 runs and worse in 21, lower on
    /// each third (`results/slam-lost-physics-seeds1-60.json`).
    pub lost_physics: bool,
    /// Cross-check a solved step against Doom's physics for the held keys
    /// and solve the physics' prediction too when they disagree (see
    /// [`AliasCheck`]). The inlier-judged check was off: measured on deathmatch seeds
    /// 1-20 (2,000 steps) it fixes the failure it targets — seed 6 walked a
    /// brick corridor whose texture period matched its 33-unit steps and
    /// was tracked standing still for 15 frames, ATE 444 → 94 — but the
    /// mean ATE over the 20 seeds went 79.4 → 76.6 (keep ratio 0.9) and
    /// 84.5 (1.0): it misjudges knockback (a player thrown backwards while
    /// walking forwards), and the runs being chaotic, other seeds lose as
    /// much (seed 19: 113 → 387). That version solved the physics' pose
    /// afresh, and RANSAC slid it back to the aliased one; it now judges
    /// both poses where they are (the tight-window fit), which mends the
    /// case (engine test: seed 40, a player walking one texture period a
    /// step, 417 units off without, 22.5 with; 263 and 8.3 since the
    /// turn model drops the episode's first tics), but over seeds 1-60 (wall
    /// loops on) the mean ATE went 57.8 → 50.7 and the median 24.8 → 28.5
    /// (keep 0.6, better in 27 runs, worse in 28) or 46.8 / 27.6 (keep
    /// 0.3 with the wall veto, better in 18, worse in 36). Scored per
    /// decision against the engine's pose (seeds 1-12, 168 frames checked)
    /// the physics' pose was the closer one in 21 of the 88 it took and
    /// the solved one in 31: the inlier ratio does not tell them apart
    /// (`results/slam-alias-fixed-seeds1-60.json`). Judged by physics
    /// instead ([`AliasCheck::free_path`]: only a step short of the
    /// physics' across a path nothing blocks), it is on by default: over
    /// seeds 1-60 the mean ATE went 39.0 → 28.7 (seed 6's brick corridor
    /// 374.4 → 29.0, seed 12 166.5 → 15.4), the median 13.9 → 14.2, better
    /// in 23 runs and worse in 17, RPE 2.321 → 2.295, bad steps 1,681 →
    /// 1,705 (`results/slam-alias-free-path-seeds1-60.json`), and with the
    /// scan's turn gate ([`crate::scan::ScanConfig::max_turn_deg`]) mean
    /// 26.5, median 14.2, better 23, worse 15, RPE 2.302, bad steps 1,706,
    /// 14 runs of 60 at ATE ≤ 8 against 12
    /// (`results/slam-free-path-turn-gate-seeds1-60.json`).
    #[serde(with = "crate::optional")]
    pub alias_check: Option<AliasCheck>,
    /// Run each loop query and each wall-loop try on a thread of its own
    /// while the caller steps the engine and the next frame's features are
    /// extracted (ORB-SLAM2's loop-closing thread). Their results are
    /// applied at a fixed point of the next [`Tracker::track`] call, before
    /// anything reads the pose or the map (the wall loop first), so a run
    /// gives the same poses as with both inline (`false`: run at the end
    /// of the call, on the state as it was, then applied in the same
    /// order); only the frame whose output reports the loop moves one
    /// later.
    pub loop_thread: bool,
    /// Read a wall keypoint's depth from a line fitted to the inverse
    /// depth of its row's wall pixels around it
    /// ([`crate::depth::wall_plane_depth`]: sub-byte depth on slanted
    /// walls) instead of its own byte. Default on: wall pixels
    /// back-projected at the engine's pose land a median 1.87 units from
    /// the level's walls instead of 2.21 (p90 5.10 instead of 6.16;
    /// `examples/depth_check.rs`), and on deathmatch seeds 1-40 (2,000
    /// steps) bad steps fell from 2,239 to 2,072 and the mean ATE from
    /// 85.7 to 76.7 (`results/slam-plane-depth-seeds1-40.json`).
    pub plane_depth: bool,
    /// Share of the momentum correction ([`crate::hint::momentum_gain`])
    /// taken from a frame the scan alone placed (its pose is noisier than
    /// a feature pose).
    pub scan_momentum_share: f64,
    /// Blend a feature-tracked position with Doom's physics prediction for
    /// the held keys ([`crate::hint::simulate`] from the measured
    /// momentum): the two err apart, and the blend's step is closer to the
    /// engine's than either's. Default on: over deathmatch seeds 1-60 the
    /// mean / median ATE went 45.2 / 18.6 → 37.9 / 16.9 (see
    /// [`PhysicsBlend`]). `None`: the features' position.
    #[serde(with = "crate::optional")]
    pub physics_blend: Option<PhysicsBlend>,
    /// Give floor and ceiling keypoints a depth from a line fitted to the
    /// inverse depth of their column ([`crate::depth::flat_plane_depth`];
    /// needs the labels buffer). Off: only wall keypoints have a depth.
    /// Default on: keypoints with a depth 412 → 500 (median over runs),
    /// and over deathmatch seeds 1-60 (2,000 steps) bad steps 2,051 →
    /// 1,681, RPE 2.49 → 2.32 units, median ATE 15.9 → 13.9, but mean ATE
    /// 36.0 → 39.0 (better in 31 runs, worse in 28;
    /// `results/slam-floor-depth-seeds1-60.json`).
    pub floor_depth: bool,
    /// Run Doom's physics against the walls and solid things the last
    /// frame saw ([`crate::collide`]) instead of through them (see
    /// [`Collide`]). `None`: the free simulation. Default on, for a lost
    /// frame's dead reckoning only: over
    /// deathmatch seeds 1-60 (2,000 steps) the mean / median ATE went
    /// 26.5 / 14.2 (free) → 21.3 / 13.3, against 23.2 / 13.8 with the
    /// colliding step for every use of the physics, and 13 runs of 60 end
    /// within ATE 8 (free 14, everywhere 9;
    /// `results/slam-collide-lost-only-seeds1-60.json`,
    /// `results/slam-collide-seeds1-60.json`). Engine test
    /// `colliding_physics_dead_reckons_nearer_the_engine`.
    #[serde(with = "crate::optional")]
    pub collide: Option<Collide>,
    /// With a hint, the yaw is the turn model's: the last frame's yaw plus
    /// the action's turn ([`crate::hint::TurnModel`]), held fixed in the
    /// feature solve, the scan alignment and the loop searches, with no
    /// Manhattan correction, and kept by the pose-graph optimisation
    /// (positions only). Doom turns the player by exactly the commanded
    /// angle: the engine's yaw change differed from the model's by over
    /// 0.06° in none of the 120,000 steps of deathmatch seeds 1-60
    /// (`yaw_hint_misses` 0), so the anchored yaw stays right while every
    /// measured correction adds its own error. Default on, with
    /// [`TrackerConfig::doom_physics`]: over deathmatch seeds 1-60 (2,000
    /// steps) the yaw RMSE went 0.877° → 0.000°, mean / median ATE 21.3 /
    /// 13.3 → 18.9 / 10.5, runs within ATE 8 13 → 26, RPE 2.256 → 1.965,
    /// bad steps 1,706 → 1,123, better in 41 runs, worse in 19 (the worst
    /// run 96.7 → 127.7; `results/slam-hint-yaw-physics-seeds1-60.json`).
    /// The yaw alone held (the flags' equivalent, seeds 1-20) gave a
    /// median 12.7 → 10.0 but mean 17.2 → 57.8: scan jumps then ran away
    /// at constant velocity.
    pub hint_yaw: bool,
    /// A frame the features lost is placed by the scan only within the
    /// physics' reach of the last pose the features tracked (see
    /// [`ScanReach`]). `None`: any accepted alignment places it. Default
    /// on, with [`TrackerConfig::check_rebuilt_map`]: over deathmatch
    /// seeds 1-60 (2,000 steps) the mean / median ATE went 18.9 / 10.5 →
    /// 13.3 / 7.8 with the reach alone and → 10.2 / 6.3 with both, runs
    /// within ATE 8 26 → 31 → 38, runs over 40 6 → 4 → 1, bad steps 1,123
    /// → 825 → 768, both better than without in 38 runs, worse in 11
    /// (`results/slam-scan-reach-rebuilt-seeds1-60.json`). What it stops:
    /// a scan of a player stopped at a wall slid along it (seed 12, step
    /// 183: 20 units while the player moved 0.9), and a player turning on
    /// the spot in a corner walked off by scans 25 units a frame (seed 42,
    /// step 1342: 116.2 → 14.5 for the run). Engine test
    /// `scan_reach_drops_a_slide_along_a_wall`.
    #[serde(with = "crate::optional")]
    pub scan_reach: Option<ScanReach>,
    /// A local map rebuilt at a dead-reckoned pose ([`TrackerConfig::reinit_after`]
    /// lost frames) is provisional: the scan checks the frames tracked
    /// against it, an accepted alignment moves it (pose, keyframes, points)
    /// by the scan's correction, and its frames' scans stay out of the wall
    /// map until then. `false`: the rebuilt map is taken as placed, and
    /// where the scan sets the next lost frame right the frame after it
    /// tracks the rebuilt map back to the wrong place (seed 34, steps
    /// 143-160: 4.0 units off, then 33.6, then 117 by step 160; checked:
    /// 6.5 at step 160, 127.7 → 24.3 for the run). Default on (see
    /// [`TrackerConfig::scan_reach`] for the 60 seeds). Engine test
    /// `a_rebuilt_map_moves_with_the_scan_correction`.
    pub check_rebuilt_map: bool,
}

/// How far the scan may place a frame the features lost
/// ([`TrackerConfig::scan_reach`]). Doom's physics, run free from the
/// estimated momentum with the held keys, is how far the player can have
/// gone: walls and things only shorten a step. So an alignment that puts
/// the player further from the last feature-tracked pose than the free
/// steps since then add up to (plus `margin` and `per_step` a frame) slid
/// along a degenerate or wrongly mapped wall, and the frame is dead-reckoned
/// instead.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScanReach {
    /// Map units allowed beyond the physics' reach (the anchor's own
    /// error, the scan's noise).
    pub margin: f64,
    /// Map units added per frame since the anchor (momentum error,
    /// pushes).
    pub per_step: f64,
}

impl Default for ScanReach {
    fn default() -> Self {
        Self { margin: 8.0, per_step: 1.0 }
    }
}

/// Where the physics' step is run against the last frame's blocking points
/// ([`TrackerConfig::collide`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Collide {
    /// Map units off the player's box in the collision test: wall depth
    /// steps 7.14 units a byte, so a wall read half a byte too near would
    /// stop a player walking past it. Default 3.5: dead-reckoning runs of 3
    /// steps from the engine's pose (engine test, seed 3) ended nearer the
    /// engine than the free simulation in 32 of the 32 runs where the two
    /// differed, mean end error 12.35 → 4.77 (shrink 1: 34 of 45, 11.76 →
    /// 7.76; 2: 34 of 39, 6.04; 5: 25 of 27, 7.46).
    pub shrink: f64,
    /// The last frame's blocking points are collected this far from the
    /// camera, map units (a step is at most ~67 units).
    pub reach: f64,
}

impl Default for Collide {
    fn default() -> Self {
        Self { shrink: 3.5, reach: 128.0 }
    }
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            orb: OrbConfig::default(),
            noise: NoiseModel::default(),
            ransac: RansacConfig::default(),
            radius: 15.0,
            wide_radius: 45.0,
            local_radius: 5.0,
            max_hamming: 60,
            ratio: 0.9,
            min_inliers: 20,
            keyframe_window: 8,
            keyframe_ratio: 0.75,
            keyframe_min_inliers: 120,
            new_points: 500,
            yaw_prior_sigma_deg: 1.0,
            reinit_after: 3,
            seed: 1,
            scan: Some(ScanConfig::default()),
            reloc: Some(RelocConfig::default()),
            loops: Some(LoopConfig::default()),
            wall_loops: Some(WallLoopConfig::default()),
            doom_physics: true,
            lost_physics: true,
            alias_check: Some(AliasCheck::default()),
            loop_thread: true,
            plane_depth: true,
            scan_momentum_share: 0.5,
            physics_blend: Some(PhysicsBlend::default()),
            floor_depth: true,
            collide: Some(Collide::default()),
            hint_yaw: true,
            scan_reach: Some(ScanReach::default()),
            check_rebuilt_map: true,
        }
    }
}

/// When a solved step is checked against Doom's physics (repeated
/// textures alias a walking player to a standing one).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AliasCheck {
    /// Only steps the physics expects to move at least this far (units).
    pub min_step: f64,
    /// The solved and simulated displacements differ by at least this
    /// (units) ...
    pub min_gap: f64,
    /// ... and by this fraction of the simulated step.
    pub gap_fraction: f64,
    /// The physics' pose is taken when its inliers (the matches in the
    /// tight window around it, after one refinement)
    /// reach this ratio of the solved pose's, judged the same way: both
    /// held where they are, since RANSAC in the wide windows slid a
    /// physics' pose solved afresh back to the aliased one (deathmatch seed
    /// 40, step 1122).
    pub keep_ratio: f64,
    /// The physics' pose is taken only when the frame's
    /// horizon-row scan lays at least as many points on the wall map there
    /// as at the solved pose.
    pub wall_veto: bool,
    /// Judge by physics instead of by inliers (`Some(margin)`, map units):
    /// the check runs only where the solved step falls short of the
    /// physics' along its direction, and the physics' pose is taken only
    /// when nothing that could have stopped the player lies across the
    /// rest of the path in the frame ([`crate::free_path`], the player's
    /// radius plus `margin` either side). A stop needs an obstacle; a
    /// free path makes the features' stop an alias of a repeated texture.
    #[serde(with = "crate::optional")]
    pub free_path: Option<f64>,
}

impl Default for AliasCheck {
    fn default() -> Self {
        Self {
            min_step: 12.0,
            min_gap: 10.0,
            gap_fraction: 0.5,
            keep_ratio: 0.3,
            wall_veto: true,
            free_path: Some(4.0),
        }
    }
}

/// How a placed frame's position and Doom's physics prediction for the
/// held keys are blended ([`TrackerConfig::physics_blend`]). A
/// feature-tracked position becomes `(1 - weight) * features + weight *
/// physics`, unless the two lie more than `gate` units apart (a player
/// stopped by a wall or thrown by a blast: the features' position); a
/// position the scan alone placed stays the scan's.
/// The momentum is still updated from the measured position, so that the
/// physics follows what was measured. Scored per frame against the
/// engine's step (deathmatch seeds 3 and 14, each frame's step from the
/// previous estimate; `results/slam-physics-blend-seeds1-60.json`):
/// - 3,543 feature-tracked frames: the features' step was a mean 1.49
///   units off (median 0.91), the physics' 1.42 (0.68), the blend at
///   weight 0.5 1.09 (0.62) with the 10-unit gate (which takes the
///   features' position on 2.7% of the frames) and 1.06 without;
/// - 260 frames the scan alone placed: the scan's step 5.26 off (median
///   3.54), the physics' 2.11 (1.22), the blend at 0.7 2.44 (1.59). But
///   a scan step also takes out drift against the wall map, which a step
///   error counts against it: after the step the scan's position was a
///   mean 17.38 units from the engine's (17.89 before it), the physics'
///   18.38, the blend's 17.87. Over seeds 1-18 blending those frames at
///   0.7 raised the mean / median ATE from 30.7 / 16.9 to 38.6 / 26.4
///   (better in 6 runs, worse in 11), while the per-step error fell (RPE
///   2.60 → 2.21), so those frames are not blended.
///
/// Over seeds 1-60 (2,000 steps) the blend of feature-tracked frames
/// lowered the mean / median ATE from 45.2 / 18.6 to 37.9 / 16.9 (better
/// in 32 runs, worse in 28), the RPE from 2.79 to 2.57 units and the bad
/// steps from 2,605 to 2,193.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsBlend {
    /// Share of the physics' position in a feature-tracked frame's.
    pub weight: f64,
    /// Largest distance between the two that is blended, map units.
    pub gate: f64,
}

impl Default for PhysicsBlend {
    fn default() -> Self {
        Self { weight: 0.5, gate: 10.0 }
    }
}

/// The Manhattan direction a tracker starts with: the level's when the
/// config knows it, else none until a frame measures one.
pub(super) fn manhattan_frame(cfg: &TrackerConfig) -> Option<f64> {
    cfg.scan.filter(|sc| sc.manhattan).and_then(|sc| sc.manhattan_frame_deg).map(f64::to_radians)
}

#[cfg(test)]
mod tests {
    use super::{AliasCheck, Collide, TrackerConfig};
    use crate::scan::ScanConfig;

    fn parse(text: &str) -> Result<TrackerConfig, String> {
        toml::from_str(text).map_err(|e| e.to_string())
    }

    #[test]
    fn a_toml_gives_only_the_fields_it_changes() {
        let cfg = parse("radius = 20.0\n[scan]\nmin_matches = 25\n").expect("parses");
        let scan = ScanConfig { min_matches: 25, ..ScanConfig::default() };
        assert_eq!(cfg, TrackerConfig { radius: 20.0, scan: Some(scan), ..TrackerConfig::default() });
        assert_eq!(parse("").expect("empty"), TrackerConfig::default());
    }

    #[test]
    fn false_turns_an_optional_setting_off_and_a_value_or_table_gives_it() {
        let cfg = parse("collide = {}\nalias_check = false\n[scan]\nmax_turn_deg = false\n").expect("parses");
        assert_eq!(cfg.collide, Some(Collide::default()));
        assert_eq!(cfg.alias_check, None);
        assert_eq!(cfg.scan.and_then(|s| s.max_turn_deg), None);
        let cfg = parse("[collide]\nshrink = 2\n").expect("parses");
        assert_eq!(cfg.collide, Some(Collide { shrink: 2.0, ..Collide::default() }));
        let cfg = parse("[alias_check]\nfree_path = 6\nkeep_ratio = 0.9\n").expect("parses");
        assert_eq!(
            cfg.alias_check,
            Some(AliasCheck { free_path: Some(6.0), keep_ratio: 0.9, ..AliasCheck::default() })
        );
        let e = parse("collide = true\n").expect_err("true says no setting");
        assert!(e.contains("`true`"), "{e}");
    }

    #[test]
    fn unknown_keys_are_refused_at_every_level() {
        let e = parse("radiuss = 20.0\n").expect_err("typo");
        assert!(e.contains("unknown field `radiuss`"), "{e}");
        let e = parse("[alias_check]\nkeep = 0.5\n").expect_err("typo in a sub-config");
        assert!(e.contains("unknown field `keep`"), "{e}");
        let e = parse("[scan]\nmin_matchez = 5\n").expect_err("typo in another module's config");
        assert!(e.contains("unknown field `min_matchez`"), "{e}");
    }

    #[test]
    fn every_setting_round_trips_through_toml() {
        let changed = TrackerConfig {
            collide: None,
            alias_check: Some(AliasCheck { free_path: None, ..AliasCheck::default() }),
            ..TrackerConfig::default()
        };
        for cfg in [TrackerConfig::default(), changed] {
            let text = toml::to_string(&cfg).expect("writes");
            assert_eq!(parse(&text).expect("reads back"), cfg, "{text}");
        }
    }
}
