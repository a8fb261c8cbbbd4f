//! The grasp rectangle, from the leaf crate that shared memory, recordings and the network share.

pub use sketchgrasp_grasp::*;
