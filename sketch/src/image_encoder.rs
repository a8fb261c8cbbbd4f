//! The paper's image variant of the sketch encoder: the sketch as a picture through a CNN.
//!
//! `Fs = proj(mean over pixels of Trunk(normalise(raster)))`:
//! 1. The stroke graph (the same preprocessing as the GCN) is rasterised ([`crate::raster`]) at
//!    `raster_size` (a multiple of 16) with line width `raster_size / 112` pixels (2 at 224).
//! 2. Black ink on white, replicated to RGB: pixel value `1 − coverage` in [0, 1], then the ImageNet
//!    mean/std normalisation of the image input (`model::config`), NHWC.
//! 3. `config.raster_trunk` (a torchvision ResNet cut after layer3, tensors `sketch_cnn.` + torchvision
//!    names), global mean pool over pixels → Ct channels, then `sketch_cnn.proj.{weight [C, Ct],
//!    bias [C]}` without activation → Fs.
//!
//! [`ImageSketchEncoder::encode_reference`] runs the reference rasteriser, the trunk's reference
//! path, the reference mean pool and the reference linear layer.

use crate::preprocess::StrokeGraph;
use crate::raster;
use faer::{MatMut, MatRef, Par};
use sketchgrasp_model::config::{SketchEncoderConfig, TrunkConfig};
use sketchgrasp_model::ops::{global_mean_pool, global_mean_pool_reference, Linear};
use sketchgrasp_model::{
    NamedTensor, Nhwc, ShapeError, TensorView, Trunk, Weights, WeightsError, IMAGENET_MEAN,
    IMAGENET_STD,
};

/// Why the image variant cannot encode a graph.
#[derive(Debug, thiserror::Error)]
pub enum ImageEncodeError {
    #[error(transparent)]
    Graph(#[from] crate::gcn::GraphError),
    // The cause is in the message, not a `source()` too: {:#} would print it twice.
    #[error("sketch CNN: {0}")]
    Shape(ShapeError),
}

impl From<ShapeError> for ImageEncodeError {
    fn from(e: ShapeError) -> Self {
        Self::Shape(e)
    }
}

/// The image variant (see the module docs).
#[derive(Debug)]
pub struct ImageSketchEncoder {
    raster_size: usize,
    trunk: Trunk,
    proj: Linear,
    par: Par,
}

fn invalid(name: &str, reason: String) -> WeightsError {
    WeightsError::Invalid {
        name: name.into(),
        reason,
    }
}

impl ImageSketchEncoder {
    /// The raster trunk of `config`, once the image variant's settings are checked (a raster
    /// trunk present; `raster_size` a multiple of 16, at least 32). Training checks with this too.
    pub fn check_config(config: &SketchEncoderConfig) -> Result<&TrunkConfig, WeightsError> {
        let trunk = config.raster_trunk.as_ref().ok_or_else(|| {
            invalid(
                "sketch_cnn",
                "the image sketch encoder needs sketch.raster_trunk in the config".into(),
            )
        })?;
        if config.raster_size < 32 || !config.raster_size.is_multiple_of(16) {
            return Err(invalid(
                "sketch_cnn",
                format!(
                    "raster_size {} must be a multiple of 16, at least 32",
                    config.raster_size
                ),
            ));
        }
        Ok(trunk)
    }

    /// Takes the `sketch_cnn.*` tensors from `weights`.
    pub fn new(
        config: &SketchEncoderConfig,
        channels: usize,
        weights: &mut Weights,
    ) -> Result<Self, WeightsError> {
        let trunk_config = Self::check_config(config)?;
        let trunk = Trunk::new(trunk_config, weights, "sketch_cnn.")?;
        let ct = trunk_config.out_channels();
        let w = weights.take("sketch_cnn.proj.weight", &[channels, ct])?;
        let b = weights.take("sketch_cnn.proj.bias", &[channels])?;
        let proj = Linear::new(ct, channels, &w, Some(&b), None)
            .map_err(|e| invalid("sketch_cnn.proj.weight", e.to_string()))?;
        Ok(Self {
            raster_size: config.raster_size,
            trunk,
            proj,
            par: Par::Seq,
        })
    }

    /// Seeded random tensors: the trunk's (He init) under `sketch_cnn.`, the projection uniform.
    pub fn random_tensors(
        config: &SketchEncoderConfig,
        channels: usize,
        seed: u64,
    ) -> Result<Vec<NamedTensor>, WeightsError> {
        use rand::{Rng, SeedableRng};
        let trunk_config = Self::check_config(config)?;
        let mut t: Vec<NamedTensor> = Trunk::random_weights(trunk_config, seed)
            .into_iter()
            .map(|mut x| {
                x.name = format!("sketch_cnn.{}", x.name);
                x
            })
            .collect();
        let ct = trunk_config.out_channels();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        let bound = 1.0 / (ct as f32).sqrt();
        let mut uni = |n: usize| (0..n).map(|_| rng.random_range(-bound..bound)).collect();
        t.push(NamedTensor::new(
            "sketch_cnn.proj.weight",
            vec![channels, ct],
            uni(channels * ct),
        ));
        t.push(NamedTensor::new(
            "sketch_cnn.proj.bias",
            vec![channels],
            uni(channels),
        ));
        Ok(t)
    }

    pub fn random(
        config: &SketchEncoderConfig,
        channels: usize,
        seed: u64,
    ) -> Result<Self, WeightsError> {
        let mut w = Weights::from_tensors("random", Self::random_tensors(config, channels, seed)?)?;
        Self::new(config, channels, &mut w)
    }

    pub fn with_parallelism(mut self, par: Par) -> Self {
        self.par = par;
        self
    }

    pub fn channels(&self) -> usize {
        self.proj.out_features()
    }

    /// Line width in pixels for a raster side.
    pub fn line_width(raster_size: usize) -> f32 {
        raster_size as f32 / 112.0
    }

    /// The trunk's input: normalised RGB, `1 × S × S × 3`, from a coverage raster.
    pub fn input_from_raster(coverage: &[f32]) -> Vec<f32> {
        coverage
            .iter()
            .flat_map(|&c| {
                let v = 1.0 - c;
                [0, 1, 2].map(|k| (v - IMAGENET_MEAN[k]) / IMAGENET_STD[k])
            })
            .collect()
    }

    fn run(&self, graph: &StrokeGraph, reference: bool) -> Result<Vec<f32>, ImageEncodeError> {
        crate::gcn::validate_graph(graph)?;
        let s = self.raster_size;
        let width = Self::line_width(s);
        let coverage = if reference {
            raster::rasterize_reference(graph, s, width)
        } else {
            raster::rasterize(graph, s, width)
        };
        let input = Self::input_from_raster(&coverage);
        let view = TensorView::new(&input, Nhwc::new(1, s, s, 3))?;
        let (fmap, pooled) = if reference {
            let f = self.trunk.forward_reference(view)?;
            let p = global_mean_pool_reference(f.view())?;
            (f, p)
        } else {
            let f = self.trunk.forward(view, self.par)?;
            let p = global_mean_pool(f.view())?;
            (f, p)
        };
        drop(fmap);
        let ct = self.proj.in_features();
        let mut fs = vec![0.0; self.channels()];
        let x = MatRef::from_row_major_slice(pooled.data(), 1, ct);
        let y = MatMut::from_row_major_slice_mut(&mut fs, 1, self.channels());
        if reference {
            self.proj.forward_reference(x, y, false)?;
        } else {
            self.proj.forward(x, y, false, self.par)?;
        }
        Ok(fs)
    }

    /// Fs (fast paths).
    pub fn encode(&self, graph: &StrokeGraph) -> Result<Vec<f32>, ImageEncodeError> {
        self.run(graph, false)
    }

    /// Fs (reference paths).
    pub fn encode_reference(&self, graph: &StrokeGraph) -> Result<Vec<f32>, ImageEncodeError> {
        self.run(graph, true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sketchgrasp_model::config::ModelConfig;

    fn config() -> SketchEncoderConfig {
        SketchEncoderConfig {
            kind: sketchgrasp_model::config::SketchEncoderKind::Image,
            raster_size: 48,
            raster_trunk: Some(TrunkConfig::resnet18(8)),
            ..ModelConfig::paper().sketch
        }
    }

    fn graph() -> StrokeGraph {
        StrokeGraph::from_strokes(&[
            (0, vec![[0.0, 0.2], [0.5, 1.0], [1.0, 0.3]]),
            (1, vec![[0.4, 0.4]]),
        ])
    }

    #[test]
    fn fast_matches_reference_and_is_deterministic() {
        let enc = ImageSketchEncoder::random(&config(), 40, 2).unwrap();
        let fast = enc.encode(&graph()).unwrap();
        let reference = enc.encode_reference(&graph()).unwrap();
        assert_eq!(fast.len(), 40);
        let scale = reference.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        for (a, b) in fast.iter().zip(&reference) {
            assert!((a - b).abs() <= 1e-4 * scale, "{a} vs {b}");
        }
        let again = ImageSketchEncoder::random(&config(), 40, 2).unwrap();
        assert_eq!(again.encode(&graph()).unwrap(), fast);
        // A different drawing gives different features.
        let other = StrokeGraph::from_strokes(&[(0, vec![[0.0, 0.0], [1.0, 1.0]])]);
        assert_ne!(enc.encode(&other).unwrap(), fast);
    }

    #[test]
    fn loads_exactly_its_tensors_and_names_problems() {
        let t = ImageSketchEncoder::random_tensors(&config(), 40, 2).unwrap();
        let mut w = Weights::from_tensors("t", t.clone()).unwrap();
        ImageSketchEncoder::new(&config(), 40, &mut w).unwrap();
        w.finish().unwrap();
        let mut w = Weights::from_tensors("t", t).unwrap();
        let err = ImageSketchEncoder::new(&config(), 41, &mut w).unwrap_err();
        assert!(err.to_string().contains("sketch_cnn.proj.weight"), "{err}");
        let no_trunk = SketchEncoderConfig {
            raster_trunk: None,
            ..config()
        };
        assert!(ImageSketchEncoder::random(&no_trunk, 40, 0).is_err());
        let odd = SketchEncoderConfig {
            raster_size: 50,
            ..config()
        };
        assert!(ImageSketchEncoder::random(&odd, 40, 0).is_err());
    }
}
