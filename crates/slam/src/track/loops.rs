//! Loop closing as the tracker applies it (step 8 of the module
//! documentation; ORB-SLAM2's `LoopClosing`, here [`crate::loop_closing`]
//! and [`crate::wall_loop`]): the loop query and the wall-loop try started
//! at a keyframe, on threads of their own ([`TrackerConfig::loop_thread`])
//! or inline, and applied at the next frame: the gates and confirmations
//! of what they found, the loop edge, and the optimised pose graph moving
//! the pose, the local map, the database and the wall map.

use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use slamdoom_core::pose::wrap_angle;
use slamdoom_core::rng::Rng;
use slamdoom_core::{Intrinsics, Pose};

use super::frame::Cur;
use super::{HELD_YAW_SIGMA_DEG, KeyFrameId, LoopEvent, Settled, TrackOutput, TrackState, Tracker};
use crate::loop_closing::{LoopConfig, compose, move_point, relative};
use crate::reloc::{KeyFrameDb, QueryPoint, Relocalised};
use crate::scan::ScanMap;
use crate::solve::{NoiseModel, YawPrior};
use crate::wall_loop::{Visit, WallLoopConfig, WallLoopFound, WallLoopTry};

#[cfg(doc)]
use super::TrackerConfig;

/// A loop query with everything it reads: it runs inline or on a thread
/// of its own ([`TrackerConfig::loop_thread`]).
struct LoopQuery {
    db: Arc<KeyFrameDb>,
    k: Intrinsics,
    noise: NoiseModel,
    chi2: f64,
    points: Vec<QueryPoint>,
    /// The tracker's loop generator, handed back with the result.
    rng: Rng,
    min_inliers: usize,
    prior: YawPrior,
    /// Which pose-graph nodes may close a loop (by node index).
    allowed: Vec<bool>,
    /// The pose the frame was tracked at.
    here: Pose,
    /// The frame's node.
    node: usize,
}

impl LoopQuery {
    /// Runs the query: what it found, the generator, milliseconds taken.
    fn run(mut self) -> LoopResult {
        let t = Instant::now();
        let allowed = &self.allowed;
        let found = self.db.query_where(
            &self.k,
            &self.noise,
            self.chi2,
            &self.points,
            &mut self.rng,
            self.min_inliers,
            Some(self.prior),
            |n| allowed.get(n).copied().unwrap_or(false),
        );
        (found, self.rng, t.elapsed().as_secs_f64() * 1e3)
    }

    /// Starts the query on a thread of its own (with `thread`, when one
    /// can be started) or runs it here.
    fn start(self, thread: bool) -> Job<LoopResult> {
        let (here, node) = (self.here, self.node);
        Job { handle: Background::start("slam-loop", thread, self, LoopQuery::run), here, node }
    }
}

/// What a loop query returns: what it found, the loop generator, and the
/// milliseconds it took.
pub(super) type LoopResult = (Option<Relocalised>, Rng, f64);

/// Work started at one frame and applied at the next: on a thread of its
/// own, or done at once when no thread could be started.
enum Background<R> {
    /// On its thread.
    Thread(JoinHandle<Option<R>>),
    /// It ran inline; `None` if it could not.
    Done(Option<R>),
}

impl<R: Send + 'static> Background<R> {
    /// Runs `run(work)` on a thread named `name` (`thread`), or here:
    /// without `thread`, or when no thread can be started (the work is
    /// handed to the thread through a slot, so that a failed start still
    /// has it).
    fn start<W: Send + 'static>(name: &str, thread: bool, work: W, run: fn(W) -> R) -> Self {
        if !thread {
            return Background::Done(Some(run(work)));
        }
        let slot = Arc::new(Mutex::new(Some(work)));
        let theirs = Arc::clone(&slot);
        let job = move || theirs.lock().ok().and_then(|mut w| w.take()).map(run);
        match std::thread::Builder::new().name(name.into()).spawn(job) {
            Ok(h) => Background::Thread(h),
            Err(_) => Background::Done(slot.lock().ok().and_then(|mut w| w.take()).map(run)),
        }
    }

    /// Waits for the result; `None` if the work panicked or never ran.
    fn join(self) -> Option<R> {
        match self {
            Background::Thread(h) => h.join().ok().flatten(),
            Background::Done(r) => r,
        }
    }
}

/// A loop query or wall-loop try started at one frame (tracked at
/// `here`, the pose-graph node `node`) and applied at the next.
pub(super) struct Job<R> {
    handle: Background<R>,
    here: Pose,
    node: usize,
}

/// What a wall-loop try returns: its best match and the milliseconds it
/// took.
pub(super) type WallLoopResult = (Option<WallLoopFound>, f64);

/// Runs a wall-loop try, timed.
fn run_wall_loop(t: WallLoopTry) -> WallLoopResult {
    let t0 = Instant::now();
    let found = t.run();
    (found, t0.elapsed().as_secs_f64() * 1e3)
}

impl Tracker {
    /// Applies the loop query and the wall-loop try started at the last
    /// frame (or, inline, at this one) and reports them in `out`.
    pub(super) fn apply_background(&mut self, out: &mut TrackOutput) {
        let settled = self.join_background();
        out.report(&settled);
    }

    /// Starts the loop query of a keyframe placed by tracking (not
    /// relocalised), every `LoopConfig::every_frames` frames.
    pub(super) fn start_loop_query(&mut self, cur: &[Cur], out: &TrackOutput) {
        self.since_loop_query = self.since_loop_query.saturating_add(1);
        if out.keyframe
            && self.state == TrackState::Ok
            && !out.relocalised
            && let Some(lc) = self.cfg.loops
            && self.since_loop_query >= lc.every_frames
        {
            self.since_loop_query = 0;
            if let Some(query) = self.loop_query(cur, &lc) {
                self.loop_job = Some(query.start(self.cfg.loop_thread));
            }
        }
    }

    /// Starts the wall-loop try of a keyframe placed by tracking (not
    /// relocalised), every `WallLoopConfig::every_frames` frames, when an
    /// earlier visit lies near it.
    pub(super) fn start_wall_loop_try(&mut self, out: &TrackOutput) {
        self.since_wall_loop = self.since_wall_loop.saturating_add(1);
        if out.keyframe
            && self.state == TrackState::Ok
            && !out.relocalised
            && let Some(wc) = self.cfg.wall_loops
            && self.since_wall_loop >= wc.every_frames
        {
            self.since_wall_loop = 0;
            let (here, node) = (self.pose, self.graph.nodes().len().saturating_sub(1));
            if let Some(t) = self.wall_loop_try(&wc) {
                let handle = Background::start("slam-wall-loop", self.cfg.loop_thread, t, run_wall_loop);
                self.wall_job = Some(Job { handle, here, node });
            }
        }
    }

    /// The wall-loop try of the current frame, the newest node
    /// ([`crate::wall_loop`]): the scans of the last stretch of path and
    /// those of the earlier visits to the place; `None` when there is no
    /// earlier visit.
    fn wall_loop_try(&mut self, wc: &WallLoopConfig) -> Option<WallLoopTry> {
        let c = self.graph.nodes().len().checked_sub(1)?;
        let sc = self.cfg.scan?;
        self.pending_wall_loop = crate::loop_closing::age(self.pending_wall_loop, wc.confirm_within);
        let nodes = self.graph.nodes();
        let path_c = nodes[c].path;
        let here = self.pose;
        // Earlier visits: the old nodes near the pose, nearest first, one
        // per stretch of path.
        let mut near: Vec<(usize, f64)> = (0..c)
            .filter(|&n| path_c - nodes[n].path >= wc.min_path)
            .map(|n| (n, (nodes[n].pose.x - here.x).hypot(nodes[n].pose.y - here.y)))
            .filter(|&(_, d)| d <= wc.candidate_radius)
            .collect();
        near.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        let mut visits: Vec<usize> = Vec::new();
        for (n, _) in near {
            if visits.len() < wc.max_visits
                && visits.iter().all(|&v| (nodes[v].path - nodes[n].path).abs() > 2.0 * wc.visit_path)
            {
                visits.push(n);
            }
        }
        if visits.is_empty() {
            return None;
        }
        let recent = self.recent_scan_points(wc.window_path, wc.window_scans);
        // Each visit's walls, in the frame of its node: the stretch of path
        // around it is consistent with the node, whatever the drift between
        // visits.
        let visits = visits
            .iter()
            .map(|&v| Visit {
                node: v,
                pose: nodes[v].pose,
                scans: self
                    .scans
                    .iter()
                    .filter(|(n, _, _)| {
                        (nodes[*n].path - nodes[v].path).abs() <= wc.visit_path
                            && path_c - nodes[*n].path >= wc.min_path
                    })
                    .map(|(n, rel, scan)| (relative(&nodes[v].pose, &compose(&nodes[*n].pose, rel)), scan.clone()))
                    .collect(),
            })
            .collect();
        // A held yaw: positions only, the match refined at that yaw.
        let cfg = if self.cfg.hint_yaw {
            WallLoopConfig { search_yaw_deg: 0.0, yaw_step_deg: HELD_YAW_SIGMA_DEG, ..*wc }
        } else {
            *wc
        };
        Some(WallLoopTry { cfg, scan: sc, recent, here, visits })
    }

    /// Closes a loop from what the wall-loop try of node `c` (tracked at
    /// `here`) found, once the next detection agrees: adds the loop edge
    /// from the visit's node and moves everything with the optimised
    /// graph. `try_ms` is what the try took; the outcome adds the time
    /// taken here.
    fn close_wall_loop(
        &mut self,
        found: Option<WallLoopFound>,
        here: Pose,
        c: usize,
        wc: &WallLoopConfig,
        try_ms: f64,
    ) -> LoopEvent {
        let t = Instant::now();
        let mut event = LoopEvent { closed: None, pending: None, refused: None, ms: 0.0 };
        if let Some(f) = found {
            let delta = [f.world.x - here.x, f.world.y - here.y, wrap_angle(f.world.yaw - here.yaw)];
            let correction = delta[0].hypot(delta[1]);
            if !crate::loop_closing::confirms(
                self.pending_wall_loop,
                &delta,
                wc.confirm_distance,
                wc.confirm_yaw_deg.to_radians(),
            ) {
                self.pending_wall_loop = Some((delta, 0));
                event.pending = Some(correction);
            } else {
                self.pending_wall_loop = None;
                if correction >= wc.min_correction {
                    let rel = Pose { z: here.z - f.node_pose.z, ..f.found.pose };
                    self.graph.add_loop(f.node, c, rel, wc.weight);
                    self.optimise_and_move(c);
                    event.closed = Some(correction);
                }
            }
        }
        event.ms = try_ms + t.elapsed().as_secs_f64() * 1e3;
        event
    }

    /// The loop query of the current frame (the newest node): the frame's
    /// points against the database keyframes far back along the path.
    /// `None` without a database or a node.
    fn loop_query(&mut self, cur: &[Cur], lc: &LoopConfig) -> Option<LoopQuery> {
        self.cfg.reloc?;
        let c = self.graph.nodes().len().checked_sub(1)?;
        let (nodes, path_c) = (self.graph.nodes(), self.graph.nodes()[c].path);
        let here = self.pose;
        let allowed = nodes
            .iter()
            .enumerate()
            .map(|(n, node)| {
                let p = &node.pose;
                n + lc.min_gap_nodes <= c
                    && path_c - node.path >= lc.min_path
                    && (p.x - here.x).hypot(p.y - here.y) <= lc.search_radius
                    && wrap_angle(p.yaw - here.yaw).abs() <= lc.search_turn_deg.to_radians()
            })
            .collect();
        Some(LoopQuery {
            db: Arc::clone(&self.db),
            k: self.k,
            noise: self.cfg.noise,
            chi2: self.cfg.ransac.chi2,
            points: self.query_points(cur),
            rng: std::mem::replace(&mut self.loop_rng, Rng::new(0)),
            min_inliers: lc.min_inliers,
            prior: YawPrior {
                yaw: here.yaw,
                sigma: if self.cfg.hint_yaw { HELD_YAW_SIGMA_DEG } else { lc.yaw_sigma_deg }.to_radians(),
            },
            allowed,
            here,
            node: c,
        })
    }

    /// Applies the loop query and the wall-loop try still on their threads
    /// (the ones the last [`Tracker::track`] call started), waiting for
    /// them; call it after a run's last frame. The next `track` call does
    /// the same on its own.
    pub fn settle_loop(&mut self) -> Settled {
        self.join_background()
    }

    /// Applies the wall-loop try, then the loop query, started at the last
    /// frame on their threads ([`TrackerConfig::loop_thread`]), waiting
    /// for them if they are still running: the order in which they would
    /// have been applied inline.
    pub(super) fn join_background(&mut self) -> Settled {
        let walls = self.wall_job.take().and_then(|job| {
            let wc = self.cfg.wall_loops?;
            // A try that panicked found nothing.
            let (found, ms) = job.handle.join().unwrap_or((None, 0.0));
            Some(self.close_wall_loop(found, job.here, job.node, &wc, ms))
        });
        let features = self.loop_job.take().and_then(|job| {
            let lc = self.cfg.loops?;
            // A query that panicked found nothing; its generator is seeded afresh.
            let (found, rng, ms) = job.handle.join().unwrap_or_else(|| (None, Rng::new(self.cfg.seed ^ 0x100F), 0.0));
            self.loop_rng = rng;
            Some(self.close_loop(found, job.here, job.node, &lc, ms))
        });
        Settled { features, walls }
    }

    /// Closes a loop from what the query of node `c` (tracked at `here`)
    /// found: when the pose found lies within a plausible drift of the
    /// tracked one and the previous detection agrees, adds the loop edge
    /// and moves everything with the optimised graph. `query_ms` is what
    /// the query took; the outcome adds the time taken here.
    fn close_loop(
        &mut self,
        found: Option<Relocalised>,
        here: Pose,
        c: usize,
        lc: &LoopConfig,
        query_ms: f64,
    ) -> LoopEvent {
        let t = Instant::now();
        self.pending_loop = crate::loop_closing::age(self.pending_loop, lc.confirm_within);
        self.loop_refused = None;
        let closed = found.and_then(|r| self.accept_loop(&r, here, c, lc));
        LoopEvent {
            closed,
            pending: self.pending_loop.filter(|p| p.1 == 0).map(|(d, _)| d[0].hypot(d[1])),
            refused: self.loop_refused.take(),
            ms: query_ms + t.elapsed().as_secs_f64() * 1e3,
        }
    }

    /// The gates and the confirmation of a loop found from node `c`
    /// (tracked at `here`); the position correction when it closed.
    fn accept_loop(&mut self, r: &Relocalised, here: Pose, c: usize, lc: &LoopConfig) -> Option<f64> {
        let delta = [r.pose.x - here.x, r.pose.y - here.y, wrap_angle(r.pose.yaw - here.yaw)];
        let correction = delta[0].hypot(delta[1]);
        if correction > lc.max_correction || delta[2].abs() > lc.max_yaw_deg.to_radians() {
            return None;
        }
        if lc.wall_check.is_some_and(|w| correction > w)
            && (!self.walls_confirm(&r.pose, &here, lc.confirm_distance)
                || lc.visit_ratio.is_some_and(|k| !self.visit_prefers(r, &here, k)))
        {
            self.loop_refused = Some(correction);
            return None;
        }
        // Confirmation: the previous detection saw the same drift.
        if !crate::loop_closing::confirms(
            self.pending_loop,
            &delta,
            lc.confirm_distance,
            lc.confirm_yaw_deg.to_radians(),
        ) {
            self.pending_loop = Some((delta, 0));
            return None;
        }
        self.pending_loop = None;
        self.graph.add_loop(r.node, c, relative(&r.keyframe_pose, &r.pose), lc.loop_weight);
        if correction >= lc.min_correction {
            self.optimise_and_move(c);
        }
        Some(correction)
    }

    /// Whether the latest scan, moved as `here` moves to `to`, lies on the
    /// wall map there: it aligns (accepted) within `within` map units of
    /// where the move puts it ([`LoopConfig::wall_check`]).
    fn walls_confirm(&self, to: &Pose, here: &Pose, within: f64) -> bool {
        let (Some(sc), Some((n, rel, scan))) = (self.cfg.scan, self.scans.last()) else { return true };
        let Some(node) = self.graph.nodes().get(*n) else { return true };
        let at = compose(to, &relative(here, &compose(&node.pose, rel)));
        let yaw_sigma = if self.cfg.hint_yaw { HELD_YAW_SIGMA_DEG } else { sc.tracked_prior.1 };
        self.walls.confirms(scan, &at, (sc.tracked_prior.0, yaw_sigma), within)
    }

    /// Whether the walls of the earlier visit the loop `r` found (the scans
    /// of the frames around its keyframe's node, in that node's frame) fit
    /// the recent scans at the loop's pose at least `ratio` times as well
    /// as at the tracked pose `here` ([`LoopConfig::visit_ratio`]). `true`
    /// when there is nothing to judge by.
    fn visit_prefers(&self, r: &Relocalised, here: &Pose, ratio: f64) -> bool {
        let (Some(sc), nodes) = (self.cfg.scan, self.graph.nodes()) else { return true };
        let Some(kf) = nodes.get(r.node) else { return true };
        let wc = self.cfg.wall_loops.unwrap_or_default();
        let mut visit = ScanMap::new(sc);
        for (n, rel, scan) in &self.scans {
            if let Some(node) = nodes.get(*n)
                && (node.path - kf.path).abs() <= wc.visit_path
            {
                visit.insert(scan, &relative(&kf.pose, &compose(&node.pose, rel)));
            }
        }
        let recent = self.recent_scan_points(wc.window_path, usize::MAX);
        let q = crate::wall_loop::query_points(recent, here, sc.cell);
        if q.is_empty() {
            return true;
        }
        let corrected = visit.on_walls(&q, &relative(&r.keyframe_pose, &r.pose));
        let tracked = visit.on_walls(&q, &relative(&kf.pose, here));
        corrected as f64 >= ratio * tracked as f64 && corrected > 0
    }

    /// The wall points (world) of the latest scans, at most `max_scans`,
    /// whose nodes lie within `window_path` map units of path of the
    /// newest node: the query of a wall loop and of a loop's visit check.
    fn recent_scan_points(&self, window_path: f64, max_scans: usize) -> Vec<[f64; 2]> {
        let nodes = self.graph.nodes();
        let Some(last) = nodes.last() else { return Vec::new() };
        self.scans
            .iter()
            .rev()
            .take(max_scans)
            .take_while(|(n, _, _)| nodes.get(*n).is_some_and(|node| last.path - node.path <= window_path))
            .flat_map(|(n, rel, scan)| {
                let at = compose(&nodes[*n].pose, rel);
                scan.iter().map(move |&b| crate::scan::to_world(&at, b))
            })
            .collect()
    }

    /// Optimises the pose graph and moves everything with its nodes; the
    /// frame is node `current`.
    fn optimise_and_move(&mut self, current: usize) {
        let before = self.graph.optimise(!self.cfg.hint_yaw);
        let after: Vec<Pose> = self.graph.nodes().iter().map(|n| n.pose).collect();
        self.move_nodes(&before, &after, current);
    }

    /// Moves what hangs off the graph's nodes from `before` to `after`:
    /// the pose (the frame is node `current`), the keyframes, the local
    /// map's points, the database and the wall map.
    fn move_nodes(&mut self, before: &[Pose], after: &[Pose], current: usize) {
        let moved = |n: usize, p: &Pose| compose(&after[n], &relative(&before[n], p));
        let dyaw = wrap_angle(after[current].yaw - before[current].yaw);
        let (x0, y0) = (self.pose.x, self.pose.y);
        self.pose = moved(current, &self.pose);
        // The reach's anchor is a recent pose: it moves with this one.
        if let Some((at, _)) = self.reach.as_mut() {
            *at = [at[0] + self.pose.x - x0, at[1] + self.pose.y - y0];
        }
        self.turn_motion(dyaw);
        let node = |id: KeyFrameId| id.0.checked_sub(self.node_base).map(|n| n as usize).filter(|&n| n < after.len());
        for kf in &mut self.keyframes {
            if let Some(n) = node(kf.id) {
                kf.pose = moved(n, &kf.pose);
            }
        }
        for p in &mut self.points {
            if let Some(n) = node(p.keyframe) {
                p.pos = move_point(&before[n], &after[n], p.pos);
            }
        }
        Arc::make_mut(&mut self.db).move_nodes(before, after);
        self.walls.clear();
        for (n, rel, scan) in &self.scans {
            self.walls.insert(scan, &compose(&after[*n], rel));
        }
    }
}
