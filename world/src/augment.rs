//! Sketch augmentations that look like the ways people draw: strokes left out or stopped short,
//! lines drawn twice, strokes in another order, a shaky hand, and a distorted whole (rotation,
//! anisotropic scale, shear). Used in training only; the result is back on QuickDraw's 0-255
//! scale, as the runtime's preprocessing expects.

use crate::sketches::{normalise_to_quickdraw, Strokes};
use rand::seq::SliceRandom;
use rand::Rng;

/// Probabilities and strengths of each augmentation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SketchAugment {
    /// Each stroke is dropped with this probability (one always stays).
    pub drop_stroke: f32,
    /// Each stroke of 3+ points is cut to its first 50-90 % with this probability.
    pub truncate_stroke: f32,
    /// Each stroke is drawn a second time, slightly offset, with this probability.
    pub overdraw_stroke: f32,
    /// Probability that the stroke order is shuffled.
    pub shuffle_order: f32,
    /// Standard deviation of per-point jitter, in QuickDraw units.
    pub jitter: f32,
    /// Largest rotation, in degrees.
    pub rotate_deg: f32,
    /// Largest relative change of each axis' scale.
    pub scale: f32,
    /// Largest shear factor.
    pub shear: f32,
}

impl Default for SketchAugment {
    fn default() -> Self {
        Self {
            drop_stroke: 0.1,
            truncate_stroke: 0.1,
            overdraw_stroke: 0.08,
            shuffle_order: 0.3,
            jitter: 1.5,
            rotate_deg: 12.0,
            scale: 0.2,
            shear: 0.15,
        }
    }
}

fn gauss(rng: &mut impl Rng) -> f32 {
    // Box-Muller; u1 away from 0 so the log is finite.
    let u1: f32 = rng.random_range(1e-6..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

impl SketchAugment {
    /// An augmented copy of `strokes` (never empty when `strokes` has a point).
    pub fn apply(&self, strokes: &Strokes, rng: &mut impl Rng) -> Strokes {
        let mut out: Strokes = Vec::with_capacity(strokes.len() + 2);
        for s in strokes.iter().filter(|s| !s.is_empty()) {
            if strokes.len() > 1 && rng.random::<f32>() < self.drop_stroke {
                continue;
            }
            let mut s = s.clone();
            if s.len() >= 3 && rng.random::<f32>() < self.truncate_stroke {
                let keep = ((s.len() as f32 * rng.random_range(0.5..0.9)).ceil() as usize).max(2);
                s.truncate(keep);
            }
            if rng.random::<f32>() < self.overdraw_stroke {
                let (dx, dy) = (3.0 * gauss(rng), 3.0 * gauss(rng));
                out.push(s.iter().map(|p| [p[0] + dx, p[1] + dy]).collect());
            }
            out.push(s);
        }
        if out.is_empty() {
            // Every stroke was dropped: keep the longest.
            if let Some(s) = strokes.iter().max_by_key(|s| s.len()) {
                out.push(s.clone());
            }
        }
        if rng.random::<f32>() < self.shuffle_order {
            out.shuffle(rng);
        }
        let a = rng
            .random_range(-self.rotate_deg..=self.rotate_deg)
            .to_radians();
        let (sx, sy) = (
            1.0 + rng.random_range(-self.scale..=self.scale),
            1.0 + rng.random_range(-self.scale..=self.scale),
        );
        let k = rng.random_range(-self.shear..=self.shear);
        let (c, s) = (a.cos(), a.sin());
        for p in out.iter_mut().flatten() {
            let (x, y) = (p[0] - 127.5, p[1] - 127.5);
            let (x, y) = (sx * (x + k * y), sy * y);
            *p = [
                c * x - s * y + self.jitter * gauss(rng),
                s * x + c * y + self.jitter * gauss(rng),
            ];
        }
        normalise_to_quickdraw(&mut out);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn square() -> Strokes {
        vec![
            vec![[0.0, 0.0], [255.0, 0.0], [255.0, 255.0]],
            vec![[255.0, 255.0], [0.0, 255.0], [0.0, 0.0]],
            vec![[100.0, 100.0], [150.0, 150.0]],
        ]
    }

    #[test]
    fn off_is_the_identity_and_on_stays_on_the_quickdraw_scale() {
        let none = SketchAugment {
            drop_stroke: 0.0,
            truncate_stroke: 0.0,
            overdraw_stroke: 0.0,
            shuffle_order: 0.0,
            jitter: 0.0,
            rotate_deg: 0.0,
            scale: 0.0,
            shear: 0.0,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let same = none.apply(&square(), &mut rng);
        for (a, b) in same.iter().flatten().zip(square().iter().flatten()) {
            assert!((a[0] - b[0]).abs() < 1e-3 && (a[1] - b[1]).abs() < 1e-3);
        }
        let aug = SketchAugment::default();
        let mut changed = 0;
        for seed in 0..200 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let s = aug.apply(&square(), &mut rng);
            assert!(!s.is_empty() && s.iter().all(|s| !s.is_empty()));
            let (mut lo, mut hi) = (f32::MAX, f32::MIN);
            for p in s.iter().flatten() {
                assert!(p[0].is_finite() && p[1].is_finite());
                lo = lo.min(p[0].min(p[1]));
                hi = hi.max(p[0].max(p[1]));
            }
            assert!(lo > -1e-3 && (hi - 255.0).abs() < 1e-2, "{lo} {hi}");
            changed += (s.len() != 3) as usize;
        }
        // Drops and over-draws change the stroke count in a good share of draws.
        assert!(changed > 20, "{changed}");
    }

    #[test]
    fn a_one_stroke_sketch_is_never_emptied() {
        let aug = SketchAugment {
            drop_stroke: 1.0,
            overdraw_stroke: 0.0,
            ..SketchAugment::default()
        };
        for seed in 0..50 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            assert_eq!(
                aug.apply(&vec![vec![[1.0, 2.0], [3.0, 9.0]]], &mut rng)
                    .len(),
                1
            );
            assert!(!aug.apply(&square(), &mut rng).is_empty());
        }
    }
}
