//! The stride-1 3×3 convolutions of the shipped model and of ResNet-50 at 640×480, each timed by
//! Winograd F(4×4, 3×3) and by im2col + GEMM in the same run (median of 7 after a warm-up):
//! `cargo run --release -p sketchgrasp-model --example conv_algos -- THREADS`.

use sketchgrasp_model::ops::{Conv2d, Conv2dParams, ConvAlgo, Epilogue};
use sketchgrasp_model::{Nhwc, Tensor};
#[path = "common/timing.rs"]
mod timing;
use timing::median_ms;

fn main() {
    let threads: usize = std::env::args()
        .nth(1)
        .map_or(1, |a| a.parse().expect("THREADS is a number"));
    println!("| layer | input | Winograd ms | im2col ms | speed-up |");
    println!("|---|---|---|---|---|");
    // (what, images, channels, height, width, dilation)
    for (what, n, c, h, w, d) in [
        ("shipped layer1", 2, 32, 60, 80, 1),
        ("shipped layer2", 2, 64, 30, 40, 1),
        ("shipped layer3 (dilated)", 2, 128, 30, 40, 2),
        ("ResNet-50 layer1", 1, 64, 120, 160, 1),
        ("ResNet-50 layer2", 1, 128, 60, 80, 1),
        ("ResNet-50 layer3", 1, 256, 30, 40, 1),
    ] {
        let p = Conv2dParams::new(c, c, 3).padding(d).dilation(d);
        let weight: Vec<f32> = (0..p.weight_len())
            .map(|i| ((i * 31) % 97) as f32 / 97.0 - 0.5)
            .collect();
        let data = (0..n * h * w * c)
            .map(|i| ((i * 7919) % 255) as f32 / 255.0)
            .collect();
        let x = Tensor::from_vec(Nhwc::new(n, h, w, c), data).expect("sized");
        let wino = Conv2d::new(p, &weight, None, None).expect("valid");
        assert_eq!(wino.algo(), ConvAlgo::Winograd);
        let plain = wino
            .clone()
            .with_algo(ConvAlgo::Im2col)
            .expect("always fits");
        let mut out = Tensor::zeros(wino.output_shape(x.shape()).expect("fits"));
        let a = median_ms(&wino, &x, &mut out, Epilogue::NONE, threads);
        let b = median_ms(&plain, &x, &mut out, Epilogue::NONE, threads);
        println!(
            "| {what} | {n}×{h}×{w}×{c}, dilation {d} | {a:.2} | {b:.2} | {:.2}× |",
            b / a
        );
    }
}
