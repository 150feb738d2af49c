//! The `doom` crate's error type.

use std::time::Duration;

/// Everything that can go wrong between Rust and the engine.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// No usable Python environment with vizdoom was found.
    #[error(
        "no Python environment with vizdoom found ({0}); run `make setup` (scripts/provision.sh) first, or set SLAMDOOM_VENV"
    )]
    NoPython(String),
    /// The worker process could not be started.
    #[error("could not start the engine worker with {python}: {source}")]
    Spawn {
        /// The interpreter that was tried.
        python: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The scenario name is not one the wheel ships.
    #[error("unknown scenario '{name}'; available: {available}")]
    UnknownScenario {
        /// The name asked for.
        name: String,
        /// Comma-separated list of the scenarios found.
        available: String,
    },
    /// The configuration is invalid (resolution, buttons, frame skip...).
    #[error("invalid engine configuration: {0}")]
    Config(String),
    /// The action index is not in the action set.
    #[error("action index {index} out of range: this action set has {len} actions")]
    InvalidAction {
        /// The index asked for.
        index: usize,
        /// The number of actions.
        len: usize,
    },
    /// `step` was called on a finished episode, or before `reset`.
    #[error("step called without a running episode: call reset first")]
    NoEpisode,
    /// The engine rejected a request but is still alive.
    #[error("the engine rejected the request: {0}")]
    Rejected(String),
    /// The worker died, closed its pipe or sent garbage: the game is lost and
    /// must be restarted (`EnvPool` does so by itself).
    #[error("the engine worker (pid {pid}) crashed: {reason}{stderr}")]
    Crashed {
        /// Worker process id.
        pid: u32,
        /// What was seen.
        reason: String,
        /// The last lines the worker wrote to stderr, if any.
        stderr: String,
    },
    /// The worker did not answer in time.
    #[error("the engine worker (pid {pid}) did not answer within {after:?}")]
    Timeout {
        /// Worker process id.
        pid: u32,
        /// How long we waited.
        after: Duration,
    },
    /// The reply could not be parsed.
    #[error("malformed reply from the engine worker: {0}")]
    Protocol(String),
}

impl Error {
    /// True when the game behind this error is gone and must be restarted.
    pub fn is_crash(&self) -> bool {
        matches!(self, Error::Crashed { .. } | Error::Timeout { .. } | Error::Protocol(_))
    }
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;
