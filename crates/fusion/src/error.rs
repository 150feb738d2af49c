//! The crate's error type.

/// What can go wrong fusing depth.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value is out of range.
    #[error("invalid fusion configuration: {0}")]
    Config(String),
    /// A buffer does not have the size its frame says.
    #[error("{what} has {got} bytes, expected {expected} for the frame size")]
    BufferSize {
        /// Which buffer.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The length the frame size implies.
        expected: usize,
    },
    /// The observation lacks a buffer the operation needs.
    #[error("the observation has no {0} (enable it in the env's Buffers)")]
    MissingBuffer(&'static str),
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;
