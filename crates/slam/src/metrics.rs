//! Trajectory metrics against ground truth (pure: no engine): per-frame
//! records of an estimate and the truth, scored as ATE/RPE and failure
//! events, and the nearest-rank percentile the reports use.
//! `slamdoom_eval::slam` drives the engine and fills the records.
//!
//! Metrics (map units, degrees):
//! - `ate_rmse`: RMSE of the planar (x, y) position error over all frames,
//!   the first pose anchored to ground truth (later episodes: relocalised
//!   or anchored), no alignment afterwards. Height is scored apart (`z_rmse`): view bob moves the
//!   camera while POSITION_Z stays put.
//! - `rpe_trans`, `rpe_rot_deg`: RMSE over consecutive frames of the error
//!   of the relative motion (translation in the earlier frame's heading
//!   frame; yaw change).
//! - `bad_steps`, `bad_turns`: steps whose relative translation error
//!   exceeds [`BAD_STEP_UNITS`] (8 units, the ATE target) or whose yaw
//!   change is off by more than [`BAD_TURN_DEG`] (3°): the failure events
//!   themselves. The runs are chaotic — one changed decision changes the
//!   keyframes and every later failure — so ATE over a few seeds swings
//!   with it; event counts move by the events a change causes or removes.
//! - `tracked_fraction` (in the evaluation's report): frames whose state
//!   after tracking is `Ok`.

use serde::{Deserialize, Serialize};
use slamdoom_core::Pose;
use slamdoom_core::pose::wrap_angle;

/// Per-frame record of a run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameRecord {
    /// Episode index.
    pub episode: usize,
    /// Ground truth.
    pub truth: Pose,
    /// Estimate.
    pub estimate: Pose,
    /// Tracked (state `Ok`).
    pub tracked: bool,
}

/// Trajectory metrics of a run (see the module documentation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Planar ground-truth path length.
    pub path_length: f64,
    /// Planar ATE RMSE.
    pub ate_rmse: f64,
    /// Largest planar error.
    pub ate_max: f64,
    /// Planar error at the last frame.
    pub final_error: f64,
    /// Height RMSE.
    pub z_rmse: f64,
    /// Yaw RMSE, degrees.
    pub yaw_rmse_deg: f64,
    /// Relative translation error RMSE per step.
    pub rpe_trans: f64,
    /// Relative yaw error RMSE per step, degrees.
    pub rpe_rot_deg: f64,
    /// Steps with a relative translation error over [`BAD_STEP_UNITS`].
    #[serde(default)]
    pub bad_steps: usize,
    /// Steps with a relative yaw error over [`BAD_TURN_DEG`].
    #[serde(default)]
    pub bad_turns: usize,
}

/// A step whose relative translation is off by more than this (map units)
/// counts in `bad_steps`.
pub const BAD_STEP_UNITS: f64 = 8.0;
/// A step whose yaw change is off by more than this (degrees) counts in
/// `bad_turns`.
pub const BAD_TURN_DEG: f64 = 3.0;

/// Scores per-frame records.
pub fn score(records: &[FrameRecord]) -> Metrics {
    let n = records.len().max(1) as f64;
    let planar = |r: &FrameRecord| (r.estimate.x - r.truth.x).hypot(r.estimate.y - r.truth.y);
    let mut m = Metrics {
        ate_rmse: (records.iter().map(|r| planar(r).powi(2)).sum::<f64>() / n).sqrt(),
        ate_max: records.iter().map(planar).fold(0.0, f64::max),
        final_error: records.last().map_or(0.0, planar),
        z_rmse: (records.iter().map(|r| (r.estimate.z - r.truth.z).powi(2)).sum::<f64>() / n).sqrt(),
        yaw_rmse_deg: (records.iter().map(|r| wrap_angle(r.estimate.yaw - r.truth.yaw).powi(2)).sum::<f64>() / n)
            .sqrt()
            .to_degrees(),
        ..Metrics::default()
    };
    let (mut et, mut er, mut k) = (0.0, 0.0, 0usize);
    for p in records.windows(2) {
        if p[0].episode != p[1].episode {
            continue;
        }
        m.path_length += (p[1].truth.x - p[0].truth.x).hypot(p[1].truth.y - p[0].truth.y);
        let rel = |a: &Pose, b: &Pose| {
            let (f, l) = a.to_local(b.x, b.y);
            (f, l, wrap_angle(b.yaw - a.yaw))
        };
        let g = rel(&p[0].truth, &p[1].truth);
        let e = rel(&p[0].estimate, &p[1].estimate);
        let (dt, dr) = ((g.0 - e.0).hypot(g.1 - e.1), wrap_angle(g.2 - e.2));
        et += dt * dt;
        er += dr * dr;
        m.bad_steps += usize::from(dt > BAD_STEP_UNITS);
        m.bad_turns += usize::from(dr.abs().to_degrees() > BAD_TURN_DEG);
        k += 1;
    }
    if k > 0 {
        m.rpe_trans = (et / k as f64).sqrt();
        m.rpe_rot_deg = (er / k as f64).sqrt().to_degrees();
    }
    m
}

/// The q-quantile (nearest rank) of the values; 0 for none. Sorts them.
pub fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(episode: usize, t: (f64, f64, f64), e: (f64, f64, f64)) -> FrameRecord {
        FrameRecord {
            episode,
            truth: Pose { x: t.0, y: t.1, z: 0.0, yaw: t.2 },
            estimate: Pose { x: e.0, y: e.1, z: 0.0, yaw: e.2 },
            tracked: true,
        }
    }

    #[test]
    fn metrics_known_answers() {
        // Truth walks 10 per step along x; the estimate walks 11 (1 unit of
        // relative error per step, 0, 1, 2 of absolute error).
        let r = vec![
            rec(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
            rec(0, (10.0, 0.0, 0.0), (11.0, 0.0, 0.0)),
            rec(0, (20.0, 0.0, 0.0), (22.0, 0.0, 0.0)),
        ];
        let m = score(&r);
        assert!((m.ate_rmse - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((m.rpe_trans - 1.0).abs() < 1e-12);
        assert_eq!(m.rpe_rot_deg, 0.0);
        assert_eq!(m.path_length, 20.0);
        assert_eq!(m.final_error, 2.0);
        assert_eq!((m.bad_steps, m.bad_turns), (0, 0));
        // One step 9 units short and 4 degrees off: one bad step, one bad turn.
        let r3 =
            vec![rec(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), rec(0, (10.0, 0.0, 0.0), (1.0, 0.0, 4f64.to_radians()))];
        assert_eq!((score(&r3).bad_steps, score(&r3).bad_turns), (1, 1));
        // A new episode does not count as a step.
        let r2 = vec![rec(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), rec(1, (500.0, 0.0, 1.0), (500.0, 0.0, 1.0))];
        assert_eq!(score(&r2).path_length, 0.0);
        assert_eq!(percentile(&mut [3.0, 1.0, 2.0], 0.5), 2.0);
    }
}
