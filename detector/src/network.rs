//! The whole network with each stage callable on its own, because the services run them in separate
//! processes and pass Fc and Fs between them as tensors:
//!
//! | stage | call | runs in |
//! |---|---|---|
//! | image → Fc (`1 × H/16 × W/16 × C`, NHWC) | [`Network::encode_image`] | image-encoder |
//! | sketch → Fs (`C`) | [`Network::encode_sketch`] / [`Network::encode_graph`] | sketch-encoder |
//! | Fs → folded query (once per sketch) | [`Network::fold_query`] | grasp-detector |
//! | (Fc, query) → grasps | [`Network::detect`], [`Network::detect_staged`] | grasp-detector |
//!
//! A model directory holds `model.toml` ([`ModelConfig`]) and `model.safetensors` (names in
//! `sketchgrasp_model::config`); loading takes every tensor by name and shape and fails on leftovers.

use crate::error::DetectorError;
use crate::head::{random_head_tensors, Detection, FoldedQuery, GraspHead};
use faer::Par;
use sketchgrasp_model::config::{ModelConfig, SketchEncoderKind};
use sketchgrasp_model::grasp::Grasp;
use sketchgrasp_model::{
    normalize_imagenet_rgb8, save_named, NamedTensor, Tensor, TensorView, Trunk, Weights,
};
use sketchgrasp_sketch::{
    preprocess, GraphSketchEncoder, ImageSketchEncoder, PreprocessConfig, Sketch, StrokeGraph,
};
use std::path::Path;

/// File names inside a model directory.
pub const CONFIG_FILE: &str = "model.toml";
pub const WEIGHTS_FILE: &str = "model.safetensors";

/// Trunk, sketch encoder and grasp head, ready for inference.
#[derive(Debug)]
pub struct Network {
    cfg: ModelConfig,
    trunk: Trunk,
    sketch: SketchEncoder,
    head: GraspHead,
    par: Par,
}

/// The config's `sketch.kind`: the EdgeConv GCN over the stroke graph, or the paper's image
/// variant (rasterised strokes through a CNN trunk).
#[derive(Debug)]
pub enum SketchEncoder {
    Graph(GraphSketchEncoder),
    Image(ImageSketchEncoder),
}

impl SketchEncoder {
    fn new(cfg: &ModelConfig, weights: &mut Weights) -> Result<Self, DetectorError> {
        let c = cfg.feature_channels();
        Ok(match cfg.sketch.kind {
            SketchEncoderKind::Graph => {
                Self::Graph(GraphSketchEncoder::new(&cfg.sketch, c, weights)?)
            }
            SketchEncoderKind::Image => {
                Self::Image(ImageSketchEncoder::new(&cfg.sketch, c, weights)?)
            }
        })
    }

    fn random_tensors(cfg: &ModelConfig, seed: u64) -> Result<Vec<NamedTensor>, DetectorError> {
        let c = cfg.feature_channels();
        Ok(match cfg.sketch.kind {
            SketchEncoderKind::Graph => {
                GraphSketchEncoder::random_tensors(cfg.sketch.hidden, c, seed)
            }
            SketchEncoderKind::Image => ImageSketchEncoder::random_tensors(&cfg.sketch, c, seed)?,
        })
    }

    fn with_parallelism(self, par: Par) -> Self {
        match self {
            Self::Graph(e) => Self::Graph(e.with_parallelism(par)),
            Self::Image(e) => Self::Image(e.with_parallelism(par)),
        }
    }

    fn encode(&self, graph: &StrokeGraph) -> Result<Vec<f32>, DetectorError> {
        match self {
            Self::Graph(e) => e
                .encode(graph)
                .map_err(|e| DetectorError::Sketch(e.to_string())),
            Self::Image(e) => e
                .encode(graph)
                .map_err(|e| DetectorError::Sketch(e.to_string())),
        }
    }
}

fn check_supported(cfg: &ModelConfig) -> Result<(), DetectorError> {
    cfg.validate()?;
    Ok(())
}

impl Network {
    /// Loads `dir/model.toml` and `dir/model.safetensors`.
    pub fn load(dir: &Path) -> Result<Self, DetectorError> {
        let cfg = ModelConfig::load(&dir.join(CONFIG_FILE))?;
        let weights = Weights::load(&dir.join(WEIGHTS_FILE))?;
        Self::from_weights(&cfg, weights)
    }

    /// Builds from a store holding exactly this config's tensors.
    pub fn from_weights(cfg: &ModelConfig, mut weights: Weights) -> Result<Self, DetectorError> {
        check_supported(cfg)?;
        let trunk = Trunk::new(&cfg.trunk, &mut weights, "")?;
        let sketch = SketchEncoder::new(cfg, &mut weights)?;
        let head = GraspHead::new(cfg, &mut weights)?;
        weights.finish()?;
        let par = Par::rayon(0);
        Ok(Self {
            cfg: cfg.clone(),
            trunk,
            sketch: sketch.with_parallelism(par),
            head: head.with_parallelism(par),
            par,
        })
    }

    /// Every tensor of a seeded random network, in the names a model directory uses.
    pub fn random_tensors(cfg: &ModelConfig, seed: u64) -> Result<Vec<NamedTensor>, DetectorError> {
        check_supported(cfg)?;
        let mut t = Trunk::random_weights(&cfg.trunk, seed);
        t.extend(SketchEncoder::random_tensors(cfg, seed ^ 0x5eed_0001)?);
        t.extend(random_head_tensors(cfg, seed ^ 0x5eed_0002)?);
        Ok(t)
    }

    /// A network with [`Network::random_tensors`].
    pub fn random(cfg: &ModelConfig, seed: u64) -> Result<Self, DetectorError> {
        let w = Weights::from_tensors("random weights", Self::random_tensors(cfg, seed)?)?;
        Self::from_weights(cfg, w)
    }

    /// Writes a model directory (config + weights) that [`Network::load`] reads.
    pub fn save_dir(
        dir: &Path,
        cfg: &ModelConfig,
        tensors: &[NamedTensor],
    ) -> Result<(), DetectorError> {
        std::fs::create_dir_all(dir).map_err(|e| DetectorError::Io {
            path: dir.display().to_string(),
            reason: e.to_string(),
        })?;
        let path = dir.join(CONFIG_FILE);
        std::fs::write(&path, cfg.to_toml_string()).map_err(|e| DetectorError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        save_named(&dir.join(WEIGHTS_FILE), tensors)?;
        Ok(())
    }

    /// Sets the threads of every stage (`Par::Seq`, `Par::rayon(n)`; `rayon(0)` = all cores).
    pub fn with_parallelism(mut self, par: Par) -> Self {
        self.par = par;
        self.sketch = self.sketch.with_parallelism(par);
        self.head = self.head.with_parallelism(par);
        self
    }

    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }
    pub fn head(&self) -> &GraspHead {
        &self.head
    }
    pub fn trunk(&self) -> &Trunk {
        &self.trunk
    }

    /// Interleaved RGB8 (`height·width·3` bytes, row-major) → Fc, `1 × height/16 × width/16 × C`.
    pub fn encode_image(
        &self,
        rgb8: &[u8],
        width: usize,
        height: usize,
    ) -> Result<Tensor, DetectorError> {
        let stride = self.cfg.trunk.stride();
        if width == 0
            || height == 0
            || !width.is_multiple_of(stride)
            || !height.is_multiple_of(stride)
        {
            return Err(DetectorError::ImageSize { width, height });
        }
        let expected = width * height * 3;
        if rgb8.len() != expected {
            return Err(DetectorError::ImageBuffer {
                width,
                height,
                expected,
                got: rgb8.len(),
            });
        }
        let x = normalize_imagenet_rgb8(rgb8, height, width)?;
        Ok(self.trunk.forward(x.view(), self.par)?)
    }

    /// A camera frame of any size → Fc of the frame resized to the model's input width
    /// ([`crate::resize::input_size_for`]), and the size the network saw. Map the grasps found on
    /// it back with [`crate::resize::to_frame`].
    pub fn encode_frame(
        &self,
        rgb8: &[u8],
        width: usize,
        height: usize,
    ) -> Result<(Tensor, (usize, usize)), DetectorError> {
        let expected = width * height * 3;
        if width == 0 || height == 0 || rgb8.len() != expected {
            return Err(DetectorError::ImageBuffer {
                width,
                height,
                expected,
                got: rgb8.len(),
            });
        }
        let (rgb8, (w, h)) = crate::resize::fit_frame(&self.cfg, rgb8, width, height);
        Ok((self.encode_image(&rgb8, w, h)?, (w, h)))
    }

    /// Strokes → stroke graph (RDP, node cap, normalisation) → Fs.
    pub fn encode_sketch(&self, sketch: &Sketch) -> Result<Vec<f32>, DetectorError> {
        let graph = preprocess(sketch, &PreprocessConfig::from(&self.cfg.sketch))
            .map_err(|e| DetectorError::Sketch(e.to_string()))?;
        self.encode_graph(&graph)
    }

    /// A stroke graph → Fs.
    pub fn encode_graph(&self, graph: &StrokeGraph) -> Result<Vec<f32>, DetectorError> {
        self.sketch.encode(graph)
    }

    pub fn sketch_encoder(&self) -> &SketchEncoder {
        &self.sketch
    }

    /// Once per sketch: see [`GraspHead::fold_query`].
    pub fn fold_query(&self, fs: &[f32]) -> Result<FoldedQuery, DetectorError> {
        self.head.fold_query(fs)
    }

    /// Fc (borrowed, e.g. a shared-memory sample) and a folded query → top-k grasps, best first.
    pub fn detect(
        &self,
        fc: TensorView<'_>,
        q: &FoldedQuery,
        top_k: usize,
    ) -> Result<Vec<Grasp>, DetectorError> {
        self.head.detect(fc, q, top_k)
    }

    /// [`Network::detect`] keeping the RPN maps, proposals and ROI outputs.
    pub fn detect_staged(
        &self,
        fc: TensorView<'_>,
        q: &FoldedQuery,
        top_k: usize,
    ) -> Result<Detection, DetectorError> {
        self.head.detect_staged(fc, q, top_k)
    }
}
