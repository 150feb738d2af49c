//! `slamdoom table`: the paper's Table 1 from our own runs.
//!
//! For each requested row and seed it trains the row's config
//! (`configs/<row>.toml`) for the budget in `<runs-dir>/<row>-s<seed>`
//! (skipping finished runs, resuming interrupted ones from their exact
//! checkpoints), evaluates it on the paper's protocol (100 test games at
//! eps 0.05, the same games for every run) into `table-eval.json` there,
//! and then writes the table from every finished evaluation it finds for
//! every row: `table.md`, `table.csv`, `table.png` and the paper's Fig. 3
//! panels as `curves-*.png`. Rows without a config (the reconstructed-map
//! rows until perception exists) are listed as not run.
//!
//! The reward's 95% confidence interval is a two-level bootstrap over seeds
//! and games (10,000 resamples: seeds drawn with replacement, then each
//! drawn seed's games with replacement), so that it covers both the
//! game-to-game spread and the seed-to-seed one; with one seed it is the
//! bootstrap over games.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use clap::Args;
use serde::{Deserialize, Serialize};
use slamdoom_core::rng::Rng;

use crate::config::Config;
use crate::eval::{EvalReport, evaluate_with_rng};
use crate::plot::{Bar, Metric, bar_chart, plot_curves};

/// The rows of the paper's Table 1 in its order, with its mean test reward,
/// and our extra row: the paper's own learner (RMSProp, one-step targets)
/// on the baseline's input, beside the learner every other row shares.
pub const ROWS: [(&str, f64); 12] = [
    ("random", 0.00),
    ("nosm-player-objects", 2.94),
    ("osm-no-fpv", 3.16),
    ("baseline", 3.45),
    ("nosm-objects", 3.53),
    ("nosm-walls", 3.92),
    ("dueling-per", 5.69),
    ("rsm-localisation", 5.87),
    ("osm-localisation", 6.62),
    ("rsm", 6.91),
    ("osm", 9.50),
    ("baseline-paper-learner", 3.45),
];

/// First seed of the test games (the same games for every run).
pub const TEST_SEED: u64 = 1_000_000;

/// Arguments of `slamdoom table`.
#[derive(Args, Debug)]
pub struct TableArgs {
    /// Rows to train and evaluate: `all`, or names separated by commas
    /// (random, baseline, osm, ...; see `slamdoom table --list`).
    #[arg(long, default_value = "all")]
    pub rows: String,
    /// Environment steps per run.
    #[arg(long, default_value_t = 750_000)]
    pub budget: u64,
    /// Seeds per requested row (seeds 1..=K).
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    /// Where the runs live (default $SLAMDOOM_RUNS, else runs/).
    #[arg(long)]
    pub runs_dir: Option<PathBuf>,
    /// Where the table and its plots go.
    #[arg(long, default_value = "results/table")]
    pub out: PathBuf,
    /// Directory of the rows' configs.
    #[arg(long, default_value = "configs")]
    pub configs: PathBuf,
    /// Test games per run.
    #[arg(long, default_value_t = 100)]
    pub games: u32,
    /// Only write the table from the evaluations already there.
    #[arg(long)]
    pub no_train: bool,
    /// Print the rows and their configs, then exit.
    #[arg(long)]
    pub list: bool,
    /// Torch threads of each run (default: the config's). Two tables on
    /// other rows can share 2 cores with one thread each (the update then
    /// overlaps the engines).
    #[arg(long)]
    pub threads: Option<usize>,
    /// auto, cpu or cuda.
    #[arg(long, default_value = "auto")]
    pub device: String,
}

/// One run's test games, as `table-eval.json` keeps them.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunEval {
    /// Row name.
    pub row: String,
    /// Seed of the run.
    pub seed: u64,
    /// Environment steps it trained (0 for random play).
    pub steps: u64,
    /// Exploration during the games.
    pub epsilon: f64,
    /// Reward of each test game.
    pub rewards: Vec<f64>,
    /// Kills of each test game.
    pub kills: Vec<f64>,
    /// Steps lived in each test game.
    pub steps_lived: Vec<f64>,
}

impl RunEval {
    /// A run's evaluation as the table keeps it.
    pub fn from_report(row: &str, seed: u64, steps: u64, rep: &EvalReport) -> Self {
        Self {
            row: row.to_owned(),
            seed,
            steps,
            epsilon: rep.epsilon,
            rewards: rep.per_episode.iter().map(|e| e.reward).collect(),
            kills: rep.per_episode.iter().map(|e| e.kills).collect(),
            steps_lived: rep.per_episode.iter().map(|e| e.steps as f64).collect(),
        }
    }
}

/// One line of the table.
#[derive(Clone, Debug, PartialEq)]
pub struct Line {
    /// Row name.
    pub row: String,
    /// The paper's mean test reward.
    pub paper: f64,
    /// Ours, when the row was run: mean reward, its 95% CI, steps lived,
    /// kills, budget, seeds, games.
    pub ours: Option<Ours>,
}

/// A row's figures.
#[derive(Clone, Debug, PartialEq)]
pub struct Ours {
    /// Mean reward over every game of every seed.
    pub reward: f64,
    /// 95% CI of the mean reward (two-level bootstrap).
    pub ci: [f64; 2],
    /// Mean steps lived.
    pub steps_lived: f64,
    /// Mean kills.
    pub kills: f64,
    /// Training steps of the runs (0 for random play).
    pub budget: u64,
    /// Seeds.
    pub seeds: usize,
    /// Games in all.
    pub games: usize,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// The 2.5% and 97.5% percentiles of the mean over a two-level bootstrap:
/// `resamples` times, draw the groups with replacement, then each drawn
/// group's values with replacement, and take the mean of all drawn values.
pub fn bootstrap_ci(groups: &[Vec<f64>], resamples: usize, seed: u64) -> [f64; 2] {
    let groups: Vec<&Vec<f64>> = groups.iter().filter(|g| !g.is_empty()).collect();
    if groups.is_empty() {
        return [f64::NAN; 2];
    }
    let mut rng = Rng::new(seed);
    let mut means: Vec<f64> = (0..resamples)
        .map(|_| {
            let (mut sum, mut n) = (0.0, 0usize);
            for _ in 0..groups.len() {
                let g = groups[rng.below(groups.len())];
                for _ in 0..g.len() {
                    sum += g[rng.below(g.len())];
                }
                n += g.len();
            }
            sum / n as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((q * (means.len() - 1) as f64).round() as usize).min(means.len() - 1)];
    [at(0.025), at(0.975)]
}

/// The table's line of a row from its runs' evaluations.
pub fn line(row: &str, paper: f64, evals: &[RunEval]) -> Line {
    if evals.is_empty() {
        return Line { row: row.to_owned(), paper, ours: None };
    }
    let all = |f: fn(&RunEval) -> &Vec<f64>| evals.iter().flat_map(|e| f(e).iter().copied()).collect::<Vec<f64>>();
    let rewards = all(|e| &e.rewards);
    let groups: Vec<Vec<f64>> = evals.iter().map(|e| e.rewards.clone()).collect();
    Line {
        row: row.to_owned(),
        paper,
        ours: Some(Ours {
            reward: mean(&rewards),
            ci: bootstrap_ci(&groups, 10_000, 0x7461_626c),
            steps_lived: mean(&all(|e| &e.steps_lived)),
            kills: mean(&all(|e| &e.kills)),
            budget: evals.iter().map(|e| e.steps).max().unwrap_or(0),
            seeds: evals.len(),
            games: rewards.len(),
        }),
    }
}

/// The CSV header, fixed.
pub const CSV_HEADER: &str =
    "row,paper_reward,reward_mean,reward_ci_low,reward_ci_high,steps_lived_mean,kills_mean,budget,seeds,games";

/// The table as CSV (rows not run have empty figures).
pub fn to_csv(lines: &[Line]) -> String {
    let mut s = format!("{CSV_HEADER}\n");
    for l in lines {
        match &l.ours {
            Some(o) => s.push_str(&format!(
                "{},{:.2},{:.3},{:.3},{:.3},{:.1},{:.2},{},{},{}\n",
                l.row, l.paper, o.reward, o.ci[0], o.ci[1], o.steps_lived, o.kills, o.budget, o.seeds, o.games
            )),
            None => s.push_str(&format!("{},{:.2},,,,,,,,\n", l.row, l.paper)),
        }
    }
    s
}

/// The table as Markdown, with the method under it.
pub fn to_markdown(lines: &[Line], budget: u64) -> String {
    let mut s = String::from(
        "| row | paper's mean reward | ours: mean reward (95% CI) | steps lived | kills | budget (steps) | seeds | games |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for l in lines {
        match &l.ours {
            Some(o) => s.push_str(&format!(
                "| {} | {:.2} | {:.2} ({:.2} to {:.2}) | {:.1} | {:.2} | {} | {} | {} |\n",
                l.row, l.paper, o.reward, o.ci[0], o.ci[1], o.steps_lived, o.kills, o.budget, o.seeds, o.games
            )),
            None => s.push_str(&format!("| {} | {:.2} | not run | | | | | |\n", l.row, l.paper)),
        }
    }
    s.push_str(&format!(
        "\nOurs: each run trained for its budget (requested: {budget} steps) and played {TEST_SEED}.. as test \
         games (100 per run unless stated, eps 0.05, the paper's protocol); the mean is over every game of every \
         seed; the 95% CI is a two-level bootstrap over seeds and games (10,000 resamples). `random` plays \
         uniformly random actions (no training: budget 0). `baseline-paper-learner` is the paper's own learner \
         (RMSProp, one-step targets) on the baseline's input; every other row shares the learner of \
         `configs/baseline.toml`. Rows marked \"not run\" have no config or no finished run yet.\n"
    ));
    s
}

fn read_eval(path: &Path) -> Option<RunEval> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

fn state_step(run: &Path) -> Option<u64> {
    let s = std::fs::read_to_string(run.join("state.json")).ok()?;
    serde_json::from_str::<serde_json::Value>(&s).ok()?["step"].as_u64()
}

/// Every finished evaluation of `row` under `runs_dir` (any seed), by seed.
fn evals_of(runs_dir: &Path, row: &str) -> Vec<RunEval> {
    let mut v: Vec<RunEval> = std::fs::read_dir(runs_dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_name().to_str().and_then(|n| n.strip_prefix(row)).is_some_and(is_seed_suffix))
        .filter_map(|e| read_eval(&e.path().join("table-eval.json")))
        .filter(|e| e.row == row)
        .collect();
    v.sort_by_key(|e| e.seed);
    v
}

/// True for "-s<digits>".
fn is_seed_suffix(t: &str) -> bool {
    t.strip_prefix("-s").is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
}

/// Resolves `--rows` against [`ROWS`].
pub fn requested_rows(spec: &str) -> Result<Vec<&'static str>> {
    if spec == "all" {
        return Ok(ROWS.iter().map(|r| r.0).collect());
    }
    spec.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|name| {
            ROWS.iter().find(|r| r.0 == name).map(|r| r.0).ok_or_else(|| {
                let known: Vec<&str> = ROWS.iter().map(|r| r.0).collect();
                anyhow::anyhow!("unknown row '{name}' (rows: {})", known.join(", "))
            })
        })
        .collect()
}

/// The row's config for one seed at `budget` steps: its exploration and
/// importance-sampling schedules scaled by budget / the config's own
/// total_steps, so that they end where the config meant them to.
pub fn row_config(path: &Path, seed: u64, budget: u64) -> Result<Config> {
    let mut cfg = Config::load(path)?;
    cfg.seed = seed;
    let own = cfg.train.total_steps.max(1);
    if budget != own {
        let scale = |v: u64| ((v as f64) * budget as f64 / own as f64).round() as u64;
        cfg.train.eps_decay_steps = scale(cfg.train.eps_decay_steps);
        if let Some(per) = cfg.replay.prioritized.as_mut() {
            per.beta_steps = scale(per.beta_steps);
        }
    }
    cfg.train.total_steps = budget;
    let problems = cfg.schedule_problems();
    if !problems.is_empty() {
        bail!("{} at a budget of {budget} steps: {}", path.display(), problems.join("; "));
    }
    Ok(cfg)
}

/// Trains (or resumes) and evaluates one run; `None` when interrupted.
fn run_one(
    a: &TableArgs,
    runs_dir: &Path,
    row: &str,
    seed: u64,
    dev: tch::Device,
    stop: &AtomicBool,
) -> Result<Option<RunEval>> {
    let path = a.configs.join(format!("{row}.toml"));
    let dir = runs_dir.join(format!("{row}-s{seed}"));
    let eval_path = dir.join("table-eval.json");
    let random = row == "random";
    let want_steps = if random { 0 } else { a.budget };
    if let Some(e) = read_eval(&eval_path)
        && e.steps == want_steps
        && e.rewards.len() == a.games as usize
    {
        return Ok(Some(e));
    }
    let cfg = if random { Config::load(&path)? } else { row_config(&path, seed, a.budget)? };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let (rep, steps) = if random {
        let rep = evaluate_with_rng(&cfg, None, a.games, 1.0, TEST_SEED, TEST_SEED + seed, None)?;
        (rep, 0)
    } else {
        let done = state_step(&dir);
        if done.is_some_and(|s| s > a.budget) {
            bail!("{} trained {} steps, past the budget of {}", dir.display(), done.unwrap_or(0), a.budget);
        }
        if done.is_none_or(|s| s < a.budget) {
            let resume = done.is_some();
            eprintln!(
                "[table] {row} seed {seed}: {} to {} steps in {}",
                if resume { "resuming" } else { "training" },
                a.budget,
                dir.display()
            );
            let mut cfg = if resume {
                let mut saved = Config::load(&dir.join("config.toml"))?;
                saved.train.total_steps = a.budget;
                saved
            } else {
                cfg
            };
            if let Some(t) = a.threads {
                cfg.train.threads = t;
            }
            let sum = crate::train::run_config(&cfg, &dir, resume, dev, stop)?;
            if sum.steps < a.budget || stop.load(Ordering::Relaxed) {
                return Ok(None);
            }
        }
        eprintln!("[table] {row} seed {seed}: {} test games", a.games);
        let (cfg, learner) = crate::train::load_run(&dir, dev)?;
        let rep = evaluate_with_rng(&cfg, Some(&learner), a.games, 0.05, TEST_SEED, TEST_SEED, None)?;
        (rep, a.budget)
    };
    let e = RunEval::from_report(row, seed, steps, &rep);
    let tmp = eval_path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(&e)?)?;
    std::fs::rename(&tmp, &eval_path)?;
    Ok(Some(e))
}

/// Writes table.md, table.csv, table.png and the curves from what
/// `runs_dir` holds.
pub fn write_table(runs_dir: &Path, out: &Path, budget: u64) -> Result<Vec<Line>> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let lines: Vec<Line> = ROWS.iter().map(|&(row, paper)| line(row, paper, &evals_of(runs_dir, row))).collect();
    std::fs::write(out.join("table.csv"), to_csv(&lines))?;
    std::fs::write(out.join("table.md"), to_markdown(&lines, budget))?;
    let bars: Vec<Bar> = lines
        .iter()
        .map(|l| Bar {
            label: l.row.clone(),
            value: l.ours.as_ref().map(|o| o.reward),
            interval: l.ours.as_ref().map(|o| o.ci),
            reference: Some(l.paper),
        })
        .collect();
    bar_chart(
        &bars,
        &out.join("table.png"),
        "Mean test reward per row (deathmatch)",
        "mean reward over the test games",
        [
            ("ours (no bar: not run)", "over games and seeds"),
            ("95% CI", "bootstrap: seeds, games"),
            ("paper", "Bhatti et al. 2016"),
        ],
    )?;
    let runs_of = |rows: &[&str]| -> Vec<PathBuf> {
        let mut v = Vec::new();
        for row in rows {
            for e in evals_of(runs_dir, row).iter().filter(|e| e.steps > 0) {
                v.push(runs_dir.join(format!("{row}-s{}", e.seed)));
            }
        }
        v
    };
    for (file, rows, title, metric) in [
        (
            "curves-reward.png",
            &["baseline", "osm", "rsm"][..],
            "Baseline vs OSM vs RSM: training reward",
            Metric::Reward,
        ),
        (
            "curves-dueling.png",
            &["osm", "dueling-per"][..],
            "OSM vs prioritised dueling DQN: training reward",
            Metric::Reward,
        ),
        (
            "curves-length.png",
            &["baseline", "osm", "rsm"][..],
            "Mean run length: steps lived per training episode",
            Metric::StepsLived,
        ),
    ] {
        let runs = runs_of(rows);
        if !runs.is_empty() {
            plot_curves(&runs, &out.join(file), title, metric)?;
        }
    }
    Ok(lines)
}

/// Runs `slamdoom table`.
pub fn run(a: TableArgs, stop: &AtomicBool) -> Result<()> {
    let rows = requested_rows(&a.rows)?;
    if a.list {
        for &(row, paper) in &ROWS {
            let p = a.configs.join(format!("{row}.toml"));
            let state = if p.exists() { p.display().to_string() } else { "no config: not run".into() };
            println!("{row:24} paper {paper:5.2}  {state}");
        }
        return Ok(());
    }
    let runs_dir = crate::train::runs_root(a.runs_dir.as_deref());
    // Check every requested config before hours of training start.
    for &row in &rows {
        let p = a.configs.join(format!("{row}.toml"));
        if p.exists() && row != "random" {
            row_config(&p, 1, a.budget)?;
        }
    }
    let dev = crate::train::device(&a.device)?;
    if !a.no_train {
        // Seed-major: every row's first seed before any row's second.
        'seeds: for seed in 1..=a.seeds {
            for &row in &rows {
                if !a.configs.join(format!("{row}.toml")).exists() {
                    continue;
                }
                if run_one(&a, &runs_dir, row, seed, dev, stop)?.is_none() || stop.load(Ordering::Relaxed) {
                    eprintln!("[table] interrupted; run the same command again to continue");
                    break 'seeds;
                }
                write_table(&runs_dir, &a.out, a.budget)?;
            }
        }
    }
    let lines = write_table(&runs_dir, &a.out, a.budget)?;
    print!("{}", to_markdown(&lines, a.budget));
    eprintln!("wrote {}/table.md, table.csv, table.png and the curves", a.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(row: &str, seed: u64, rewards: &[f64]) -> RunEval {
        RunEval {
            row: row.into(),
            seed,
            steps: 500,
            epsilon: 0.05,
            rewards: rewards.to_vec(),
            kills: vec![1.0; rewards.len()],
            steps_lived: vec![100.0; rewards.len()],
        }
    }

    #[test]
    fn bootstrap_known_answers() {
        // A constant sample has a zero-width interval at its value.
        assert_eq!(bootstrap_ci(&[vec![2.0; 50]], 1000, 1), [2.0, 2.0]);
        // 0/1 coin flips, 400 games: the mean's 95% interval is about
        // 0.5 ± 1.96 * 0.5 / 20 = [0.451, 0.549].
        let flips: Vec<f64> = (0..400).map(|i| (i % 2) as f64).collect();
        let [lo, hi] = bootstrap_ci(&[flips], 10_000, 2);
        assert!((lo - 0.451).abs() < 0.01 && (hi - 0.549).abs() < 0.01, "{lo} {hi}");
        // Seeds that disagree widen the interval beyond the games' alone.
        let a: Vec<f64> = (0..100).map(|i| (i % 5) as f64).collect();
        let b: Vec<f64> = a.iter().map(|v| v + 3.0).collect();
        let pooled: Vec<f64> = a.iter().chain(&b).copied().collect();
        let two = bootstrap_ci(&[a, b], 10_000, 3);
        let one = bootstrap_ci(&[pooled], 10_000, 3);
        assert!(two[1] - two[0] > 2.0 * (one[1] - one[0]), "{two:?} vs {one:?}");
    }

    #[test]
    fn csv_and_markdown_rows_and_the_exact_header() {
        let lines = vec![
            line("baseline", 3.45, &[ev("baseline", 1, &[1.0, 3.0]), ev("baseline", 2, &[2.0, 2.0])]),
            line("rsm", 6.91, &[]),
        ];
        let csv = to_csv(&lines);
        let mut it = csv.lines();
        assert_eq!(it.next(), Some(CSV_HEADER));
        let first: Vec<&str> = it.next().expect("row").split(',').collect();
        assert_eq!(first[0], "baseline");
        assert_eq!(first[2], "2.000");
        assert_eq!(&first[7..], ["500", "2", "4"]);
        assert_eq!(it.next(), Some("rsm,6.91,,,,,,,,"));
        let md = to_markdown(&lines, 500);
        assert!(md.contains("| rsm | 6.91 | not run |"), "{md}");
        assert!(md.contains("| baseline | 3.45 | 2.00 ("), "{md}");
    }

    #[test]
    fn rows_resolve_and_unknown_ones_are_refused() {
        assert_eq!(requested_rows("baseline, osm").expect("rows"), vec!["baseline", "osm"]);
        assert_eq!(requested_rows("all").expect("all").len(), ROWS.len());
        let err = requested_rows("baseline,osmm").expect_err("typo");
        assert!(err.to_string().contains("unknown row 'osmm'"), "{err}");
        assert!(is_seed_suffix("-s12") && !is_seed_suffix("-s") && !is_seed_suffix("-localisation-s1"));
    }

    #[test]
    fn every_row_with_a_config_fits_the_default_budget_and_shares_the_learner() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let base = row_config(&dir.join("baseline.toml"), 1, 750_000).expect("baseline");
        for &(row, _) in &ROWS {
            let p = dir.join(format!("{row}.toml"));
            if !p.exists() || row == "random" {
                continue;
            }
            let cfg = row_config(&p, 1, 750_000).unwrap_or_else(|e| panic!("{row}: {e:#}"));
            if row == "baseline-paper-learner" {
                continue;
            }
            // The map comparison is fair: the same learner, replay and loop,
            // but for what the prioritised dueling row changes by design.
            let mut l = cfg.learner.clone();
            let (mut r, mut t) = (cfg.replay.clone(), cfg.train.clone());
            if row == "dueling-per" {
                l.dueling = base.learner.dueling;
                l.optimizer = base.learner.optimizer.clone();
                r.prioritized = None;
            }
            assert_eq!(l, base.learner, "{row}: learner");
            assert_eq!(r, base.replay, "{row}: replay");
            t.eval_episodes = base.train.eval_episodes;
            if row.starts_with("rsm") {
                // Torch threads set speed, not learning: the reconstructed
                // rows run one so that each game's detector has a core.
                t.threads = base.train.threads;
            }
            assert_eq!(t, base.train, "{row}: training loop");
        }
        // A budget scales the schedules with it.
        let half = row_config(&dir.join("baseline.toml"), 2, 375_000).expect("half");
        assert_eq!(half.train.eps_decay_steps * 2, base.train.eps_decay_steps);
        assert_eq!((half.seed, half.train.total_steps), (2, 375_000));
    }
}
