//! Micro-timings of the candle ops a training step is made of (to find where time goes).
use candle_core::{Device, Tensor, Var};
use std::time::Instant;

fn time<F: FnMut()>(name: &str, mut f: F) {
    f();
    let t = Instant::now();
    for _ in 0..5 {
        f();
    }
    println!("{name}: {:?}", t.elapsed() / 5);
}

fn main() {
    let dev = Device::Cpu;
    let a = Tensor::randn(0f32, 1.0, (32, 288), &dev).unwrap();
    let b = Tensor::randn(0f32, 1.0, (288, 4800), &dev).unwrap();
    time("matmul 32x288x4800", || {
        a.matmul(&b).unwrap();
    });
    let x = Tensor::randn(0f32, 1.0, (1, 32, 60, 80), &dev).unwrap();
    let g = Tensor::randn(0f32, 1.0, (1, 32, 1, 1), &dev).unwrap();
    time("broadcast_mul 32x60x80", || {
        x.broadcast_mul(&g).unwrap();
    });
    time("pad+narrow+contiguous", || {
        x.pad_with_zeros(2, 1, 1)
            .unwrap()
            .pad_with_zeros(3, 1, 1)
            .unwrap()
            .narrow(2, 1, 60)
            .unwrap()
            .narrow(3, 1, 80)
            .unwrap()
            .contiguous()
            .unwrap();
    });
    time("transpose contiguous", || {
        x.transpose(0, 1).unwrap().contiguous().unwrap();
    });
    time("mean_keepdim", || {
        x.reshape((32, 4800)).unwrap().mean_keepdim(1).unwrap();
    });
    let k = Tensor::randn(0f32, 1.0, (32, 32, 3, 3), &dev).unwrap();
    time("candle conv2d 3x3 32->32 60x80", || {
        x.conv2d(&k, 1, 1, 1, 1).unwrap();
    });
    time("gemm conv2d", || {
        sketchgrasp_train::net::conv2d_gemm(&x, &k, 1, 1).unwrap();
    });
    let v = Var::from_tensor(&x).unwrap();
    time("gemm conv fwd+bwd", || {
        let y = sketchgrasp_train::net::conv2d_gemm(v.as_tensor(), &k, 1, 1).unwrap();
        y.sum_all().unwrap().backward().unwrap();
    });
    time("narrow bwd", || {
        let y = v.as_tensor().narrow(3, 1, 70).unwrap();
        y.sum_all().unwrap().backward().unwrap();
    });
    time("sum bwd", || {
        v.as_tensor().sum_all().unwrap().backward().unwrap();
    });
    time("mul bwd", || {
        (v.as_tensor() * 2.0)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
    });
    let bv = Var::from_tensor(&b).unwrap();
    time("matmul bwd", || {
        a.matmul(bv.as_tensor())
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
    });
    time("candle conv fwd+bwd", || {
        let y = v.as_tensor().conv2d(&k, 1, 1, 1, 1).unwrap();
        y.sum_all().unwrap().backward().unwrap();
    });
    // A stride-8 layer3 convolution: 128 → 128, 3×3, dilation 2, on 40×30.
    let x3 = Var::from_tensor(&Tensor::randn(0f32, 1.0, (1, 128, 30, 40), &dev).unwrap()).unwrap();
    let k3 = Var::from_tensor(&Tensor::randn(0f32, 1.0, (128, 128, 3, 3), &dev).unwrap()).unwrap();
    time("layer3 conv fwd", || {
        sketchgrasp_train::net::conv2d_gemm_dilated(x3.as_tensor(), k3.as_tensor(), 1, 2, 2)
            .unwrap();
    });
    time("layer3 conv fwd+bwd", || {
        let y =
            sketchgrasp_train::net::conv2d_gemm_dilated(x3.as_tensor(), k3.as_tensor(), 1, 2, 2)
                .unwrap();
        y.sum_all().unwrap().backward().unwrap();
    });
    let wm = Var::from_tensor(&Tensor::randn(0f32, 1.0, (128, 1152), &dev).unwrap()).unwrap();
    let cols = Var::from_tensor(&Tensor::randn(0f32, 1.0, (1152, 1200), &dev).unwrap()).unwrap();
    time("layer3 gemm alone fwd+bwd", || {
        let y = wm.as_tensor().matmul(cols.as_tensor()).unwrap();
        y.sum_all().unwrap().backward().unwrap();
    });
}
