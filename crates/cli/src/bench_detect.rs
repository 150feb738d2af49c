//! `slamdoom bench detector`: what the detector network costs on this
//! machine and how far that is from what its arithmetic allows: its
//! multiply-adds per pass (counted from a real forward pass), the median
//! ms of an inference pass (one image, and the flip test's two) and of a
//! training step, next to the same convolutions run by PyTorch on the same
//! libtorch and to the CPU's matrix-multiply rate, both measured in the
//! same call (`reference/detector_convs.py`), and the AdamW step alone:
//! the fused one training uses against libtorch's, alternating.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

use anyhow::{Context, Result, bail};
use slamdoom_core::Precision;
use slamdoom_detect::cost::{self, multiply_adds};
use slamdoom_detect::model::ConvSpec;
use slamdoom_detect::{DetectOptions, Detector, TrainConfig};
use slamdoom_doom::PythonEnv;

use crate::bench::round3;

/// The speed targets: ms per detection on one core, minutes of
/// training.
const TARGET_INFER_MS: f64 = 8.0;
const TARGET_TRAIN_MIN: f64 = 30.0;

/// What `slamdoom bench detector` measures.
pub struct DetectorBench {
    /// Checkpoint to time (`None`: a fresh network of the default config).
    pub model: Option<PathBuf>,
    /// Timed passes of each kind.
    pub iters: usize,
    /// Torch threads for inference.
    pub threads: i32,
    /// Torch threads for training steps.
    pub train_threads: i32,
    /// Alternating rounds of reference and Rust.
    pub rounds: usize,
    /// Arithmetic of both.
    pub precision: Precision,
    /// A detection runs the flip test (two passes) rather than one pass.
    pub flip_test: bool,
}

/// One convolution as the JSON names it: "3x3/2 d1 g1
/// 4->24 at 224x168".
fn describe(s: &ConvSpec) -> String {
    format!(
        "{}x{}/{} d{} g{} {}->{} at {}x{}",
        s.weight[2], s.weight[3], s.stride, s.dilation, s.groups, s.input[1], s.weight[0], s.input[3], s.input[2]
    )
}

/// Runs the PyTorch reference on these convolutions.
fn reference(py: &PythonEnv, req: &serde_json::Value) -> Result<serde_json::Value> {
    let mut child = Command::new(&py.python)
        .arg("-c")
        .arg(include_str!("reference/detector_convs.py"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting the PyTorch reference")?;
    child
        .stdin
        .take()
        .context("the reference's stdin")?
        .write_all(serde_json::to_string(req)?.as_bytes())
        .context("writing the reference's request")?;
    let out = child.wait_with_output().context("running the PyTorch reference")?;
    if !out.status.success() {
        bail!("the PyTorch reference failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr));
    }
    serde_json::from_slice(&out.stdout).context("parsing the PyTorch reference's output")
}

fn num(v: &serde_json::Value, key: &str) -> Result<f64> {
    v[key].as_f64().with_context(|| format!("the reference's output lacks {key}"))
}

/// Runs the benchmark and prints its JSON.
pub fn run(b: DetectorBench) -> Result<serde_json::Value> {
    let cfg = TrainConfig::default();
    let load = || -> Result<Detector> {
        let mut d = match &b.model {
            Some(dir) => Detector::load(dir, tch::Device::Cpu)?,
            None => cost::fresh_detector(cost::default_meta(&cfg))?,
        };
        d.configure(DetectOptions { precision: b.precision, flip_test: b.flip_test, ..DetectOptions::default() })?;
        Ok(d)
    };
    let det = load()?;
    let bf16 = det.is_bf16();
    let (crop, batch) = (cfg.crop.unwrap_or(det.input_size()), cfg.batch as i64);
    let single = cost::inference_convs(&det, 1);
    let flip = cost::inference_convs(&det, 2);
    let train = cost::training_convs(&det, batch, crop);
    let req = serde_json::json!({
        "threads": b.threads, "train_threads": b.train_threads, "iters": b.iters, "bf16": bf16,
        "single": single, "flip": flip, "train": train,
    });
    let py = PythonEnv::locate()?;
    let (mut rs, mut pt) = ([f64::INFINITY; 3], [f64::INFINITY; 3]);
    let mut last = serde_json::Value::Null;
    let mut layers = vec![f64::INFINITY; single.len()];
    let mut matmul = [0.0f64; 2];
    // The AdamW step alone: the fused one training uses, libtorch's.
    let mut adamw = [f64::INFINITY; 2];
    for round in 1..=b.rounds.max(1) {
        eprintln!("[bench detector] round {round}/{}: PyTorch convolutions, then the Rust network", b.rounds.max(1));
        let r = reference(&py, &req)?;
        for (k, key) in ["single_ms", "flip_ms", "train_ms"].iter().enumerate() {
            pt[k] = pt[k].min(num(&r, key)?);
        }
        let lm = r["layer_ms"].as_array().context("the reference's output lacks layer_ms")?;
        for (l, v) in layers.iter_mut().zip(lm) {
            *l = l.min(v.as_f64().unwrap_or(f64::INFINITY));
        }
        matmul[0] = matmul[0].max(num(&r["matmul_gmacs_per_s"], "threads")?);
        matmul[1] = matmul[1].max(num(&r["matmul_gmacs_per_s"], "train_threads")?);
        last = r;
        tch::set_num_threads(b.threads);
        rs[0] = rs[0].min(cost::time_inference(&det, 1, b.iters));
        rs[1] = rs[1].min(cost::time_inference(&det, 2, b.iters));
        tch::set_num_threads(b.train_threads);
        // A throwaway copy: the step changes the weights.
        let scratch = load()?;
        rs[2] = rs[2].min(cost::time_training_step(&scratch, batch, crop, (b.iters / 3).max(3))?);
        let (fused, torch) = cost::time_optimizer_steps(&scratch, b.iters.max(3))?;
        adamw = [adamw[0].min(fused), adamw[1].min(torch)];
    }
    let (m1, m2, mt) = (multiply_adds(&single) as f64, multiply_adds(&flip) as f64, multiply_adds(&train) as f64);
    let flip_test = det.options().flip_test;
    let per_detection = if flip_test { m2 } else { m1 };
    let detection_ms = if flip_test { rs[1] } else { rs[0] };
    let rate = per_detection / (detection_ms * 1e-3) / 1e9;
    // Multiply-adds a detection may cost to take the target's ms at the
    // rate this network reaches, and the factor to cut.
    let budget = TARGET_INFER_MS * 1e-3 * rate * 1e9;
    // Training: the network's step (forward, backward, AdamW) times the
    // default iterations plus nothing for the trainer's own work: a floor.
    let floor_min = rs[2] * cfg.iterations as f64 / 60_000.0;
    let layer_json: Vec<serde_json::Value> = single
        .iter()
        .zip(&layers)
        .map(|(s, ms)| {
            let m = s.multiply_adds() as f64;
            serde_json::json!({
                "conv": describe(s),
                "mmacs": round3(m / 1e6),
                "pytorch_ms": round3(*ms),
                "gmacs_per_s": round3(m / (ms * 1e-3) / 1e9),
            })
        })
        .collect();
    let j = serde_json::json!({
        "device": "cpu",
        "cpu_capability": last["cpu_capability"],
        "torch": last["torch"],
        "model": b.model.as_ref().map_or("default config, untrained (speed does not depend on the weights)".to_string(), |p| p.display().to_string()),
        "precision": if bf16 { "bf16" } else { "f32" },
        "input": det.input_size(),
        "in_channels": det.meta.in_channels(),
        "flip_test": flip_test,
        "threads": b.threads,
        "rounds": b.rounds.max(1),
        "convolutions": single.len(),
        "mmacs_per_pass": round3(m1 / 1e6),
        "mmacs_per_detection": round3(per_detection / 1e6),
        "network_ms": {"single": round3(rs[0]), "flip_pair": round3(rs[1])},
        "pytorch_convs_ms": {"single": round3(pt[0]), "flip_pair": round3(pt[1])},
        "ratio_vs_pytorch_convs": {"single": round3(rs[0] / pt[0]), "flip_pair": round3(rs[1] / pt[1])},
        "gmacs_per_s": round3(rate),
        "matmul_gmacs_per_s": round3(matmul[0]),
        "fraction_of_matmul_rate": round3(rate / matmul[0]),
        "target_infer_ms": TARGET_INFER_MS,
        "mmacs_per_detection_at_target": round3(budget / 1e6),
        "cut_needed_for_target": round3(per_detection / budget),
        "training": {
            "threads": b.train_threads,
            "batch": batch,
            "crop": crop,
            "gmacs_forward_per_step": round3(mt / 1e9),
            "network_step_ms": round3(rs[2]),
            "adamw_step_ms": {"fused": round3(adamw[0]), "libtorch": round3(adamw[1]), "ratio": round3(adamw[0] / adamw[1])},
            "trainable_variables": det.vs.trainable_variables().len(),
            "pytorch_convs_step_ms": round3(pt[2]),
            "ratio_vs_pytorch_convs": round3(rs[2] / pt[2]),
            "matmul_gmacs_per_s": round3(matmul[1]),
            "default_iterations": cfg.iterations,
            "network_minutes_at_default_iterations": round3(floor_min),
            "target_minutes": TARGET_TRAIN_MIN,
        },
        "layers": layer_json,
    });
    Ok(j)
}
