//! The errors of training: bad configs, bad data, divergence, I/O.

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("unsupported model config: {0}")]
    Unsupported(String),
    #[error("bad training sample: {0}")]
    BadSample(String),
    #[error("checkpoint {path}: {why}")]
    Checkpoint { path: String, why: String },
    #[error("weights {path}: tensor `{name}`: {why}")]
    Weights {
        path: String,
        name: String,
        why: String,
    },
    #[error("{path}: {why}")]
    Io { path: String, why: String },
    #[error(
        "training diverged at iteration {iteration}: loss is {loss} ({parts}); \
         the last good checkpoint (iteration {last_good}) is kept in {dir}"
    )]
    Diverged {
        iteration: u64,
        loss: f32,
        parts: String,
        last_good: u64,
        dir: String,
    },
    #[error("data source: {0}")]
    Data(String),
}

pub type Result<T> = std::result::Result<T, TrainError>;

pub(crate) fn io_err(path: &std::path::Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::Io {
        path: path.display().to_string(),
        why: e.to_string(),
    }
}
