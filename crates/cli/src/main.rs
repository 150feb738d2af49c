//! `slamdoom`: the command line of the system.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod bench;
mod gif_out;
mod play;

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
    /// Benchmarks that print JSON.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCmd,
    },
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_env("SLAMDOOM_LOG").unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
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
    }
}
