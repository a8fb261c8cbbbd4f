//! What training consumes: a scene image with one or more sketch queries, each with the
//! ground-truth grasps of the sketched object; a [`DataSource`] that yields them per iteration;
//! and the paper's augmentation (colour jitter, brightness, horizontal flip mirroring grasp angles).

use crate::error::{Result, TrainError};
use crate::graph::SketchGraph;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use sketchgrasp_model::grasp::{wrap_angle_deg, Grasp};

/// One sketch query on a scene: the sketch's graph and the grasps of the object it depicts.
#[derive(Clone, Debug)]
pub struct Query {
    pub graph: SketchGraph,
    pub grasps: Vec<Grasp>,
}

/// One training scene: RGB in [0, 1], HWC row-major, plus its queries.
#[derive(Clone, Debug)]
pub struct Sample {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<f32>,
    pub queries: Vec<Query>,
    /// Per pixel, 0 for background or 1 + the category index of the object seen there; empty
    /// when the data has no masks (for the auxiliary segmentation loss).
    pub labels: Vec<u8>,
}

impl Sample {
    pub fn validate(&self) -> Result<()> {
        if self.rgb.len() != self.width * self.height * 3 {
            return Err(TrainError::BadSample(format!(
                "rgb has {} floats for a {}×{} image",
                self.rgb.len(),
                self.width,
                self.height
            )));
        }
        if self.queries.is_empty() {
            return Err(TrainError::BadSample("sample has no sketch query".into()));
        }
        for q in &self.queries {
            q.graph.validate()?;
            if let Some(g) = q.grasps.iter().find(|g| {
                ![g.x, g.y, g.w, g.h, g.theta_deg]
                    .iter()
                    .all(|v| v.is_finite())
                    || g.w <= 0.0
                    || g.h <= 0.0
            }) {
                return Err(TrainError::BadSample(format!("degenerate grasp {g:?}")));
            }
        }
        Ok(())
    }
}

/// Sketch graphs, each with its class index.
pub type Labelled = Vec<(SketchGraph, u32)>;

/// Yields the training sample of an iteration. Deterministic in `iteration`, so a resumed run sees
/// the same data it would have seen uninterrupted.
pub trait DataSource {
    fn sample(&mut self, iteration: u64) -> Result<Sample>;

    /// Labelled train sketches for pretraining the sketch encoder as a category classifier:
    /// `per_class` graphs of each category with its class index, or `None` when the source has no
    /// categories (the toy world).
    fn sketch_batch(&self, _rng: &mut ChaCha8Rng, _per_class: usize) -> Result<Option<Labelled>> {
        Ok(None)
    }

    /// `per_class` human train sketches of each of the eight categories (classes 0-7), drawn
    /// as training draws them, or `None` when the source has no human sketches.
    fn human_sketches(&self, _rng: &mut ChaCha8Rng, _per_class: usize) -> Result<Option<Labelled>> {
        Ok(None)
    }

    /// `per_class` generated train sketches of each of the eight categories (classes 0-7), as
    /// generated or (`augment`, when the source augments its sketches) as training draws them,
    /// or `None` when the source has no sketch generator.
    fn generated_sketches(
        &self,
        _rng: &mut ChaCha8Rng,
        _per_class: usize,
        _augment: bool,
    ) -> Result<Option<Labelled>> {
        Ok(None)
    }

    /// Held-out labelled sketches of the eight categories (classes 0-7) on which the sketch
    /// pretraining reports its accuracy, or `None` when the source has none.
    fn validation_sketches(&self) -> Result<Option<Labelled>> {
        Ok(None)
    }
}

/// Augmentation strengths.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct Augment {
    /// Brightness factor drawn from [1 − b, 1 + b].
    pub brightness: f32,
    /// Per-channel gain drawn from [1 − c, 1 + c] (colour jitter).
    pub colour: f32,
    /// Probability of a horizontal flip.
    pub flip: f32,
}

impl Default for Augment {
    fn default() -> Self {
        Self {
            brightness: 0.25,
            colour: 0.1,
            flip: 0.5,
        }
    }
}

impl Augment {
    pub fn apply(&self, sample: &mut Sample, rng: &mut impl Rng) {
        let b = 1.0 + self.brightness * (2.0 * rng.random::<f32>() - 1.0);
        let gains: [f32; 3] =
            std::array::from_fn(|_| b * (1.0 + self.colour * (2.0 * rng.random::<f32>() - 1.0)));
        for px in sample.rgb.chunks_exact_mut(3) {
            for c in 0..3 {
                px[c] = (px[c] * gains[c]).clamp(0.0, 1.0);
            }
        }
        if rng.random::<f32>() < self.flip {
            hflip(sample);
        }
    }
}

/// Mirror the image left-right: x → W − x, and a closing axis at θ becomes 180° − θ.
pub fn hflip(sample: &mut Sample) {
    let (w, h) = (sample.width, sample.height);
    for y in 0..h {
        let row = &mut sample.rgb[y * w * 3..(y + 1) * w * 3];
        for x in 0..w / 2 {
            for c in 0..3 {
                row.swap(x * 3 + c, (w - 1 - x) * 3 + c);
            }
        }
    }
    if sample.labels.len() == w * h {
        for row in sample.labels.chunks_exact_mut(w) {
            row.reverse();
        }
    }
    for q in &mut sample.queries {
        for g in &mut q.grasps {
            g.x = w as f32 - g.x;
            g.theta_deg = wrap_angle_deg(180.0 - g.theta_deg);
        }
    }
}

/// The de-rotated box of a grasp: centre ± w/2 along x, ± h/2 along y.
pub fn grasp_box(g: &Grasp) -> [f32; 4] {
    [
        g.x - g.w / 2.0,
        g.y - g.h / 2.0,
        g.x + g.w / 2.0,
        g.y + g.h / 2.0,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flip_mirrors_pixels_and_angles() {
        let graph = SketchGraph::from_parts(vec![[0.0, 0.0]], vec![vec![]]).unwrap();
        let mut s = Sample {
            width: 4,
            height: 1,
            rgb: (0..12).map(|i| i as f32).collect(),
            queries: vec![Query {
                graph,
                grasps: vec![Grasp {
                    x: 1.0,
                    y: 0.5,
                    w: 2.0,
                    h: 1.0,
                    theta_deg: 30.0,
                    score: 1.0,
                }],
            }],
            labels: vec![0, 1, 2, 3],
        };
        hflip(&mut s);
        assert_eq!(&s.rgb[0..3], &[9.0, 10.0, 11.0]);
        assert_eq!(s.labels, vec![3, 2, 1, 0]);
        let g = s.queries[0].grasps[0];
        assert_eq!((g.x, g.theta_deg), (3.0, 150.0));
        // The mirrored rectangle's corners are the mirrored corners.
        let orig = Grasp {
            x: 1.0,
            theta_deg: 30.0,
            ..g
        };
        let mut a: Vec<[i32; 2]> = orig
            .corners()
            .iter()
            .map(|p| [((4.0 - p[0]) * 1e4) as i32, (p[1] * 1e4) as i32])
            .collect();
        let mut b: Vec<[i32; 2]> = g
            .corners()
            .iter()
            .map(|p| [(p[0] * 1e4) as i32, (p[1] * 1e4) as i32])
            .collect();
        a.sort();
        b.sort();
        for (p, q) in a.iter().zip(&b) {
            assert!(
                (p[0] - q[0]).abs() <= 2 && (p[1] - q[1]).abs() <= 2,
                "{a:?} {b:?}"
            );
        }
    }
}
