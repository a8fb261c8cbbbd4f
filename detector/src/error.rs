//! What can go wrong between the caller's bytes and the grasps, each naming the bad value.

use sketchgrasp_model::config::ConfigError;
use sketchgrasp_model::{ShapeError, WeightsError};

#[derive(Debug, thiserror::Error)]
pub enum DetectorError {
    #[error("image is {width}×{height}: both sides must be positive multiples of the trunk's output stride (Network::encode_frame resizes any frame)")]
    ImageSize { width: usize, height: usize },
    #[error("image buffer holds {got} bytes, a {width}×{height} RGB8 image needs {expected} (3 channels, interleaved)")]
    ImageBuffer {
        width: usize,
        height: usize,
        expected: usize,
        got: usize,
    },
    #[error("image is {width}×{height}: resized to the model's input width it would be {fitted_w}×{fitted_h}, above the limit of {limit} pixels a side (crop it or use a less extreme aspect ratio)")]
    ImageTooLarge {
        width: usize,
        height: usize,
        fitted_w: usize,
        fitted_h: usize,
        limit: usize,
    },
    #[error("sketch feature Fs has {got} values, this model expects {expected}")]
    SketchFeatureLength { expected: usize, got: usize },
    #[error("image feature Fc is {got}, this model expects [V, H, W, {channels}] with H, W ≥ 1 and V = 1 view, or 2 with the mirrored frame (inference.mirror)")]
    ImageFeatureShape { channels: usize, got: String },
    #[error("folded query was made for {query} channels, the detector has {model}")]
    QueryMismatch { query: usize, model: usize },
    // Each cause is part of the message and not also a `source()`: chained printing ({:#})
    // would show it twice ("X: X").
    #[error("{0}")]
    Config(ConfigError),
    #[error("weights: {0}")]
    Weights(WeightsError),
    #[error("{0}")]
    Shape(ShapeError),
    #[error("sketch: {0}")]
    Sketch(String),
    #[error("{what} is not supported by the runtime yet: {why}")]
    Unsupported { what: String, why: String },
    #[error("cannot write {path}: {reason}")]
    Io { path: String, reason: String },
}

impl From<ConfigError> for DetectorError {
    fn from(e: ConfigError) -> Self {
        Self::Config(e)
    }
}

impl From<WeightsError> for DetectorError {
    fn from(e: WeightsError) -> Self {
        Self::Weights(e)
    }
}

impl From<ShapeError> for DetectorError {
    fn from(e: ShapeError) -> Self {
        Self::Shape(e)
    }
}
