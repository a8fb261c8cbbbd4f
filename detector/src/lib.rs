//! The grasp detector: placeholder while the head lands.

pub mod anchors;
pub mod boxes;
pub mod linalg;
pub mod roi_align;
