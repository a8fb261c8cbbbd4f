//! The sketch-conditioned grasp network of "I Know What You Draw" (Lin et al., ICRA 2022), on faer:
//! the inference engine every service and the training parity tests run.
//!
//! Tensors are NHWC f32 over borrowed memory ([`TensorView`] / [`TensorViewMut`] over `&[f32]` /
//! `&mut [f32]`, e.g. a loaned iceoryx2 sample), readable in place as faer matrices `(N·H·W) × C`.
//! Every op has a naive reference beside its fast path ([`ops`]). [`config`] is the architecture
//! contract shared with training (`sketchgrasp-train`): the same config file and the same safetensors
//! names load here and there.
//!
//! | item | what |
//! |---|---|
//! | [`Tensor`], [`TensorView`], [`TensorViewMut`], [`Nhwc`] | NHWC f32, owned or borrowed; `as_mat()` / `as_mat_mut()` |
//! | [`ops::Conv2d`] | conv with BN folded, `forward(input, output, Epilogue { residual, relu }, par)`, `forward_reference` |
//! | [`ops::Linear`] | `Y = act(X·Wᵀ + b)` on faer row matrices, BN foldable |
//! | [`ops::max_pool2d`], [`ops::global_max_pool`], [`ops::global_mean_pool`] | pooling (+ `_reference`) |
//! | [`Weights`], [`save_safetensors`] | safetensors in (f32/f16/bf16 → f32, take-by-name, leftovers named) and out |
//! | [`Trunk`] | ResNet-50 / 18 / 34 trunk to layer3 from a [`config::TrunkConfig`] |
//! | [`normalize_imagenet_rgb8`] | RGB8 → the trunk's input |
//!
//! Threads are explicit: pass [`ops::par_threads`]`(n)` (`0` = all cores) to every fast path.
//!
//! ```
//! use sketchgrasp_model::{config::TrunkConfig, normalize_imagenet_rgb8, ops::par_threads, Trunk};
//! let trunk = Trunk::random(&TrunkConfig::resnet18(8), 7);
//! let rgb = vec![128u8; 32 * 48 * 3];
//! let x = normalize_imagenet_rgb8(&rgb, 32, 48).unwrap();
//! let fc = trunk.forward(x.view(), par_threads(1)).unwrap();
//! assert_eq!((fc.shape().h, fc.shape().w, fc.shape().c), (2, 3, 32));
//! ```

pub mod config;
pub mod grasp;
pub mod ops;
pub mod simd;
pub mod tensor;
pub mod trunk;
pub mod weights;

pub use tensor::{
    normalize_imagenet_rgb8, normalize_imagenet_rgb8_into, Nhwc, ShapeError, Tensor, TensorView,
    TensorViewMut, IMAGENET_MEAN, IMAGENET_STD,
};
pub use trunk::Trunk;
pub use weights::{average, save_named, save_safetensors, NamedTensor, Weights, WeightsError};
