//! The architecture config: one TOML file (`model.toml`) beside the weights (`model.safetensors`).
//!
//! This is the contract between training (candle) and the runtime (faer). Tensor names in the
//! safetensors file, all f32 unless noted by the loader:
//!
//! | part | names (shapes, PyTorch layout: conv OIHW, linear out×in) |
//! |---|---|
//! | trunk | torchvision names, no prefix: `conv1.weight`, `bn1.{weight,bias,running_mean,running_var}`, `layer1.0.conv1.weight`, `layer1.0.downsample.0.weight`, `layer1.0.downsample.1.*`, ... up to `layer3` |
//! | sketch GCN | `sketch.conv0.lin.{weight [H,4], bias [H]}`, `sketch.conv{1,2,3}.lin.{weight [H,2H], bias}`, `sketch.proj.{weight [C,4H], bias [C]}`, `sketch.bn.{weight,bias,running_mean,running_var} [C]` |
//! | sketch image variant | `sketch_cnn.` + torchvision trunk names, then `sketch_cnn.proj.{weight [C,Ct], bias}` |
//! | fusion | `fusion.weight [C, 2C, 1, 1]`: input channels `0..C` multiply `Fc ⊙ Fs`, `C..2C` multiply `Fc` |
//! | RPN | `rpn.conv.{weight [M,C,3,3], bias}`, `rpn.cls_logits.{weight [A,M,1,1], bias}` (one sigmoid logit per anchor), `rpn.bbox_pred.{weight [4A,M,1,1], bias}` |
//! | light ROI head | order: ROI Align on F (C channels) → `reduce` 1×1 + bias + ReLU per bin → flatten → fc6 → fc7. The runtime computes the same thing as reduce-without-bias on the map, ROI Align, then bias + ReLU (exact: ROI Align is linear per channel). `roi_head.reduce.{weight [R,C,1,1], bias}` (+ReLU), `roi_head.fc6.{weight [F, R·P·P], bias}` (input flattened PyTorch-style, index `(c·P + y)·P + x`), `roi_head.fc7.{weight [F,F], bias}` (+ReLU after each fc), `roi_head.cls_score.{weight [K,F], bias}`, `roi_head.bbox_pred.{weight [4K,F], bias}` |
//! | layer4 ROI head | `roi_head.layer4.*` (torchvision names after the prefix), global mean pool, then `cls_score`/`bbox_pred` on its channels |
//!
//! Conventions fixed here so that both sides agree:
//! - Input: RGB in [0, 1], normalised with ImageNet mean/std, NHWC.
//! - Anchors at feature cell (ix, iy): centre `(ix·s + (s−1)/2, iy·s + (s−1)/2)` with `s` the stride
//!   (16); for ratio `r = h/w` and scale `k`: `w = base·k/√r`, `h = base·k·√r`. Anchor index
//!   `a = ratio_index · n_scales + scale_index`; RPN channel `a` holds its logit, `4a..4a+4` its deltas.
//! - Boxes are `(x1, y1, x2, y2)` in input pixels, continuous (no +1). R-CNN deltas `(dx, dy, dw, dh)`
//!   with weights `rpn.box_weights` and `roi_head.box_weights`; `dw`, `dh` clamped at ln(1000/16).
//! - Classes: 0 = background, c ∈ 1..=18 ↔ θ = 10°·c mod 180 (θ from the image x axis,
//!   counter-clockwise on screen). ROI head delta channel `4c..4c+4` belongs to class `c`.
//! - ROI Align: torchvision `aligned = true` (pixel centres at +0.5), `sampling_ratio` samples per bin
//!   edge, spatial scale 1/stride.
//! - Sketch GCN: node features are the (x, y) of the kept points in [0, 1]. The neighbours N(i) of a
//!   node are its graph neighbours (previous and next point of its stroke) plus itself, so single-point
//!   strokes still contribute. EdgeConv: `x'ᵢ = max_{j∈N(i)} ReLU(W·[xᵢ ‖ xⱼ − xᵢ] + b)`. Layer 0 maps
//!   2 → H; layers 1..3 are residual (`x_{l+1} = x_l + EdgeConv_l(x_l)`); the concat `[x0‖x1‖x2‖x3]`
//!   (4H) goes through `proj` + BN (eval mode, eps 1e-5) + ReLU, then a max over nodes gives Fs (C).
//! - All BatchNorm layers use eps = 1e-5 and are folded into the preceding conv/linear at load time.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The whole network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub input: InputConfig,
    pub trunk: TrunkConfig,
    pub sketch: SketchEncoderConfig,
    pub rpn: RpnConfig,
    pub roi_head: RoiHeadConfig,
    /// How the runtime runs the network on a frame (absent: one plain view).
    #[serde(default)]
    pub inference: InferenceConfig,
}

/// Inference-time settings that need no weights of their own.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InferenceConfig {
    /// Also run the trunk on the left-right mirrored frame and average the two views' RPN and ROI
    /// outputs (test-time flip; training flips half its scenes). Fc then holds two maps, the
    /// frame's and the mirrored frame's, and the trunk and heads cost about twice as much.
    #[serde(default)]
    pub mirror: bool,
}

impl InferenceConfig {
    /// Views the trunk encodes per frame: 1, or 2 with the mirrored frame.
    pub fn views(&self) -> usize {
        1 + self.mirror as usize
    }
}

/// The largest model input side (and the largest side a frame is resized to) the runtime accepts.
pub const MAX_INPUT_SIDE: usize = 4096;

/// The image size the model was trained for; cameras and the demo feed frames of this size.
/// The network itself is fully convolutional and accepts any size that is a multiple of 16.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputConfig {
    pub width: usize,
    pub height: usize,
}

/// Block type of a ResNet trunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BlockKind {
    /// Two 3×3 convolutions (ResNet-18/34).
    Basic,
    /// 1×1, 3×3, 1×1 with expansion 4 (ResNet-50), stride on the 3×3 (torchvision v1.5).
    Bottleneck,
}

/// A torchvision-style ResNet cut after `layer3` (stride 16, or 8 with a dilated `layer3`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrunkConfig {
    pub block: BlockKind,
    /// Blocks in layer1, layer2, layer3 (ResNet-50: [3, 4, 6]).
    pub layers: [usize; 3],
    /// Width of the stem and of layer1's 3×3 convolutions (torchvision: 64); later layers double.
    pub base_width: usize,
    /// Stride of Fc: 16; 8 where `layer3` keeps stride 1 and dilates its later 3×3 convolutions
    /// by 2; or 4 where `layer2` does so too and `layer3` dilates by 4 (torchvision's
    /// `replace_stride_with_dilation`; same weight shapes, so weights fine-tune across strides).
    #[serde(default = "default_output_stride")]
    pub output_stride: usize,
    /// Which statistics the trunk's BatchNorm layers normalise with at inference.
    #[serde(default)]
    pub batch_norm: BatchNormStats,
}

/// The statistics of the trunk's BatchNorm at inference.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BatchNormStats {
    /// The running averages from training, folded into the convolutions (PyTorch's eval mode).
    #[default]
    Running,
    /// Each image's own per-channel mean and variance over its pixels, as the training saw them
    /// with one image per step (PyTorch's train mode at batch 1, without updating the averages).
    Image,
}

fn default_output_stride() -> usize {
    16
}

impl TrunkConfig {
    pub fn resnet50() -> Self {
        Self {
            block: BlockKind::Bottleneck,
            layers: [3, 4, 6],
            base_width: 64,
            output_stride: 16,
            batch_norm: BatchNormStats::Running,
        }
    }
    pub fn resnet18(base_width: usize) -> Self {
        Self {
            block: BlockKind::Basic,
            layers: [2, 2, 2],
            base_width,
            output_stride: 16,
            batch_norm: BatchNormStats::Running,
        }
    }
    pub fn resnet34(base_width: usize) -> Self {
        Self {
            block: BlockKind::Basic,
            layers: [3, 4, 6],
            base_width,
            output_stride: 16,
            batch_norm: BatchNormStats::Running,
        }
    }
    /// Channels of the trunk's output Fc (ResNet-50: 1024).
    pub fn out_channels(&self) -> usize {
        let expansion = match self.block {
            BlockKind::Basic => 1,
            BlockKind::Bottleneck => 4,
        };
        self.base_width * 4 * expansion
    }
    /// Total stride of the output: stem /4, then layer2 and layer3 /2 each unless dilated.
    pub fn stride(&self) -> usize {
        self.output_stride
    }
    /// Stride and dilation of layer `li`'s (0-based) block `bi`: of its first 3×3 convolution
    /// (which carries the stride), and of its later 3×3 convolutions.
    pub fn block_geometry(&self, li: usize, bi: usize) -> BlockGeometry {
        let dilated = self.layer_dilation(li) > 1;
        let stride = if bi == 0 && li > 0 && !dilated { 2 } else { 1 };
        // torchvision: a dilated layer's first block keeps the previous dilation on its strided conv.
        let first_dilation = if bi > 0 {
            self.layer_dilation(li)
        } else {
            li.checked_sub(1)
                .map_or(1, |prev| self.layer_dilation(prev))
        };
        BlockGeometry {
            stride,
            first_dilation,
            later_dilation: self.layer_dilation(li),
        }
    }
    /// Dilation of layer `li` (0-based): 1 while strided; each layer that drops its stride of 2
    /// doubles it.
    fn layer_dilation(&self, li: usize) -> usize {
        // The first dilated layer: layer3 (2) at stride 8, layer2 (1) at stride 4.
        let first_dilated = match self.output_stride {
            4 => 1,
            8 => 2,
            _ => 3,
        };
        if li >= first_dilated {
            1 << (li + 1 - first_dilated)
        } else {
            1
        }
    }
}

/// Where a trunk block samples its input (see [`TrunkConfig::block_geometry`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockGeometry {
    pub stride: usize,
    /// Dilation of the first 3×3 convolution (the strided one).
    pub first_dilation: usize,
    /// Dilation of the block's other 3×3 convolutions.
    pub later_dilation: usize,
}

/// Which sketch encoder produces Fs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SketchEncoderKind {
    /// The paper's graph model: RDP → stroke graph → EdgeConv GCN → max pool.
    Graph,
    /// The paper's image variant: rasterised sketch → ResNet trunk → global pool → linear.
    Image,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SketchEncoderConfig {
    pub kind: SketchEncoderKind,
    /// GCN hidden width H (paper: 128).
    pub hidden: usize,
    /// RDP tolerance on the 0-255 scale (paper: 2.0).
    pub rdp_epsilon: f32,
    /// Cap on graph nodes N_s.
    pub max_nodes: usize,
    /// Image variant only: the raster side and its trunk.
    pub raster_size: usize,
    pub raster_trunk: Option<TrunkConfig>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RpnConfig {
    /// Channels M of the 3×3 convolution (paper: 512).
    pub mid_channels: usize,
    pub anchor_base: f32,
    pub anchor_scales: Vec<f32>,
    /// Anchor aspect ratios h/w.
    pub anchor_ratios: Vec<f32>,
    pub box_weights: [f32; 4],
    pub pre_nms_top_n: usize,
    pub post_nms_top_n: usize,
    pub nms_threshold: f32,
    /// Proposals smaller than this (pixels, either side) are dropped.
    pub min_size: f32,
}

impl RpnConfig {
    pub fn num_anchors(&self) -> usize {
        self.anchor_scales.len() * self.anchor_ratios.len()
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoiHeadKind {
    /// 1×1 reduce, two fully connected layers: fits a CPU budget.
    Light,
    /// The paper's: ResNet layer4 on each ROI.
    Layer4,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoiHeadConfig {
    pub kind: RoiHeadKind,
    /// ROI Align output side P (7).
    pub pool_size: usize,
    pub sampling_ratio: usize,
    /// Light head: channels R after the 1×1 reduction (256) and width F of the fc layers (1024).
    pub reduce_channels: usize,
    pub fc_width: usize,
    /// K = 19: background + 18 orientation bins of 10°.
    pub num_classes: usize,
    pub box_weights: [f32; 4],
    pub score_threshold: f32,
    pub nms_threshold: f32,
    /// Detections kept per image after ranking.
    pub detections_per_image: usize,
    /// How ROIs become scored grasps (default `per_class`, the paper's decode).
    #[serde(default)]
    pub decode: RoiDecode,
}

/// The ROI head's decode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoiDecode {
    /// Every (ROI, orientation class) pair is a candidate scored by that class's probability;
    /// NMS per class (torchvision's Faster R-CNN decode).
    #[default]
    PerClass,
    /// One candidate per ROI: its most likely orientation, scored by the ROI's foreground
    /// probability 1 − p(background); class-agnostic NMS. Neighbouring 10° bins split the
    /// probability of one grasp, so this ranks ROIs by "is a grasp" rather than by a bin's share.
    BestClass,
}

impl ModelConfig {
    /// The paper's network: ResNet-50 trunk, graph sketch encoder, light ROI head.
    pub fn paper() -> Self {
        Self {
            input: InputConfig {
                width: 640,
                height: 480,
            },
            trunk: TrunkConfig::resnet50(),
            sketch: SketchEncoderConfig {
                kind: SketchEncoderKind::Graph,
                hidden: 128,
                rdp_epsilon: 2.0,
                max_nodes: 256,
                raster_size: 224,
                raster_trunk: None,
            },
            rpn: RpnConfig {
                mid_channels: 512,
                anchor_base: 16.0,
                anchor_scales: vec![2.0, 4.0, 8.0, 16.0, 32.0],
                anchor_ratios: vec![0.5, 1.0, 2.0],
                box_weights: [1.0, 1.0, 1.0, 1.0],
                pre_nms_top_n: 6000,
                post_nms_top_n: 300,
                nms_threshold: 0.7,
                min_size: 1.0,
            },
            roi_head: RoiHeadConfig {
                kind: RoiHeadKind::Light,
                pool_size: 7,
                sampling_ratio: 2,
                reduce_channels: 256,
                fc_width: 1024,
                num_classes: 19,
                box_weights: [10.0, 10.0, 5.0, 5.0],
                score_threshold: 0.05,
                nms_threshold: 0.3,
                detections_per_image: 100,
                decode: RoiDecode::PerClass,
            },
            inference: InferenceConfig::default(),
        }
    }

    /// Channels C of Fc, Fs and the fused map F.
    pub fn feature_channels(&self) -> usize {
        self.trunk.out_channels()
    }

    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::Io(path.display().to_string(), e.to_string()))?;
        Self::from_toml_str(&text).map_err(|e| match e {
            ConfigError::Parse(msg) => ConfigError::Parse(format!("{}: {msg}", path.display())),
            other => other,
        })
    }

    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("a ModelConfig always serialises")
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field: &str, why: &str| Err(ConfigError::Invalid(format!("{field}: {why}")));
        if self.input.width == 0 || self.input.height == 0 {
            return bad("input", "width and height must be positive");
        }
        // Every size below allocates (tensors, weights, shared memory): a hostile or mistyped
        // file must fail here, by name, not as an abort on memory later.
        let limits: [(&str, usize, usize); 14] = [
            ("input.width", self.input.width, MAX_INPUT_SIDE),
            ("input.height", self.input.height, MAX_INPUT_SIDE),
            ("trunk.base_width", self.trunk.base_width, 512),
            (
                "trunk.layers",
                self.trunk.layers.iter().copied().max().unwrap_or(0),
                64,
            ),
            ("sketch.hidden", self.sketch.hidden, 4096),
            ("sketch.max_nodes", self.sketch.max_nodes, 4096),
            ("sketch.raster_size", self.sketch.raster_size, 1024),
            ("rpn.mid_channels", self.rpn.mid_channels, 4096),
            ("rpn.pre_nms_top_n", self.rpn.pre_nms_top_n, 100_000),
            ("rpn.post_nms_top_n", self.rpn.post_nms_top_n, 100_000),
            ("roi_head.pool_size", self.roi_head.pool_size, 32),
            ("roi_head.sampling_ratio", self.roi_head.sampling_ratio, 16),
            (
                "roi_head.reduce_channels",
                self.roi_head.reduce_channels.max(self.roi_head.fc_width),
                8192,
            ),
            (
                "roi_head.detections_per_image",
                self.roi_head.detections_per_image,
                10_000,
            ),
        ];
        for (field, value, limit) in limits {
            if value > limit {
                return Err(ConfigError::Invalid(format!(
                    "{field} is {value}, the limit is {limit}"
                )));
            }
        }
        if self.rpn.num_anchors() > 256 {
            return bad("rpn", "at most 256 anchors (scales × ratios)");
        }
        if self.trunk.base_width == 0 || self.trunk.layers.contains(&0) {
            return bad("trunk", "base_width and every layer count must be positive");
        }
        if !matches!(self.trunk.output_stride, 4 | 8 | 16) {
            return bad("trunk.output_stride", "must be 4, 8 or 16");
        }
        if self.sketch.hidden == 0 || self.sketch.max_nodes < 2 {
            return bad("sketch", "hidden must be positive and max_nodes at least 2");
        }
        if self.sketch.kind == SketchEncoderKind::Image && self.sketch.raster_trunk.is_none() {
            return bad(
                "sketch.raster_trunk",
                "the image sketch encoder needs a raster trunk",
            );
        }
        if self.rpn.anchor_scales.is_empty() || self.rpn.anchor_ratios.is_empty() {
            return bad("rpn", "anchor_scales and anchor_ratios must not be empty");
        }
        if self
            .rpn
            .anchor_ratios
            .iter()
            .chain(&self.rpn.anchor_scales)
            .any(|v| v.is_nan() || *v <= 0.0)
        {
            return bad("rpn", "anchor scales and ratios must be positive");
        }
        if self.roi_head.num_classes != 19 {
            return bad(
                "roi_head.num_classes",
                "must be 19 (background + 18 orientation bins)",
            );
        }
        if self.roi_head.pool_size == 0 || self.roi_head.sampling_ratio == 0 {
            return bad("roi_head", "pool_size and sampling_ratio must be positive");
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    #[error("cannot read model config {0}: {1}")]
    Io(String, String),
    #[error("model config does not parse: {0}")]
    Parse(String),
    #[error("model config is invalid: {0}")]
    Invalid(String),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_paper_config_is_the_papers_network_at_1280x720() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/paper-1280x720.toml");
        let text = std::fs::read_to_string(path).unwrap();
        let mut want = ModelConfig::paper();
        (want.input.width, want.input.height) = (1280, 720);
        assert_eq!(ModelConfig::from_toml_str(&text).unwrap(), want);
    }

    #[test]
    fn paper_config_round_trips_through_toml() {
        let config = ModelConfig::paper();
        let text = config.to_toml_string();
        assert_eq!(ModelConfig::from_toml_str(&text).unwrap(), config);
        assert_eq!(config.feature_channels(), 1024);
        assert_eq!(config.rpn.num_anchors(), 15);
    }

    #[test]
    fn inference_defaults_to_one_plain_view_and_reads_the_mirror() {
        let plain = ModelConfig::paper().to_toml_string();
        let without: String = plain
            .split("[inference]")
            .next()
            .expect("text before the section")
            .to_string();
        let cfg = ModelConfig::from_toml_str(&without).unwrap();
        assert!(!cfg.inference.mirror);
        assert_eq!(cfg.inference.views(), 1);
        let with = format!("{without}\n[inference]\nmirror = true\n");
        let cfg = ModelConfig::from_toml_str(&with).unwrap();
        assert_eq!(cfg.inference.views(), 2);
        let err = ModelConfig::from_toml_str(&format!("{with}flip = 1\n")).unwrap_err();
        assert!(err.to_string().contains("flip"), "{err}");
    }

    #[test]
    fn sizes_that_would_exhaust_memory_are_refused_by_name() {
        let text = ModelConfig::paper().to_toml_string();
        let huge = text.replacen("width = 640", "width = 100000", 1);
        let huge = huge.replacen("height = 480", "height = 80000", 1);
        assert_ne!(huge, text, "the paper's input is 640x480");
        let err = ModelConfig::from_toml_str(&huge).unwrap_err().to_string();
        assert!(
            err.contains("input.width is 100000, the limit is 4096"),
            "{err}"
        );
        let wide = text.replacen("base_width = 64", "base_width = 1000000", 1);
        let err = ModelConfig::from_toml_str(&wide).unwrap_err().to_string();
        assert!(err.contains("trunk.base_width is 1000000"), "{err}");
    }

    #[test]
    fn unknown_field_is_rejected_by_name() {
        let text = ModelConfig::paper()
            .to_toml_string()
            .replace("[trunk]", "[trunk]\nbogus = 1");
        let err = ModelConfig::from_toml_str(&text).unwrap_err();
        assert!(err.to_string().contains("bogus"), "{err}");
    }

    #[test]
    fn output_stride_defaults_to_16_and_only_4_8_or_16_load() {
        let text = ModelConfig::paper().to_toml_string();
        let without = text.replace("output_stride = 16\n", "");
        assert_ne!(without, text);
        assert_eq!(
            ModelConfig::from_toml_str(&without).unwrap().trunk.stride(),
            16
        );
        let s8 = text.replace("output_stride = 16", "output_stride = 8");
        assert_eq!(ModelConfig::from_toml_str(&s8).unwrap().trunk.stride(), 8);
        let s4 = text.replace("output_stride = 16", "output_stride = 4");
        assert_eq!(ModelConfig::from_toml_str(&s4).unwrap().trunk.stride(), 4);
        let err =
            ModelConfig::from_toml_str(&text.replace("output_stride = 16", "output_stride = 2"))
                .unwrap_err();
        assert!(err.to_string().contains("trunk.output_stride"), "{err}");
    }

    #[test]
    fn small_trunks_have_expected_channels() {
        assert_eq!(TrunkConfig::resnet18(64).out_channels(), 256);
        assert_eq!(TrunkConfig::resnet18(16).out_channels(), 64);
    }
}
