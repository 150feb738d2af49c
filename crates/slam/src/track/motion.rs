//! The motion model (ORB-SLAM2's constant-velocity model, with Doom's
//! physics): the prediction of a frame's pose (step 2 of the module
//! documentation), the blend of a placed position with the physics', and
//! the update of the velocity and momentum once the frame is placed, or its
//! dead reckoning when it is lost (step 6).

use slamdoom_core::Pose;
use slamdoom_core::pose::wrap_angle;

use super::frame::Cur;
use super::{HELD_YAW_SIGMA_DEG, TrackOutput, TrackState, Tracker};
use crate::collide::simulate_colliding;
use crate::hint::MotionHint;
use crate::solve::YawPrior;

#[cfg(doc)]
use super::{Collide, TrackerConfig};

/// Doom's physics for one step: the simulated displacement (world x, y) and
/// the momentum after the step.
pub(super) type Physics = ([f64; 2], [f64; 2]);

/// The prediction of one frame and what the later steps read of the
/// motion.
pub(super) struct Prediction {
    /// The frame's yaw is the turn model's ([`TrackerConfig::hint_yaw`],
    /// with a hint).
    pub(super) held_yaw: bool,
    /// There was a hint.
    pub(super) hinted: bool,
    /// The last frame's pose.
    pub(super) prev: Pose,
    /// The predicted pose.
    pub(super) pred: Pose,
    /// The step's yaw change: the hint's, or the last one's without.
    pub(super) dyaw: f64,
    /// The hint's speed (1 without a hint).
    pub(super) speed: f64,
    /// The hint's tics (0 without a hint).
    pub(super) tics: u32,
    /// Doom's physics, kept up to date whenever there is a hint (with
    /// tics): the prediction with `doom_physics`, a second hypothesis with
    /// `alias_check`.
    pub(super) sim: Option<Physics>,
    /// Dead reckoning of a lost frame: the colliding step where it ran,
    /// else `sim`.
    pub(super) lost_sim: Option<Physics>,
    /// The solvers' yaw prior (with a hint).
    pub(super) prior: Option<YawPrior>,
}

impl Prediction {
    /// The momentum after the step given the measured end pose, taking
    /// `share` of the correction.
    pub(super) fn momentum_from(&self, pose: &Pose, share: f64) -> Option<[f64; 2]> {
        let (prev, tics) = (self.prev, self.tics);
        self.sim.map(|(d, v)| {
            let g = share * crate::hint::momentum_gain(tics);
            [v[0] + g * (pose.x - prev.x - d[0]), v[1] + g * (pose.y - prev.y - d[1])]
        })
    }
}

/// Where the frame is placed, as the steps after the feature solve go on.
pub(super) struct Placement {
    /// The pose so far; `None`: not placed (lost).
    pub(super) pose: Option<Pose>,
    /// The measured position, which the momentum follows: the features'
    /// (or the scan's) before the blend with the physics.
    pub(super) measured: Option<Pose>,
    /// The features placed the frame (before the scan matching).
    pub(super) by_features: bool,
    /// The correction a rebuilt map took (world x, y).
    pub(super) shift: [f64; 2],
}

impl Placement {
    /// A rebuilt map's correction moved the frame the last pose was in,
    /// not the player: the motion is measured without it.
    pub(super) fn unshift(&self, p: Pose) -> Pose {
        Pose { x: p.x - self.shift[0], y: p.y - self.shift[1], ..p }
    }
}

/// `p` moved the share `w` of the way to the position `at`.
fn blend(p: Pose, at: [f64; 2], w: f64) -> Pose {
    Pose { x: p.x + w * (at[0] - p.x), y: p.y + w * (at[1] - p.y), ..p }
}

impl Tracker {
    /// Predicts the frame's pose from the last one: the position by Doom's
    /// physics for the held keys ([`TrackerConfig::doom_physics`]) or the
    /// velocity, the yaw by the hint's turn
    /// (the velocity's without); grows the scan's reach.
    pub(super) fn predict(
        &mut self,
        hint: Option<MotionHint>,
        held_yaw: bool,
        prev_blockers: &[[f64; 2]],
        out: &mut TrackOutput,
    ) -> Prediction {
        let prev = self.pose;
        let dyaw = hint.map_or(self.velocity[3], |h| h.dyaw);
        let speed = hint.map_or(1.0, |h| h.speed);
        // Doom's physics: (simulated displacement, momentum after the
        // step), kept up to date whenever there is a hint; the prediction
        // with `doom_physics`, a second hypothesis with `alias_check`.
        let sim = hint.filter(|h| h.tics > 0).map(|h| crate::hint::simulate(self.momentum, prev.yaw, &h));
        self.grow_reach(sim);
        // Dead reckoning of a lost frame: the same against the last
        // frame's walls and solid things (`prev_blockers`).
        let collided = self.collide_step(hint, &prev, prev_blockers, out);
        let lost_sim = collided.or(sim);
        out.physics_step = sim.map(|(d, _)| d);
        let physics = sim.filter(|_| self.cfg.doom_physics);
        let (dx, dy) = match physics {
            Some((d, _)) => (d[0], d[1]),
            None => (speed * self.velocity[0], speed * self.velocity[1]),
        };
        let pred =
            Pose { x: prev.x + dx, y: prev.y + dy, z: prev.z + self.velocity[2], yaw: wrap_angle(prev.yaw + dyaw) };
        let tics = hint.map_or(0, |h| h.tics);
        let yaw_sigma = if held_yaw { HELD_YAW_SIGMA_DEG } else { self.cfg.yaw_prior_sigma_deg };
        let prior = hint.map(|_| YawPrior { yaw: pred.yaw, sigma: yaw_sigma.to_radians() });
        Prediction { held_yaw, hinted: hint.is_some(), prev, pred, dyaw, speed, tics, sim, lost_sim, prior }
    }

    /// The physics' reach since the last feature-tracked pose
    /// ([`TrackerConfig::scan_reach`]) grows by this step: the free step
    /// (walls only shorten it), or without a hint the velocity's.
    fn grow_reach(&mut self, sim: Option<Physics>) {
        if let (Some(r), Some((_, reach))) = (self.cfg.scan_reach, self.reach.as_mut()) {
            let step = sim.map_or(self.velocity[0].hypot(self.velocity[1]), |(d, _)| d[0].hypot(d[1]));
            *reach += step + r.per_step;
        }
    }

    /// Doom's physics for the step against the last frame's walls and solid
    /// things ([`TrackerConfig::collide`], with a hint with tics and
    /// blocking points).
    fn collide_step(
        &self,
        hint: Option<MotionHint>,
        prev: &Pose,
        prev_blockers: &[[f64; 2]],
        out: &mut TrackOutput,
    ) -> Option<Physics> {
        match (self.cfg.collide, hint) {
            (Some(c), Some(h)) if h.tics > 0 && !prev_blockers.is_empty() => {
                let (cs, sn) = (prev.yaw.cos(), prev.yaw.sin());
                let world: Vec<[f64; 2]> =
                    prev_blockers.iter().map(|b| [cs * b[0] - sn * b[1], sn * b[0] + cs * b[1]]).collect();
                let r = simulate_colliding(self.momentum, prev.yaw, &h, &world, c.shrink);
                out.collided = r.blocked;
                out.blockers = world.len();
                Some((r.displacement, r.momentum))
            }
            _ => None,
        }
    }

    /// Blends the features' position (`tracked`) with the physics'
    /// prediction ([`TrackerConfig::physics_blend`]) when the two lie
    /// within the gate; the placement the scan matching goes on from.
    pub(super) fn blend_with_physics(&self, tracked: Option<Pose>, m: &Prediction, out: &mut TrackOutput) -> Placement {
        let prev = m.prev;
        // The features' position, which the momentum follows, before the
        // blend with the physics.
        let measured = tracked;
        // The position the physics predicts for this frame.
        let blend_with = m.sim.and_then(|(d, _)| self.cfg.physics_blend.map(|pb| (pb, [prev.x + d[0], prev.y + d[1]])));
        let pose = match (tracked, blend_with) {
            (Some(p), Some((pb, at))) if (p.x - at[0]).hypot(p.y - at[1]) <= pb.gate => {
                out.physics_blended = true;
                Some(blend(p, at, pb.weight))
            }
            _ => tracked,
        };
        Placement { pose, measured, by_features: pose.is_some(), shift: [0.0; 2] }
    }

    /// The scan (or relocalisation) alone placed the frame at `pose`: its
    /// keypoints become map points at that pose, so features can take over
    /// again. A relocalised pose corrects the drift of the dead-reckoned
    /// ones before it: no velocity from that.
    pub(super) fn adopt_scan_pose(
        &mut self,
        cur: &[Cur],
        pose: Pose,
        m: &Prediction,
        p: &Placement,
        out: &mut TrackOutput,
    ) {
        let prev = m.prev;
        if !out.relocalised {
            let (pose, measured) = (p.unshift(pose), p.measured.map(|q| p.unshift(q)));
            self.velocity = [pose.x - prev.x, pose.y - prev.y, pose.z - prev.z, wrap_angle(pose.yaw - prev.yaw)];
            if let Some(mo) = m.momentum_from(&measured.unwrap_or(pose), self.cfg.scan_momentum_share) {
                self.momentum = mo;
            }
        } else if let Some((_, v)) = m.sim {
            self.momentum = v;
        }
        self.pose = pose;
        self.state = TrackState::Ok;
        self.insert_keyframe(cur, &[], 0, true);
        out.keyframe = true;
    }

    /// The features placed the frame at `pose`: the velocity and momentum
    /// follow the measured step, and the frame becomes a keyframe when it
    /// tracked too few inliers (`matched`: the keypoints that were).
    pub(super) fn adopt_feature_pose(
        &mut self,
        cur: &[Cur],
        matched: &[bool],
        pose: Pose,
        m: &Prediction,
        p: &Placement,
        out: &mut TrackOutput,
    ) {
        let prev = m.prev;
        let (step_end, measured) = (p.unshift(pose), p.measured.map(|q| p.unshift(q)));
        self.velocity =
            [step_end.x - prev.x, step_end.y - prev.y, step_end.z - prev.z, wrap_angle(step_end.yaw - prev.yaw)];
        if let Some(mo) = m.momentum_from(&measured.unwrap_or(step_end), 1.0) {
            self.momentum = mo;
        }
        self.pose = pose;
        self.state = TrackState::Ok;
        self.keyframe_if_needed(cur, matched, out);
    }

    /// Nothing placed the frame: keep the prediction (or Doom's physics for
    /// the held keys, [`TrackerConfig::lost_physics`]) and try again next
    /// frame; after [`TrackerConfig::reinit_after`] lost frames the local
    /// map is rebuilt here.
    pub(super) fn dead_reckon(&mut self, cur: &[Cur], m: &Prediction, out: &mut TrackOutput) {
        let (prev, pred, dyaw, speed) = (m.prev, m.pred, m.dyaw, m.speed);
        // Keep the prediction; try again next frame.
        // Without a hint, decay the velocity by a step of Doom's
        // friction so that dead reckoning stops rather than flies off.
        let decay = if m.hinted { speed } else { crate::hint::FRICTION.powi(4) };
        self.pose = pred;
        self.velocity = [decay * self.velocity[0], decay * self.velocity[1], 0.0, decay * dyaw];
        if let Some((d, v)) = m.lost_sim {
            self.momentum = v;
            if self.cfg.lost_physics {
                // Dead reckoning by the held keys: no move key,
                // and friction stops the player.
                self.pose = Pose { x: prev.x + d[0], y: prev.y + d[1], ..pred };
                self.velocity = [d[0], d[1], 0.0, dyaw];
            }
        }
        let frames = match self.state {
            TrackState::Lost { frames } => frames + 1,
            _ => 1,
        };
        self.state = TrackState::Lost { frames };
        if frames >= self.cfg.reinit_after {
            self.rebuild_local_map(cur, frames, out);
        }
    }

    /// Turns the world-frame motion estimates (velocity, momentum) by
    /// `dyaw`, as the frame they were measured in was turned.
    pub(super) fn turn_motion(&mut self, dyaw: f64) {
        let (c, s) = (dyaw.cos(), dyaw.sin());
        let turn = |v: [f64; 2]| [v[0] * c - v[1] * s, v[0] * s + v[1] * c];
        [self.velocity[0], self.velocity[1]] = turn([self.velocity[0], self.velocity[1]]);
        self.momentum = turn(self.momentum);
    }
}
