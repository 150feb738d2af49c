//! Oracle maps against the real engine (ViZDoom in a worker process): walls
//! agree with the depth buffer, the arrow follows the engine's yaw, and the
//! visible objects land on their cells.

use slamdoom_core::pose::wrap_angle;
use slamdoom_core::{Intrinsics, Observation};
use slamdoom_doom::policy::{ExplorePolicy, Policy};
use slamdoom_doom::{Buffers, Env, EnvConfig};
use slamdoom_semmap::{EpisodeInfo, Layer, MapSource, OracleSource, RenderConfig, Renderer, SemanticMap};

fn start(buffers: Buffers, seed: u64) -> (Env, Observation, OracleSource) {
    let mut env = Env::new(EnvConfig { buffers, ..EnvConfig::default() }).expect("engine starts");
    let obs = env.reset(seed).expect("reset");
    let info = EpisodeInfo::from_observation(&obs).expect("sectors on the first observation");
    let mut oracle = OracleSource::new();
    oracle.reset(&info).expect("deathmatch has lines");
    (env, obs, oracle)
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Wall pixels of one frame back-projected through the true pose: the
/// distance of each to the nearest oracle wall.
fn wall_pixel_distances(obs: &Observation, map: &SemanticMap, k: &Intrinsics, out: &mut Vec<f64>) {
    let (Some(depth), Some(labels)) = (&obs.depth, &obs.labels_buffer) else { panic!("depth and labels enabled") };
    let w = obs.width;
    // Rows around the horizon (centre row 119.5): walls, not floor/ceiling.
    for v in 110..130 {
        for u in (0..w).step_by(2) {
            let (d, l) = (depth[v * w + u], labels[v * w + u]);
            if l != 0 || !(3..120).contains(&d) {
                continue;
            }
            let z = 7.20 * d as f64 + 5.0; // walls at 240 rows (docs/vizdoom-facts.md)
            let (forward, left, _) = k.back_project(u as f64, v as f64, z);
            let (x, y) = obs.pose.to_world(forward, left);
            out.push(map.walls.iter().map(|s| s.distance_to([x, y])).fold(f64::INFINITY, f64::min));
        }
    }
}

#[test]
fn oracle_walls_agree_with_depth_back_projected_through_the_true_pose() {
    let buffers = Buffers { depth: true, labels: true, sectors: true, objects: false };
    let (mut env, mut obs, mut oracle) = start(buffers, 1);
    assert_eq!(oracle.map().walls.len(), 88, "deathmatch: 88 blocking one-sided lines, no blocking steps");
    let e = oracle.map().extent;
    assert_eq!((e.min_x, e.min_y, e.max_x, e.max_y), (-256.0, -256.0, 1280.0, 1280.0));
    let mut policy = ExplorePolicy::new(env.action_set(), 1).expect("paper action set");
    let k = Intrinsics::vizdoom(obs.width, obs.height);
    let mut dists = Vec::new();
    let mut steps = 0;
    for _ in 0..100 {
        let map = oracle.update(&obs).expect("update");
        assert_eq!(map.agent, obs.pose);
        wall_pixel_distances(&obs, map, &k, &mut dists);
        let s = env.step(policy.act(&obs)).expect("step");
        steps += 1;
        if s.done {
            break;
        }
        obs = s.obs;
    }
    let n = dists.len();
    assert!(n > 2000, "too few wall pixels: {n}");
    let within8 = dists.iter().filter(|&&d| d < 8.0).count() as f64 / n as f64;
    let (median, p90) = (quantile(&mut dists, 0.5), quantile(&mut dists, 0.9));
    println!(
        "oracle walls vs back-projected depth: {n} wall pixels over {steps} steps, median {median:.2} units, \
         p90 {p90:.2}, {:.1}% within 8 units",
        100.0 * within8
    );
    assert!(median < 4.0, "median distance {median:.2} units");
    assert!(within8 > 0.75, "only {:.1}% within 8 units", 100.0 * within8);
}

/// The agent's pixels' mean offset from the centre of its pixel, as a world
/// angle (rows grow southward in the north-up view).
fn arrow_angle(r: &mut Renderer, map: &SemanticMap, img: &[u8]) -> f64 {
    let n = r.size();
    let (cx, cy) = r.pixel_of(map, map.agent.x, map.agent.y).expect("agent on the map");
    let (mut sx, mut sy, mut count) = (0.0, 0.0, 0);
    for (i, _) in img.iter().enumerate().filter(|&(_, &v)| v == Layer::Agent.grey()) {
        sx += (i % n) as f64 - cx as f64;
        sy += (i / n) as f64 - cy as f64;
        count += 1;
    }
    assert!(count >= 10, "the arrow has {count} pixels");
    (-sy).atan2(sx)
}

#[test]
fn arrow_follows_the_engine_yaw_through_a_quarter_turn() {
    let (mut env, mut obs, mut oracle) = start(Buffers { sectors: true, ..Buffers::default() }, 2);
    let left = env.action_set().index_of("turn_left").expect("turn_left");
    let mut r = Renderer::new(RenderConfig::agent()).expect("valid");
    let yaw0 = obs.pose.yaw;
    let map = oracle.update(&obs).expect("update").clone();
    let img = r.render_gray(&map);
    let a0 = arrow_angle(&mut r, &map, &img);
    let err0 = wrap_angle(a0 - yaw0).abs().to_degrees();
    assert!(err0 < 12.0, "start: arrow {:.1} deg, yaw {:.1} deg", a0.to_degrees(), yaw0.to_degrees());
    let mut turns = 0;
    while wrap_angle(obs.pose.yaw - yaw0).to_degrees() < 85.0 {
        assert!(turns < 12, "12 turn_left steps turned only {:.1} deg", wrap_angle(obs.pose.yaw - yaw0).to_degrees());
        obs = env.step(left).expect("turn").obs;
        turns += 1;
    }
    let turned = wrap_angle(obs.pose.yaw - yaw0).to_degrees();
    assert!(turned < 100.0, "turned {turned:.1} deg");
    let map = oracle.update(&obs).expect("update").clone();
    let img = r.render_gray(&map);
    let a1 = arrow_angle(&mut r, &map, &img);
    let err1 = wrap_angle(a1 - obs.pose.yaw).abs().to_degrees();
    let arrow_turn = wrap_angle(a1 - a0).to_degrees();
    println!(
        "turned {turned:.2} deg in {turns} turn_left steps ({:.2} deg/step); arrow {:.1} -> {:.1} deg (errors {err0:.1}, \
         {err1:.1} deg)",
        turned / turns as f64,
        a0.to_degrees(),
        a1.to_degrees()
    );
    assert!(err1 < 12.0, "after the turn: arrow {:.1} deg, yaw {:.1} deg", a1.to_degrees(), obs.pose.yaw.to_degrees());
    assert!(arrow_turn > 60.0 && arrow_turn < 120.0, "the arrow turned left by {arrow_turn:.1} deg");
    // The egocentric view keeps the arrow up whatever the yaw.
    let mut ego = Renderer::new(RenderConfig { egocentric: true, ..RenderConfig::agent() }).expect("valid");
    let img = ego.render_gray(&map);
    let up = arrow_angle(&mut ego, &map, &img);
    assert!(wrap_angle(up - std::f64::consts::FRAC_PI_2).abs().to_degrees() < 5.0, "ego arrow {:.1}", up.to_degrees());
}

#[test]
fn visible_objects_land_on_their_cells_in_their_grey() {
    let (mut env, mut obs, mut oracle) = start(Buffers { labels: true, sectors: true, ..Buffers::default() }, 3);
    let left = env.action_set().index_of("turn_left").expect("turn_left");
    let k = Intrinsics::vizdoom(obs.width, obs.height);
    let mut r = Renderer::new(RenderConfig::agent()).expect("valid");
    let (mut exact, mut covered, mut in_box, mut projected) = (0, 0, 0, 0);
    for _ in 0..27 {
        let map = oracle.update(&obs).expect("update");
        let buf = obs.labels_buffer.as_ref().expect("labels buffer");
        // Every classified label whose value reaches the buffer is on the map.
        for l in obs.labels.iter().filter(|l| l.class.is_some() && buf.contains(&l.value)) {
            let (x, y) = (l.position[0] as f64, l.position[1] as f64);
            assert!(map.objects.iter().any(|o| Some(o.class) == l.class && o.x == x && o.y == y), "{} missing", l.name);
            // The world position projects into the label's box (horizontally).
            let (f, lt) = obs.pose.to_local(x, y);
            if let Some((u, _)) = k.project(f, lt, 0.0) {
                projected += 1;
                let [bx, _, bw, _] = l.bbox.map(f64::from);
                in_box += usize::from(u >= bx - 6.0 && u <= bx + bw + 6.0);
            }
        }
        assert!(map.objects.len() <= obs.labels.len());
        let img = r.render_gray(map);
        for o in &map.objects {
            let (c, row) = r.pixel_of(map, o.x, o.y).expect("objects lie inside the level");
            let v = img[row * r.size() + c];
            let want = Layer::Object(o.class).grey();
            if v == want {
                exact += 1;
            } else {
                // Only a layer drawn later (brighter) may cover it.
                assert!(v > want && Layer::from_grey(v).is_some(), "{:?} at ({c},{row}) shows {v}", o.class);
                covered += 1;
            }
        }
        obs = env.step(left).expect("turn").obs;
    }
    println!(
        "objects: {exact} on their cell, {covered} under a later layer; {in_box} of {projected} labels project into \
         their box"
    );
    assert!(exact >= 20, "a full turn shows objects: {exact} drawn");
    assert!(covered * 5 <= exact, "{covered} covered vs {exact} exact");
    assert!(in_box * 10 >= projected * 8, "label positions are world positions: {in_box} of {projected} in box");
}
