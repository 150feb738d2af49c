//! The fusion evaluation without the CLI (which needs libtorch to build):
//! `cargo run --release -p slamdoom-eval --example fusion_eval -- STEPS SEED [PNG] [CONFIG_JSON]`
//! prints the report as JSON. CONFIG_JSON, if given, is an `EvalConfig`
//! (any subset of its fields) as JSON text.

use std::path::Path;

use slamdoom_eval::fusion::{EvalConfig, run};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let mut cfg: EvalConfig = match args.get(4) {
        Some(j) => serde_json::from_str(j)?,
        None => EvalConfig::default(),
    };
    if let Some(s) = args.get(1) {
        cfg.steps = s.parse()?;
    }
    if let Some(s) = args.get(2) {
        cfg.seed = s.parse()?;
    }
    let png = args.get(3).filter(|p| !p.is_empty()).map(Path::new);
    let report = run(&cfg, png, &mut |_| {})?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
