//! The grasp rectangle every part of the project speaks: detector output, ground truth, metrics.
//!
//! `(x, y)` is the centre in image pixels, `w` the opening (jaw separation, along the closing axis),
//! `h` the jaw size, `theta_deg ∈ [0, 180)` the closing axis measured from the image x axis,
//! counter-clockwise as seen on screen (image y points down, so a positive angle goes up-right).

use serde::{Deserialize, Serialize};

/// Number of orientation bins; class `c ∈ 1..=18` is θ = 10°·c mod 180, class 0 is background.
pub const ORIENTATION_BINS: usize = 18;
pub const BIN_DEG: f32 = 180.0 / ORIENTATION_BINS as f32;

/// Unknown fields are refused, so a misspelt one in a predictions or ground-truth file is named.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grasp {
    pub x: f32,
    pub y: f32,
    pub w: f32,
    pub h: f32,
    pub theta_deg: f32,
    pub score: f32,
}

impl Grasp {
    /// The four corners in image pixels, in order around the rectangle.
    pub fn corners(&self) -> [[f32; 2]; 4] {
        let t = self.theta_deg.to_radians();
        // Closing axis on screen: counter-clockwise means -y in image coordinates.
        let (ux, uy) = (t.cos(), -t.sin());
        let (vx, vy) = (-uy, ux);
        let (a, b) = (self.w / 2.0, self.h / 2.0);
        [
            [self.x - a * ux - b * vx, self.y - a * uy - b * vy],
            [self.x + a * ux - b * vx, self.y + a * uy - b * vy],
            [self.x + a * ux + b * vx, self.y + a * uy + b * vy],
            [self.x - a * ux + b * vx, self.y - a * uy + b * vy],
        ]
    }
}

/// θ (any real, degrees) folded into [0, 180).
pub fn wrap_angle_deg(theta_deg: f32) -> f32 {
    let t = theta_deg.rem_euclid(180.0);
    if t >= 180.0 {
        0.0
    } else {
        t
    }
}

/// The orientation class 1..=18 whose bin centre is nearest to θ (bin c covers 10°·c ± 5°).
pub fn angle_to_class(theta_deg: f32) -> usize {
    let bin = (wrap_angle_deg(theta_deg) / BIN_DEG).round() as usize % ORIENTATION_BINS;
    if bin == 0 {
        ORIENTATION_BINS
    } else {
        bin
    }
}

/// The bin centre of class `c ∈ 1..=18`, in [0, 180).
pub fn class_to_angle(class: usize) -> f32 {
    (class % ORIENTATION_BINS) as f32 * BIN_DEG
}

/// Angle difference of two grasp orientations modulo 180°, in [0, 90].
pub fn angle_difference_deg(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(180.0);
    d.min(180.0 - d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_at_their_edges() {
        assert_eq!(angle_to_class(0.0), 18);
        assert_eq!(angle_to_class(4.9), 18);
        assert_eq!(angle_to_class(5.1), 1);
        assert_eq!(angle_to_class(175.0), 18);
        assert_eq!(angle_to_class(174.9), 17);
        assert_eq!(angle_to_class(179.9), 18);
        assert_eq!(angle_to_class(-10.0), 17);
        for c in 1..=18 {
            assert_eq!(angle_to_class(class_to_angle(c)), c);
        }
        assert_eq!(class_to_angle(18), 0.0);
    }

    #[test]
    fn angle_difference_wraps() {
        assert!((angle_difference_deg(1.0, 179.0) - 2.0).abs() < 1e-5);
        assert!((angle_difference_deg(90.0, 0.0) - 90.0).abs() < 1e-5);
        assert!((angle_difference_deg(10.0, 370.0) - 0.0).abs() < 1e-4);
    }

    #[test]
    fn corners_of_a_rotated_rectangle() {
        let g = Grasp {
            x: 10.0,
            y: 20.0,
            w: 4.0,
            h: 2.0,
            theta_deg: 90.0,
            score: 1.0,
        };
        let c = g.corners();
        // θ = 90°: the closing axis points up the screen (−y), so the opening spans y.
        let ys: Vec<f32> = c.iter().map(|p| p[1]).collect();
        let xs: Vec<f32> = c.iter().map(|p| p[0]).collect();
        let span = |v: &[f32]| {
            v.iter().cloned().fold(f32::MIN, f32::max) - v.iter().cloned().fold(f32::MAX, f32::min)
        };
        assert!((span(&ys) - 4.0).abs() < 1e-5 && (span(&xs) - 2.0).abs() < 1e-5);
    }
}
