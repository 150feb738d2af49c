//! `slamdoom._native`: the Rust side of the Python package. Two classes,
//! both configured by one JSON spec (`{"env": EnvConfig, "input":
//! InputConfig, "raw": bool}`, the same serde structs the TOML configs
//! use, unknown keys refused):
//!
//! - `Game`: one ViZDoom game in its worker process and its [`Encoder`]
//!   (84x84 grey FPV and the rendered semantic map);
//! - `Pool`: `num_envs` games stepped together over
//!   [`slamdoom_doom::EnvPool::step_each`] (each game on a thread of its
//!   own: its step, the reset of a finished episode, the restart of a
//!   crashed engine and its encoding, while the other engines run), handed
//!   to Python in batch form (one buffer per kind of data).
//!
//! The Python wrappers in `python/slamdoom/` turn these into Gymnasium's
//! `Env` and `VectorEnv`. Every call that waits on an engine releases the
//! GIL. Errors reach Python as `RuntimeError` (engine, map) or
//! `ValueError` (a bad spec) with the Rust message.

use std::sync::Mutex;

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use serde::Deserialize;
use slamdoom_core::Observation;
use slamdoom_doom::{Env, EnvConfig, EnvPool, EpisodeStats, PoolStep};
use slamdoom_encode::{Encoder, InputConfig, slot_seed};

/// What `Game` and `Pool` are built from.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Spec {
    /// The game (scenario, resolution, frame skip, actions, reward).
    #[serde(default)]
    env: EnvConfig,
    /// What the agent sees (`fpv`, `map`, `render`, `perception`; `stack`
    /// is ignored: Python stacks frames with its own wrappers).
    #[serde(default)]
    input: InputConfig,
    /// Also hand back the raw RGB frame (height x width x 3).
    #[serde(default)]
    raw: bool,
}

impl Spec {
    fn parse(json: &str) -> PyResult<Self> {
        let spec: Spec = serde_json::from_str(json).map_err(|e| PyValueError::new_err(e.to_string()))?;
        spec.env.validate().map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(spec)
    }

    /// The engine's settings with the buffers the input needs (as the
    /// trainer asks for them: the labels only for an oracle's visible
    /// objects, depth only for the reconstructed map).
    fn env_config(&self) -> EnvConfig {
        self.input.env_config(&self.env)
    }

    fn encoder(&self, seed: u64) -> PyResult<Encoder> {
        Encoder::new(&self.input, self.env.frame_skip, seed).map_err(runtime)
    }
}

fn runtime(e: impl std::fmt::Display) -> PyErr {
    PyRuntimeError::new_err(e.to_string())
}

/// One encoded observation, in Rust, before it becomes Python objects.
struct Encoded {
    planes: Vec<u8>,
    rgb: Option<(Vec<u8>, usize, usize)>,
    vars: [f64; 4],
    pose: Option<[f64; 4]>,
}

fn encode(enc: &mut Encoder, obs: &Observation, new_episode: bool, raw: bool) -> Result<Encoded, String> {
    if new_episode {
        enc.reset(obs).map_err(|e| e.to_string())?;
    }
    let mut planes = vec![0u8; enc.frame_bytes()];
    enc.encode(obs, &mut planes).map_err(|e| e.to_string())?;
    Ok(Encoded {
        planes,
        rgb: raw.then(|| (obs.rgb.clone(), obs.height, obs.width)),
        vars: [obs.vars.kills, obs.vars.health, obs.vars.ammo, obs.vars.armor],
        pose: enc.map_pose().map(|p| [p.x, p.y, p.z, p.yaw]),
    })
}

/// One step's outcome in Rust.
struct Outcome {
    obs: Encoded,
    reward: f64,
    terminated: bool,
    truncated: bool,
    stats: Option<EpisodeStats>,
    crashed: bool,
    /// With autoreset: the terminal observation (`obs` is then the next
    /// episode's first).
    final_obs: Option<Encoded>,
}

impl Outcome {
    /// An episode's first observation (after a reset).
    fn first(obs: Encoded) -> Self {
        Self { obs, reward: 0.0, terminated: false, truncated: false, stats: None, crashed: false, final_obs: None }
    }

    /// A step's: its reward (none from a crashed engine, whose episode is
    /// lost), and whether the episode ended (terminated or cut short).
    fn of_step(
        obs: Encoded,
        reward: f64,
        done: bool,
        stats: Option<EpisodeStats>,
        crashed: bool,
        final_obs: Option<Encoded>,
    ) -> Self {
        let (terminated, truncated) = ends(done, stats.as_ref(), crashed);
        let reward = if crashed { 0.0 } else { reward };
        Self { obs, reward, terminated, truncated, stats, crashed, final_obs }
    }
}

/// `Ok` when `action` is one of the `n` actions of the game(s) (`what`
/// says whose: "this game has", "these games have").
fn check_action(action: usize, n: usize, what: &str) -> PyResult<()> {
    if action < n {
        Ok(())
    } else {
        Err(PyValueError::new_err(format!("action {action} is out of range: {what} {n} actions")))
    }
}

fn ends(done: bool, stats: Option<&EpisodeStats>, crashed: bool) -> (bool, bool) {
    match (done, stats) {
        (false, _) => (false, false),
        // A crashed engine's episode is cut short: truncated.
        _ if crashed => (false, true),
        (true, Some(s)) => (!s.timed_out, s.timed_out),
        (true, None) => (false, true),
    }
}

fn obs_dict<'py>(py: Python<'py>, e: &Encoded, planes_per_obs: usize) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let plane = slamdoom_encode::PLANE;
    let mut off = 0;
    for (i, name) in ["fpv", "map"].iter().enumerate() {
        if i < planes_per_obs.min(2) && off + plane <= e.planes.len() {
            d.set_item(*name, PyBytes::new(py, &e.planes[off..off + plane]))?;
            off += plane;
        }
    }
    if let Some((rgb, h, w)) = &e.rgb {
        d.set_item("rgb", PyBytes::new(py, rgb))?;
        d.set_item("rgb_shape", (*h, *w, 3usize))?;
    }
    Ok(d)
}

fn info_dict<'py>(py: Python<'py>, e: &Encoded, stats: Option<&EpisodeStats>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("kills", e.vars[0])?;
    d.set_item("health", e.vars[1])?;
    d.set_item("ammo", e.vars[2])?;
    d.set_item("armor", e.vars[3])?;
    if let Some(p) = e.pose {
        d.set_item("pose", (p[0], p[1], p[2], p[3]))?;
    }
    if let Some(s) = stats {
        d.set_item("episode", episode_dict(py, s)?)?;
    }
    Ok(d)
}

/// An episode's statistics (`info["episode"]` at its end).
fn episode_dict<'py>(py: Python<'py>, s: &EpisodeStats) -> PyResult<Bound<'py, PyDict>> {
    let ep = PyDict::new(py);
    ep.set_item("reward", s.reward)?;
    ep.set_item("kills", s.kills)?;
    ep.set_item("steps", s.steps)?;
    ep.set_item("final_health", s.final_health)?;
    ep.set_item("died", s.died)?;
    ep.set_item("timed_out", s.timed_out)?;
    Ok(ep)
}

fn outcome_tuple<'py>(py: Python<'py>, o: &Outcome, planes: usize) -> PyResult<Bound<'py, PyAny>> {
    let info = info_dict(py, &o.obs, o.stats.as_ref())?;
    if o.crashed {
        info.set_item("engine_restarted", true)?;
    }
    let fin = match &o.final_obs {
        Some(f) => Some((obs_dict(py, f, planes)?, info_dict(py, f, o.stats.as_ref())?)),
        None => None,
    };
    (obs_dict(py, &o.obs, planes)?, o.reward, o.terminated, o.truncated, info, fin)
        .into_pyobject(py)
        .map(|b| b.into_any())
}

/// A pool's step (or reset) as Python gets it: one buffer per kind of
/// data for all the games, so that the wrapper makes each batched array
/// with one call instead of one per game:
/// `(planes, rgb, rewards, terminated, truncated, vars, poses, events)`:
/// - `planes`: bytes, game-major, each game's planes channel-major 84x84;
/// - `rgb`: bytes of every game's `height x width x 3` frame, or `None`;
/// - `rewards`, `terminated`, `truncated`: a list each;
/// - `vars`: kills, health, ammo, armor of each game, flattened;
/// - `poses`: x, y, z, yaw of each game, flattened, or `None` without a
///   map pose;
/// - `events`: `(slot, final, episode, restarted)` for the games whose
///   episode ended this step (`final`: `(obs, info)` of the terminal step,
///   `episode`: the episode's statistics, `restarted`: its engine crashed
///   and was replaced). Empty most steps.
fn batch_tuple<'py>(py: Python<'py>, outs: &[Outcome], planes: usize) -> PyResult<Bound<'py, PyAny>> {
    let len = outs.first().map_or(0, |o| o.obs.planes.len());
    if outs.iter().any(|o| o.obs.planes.len() != len) {
        return Err(runtime("the games' observations differ in size"));
    }
    let plane_bytes = PyBytes::new_with(py, len * outs.len(), |buf| {
        for (chunk, o) in buf.chunks_exact_mut(len.max(1)).zip(outs) {
            chunk.copy_from_slice(&o.obs.planes);
        }
        Ok(())
    })?;
    let rgb = match outs.first().and_then(|o| o.obs.rgb.as_ref()) {
        Some((first, _, _)) => {
            let n = first.len();
            Some(PyBytes::new_with(py, n * outs.len(), |buf| {
                for (chunk, o) in buf.chunks_exact_mut(n.max(1)).zip(outs) {
                    let (rgb, _, _) = o.obs.rgb.as_ref().ok_or_else(|| runtime("a game lost its RGB frame"))?;
                    chunk.copy_from_slice(rgb);
                }
                Ok(())
            })?)
        }
        None => None,
    };
    let rewards: Vec<f64> = outs.iter().map(|o| o.reward).collect();
    let terminated: Vec<bool> = outs.iter().map(|o| o.terminated).collect();
    let truncated: Vec<bool> = outs.iter().map(|o| o.truncated).collect();
    let vars: Vec<f64> = outs.iter().flat_map(|o| o.obs.vars).collect();
    let poses: Option<Vec<f64>> = outs.iter().map(|o| o.obs.pose).collect::<Option<Vec<_>>>().map(|p| p.concat());
    let mut events = Vec::new();
    for (i, o) in outs.iter().enumerate() {
        if o.final_obs.is_none() && o.stats.is_none() && !o.crashed {
            continue;
        }
        let fin = match &o.final_obs {
            Some(f) => Some((obs_dict(py, f, planes)?, info_dict(py, f, o.stats.as_ref())?)),
            None => None,
        };
        let episode = o.stats.as_ref().map(|s| episode_dict(py, s)).transpose()?;
        events.push((i, fin, episode, o.crashed).into_pyobject(py)?.into_any());
    }
    (plane_bytes, rgb, rewards, terminated, truncated, vars, poses, events).into_pyobject(py).map(|b| b.into_any())
}

struct GameInner {
    env: Option<Env>,
    enc: Encoder,
    spec: Spec,
    done: bool,
}

/// One game: `Game(spec_json)`; `reset(seed)` and `step(action)` return
/// Python dicts of bytes (the wrapper makes arrays of them).
#[pyclass(module = "slamdoom._native")]
struct Game {
    inner: Mutex<GameInner>,
    planes: usize,
    num_actions: usize,
    action_names: Vec<String>,
}

/// Runs `f` on the state behind `m` with the GIL released (engine waits
/// must not stop other Python threads).
fn detached<S: Send, T: Send>(
    py: Python<'_>,
    m: &Mutex<S>,
    f: impl FnOnce(&mut S) -> PyResult<T> + Send,
) -> PyResult<T> {
    py.detach(|| {
        let mut g = m.lock().map_err(|_| runtime("a previous call panicked"))?;
        f(&mut g)
    })
}

#[pymethods]
impl Game {
    #[new]
    fn new(py: Python<'_>, spec_json: &str) -> PyResult<Self> {
        let spec = Spec::parse(spec_json)?;
        let planes = spec.input.channels();
        let enc = spec.encoder(0)?;
        let cfg = spec.env_config();
        let env = py.detach(|| Env::new(cfg)).map_err(runtime)?;
        let action_names = action_names(env.action_set());
        let num_actions = action_names.len();
        Ok(Self {
            inner: Mutex::new(GameInner { env: Some(env), enc, spec, done: true }),
            planes,
            num_actions,
            action_names,
        })
    }

    /// Number of discrete actions.
    #[getter]
    fn num_actions(&self) -> usize {
        self.num_actions
    }

    /// The actions' names, in order.
    #[getter]
    fn action_names(&self) -> Vec<String> {
        self.action_names.clone()
    }

    /// Starts an episode with this engine seed: `(obs, info)`. The map
    /// source is rebuilt with the seed too (the noisy maps draw from it),
    /// so the same seed gives the same episode.
    fn reset<'py>(&self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyAny>> {
        let e = detached(py, &self.inner, |g| {
            g.enc = g.spec.encoder(seed)?;
            let env = g.env.as_mut().ok_or_else(|| runtime("the game is closed"))?;
            let obs = env.reset(seed).map_err(runtime)?;
            g.done = false;
            encode(&mut g.enc, &obs, true, g.spec.raw).map_err(runtime)
        })?;
        (obs_dict(py, &e, self.planes)?, info_dict(py, &e, None)?).into_pyobject(py).map(|b| b.into_any())
    }

    /// One action: `(obs, reward, terminated, truncated, info, None)`.
    fn step<'py>(&self, py: Python<'py>, action: usize) -> PyResult<Bound<'py, PyAny>> {
        check_action(action, self.num_actions, "this game has")?;
        let name = self.action_names[action].clone();
        let o = detached(py, &self.inner, move |g| {
            if g.done {
                return Err(runtime("step() after the episode ended: call reset() first"));
            }
            g.enc.set_action(&name);
            let env = g.env.as_mut().ok_or_else(|| runtime("the game is closed"))?;
            let s = env.step(action).map_err(runtime)?;
            g.done = s.done;
            let obs = encode(&mut g.enc, &s.obs, false, g.spec.raw).map_err(runtime)?;
            Ok(Outcome::of_step(obs, s.reward, s.done, s.stats, false, None))
        })?;
        outcome_tuple(py, &o, self.planes)
    }

    /// Stops the engine (its worker and engine processes are gone when
    /// this returns). Idempotent.
    fn close(&self, py: Python<'_>) -> PyResult<()> {
        detached(py, &self.inner, |g| {
            if let Some(env) = g.env.take() {
                env.close();
            }
            Ok(())
        })
    }

    /// The engine worker's process id (its process group), for tests.
    fn worker_pid(&self, py: Python<'_>) -> PyResult<Option<u32>> {
        detached(py, &self.inner, |g| Ok(g.env.as_ref().map(Env::worker_pid)))
    }
}

struct PoolInner {
    pool: Option<EnvPool>,
    encs: Vec<Encoder>,
    spec: Spec,
}

/// `num_envs` games stepped together, finished episodes reset in the same
/// step (Gymnasium's same-step autoreset).
#[pyclass(module = "slamdoom._native")]
struct Pool {
    inner: Mutex<PoolInner>,
    planes: usize,
    num_envs: usize,
    num_actions: usize,
    action_names: Vec<String>,
}

/// Encodes every slot's observations, on a thread per slot: the engines
/// wait while the pool encodes, so the slots' encodings run side by side
/// (with the reconstructed map that is the detector, tracker and fusion).
fn encode_slots<T: Send>(
    encs: &mut [Encoder],
    work: Vec<T>,
    f: impl Fn(&mut Encoder, T) -> Result<Outcome, String> + Sync,
) -> PyResult<Vec<Outcome>> {
    let out = slamdoom_encode::for_each_encoder(encs, work, true, f).map_err(runtime)?;
    out.into_iter().map(|r| r.map_err(runtime)).collect()
}

#[pymethods]
impl Pool {
    #[new]
    fn new(py: Python<'_>, spec_json: &str, num_envs: usize, seed: u64) -> PyResult<Self> {
        let spec = Spec::parse(spec_json)?;
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be at least 1"));
        }
        let planes = spec.input.channels();
        let encs = (0..num_envs).map(|i| spec.encoder(slot_seed(seed, i))).collect::<PyResult<Vec<_>>>()?;
        let cfg = spec.env_config();
        let pool = py.detach(|| EnvPool::new(cfg, num_envs, seed)).map_err(runtime)?;
        let action_names = action_names(pool.envs()[0].action_set());
        let num_actions = action_names.len();
        Ok(Self {
            inner: Mutex::new(PoolInner { pool: Some(pool), encs, spec }),
            planes,
            num_envs,
            num_actions,
            action_names,
        })
    }

    /// Number of games.
    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Number of discrete actions.
    #[getter]
    fn num_actions(&self) -> usize {
        self.num_actions
    }

    /// The actions' names, in order.
    #[getter]
    fn action_names(&self) -> Vec<String> {
        self.action_names.clone()
    }

    /// Starts an episode in every game, in batch form (see `batch_tuple`;
    /// no events). With a seed, the seed sequence (and the map sources)
    /// restart from it.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&self, py: Python<'py>, seed: Option<u64>) -> PyResult<Bound<'py, PyAny>> {
        let out = detached(py, &self.inner, |g| {
            if let Some(s) = seed {
                g.encs = (0..g.encs.len()).map(|i| g.spec.encoder(slot_seed(s, i))).collect::<PyResult<_>>()?;
            }
            let pool = g.pool.as_mut().ok_or_else(|| runtime("the pool is closed"))?;
            if let Some(s) = seed {
                pool.reseed(s);
            }
            let firsts = pool.reset_all().map_err(runtime)?;
            let raw = g.spec.raw;
            encode_slots(&mut g.encs, firsts, |e, obs| encode(e, &obs, true, raw).map(Outcome::first))
        })?;
        batch_tuple(py, &out, self.planes)
    }

    /// One action per game, in batch form (see `batch_tuple`): where a
    /// game's episode ended, its observation is the next episode's first
    /// and its event carries the terminal step's.
    fn step<'py>(&self, py: Python<'py>, actions: Vec<usize>) -> PyResult<Bound<'py, PyAny>> {
        if actions.len() != self.num_envs {
            return Err(PyValueError::new_err(format!("{} actions for {} games", actions.len(), self.num_envs)));
        }
        for &a in &actions {
            check_action(a, self.num_actions, "these games have")?;
        }
        let names: Vec<String> = actions.iter().map(|&a| self.action_names[a].clone()).collect();
        let out = detached(py, &self.inner, move |g| {
            let pool = g.pool.as_mut().ok_or_else(|| runtime("the pool is closed"))?;
            let raw = g.spec.raw;
            // Each game's frame is encoded on its slot's thread as soon as
            // its engine replies, while the other engines still run.
            let mut slots: Vec<(&mut Encoder, &str)> =
                g.encs.iter_mut().zip(names.iter().map(String::as_str)).collect();
            let outcomes = pool
                .step_each(&actions, &mut slots, |(e, name), r: PoolStep| {
                    e.set_action(name);
                    let (obs, final_obs) = match (r.crashed, r.next_obs) {
                        // The old episode is lost: `obs` is the replacement's first.
                        (true, _) => (encode(e, &r.step.obs, true, raw)?, None),
                        (false, Some(next)) => {
                            let fin = encode(e, &r.step.obs, false, raw)?;
                            (encode(e, &next, true, raw)?, Some(fin))
                        }
                        (false, None) => (encode(e, &r.step.obs, false, raw)?, None),
                    };
                    Ok::<_, String>(Outcome::of_step(
                        obs,
                        r.step.reward,
                        r.step.done,
                        r.step.stats,
                        r.crashed,
                        final_obs,
                    ))
                })
                .map_err(runtime)?;
            outcomes.into_iter().map(|o| o.map_err(runtime)).collect::<PyResult<Vec<_>>>()
        })?;
        batch_tuple(py, &out, self.planes)
    }

    /// Engine restarts after crashes so far.
    fn restarts(&self, py: Python<'_>) -> PyResult<usize> {
        detached(py, &self.inner, |g| Ok(g.pool.as_ref().map_or(0, EnvPool::restarts)))
    }

    /// The engine workers' process ids, for tests.
    fn worker_pids(&self, py: Python<'_>) -> PyResult<Vec<u32>> {
        detached(py, &self.inner, |g| {
            Ok(g.pool.as_ref().map(|p| p.envs().iter().map(Env::worker_pid).collect()).unwrap_or_default())
        })
    }

    /// Stops every engine. Idempotent.
    fn close(&self, py: Python<'_>) -> PyResult<()> {
        detached(py, &self.inner, |g| {
            g.pool = None;
            Ok(())
        })
    }
}

/// The names of a game's actions, in order.
fn action_names(set: &slamdoom_doom::ActionSet) -> Vec<String> {
    set.actions.iter().map(|a| a.name.clone()).collect()
}

/// The scenario names the installed vizdoom wheel ships.
#[pyfunction]
fn scenarios() -> PyResult<Vec<String>> {
    Ok(slamdoom_doom::python::PythonEnv::locate().map_err(runtime)?.scenario_names())
}

/// The module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Game>()?;
    m.add_class::<Pool>()?;
    m.add_function(wrap_pyfunction!(scenarios, m)?)?;
    Ok(())
}
