//! The SLAM evaluation without the CLI (no libtorch needed):
//! `cargo run --release -p slamdoom-eval --example eval -- STEPS SEED [PNG] [--no-hint] [--verbose]
//! [--no-scan] [--no-manhattan] [--no-loops] [--loop-gate U] [--loop-inliers N] [--loop-every F]
//! [--loop-wall-check U (0: off)] [--loop-visit-ratio R (0: off)] [--db-dist U] [--db-turn DEG] [--physics | --no-physics] [--scan-momentum S] [--refine-tracked [--tracked-gain G]]
//! [--kf-min N] [--kf-ratio R] [--yaw-sigma DEG] [--min-th T] [--orb-features N] [--wide-radius PX]
//! [--alias-check | --no-alias-check] [--alias-keep R] [--alias-gap F] [--alias-min-step U] [--alias-free MARGIN] [--alias-inliers] [--alias-resolve (keep 0.9)] [--alias-no-veto]
//! [--recall [--recall-dist U] [--recall-turn DEG] [--recall-gap N]] [--byte-depth] [--inline-loops] [--manhattan-streak N (0: off)]
//! [--no-wall-loops] [--wall-min-path U] [--wall-window U] [--wall-search U] [--wall-ratio R] [--wall-overlap F] [--wall-every F]
//! [--still [--still-same F]] [--scan-retry] [--no-lost-physics] [--manhattan-measured] [--manhattan-gain G] [--scan-yaw-sigma DEG]
//! [--no-physics-blend] [--blend-weight W] [--blend-gate U] [--blend-scan-weight W] [--no-floor-depth] [--scan-max-turn DEG] [--no-scan-max-turn]
//! [--collide-lost | --collide-all | --no-collide] [--collide-shrink U] [--scan-max-shift U] [--scan-min-matches N] [--scan-min-support N (0: off)] [--veto-gap U [--veto-inliers N]]
//! [--hint-yaw | --no-hint-yaw] [--scan-reach MARGIN [--reach-per-step U] | --no-scan-reach]
//! [--check-rebuilt | --no-check-rebuilt] [--rebuilt-search U (0: off)]`
//! prints the report as JSON.
//!
//! Every tuning flag here sets a `TrackerConfig` field, which
//! `slamdoom slam eval --config FILE` also reads from TOML; what only this
//! example does is the per-step trace of `--verbose` and a run without
//! building the CLI (which links libtorch).

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let steps = args.first().map(|s| s.parse()).transpose()?.unwrap_or(300);
    let seed = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let png = args.get(2).filter(|a| !a.starts_with("--")).map(std::path::PathBuf::from);
    let use_hint = !args.iter().any(|a| a == "--no-hint");
    let flag = |name: &str| {
        args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse::<f64>().ok())
    };
    let mut cfg = slamdoom_eval::slam::EvalConfig { steps, seed, png, use_hint, ..Default::default() };
    if let Some(v) = flag("--kf-min") {
        cfg.tracker.keyframe_min_inliers = v as usize;
    }
    if let Some(v) = flag("--kf-ratio") {
        cfg.tracker.keyframe_ratio = v;
    }
    if let Some(v) = flag("--yaw-sigma") {
        cfg.tracker.yaw_prior_sigma_deg = v;
    }
    if let Some(v) = flag("--min-th") {
        cfg.tracker.orb.min_threshold = v as u8;
    }
    if let Some(v) = flag("--wide-radius") {
        cfg.tracker.wide_radius = v;
    }
    if let Some(v) = flag("--orb-features") {
        cfg.tracker.orb.n_features = v as usize;
    }
    if let Some(v) = flag("--manhattan-streak")
        && let Some(sc) = cfg.tracker.scan.as_mut()
    {
        sc.manhattan_streak = v as u32;
    }
    if args.iter().any(|a| a == "--inline-loops") {
        cfg.tracker.loop_thread = false;
    }
    if args.iter().any(|a| a == "--byte-depth") {
        cfg.tracker.plane_depth = false;
    }
    if args.iter().any(|a| a == "--no-physics-blend") {
        cfg.tracker.physics_blend = None;
    }
    if let Some(pb) = cfg.tracker.physics_blend.as_mut() {
        if let Some(w) = flag("--blend-weight") {
            pb.weight = w;
        }
        if let Some(g) = flag("--blend-gate") {
            pb.gate = g;
        }
        if let Some(w) = flag("--blend-scan-weight") {
            pb.scan_weight = w;
        }
    }
    if args.iter().any(|a| a == "--no-floor-depth") {
        cfg.tracker.floor_depth = false;
    }
    if args.iter().any(|a| a == "--no-lost-physics") {
        cfg.tracker.lost_physics = false;
    }
    if args.iter().any(|a| a == "--no-physics") {
        cfg.tracker.doom_physics = false;
    }
    if args.iter().any(|a| a == "--physics") {
        cfg.tracker.doom_physics = true;
    }
    if let Some(v) = flag("--scan-momentum") {
        cfg.tracker.scan_momentum_share = v;
    }
    if args.iter().any(|a| a == "--alias-check") {
        cfg.tracker.alias_check = Some(slamdoom_slam::track::AliasCheck::default());
    }
    if args.iter().any(|a| a == "--no-alias-check") {
        cfg.tracker.alias_check = None;
    }
    if let Some(ac) = cfg.tracker.alias_check.as_mut() {
        if args.iter().any(|a| a == "--alias-resolve") {
            // The first version: the physics' prediction solved afresh.
            *ac = slamdoom_slam::track::AliasCheck {
                fixed: false,
                wall_veto: false,
                keep_ratio: 0.9,
                free_path: None,
                ..*ac
            };
        }
        if let Some(v) = flag("--alias-keep") {
            ac.keep_ratio = v;
        }
        if let Some(v) = flag("--alias-gap") {
            ac.gap_fraction = v;
        }
        if let Some(v) = flag("--alias-free") {
            ac.free_path = Some(v);
        }
        if args.iter().any(|a| a == "--alias-inliers") {
            // Judged by the inlier ratio alone, as before the free path.
            ac.free_path = None;
        }
        if let Some(v) = flag("--alias-min-step") {
            ac.min_step = v;
        }
        if args.iter().any(|a| a == "--alias-no-veto") {
            ac.wall_veto = false;
        }
    }
    if args.iter().any(|a| a == "--recall") {
        cfg.tracker.recall = Some(slamdoom_slam::track::RecallConfig::default());
    }
    if let Some(rc) = cfg.tracker.recall.as_mut() {
        if let Some(v) = flag("--recall-dist") {
            rc.max_distance = v;
        }
        if let Some(v) = flag("--recall-turn") {
            rc.max_turn_deg = v;
        }
        if let Some(v) = flag("--recall-gap") {
            rc.min_node_gap = v as usize;
        }
    }
    if args.iter().any(|a| a == "--still") {
        cfg.tracker.still = Some(slamdoom_slam::track::StillCheck::default());
    }
    if let Some(sc) = cfg.tracker.still.as_mut()
        && let Some(v) = flag("--still-same")
    {
        sc.min_same = v;
    }
    if args.iter().any(|a| a == "--no-wall-loops") {
        cfg.tracker.wall_loops = None;
    }
    if let Some(wc) = cfg.tracker.wall_loops.as_mut() {
        if let Some(v) = flag("--wall-min-path") {
            wc.min_path = v;
        }
        if let Some(v) = flag("--wall-window") {
            wc.window_path = v;
        }
        if let Some(v) = flag("--wall-search") {
            wc.search = v;
        }
        if let Some(v) = flag("--wall-ratio") {
            wc.min_peak_ratio = v;
        }
        if let Some(v) = flag("--wall-overlap") {
            wc.min_overlap = v;
        }
        if let Some(v) = flag("--wall-every") {
            wc.every_frames = v as u32;
        }
    }
    if args.iter().any(|a| a == "--no-loops") {
        cfg.tracker.loops = None;
    }
    if let Some(lc) = cfg.tracker.loops.as_mut() {
        if let Some(v) = flag("--loop-gate") {
            lc.max_correction = v;
        }
        if let Some(v) = flag("--loop-wall-check") {
            lc.wall_check = (v > 0.0).then_some(v);
        }
        if let Some(v) = flag("--loop-visit-ratio") {
            lc.visit_ratio = (v > 0.0).then_some(v);
        }
        if let Some(v) = flag("--loop-inliers") {
            lc.min_inliers = v as usize;
        }
        if let Some(v) = flag("--loop-every") {
            lc.every_frames = v as u32;
        }
    }
    if let Some(rc) = cfg.tracker.reloc.as_mut() {
        if let Some(v) = flag("--db-dist") {
            rc.min_distance = v;
        }
        if let Some(v) = flag("--db-turn") {
            rc.min_turn_deg = v;
        }
    }
    if args.iter().any(|a| a == "--no-scan") {
        cfg.tracker.scan = None;
    }
    if let Some(sc) = cfg.tracker.scan.as_mut() {
        sc.manhattan = !args.iter().any(|a| a == "--no-manhattan");
        if let Some(y) = flag("--scan-yaw-sigma") {
            sc.tracked_prior.1 = y;
            sc.predicted_prior.1 = y;
        }
        if let Some(g) = flag("--manhattan-gain") {
            sc.manhattan_gain = g;
        }
        if args.iter().any(|a| a == "--manhattan-measured") {
            sc.manhattan_frame_deg = None;
        }
        sc.refine_tracked = args.iter().any(|a| a == "--refine-tracked");
        sc.retry_from_last = args.iter().any(|a| a == "--scan-retry");
        if let Some(g) = flag("--tracked-gain") {
            sc.tracked_gain = g;
        }
    }
    if let (Some(sc), Some(v)) = (cfg.tracker.scan.as_mut(), flag("--scan-max-turn")) {
        sc.max_turn_deg = Some(v);
    }
    if let (Some(sc), true) = (cfg.tracker.scan.as_mut(), args.iter().any(|a| a == "--no-scan-max-turn")) {
        sc.max_turn_deg = None;
    }
    let has = |name: &str| args.iter().any(|a| a == name);
    if has("--collide-lost") || has("--collide-all") {
        cfg.tracker.collide = Some(slamdoom_slam::track::Collide {
            everywhere: has("--collide-all"),
            ..cfg.tracker.collide.unwrap_or_default()
        });
    }
    if let (Some(sc), Some(v)) = (cfg.tracker.scan.as_mut(), flag("--scan-min-support")) {
        sc.min_support = (v > 0.0).then_some(v);
    }
    if let (Some(sc), Some(v)) = (cfg.tracker.scan.as_mut(), flag("--scan-min-matches")) {
        sc.min_matches = v as usize;
    }
    if let (Some(sc), Some(v)) = (cfg.tracker.scan.as_mut(), flag("--scan-max-shift")) {
        sc.max_shift = Some(v);
    }
    if let Some(g) = flag("--veto-gap") {
        cfg.tracker.physics_veto = Some(slamdoom_slam::track::PhysicsVeto {
            gap: g,
            max_inliers: flag("--veto-inliers").map_or(40, |v| v as usize),
        });
    }
    if has("--hint-yaw") {
        cfg.tracker.hint_yaw = true;
    }
    if has("--no-hint-yaw") {
        cfg.tracker.hint_yaw = false;
    }
    if has("--no-collide") {
        cfg.tracker.collide = None;
    }
    if let (Some(c), Some(v)) = (cfg.tracker.collide.as_mut(), flag("--collide-shrink")) {
        c.shrink = v;
    }
    if let Some(m) = flag("--scan-reach") {
        cfg.tracker.scan_reach = Some(slamdoom_slam::track::ScanReach {
            margin: m,
            per_step: flag("--reach-per-step").unwrap_or(slamdoom_slam::track::ScanReach::default().per_step),
        });
    }
    if has("--no-scan-reach") {
        cfg.tracker.scan_reach = None;
    }
    if has("--check-rebuilt") {
        cfg.tracker.check_rebuilt_map = true;
    }
    if has("--no-check-rebuilt") {
        cfg.tracker.check_rebuilt_map = false;
    }
    if let Some(v) = flag("--rebuilt-search") {
        cfg.tracker.rebuilt_search = v;
    }
    let verbose = args.iter().any(|a| a == "--verbose");
    let rep = slamdoom_eval::slam::run_with(&cfg, |step, r, o| {
        if verbose {
            let err = (r.estimate.x - r.truth.x).hypot(r.estimate.y - r.truth.y);
            let yaw = slamdoom_core::pose::wrap_angle(r.estimate.yaw - r.truth.yaw).to_degrees();
            eprintln!(
                "{step} err {err:.1} yaw {yaw:.2} tyaw {:.3} truth {:.1},{:.1} est {:.1},{:.1} {:?} feats {} depth {} matches {} inliers {} kf {} scan {}/{} {} loop {} {:.1} pending {:?} refused {:?} wall {:?} alias {:?} still {} collided {} blockers {} reach {} moved {:?} searched {} phys {:?} ms {:.1}",
                r.truth.yaw.to_degrees(),
                r.truth.x,
                r.truth.y,
                r.estimate.x,
                r.estimate.y,
                o.state,
                o.features,
                o.with_depth,
                o.matches,
                o.inliers,
                o.keyframe,
                o.scan_matches,
                o.scan_points,
                o.scan_accepted,
                o.loop_closed,
                o.loop_correction,
                o.loop_pending,
                o.loop_refused,
                o.wall_loop,
                o.alias,
                o.still,
                o.collided,
                o.blockers,
                o.out_of_reach,
                o.rebuilt_moved,
                o.rebuilt_searched,
                o.physics_step.map(|d| format!("{:.1},{:.1}", d[0], d[1])).unwrap_or_default(),
                o.total_ms
            );
        }
    })?;
    println!("{}", serde_json::to_string_pretty(&rep)?);
    Ok(())
}
