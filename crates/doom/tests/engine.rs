//! Tests against the real engine (ViZDoom in worker processes).

mod common;

use slamdoom_core::ObjectClass;
use slamdoom_doom::{ActionSetKind, Buffers, Env, EnvConfig, EnvPool, Error, RewardKind};

fn deathmatch(buffers: Buffers) -> EnvConfig {
    EnvConfig { buffers, ..EnvConfig::default() }
}

#[test]
fn deathmatch_observation_has_every_buffer_and_sectors_once() {
    let mut env = Env::new(deathmatch(Buffers::all())).expect("engine starts");
    let obs = env.reset(3).expect("reset");
    let (w, h) = (320, 240);
    assert_eq!(obs.rgb.len(), w * h * 3);
    assert_eq!(obs.depth.as_ref().map(Vec::len), Some(w * h));
    assert_eq!(obs.labels_buffer.as_ref().map(Vec::len), Some(w * h));
    assert_eq!(obs.vars.health, 100.0);
    let sectors = obs.sectors.as_ref().expect("sectors on the first observation");
    assert_eq!(sectors.len(), 14, "deathmatch has 14 sectors");
    assert_eq!(sectors.iter().map(|s| s.lines.len()).sum::<usize>(), 341);
    assert!(obs.objects.len() > 100, "deathmatch has ~195 objects at t=0, got {}", obs.objects.len());
    assert!(obs.objects.iter().any(|o| o.class == Some(ObjectClass::HealthPack)));
    // The pose matches the DoomPlayer object nearest to it.
    let me = obs
        .objects
        .iter()
        .filter(|o| &*o.name == "DoomPlayer")
        .map(|o| (o.position[0] as f64 - obs.pose.x).hypot(o.position[1] as f64 - obs.pose.y))
        .fold(f64::INFINITY, f64::min);
    assert!(me < 1.0, "no DoomPlayer object at the player's position ({me})");
    // The engine lists some fully occluded objects in its label list (their
    // value never reaches the buffer): most, not all, labels are in their box.
    let (mut labels, mut in_box) = (0, 0);
    for _ in 0..60 {
        let s = env.step(2).expect("step"); // turn left
        assert!(s.obs.sectors.is_none(), "sectors are sent once per episode");
        for l in &s.obs.labels {
            labels += 1;
            let buf = s.obs.labels_buffer.as_ref().expect("labels buffer");
            let [x, y, bw, bh] = l.bbox.map(usize::from);
            let inside = (y..y + bh).any(|r| (x..x + bw).any(|c| buf[r * w + c] == l.value));
            in_box += usize::from(inside);
        }
    }
    assert!(labels > 50, "turning a full circle shows objects ({labels} labels)");
    assert!(in_box * 10 >= labels * 9, "only {in_box} of {labels} labels found in their own box");
    assert!(env.sectors().is_some());
}

#[test]
fn fpv_only_run_gets_no_extra_buffers() {
    let mut env = Env::new(deathmatch(Buffers::default())).expect("engine starts");
    let obs = env.reset(1).expect("reset");
    assert!(obs.depth.is_none() && obs.labels_buffer.is_none() && obs.sectors.is_none());
    assert!(obs.objects.is_empty() && obs.labels.is_empty());
    assert_eq!(obs.rgb.len(), 320 * 240 * 3);
}

#[test]
fn same_seed_and_actions_give_identical_observations() {
    let run = |seed: u64| {
        let mut env = Env::new(deathmatch(Buffers { depth: true, labels: true, ..Buffers::default() })).expect("start");
        let mut frames = vec![env.reset(seed).expect("reset")];
        for i in 0..40 {
            frames.push(env.step([0, 2, 6, 7, 3][i % 5]).expect("step").obs);
        }
        frames
    };
    let (a, b, c) = (run(11), run(11), run(12));
    for (x, y) in a.iter().zip(&b) {
        assert!(x.rgb == y.rgb && x.depth == y.depth && x.labels_buffer == y.labels_buffer);
        assert_eq!(x.pose, y.pose);
    }
    assert!(a.iter().zip(&c).any(|(x, y)| x.rgb != y.rgb), "another seed should differ");
}

/// The depth bytes do not scale with the frame's rows (`core::depth`):
/// the same steps at 640x480 and 320x240 give the same wall and floor
/// bytes at the same place in the image, not twice as many at twice the
/// rows.
#[test]
fn depth_bytes_do_not_scale_with_the_rows() {
    let run = |width: usize, height: usize| {
        let buffers = Buffers { depth: true, labels: true, ..Buffers::default() };
        let mut env = Env::new(EnvConfig { width, height, ..deathmatch(buffers) }).expect("start");
        let mut frames = vec![env.reset(3).expect("reset")];
        for i in 0..12 {
            frames.push(env.step([0, 2, 6, 7, 3][i % 5]).expect("step").obs);
        }
        frames
    };
    let (small, big) = (run(320, 240), run(640, 480));
    // Median ratio of the 640x480 byte to the 320x240 byte, per label
    // (0 walls, 1 floors and ceilings), over unsaturated pixels.
    let ratio = |label: u8| {
        let mut r = Vec::new();
        for (a, b) in small.iter().zip(&big) {
            let (da, la) = (a.depth.as_ref().expect("depth"), a.labels_buffer.as_ref().expect("labels"));
            let (db, lb) = (b.depth.as_ref().expect("depth"), b.labels_buffer.as_ref().expect("labels"));
            for v in 0..240 {
                for u in 0..320 {
                    let (i, j) = (v * 320 + u, (2 * v) * 640 + 2 * u);
                    if la[i] == label && lb[j] == label && da[i] > 5 && da[i] < 120 && db[j] > 0 {
                        r.push(f64::from(db[j]) / f64::from(da[i]));
                    }
                }
            }
        }
        assert!(r.len() > 10_000, "label {label}: only {} pixels", r.len());
        r.sort_by(f64::total_cmp);
        r[r.len() / 2]
    };
    let (wall, flat) = (ratio(0), ratio(1));
    assert!((0.97..=1.03).contains(&wall), "wall bytes at 480 rows / at 240 rows: {wall}");
    assert!((0.97..=1.03).contains(&flat), "floor bytes at 480 rows / at 240 rows: {flat}");
}

/// A scripted aimer in `basic`: centre the monster's label box, then shoot.
#[test]
fn basic_kill_is_counted_by_the_paper_reward() {
    let cfg = EnvConfig {
        scenario: "basic".into(),
        actions: ActionSetKind::AllButtons,
        reward: RewardKind::Paper,
        buffers: Buffers { labels: true, ..Buffers::default() },
        ..EnvConfig::default()
    };
    let mut env = Env::new(cfg).expect("start");
    let set = env.action_set().clone();
    let (left, right, attack) = (
        set.index_of("move_left").expect("move_left"),
        set.index_of("move_right").expect("move_right"),
        set.index_of("attack").expect("attack"),
    );
    let mut obs = env.reset(5).expect("reset");
    let mut kill_rewards = 0;
    for _ in 0..100 {
        let monster = obs.labels.iter().find(|l| l.class == Some(ObjectClass::Monster));
        let a = match monster {
            Some(l) => {
                let cx = l.bbox[0] as f64 + l.bbox[2] as f64 / 2.0;
                if cx < 150.0 {
                    left
                } else if cx > 170.0 {
                    right
                } else {
                    attack
                }
            }
            None => attack,
        };
        let s = env.step(a).expect("step");
        if s.reward >= 1.0 {
            kill_rewards += 1;
        }
        if s.done {
            let st = s.stats.expect("stats at the end");
            assert_eq!(st.kills, 1.0, "the monster died");
            assert!(st.engine_reward > 0.0, "basic pays for the kill: {}", st.engine_reward);
            assert!(!st.died);
            break;
        }
        obs = s.obs;
    }
    assert_eq!(kill_rewards, 1, "exactly one step carries Δk = 1");
}

#[test]
fn bad_input_gives_clear_errors() {
    let err = Env::new(EnvConfig { scenario: "no_such_map".into(), ..EnvConfig::default() }).err().expect("fails");
    match err {
        Error::UnknownScenario { available, .. } => {
            assert!(available.contains("deathmatch") && available.contains("basic"))
        }
        e => panic!("wrong error {e}"),
    }
    assert!(matches!(Env::new(EnvConfig { width: 100, ..EnvConfig::default() }), Err(Error::Config(_))));
    let mut env = Env::new(EnvConfig::default()).expect("start");
    assert!(matches!(env.step(0), Err(Error::NoEpisode)));
    env.reset(1).expect("reset");
    assert!(matches!(env.step(13), Err(Error::InvalidAction { index: 13, len: 13 })));
    env.step(0).expect("still usable after a bad action");
}

#[test]
fn killed_engine_is_a_typed_error_and_nothing_is_left_behind() {
    let mut env = Env::new(EnvConfig::default()).expect("start");
    env.reset(1).expect("reset");
    env.step(0).expect("step");
    let pgid = env.worker_pid();
    let members = common::live_in_group(pgid);
    assert!(members.len() >= 2, "worker and engine share a process group: {members:?}");
    // kill -9 the engine (the member that is not the worker).
    let engine = *members.iter().find(|&&p| p != pgid).expect("engine pid");
    unsafe { libc::kill(engine as i32, libc::SIGKILL) };
    let mut got = None;
    for _ in 0..5 {
        if let Err(e) = env.step(0) {
            got = Some(e);
            break;
        }
    }
    let e = got.expect("a step fails once the engine is dead");
    assert!(e.is_crash(), "typed crash error, got: {e}");
    drop(env);
    assert!(common::wait_group_gone(pgid).is_empty(), "processes left in group {pgid}");
}

#[test]
fn dropping_an_env_mid_episode_leaves_no_process() {
    let mut env = Env::new(EnvConfig::default()).expect("start");
    env.reset(2).expect("reset");
    let pgid = env.worker_pid();
    drop(env);
    assert!(common::wait_group_gone(pgid).is_empty());
}

#[test]
fn pool_restarts_a_killed_worker_and_the_others_go_on() {
    let mut pool = EnvPool::new(EnvConfig::default(), 2, 9).expect("pool");
    let first = pool.reset_all().expect("reset");
    assert_eq!(first.len(), 2);
    pool.step(&[0, 0]).expect("step");
    let victim = pool.envs()[1].worker_pid();
    let survivor = pool.envs()[0].worker_pid();
    unsafe { libc::kill(-(victim as i32), libc::SIGKILL) };
    let mut crashed = false;
    for _ in 0..5 {
        let steps = pool.step(&[0, 0]).expect("the pool survives a crash");
        assert!(!steps[0].crashed);
        if steps[1].crashed {
            crashed = true;
            assert!(steps[1].step.done && steps[1].step.stats.is_none());
            break;
        }
    }
    assert!(crashed, "slot 1 was reported as crashed");
    assert_eq!(pool.restarts(), 1);
    assert_eq!(pool.envs()[0].worker_pid(), survivor, "the other worker was not touched");
    assert_ne!(pool.envs()[1].worker_pid(), victim);
    for _ in 0..3 {
        pool.step(&[0, 1]).expect("steps after the restart");
    }
    assert!(common::wait_group_gone(victim).is_empty());
    let pids: Vec<u32> = pool.envs().iter().map(|e| e.worker_pid()).collect();
    drop(pool);
    for p in pids {
        assert!(common::wait_group_gone(p).is_empty());
    }
}

#[test]
fn pool_step_each_plays_what_step_plays_and_resets_with_the_same_seeds() {
    // Short episodes (100 tics = 25 steps) so that resets happen.
    let cfg = EnvConfig { episode_timeout: Some(100), ..EnvConfig::default() };
    let mut a = EnvPool::new(cfg.clone(), 2, 5).expect("pool a");
    let mut b = EnvPool::new(cfg, 2, 5).expect("pool b");
    let (fa, fb) = (a.reset_all().expect("reset a"), b.reset_all().expect("reset b"));
    assert!(fa.iter().zip(&fb).all(|(x, y)| x.rgb == y.rgb));
    let mut seen = [0usize; 2];
    let mut resets = 0;
    for t in 0..60 {
        let actions = [t % 13, (t * 7 + 3) % 13];
        let sa = a.step(&actions).expect("step");
        let sb = b
            .step_each(&actions, &mut seen, |n, ps| {
                *n += 1;
                ps
            })
            .expect("step_each");
        for (x, y) in sa.iter().zip(&sb) {
            assert_eq!((x.step.reward, x.step.done, x.crashed), (y.step.reward, y.step.done, y.crashed), "step {t}");
            assert!(x.step.obs.rgb == y.step.obs.rgb, "frames differ at step {t}");
            assert_eq!(x.next_obs.is_some(), y.next_obs.is_some());
            if let (Some(nx), Some(ny)) = (&x.next_obs, &y.next_obs) {
                assert!(nx.rgb == ny.rgb, "the next episodes start differently at step {t}");
                resets += 1;
            }
        }
    }
    assert_eq!(seen, [60, 60], "each slot's context saw each of its steps");
    assert!(resets >= 4, "episodes were reset ({resets})");
    assert_eq!(a.episodes_started(), b.episodes_started());
}

#[test]
fn pool_step_each_restarts_a_killed_worker() {
    let mut pool = EnvPool::new(EnvConfig::default(), 2, 9).expect("pool");
    pool.reset_all().expect("reset");
    let victim = pool.envs()[0].worker_pid();
    unsafe { libc::kill(-(victim as i32), libc::SIGKILL) };
    let mut ctx = [(), ()];
    let mut crashed = false;
    for _ in 0..5 {
        let steps = pool.step_each(&[0, 0], &mut ctx, |_, ps| ps).expect("the pool survives a crash");
        assert!(!steps[1].crashed);
        if steps[0].crashed {
            crashed = true;
            assert!(steps[0].step.done && steps[0].next_obs.is_some());
            break;
        }
    }
    assert!(crashed, "slot 0 was reported as crashed");
    assert_eq!(pool.restarts(), 1);
    assert_ne!(pool.envs()[0].worker_pid(), victim);
    pool.step_each(&[1, 1], &mut ctx, |_, ps| ps).expect("steps after the restart");
    assert!(common::wait_group_gone(victim).is_empty());
}

#[test]
fn explore_policy_keeps_moving_around_the_level() {
    use slamdoom_doom::policy::{ExplorePolicy, Policy};
    let cfg =
        EnvConfig { god_mode: true, buffers: Buffers { depth: true, ..Buffers::default() }, ..EnvConfig::default() };
    let mut env = Env::new(cfg).expect("start");
    let mut policy = ExplorePolicy::new(env.action_set(), 1).expect("paper actions");
    let mut obs = env.reset(1).expect("reset");
    let (mut path, mut last) = (0.0, (obs.pose.x, obs.pose.y));
    let (mut min, mut max) = (last, last);
    let mut late_path = 0.0;
    for t in 0..600 {
        let s = env.step(policy.act(&obs)).expect("step");
        obs = s.obs;
        let p = (obs.pose.x, obs.pose.y);
        let d = (p.0 - last.0).hypot(p.1 - last.1);
        path += d;
        if t >= 300 {
            late_path += d;
        }
        last = p;
        min = (min.0.min(p.0), min.1.min(p.1));
        max = (max.0.max(p.0), max.1.max(p.1));
        assert!(!s.done, "god mode keeps the player alive");
    }
    let extent = (max.0 - min.0).max(max.1 - min.1);
    println!("explore: path {path:.0}, second half {late_path:.0}, extent {extent:.0}");
    assert!(path > 3000.0, "walked only {path:.0} units in 600 steps");
    assert!(late_path > 1000.0, "stopped making progress: {late_path:.0} units in the last 300 steps");
    assert!(extent > 400.0, "stayed in a {extent:.0}-unit box");
}

/// The two ways a deathmatch game ends are told apart: the time limit
/// (4,200 tics by default, 1,050 steps at frame skip 4) is a time-out, not a
/// death, and a death is not a time-out. Training bootstraps from the one
/// and not from the other, so both flags are checked against the engine.
#[test]
fn a_time_out_is_not_a_death_and_a_death_is_not_a_time_out() {
    let env = Env::new(deathmatch(Buffers::default())).expect("start");
    assert_eq!(env.info().episode_timeout, 4200, "deathmatch's own time limit");
    drop(env);
    // Invulnerable, with a 200-tic limit: 50 steps, then a time-out.
    let cfg = EnvConfig { god_mode: true, episode_timeout: Some(200), ..deathmatch(Buffers::default()) };
    let mut env = Env::new(cfg).expect("start");
    env.reset(4).expect("reset");
    let attack = env.action_set().index_of("attack").expect("attack");
    let mut steps = 0;
    let stats = loop {
        let s = env.step(attack).expect("step");
        steps += 1;
        assert!(steps <= 50, "the 200-tic limit passed without an end");
        if s.done {
            break s.stats.expect("stats at the end");
        }
    };
    assert_eq!(steps, 50);
    assert!(stats.timed_out && !stats.died, "{stats:?}");
    drop(env);
    // Standing still in the arena, the monsters kill the player well
    // before the limit.
    let mut env = Env::new(deathmatch(Buffers::default())).expect("start");
    env.reset(4).expect("reset");
    let stats = loop {
        let s = env.step(attack).expect("step");
        if s.done {
            break s.stats.expect("stats at the end");
        }
    };
    assert!(stats.died && !stats.timed_out, "{stats:?}");
    assert!(stats.steps < 1050, "died at step {}", stats.steps);
}
