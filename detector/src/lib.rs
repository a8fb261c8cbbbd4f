//! The grasp detector and the whole network's staged API: the part of "I Know What You Draw" after
//! the encoders (fusion, RPN, ROI head, decoding), plus [`Network`], which wires the model crate's
//! trunk and the sketch crate's encoder to it so each service can run its own stage.
//!
//! - [`fusion`]: `F = W·[Fc ⊙ Fs ; Fc]` folded once per sketch into its consumers' weights.
//! - [`anchors`], [`boxes`]: anchors, R-CNN delta coding, NMS.
//! - [`roi_align`]: torchvision-aligned ROI Align, fast path and literal reference.
//! - [`head`]: the RPN and ROI head on Fc, stage by stage; [`layer4`]: the paper-faithful ROI head
//!   (ResNet layer4 per ROI); [`decode`]: logits → ranked grasps.
//! - [`resize`]: camera frames to the network's input size, grasps back to frame pixels.
//! - [`reference`]: the head computed literally (F formed, naive kernels), the tests' ground truth.
//!
//! ```
//! use sketchgrasp_detector::head::GraspHead;
//! use sketchgrasp_model::{config::{ModelConfig, TrunkConfig}, Nhwc, Tensor};
//!
//! let mut cfg = ModelConfig::paper();
//! cfg.trunk = TrunkConfig::resnet18(4); // C = 16, tiny
//! cfg.rpn.mid_channels = 8;
//! cfg.roi_head.reduce_channels = 4;
//! cfg.roi_head.fc_width = 16;
//! let head = GraspHead::random(&cfg, 1).unwrap();
//! let query = head.fold_query(&vec![0.5; 16]).unwrap(); // once per sketch
//! let fc = Tensor::zeros(Nhwc::new(1, 30, 40, 16));     // a 640×480 frame's Fc
//! let grasps = head.detect(fc.view(), &query, 5).unwrap();
//! assert!(grasps.len() <= 5);
//! ```

pub mod anchors;
pub mod boxes;
pub mod decode;
pub mod ensemble;
pub mod error;
pub mod fusion;
pub mod head;
pub mod layer4;
pub mod linalg;
pub mod network;
pub mod reference;
pub mod resize;
pub mod roi_align;

pub use error::DetectorError;
pub use head::{Detection, FoldedQuery, GraspHead, Proposals, RoiOutput, RpnMaps};
pub use network::Network;
