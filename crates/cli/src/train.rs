//! `slamdoom train`: the DQN training loop, top to bottom (CleanRL style).
//!
//! act (epsilon-greedy over K games) -> step the pool (the learner update
//! runs while the engines step) -> store -> log -> evaluate -> checkpoint.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use slamdoom_agent::learner::Learner;
use slamdoom_agent::replay::{EpisodeEnd, Replay, ReplayIndex};
use slamdoom_agent::schedule::linear;
use slamdoom_core::Observation;
use slamdoom_core::rng::Rng;
use slamdoom_doom::EnvPool;

use crate::config::{Config, Truncation};
use crate::eval::evaluate;
use slamdoom_encode::{Encoder, FrameStack};

/// Arguments of `slamdoom train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Experiment config (TOML).
    #[arg(long)]
    pub config: PathBuf,
    /// Run directory (default runs/<name>-s<seed>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override the config's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override train.total_steps.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Where runs without --out go, as <runs-dir>/<name>-s<seed> (default
    /// $SLAMDOOM_RUNS, else runs/): keep long runs outside the checkout.
    #[arg(long)]
    pub runs_dir: Option<PathBuf>,
    /// auto (CUDA when present), cpu or cuda.
    #[arg(long, default_value = "auto")]
    pub device: String,
}

/// What a checkpoint records besides the weights. Written last, atomically:
/// it is the checkpoint's commit, naming the weights and replay files that
/// belong to it.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainerState {
    /// Environment steps done.
    pub step: u64,
    /// Learner updates done.
    pub updates: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Exploration at the checkpoint.
    pub epsilon: f64,
    /// The trainer's RNG.
    pub rng: u64,
    /// Evaluations so far (step, mean reward).
    pub evals: Vec<(u64, f64)>,
    /// Updates owed to the replay ratio at the checkpoint.
    pub owed_updates: u64,
    /// Whether learning had started.
    pub learning: bool,
    /// Episodes started in each game slot (their seeds continue from here).
    pub pool_episodes: Vec<u64>,
    /// The weights of this checkpoint, in `checkpoint/` (older runs: none,
    /// the run's `model.safetensors`).
    pub model_file: Option<String>,
    /// The replay memory of this checkpoint, in `checkpoint/` (none: the
    /// replay was not saved and a resume refills it).
    pub replay: Option<ReplayIndex>,
}

impl TrainerState {
    /// Takes in the loop's progress before a checkpoint.
    fn record(&mut self, learner: &Learner, rng: &Rng, owed_updates: u64, learning: bool, pool: &EnvPool) {
        self.updates = learner.updates();
        self.rng = rng.state();
        self.owed_updates = owed_updates;
        self.learning |= learning;
        self.pool_episodes = pool.episodes_started().to_vec();
    }
}

/// The default run directory: `<runs-dir>/<name>-s<seed>`, the runs
/// directory from `--runs-dir`, else `$SLAMDOOM_RUNS`, else `runs`.
pub fn default_run_dir(runs_dir: Option<&Path>, name: &str, seed: u64) -> PathBuf {
    runs_root(runs_dir).join(format!("{name}-s{seed}"))
}

/// The runs directory: `runs_dir` when given, else `$SLAMDOOM_RUNS`, else
/// `runs`.
pub fn runs_root(runs_dir: Option<&Path>) -> PathBuf {
    runs_dir
        .map(Path::to_path_buf)
        .or_else(|| std::env::var_os("SLAMDOOM_RUNS").filter(|v| !v.is_empty()).map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("runs"))
}

/// Parses `--device`.
pub fn device(s: &str) -> Result<tch::Device> {
    Ok(match s {
        "auto" => tch::Device::cuda_if_available(),
        "cpu" => tch::Device::Cpu,
        "cuda" => {
            if !tch::Cuda::is_available() {
                bail!("--device cuda: no CUDA device is available");
            }
            tch::Device::Cuda(0)
        }
        other => bail!("unknown device '{other}' (auto, cpu or cuda)"),
    })
}

/// Default intra-op threads: every core (the engines mostly wait while the
/// learner computes, and the update is what limits steps/s).
pub fn torch_threads(cfg: &Config) -> i32 {
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    if cfg.train.threads > 0 { cfg.train.threads as i32 } else { cores as i32 }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

/// Writes a checkpoint: the weights and the replay chunks written since the
/// last one into `checkpoint/` under names tagged with the step, then
/// `state.json` naming them (the commit: a crash before it leaves the last
/// checkpoint whole), then the run's `model.safetensors` (a link to the
/// weights, for eval and record), then deletes the files no longer named.
fn save_checkpoint(
    dir: &Path,
    learner: &Learner,
    st: &mut TrainerState,
    replay: &mut Replay,
    save_replay: bool,
) -> Result<()> {
    let ck = dir.join("checkpoint");
    std::fs::create_dir_all(&ck).with_context(|| format!("creating {}", ck.display()))?;
    let model = format!("model-{}.safetensors", st.step);
    learner.save(&ck.join(&model))?;
    st.model_file = Some(model.clone());
    st.replay = if save_replay { Some(replay.save(&ck, st.step).context("saving the replay memory")?) } else { None };
    write_atomic(&dir.join("state.json"), serde_json::to_string_pretty(st)?.as_bytes())?;
    let tmp = dir.join("model.safetensors.tmp");
    let _ = std::fs::remove_file(&tmp);
    if std::fs::hard_link(ck.join(&model), &tmp).is_err() {
        std::fs::copy(ck.join(&model), &tmp).with_context(|| format!("copying the weights to {}", tmp.display()))?;
    }
    std::fs::rename(&tmp, dir.join("model.safetensors")).context("placing model.safetensors")?;
    let keep: std::collections::HashSet<&str> =
        st.replay.iter().flat_map(ReplayIndex::files).chain(std::iter::once(model.as_str())).collect();
    for e in std::fs::read_dir(&ck).with_context(|| format!("listing {}", ck.display()))? {
        let e = e?;
        let name = e.file_name();
        if name.to_str().is_none_or(|n| !keep.contains(n)) {
            let _ = std::fs::remove_file(e.path());
        }
    }
    Ok(())
}

/// Drops the rows of a CSV log whose first column (the step) is past
/// `step`: after a resume from a checkpoint at `step`, what an interrupted
/// run logged after it is logged again.
fn truncate_log(path: &Path, step: u64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let mut kept = String::with_capacity(text.len());
    for (i, line) in text.lines().enumerate() {
        let s = line.split(',').next().and_then(|v| v.parse::<u64>().ok());
        if i == 0 || s.is_none_or(|s| s <= step) {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    if kept.len() != text.len() {
        write_atomic(path, kept.as_bytes())?;
    }
    Ok(())
}

/// Resident memory of this process in MiB (Linux; NaN elsewhere).
fn rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Runs `slamdoom train`.
pub fn run(a: TrainArgs, stop: Arc<AtomicBool>) -> Result<()> {
    let mut cfg = Config::load(&a.config)?;
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    if let Some(n) = a.steps {
        cfg.train.total_steps = n;
    }
    let run_dir = a.out.clone().unwrap_or_else(|| default_run_dir(a.runs_dir.as_deref(), &cfg.name, cfg.seed));
    if a.resume {
        let saved = Config::load(&run_dir.join("config.toml")).context("--resume needs the run's config.toml")?;
        let total = cfg.train.total_steps;
        cfg = saved;
        cfg.train.total_steps = total;
    } else if run_dir.join("state.json").exists() {
        bail!("{} already holds a run: pass --resume to continue it, or choose another --out", run_dir.display());
    }
    run_config(&cfg, &run_dir, a.resume, device(&a.device)?, &stop)?;
    Ok(())
}

/// Trains `cfg` in `run_dir` (continuing its checkpoint when `resume`),
/// then, once the budget is reached, evaluates the agent over the config's
/// evaluation games into `eval.json` and `episode.gif`.
pub fn run_config(
    cfg: &Config,
    run_dir: &Path,
    resume: bool,
    dev: tch::Device,
    stop: &AtomicBool,
) -> Result<TrainSummary> {
    for p in cfg.schedule_problems() {
        tracing::warn!("{p}");
    }
    std::fs::create_dir_all(run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    write_atomic(&run_dir.join("config.toml"), toml::to_string_pretty(cfg)?.as_bytes())?;
    tch::set_num_threads(torch_threads(cfg));
    tch::manual_seed(cfg.seed as i64);
    let sum = train(cfg, run_dir, resume, dev, stop)?;
    if sum.steps >= cfg.train.total_steps {
        let (_, trained) = load_run(run_dir, dev)?;
        let (n, eps) = (cfg.train.eval_episodes, cfg.train.eval_eps);
        let rep = evaluate(cfg, Some(&trained), n, eps, 1_000_000, Some(&run_dir.join("episode.gif")))?;
        std::fs::write(run_dir.join("eval.json"), serde_json::to_string_pretty(&rep)?)?;
        eprintln!(
            "final eval ({} episodes): reward {:.3} ± {:.3}, kills {:.2}, steps lived {:.1}; wrote eval.json, episode.gif",
            rep.episodes, rep.reward.mean, rep.reward.std, rep.kills.mean, rep.steps.mean
        );
    }
    Ok(sum)
}

/// Encodes each game's next observation (`true`: the first of an episode,
/// which resets the encoder first). Games whose encoders do real work per
/// frame (a reconstructed map: detector, tracker, fusion) run on a thread
/// each, beside one another, as the engines do; cheap ones in turn.
fn encode_all(encoders: &mut [Encoder], next: &[(Observation, bool)], frames: &mut [Vec<u8>]) -> Result<()> {
    let heavy = encoders.iter().any(Encoder::is_heavy);
    let done = slamdoom_encode::for_each_encoder(
        encoders,
        next.iter().zip(frames.iter_mut()),
        heavy,
        |e, ((obs, new), f)| {
            if *new {
                e.reset(obs)?;
            }
            e.encode(obs, f)
        },
    )?;
    done.into_iter().collect::<slamdoom_encode::Result<()>>()?;
    Ok(())
}

/// The loop itself.
pub fn train(cfg: &Config, dir: &Path, resume: bool, dev: tch::Device, stop: &AtomicBool) -> Result<TrainSummary> {
    let t = &cfg.train;
    let k = t.workers;
    let mut pool = EnvPool::new(cfg.env_config(), k, cfg.seed).context("starting the engines")?;
    let ck = dir.join("checkpoint");
    let n_actions = pool.num_actions();
    let channels = cfg.input.channels();
    let mut learner = Learner::new(cfg.learner.clone(), cfg.in_channels(), n_actions, dev)?;
    let mut st = TrainerState { rng: Rng::new(cfg.seed ^ 0x7261_6e64).state(), ..TrainerState::default() };
    if resume {
        let s = std::fs::read_to_string(dir.join("state.json")).context("reading state.json")?;
        st = serde_json::from_str(&s).context("parsing state.json")?;
        let model = st.model_file.as_ref().map_or_else(|| dir.join("model.safetensors"), |m| ck.join(m));
        learner.load(&model)?;
        learner.set_progress(st.updates, st.step);
        pool.continue_episodes(&st.pool_episodes);
        truncate_log(&dir.join("train.csv"), st.step)?;
        truncate_log(&dir.join("episodes.csv"), st.step)?;
        truncate_log(&dir.join("perception.csv"), st.step)?;
        tracing::info!(step = st.step, updates = st.updates, "resumed");
    }
    let mut rng = Rng::from_state(st.rng);
    let mut replay = Replay::new(
        cfg.replay.capacity,
        k,
        channels * slamdoom_encode::PLANE,
        channels,
        cfg.input.stack,
        cfg.replay.n_step,
        cfg.learner.gamma as f32,
        cfg.replay.prioritized.clone(),
    );
    // A resume restores the replay memory the checkpoint saved (and cuts
    // the episodes it was in the middle of: their games are gone); from a
    // checkpoint without one, the memory is refilled before updating again.
    let learn_from = match st.replay.clone().filter(|_| resume) {
        Some(idx) => {
            let t0 = Instant::now();
            replay
                .load(&ck, &idx)
                .context("restoring the replay memory (delete state.json's \"replay\" to refill it instead)")?;
            replay.cut_episodes();
            tracing::info!(slots = replay.len(), secs = t0.elapsed().as_secs_f64(), "replay memory restored");
            if st.learning { 0 } else { t.learning_starts }
        }
        None if resume => st.step + t.learning_starts.min(20_000),
        None => t.learning_starts,
    };

    let mut encoders: Vec<Encoder> = (0..k)
        .map(|i| Encoder::new(&cfg.input, cfg.env.frame_skip, slamdoom_encode::slot_seed(cfg.seed, i)))
        .collect::<Result<_, _>>()?;
    let action_names: Vec<String> = pool.envs()[0].action_set().actions.iter().map(|a| a.name.clone()).collect();
    let fb = encoders[0].frame_bytes();
    let mut frames = vec![vec![0u8; fb]; k];
    let mut stacks: Vec<FrameStack> = (0..k).map(|_| FrameStack::new(cfg.input.stack, channels)).collect();
    let mut first = vec![true; k];
    let firsts: Vec<(Observation, bool)> = pool.reset_all()?.into_iter().map(|o| (o, true)).collect();
    encode_all(&mut encoders, &firsts, &mut frames)?;
    for (i, f) in frames.iter().enumerate() {
        stacks[i].reset(f);
    }

    let mut ep_csv =
        open_csv(&dir.join("episodes.csv"), "step,episode,slot,reward,kills,steps,final_health,died", resume)?;
    let mut tr_csv = open_csv(
        &dir.join("train.csv"),
        "step,updates,sps,loss,mean_q,epsilon,recent_reward,env_s,learn_s,rss_mib,engine_restarts",
        resume,
    )?;
    let mut tb = crate::tboard::EventWriter::create(dir)?;
    let mut pe_csv = match encoders.iter().any(Encoder::is_heavy) {
        true => Some(open_csv(&dir.join("perception.csv"), PERCEPTION_HEADER, resume)?),
        false => None,
    };
    let pb = ProgressBar::new(t.total_steps).with_position(st.step);
    pb.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {per_sec} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let sb = cfg.in_channels() * slamdoom_encode::PLANE;
    let mut states = vec![0u8; k * sb];
    let mut actions = vec![0usize; k];
    let mut recent: std::collections::VecDeque<f64> = Default::default();
    let mut acc = Acc::default();
    let mut owed_updates = st.owed_updates;
    let mut learn_t0: Option<(Instant, u64)> = None;
    // Overlap the update with the engines' step only when torch runs one
    // thread: with several, its OpenMP threads and the engine processes
    // oversubscribe the cores and every parallel region waits a time slice
    // (measured: ~200 ms per update instead of 30 on 2 cores).
    let overlap = tch::get_num_threads() == 1;
    let mut last_log = (Instant::now(), st.step);
    let mut next_eval = st.step.checked_div(t.eval_every).map_or(u64::MAX, |k| (k + 1) * t.eval_every);
    let mut next_ckpt = (st.step / t.checkpoint_every.max(1) + 1) * t.checkpoint_every.max(1);

    while st.step < t.total_steps {
        if stop.load(Ordering::Relaxed) {
            say(&pb, format!("interrupted: checkpointing at step {}", st.step));
            break;
        }
        // ---- act: epsilon-greedy, one batched forward for all games ----
        st.epsilon = linear(t.eps_start, t.eps_end, t.eps_decay_steps, st.step);
        // The random draws first: the forward runs only for the games that
        // act greedily (as CleanRL does; early in training that is almost
        // none, and a batched forward costs ~1 ms of a ~15 ms step here).
        let mut need = 0;
        for a in actions.iter_mut() {
            *a = if rng.unit() < st.epsilon { rng.below(n_actions) } else { usize::MAX };
            need += usize::from(*a == usize::MAX);
        }
        if need > 0 {
            for (i, s) in stacks.iter().enumerate() {
                s.write(&mut states[i * sb..(i + 1) * sb]);
            }
            let (greedy, _) = learner.greedy(&states, k);
            for (a, g) in actions.iter_mut().zip(greedy) {
                if *a == usize::MAX {
                    *a = g;
                }
            }
        }
        // ---- step the engines; learn while they run ----
        let t_env = Instant::now();
        for (e, &a) in encoders.iter_mut().zip(&actions) {
            e.set_action(&action_names[a]);
        }
        pool.send_step(&actions)?;
        if overlap {
            learn(&mut owed_updates, &mut learner, &mut replay, &mut rng, &mut acc, st.step, t.train_every, dir)?;
        }
        let results = pool.recv_step()?;
        acc.env_s += t_env.elapsed().as_secs_f64();
        let t_learn = Instant::now();
        if !overlap {
            learn(&mut owed_updates, &mut learner, &mut replay, &mut rng, &mut acc, st.step, t.train_every, dir)?;
        }
        acc.learn_s += t_learn.elapsed().as_secs_f64();
        // ---- store: the transition of each game (crucial: the frame the
        // action was taken at, not the next one) ----
        let mut nexts = Vec::with_capacity(k);
        for (i, r) in results.into_iter().enumerate() {
            let end = episode_end(&r, cfg.replay.truncation);
            if r.crashed {
                tracing::warn!(slot = i, "engine crashed: its episode is cut short");
                replay.push(i, &frames[i], actions[i], 0.0, end, first[i]);
            } else {
                let r_scaled = (r.step.reward * t.reward_scale) as f32;
                replay.push(i, &frames[i], actions[i], r_scaled, end, first[i]);
            }
            if let Some(s) = &r.step.stats {
                st.episodes += 1;
                writeln!(
                    ep_csv,
                    "{},{},{},{:.4},{},{},{},{}",
                    st.step,
                    st.episodes,
                    i,
                    s.reward,
                    s.kills,
                    s.steps,
                    s.final_health,
                    u8::from(s.died)
                )?;
                tb.scalar("charts/episode_reward", st.step, s.reward)?;
                tb.scalar("charts/episode_kills", st.step, s.kills)?;
                tb.scalar("charts/episode_length", st.step, s.steps as f64)?;
                recent.push_back(s.reward);
                if recent.len() > 20 {
                    recent.pop_front();
                }
            }
            nexts.push(match r.next_obs {
                Some(obs) => (obs, true),
                None => (r.step.obs, false),
            });
        }
        encode_all(&mut encoders, &nexts, &mut frames)?;
        if let Some(csv) = pe_csv.as_mut() {
            for (i, e) in encoders.iter_mut().enumerate() {
                if let Some(s) = e.take_scores() {
                    log_perception(csv, &mut tb, st.step, i, &s)?;
                }
            }
        }
        for (i, (_, new)) in nexts.drain(..).enumerate() {
            if new {
                stacks[i].reset(&frames[i]);
            } else {
                stacks[i].push(&frames[i]);
            }
            first[i] = new;
        }
        st.step += k as u64;
        learner.sync_target_if_due(st.step)?;
        if st.step >= learn_from && replay.can_sample() {
            owed_updates += k as u64;
            if learn_t0.is_none() {
                learn_t0 = Some((Instant::now(), st.step));
            }
        }
        pb.set_position(st.step);
        // ---- log ----
        if st.step - last_log.1 >= 1000 || st.step >= t.total_steps {
            let sps = (st.step - last_log.1) as f64 / last_log.0.elapsed().as_secs_f64();
            let rr = if recent.is_empty() { f64::NAN } else { recent.iter().sum::<f64>() / recent.len() as f64 };
            let (l, q) = if acc.n > 0 { (acc.loss / acc.n as f64, acc.q / acc.n as f64) } else { (f64::NAN, f64::NAN) };
            writeln!(
                tr_csv,
                "{},{},{:.1},{:.5},{:.4},{:.4},{:.3},{:.2},{:.2},{:.0},{}",
                st.step,
                learner.updates(),
                sps,
                l,
                q,
                st.epsilon,
                rr,
                acc.env_s,
                acc.learn_s,
                rss_mib(),
                pool.restarts()
            )?;
            tr_csv.flush()?;
            tb.scalar("charts/sps", st.step, sps)?;
            tb.scalar("charts/epsilon", st.step, st.epsilon)?;
            if acc.n > 0 {
                tb.scalar("losses/td_loss", st.step, l)?;
                tb.scalar("losses/mean_q", st.step, q)?;
            }
            tb.flush()?;
            ep_csv.flush()?;
            if let Some(csv) = pe_csv.as_mut() {
                csv.flush()?;
            }
            let msg = format!("eps {:.2} loss {l:.4} Q {q:.3} R20 {rr:.2} upd {}", st.epsilon, learner.updates());
            if pb.is_hidden() && st.step % 10_000 < k as u64 * 500 {
                // No terminal (CI, a log file): a plain line every ~10k steps.
                eprintln!("[train] step {}/{} {sps:.0} steps/s {msg}", st.step, t.total_steps);
            }
            pb.set_message(msg);
            acc = Acc::default();
            last_log = (Instant::now(), st.step);
        }
        // ---- evaluate, checkpoint ----
        if st.step >= next_eval {
            next_eval += t.eval_every;
            let rep =
                pb.suspend(|| evaluate(cfg, Some(&learner), t.eval_episodes, t.eval_eps, cfg.seed + st.step, None))?;
            say(
                &pb,
                format!(
                    "eval @ {}: reward {:.2} ± {:.2}, kills {:.2}, steps {:.0}",
                    st.step, rep.reward.mean, rep.reward.std, rep.kills.mean, rep.steps.mean
                ),
            );
            st.evals.push((st.step, rep.reward.mean));
            tb.scalar("eval/reward", st.step, rep.reward.mean)?;
            tb.scalar("eval/kills", st.step, rep.kills.mean)?;
            tb.scalar("eval/steps_lived", st.step, rep.steps.mean)?;
        }
        if st.step >= next_ckpt {
            next_ckpt += t.checkpoint_every;
            st.record(&learner, &rng, owed_updates, learn_t0.is_some(), &pool);
            let t0 = Instant::now();
            save_checkpoint(dir, &learner, &mut st, &mut replay, t.checkpoint_replay)?;
            tracing::debug!(secs = t0.elapsed().as_secs_f64(), "checkpoint");
        }
    }
    st.record(&learner, &rng, owed_updates, learn_t0.is_some(), &pool);
    let t_ck = Instant::now();
    save_checkpoint(dir, &learner, &mut st, &mut replay, t.checkpoint_replay)?;
    if t.checkpoint_replay {
        eprintln!(
            "checkpoint with the replay memory ({} slots) in {:.1} s",
            replay.len(),
            t_ck.elapsed().as_secs_f64()
        );
    }
    pb.finish_and_clear();
    drop(pool);
    crate::plot::learning_curve(dir).context("plotting the learning curve")?;
    eprintln!("run {} at step {} ({} updates, {} episodes)", dir.display(), st.step, st.updates, st.episodes);
    let train_sps = learn_t0.map(|(t0, s0)| (st.step - s0) as f64 / t0.elapsed().as_secs_f64()).unwrap_or(f64::NAN);
    Ok(TrainSummary { steps: st.step, updates: st.updates, episodes: st.episodes, train_sps })
}

/// How a pool step left its episode, for the replay: a death or the
/// scenario's goal terminates it; the time limit and an engine crash
/// truncate it, unless `rule` stores truncations as terminal (as DeepMind's
/// 2015 code, and so the paper, did).
pub fn episode_end(r: &slamdoom_doom::PoolStep, rule: Truncation) -> EpisodeEnd {
    let truncated = r.crashed || r.step.stats.as_ref().is_some_and(|s| s.timed_out && !s.died);
    match (r.step.done || r.crashed, truncated, rule) {
        (false, _, _) => EpisodeEnd::Running,
        (true, true, Truncation::Bootstrap) => EpisodeEnd::Truncated,
        (true, _, _) => EpisodeEnd::Terminated,
    }
}

/// What a finished (or interrupted) training run reports.
#[derive(Clone, Debug, Serialize)]
pub struct TrainSummary {
    /// Environment steps done.
    pub steps: u64,
    /// Updates done.
    pub updates: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Environment steps per second from the first update to the end.
    pub train_sps: f64,
}

#[derive(Default)]
struct Acc {
    loss: f64,
    q: f64,
    n: u32,
    /// Seconds in pool steps (and overlapped updates), in sequential updates.
    env_s: f64,
    learn_s: f64,
}

/// Does the updates owed (one per `train_every` environment steps).
#[allow(clippy::too_many_arguments)] // the loop's state, passed explicitly
fn learn(
    owed: &mut u64,
    learner: &mut Learner,
    replay: &mut Replay,
    rng: &mut Rng,
    acc: &mut Acc,
    step: u64,
    every: u64,
    dir: &Path,
) -> Result<()> {
    while *owed >= every && replay.can_sample() {
        *owed -= every;
        let batch = replay.sample(learner.config().batch_size, rng, step);
        let u = learner
            .update(&batch)
            .map_err(|e| anyhow::anyhow!("{e}; the last good checkpoint is in {}", dir.display()))?;
        replay.update_priorities(&batch.slots, &u.td_abs);
        acc.loss += u.loss;
        acc.q += u.mean_q;
        acc.n += 1;
    }
    Ok(())
}

/// Prints a line above the progress bar, or plainly when there is no bar.
/// The columns of `perception.csv`: one row per finished episode of a
/// reconstructed map, scored against the ground truth on the observations
/// (the objects' columns empty when the engine sent no labels buffer).
const PERCEPTION_HEADER: &str = "step,slot,frames,ate_rmse,tracked_fraction,fused_fraction,restarts,wall_iou,\
wall_precision,wall_recall,chamfer,object_precision,object_recall,object_error";

/// One episode's perception scores to `perception.csv` and TensorBoard's
/// `perception/`.
fn log_perception(
    csv: &mut impl Write,
    tb: &mut crate::tboard::EventWriter,
    step: u64,
    slot: usize,
    s: &slamdoom_perception::EpisodeScores,
) -> Result<()> {
    let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.4}"));
    writeln!(
        csv,
        "{step},{slot},{},{:.3},{:.4},{:.4},{},{:.4},{:.4},{:.4},{:.3},{},{},{}",
        s.frames,
        s.ate_rmse,
        s.tracked_fraction,
        s.fused_fraction,
        s.restarts,
        s.wall_iou,
        s.wall_precision,
        s.wall_recall,
        s.chamfer,
        opt(s.object_precision),
        opt(s.object_recall),
        opt(s.object_error)
    )?;
    for (tag, v) in [
        ("perception/ate_rmse", Some(s.ate_rmse)),
        ("perception/tracked_fraction", Some(s.tracked_fraction)),
        ("perception/restarts", Some(s.restarts as f64)),
        ("perception/wall_iou", Some(s.wall_iou)),
        ("perception/wall_precision", Some(s.wall_precision)),
        ("perception/wall_recall", Some(s.wall_recall)),
        ("perception/object_precision", s.object_precision),
        ("perception/object_recall", s.object_recall),
        ("perception/object_error", s.object_error),
    ] {
        if let Some(v) = v {
            tb.scalar(tag, step, v)?;
        }
    }
    Ok(())
}

fn say(pb: &ProgressBar, line: String) {
    if pb.is_hidden() { eprintln!("{line}") } else { pb.println(line) }
}

fn open_csv(path: &Path, header: &str, append: bool) -> Result<std::io::BufWriter<std::fs::File>> {
    // A run killed before its first flush leaves an empty file: it gets
    // its header on resume too.
    let has_rows = std::fs::metadata(path).is_ok_and(|m| m.len() > 0);
    let f = std::fs::OpenOptions::new()
        .create(true)
        .append(append)
        .write(true)
        .truncate(!append)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    if !(append && has_rows) {
        writeln!(w, "{header}")?;
        w.flush()?;
    }
    Ok(w)
}

/// Loads a trained learner from a run directory.
pub fn load_run(dir: &Path, dev: tch::Device) -> Result<(Config, Learner)> {
    let cfg = Config::load(&dir.join("config.toml"))
        .with_context(|| format!("{} is not a run directory (no config.toml)", dir.display()))?;
    let env = slamdoom_doom::Env::new(cfg.env_config())?;
    let n = env.num_actions();
    drop(env);
    let mut l = Learner::new(cfg.learner.clone(), cfg.in_channels(), n, dev)?;
    l.load(&dir.join("model.safetensors"))?;
    Ok((cfg, l))
}

#[cfg(test)]
mod tests {
    use super::*;
    use slamdoom_doom::{EpisodeStats, PoolStep, Step};

    fn pool_step(done: bool, crashed: bool, stats: Option<EpisodeStats>) -> PoolStep {
        let step = Step { obs: Default::default(), reward: 0.0, engine_reward: 0.0, done, stats };
        PoolStep { step, next_obs: None, crashed }
    }

    #[test]
    fn deaths_terminate_and_time_outs_and_crashes_truncate() {
        let died = EpisodeStats { died: true, ..Default::default() };
        let timed_out = EpisodeStats { timed_out: true, ..Default::default() };
        let goal = EpisodeStats::default(); // e.g. basic's monster killed
        let b = Truncation::Bootstrap;
        assert_eq!(episode_end(&pool_step(false, false, None), b), EpisodeEnd::Running);
        assert_eq!(episode_end(&pool_step(true, false, Some(died.clone())), b), EpisodeEnd::Terminated);
        assert_eq!(episode_end(&pool_step(true, false, Some(goal)), b), EpisodeEnd::Terminated);
        assert_eq!(episode_end(&pool_step(true, false, Some(timed_out.clone())), b), EpisodeEnd::Truncated);
        assert_eq!(episode_end(&pool_step(true, true, None), b), EpisodeEnd::Truncated);
        // The 2015 rule stores every end as terminal.
        let t = Truncation::Terminal;
        assert_eq!(episode_end(&pool_step(true, false, Some(timed_out)), t), EpisodeEnd::Terminated);
        assert_eq!(episode_end(&pool_step(true, true, None), t), EpisodeEnd::Terminated);
        assert_eq!(episode_end(&pool_step(false, false, None), t), EpisodeEnd::Running);
    }
}
