//! Matching the frame to the local map and solving its pose (steps 3-4 of
//! the module documentation; ORB-SLAM2's `SearchByProjection` and
//! `PoseOptimization`): the keypoint grid, the projection search, RANSAC
//! from the prediction, Doom's physics' checks of the solved step
//! ([`AliasCheck`]), and the tight search and refinement
//! around the pose kept.

use slamdoom_core::Pose;

use super::frame::{Cur, Frame};
use super::motion::Prediction;
use super::{TrackOutput, Tracker};
use crate::free_path::{PathCheck, free_path};
use crate::orb::hamming;
use crate::solve::{Correspondence, RansacConfig, YawPrior, chi2, ransac, refine, world_to_body};

#[cfg(doc)]
use super::{AliasCheck, TrackerConfig};

/// Side of the grid cells used to find keypoints near a projection.
const GRID: usize = 8;

impl Tracker {
    /// Sorts the frame's keypoints into the grid cells that the projection
    /// search looks them up in.
    pub(super) fn build_grid(&mut self, cur: &[Cur]) {
        let (gw, gh) = (self.k.width.div_ceil(GRID), self.k.height.div_ceil(GRID));
        self.grid.resize_with(gw * gh, Vec::new);
        self.grid.iter_mut().for_each(Vec::clear);
        for (i, c) in cur.iter().enumerate() {
            let gx = (c.pixel[0].max(0.0) as usize / GRID).min(gw - 1);
            let gy = (c.pixel[1].max(0.0) as usize / GRID).min(gh - 1);
            self.grid[gy * gw + gx].push(i as u32);
        }
    }

    /// Projection search: (current keypoint, map point) pairs, at most one
    /// map point per keypoint. `count` updates the points' visibility and
    /// takes the tight depth gate of a refinement.
    fn search(&mut self, cur: &[Cur], pose: &Pose, radius: f64, count: bool) -> Vec<(usize, usize)> {
        self.search_with(cur, pose, radius, count, count)
    }

    /// [`Tracker::search`] with the depth gate (`tight`: the refinement's)
    /// and the visibility counting (`count`) chosen apart.
    fn search_with(&mut self, cur: &[Cur], pose: &Pose, radius: f64, tight: bool, count: bool) -> Vec<(usize, usize)> {
        let (w, h) = (self.k.width as f64, self.k.height as f64);
        let (gw, gh) = (self.k.width.div_ceil(GRID), self.k.height.div_ceil(GRID));
        let ln_s = (self.cfg.orb.scale_factor as f64).ln();
        let max_level = self.cfg.orb.n_levels as i32 - 1;
        // best[keypoint] = (distance, point)
        let mut best: Vec<(u32, usize)> = vec![(u32::MAX, usize::MAX); cur.len()];
        for (pi, mp) in self.points.iter_mut().enumerate() {
            let b = world_to_body(pose, mp.pos);
            if b[0] < 8.0 {
                continue;
            }
            let Some((u, v)) = self.k.project(b[0], b[1], b[2] - crate::solve::EYE_HEIGHT) else { continue };
            if u < 0.0 || v < 0.0 || u >= w || v >= h {
                continue;
            }
            if count {
                mp.visible += 1;
            }
            let lvl = (mp.level as i32 + ((mp.dist / b[0]).ln() / ln_s).round() as i32).clamp(0, max_level);
            let r = radius * (self.cfg.orb.scale_factor as f64).powi(lvl);
            let gate = if tight { 25.0 + 0.05 * b[0] } else { 40.0 + 0.25 * b[0] };
            let (x0, x1) = (((u - r).max(0.0) as usize / GRID), (((u + r).min(w - 1.0)) as usize / GRID).min(gw - 1));
            let (y0, y1) = (((v - r).max(0.0) as usize / GRID), (((v + r).min(h - 1.0)) as usize / GRID).min(gh - 1));
            let (mut d1, mut d2, mut i1) = (u32::MAX, u32::MAX, usize::MAX);
            for gy in y0..=y1 {
                for gx in x0..=x1 {
                    for &ci in &self.grid[gy * gw + gx] {
                        let c = &cur[ci as usize];
                        if (c.level as i32 - lvl).abs() > 1 {
                            continue;
                        }
                        let (du, dv) = (c.pixel[0] - u, c.pixel[1] - v);
                        if du * du + dv * dv > r * r || (c.body[0] - b[0]).abs() > gate {
                            continue;
                        }
                        let d = hamming(&c.desc, &mp.desc).min(hamming(&c.desc, &mp.desc_last));
                        if d < d1 {
                            (d2, d1, i1) = (d1, d, ci as usize);
                        } else if d < d2 {
                            d2 = d;
                        }
                    }
                }
            }
            if i1 == usize::MAX
                || d1 > self.cfg.max_hamming
                || (d2 != u32::MAX && d1 as f32 > self.cfg.ratio * d2 as f32)
            {
                continue;
            }
            if d1 < best[i1].0 {
                best[i1] = (d1, pi);
            }
        }
        best.iter().enumerate().filter(|(_, b)| b.1 != usize::MAX).map(|(ci, b)| (ci, b.1)).collect()
    }

    /// The (current keypoint, map point) pairs `m` as the solvers take them.
    fn correspondences(&self, cur: &[Cur], m: &[(usize, usize)]) -> Vec<Correspondence> {
        let s = self.cfg.orb.scale_factor as f64;
        m.iter()
            .map(|&(ci, pi)| {
                let c = &cur[ci];
                Correspondence {
                    body: c.body,
                    world: self.points[pi].pos,
                    pixel: c.pixel,
                    sigma_px: s.powi(c.level as i32),
                }
            })
            .collect()
    }

    /// Searches the local map around the projections at `pred` (the normal
    /// window, then the wide one) and solves the pose by RANSAC: the pose
    /// and its inliers, or `None` under `min_inliers`. `held`: every
    /// hypothesis takes the prior's yaw.
    pub(super) fn solve_from(
        &mut self,
        cur: &[Cur],
        pred: &Pose,
        prior: Option<YawPrior>,
        held: bool,
    ) -> Option<(Pose, usize)> {
        // A held yaw: every hypothesis takes it (1-point samples).
        let rc = if held {
            RansacConfig {
                iterations: 0,
                prior_iterations: self.cfg.ransac.iterations + self.cfg.ransac.prior_iterations,
                ..self.cfg.ransac
            }
        } else {
            self.cfg.ransac
        };
        for radius in [self.cfg.radius, self.cfg.wide_radius] {
            let m = self.search(cur, pred, radius, false);
            let cs = self.correspondences(cur, &m);
            if let Some(s) = ransac(&self.k, &self.cfg.noise, &cs, Some(*pred), prior, &rc, &mut self.rng)
                && s.n_inliers >= self.cfg.min_inliers
            {
                return Some((s.pose, s.n_inliers));
            }
        }
        None
    }

    /// How well `pose` explains the frame: the matches in the tight window
    /// around its projections, the inliers after one refinement from it
    /// and the refined pose. The map's visibility counts are left alone.
    fn fit_at(&mut self, cur: &[Cur], pose: &Pose, prior: Option<YawPrior>) -> (usize, Pose) {
        let m = self.search_with(cur, pose, self.cfg.local_radius, true, false);
        let cs = self.correspondences(cur, &m);
        let th = self.cfg.ransac.chi2;
        let inl: Vec<bool> = cs.iter().map(|c| chi2(&self.k, &self.cfg.noise, pose, c) < th).collect();
        let refined = refine(&self.k, &self.cfg.noise, &cs, &inl, *pose, prior, 5);
        let n = cs.iter().filter(|c| chi2(&self.k, &self.cfg.noise, &refined, c) < th).count();
        (n, refined)
    }

    /// Repeated textures: a corridor's bricks repeat every 32 or 64
    /// units, and a player walking 33 units a step matches them as if it
    /// stood still. Once the velocity has collapsed so, constant velocity
    /// keeps predicting it. When the solved step and Doom's physics for
    /// the held keys disagree ([`TrackerConfig::alias_check`]), the
    /// physics' prediction is solved too and wins unless it explains
    /// clearly fewer matches (a player blocked by a wall does not match at
    /// the physics' pose). `solved`: the pose and inliers of the features'
    /// solve; returns the one kept.
    pub(super) fn check_alias(
        &mut self,
        frame: &Frame<'_>,
        cur: &[Cur],
        scan: &[[f64; 2]],
        m: &Prediction,
        mut solved: Option<(Pose, usize)>,
        out: &mut TrackOutput,
    ) -> Option<(Pose, usize)> {
        let (prev, pred, prior) = (m.prev, m.pred, m.prior);
        if let (Some(ac), Some((d, _)), Some((sp, _))) = (self.cfg.alias_check, m.sim, solved) {
            let (ex, ey) = (sp.x - prev.x - d[0], sp.y - prev.y - d[1]);
            let step = d[0].hypot(d[1]);
            let gap = ac.min_gap.max(ac.gap_fraction * step);
            // With `free_path`: only a step short of the physics' along
            // its direction, across a path nothing blocks.
            // (A closure: the frame is read only when the step qualifies.)
            let physical = || {
                ac.free_path.is_none_or(|margin| {
                    let along = ((sp.x - prev.x) * d[0] + (sp.y - prev.y) * d[1]) / step.max(1e-9);
                    let (c, s) = (sp.yaw.cos(), sp.yaw.sin());
                    let body = [c * d[0] + s * d[1], -s * d[0] + c * d[1]];
                    along <= step - gap
                        && free_path(
                            frame.depth,
                            frame.labels,
                            &self.k,
                            &self.depth,
                            body,
                            step - along.max(0.0),
                            margin,
                        ) == PathCheck::Free
                })
            };
            if step >= ac.min_step && ex.hypot(ey) >= gap && physical() {
                let alt = Pose { x: prev.x + d[0], y: prev.y + d[1], ..pred };
                out.alias = Some(false);
                // Both poses held where they are: matches in the tight
                // window only, so that neither slides to the other.
                let alt = Pose { yaw: sp.yaw, z: sp.z, ..alt };
                let (an, ap) = self.fit_at(cur, &alt, prior);
                let (n, _) = self.fit_at(cur, &sp, prior);
                // The walls veto a physics' pose they fit worse (a
                // player stopped by a wall, thrown back by a blast).
                let walls_agree = !ac.wall_veto || self.walls.on_walls(scan, &ap) >= self.walls.on_walls(scan, &sp);
                if an >= self.cfg.min_inliers && an as f64 >= ac.keep_ratio * n as f64 && walls_agree {
                    solved = Some((ap, an));
                    out.alias = Some(true);
                }
            }
        }
        solved
    }

    /// Tight search around the solved pose, refine on its inliers: the
    /// frame's pose when at least `min_inliers` hold it (`None` else), and
    /// which keypoints matched a map point as inliers (whose counts and
    /// last descriptors are updated).
    pub(super) fn refine_solved(
        &mut self,
        cur: &[Cur],
        solved: Option<Pose>,
        prior: Option<YawPrior>,
        out: &mut TrackOutput,
    ) -> (Option<Pose>, Vec<bool>) {
        let mut matched = vec![false; cur.len()];
        let tracked = match solved {
            Some(p) => {
                // Tight search around the solved pose, refine on its inliers.
                let m = self.search(cur, &p, self.cfg.local_radius, true);
                let cs = self.correspondences(cur, &m);
                let th = self.cfg.ransac.chi2;
                let mut pose = p;
                let mut inl: Vec<bool> = cs.iter().map(|c| chi2(&self.k, &self.cfg.noise, &pose, c) < th).collect();
                for _ in 0..2 {
                    pose = refine(&self.k, &self.cfg.noise, &cs, &inl, pose, prior, 5);
                    inl = cs.iter().map(|c| chi2(&self.k, &self.cfg.noise, &pose, c) < th).collect();
                }
                let n = inl.iter().filter(|&&b| b).count();
                out.matches = m.len();
                out.inliers = n;
                if n >= self.cfg.min_inliers {
                    for (&(ci, pi), &ok) in m.iter().zip(&inl) {
                        if ok {
                            matched[ci] = true;
                            let mp = &mut self.points[pi];
                            mp.found += 1;
                            mp.desc_last = cur[ci].desc;
                        }
                    }
                    Some(pose)
                } else {
                    None
                }
            }
            None => None,
        };
        (tracked, matched)
    }
}
