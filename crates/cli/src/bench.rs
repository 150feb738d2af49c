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
}

pub fn run(cmd: BenchCmd) -> Result<()> {
    match cmd {
        BenchCmd::Env { steps, workers, scenario, fpv_only, json: _ } => bench_env(steps, workers, &scenario, fpv_only),
    }
}

fn bench_env(steps: usize, workers: usize, scenario: &str, fpv_only: bool) -> Result<()> {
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
    println!("{}", serde_json::to_string_pretty(&j)?);
    Ok(())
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
fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}
