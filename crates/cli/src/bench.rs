//! `slamdoom bench ...`: speed measurements that print one JSON object.

use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use slamdoom_doom::policy::Rng;
use slamdoom_doom::{Buffers, Env, EnvConfig, EnvPool, PythonEnv};

/// What to benchmark.
#[derive(Subcommand, Debug)]
pub enum BenchCmd {
    /// Environment steps/s of real training (acting, replay, one update per
    /// 4 steps) after a short warm-up, on a config.
    Train {
        /// Experiment config.
        #[arg(long)]
        config: std::path::PathBuf,
        /// Environment steps in all (warm-up included).
        #[arg(long, default_value_t = 2500)]
        steps: u64,
        /// Steps of random play before learning starts.
        #[arg(long, default_value_t = 1000)]
        warmup: u64,
        /// Alternating rounds of reference and trainer; the best round of
        /// each is compared (the machine's speed drifts between runs).
        #[arg(long, default_value_t = 2)]
        rounds: usize,
        /// Override the config's `learner.precision` (f32, bf16 or auto).
        #[arg(long)]
        precision: Option<String>,
        /// Print the report as JSON (otherwise `key: value` lines).
        #[arg(long)]
        json: bool,
    },
    /// Median ms of one DQN update (batch 32; Nature and dueling heads) and of
    /// batch-1 inference, on synthetic u8 states, next to the same work in
    /// PyTorch measured in the same call.
    Learner {
        /// Timed iterations of each (after 5 warm-up ones).
        #[arg(long, default_value_t = 50)]
        iters: usize,
        /// Torch intra-op threads (default: all cores).
        #[arg(long)]
        threads: Option<i32>,
        /// Input planes (4 = FPV stack, as the reference measurement).
        #[arg(long, default_value_t = 4)]
        in_channels: usize,
        /// Print the report as JSON (otherwise `key: value` lines).
        #[arg(long)]
        json: bool,
    },
    /// Engine steps/s: pure-Python ViZDoom loop vs Rust `Env` vs `EnvPool`.
    Env {
        /// Steps per measurement.
        #[arg(long, default_value_t = 2000)]
        steps: usize,
        /// Workers in the pool.
        #[arg(long, default_value_t = 2)]
        workers: usize,
        /// Scenario.
        #[arg(long, default_value = "deathmatch")]
        scenario: String,
        /// Read only the screen (no depth, labels, objects, sectors).
        #[arg(long)]
        fpv_only: bool,
        /// Print JSON (the only output format; kept for symmetry with other benches).
        #[arg(long)]
        json: bool,
    },
    /// The detector network's cost: multiply-adds per pass, median ms of an
    /// inference pass (one image, and the flip test's two) on one core and
    /// of a training step (forward, backward, AdamW; batch 16 of 160x120
    /// crops) and of the AdamW step alone (fused, and libtorch's), next to
    /// the same convolutions in PyTorch and the CPU's matrix-multiply rate
    /// measured in the same call, and what the speed targets (8 ms a
    /// detection, 30 min of training) would need.
    Detector {
        /// Checkpoint to time (default: a fresh network of `slamdoom detect
        /// train`'s default config; speed does not depend on the weights).
        #[arg(long)]
        model: Option<std::path::PathBuf>,
        /// Timed passes of each kind (a third of them for training steps).
        #[arg(long, default_value_t = 30)]
        iters: usize,
        /// Torch threads for inference (the target is for one core).
        #[arg(long, default_value_t = 1)]
        threads: i32,
        /// Torch threads for training steps (default: all cores, as
        /// `slamdoom detect train` uses).
        #[arg(long)]
        train_threads: Option<i32>,
        /// Alternating rounds of reference and Rust; the best round of each
        /// is compared (the machine's speed drifts).
        #[arg(long, default_value_t = 2)]
        rounds: usize,
        /// Arithmetic of both sides: f32, bf16 (mixed) or auto (bf16 on a
        /// CPU with native bf16).
        #[arg(long, default_value = "auto", value_parser = crate::detect_cmd::parse_precision)]
        precision: slamdoom_core::Precision,
        /// A detection is one pass, as `detect eval --no-flip-test` runs it
        /// (default: the flip test's two).
        #[arg(long)]
        no_flip_test: bool,
        /// Print the report as JSON (otherwise `key: value` lines).
        #[arg(long)]
        json: bool,
    },
    /// The reconstructed map source (detector, tracker, fusion, incremental
    /// projection, rendering) for several games at once, each on its own
    /// thread beside its engine as training runs them: images/s over all
    /// games and per-stage median ms.
    Perception {
        /// Frames per game.
        #[arg(long, default_value_t = 500)]
        steps: usize,
        /// Games in parallel.
        #[arg(long, default_value_t = 2)]
        games: usize,
        /// Detector checkpoint directory.
        #[arg(long, default_value = "models/detector")]
        detector: std::path::PathBuf,
        /// Scenario.
        #[arg(long, default_value = "deathmatch")]
        scenario: String,
        /// Print JSON (the only output format).
        #[arg(long)]
        json: bool,
    },
    /// Median ms of ORB extraction (the SLAM's features) per frame on frames
    /// the explore policy plays, next to OpenCV's ORB on the same frames in
    /// the same call when the venv's Python imports `cv2` (not part of the
    /// venv: `pip install --target DIR opencv-python-headless`, then
    /// `PYTHONPATH=DIR`).
    Orb {
        /// Frames to play and time.
        #[arg(long, default_value_t = 200)]
        frames: usize,
        /// Episode seed of the explore policy.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scenario.
        #[arg(long, default_value = "deathmatch")]
        scenario: String,
        /// Print JSON (the only output format; kept for symmetry with other benches).
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: BenchCmd) -> Result<()> {
    let (report, json) = match cmd {
        BenchCmd::Learner { iters, threads, in_channels, json } => (bench_learner(iters, threads, in_channels)?, json),
        BenchCmd::Train { config, steps, warmup, rounds, precision, json } => {
            (bench_train(&config, steps, warmup, rounds, precision.as_deref())?, json)
        }
        BenchCmd::Env { steps, workers, scenario, fpv_only, json } => {
            (bench_env(steps, workers, &scenario, fpv_only)?, json)
        }
        BenchCmd::Orb { frames, seed, scenario, json } => (bench_orb(frames, seed, &scenario)?, json),
        BenchCmd::Perception { steps, games, detector, scenario, json } => {
            (crate::perception_cmd::bench(steps, games, &detector, &scenario)?, json)
        }
        BenchCmd::Detector { model, iters, threads, train_threads, rounds, precision, no_flip_test, json } => {
            let cores = std::thread::available_parallelism().map(|n| n.get() as i32).unwrap_or(1);
            let report = crate::bench_detect::run(crate::bench_detect::DetectorBench {
                model,
                iters: iters.max(1),
                threads: threads.max(1),
                train_threads: train_threads.unwrap_or(cores).max(1),
                rounds,
                precision,
                flip_test: !no_flip_test,
            });
            (report?, json)
        }
    };
    crate::report::print(&report, json)
}

fn bench_orb(n: usize, seed: u64, scenario: &str) -> Result<serde_json::Value> {
    use slamdoom_doom::policy::{ExplorePolicy, Policy};
    use slamdoom_slam::orb_bench;
    if n == 0 {
        bail!("--frames must be at least 1");
    }
    let py = PythonEnv::locate()?;
    // The explore policy steers by the depth buffer.
    let buffers = Buffers { depth: true, labels: false, objects: false, sectors: false };
    let cfg = EnvConfig { scenario: scenario.into(), buffers, ..EnvConfig::default() };
    let mut env = Env::with_python(cfg, &py)?;
    let set = env.action_set().clone();
    let mut policy = ExplorePolicy::new(&set, seed).context("the scenario has no actions the explore policy uses")?;
    eprintln!("[bench orb] playing {n} frames of {scenario} (explore policy, seed {seed})");
    let mut obs = env.reset(seed)?;
    let mut frames = Vec::with_capacity(n);
    let mut episode = 0;
    while frames.len() < n {
        let mut gray = Vec::new();
        slamdoom_core::image::rgb_to_gray(&obs.rgb, &mut gray);
        frames.push((gray, obs.width, obs.height));
        let s = env.step(policy.act(&obs))?;
        obs = if s.done {
            episode += 1;
            policy.reset();
            env.reset(seed + episode)?
        } else {
            s.obs
        };
    }
    drop(env);
    eprintln!("[bench orb] timing the extractor, {} passes", orb_bench::ROUNDS);
    let ours = orb_bench::time_extraction(&frames, Default::default()).context("no frames")?;
    // OpenCV reads the same grey pixels from PNG files.
    let dir = std::env::temp_dir().join(format!("slamdoom-bench-orb-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut paths = Vec::with_capacity(frames.len());
    for (i, (g, w, h)) in frames.iter().enumerate() {
        let p = dir.join(format!("{i:05}.png"));
        image::GrayImage::from_raw(*w as u32, *h as u32, g.clone())
            .context("a frame of the wrong size")?
            .save(&p)
            .with_context(|| format!("writing {}", p.display()))?;
        paths.push(p);
    }
    eprintln!("[bench orb] timing OpenCV's ORB on the same frames");
    let theirs = orb_bench::opencv_reference(&py.python, &paths);
    let _ = std::fs::remove_dir_all(&dir);
    let mut j = orb_bench::report(&ours, theirs);
    j["scenario"] = scenario.into();
    j["seed"] = seed.into();
    Ok(j)
}

fn bench_env(steps: usize, workers: usize, scenario: &str, fpv_only: bool) -> Result<serde_json::Value> {
    let py = PythonEnv::locate()?;
    let buffers = if fpv_only { Buffers::default() } else { Buffers::all() };
    let cfg = EnvConfig { scenario: scenario.into(), buffers, ..EnvConfig::default() };
    // (a) The reference: the same engine settings and reads, in one Python
    // process, no pipes. It is the worker script itself in --bench mode.
    let env = Env::with_python(cfg.clone(), &py)?;
    let actions = env.action_set().vectors();
    let init = serde_json::json!({
        "scenario_path": env.info().scenario_path,
        "resolution": format!("RES_{}X{}", cfg.width, cfg.height),
        "frame_skip": cfg.frame_skip,
        "depth": buffers.depth, "labels": buffers.labels, "objects": buffers.objects, "sectors": buffers.sectors,
        "buttons": env.action_set().buttons, "actions": actions,
    });
    drop(env);
    // Three alternating rounds of (a), (b), (c); medians reported, so that
    // a noisy moment of the machine does not favour one side.
    let (mut py_sps, mut rs_sps, mut pl_sps) = (Vec::new(), Vec::new(), Vec::new());
    for round in 1..=ROUNDS {
        eprintln!(
            "[bench env] round {round}/{ROUNDS}: python reference, rust Env, pool of {workers}; {steps} steps each"
        );
        py_sps.push(python_reference(&py, &init, steps)?);
        rs_sps.push(rust_env(&cfg, &py, steps)?);
        pl_sps.push(rust_pool(&cfg, workers, steps)?);
    }
    let (python_sps, rust_sps, pool_sps) = (median(&mut py_sps), median(&mut rs_sps), median(&mut pl_sps));
    let j = serde_json::json!({
        "scenario": scenario,
        "steps": steps,
        "workers": workers,
        "buffers": if fpv_only { "screen" } else { "screen+depth+labels+objects+sectors" },
        "python_sps": round2(python_sps),
        "rust_sps": round2(rust_sps),
        "pool_sps": round2(pool_sps),
        "ratio_rust_vs_python": round3(rust_sps / python_sps),
        "pool_speedup": round3(pool_sps / rust_sps),
    });
    Ok(j)
}

const ROUNDS: usize = 3;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// (a) The same engine settings, actions and reads in one Python process, no
/// pipes: the worker script itself in `--bench` mode.
fn python_reference(py: &PythonEnv, init: &serde_json::Value, steps: usize) -> Result<f64> {
    let out = Command::new(&py.python)
        .arg("-c")
        .arg(slamdoom_doom::WORKER_SOURCE)
        .arg("--bench")
        .arg(init.to_string())
        .arg(steps.to_string())
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()
        .context("running the Python reference loop")?;
    if !out.status.success() {
        bail!("the Python reference loop failed ({})", out.status);
    }
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).context("reference output")?;
    j["sps"].as_f64().context("reference sps")
}

/// (b) The Rust `Env`, one worker; the same action stream and episode seeds
/// as the reference.
fn rust_env(cfg: &EnvConfig, py: &PythonEnv, steps: usize) -> Result<f64> {
    let mut env = Env::with_python(cfg.clone(), py)?;
    let n = env.num_actions();
    let mut rng = Rng::new(0);
    let t0 = Instant::now();
    env.reset(1)?;
    for _ in 0..steps {
        let s = env.step(rng.below(n))?;
        if s.done {
            env.reset(rng.next_u64())?;
        }
    }
    Ok(steps as f64 / t0.elapsed().as_secs_f64())
}

/// (c) The pool: `steps` environment steps in all.
fn rust_pool(cfg: &EnvConfig, workers: usize, steps: usize) -> Result<f64> {
    let mut pool = EnvPool::new(cfg.clone(), workers, 1)?;
    let n = pool.num_actions();
    let mut rng = Rng::new(0);
    pool.reset_all()?;
    let rounds = steps.div_ceil(workers);
    let mut acts = vec![0; workers];
    let t0 = Instant::now();
    for _ in 0..rounds {
        acts.iter_mut().for_each(|a| *a = rng.below(n));
        pool.step(&acts)?;
    }
    Ok((rounds * workers) as f64 / t0.elapsed().as_secs_f64())
}

fn round2(x: f64) -> f64 {
    (x * 100.0).round() / 100.0
}
/// `x` rounded to 3 decimals, for JSON reports.
pub(crate) fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

fn bench_learner(iters: usize, threads: Option<i32>, c: usize) -> Result<serde_json::Value> {
    use slamdoom_agent::learner::{Learner, LearnerConfig, Precision, cpu_has_native_bf16};
    use slamdoom_agent::replay::Batch;
    let cores = std::thread::available_parallelism().map(|n| n.get() as i32).unwrap_or(1);
    let threads = threads.unwrap_or(cores);
    tch::set_num_threads(threads);
    let n = 32;
    let sb = c * 84 * 84;
    let mut rng = Rng::new(5);
    let mut bytes = |len: usize| (0..len).map(|_| rng.below(256) as u8).collect::<Vec<u8>>();
    let batch = Batch {
        states: bytes(n * sb),
        next_states: bytes(n * sb),
        actions: (0..n).map(|i| (i % 13) as i64).collect(),
        returns: vec![0.5; n],
        discounts: vec![0.99; n],
        weights: vec![1.0; n],
        slots: (0..n).collect(),
    };
    let time_update = |dueling: bool, precision: Precision| -> Result<f64> {
        let cfg = LearnerConfig { dueling, precision, ..Default::default() };
        let mut l = Learner::new(cfg, c, 13, tch::Device::Cpu)?;
        let mut v = Vec::new();
        for i in 0..iters + 5 {
            let t0 = Instant::now();
            l.update(&batch)?;
            if i >= 5 {
                v.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
        Ok(median(&mut v))
    };
    let time_infer = || -> Result<f64> {
        let l = Learner::new(LearnerConfig::default(), c, 13, tch::Device::Cpu)?;
        let one = &batch.states[..sb];
        let mut v = Vec::new();
        for i in 0..iters * 4 + 5 {
            let t0 = Instant::now();
            let _ = l.greedy(one, 1);
            if i >= 5 {
                v.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
        Ok(median(&mut v))
    };
    // Alternating rounds of (PyTorch reference, Rust); the best of
    // the rounds for each side: slow moments of a shared machine (measured:
    // the same update 65-100 ms minutes apart) hit both, and the minimum is
    // the uncontended speed.
    const LEARNER_ROUNDS: usize = 4;
    let py = PythonEnv::locate()?;
    let (mut rs, mut pt) = ([f64::INFINITY; 3], [f64::INFINITY; 3]);
    // Mixed precision where the CPU computes bf16 natively (else it is slow
    // emulation, not worth a figure).
    let bf16 = cpu_has_native_bf16();
    let (mut rs_bf16, mut pt_bf16) = ([f64::INFINITY; 2], [f64::INFINITY; 2]);
    for round in 1..=LEARNER_ROUNDS {
        eprintln!("[bench learner] round {round}/{LEARNER_ROUNDS}: PyTorch reference, then Rust");
        let r = pytorch_learner_reference(&py, threads, c, iters, bf16)?;
        for (k, key) in ["train_ms_nature", "train_ms_dueling", "infer_ms"].iter().enumerate() {
            pt[k] = pt[k].min(r[key].as_f64().context("reference output")?);
        }
        if bf16 {
            for (k, key) in ["train_ms_nature_bf16", "train_ms_dueling_bf16"].iter().enumerate() {
                pt_bf16[k] = pt_bf16[k].min(r[key].as_f64().context("reference output")?);
            }
        }
        let now = [time_update(false, Precision::F32)?, time_update(true, Precision::F32)?, time_infer()?];
        for k in 0..3 {
            rs[k] = rs[k].min(now[k]);
        }
        if bf16 {
            rs_bf16[0] = rs_bf16[0].min(time_update(false, Precision::Bf16)?);
            rs_bf16[1] = rs_bf16[1].min(time_update(true, Precision::Bf16)?);
        }
    }
    let mut j = serde_json::json!({
        "device": "cpu",
        "threads": threads,
        "in_channels": c,
        "batch": n,
        "train_ms_nature": round3(rs[0]),
        "train_ms_dueling": round3(rs[1]),
        "infer_ms": round3(rs[2]),
        "pytorch_ms": {"train_nature": round3(pt[0]), "train_dueling": round3(pt[1]), "infer": round3(pt[2])},
        "ratio_vs_pytorch": {
            "train_nature": round3(rs[0] / pt[0]),
            "train_dueling": round3(rs[1] / pt[1]),
            "infer": round3(rs[2] / pt[2]),
        },
        "cpu_native_bf16": bf16,
    });
    if bf16 {
        // Same update with `learner.precision = "bf16"`, against PyTorch's
        // autocast bf16 (and, as `*_bf16_vs_f32`, its plain f32 update).
        j["train_ms_nature_bf16"] = round3(rs_bf16[0]).into();
        j["train_ms_dueling_bf16"] = round3(rs_bf16[1]).into();
        j["pytorch_ms"]["train_nature_bf16"] = round3(pt_bf16[0]).into();
        j["pytorch_ms"]["train_dueling_bf16"] = round3(pt_bf16[1]).into();
        j["ratio_vs_pytorch"]["train_nature_bf16"] = round3(rs_bf16[0] / pt_bf16[0]).into();
        j["ratio_vs_pytorch"]["train_dueling_bf16"] = round3(rs_bf16[1] / pt_bf16[1]).into();
        j["ratio_vs_pytorch"]["train_nature_bf16_vs_f32"] = round3(rs_bf16[0] / pt[0]).into();
        j["ratio_vs_pytorch"]["train_dueling_bf16_vs_f32"] = round3(rs_bf16[1] / pt[1]).into();
    }
    Ok(j)
}

/// The same update and inference in PyTorch (the venv's torch wheel, the
/// libtorch tch links), run in this call: `reference/learner.py`.
fn pytorch_learner_reference(
    py: &PythonEnv,
    threads: i32,
    c: usize,
    iters: usize,
    bf16: bool,
) -> Result<serde_json::Value> {
    let mode = if bf16 { "bf16" } else { "f32" };
    let out = Command::new(&py.python)
        .arg("-c")
        .arg(include_str!("reference/learner.py"))
        .args([threads.to_string(), c.to_string(), iters.to_string(), mode.to_string()])
        .stdin(Stdio::null())
        .output()
        .context("running the PyTorch reference")?;
    if !out.status.success() {
        bail!("the PyTorch reference failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr));
    }
    serde_json::from_slice(&out.stdout).context("parsing the PyTorch reference's output")
}

/// `slamdoom bench train`: the reference first (a CleanRL-style PyTorch DQN
/// loop on the same scenario, resolution, frame skip and actions, one game,
/// `reference/dqn_loop.py`), then the real trainer on the config; both
/// report env steps/s from their first update to the end.
fn bench_train(
    config: &std::path::Path,
    steps: u64,
    warmup: u64,
    rounds: usize,
    precision: Option<&str>,
) -> Result<serde_json::Value> {
    let mut cfg = crate::config::Config::load(config)?;
    if let Some(p) = precision {
        cfg.learner.precision = serde_json::from_value(serde_json::Value::String(p.into()))
            .map_err(|_| anyhow::anyhow!("--precision {p}: expected f32, bf16 or auto"))?;
    }
    cfg.train.total_steps = steps;
    cfg.train.learning_starts = warmup;
    cfg.train.eval_every = 0;
    cfg.train.checkpoint_every = u64::MAX / 2;
    cfg.replay.capacity = cfg.replay.capacity.min(50_000);
    let dir = std::env::temp_dir().join(format!("slamdoom-bench-train-{}", std::process::id()));
    tch::set_num_threads(crate::train::torch_threads(&cfg));
    let py = PythonEnv::locate()?;
    let env_cfg = cfg.env_config();
    let actions = Env::with_python(env_cfg.clone(), &py)?.action_set().vectors();
    let spec = serde_json::json!({
        "config": py.scenario_path(&env_cfg.scenario)?,
        "width": env_cfg.width,
        "height": env_cfg.height,
        "frame_skip": env_cfg.frame_skip,
        "actions": actions,
        "steps": steps,
        "warmup": warmup,
        "threads": tch::get_num_threads(),
        "seed": cfg.seed,
        "capacity": cfg.replay.capacity,
    });
    let (mut ref_sps, mut train_sps, mut updates) = (Vec::new(), Vec::new(), 0);
    let stop = std::sync::atomic::AtomicBool::new(false);
    for round in 1..=rounds.max(1) {
        eprintln!(
            "[bench train] round {round}/{rounds}: the CleanRL-style PyTorch reference, {steps} steps ({warmup} warm-up)"
        );
        let out = Command::new(&py.python)
            .arg("-c")
            .arg(include_str!("reference/dqn_loop.py"))
            .arg(spec.to_string())
            .stdin(Stdio::null())
            .output()
            .context("running the CleanRL-style reference")?;
        if !out.status.success() {
            bail!("the CleanRL-style reference failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr));
        }
        let reference: serde_json::Value = serde_json::from_slice(&out.stdout).context("reference output")?;
        ref_sps.push(reference["sps"].as_f64().context("reference sps")?);
        eprintln!("[bench train] reference {:.1} steps/s; now the trainer on {}", ref_sps[round - 1], config.display());
        std::fs::create_dir_all(&dir)?;
        let sum = crate::train::train(&cfg, &dir, false, tch::Device::Cpu, &stop);
        let _ = std::fs::remove_dir_all(&dir);
        let sum = sum?;
        train_sps.push(sum.train_sps);
        updates = sum.updates;
    }
    let best = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    let (ours, reference) = (best(&train_sps), best(&ref_sps));
    let j = serde_json::json!({
        "config": config,
        "steps": steps,
        "warmup": warmup,
        "rounds": rounds,
        "workers": cfg.train.workers,
        "torch_threads": tch::get_num_threads(),
        "learner_precision": if cfg.learner.precision.uses_bf16(true) { "bf16" } else { "f32" },
        "in_channels": cfg.in_channels(),
        "updates": updates,
        "train_sps": round2(ours),
        "reference_cleanrl_sps": round2(reference),
        "train_sps_rounds": train_sps.iter().map(|&v| round2(v)).collect::<Vec<_>>(),
        "reference_sps_rounds": ref_sps.iter().map(|&v| round2(v)).collect::<Vec<_>>(),
        "reference_envs": 1,
        "ratio_vs_cleanrl": round3(ours / reference),
    });
    Ok(j)
}
