//! The SLAM crate (`slamdoom_slam`) against the real engine (ViZDoom in a
//! worker process): motion models, tracking, scans, loops, the evaluation.

use slamdoom_core::Pose;
use slamdoom_core::pose::wrap_angle;
use slamdoom_doom::{Buffers, Env, EnvConfig};
use slamdoom_slam::{Frame, TrackOutput, TrackState, Tracker, TrackerConfig, TurnModel};

fn env() -> Env {
    let cfg = EnvConfig {
        buffers: Buffers { depth: true, labels: true, ..Buffers::default() },
        god_mode: true,
        ..EnvConfig::default()
    };
    Env::new(cfg).expect("engine starts")
}

/// The engine as `slamdoom slam eval --steps 2000` starts it: the
/// episode's timeout makes its seed's path.
fn evaluation_env() -> Env {
    Env::new(EnvConfig {
        buffers: Buffers { depth: true, labels: true, ..Buffers::default() },
        god_mode: true,
        episode_timeout: Some(2050 * 4 + 100),
        ..EnvConfig::default()
    })
    .expect("engine starts")
}

/// The explore policy driving the engine from the start of seed `seed`'s
/// episode, one step at a time.
struct Explorer {
    env: Env,
    set: slamdoom_doom::ActionSet,
    policy: slamdoom_doom::policy::ExplorePolicy,
    turns: TurnModel,
    obs: slamdoom_core::Observation,
}

impl Explorer {
    fn new(mut env: Env, seed: u64) -> Self {
        let set = env.action_set().clone();
        let policy = slamdoom_doom::policy::ExplorePolicy::new(&set, seed).expect("explore actions");
        let turns = TurnModel::new(env.config().frame_skip);
        let obs = env.reset(seed).expect("reset");
        Self { env, set, policy, turns, obs }
    }

    /// Takes the policy's action: its motion hint and the engine's pose
    /// before the step.
    fn step(&mut self) -> (slamdoom_slam::MotionHint, Pose) {
        use slamdoom_doom::policy::Policy;
        let a = self.policy.act(&self.obs);
        let hint = self.turns.hint(&self.set.actions[a].name);
        let before = self.obs.pose;
        let s = self.env.step(a).expect("step");
        assert!(!s.done, "the episode ended");
        self.obs = s.obs;
        (hint, before)
    }

    /// The current frame.
    fn frame(&self) -> Frame<'_> {
        Frame::from_observation(&self.obs).expect("frame")
    }

    /// A tracker whose first frame is the current one.
    fn tracker(&self, cfg: TrackerConfig) -> Tracker {
        let mut t = Tracker::new(cfg, self.obs.width, self.obs.height, self.obs.pose);
        t.track(&self.frame(), None).expect("track");
        t
    }
}

/// The engine's yaw change per held turn step follows the ramp of
/// `TurnModel` (slow for the first 5 tics, then 14.0625° per step), from
/// the episode's first step on (whose first 7 tics the engine drops).
#[test]
fn turn_per_step_follows_the_model() {
    let mut env = env();
    let set = env.action_set().clone();
    let (fwd, left, right) = (
        set.index_of("forward").expect("forward"),
        set.index_of("turn_left").expect("turn_left"),
        set.index_of("turn_right").expect("turn_right"),
    );
    let mut obs = env.reset(4).expect("reset");
    let mut model = TurnModel::new(env.config().frame_skip);
    let plan: Vec<usize> =
        [vec![left; 6], vec![fwd; 2], vec![right; 4], vec![left; 3], vec![fwd], vec![left; 3]].concat();
    let mut measured = Vec::new();
    for (i, &a) in plan.iter().enumerate() {
        let hint = model.hint(&set.actions[a].name);
        let next = env.step(a).expect("step").obs;
        let got = wrap_angle(next.pose.yaw - obs.pose.yaw).to_degrees();
        measured.push((i, set.actions[a].name.clone(), got, hint.dyaw.to_degrees()));
        obs = next;
    }
    eprintln!("per-step yaw (step, action, engine, model): {measured:?}");
    for (i, _, got, want) in &measured {
        assert!((got - want).abs() < 0.1, "step {i}: {measured:?}");
    }
}

/// Walking follows Doom's player physics as `hint::simulate` runs it:
/// the walk approaches 4 x thrust / (1 - friction) = 33.3 units per step,
/// and a released key slides each step by friction^4 of the one before.
#[test]
fn walk_and_slide_follow_the_physics_model() {
    use slamdoom_slam::hint::{FRICTION, MotionHint, THRUST_FORWARD, simulate};
    let mut env = env();
    let set = env.action_set().clone();
    let (fwd, idle) = (set.index_of("forward").expect("forward"), set.index_of("attack").expect("attack"));
    let mut obs = env.reset(3).expect("reset");
    let mut steps = Vec::new();
    for &a in [vec![fwd; 14], vec![idle; 4]].concat().iter() {
        let next = env.step(a).expect("step").obs;
        steps.push((next.pose.x - obs.pose.x).hypot(next.pose.y - obs.pose.y));
        obs = next;
    }
    eprintln!("per-step displacement: {steps:?}");
    // The model from rest, started on the first step that moved (the input
    // lands late at episode start), 4 tics a step.
    let first = steps.iter().position(|&d| d > 0.1).expect("the walk moved");
    let hint = MotionHint { dyaw: 0.0, speed: 1.0, thrust: [THRUST_FORWARD, 0.0], tics: 4 };
    let (_, mut v) = simulate([0.0; 2], 0.0, &MotionHint { tics: 1, ..hint });
    assert!((steps[first] - THRUST_FORWARD).abs() < 0.01, "first moving step {}", steps[first]);
    for (i, &got) in steps.iter().enumerate().take(14).skip(first + 1) {
        let (d, v1) = simulate(v, 0.0, &hint);
        assert!((got - d[0]).abs() < 0.05 * d[0] + 0.1, "step {i}: engine {got}, model {}", d[0]);
        v = v1;
    }
    let slide = &steps[15..18];
    for w in slide.windows(2) {
        assert!((w[1] / w[0] - FRICTION.powi(4)).abs() < 0.01, "slide {slide:?}");
    }
}

/// Turning in place through a full circle: the tracker's yaw follows.
#[test]
fn rotation_in_place_full_circle_keeps_yaw() {
    let mut env = env();
    let set = env.action_set().clone();
    let left = set.index_of("turn_left").expect("turn_left");
    let obs = env.reset(2).expect("reset");
    let mut model = TurnModel::new(env.config().frame_skip);
    let mut t = Tracker::new(TrackerConfig::default(), obs.width, obs.height, obs.pose);
    t.track(&Frame::from_observation(&obs).expect("frame"), None).expect("track");
    let (mut turned, mut worst, mut tracked, mut steps) = (0.0f64, 0.0f64, 0, 0);
    let mut last = obs.pose;
    while turned < 360.0 {
        let hint = model.hint("turn_left");
        let o = env.step(left).expect("step").obs;
        turned += wrap_angle(o.pose.yaw - last.yaw).to_degrees();
        last = o.pose;
        let out = t.track(&Frame::from_observation(&o).expect("frame"), Some(hint)).expect("track");
        worst = worst.max(wrap_angle(out.pose.yaw - o.pose.yaw).abs().to_degrees());
        // SLAM_DEBUG=1 prints every step.
        if std::env::var_os("SLAM_DEBUG").is_some() {
            eprintln!(
                "step {steps}: err {:.3} deg, hint {:.2}, {:?}, matches {}, inliers {}, depth kps {}",
                wrap_angle(out.pose.yaw - o.pose.yaw).to_degrees(),
                hint.dyaw.to_degrees(),
                out.state,
                out.matches,
                out.inliers,
                out.with_depth
            );
        }
        tracked += usize::from(out.state == TrackState::Ok);
        steps += 1;
    }
    let err = wrap_angle(t.pose().yaw - last.yaw).to_degrees();
    let drift = (t.pose().x - last.x).hypot(t.pose().y - last.y);
    eprintln!(
        "{steps} steps, {turned:.1} deg: final yaw error {err:.3} deg, worst {worst:.3}, position {drift:.2}, tracked {tracked}/{steps}"
    );
    // Measured: 3.1 deg after 369 deg (0.11 deg per step, one sign): a bias
    // of the tracker that is not in the focal length (see results/slam.md).
    assert!(err.abs() < 5.0, "final yaw error {err} deg");
    assert!(worst < 6.0, "worst yaw error {worst} deg");
    assert!(drift < 10.0, "position drifted {drift} units while turning in place");
    assert!(tracked * 10 >= steps * 9, "tracked {tracked} of {steps}");
}

/// Walking straight ahead: the tracked distance matches the engine's.
#[test]
fn straight_walk_distance() {
    let mut env = env();
    let set = env.action_set().clone();
    let (fwd, left) = (set.index_of("forward").expect("forward"), set.index_of("turn_left").expect("turn_left"));
    let mut obs = env.reset(1).expect("reset");
    // Face the most open direction first (deepest centre band).
    let centre_depth = |o: &slamdoom_core::Observation| {
        let d = o.depth.as_ref().expect("depth");
        (100..140).flat_map(|y| (140..180).map(move |x| (y, x))).map(|(y, x)| d[y * o.width + x] as u32).sum::<u32>()
    };
    let (mut best, mut best_k) = (centre_depth(&obs), 0);
    for k in 1..=26 {
        obs = env.step(left).expect("step").obs;
        if centre_depth(&obs) > best {
            (best, best_k) = (centre_depth(&obs), k);
        }
    }
    // Turn back round to the best heading (26 steps is about a full turn).
    for _ in 0..best_k {
        obs = env.step(left).expect("step").obs;
    }
    let start = obs.pose;
    let mut t = Tracker::new(TrackerConfig::default(), obs.width, obs.height, obs.pose);
    t.track(&Frame::from_observation(&obs).expect("frame"), None).expect("track");
    let mut tracked = 0;
    let n = 40;
    for _ in 0..n {
        obs = env.step(fwd).expect("step").obs;
        let out = t
            .track(&Frame::from_observation(&obs).expect("frame"), Some(slamdoom_slam::MotionHint::turn(0.0)))
            .expect("track");
        tracked += usize::from(out.state == TrackState::Ok);
    }
    let gt = (obs.pose.x - start.x).hypot(obs.pose.y - start.y);
    let est = (t.pose().x - start.x).hypot(t.pose().y - start.y);
    let end_err = (t.pose().x - obs.pose.x).hypot(t.pose().y - obs.pose.y);
    eprintln!("walked {gt:.1} units (tracker {est:.1}), end error {end_err:.2}, tracked {tracked}/{n}");
    assert!(gt > 150.0, "the walk was blocked ({gt:.1} units)");
    assert!((est - gt).abs() < 0.03 * gt + 3.0, "distance {est:.1} vs {gt:.1}");
    assert!(end_err < 0.05 * gt + 3.0, "end error {end_err:.2}");
    // Measured 30/40: far walls saturate the depth buffer on long straights.
    assert!(tracked * 10 >= n * 6, "tracked {tracked}/{n}");
}

/// The horizon-row scan is the level's walls: every frame's scan, placed at
/// the engine's pose, lies on the map of the earlier frames' scans (median
/// distance under the 7.2-unit depth step), and the wall direction it
/// shows agrees with the deathmatch level's axis-aligned walls.
#[test]
fn scan_lies_on_the_walls_and_shows_the_manhattan_frame() {
    use slamdoom_core::Intrinsics;
    use slamdoom_doom::policy::{ExplorePolicy, Policy};
    use slamdoom_slam::depth::DepthModel;
    use slamdoom_slam::scan::{ScanConfig, ScanMap, extract, to_world, wall_direction, wrap_quarter};
    let mut env = env();
    let set = env.action_set().clone();
    let mut policy = ExplorePolicy::new(&set, 2).expect("explore actions");
    let mut obs = env.reset(2).expect("reset");
    let sc = ScanConfig::default();
    let k = Intrinsics::vizdoom(obs.width, obs.height);
    let dm = DepthModel::for_rows(obs.height);
    let mut map = ScanMap::new(sc);
    let (mut dist, mut dir_err, mut points) = (Vec::new(), Vec::new(), 0);
    for step in 0..150 {
        let scan = extract(&Frame::from_observation(&obs).expect("frame"), &k, &dm, &sc);
        points += scan.len();
        if step > 0 {
            let cells = map.points();
            for b in scan.iter().step_by(10) {
                let p = to_world(&obs.pose, *b);
                dist.push(cells.iter().map(|q| (q[0] - p[0]).hypot(q[1] - p[1])).fold(f64::INFINITY, f64::min));
            }
        }
        if let Some(d) = wall_direction(&scan).filter(|d| d.strength >= 0.8 && d.length >= 100.0) {
            // The level's walls run along the axes: direction 0 mod 90°.
            dir_err.push(wrap_quarter(d.angle + obs.pose.yaw).to_degrees().abs());
        }
        map.insert(&scan, &obs.pose);
        obs = env.step(policy.act(&obs)).expect("step").obs;
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (d, e) = (med(&mut dist), med(&mut dir_err));
    eprintln!(
        "scan: {:.0} points per frame; to the map: median {d:.2} units; Manhattan direction error: median {e:.2} deg over {} frames",
        points as f64 / 150.0,
        dir_err.len()
    );
    assert!(points > 150 * 40, "too few scan points: {points}");
    assert!(d < 3.6, "scan points lie {d} units from the walls seen before");
    assert!(dir_err.len() > 30 && e < 1.5, "wall direction off by {e} deg ({} frames)", dir_err.len());
}

/// Kidnap: after mapping part of the level, a new episode starts at a spawn
/// spot the tracker is not told; it reports the pose unknown until, back
/// where it has mapped, a frame is relocalised against the keyframe
/// database, near the engine's pose (a look-alike room of this symmetric
/// level would be hundreds of units off).
#[test]
fn kidnapped_tracker_relocalises_in_a_mapped_area() {
    use slamdoom_doom::policy::{ExplorePolicy, Policy};
    let mut env = env();
    let set = env.action_set().clone();
    let mut policy = ExplorePolicy::new(&set, 3).expect("explore actions");
    let mut turns = TurnModel::new(env.config().frame_skip);
    let mut obs = env.reset(3).expect("reset");
    let first_start = obs.pose;
    let mut t = Tracker::new(TrackerConfig::default(), obs.width, obs.height, obs.pose);
    t.track(&Frame::from_observation(&obs).expect("frame"), None).expect("track");
    for _ in 0..400 {
        let a = policy.act(&obs);
        let hint = turns.hint(&set.actions[a].name);
        obs = env.step(a).expect("step").obs;
        t.track(&Frame::from_observation(&obs).expect("frame"), Some(hint)).expect("track");
    }
    let stored = t.database_len();
    assert!(stored >= 5, "only {stored} keyframes stored");
    // A new episode: another spawn spot, nothing told to the tracker.
    obs = env.reset(11).expect("reset");
    policy.reset();
    let start = obs.pose;
    t.kidnapped();
    let mut found = None;
    for step in 0..500 {
        let out = t.track(&Frame::from_observation(&obs).expect("frame"), None).expect("track");
        if out.relocalised {
            found = Some((step, out, obs.pose));
            break;
        }
        assert_eq!(out.state, TrackState::Unknown, "step {step}: a pose without relocalisation");
        obs = env.step(policy.act(&obs)).expect("step").obs;
    }
    let (step, out, truth) = found.expect("relocalised within 500 steps");
    let err = (out.pose.x - truth.x).hypot(out.pose.y - truth.y);
    let yaw = wrap_angle(out.pose.yaw - truth.yaw).to_degrees();
    eprintln!(
        "kidnap: {stored} keyframes stored; new start {:.0} units from the first; relocalised after {step} steps \
         with {} inliers: position error {err:.1}, yaw error {yaw:.2} deg",
        (start.x - first_start.x).hypot(start.y - first_start.y),
        out.inliers
    );
    assert!(err < 60.0 && yaw.abs() < 5.0, "relocalised {err} units / {yaw} deg off");
}

/// Loop queries and wall-loop tries on their own threads track exactly as
/// inline: their results are applied at a fixed point of the next frame,
/// before that frame is tracked, so every pose is identical except that of
/// a frame whose query or try closed a loop, which inline reports
/// corrected and threaded one frame later. Loose loop gates make the run
/// query and close loops of both kinds within a few hundred steps.
#[test]
fn loop_thread_tracks_exactly_as_inline() {
    use slamdoom_eval::slam::{EvalConfig, run_with};
    use slamdoom_slam::loop_closing::LoopConfig;
    use slamdoom_slam::wall_loop::WallLoopConfig;
    let run = |thread: bool| {
        let mut cfg = EvalConfig { steps: 700, seed: 2, ..EvalConfig::default() };
        cfg.tracker.loop_thread = thread;
        cfg.tracker.loops =
            Some(LoopConfig { min_gap_nodes: 8, min_path: 200.0, every_frames: 1, ..LoopConfig::default() });
        cfg.tracker.wall_loops = Some(WallLoopConfig { min_path: 300.0, every_frames: 2, ..WallLoopConfig::default() });
        let (mut poses, mut closed_at, mut walls_at) = (Vec::new(), Vec::new(), Vec::new());
        let report = run_with(&cfg, |step, rec, out| {
            poses.push(rec.estimate);
            if out.loop_closed {
                closed_at.push(step);
            }
            if out.wall_loop.is_some() {
                walls_at.push(step);
            }
        })
        .expect("eval runs");
        (report, poses, closed_at, walls_at)
    };
    let (inline, inline_poses, inline_closed, inline_walls) = run(false);
    let (threaded, threaded_poses, threaded_closed, threaded_walls) = run(true);
    assert!(inline.loop_queries >= 20, "only {} loop queries", inline.loop_queries);
    assert!(!inline_closed.is_empty(), "no loop closed: the test would not see a correction applied");
    assert!(!inline_walls.is_empty(), "no wall loop closed: the test would not see a correction applied");
    assert_eq!(threaded.loop_queries, inline.loop_queries);
    assert_eq!(threaded.loop_closures, inline.loop_closures);
    assert_eq!(threaded.wall_loop_tries, inline.wall_loop_tries);
    assert_eq!(threaded.wall_loops, inline.wall_loops);
    // Threaded reports each loop one frame after the frame whose query
    // found it (one found at the last frame is applied after the run, and
    // counted in the report).
    assert_eq!(threaded_poses.len(), inline_poses.len());
    let last = inline_poses.len() - 1;
    let one_later = |closed: &[usize]| closed.iter().copied().filter(|&s| s < last).map(|s| s + 1).collect::<Vec<_>>();
    assert_eq!(threaded_closed, one_later(&inline_closed));
    assert_eq!(threaded_walls, one_later(&inline_walls));
    let differ: Vec<usize> = (0..inline_poses.len()).filter(|&i| threaded_poses[i] != inline_poses[i]).collect();
    // Only a loop that moved the map (a correction of at least
    // `min_correction`) changes that frame's reported pose.
    assert!(!differ.is_empty(), "no loop moved the map: the test would not see a correction applied");
    assert!(
        differ.iter().all(|s| inline_closed.contains(s) || inline_walls.contains(s)),
        "poses differ at {differ:?}, loops closed at {inline_closed:?}, wall loops at {inline_walls:?}"
    );
}

/// The turn model's yaw ([`TrackerConfig::hint_yaw`], the default) is the
/// engine's: over 300 explore steps (seed 3) it never leaves it by more
/// than float rounding, while the measured yaw (off) errs by tenths of a
/// degree.
#[test]
fn hint_yaw_stays_on_the_engine_yaw() {
    let run = |held: bool| {
        let mut ex = Explorer::new(env(), 3);
        let mut t = ex.tracker(TrackerConfig { hint_yaw: held, ..TrackerConfig::default() });
        let mut worst = 0f64;
        for _ in 0..300 {
            let (hint, _) = ex.step();
            let out = t.track(&ex.frame(), Some(hint)).expect("track");
            worst = worst.max(wrap_angle(out.pose.yaw - ex.obs.pose.yaw).to_degrees().abs());
        }
        eprintln!("hint_yaw {held}: worst yaw error {worst:.6} deg");
        worst
    };
    let (held, measured) = (run(true), run(false));
    assert!(held < 1e-6, "the held yaw left the engine's by {held} deg");
    assert!(measured > 0.05, "the measured yaw was as good ({measured} deg): the test shows nothing");
}

/// A yaw knocked 20° off (the tracker re-anchored with a wrong heading,
/// as a stretch of scan-only frames among monsters does in long runs):
/// the Manhattan prior alone ignores errors over its 10° gate, a streak of
/// scans that all read the same error sets it right. With `hint_yaw` off:
/// the turn model's yaw keeps whatever yaw it was anchored at.
#[test]
fn manhattan_streak_sets_a_wrong_yaw_right() {
    let run = |streak: u32| {
        let mut ex = Explorer::new(env(), 3);
        // The turn model's yaw would keep the wrong anchor: no Manhattan
        // correction runs while it holds the yaw.
        let mut cfg = TrackerConfig { hint_yaw: false, ..TrackerConfig::default() };
        if let Some(sc) = cfg.scan.as_mut() {
            sc.manhattan_streak = streak;
        }
        let mut t = ex.tracker(cfg);
        let (mut resets, mut errors) = (0, Vec::new());
        for step in 0..300 {
            if step == 100 {
                let p = ex.obs.pose;
                t.anchor(Pose { yaw: wrap_angle(p.yaw + 20f64.to_radians()), ..p });
            }
            let (hint, _) = ex.step();
            let out = t.track(&ex.frame(), Some(hint)).expect("track");
            resets += usize::from(out.yaw_reset);
            errors.push(wrap_angle(out.pose.yaw - ex.obs.pose.yaw).to_degrees().abs());
        }
        let late = errors[250..].iter().sum::<f64>() / 50.0;
        eprintln!("streak {streak}: {resets} yaw resets, mean yaw error over the last 50 steps {late:.2} deg");
        (resets, late)
    };
    let (resets_off, late_off) = run(0);
    let (resets_on, late_on) = run(8);
    assert_eq!(resets_off, 0);
    assert!(late_off > 10.0, "without the streak the yaw came back by itself ({late_off:.2} deg)");
    assert!(resets_on >= 1, "no yaw reset");
    assert!(late_on < 3.0, "yaw still {late_on:.2} deg off after the reset");
}

/// Loops closed by the walls take out a position error: the pose is
/// re-anchored 30 units off at step 120 of an explore run that comes back
/// to places seen before; without wall loops the offset stays, with them
/// the revisits pull it back.
#[test]
fn wall_loops_take_out_an_injected_offset() {
    use slamdoom_slam::wall_loop::WallLoopConfig;
    let run = |walls: bool| {
        let mut ex = Explorer::new(env(), 1);
        let mut t =
            ex.tracker(TrackerConfig { wall_loops: walls.then(WallLoopConfig::default), ..TrackerConfig::default() });
        let (mut loops, mut errors) = (0, Vec::new());
        for step in 0..STEPS {
            if step == 120 {
                let p = ex.obs.pose;
                t.anchor(Pose { x: p.x + 30.0, ..p });
            }
            let (hint, _) = ex.step();
            let out = t.track(&ex.frame(), Some(hint)).expect("track");
            loops += usize::from(out.wall_loop.is_some());
            errors.push((out.pose.x - ex.obs.pose.x).hypot(out.pose.y - ex.obs.pose.y));
        }
        let late = errors[STEPS - 50..].iter().sum::<f64>() / 50.0;
        eprintln!("wall loops {walls}: {loops} closed, mean error over the last 50 steps {late:.1}");
        (loops, late)
    };
    const STEPS: usize = 400;
    let (loops_off, late_off) = run(false);
    let (loops_on, late_on) = run(true);
    assert_eq!(loops_off, 0);
    assert!(late_off > 20.0, "without wall loops the offset went away by itself ({late_off:.1})");
    assert!(loops_on >= 1, "no wall loop closed");
    assert!(late_on < late_off - 10.0, "wall loops left {late_on:.1} units against {late_off:.1}");
}

/// Seed 2: 12 steps standing (attacking: no move key), then 24 forward
/// into the wall ahead, along which the player ends sliding. Per step: the
/// tracker's output, the engine pose before and after, and the tracked
/// pose before.
fn stand_then_walk_into_a_wall(cfg: TrackerConfig) -> Vec<(TrackOutput, Pose, Pose, Pose)> {
    let mut env = env();
    let set = env.action_set().clone();
    let (fwd, attack) = (set.index_of("forward").expect("forward"), set.index_of("attack").expect("attack"));
    let mut obs = env.reset(2).expect("reset");
    let mut t = Tracker::new(cfg, obs.width, obs.height, obs.pose);
    t.track(&Frame::from_observation(&obs).expect("frame"), None).expect("track");
    let mut turns = TurnModel::new(env.config().frame_skip);
    let plan: Vec<usize> = [vec![attack; 12], vec![fwd; 24]].concat();
    let mut steps = Vec::new();
    for &a in &plan {
        let hint = turns.hint(&set.actions[a].name);
        let before = (obs.pose, t.pose());
        obs = env.step(a).expect("step").obs;
        let out = t.track(&Frame::from_observation(&obs).expect("frame"), Some(hint)).expect("track");
        steps.push((out, before.0, obs.pose, before.1));
    }
    steps
}

/// A velocity gone wrong walks the prediction through a wall: the player
/// walks into the wall ahead (seed 2: 24 steps forward) and slides along
/// it at 2.5-3.7 units a step, one frame's scan jumps the pose and the
/// lost frames after it are dead-reckoned at ~37 units a step, too far for
/// the features or the scan from the prediction to find anything. Aligning
/// the scan again from the last position ([`slamdoom_slam::scan::ScanConfig::retry_from_last`])
/// places the frame, and the features take over. This runaway is the free
/// physics' at a constant-velocity prediction with a measured yaw
/// (`collide: None`, `doom_physics` and `hint_yaw` off).
#[test]
fn scan_retry_from_the_last_position_stops_a_runaway() {
    let run = |retry: bool, defaults: bool| {
        let mut cfg = TrackerConfig::default();
        if !defaults {
            cfg.collide = None;
            cfg.doom_physics = false;
            cfg.hint_yaw = false;
        }
        cfg.scan = Some(slamdoom_slam::scan::ScanConfig { retry_from_last: retry, ..recorded_scan() });
        let errors: Vec<f64> = stand_then_walk_into_a_wall(cfg)
            .iter()
            .map(|(out, _, truth, _)| (out.pose.x - truth.x).hypot(out.pose.y - truth.y))
            .collect();
        eprintln!("retry {retry}, defaults {defaults}: errors {errors:.1?}");
        errors[errors.len() - 1]
    };
    let (off, on) = (run(false, false), run(true, false));
    assert!(off > 100.0, "without the retry the run did not run away ({off:.1})");
    assert!(on < 10.0, "with the retry the pose ends {on:.1} units off");
    // The defaults (with the recorded scan settings) slide off along the
    // wall too (87.7 units at the end),
    // later and slower; the retry (off by default: no gain over 60 seeds,
    // `results/slam-scan-retry-seeds1-60.json`) takes that out as well
    // (15.5).
    let (defaults, defaults_retry) = (run(false, true), run(true, true));
    assert!(
        defaults_retry < 0.5 * defaults,
        "with the defaults the retry did not help ({defaults_retry:.1} against {defaults:.1})"
    );
}

/// Deathmatch seed 40, steps 1100-1140: the player walks down the long top
/// room at 32-33 units a step, one period of its textures, so every frame
/// looks like the last and the features fit a player standing still as
/// well as the walking one. The tracker starts at the true pose at step
/// 1100 (the engine is stepped untracked up to there). Returns the worst
/// position error, the frames whose alias check took the physics' pose,
/// and the length walked.
fn walk_the_top_room(cfg: TrackerConfig) -> (f64, usize, f64) {
    let mut ex = Explorer::new(evaluation_env(), 40);
    for _ in 0..1100 {
        ex.step();
    }
    let mut t = ex.tracker(cfg);
    let (mut worst, mut fired, mut walked) = (0.0f64, 0, 0.0);
    for _ in 0..40 {
        let (hint, before) = ex.step();
        let now = ex.obs.pose;
        walked += (now.x - before.x).hypot(now.y - before.y);
        let out = t.track(&ex.frame(), Some(hint)).expect("track");
        fired += usize::from(out.alias == Some(true));
        worst = worst.max((out.pose.x - now.x).hypot(out.pose.y - now.y));
    }
    eprintln!("top room: walked {walked:.0}, worst error {worst:.1}, alias check fired {fired}");
    (worst, fired, walked)
}

/// The top room of [`walk_the_top_room`]: without the physics cross-check
/// the estimate stops while the player walks on; with it ([`AliasCheck`],
/// the default: judged by the free path ahead, the physics' pose judged
/// where it is) it keeps up. Without the blend
/// with the physics, as measured; the blend (default on) does not mend
/// this stretch (worst error 385.8 with it, 262.8 without: the features'
/// standing player lies beyond its gate).
#[test]
fn alias_check_keeps_a_player_walking_one_texture_period_a_step() {
    use slamdoom_slam::track::AliasCheck;
    let plain = TrackerConfig { physics_blend: None, alias_check: None, ..TrackerConfig::default() };
    let (worst_off, _, walked) = walk_the_top_room(plain);
    let (worst_on, fired, _) = walk_the_top_room(TrackerConfig { alias_check: Some(AliasCheck::default()), ..plain });
    assert!(walked > 600.0, "the player walked only {walked:.0} units: not the stretch this test is about");
    assert!(worst_off > 60.0, "without the check the tracker kept up ({worst_off:.1}): the alias did not show");
    assert!(fired >= 1, "the check never took the physics' pose");
    assert!(worst_on < 30.0, "with the check the error reached {worst_on:.1} units (without: {worst_off:.1})");
}

/// The features' position blended with Doom's physics
/// ([`TrackerConfig::physics_blend`]) steps closer to the engine: over 200
/// explore steps of seed 3, each frame's step from the last estimate,
/// against the engine's step. With the refitted depth formulas and floor
/// depth the features alone err 0.94 units a step here (2.06 before) and
/// the blend 0.90 (1.65 before): its gain shrank from 20% to 4%. The
/// physics here is the free simulation (`collide: None`): with the
/// colliding one (the default) the blend's mean is 1.05, 0.15 of it from
/// two steps of a hard stretch (steps 183 and 187: 17.7 and 27.8 units
/// against 2.9 and 14.8), where the three steps the walls stopped err
/// under half a unit.
#[test]
fn physics_blend_steps_closer_to_the_engine() {
    use slamdoom_slam::track::PhysicsBlend;
    let run = |blend: Option<PhysicsBlend>| {
        let mut ex = Explorer::new(env(), 3);
        let mut t = ex.tracker(TrackerConfig { physics_blend: blend, collide: None, ..TrackerConfig::default() });
        let (mut last, mut errors, mut blended) = (t.pose(), Vec::new(), 0);
        for _ in 0..200 {
            let (hint, before) = ex.step();
            let now = ex.obs.pose;
            let out = t.track(&ex.frame(), Some(hint)).expect("track");
            blended += usize::from(out.physics_blended);
            let (ex_, ey_) = (out.pose.x - last.x - (now.x - before.x), out.pose.y - last.y - (now.y - before.y));
            errors.push(ex_.hypot(ey_));
            last = out.pose;
        }
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        eprintln!("blend {}: mean step error {mean:.2}, {blended} frames blended", blend.is_some());
        (mean, blended)
    };
    let (off, _) = run(None);
    let (on, blended) = run(Some(PhysicsBlend::default()));
    assert!(blended >= 100, "only {blended} of 200 frames blended");
    assert!(on < off, "mean step error {on:.2} with the blend, {off:.2} without");
}

/// Dead reckoning alone: features that never place a frame (an inlier
/// count no frame reaches), no scan, no relocalisation, so every frame
/// after the first is lost. At the last velocity (none was ever measured)
/// the estimate stays at the start; by Doom's physics for the held keys
/// ([`TrackerConfig::lost_physics`]) it follows the walking player, with
/// the drift of dead reckoning.
#[test]
fn lost_frames_dead_reckoned_by_the_physics_follow_the_player() {
    let run = |physics: bool| {
        let mut ex = Explorer::new(env(), 3);
        let mut t = ex.tracker(TrackerConfig {
            min_inliers: usize::MAX,
            scan: None,
            reloc: None,
            loops: None,
            wall_loops: None,
            lost_physics: physics,
            // The prediction the lost frames keep without the physics.
            doom_physics: physics,
            ..TrackerConfig::default()
        });
        let (start, mut walked, mut lost) = (ex.obs.pose, 0.0, 0);
        for _ in 0..STEPS {
            let (hint, before) = ex.step();
            let now = ex.obs.pose;
            walked += (now.x - before.x).hypot(now.y - before.y);
            let out = t.track(&ex.frame(), Some(hint)).expect("track");
            lost += usize::from(matches!(out.state, TrackState::Lost { .. }));
        }
        let (p, now) = (t.pose(), ex.obs.pose);
        let err = (p.x - now.x).hypot(p.y - now.y);
        let away = (now.x - start.x).hypot(now.y - start.y);
        eprintln!(
            "physics {physics}: {lost} of {STEPS} lost, walked {walked:.0}, {away:.0} from the start, error {err:.1}"
        );
        (lost, away, err)
    };
    const STEPS: usize = 30;
    let (lost_cv, away, err_cv) = run(false);
    let (lost_ph, _, err_ph) = run(true);
    assert_eq!((lost_cv, lost_ph), (STEPS, STEPS), "a frame was placed: this test is about dead reckoning");
    assert!(away > 150.0, "the player ended only {away:.0} units from the start");
    assert!(err_cv > 0.9 * away, "at the last velocity the estimate moved ({err_cv:.1} off, {away:.0} away)");
    // Seed 3: 0.1 units off after 543 away, against 542.7 standing still
    // (149.5 before the turn model dropped the episode's first 7 tics as
    // the engine does: the first turn was then 15.8° off for good).
    assert!(err_ph < 0.02 * away, "by the physics the estimate ended {err_ph:.1} off ({away:.0} away)");
}

/// What `ScanConfig::manhattan_frame_deg` (0: the map's axes) relies on:
/// deathmatch's walls run along the map's axes.
#[test]
fn deathmatch_walls_lie_on_the_axes() {
    let cfg = EnvConfig { buffers: Buffers { sectors: true, ..Buffers::default() }, ..EnvConfig::default() };
    let mut env = Env::new(cfg).expect("engine starts");
    let obs = env.reset(1).expect("reset");
    let walls = slamdoom_semmap::walls_from_sectors(obs.sectors.as_deref().expect("sectors on the first step"));
    let (mut total, mut on_axis) = (0.0, 0.0);
    for w in &walls {
        let (dx, dy) = (w.b[0] - w.a[0], w.b[1] - w.a[1]);
        let off = dy.atan2(dx).to_degrees().rem_euclid(90.0);
        let len = dx.hypot(dy);
        total += len;
        if off.min(90.0 - off) < 0.1 {
            on_axis += len;
        }
    }
    // Measured: 12,809 units of wall in 88 segments, 99.8% on the axes.
    assert!(total > 5000.0, "{} walls, {total:.0} units", walls.len());
    assert!(on_axis / total > 0.99, "{:.3} of the wall length on the axes", on_axis / total);
}

/// `free_path` against the level: over 800 explore steps of seed 3, the
/// forward path of 33 units (a running step; the rectangle the player's body sweeps,
/// radius 16 + 4) is called blocked where the level's walls cross it, and
/// free where they stay clear of it (by 4 units either way, so that depth
/// quantisation does not decide). Monsters and solid things are not in
/// the sectors: some clear frames are blocked by them (measured: blocked
/// in 85 of 89 frames with a wall across, free in 532 of 618 clear ones;
/// at 20 units over 400 steps 18 of 20 and 339 of 356).
#[test]
fn free_path_sees_the_walls_the_sectors_put_ahead() {
    use slamdoom_slam::free_path::{PLAYER_RADIUS, PathCheck, free_path};
    let cfg = EnvConfig {
        buffers: Buffers { depth: true, labels: true, sectors: true, ..Buffers::default() },
        god_mode: true,
        ..EnvConfig::default()
    };
    let mut x = Explorer::new(Env::new(cfg).expect("engine starts"), 3);
    let walls = slamdoom_semmap::walls_from_sectors(x.obs.sectors.as_deref().expect("sectors on the first step"));
    let k = slamdoom_core::Intrinsics::vizdoom(x.obs.width, x.obs.height);
    let model = slamdoom_slam::depth::DepthModel::for_rows(x.obs.height);
    let (length, margin) = (33.0, 4.0);
    // Does a wall pass through the path's rectangle grown by `grow`?
    let crosses = |pose: &Pose, grow: f64| {
        walls.iter().any(|w| {
            let n = (w.length().ceil() as usize).max(1);
            (0..=n).any(|i| {
                let t = i as f64 / n as f64;
                let (f, l) = pose.to_local(w.a[0] + t * (w.b[0] - w.a[0]), w.a[1] + t * (w.b[1] - w.a[1]));
                f > 0.0 && f < length + PLAYER_RADIUS + grow && l.abs() < PLAYER_RADIUS + margin + grow
            })
        })
    };
    let (mut walled, mut walled_blocked, mut clear, mut clear_free) = (0, 0, 0, 0);
    for _ in 0..800 {
        x.step();
        let f = x.frame();
        let got = free_path(f.depth, f.labels, &k, &model, [1.0, 0.0], length, margin);
        if crosses(&x.obs.pose, -4.0) {
            walled += 1;
            walled_blocked += usize::from(matches!(got, PathCheck::Blocked(_)));
        } else if !crosses(&x.obs.pose, 4.0) {
            clear += 1;
            clear_free += usize::from(got == PathCheck::Free);
        }
    }
    eprintln!(
        "blocked in {walled_blocked} of {walled} frames with a wall across, free in {clear_free} of {clear} clear"
    );
    assert!(walled >= 50 && clear >= 300, "{walled} frames with a wall across the path, {clear} clear");
    assert!(walled_blocked * 10 >= walled * 9, "blocked in {walled_blocked} of {walled} frames with a wall across");
    assert!(clear_free * 10 >= clear * 8, "free in {clear_free} of {clear} clear frames");
}

/// Doom's physics run against the last frame's blocking points
/// (`collide::simulate_colliding`) dead-reckons like the tracker does a
/// run of lost frames, and lands nearer the engine than the free
/// simulation where a wall stood in the way: over 800 explore steps of
/// seed 3, every run of 3 steps is dead-reckoned from the engine's pose
/// and a momentum kept from the engine's displacements, each step against
/// the blocking points of the frame before it placed at the dead-reckoned
/// pose; where the two simulations end apart, the colliding one ends
/// nearer the engine's pose.
#[test]
fn colliding_physics_dead_reckons_nearer_the_engine() {
    use slamdoom_slam::collide::simulate_colliding;
    use slamdoom_slam::free_path::blocking_points;
    use slamdoom_slam::hint::{momentum_gain, simulate};
    const RUN: usize = 3;
    let slamdoom_slam::track::Collide { shrink, reach, .. } = slamdoom_slam::track::Collide::default();
    let mut x = Explorer::new(env(), 3);
    let k = slamdoom_core::Intrinsics::vizdoom(x.obs.width, x.obs.height);
    let model = slamdoom_slam::depth::DepthModel::for_rows(x.obs.height);
    /// One step: the blocking points of the frame before it, its hint, the
    /// engine's pose before and after it, the momentum estimate before it.
    type Step = (Vec<[f64; 2]>, slamdoom_slam::MotionHint, Pose, Pose, [f64; 2]);
    let mut hist: Vec<Step> = Vec::new();
    let mut v = [0.0f64; 2];
    let (mut differ, mut nearer, mut err_free, mut err_coll) = (0usize, 0usize, 0.0, 0.0);
    for _ in 0..800 {
        let f = x.frame();
        let pts = blocking_points(f.depth, f.labels.expect("labels"), &k, &model, reach);
        let (hint, before) = x.step();
        hist.push((pts, hint, before, x.obs.pose, v));
        let truth = [x.obs.pose.x - before.x, x.obs.pose.y - before.y];
        let (d, v1) = simulate(v, before.yaw, &hint);
        let g = momentum_gain(hint.tics);
        v = [v1[0] + g * (truth[0] - d[0]), v1[1] + g * (truth[1] - d[1])];
        if hist.len() < RUN {
            continue;
        }
        let run = &hist[hist.len() - RUN..];
        let (start, end) = (run[0].2, run[RUN - 1].3);
        let (mut pf, mut vf, mut pc, mut vc) = ([0.0f64; 2], run[0].4, [0.0f64; 2], run[0].4);
        for (pts, hint, before, _, _) in run {
            let (d, v1) = simulate(vf, before.yaw, hint);
            (pf, vf) = ([pf[0] + d[0], pf[1] + d[1]], v1);
            let (c, s) = (before.yaw.cos(), before.yaw.sin());
            let world: Vec<[f64; 2]> = pts.iter().map(|b| [c * b[0] - s * b[1], s * b[0] + c * b[1]]).collect();
            let r = simulate_colliding(vc, before.yaw, hint, &world, shrink);
            (pc, vc) = ([pc[0] + r.displacement[0], pc[1] + r.displacement[1]], r.momentum);
        }
        let e = |p: [f64; 2]| (start.x + p[0] - end.x).hypot(start.y + p[1] - end.y);
        if (pf[0] - pc[0]).hypot(pf[1] - pc[1]) > 1.0 {
            differ += 1;
            nearer += usize::from(e(pc) < e(pf));
            err_free += e(pf);
            err_coll += e(pc);
        }
    }
    let n = differ.max(1) as f64;
    eprintln!(
        "{differ} runs of {RUN} steps end apart: the colliding one nearer in {nearer}; mean end error free {:.2}, colliding {:.2}",
        err_free / n,
        err_coll / n
    );
    assert!(differ >= 10, "{differ} runs end apart");
    assert!(nearer * 10 >= differ * 7, "nearer in {nearer} of {differ}");
    assert!(err_coll < 0.6 * err_free, "mean end error colliding {:.2} vs free {:.2}", err_coll / n, err_free / n);
}

/// The tracker's position error at the last of `steps` steps of the
/// evaluation's run of deathmatch seed `seed` (the same episode timeout, so
/// the same path as `slamdoom slam eval --steps 2000`), printing the errors
/// from step `from` on under `label`.
fn final_error(seed: u64, steps: usize, from: usize, label: &str, cfg: TrackerConfig) -> f64 {
    let mut ex = Explorer::new(evaluation_env(), seed);
    let mut t = ex.tracker(cfg);
    let errors: Vec<f64> = (0..steps)
        .map(|_| {
            let (hint, _) = ex.step();
            let out = t.track(&ex.frame(), Some(hint)).expect("track");
            (out.pose.x - ex.obs.pose.x).hypot(out.pose.y - ex.obs.pose.y)
        })
        .collect();
    eprintln!("{label}: errors from step {from} {:.1?}", &errors[from..]);
    errors[errors.len() - 1]
}

/// The scan settings the failure scenarios below were recorded with: 40
/// matched points to accept an alignment and no support check (the
/// defaults until `ScanConfig::min_support` and `min_matches` 30, which
/// take some of those failures out before the part each test checks).
fn recorded_scan() -> slamdoom_slam::scan::ScanConfig {
    slamdoom_slam::scan::ScanConfig { min_matches: 40, min_support: None, ..Default::default() }
}

/// Deathmatch seed 12, step 183: the player walks into a wall and stops
/// (0.9 units that step), the features lose the frame and the scan slides
/// it 20 units along the wall, an offset the rest of the run keeps (24.8
/// units at step 200). The physics' reach of the last feature-tracked pose
/// ([`slamdoom_slam::track::ScanReach`]: 12 units that step, plus the
/// margin) drops that alignment and the frame is dead-reckoned instead.
#[test]
fn scan_reach_drops_a_slide_along_a_wall() {
    use slamdoom_slam::track::ScanReach;
    let run = |reach: Option<ScanReach>| {
        final_error(
            12,
            200,
            175,
            &format!("reach {}", reach.is_some()),
            TrackerConfig { scan_reach: reach, ..TrackerConfig::default() },
        )
    };
    let (off, on) = (run(None), run(Some(ScanReach::default())));
    assert!(off > 15.0, "without the reach the scan did not slide ({off:.1})");
    assert!(on < 8.0, "with the reach the pose ends {on:.1} units off");
}

/// Deathmatch seed 34, steps 143-160: the player stops against something
/// the last frame's depth does not show, the physics dead-reckons three
/// lost frames 34 units through it, and the local map is rebuilt there.
/// The scan places the next frame right, but the frame after it tracks the
/// rebuilt map back to the wrong place (117 units off at step 160). Checked
/// ([`TrackerConfig::check_rebuilt_map`]), the rebuilt map moves with the
/// scan's correction.
#[test]
fn a_rebuilt_map_moves_with_the_scan_correction() {
    use slamdoom_slam::track::ScanReach;
    let run = |check: bool| {
        let cfg = TrackerConfig {
            scan_reach: Some(ScanReach::default()),
            check_rebuilt_map: check,
            scan: Some(recorded_scan()),
            ..TrackerConfig::default()
        };
        final_error(34, 160, 140, &format!("check {check}"), cfg)
    };
    let (off, on) = (run(false), run(true));
    assert!(off > 60.0, "without the check the rebuilt map did not pull the pose off ({off:.1})");
    assert!(on < 15.0, "with the check the pose ends {on:.1} units off");
}

/// Deathmatch seed 2, steps 1467-1473: a feature loop query finds a
/// keyframe 64 units (two periods of a 32-unit texture) from the tracked
/// pose, twice in a row, while the pose is 2 units off; closed, it moves
/// the pose to 62 units off. Moved by that correction, the latest scan
/// does not lie on the walls ([`slamdoom_slam::loop_closing::LoopConfig::wall_check`]),
/// and the loop is refused.
#[test]
fn a_loop_the_walls_refute_is_refused() {
    use slamdoom_slam::loop_closing::LoopConfig;
    let run = |check: Option<f64>| {
        let cfg = TrackerConfig {
            loops: Some(LoopConfig { wall_check: check, ..LoopConfig::default() }),
            ..TrackerConfig::default()
        };
        final_error(2, 1480, 1460, &format!("wall check {check:?}"), cfg)
    };
    let (off, on) = (run(None), run(Some(16.0)));
    assert!(off > 40.0, "without the check the wrong loop did not show ({off:.1})");
    assert!(on < 10.0, "with the check the pose ends {on:.1} units off");
}

/// Deathmatch seed 27, steps 1567-1568: the player stands still and turns,
/// the features have lost the frame, and the scan sees one wall: its
/// matches pin the position across the wall and not at all along it (the
/// smaller eigenvalue of their support 0.0-0.1 points), yet the alignment
/// moves the pose 13 units along it, then 38 back, to 28 units off. With
/// [`slamdoom_slam::scan::ScanConfig::min_support`] the position keeps
/// the prediction along a direction no match pins.
#[test]
fn a_scan_does_not_slide_the_pose_along_the_one_wall_it_sees() {
    use slamdoom_slam::scan::ScanConfig;
    let run = |min_support: Option<f64>| {
        let cfg =
            TrackerConfig { scan: Some(ScanConfig { min_support, ..recorded_scan() }), ..TrackerConfig::default() };
        final_error(27, 1575, 1560, &format!("min support {min_support:?}"), cfg)
    };
    let (off, on) = (run(None), run(Some(1.0)));
    assert!(off > 25.0, "without the check the scan did not slide the pose ({off:.1})");
    assert!(on < 12.0, "with the check the pose ends {on:.1} units off");
}

/// Deathmatch seed 7, step 1697: a feature loop query, confirmed by the
/// next, moves the pose 128.8 units (four periods of a 32-unit texture)
/// while it is 4.7 units off, to 99 off. Moved by that correction, the
/// latest scan lies on the wall map, which holds the scans of the frames
/// just before and a look-alike stretch of wall. The recent scans on the
/// earlier visit's own walls fit the tracked pose, not the loop's
/// ([`slamdoom_slam::loop_closing::LoopConfig::visit_ratio`]), and the loop
/// is refused.
#[test]
fn a_loop_the_earlier_visit_refutes_is_refused() {
    use slamdoom_slam::loop_closing::LoopConfig;
    let run = |ratio: Option<f64>| {
        let cfg = TrackerConfig {
            loops: Some(LoopConfig { visit_ratio: ratio, ..LoopConfig::default() }),
            scan: Some(recorded_scan()),
            ..TrackerConfig::default()
        };
        final_error(7, 1710, 1690, &format!("visit ratio {ratio:?}"), cfg)
    };
    let (off, on) = (run(None), run(Some(1.25)));
    assert!(off > 60.0, "without the check the wrong loop did not show ({off:.1})");
    assert!(on < 15.0, "with the check the pose ends {on:.1} units off");
}
