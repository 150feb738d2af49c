//! `Env`: one game, stepped synchronously.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use slamdoom_core::{GameVars, Observation, Pose, Sectors};

use crate::actions::{ActionSet, ActionSetKind};
use crate::protocol::{self, FIXED_VARS, Layout, op};
use crate::python::PythonEnv;
use crate::worker::Worker;
use crate::{Error, Result};

/// Resolutions the engine accepts (ViZDoom's `ScreenResolution` names).
pub const RESOLUTIONS: &[(usize, usize)] = &[
    (160, 120),
    (200, 125),
    (200, 150),
    (256, 144),
    (256, 160),
    (256, 192),
    (320, 180),
    (320, 200),
    (320, 240),
    (320, 256),
    (400, 225),
    (400, 250),
    (400, 300),
    (512, 288),
    (512, 320),
    (512, 384),
    (640, 360),
    (640, 400),
    (640, 480),
    (800, 450),
    (800, 500),
    (800, 600),
    (1024, 576),
    (1024, 640),
    (1024, 768),
    (1280, 720),
    (1280, 800),
    (1280, 960),
    (1280, 1024),
    (1600, 1200),
    (1920, 1080),
];

/// Which reward an environment reports as `Step::reward`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardKind {
    /// The paper's R = Δh/100 + Δk (health change, kill indicator).
    #[default]
    Paper,
    /// The scenario's own reward as the engine computes it.
    Engine,
}

/// Which per-step buffers and ground truth the engine produces. Each one
/// costs engine time: ask only for what the consumer reads.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Buffers {
    /// Depth buffer.
    pub depth: bool,
    /// Labels buffer and label list (visible objects).
    pub labels: bool,
    /// All objects on the level.
    pub objects: bool,
    /// Sector geometry (sent once per episode).
    pub sectors: bool,
}

impl Buffers {
    /// Everything on.
    pub fn all() -> Self {
        Self { depth: true, labels: true, objects: true, sectors: true }
    }
}

/// How to build one game.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Scenario name (a `.cfg` the wheel ships, e.g. `deathmatch`, `basic`)
    /// or a path to a `.cfg` file. Default `deathmatch` (the paper's).
    pub scenario: String,
    /// Frame width in pixels (default 320).
    pub width: usize,
    /// Frame height in pixels (default 240).
    pub height: usize,
    /// Game tics per agent step (default 4).
    pub frame_skip: u32,
    /// Which buffers to produce.
    pub buffers: Buffers,
    /// Action set (default: the paper's 13 actions).
    pub actions: ActionSetKind,
    /// Reward reported by `step` (default: the paper's).
    pub reward: RewardKind,
    /// Make the player invulnerable (`god` cheat) for long continuous runs.
    pub god_mode: bool,
    /// Episode length in tics; `None` keeps the scenario's.
    pub episode_timeout: Option<u32>,
    /// How long to wait for any one reply of the engine, seconds (default 30).
    pub reply_timeout_s: f64,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            scenario: "deathmatch".into(),
            width: 320,
            height: 240,
            frame_skip: 4,
            buffers: Buffers::default(),
            actions: ActionSetKind::Paper,
            reward: RewardKind::Paper,
            god_mode: false,
            episode_timeout: None,
            reply_timeout_s: 30.0,
        }
    }
}

impl EnvConfig {
    /// Checks the values that can be checked without the engine.
    pub fn validate(&self) -> Result<()> {
        if !RESOLUTIONS.contains(&(self.width, self.height)) {
            let list: Vec<String> = RESOLUTIONS.iter().map(|(w, h)| format!("{w}x{h}")).collect();
            return Err(Error::Config(format!(
                "resolution {}x{} is not one the engine renders; choose one of {}",
                self.width,
                self.height,
                list.join(", ")
            )));
        }
        if self.frame_skip == 0 || self.frame_skip > 64 {
            return Err(Error::Config(format!("frame_skip must be 1..=64, got {}", self.frame_skip)));
        }
        if !self.reply_timeout_s.is_finite() || self.reply_timeout_s <= 0.0 {
            return Err(Error::Config("reply_timeout_s must be positive".into()));
        }
        Ok(())
    }
}

/// What an environment learned about its game at start-up.
#[derive(Clone, Debug)]
pub struct GameInfo {
    /// The scenario file.
    pub scenario_path: PathBuf,
    /// Names of the scenario's own game variables (in `GameVars::extra`).
    pub extra_vars: Vec<String>,
    /// Episode length in tics.
    pub episode_timeout: u32,
    /// The worker's process id (its process group id too).
    pub worker_pid: u32,
}

/// Summary of one finished episode.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    /// Sum of `Step::reward` (the configured reward).
    pub reward: f64,
    /// The engine's own total reward.
    pub engine_reward: f64,
    /// Kills (KILLCOUNT at the end).
    pub kills: f64,
    /// Agent steps lived.
    pub steps: u32,
    /// Health at the end.
    pub final_health: f64,
    /// The player died.
    pub died: bool,
    /// The episode hit its time limit (false when the scenario's own goal
    /// ended it, e.g. `basic`'s monster killed).
    pub timed_out: bool,
}

/// The result of one `step`.
#[derive(Clone, Debug)]
pub struct Step {
    /// The observation after the action (the last frame again when terminal).
    pub obs: Observation,
    /// The configured reward of this step.
    pub reward: f64,
    /// The engine's own reward of this step.
    pub engine_reward: f64,
    /// The episode ended with this step.
    pub done: bool,
    /// Summary of the episode, when `done`.
    pub stats: Option<EpisodeStats>,
}

/// The paper's reward: R = Δh/100 + Δk, with Δh clamped to [-100, 100] and
/// Δk the indicator of a kill since the last step.
pub fn paper_reward(prev: &GameVars, now: &GameVars) -> f64 {
    let dh = (now.health - prev.health).clamp(-100.0, 100.0);
    let dk = if now.kills > prev.kills { 1.0 } else { 0.0 };
    dh / 100.0 + dk
}

/// One ViZDoom game in a worker process.
pub struct Env {
    cfg: EnvConfig,
    worker: Worker,
    layout: Layout,
    names: protocol::Names,
    info: GameInfo,
    actions: ActionSet,
    timeout: Duration,
    last_vars: GameVars,
    sectors: Option<Arc<Sectors>>,
    running: bool,
    stats: EpisodeStats,
}

fn vars_from(raw: &[f64]) -> GameVars {
    let g = |i: usize| raw.get(i).copied().unwrap_or(0.0);
    GameVars {
        kills: g(0),
        health: g(1),
        armor: g(2),
        weapon: g(3),
        ammo: g(4),
        dead: g(9) != 0.0,
        extra: raw.get(FIXED_VARS..).map(<[f64]>::to_vec).unwrap_or_default(),
    }
}

fn pose_from(raw: &[f64]) -> Pose {
    let g = |i: usize| raw.get(i).copied().unwrap_or(0.0);
    Pose::from_engine(g(5), g(6), g(7), g(8))
}

impl Env {
    /// Starts a game (locating the Python environment first).
    pub fn new(cfg: EnvConfig) -> Result<Self> {
        let py = PythonEnv::locate()?;
        Self::with_python(cfg, &py)
    }

    /// Starts a game with a given Python environment.
    pub fn with_python(cfg: EnvConfig, py: &PythonEnv) -> Result<Self> {
        cfg.validate()?;
        let scenario_path = py.scenario_path(&cfg.scenario)?;
        let text = std::fs::read_to_string(&scenario_path)
            .map_err(|e| Error::Config(format!("cannot read {}: {e}", scenario_path.display())))?;
        let actions = ActionSet::new(cfg.actions, &crate::scenario::available_buttons(&text));
        if actions.is_empty() {
            return Err(Error::Config(format!("scenario {} has no binary buttons to act with", cfg.scenario)));
        }
        let init = serde_json::json!({
            "scenario_path": scenario_path,
            "resolution": format!("RES_{}X{}", cfg.width, cfg.height),
            "frame_skip": cfg.frame_skip,
            "depth": cfg.buffers.depth,
            "labels": cfg.buffers.labels,
            "objects": cfg.buffers.objects,
            "sectors": cfg.buffers.sectors,
            "buttons": actions.buttons,
            "actions": actions.vectors(),
            "god": cfg.god_mode,
            "episode_timeout": cfg.episode_timeout,
        });
        let timeout = Duration::from_secs_f64(cfg.reply_timeout_s);
        let mut worker = Worker::spawn(&py.python, &[])?;
        worker.send(op::INIT, init.to_string().as_bytes())?;
        let body = protocol::check_status(worker.recv(timeout.max(Duration::from_secs(60)))?)?;
        let desc: serde_json::Value =
            serde_json::from_slice(body).map_err(|e| Error::Protocol(format!("bad INIT reply: {e}")))?;
        let extra_vars = desc["game_variables"]
            .as_array()
            .map(|a| a.iter().skip(FIXED_VARS).filter_map(|v| v.as_str().map(str::to_owned)).collect())
            .unwrap_or_default();
        let info = GameInfo {
            scenario_path,
            extra_vars,
            episode_timeout: desc["episode_timeout"].as_u64().unwrap_or(0) as u32,
            worker_pid: worker.pid(),
        };
        let layout = Layout {
            width: cfg.width,
            height: cfg.height,
            depth: cfg.buffers.depth,
            labels: cfg.buffers.labels,
            objects: cfg.buffers.objects,
        };
        Ok(Self {
            cfg,
            worker,
            layout,
            names: protocol::Names::default(),
            info,
            actions,
            timeout,
            last_vars: GameVars::default(),
            sectors: None,
            running: false,
            stats: EpisodeStats::default(),
        })
    }

    /// The configuration this game was built with.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// Start-up information.
    pub fn info(&self) -> &GameInfo {
        &self.info
    }

    /// The action set in use.
    pub fn action_set(&self) -> &ActionSet {
        &self.actions
    }

    /// The level geometry of the current episode (when sectors are enabled).
    pub fn sectors(&self) -> Option<&Arc<Sectors>> {
        self.sectors.as_ref()
    }

    /// Number of actions.
    pub fn num_actions(&self) -> usize {
        self.actions.len()
    }

    /// Starts a new episode with this seed; returns its first observation.
    pub fn reset(&mut self, seed: u64) -> Result<Observation> {
        self.send_reset(seed)?;
        self.recv_reset()
    }

    /// Takes one action (an index into the action set).
    pub fn step(&mut self, action: usize) -> Result<Step> {
        self.send_step(action)?;
        self.recv_step()
    }

    /// First half of `reset`: sends the request.
    pub fn send_reset(&mut self, seed: u64) -> Result<()> {
        self.running = false;
        self.worker.send(op::RESET, &seed.to_le_bytes())
    }

    /// Second half of `reset`: waits for the first observation.
    pub fn recv_reset(&mut self) -> Result<Observation> {
        let reply = self.recv_reply()?;
        let obs = self.make_obs(reply)?;
        self.sectors = obs.sectors.clone();
        self.stats = EpisodeStats { final_health: obs.vars.health, ..EpisodeStats::default() };
        self.running = !obs.terminal;
        self.last_vars = obs.vars.clone();
        Ok(obs)
    }

    /// First half of `step`: validates and sends the action.
    pub fn send_step(&mut self, action: usize) -> Result<()> {
        if !self.running {
            return Err(Error::NoEpisode);
        }
        if action >= self.actions.len() {
            return Err(Error::InvalidAction { index: action, len: self.actions.len() });
        }
        self.worker.send(op::STEP, &(action as u32).to_le_bytes())
    }

    /// Second half of `step`: waits for the observation and scores it.
    pub fn recv_step(&mut self) -> Result<Step> {
        let reply = self.recv_reply()?;
        let engine_reward = reply.reward;
        let total = reply.total_reward;
        let obs = self.make_obs(reply)?;
        let reward = match self.cfg.reward {
            RewardKind::Paper => paper_reward(&self.last_vars, &obs.vars),
            RewardKind::Engine => engine_reward,
        };
        let s = &mut self.stats;
        s.reward += reward;
        s.engine_reward = total;
        s.steps += 1;
        s.kills = obs.vars.kills;
        s.final_health = obs.vars.health;
        let done = obs.terminal;
        let stats = done.then(|| {
            s.died = obs.vars.dead || obs.vars.health <= 0.0;
            // Neither death nor time-out: the scenario's goal ended it (e.g.
            // `basic` ends when its monster dies).
            s.timed_out = !s.died && self.info.episode_timeout > 0 && obs.tic + 1 >= self.info.episode_timeout;
            s.clone()
        });
        self.running = !done;
        self.last_vars = obs.vars.clone();
        Ok(Step { obs, reward, engine_reward, done, stats })
    }

    fn recv_reply(&mut self) -> Result<protocol::Reply> {
        let msg = self.worker.recv(self.timeout);
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                self.running = false;
                if e.is_crash() {
                    self.worker.kill();
                }
                return Err(e);
            }
        };
        let body = match protocol::check_status(msg) {
            Ok(b) => b,
            Err(Error::Rejected(m)) if m.starts_with("engine:") => {
                self.running = false;
                let pid = self.worker.pid();
                let stderr = self.worker.stderr_tail();
                self.worker.kill();
                return Err(Error::Crashed { pid, reason: m, stderr });
            }
            Err(e) => return Err(e),
        };
        protocol::decode_observation(body, &self.layout, &mut self.names)
    }

    fn make_obs(&mut self, reply: protocol::Reply) -> Result<Observation> {
        let mut vars = vars_from(&reply.vars);
        vars.dead |= reply.dead;
        let pose = pose_from(&reply.vars);
        let mut obs = Observation {
            width: self.cfg.width,
            height: self.cfg.height,
            vars,
            pose,
            tic: reply.tic,
            sectors: reply.sectors.map(Arc::new),
            terminal: reply.done,
            ..Observation::default()
        };
        match reply.frame {
            Some(f) => {
                obs.rgb = f.rgb;
                obs.depth = f.depth;
                obs.labels_buffer = f.labels_buffer;
                obs.labels = f.labels;
                obs.objects = f.objects;
            }
            // The worker resends the last frame at the end of an episode, so
            // a frame is always there unless the episode never started.
            None => return Err(Error::Protocol("observation without a frame".into())),
        }
        Ok(obs)
    }

    /// The worker's process id.
    pub fn worker_pid(&self) -> u32 {
        self.worker.pid()
    }

    /// Closes the game now (also done on drop).
    pub fn close(mut self) {
        self.worker.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_reward_known_answers() {
        let v = |h: f64, k: f64| GameVars { health: h, kills: k, ..GameVars::default() };
        assert_eq!(paper_reward(&v(100.0, 0.0), &v(100.0, 1.0)), 1.0);
        assert_eq!(paper_reward(&v(100.0, 0.0), &v(75.0, 0.0)), -0.25);
        assert_eq!(paper_reward(&v(50.0, 1.0), &v(75.0, 3.0)), 1.25); // kill is an indicator
        assert_eq!(paper_reward(&v(100.0, 0.0), &v(-150.0, 0.0)), -1.0); // Δh clamped
    }

    #[test]
    fn bad_resolution_and_frame_skip_are_rejected() {
        let cfg = EnvConfig { width: 321, ..EnvConfig::default() };
        assert!(matches!(cfg.validate(), Err(Error::Config(m)) if m.contains("321x240")));
        let cfg = EnvConfig { frame_skip: 0, ..EnvConfig::default() };
        assert!(cfg.validate().is_err());
        assert!(EnvConfig::default().validate().is_ok());
    }
}
