//! `slamdoom compare`: trained agents (run directories or the published
//! ones in `models/<row>`) side by side on the same test games, beside
//! random play, with the paper's figure of each row.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use serde::Serialize;

use crate::config::Config;
use crate::eval::evaluate;
use crate::plot::{Bar, bar_chart};
use crate::table::{Line, ROWS, RunEval, TEST_SEED, line};

/// Arguments of `slamdoom compare`.
#[derive(Args, Debug)]
pub struct CompareArgs {
    /// Agents: run directories or published agents (e.g. models/osm).
    #[arg(long, num_args = 1.., required = true)]
    pub runs: Vec<PathBuf>,
    /// Also play uniformly random actions (on the first agent's config).
    #[arg(long)]
    pub random: bool,
    /// Test games per agent (the same games for each).
    #[arg(long, default_value_t = 20)]
    pub episodes: u32,
    /// Exploration during the games (the paper's 0.05).
    #[arg(long, default_value_t = 0.05)]
    pub eps: f64,
    /// Seed of the first test game.
    #[arg(long, default_value_t = TEST_SEED)]
    pub seed: u64,
    /// Directory for compare.md, compare.json and compare.png.
    #[arg(long)]
    pub out: PathBuf,
    /// auto, cpu or cuda.
    #[arg(long, default_value = "auto")]
    pub device: String,
}

/// One agent's line in compare.json.
#[derive(Debug, Serialize)]
struct Entry {
    agent: String,
    row: String,
    trained_steps: Option<u64>,
    paper_reward: Option<f64>,
    reward_mean: f64,
    reward_ci: [f64; 2],
    kills_mean: f64,
    steps_lived_mean: f64,
    games: usize,
}

fn paper(row: &str) -> Option<f64> {
    ROWS.iter().find(|(r, _)| *r == row).map(|&(_, p)| p)
}

/// Steps the agent trained: its run's state, or the table evaluation an
/// exported agent carries.
fn trained_steps(run: &Path) -> Option<u64> {
    let read = |f: &str, key: &str| -> Option<u64> {
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join(f)).ok()?).ok()?;
        v[key].as_u64()
    };
    read("state.json", "step").or_else(|| read("table-eval.json", "steps"))
}

/// Runs `slamdoom compare`.
pub fn run(a: CompareArgs) -> Result<()> {
    let dev = crate::train::device(&a.device)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let mut agents: Vec<(String, Config, Option<slamdoom_agent::learner::Learner>, Option<u64>)> = Vec::new();
    for run in &a.runs {
        let (cfg, learner) =
            crate::train::load_run(run, dev).with_context(|| format!("loading the agent in {}", run.display()))?;
        agents.push((run.display().to_string(), cfg, Some(learner), trained_steps(run)));
    }
    if a.random {
        let cfg = agents[0].1.clone();
        agents.insert(0, ("random play".into(), Config { name: "random".into(), ..cfg }, None, Some(0)));
    }
    let mut entries = Vec::new();
    let mut lines: Vec<Line> = Vec::new();
    for (agent, cfg, learner, steps) in &agents {
        tch::set_num_threads(crate::train::torch_threads(cfg));
        eprintln!("[compare] {agent} ({}): {} test games", cfg.name, a.episodes);
        let rep = evaluate(cfg, learner.as_ref(), a.episodes, a.eps, a.seed, None)?;
        let ev = RunEval::from_report(&cfg.name, cfg.seed, steps.unwrap_or(0), &rep);
        let l = line(&cfg.name, paper(&cfg.name).unwrap_or(f64::NAN), std::slice::from_ref(&ev));
        let Some(o) = l.ours.clone() else { continue };
        eprintln!(
            "[compare] {agent}: reward {:.2} (95% CI {:.2} to {:.2}), kills {:.2}, steps lived {:.0}",
            o.reward, o.ci[0], o.ci[1], o.kills, o.steps_lived
        );
        entries.push(Entry {
            agent: agent.clone(),
            row: cfg.name.clone(),
            trained_steps: *steps,
            paper_reward: paper(&cfg.name),
            reward_mean: o.reward,
            reward_ci: o.ci,
            kills_mean: o.kills,
            steps_lived_mean: o.steps_lived,
            games: o.games,
        });
        lines.push(l);
    }
    std::fs::write(a.out.join("compare.json"), serde_json::to_string_pretty(&entries)?)?;
    let mut md = String::from(
        "| agent | row | trained steps | mean reward (95% CI) | kills | steps lived | paper's reward |\n\
         |---|---|---:|---:|---:|---:|---:|\n",
    );
    for e in &entries {
        md.push_str(&format!(
            "| {} | {} | {} | {:.2} ({:.2} to {:.2}) | {:.2} | {:.0} | {} |\n",
            e.agent,
            e.row,
            e.trained_steps.map_or("?".into(), |s| s.to_string()),
            e.reward_mean,
            e.reward_ci[0],
            e.reward_ci[1],
            e.kills_mean,
            e.steps_lived_mean,
            e.paper_reward.map_or("-".into(), |p| format!("{p:.2}"))
        ));
    }
    md.push_str(&format!(
        "\n{} test games each (seeds {}..), eps {}; the CI is a bootstrap over the games.\n",
        a.episodes, a.seed, a.eps
    ));
    std::fs::write(a.out.join("compare.md"), &md)?;
    let bars: Vec<Bar> = lines
        .iter()
        .map(|l| Bar {
            label: l.row.clone(),
            value: l.ours.as_ref().map(|o| o.reward),
            interval: l.ours.as_ref().map(|o| o.ci),
            reference: Some(l.paper).filter(|p| p.is_finite()),
        })
        .collect();
    bar_chart(
        &bars,
        &a.out.join("compare.png"),
        &format!("Mean test reward, {} games each (deathmatch)", a.episodes),
        "mean reward over the test games",
        [("ours", "mean over the games"), ("95% CI", "bootstrap over games"), ("paper", "Bhatti et al. 2016")],
    )?;
    print!("{md}");
    eprintln!("[compare] wrote {}/compare.{{md,json,png}}", a.out.display());
    Ok(())
}
