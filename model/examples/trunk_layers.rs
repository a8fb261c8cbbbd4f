//! Every convolution of the ResNet-50 trunk (conv1..layer3) at 640×480, timed one by one with the
//! algorithm the model chooses, with the bias and ReLU epilogue (median of 7 after a warm-up), and
//! the sum weighted by how often each shape occurs:
//! `cargo run --release -p sketchgrasp-model --example trunk_layers -- THREADS`.

use sketchgrasp_model::ops::{Conv2d, Conv2dParams, Epilogue};
use sketchgrasp_model::{Nhwc, Tensor};
#[path = "common/timing.rs"]
mod timing;
use timing::median_ms;

fn main() {
    let threads: usize = std::env::args()
        .nth(1)
        .map_or(1, |a| a.parse().expect("THREADS is a number"));
    println!("| conv | count | input | algorithm | ms | GMAC/s | faer GEMM ms | ms × count |");
    println!("|---|---|---|---|---|---|---|---|");
    // (what, count, in channels, out channels, kernel, stride, input height, input width)
    let layers = [
        ("stem 7×7/2", 1, 3, 64, 7, 2, 480, 640),
        ("layer1 conv1 (first)", 1, 64, 64, 1, 1, 120, 160),
        ("layer1 conv1", 2, 256, 64, 1, 1, 120, 160),
        ("layer1 conv2 3×3", 3, 64, 64, 3, 1, 120, 160),
        ("layer1 conv3", 3, 64, 256, 1, 1, 120, 160),
        ("layer1 downsample", 1, 64, 256, 1, 1, 120, 160),
        ("layer2 conv1 (first)", 1, 256, 128, 1, 1, 120, 160),
        ("layer2 conv2 3×3/2", 1, 128, 128, 3, 2, 120, 160),
        ("layer2 conv1", 3, 512, 128, 1, 1, 60, 80),
        ("layer2 conv2 3×3", 3, 128, 128, 3, 1, 60, 80),
        ("layer2 conv3", 4, 128, 512, 1, 1, 60, 80),
        ("layer2 downsample 1×1/2", 1, 256, 512, 1, 2, 120, 160),
        ("layer3 conv1 (first)", 1, 512, 256, 1, 1, 60, 80),
        ("layer3 conv2 3×3/2", 1, 256, 256, 3, 2, 60, 80),
        ("layer3 conv1", 5, 1024, 256, 1, 1, 30, 40),
        ("layer3 conv2 3×3", 5, 256, 256, 3, 1, 30, 40),
        ("layer3 conv3", 6, 256, 1024, 1, 1, 30, 40),
        ("layer3 downsample 1×1/2", 1, 512, 1024, 1, 2, 60, 80),
    ];
    let (mut total, mut total_faer) = (0.0, 0.0);
    for (what, count, c, o, k, s, h, w) in layers {
        let p = Conv2dParams::new(c, o, k).stride(s).padding(k / 2);
        let weight: Vec<f32> = (0..p.weight_len())
            .map(|i| ((i * 31) % 97) as f32 / 97.0 - 0.5)
            .collect();
        let data = (0..h * w * c)
            .map(|i| ((i * 7919) % 255) as f32 / 255.0)
            .collect();
        let x = Tensor::from_vec(Nhwc::new(1, h, w, c), data).expect("sized");
        let conv = Conv2d::new(p, &weight, Some(&vec![0.1; o]), None).expect("valid");
        let os = conv.output_shape(x.shape()).expect("fits");
        let mut out = Tensor::zeros(os);
        let ms = median_ms(&conv, &x, &mut out, Epilogue::RELU, threads);
        let on_faer = conv.clone().with_faer_gemm();
        let faer_ms = median_ms(&on_faer, &x, &mut out, Epilogue::RELU, threads);
        total_faer += faer_ms * count as f64;
        let gmac = (os.h * os.w * o * c * k * k) as f64 / 1e9;
        total += ms * count as f64;
        println!(
            "| {what} | {count} | {h}×{w}×{c} | {:?} | {ms:.2} | {:.0} | {faer_ms:.2} | {:.2} |",
            conv.algo(),
            gmac / ms * 1e3,
            ms * count as f64
        );
    }
    println!("\nall convolutions: {total:.1} ms; with the GEMMs on faer {total_faer:.1} ms");
}
