//! Scores of a reconstructed map against ground truth, for evaluation
//! only (the source never sees what these read).
//!
//! The map's frame is the tracker's: the agent starts at the origin facing
//! +x. [`anchor`] moves a pose of that frame into the world by the first
//! ground-truth pose ("aligned by the first pose"), and nothing else is
//! fitted: drift stays in every score.

use slamdoom_core::Pose;
use slamdoom_semmap::{MapObject, Segment};

/// Map units within which a reconstructed object matches a true one of its
/// class.
pub const OBJECT_RADIUS: f64 = 32.0;

/// A pose of the map's frame in the world, the map's origin being the
/// world pose `start`.
pub fn anchor(start: &Pose, p: &Pose) -> Pose {
    let (c, s) = (start.yaw.cos(), start.yaw.sin());
    Pose {
        x: start.x + c * p.x - s * p.y,
        y: start.y + s * p.x + c * p.y,
        z: start.z + p.z,
        yaw: slamdoom_core::pose::wrap_angle(start.yaw + p.yaw),
    }
}

/// A world point in the map's frame (the inverse of [`anchor`]).
pub fn to_map_frame(start: &Pose, x: f64, y: f64) -> [f64; 2] {
    let (c, s) = (start.yaw.cos(), start.yaw.sin());
    let (dx, dy) = (x - start.x, y - start.y);
    [c * dx + s * dy, -s * dx + c * dy]
}

/// World segments in the map's frame.
pub fn segments_to_map_frame(start: &Pose, walls: &[Segment]) -> Vec<Segment> {
    walls
        .iter()
        .map(|w| Segment::new(to_map_frame(start, w.a[0], w.a[1]), to_map_frame(start, w.b[0], w.b[1])))
        .collect()
}

/// A true object as the scores see it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrueObject {
    /// Its class and world position.
    pub object: MapObject,
    /// Too small or occluded for the detector's evaluation to ask for
    /// (`slamdoom_detect::LabelRule`): not counted by recall, but a
    /// reconstructed object on it is right.
    pub difficult: bool,
}

/// One frame's object matches.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ObjectMatches {
    /// Reconstructed objects.
    pub reconstructed: usize,
    /// Of those, matched to a true object of their class.
    pub correct: usize,
    /// True objects that are not difficult.
    pub required: usize,
    /// Of those, matched.
    pub found: usize,
    /// Distance of every match, map units.
    pub errors: Vec<f64>,
}

impl ObjectMatches {
    /// Adds another frame's counts.
    pub fn add(&mut self, o: &ObjectMatches) {
        self.reconstructed += o.reconstructed;
        self.correct += o.correct;
        self.required += o.required;
        self.found += o.found;
        self.errors.extend_from_slice(&o.errors);
    }

    /// Correct / reconstructed (1 when nothing was reconstructed).
    pub fn precision(&self) -> f64 {
        if self.reconstructed == 0 { 1.0 } else { self.correct as f64 / self.reconstructed as f64 }
    }

    /// Found / required (1 when nothing was required).
    pub fn recall(&self) -> f64 {
        if self.required == 0 { 1.0 } else { self.found as f64 / self.required as f64 }
    }

    /// Mean distance of the matches (`None` without any).
    pub fn mean_error(&self) -> Option<f64> {
        (!self.errors.is_empty()).then(|| self.errors.iter().sum::<f64>() / self.errors.len() as f64)
    }
}

/// Matches one frame's reconstructed objects (world frame) to the true
/// visible ones: pairs of one class within `radius`, closest first, each
/// object in at most one pair.
pub fn match_objects(reconstructed: &[MapObject], truth: &[TrueObject], radius: f64) -> ObjectMatches {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, r) in reconstructed.iter().enumerate() {
        for (j, t) in truth.iter().enumerate() {
            let d = (r.x - t.object.x).hypot(r.y - t.object.y);
            if r.class == t.object.class && d <= radius {
                pairs.push((d, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut used_r, mut used_t) = (vec![false; reconstructed.len()], vec![false; truth.len()]);
    let mut m = ObjectMatches {
        reconstructed: reconstructed.len(),
        required: truth.iter().filter(|t| !t.difficult).count(),
        ..ObjectMatches::default()
    };
    for (d, i, j) in pairs {
        if used_r[i] || used_t[j] {
            continue;
        }
        used_r[i] = true;
        used_t[j] = true;
        m.correct += 1;
        m.found += usize::from(!truth[j].difficult);
        m.errors.push(d);
    }
    m
}

/// Planar RMSE between estimated (already anchored) and true positions.
pub fn ate_rmse(pairs: &[(Pose, Pose)]) -> f64 {
    if pairs.is_empty() {
        return 0.0;
    }
    let sq: f64 = pairs.iter().map(|(e, t)| (e.x - t.x).powi(2) + (e.y - t.y).powi(2)).sum();
    (sq / pairs.len() as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use slamdoom_core::ObjectClass;

    #[test]
    fn anchoring_rotates_then_moves_and_inverts() {
        let start = Pose { x: 10.0, y: -5.0, z: 2.0, yaw: std::f64::consts::FRAC_PI_2 };
        // One unit forward in the map frame is one unit north in the world.
        let p = anchor(&start, &Pose { x: 1.0, y: 0.0, z: 0.0, yaw: 0.1 });
        assert!((p.x - 10.0).abs() < 1e-12 && (p.y + 4.0).abs() < 1e-12);
        assert!((p.yaw - (std::f64::consts::FRAC_PI_2 + 0.1)).abs() < 1e-12 && p.z == 2.0);
        let back = to_map_frame(&start, p.x, p.y);
        assert!((back[0] - 1.0).abs() < 1e-12 && back[1].abs() < 1e-12);
    }

    #[test]
    fn objects_match_one_to_one_by_class_and_distance() {
        let o = |class, x, y| MapObject { class, x, y };
        let t = |class, x, y, difficult| TrueObject { object: o(class, x, y), difficult };
        let truth = [
            t(ObjectClass::Monster, 0.0, 0.0, false),
            t(ObjectClass::HealthPack, 100.0, 0.0, false),
            t(ObjectClass::HealthPack, 300.0, 0.0, true),
        ];
        let rec = [
            o(ObjectClass::Monster, 3.0, 4.0),      // matches the monster at 5
            o(ObjectClass::Monster, 1.0, 0.0),      // closer, takes it: 1
            o(ObjectClass::HealthPack, 0.0, 0.0),   // wrong class there
            o(ObjectClass::HealthPack, 310.0, 0.0), // the difficult one: right
        ];
        let m = match_objects(&rec, &truth, OBJECT_RADIUS);
        assert_eq!((m.reconstructed, m.correct, m.required, m.found), (4, 2, 2, 1));
        assert_eq!(m.errors, vec![1.0, 10.0]);
        assert_eq!((m.precision(), m.recall()), (0.5, 0.5));
        assert_eq!(m.mean_error(), Some(5.5));
        let none = match_objects(&[], &[], OBJECT_RADIUS);
        assert_eq!((none.precision(), none.recall(), none.mean_error()), (1.0, 1.0, None));
        let p = |x, y| Pose { x, y, z: 0.0, yaw: 0.0 };
        assert!((ate_rmse(&[(p(3.0, 4.0), p(0.0, 0.0)), (p(0.0, 0.0), p(0.0, 0.0))]) - 12.5f64.sqrt()).abs() < 1e-12);
    }
}
