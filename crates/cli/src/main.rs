//! `slamdoom`: the command line of the system.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

mod bench;
mod bench_detect;
mod compare;
mod config;
mod detect_cmd;
mod eval;
mod fusion_cmd;
mod gif_out;
mod perception_cmd;
mod play;
mod plot;
mod report;
mod slam_cmd;
mod table;
mod tboard;
mod train;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Deep-Q agents for ViZDoom with semantic maps (Bhatti et al. 2016, rebuilt).
#[derive(Parser)]
#[command(name = "slamdoom", version, about)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Play episodes with a scripted policy; print their stats, optionally record a GIF.
    Play(play::PlayArgs),
    /// Train a DQN agent on an experiment config; checkpoints, logs, plots.
    Train(train::TrainArgs),
    /// Evaluate a trained run (or random play) over test games.
    Eval(eval::EvalArgs),
    /// The paper's Table 1 from our runs: train and evaluate its rows
    /// (resuming what was interrupted), then write table.md/.csv/.png and
    /// the learning-curve panels.
    Table(table::TableArgs),
    /// Trained agents (runs or published models/<row>) side by side on the
    /// same test games, beside random play: compare.md, .json, .png.
    Compare(compare::CompareArgs),
    /// Record one greedy episode of a trained run as a GIF (FPV | map).
    Record {
        /// Run directory.
        #[arg(long)]
        run: PathBuf,
        /// Output GIF.
        #[arg(long)]
        out: PathBuf,
        /// Episode seed.
        #[arg(long, default_value_t = 1_000_000)]
        seed: u64,
    },
    /// Publish a trained run as a compact agent: its resolved config and its
    /// online weights in f16 (a few MB), which `eval --run` and `record
    /// --run` load like a run.
    Export {
        /// Run directory.
        #[arg(long)]
        run: PathBuf,
        /// Output directory (e.g. models/osm).
        #[arg(long)]
        out: PathBuf,
    },
    /// Overlay the learning curves of runs in one PNG.
    Plot {
        /// Run directories.
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Output PNG.
        #[arg(long, default_value = "learning_curves.png")]
        out: PathBuf,
    },
    /// Benchmarks that print JSON.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCmd,
    },
    /// Depth fusion into a voxel map and its top-down walls: evaluations.
    Fusion {
        #[command(subcommand)]
        what: fusion_cmd::FusionCmd,
    },
    /// RGB-D SLAM: evaluation against the engine's ground truth.
    Slam {
        #[command(subcommand)]
        what: slam_cmd::SlamCmd,
    },
    /// Object detector: auto-labelled dataset, training, AP evaluation.
    Detect {
        #[command(subcommand)]
        what: detect_cmd::DetectCmd,
    },
    /// The reconstructed map (detector + SLAM + fusion): evaluation against
    /// the engine's ground truth.
    Perception {
        #[command(subcommand)]
        what: perception_cmd::PerceptionCmd,
    },
}

fn main() {
    flush_denormals();
    keep_freed_memory();
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_env("SLAMDOOM_LOG").unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        // Colour codes only for a terminal: a log redirected to a file or a
        // pipe stays plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Play(a) => play::run(a),
        Cmd::Bench { what } => bench::run(what),
        Cmd::Fusion { what } => fusion_cmd::run(what),
        Cmd::Slam { what } => slam_cmd::run(what),
        Cmd::Perception { what } => perception_cmd::run(what),
        Cmd::Train(a) => train::run(a, ctrl_c()?),
        Cmd::Detect { what } => detect_cmd::run(what, &*ctrl_c()?),
        Cmd::Eval(a) => eval::run(a),
        Cmd::Table(a) => table::run(a, &*ctrl_c()?),
        Cmd::Compare(a) => compare::run(a),
        Cmd::Record { run, out, seed } => {
            let (cfg, l) = train::load_run(&run, tch::Device::cuda_if_available())?;
            let rep = eval::evaluate(&cfg, Some(&l), 1, 0.05, seed, Some(&out))?;
            eprintln!("recorded {} (reward {:.2}, {} steps)", out.display(), rep.reward.mean, rep.steps.mean);
            Ok(())
        }
        Cmd::Export { run, out } => {
            let (cfg, l) = train::load_run(&run, tch::Device::Cpu)?;
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            std::fs::write(out.join("config.toml"), toml::to_string_pretty(&cfg)?)?;
            l.export(&out.join("model.safetensors"))?;
            for f in ["table-eval.json", "eval.json"] {
                if let Ok(text) = std::fs::read_to_string(run.join(f)) {
                    std::fs::write(out.join(f), text)?;
                }
            }
            eprintln!("wrote {} (config.toml, model.safetensors in f16)", out.display());
            Ok(())
        }
        Cmd::Plot { runs, out } => {
            plot::plot_runs(&runs, &out)?;
            eprintln!("wrote {}", out.display());
            Ok(())
        }
    }
}

/// Ctrl-C raises the returned flag (the work finishes its step,
/// checkpoints and exits); a second Ctrl-C exits at once.
fn ctrl_c() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = Arc::clone(&stop);
    ctrlc::set_handler(move || {
        if s.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    })?;
    Ok(stop)
}

/// Sets flush-to-zero and denormals-are-zero on this thread before torch
/// starts its thread pool (new threads inherit the setting), like
/// `torch.set_flush_denormal(True)`: tiny gradients otherwise fall into
/// denormal floats, which x86 computes many times slower.
fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    #[allow(deprecated)]
    // SAFETY: only changes this thread's floating-point control word.
    unsafe {
        use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
        _mm_setcsr(_mm_getcsr() | 0x8040);
    }
}

/// Keeps large freed blocks in the heap instead of returning them to the
/// OS: every update allocates and frees multi-megabyte tensors, and with
/// glibc's defaults each one is a fresh mmap whose pages fault in again
/// (PyTorch recommends jemalloc/tcmalloc for CPU training for the same
/// reason).
fn keep_freed_memory() {
    #[cfg(target_os = "linux")]
    // SAFETY: mallopt only tunes the allocator; called before any threads.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
