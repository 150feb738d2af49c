//! The crate's error type.

/// Errors of the SLAM crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A frame's buffers do not match its size (or the tracker's).
    #[error("bad frame: buffers do not match {width}x{height} (or the tracker's size)")]
    BadFrame {
        /// Width the frame claims.
        width: usize,
        /// Height the frame claims.
        height: usize,
    },
    /// An observation lacks a buffer the tracker needs.
    #[error("observation has no {0} buffer")]
    MissingBuffer(&'static str),
}

/// Result with the crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
