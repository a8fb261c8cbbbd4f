//! The whole network with each stage callable on its own, because the services run them in separate
//! processes and pass Fc and Fs between them as tensors:
//!
//! | stage | call | runs in |
//! |---|---|---|
//! | image → Fc (`V × H/s × W/s × C`, NHWC; V views, see below) | [`Network::encode_views`] | image-encoder |
//! | sketch → Fs (`C`) | [`Network::encode_sketch`] / [`Network::encode_graph`] | sketch-encoder |
//! | Fs → folded query (once per sketch) | [`Network::fold_query`] | grasp-detector |
//! | (Fc, query) → grasps | [`Network::detect`], [`Network::detect_staged`] | grasp-detector |
//!
//! With `inference.mirror` the trunk encodes each frame twice, as it is and mirrored left-right,
//! in one batch of V = 2 (otherwise V = 1), and [`Network::detect`] averages the two views
//! ([`crate::ensemble`]).
//!
//! A model directory holds `model.toml` ([`ModelConfig`]) and `model.safetensors` (names in
//! `sketchgrasp_model::config`); loading takes every tensor by name and shape and fails on leftovers.

use crate::ensemble::{detect_views, View};
use crate::error::DetectorError;
use crate::head::{random_head_tensors, Detection, FoldedQuery, GraspHead};
use faer::Par;
use sketchgrasp_model::config::{ModelConfig, SketchEncoderKind};
use sketchgrasp_model::grasp::Grasp;
use sketchgrasp_model::{
    normalize_imagenet_rgb8_into, save_named, NamedTensor, Nhwc, ShapeError, Tensor, TensorView,
    TensorViewMut, Trunk, Weights,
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

    /// Interleaved RGB8 (`height·width·3` bytes, row-major) → Fc of that one view,
    /// `1 × height/s × width/s × C`.
    pub fn encode_image(
        &self,
        rgb8: &[u8],
        width: usize,
        height: usize,
    ) -> Result<Tensor, DetectorError> {
        self.encode(rgb8, width, height, 1)
    }

    /// Views the trunk encodes per frame: 1, or 2 with `inference.mirror` (Fc's batch size).
    pub fn views(&self) -> usize {
        self.cfg.inference.views()
    }

    /// A frame at a size the trunk takes → Fc of its [`Network::views`]: the frame, then (with
    /// `inference.mirror`) the frame mirrored left-right, `V × height/s × width/s × C`.
    pub fn encode_views(
        &self,
        rgb8: &[u8],
        width: usize,
        height: usize,
    ) -> Result<Tensor, DetectorError> {
        self.encode(rgb8, width, height, self.views())
    }

    /// A camera frame of any size → Fc of its views ([`Network::encode_views`]) on the frame
    /// resized to the model's input width ([`crate::resize::input_size_for`]), and the size the
    /// network saw. Map the grasps found on it back with [`crate::resize::to_frame`].
    pub fn encode_frame(
        &self,
        rgb8: &[u8],
        width: usize,
        height: usize,
    ) -> Result<(Tensor, (usize, usize)), DetectorError> {
        self.encode_fitted(rgb8, width, height, self.views())
    }

    /// [`Network::encode_frame`] with one plain view whatever the config says (ensembles and
    /// probes that build their own views).
    pub fn encode_frame_single(
        &self,
        rgb8: &[u8],
        width: usize,
        height: usize,
    ) -> Result<(Tensor, (usize, usize)), DetectorError> {
        self.encode_fitted(rgb8, width, height, 1)
    }

    /// `views` views of a frame at a size the trunk takes, as one batch.
    fn encode(
        &self,
        rgb8: &[u8],
        width: usize,
        height: usize,
        views: usize,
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
        let mut x = Tensor::zeros(Nhwc::new(views, height, width, 3));
        normalize_views_into(rgb8, x.view_mut())?;
        Ok(self.trunk.forward(x.view(), self.par)?)
    }

    /// A camera frame of any size, resized to the model's input width, → Fc of `views` views and
    /// the size the network saw.
    fn encode_fitted(
        &self,
        rgb8: &[u8],
        width: usize,
        height: usize,
        views: usize,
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
        crate::resize::check_fitted(&self.cfg, width, height)?;
        let (rgb8, (w, h)) = crate::resize::fit_frame(&self.cfg, rgb8, width, height);
        Ok((self.encode(&rgb8, w, h, views)?, (w, h)))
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
    /// Fc holds one view, or with `inference.mirror` two (the frame, then the mirrored frame:
    /// [`Network::encode_views`]), which are averaged ([`detect_views`]).
    pub fn detect(
        &self,
        fc: TensorView<'_>,
        q: &FoldedQuery,
        top_k: usize,
    ) -> Result<Vec<Grasp>, DetectorError> {
        let s = fc.shape();
        match s.n {
            2 if self.views() == 2 => {
                let one = Nhwc::new(1, s.h, s.w, s.c);
                let (plain, mirrored) = fc.data().split_at(one.len());
                let views = [(plain, false), (mirrored, true)].map(|(data, mirrored)| {
                    TensorView::new(data, one).map(|fc| View {
                        head: &self.head,
                        fc,
                        query: q,
                        mirrored,
                    })
                });
                let [a, b] = views;
                detect_views(&[a?, b?], top_k)
            }
            _ => self.head.detect(fc, q, top_k),
        }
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

/// The trunk's input for the views of one frame: the frame ImageNet-normalised into `out`'s first
/// image and, when `out` holds two, the frame mirrored left-right into the second (`rgb8`: the
/// frame, `H × W × 3` bytes for `out`'s `V × H × W × 3`).
pub fn normalize_views_into(rgb8: &[u8], mut out: TensorViewMut<'_>) -> Result<(), ShapeError> {
    let s = out.shape();
    if !matches!(s.n, 1 | 2) {
        return Err(ShapeError::Mismatch {
            op: "normalize_views_into",
            what: "the number of views",
            expected: "1 or 2".into(),
            got: s.n.to_string(),
        });
    }
    let one = Nhwc::new(1, s.h, s.w, s.c);
    let (plain, mirrored) = out.data_mut().split_at_mut(one.len());
    normalize_imagenet_rgb8_into(rgb8, TensorViewMut::new(plain, one)?)?;
    if s.n == 2 {
        // Normalisation is per pixel, so mirroring the normalised frame is the same; no copy of
        // the frame per call.
        let row = s.w * s.c;
        for (dst, src) in mirrored.chunks_exact_mut(row).zip(plain.chunks_exact(row)) {
            for (d, p) in dst.chunks_exact_mut(s.c).zip(src.chunks_exact(s.c).rev()) {
                d.copy_from_slice(p);
            }
        }
    }
    Ok(())
}
