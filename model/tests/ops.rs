//! Fast paths against the naive references: property tests over random shapes (tile-straddling sizes,
//! odd strides, padding, dilation) and named regression cases.

mod common;
use common::*;
use proptest::prelude::*;
use sketchgrasp_model::ops::{
    conv2d_reference, global_max_pool, global_max_pool_reference, global_mean_pool,
    global_mean_pool_reference, max_pool2d, max_pool2d_reference, par_threads, BatchNorm, Conv2d,
    Conv2dParams, ConvAlgo, Epilogue, Linear, Pool2dParams,
};
use sketchgrasp_model::{Nhwc, Tensor};

/// Runs conv fast (1 and 2 threads, with and without residual/ReLU) against `conv2d_reference`,
/// by every algorithm that applies.
fn check_conv(p: Conv2dParams, n: usize, h: usize, w: usize, seed: u64) {
    let mut r = rng(seed);
    let input = random_tensor(&mut r, Nhwc::new(n, h, w, p.in_channels));
    let weight = uniform(&mut r, p.weight_len());
    let bias = uniform(&mut r, p.out_channels);
    let chosen = Conv2d::new(p, &weight, Some(&bias), None).unwrap();
    for algo in [
        ConvAlgo::Gemm1x1,
        ConvAlgo::Strided1x1,
        ConvAlgo::Im2col,
        ConvAlgo::Winograd,
    ] {
        if let Ok(conv) = chosen.clone().with_algo(algo) {
            check_conv_by(&conv, &input, &weight, &bias, seed);
        }
    }
}

fn check_conv_by(conv: &Conv2d, input: &Tensor, weight: &[f32], bias: &[f32], seed: u64) {
    let mut r = rng(seed ^ 0x5eed);
    let p = *conv.params();
    let Nhwc { n, h, w, .. } = input.shape();
    let algo = conv.algo();
    // Winograd's transforms cost accuracy: F(4×4, 3×3) rounds through values up to 100× the
    // inputs.
    let tol = if algo == ConvAlgo::Winograd {
        2e-5
    } else {
        1e-5
    };
    let os = conv.output_shape(input.shape()).unwrap();
    let mut want = Tensor::zeros(os);
    conv2d_reference(input.view(), weight, Some(bias), &p, want.view_mut()).unwrap();
    let residual = random_tensor(&mut r, os);
    for threads in [1, 2] {
        let mut got = Tensor::zeros(os);
        conv.forward(
            input.view(),
            got.view_mut(),
            Epilogue::NONE,
            par_threads(threads),
        )
        .unwrap();
        let e = max_rel_err(got.data(), want.data());
        assert!(
            e < tol,
            "{algo:?} {p:?} on {n}×{h}×{w}, {threads} threads: rel err {e}"
        );

        conv.forward(
            input.view(),
            got.view_mut(),
            Epilogue::residual_relu(residual.view()),
            par_threads(threads),
        )
        .unwrap();
        let fused: Vec<f32> = want
            .data()
            .iter()
            .zip(residual.data())
            .map(|(a, b)| (a + b).max(0.0))
            .collect();
        let e = max_rel_err(got.data(), &fused);
        assert!(e < tol, "{algo:?} {p:?} residual+relu: rel err {e}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn conv_fast_matches_reference(
        c in prop::sample::select(vec![1usize, 3, 4, 15, 16, 17, 31]),
        o in prop::sample::select(vec![1usize, 2, 15, 16, 17, 32, 33, 48]),
        k in prop::sample::select(vec![(1usize, 1usize), (3, 3), (2, 2), (5, 5), (7, 7), (1, 3), (3, 1)]),
        stride in 1usize..4,
        pad in 0usize..4,
        dil in 1usize..3,
        h in 1usize..20,
        w in 1usize..20,
        n in 1usize..3,
        seed in any::<u64>(),
    ) {
        let mut p = Conv2dParams::new(c, o, 1);
        p.kernel = [k.0, k.1];
        p.stride = [stride, 1 + (stride + 1) % 3];
        p.padding = [pad, pad.saturating_sub(1)];
        p.dilation = [dil, 1];
        // Skip geometries whose kernel does not fit (they must be errors, checked below).
        if p.output_shape(Nhwc::new(n, h, w, c)).is_ok() {
            check_conv(p, n, h, w, seed);
        }
    }
}

#[test]
fn conv_tile_straddling_channels() {
    // GEMM tile edges: 127/128/129 inputs and outputs, 1×1 in place and 3×3 im2col.
    for (i, &(c, o)) in [(127, 129), (128, 128), (129, 127)].iter().enumerate() {
        check_conv(Conv2dParams::new(c, o, 1), 1, 9, 7, i as u64);
        check_conv(
            Conv2dParams::new(c, o, 3).padding(1),
            1,
            5,
            6,
            10 + i as u64,
        );
    }
    // Many output rows, so that blocks split unevenly across threads.
    check_conv(Conv2dParams::new(16, 17, 3).padding(1), 1, 127, 129, 20);
    check_conv(
        Conv2dParams::new(3, 16, 7).stride(2).padding(3),
        1,
        65,
        97,
        21,
    );
}

#[test]
fn conv_regression_cases() {
    // The trunk's own geometries at small sizes.
    check_conv(
        Conv2dParams::new(3, 8, 7).stride(2).padding(3),
        2,
        33,
        31,
        30,
    ); // stem, odd sizes
    check_conv(Conv2dParams::new(16, 32, 1).stride(2), 1, 15, 17, 31); // downsample 1×1/2
    check_conv(
        Conv2dParams::new(8, 8, 3).stride(2).padding(1),
        1,
        16,
        15,
        32,
    ); // layer2.0.conv2
    check_conv(
        Conv2dParams::new(4, 4, 3).padding(2).dilation(2),
        1,
        6,
        6,
        33,
    ); // dilated
    check_conv(Conv2dParams::new(2, 3, 3).padding(3), 1, 1, 1, 34); // padding > kernel/2
}

/// The packed GEMM kernel's cases (where this CPU has one): a 1×1 expansion, a strided 1×1
/// read in place, a strided 3×3 through im2col, and Winograd's GEMMs; each against the
/// reference and against the same convolution on faer's GEMM.
#[test]
fn packed_gemm_convolutions_match_the_reference() {
    let cases = [
        (Conv2dParams::new(64, 256, 1), 1, 13, 11),
        (Conv2dParams::new(32, 128, 1).stride(2), 2, 15, 17),
        (
            Conv2dParams::new(16, 128, 3).stride(2).padding(1),
            1,
            11,
            13,
        ),
        (Conv2dParams::new(32, 64, 3).padding(1), 2, 19, 21),
    ];
    for (i, (p, n, h, w)) in cases.into_iter().enumerate() {
        check_conv(p, n, h, w, 40 + i as u64);
        let mut r = rng(50 + i as u64);
        let weight = uniform(&mut r, p.weight_len());
        let conv = Conv2d::new(p, &weight, None, None).unwrap();
        if sketchgrasp_model::ops::gemm::Isa::detect().is_some() {
            assert!(conv.packed_gemm(), "{p:?} runs on the packed kernel");
        }
        let input = random_tensor(&mut r, Nhwc::new(n, h, w, p.in_channels));
        let os = conv.output_shape(input.shape()).unwrap();
        let (mut a, mut b) = (Tensor::zeros(os), Tensor::zeros(os));
        conv.forward(input.view(), a.view_mut(), Epilogue::NONE, par_threads(2))
            .unwrap();
        let on_faer = conv.clone().with_faer_gemm();
        assert!(!on_faer.packed_gemm());
        on_faer
            .forward(input.view(), b.view_mut(), Epilogue::NONE, par_threads(2))
            .unwrap();
        let e = max_rel_err(a.data(), b.data());
        assert!(e < 1e-5, "{p:?}: packed against faer, rel err {e}");
    }
}

/// The stem and other few-channel convolutions run on the direct kernel where the CPU has one,
/// and match the reference: pixel remainders at each row's end, channel counts of 1-4 vectors,
/// padding on every side, two images, and the same convolution on faer.
#[test]
fn few_channel_convolutions_run_direct_and_match_the_reference() {
    let cases = [
        (Conv2dParams::new(3, 64, 7).stride(2).padding(3), 1, 29, 37),
        (Conv2dParams::new(3, 48, 7).stride(2).padding(3), 2, 16, 19),
        (Conv2dParams::new(1, 16, 3).padding(1), 1, 9, 13),
        (
            Conv2dParams {
                stride: [1, 2],
                ..Conv2dParams::new(4, 32, 5).padding(2)
            },
            1,
            11,
            17,
        ),
    ];
    for (i, (p, n, h, w)) in cases.into_iter().enumerate() {
        check_conv(p, n, h, w, 90 + i as u64);
        let mut r = rng(95 + i as u64);
        let weight = uniform(&mut r, p.weight_len());
        let conv = Conv2d::new(p, &weight, None, None).unwrap();
        if sketchgrasp_model::ops::gemm::Isa::detect().is_some() {
            assert!(conv.direct_kernel(), "{p:?} runs on the direct kernel");
        }
        assert!(!conv.clone().with_faer_gemm().direct_kernel());
    }
    // Dilated, or many channels: im2col.
    let dilated = Conv2dParams::new(3, 64, 3).padding(2).dilation(2);
    let conv = Conv2d::new(dilated, &vec![0.0; dilated.weight_len()], None, None).unwrap();
    assert!(!conv.direct_kernel());
    let wide = Conv2dParams::new(8, 64, 3).stride(2).padding(1);
    let conv = Conv2d::new(wide, &vec![0.0; wide.weight_len()], None, None).unwrap();
    assert!(!conv.direct_kernel());
}

#[test]
fn winograd_is_chosen_for_the_trunks_3x3_convolutions_and_matches_the_reference() {
    let p = Conv2dParams::new(64, 64, 3).padding(1);
    assert_eq!(ConvAlgo::choose(&p), ConvAlgo::Winograd);
    assert_eq!(ConvAlgo::choose(&p.stride(2)), ConvAlgo::Im2col);
    assert_eq!(
        ConvAlgo::choose(&Conv2dParams::new(8, 64, 3).padding(1)),
        ConvAlgo::Im2col
    );
    assert_eq!(
        ConvAlgo::choose(&Conv2dParams::new(64, 64, 1)),
        ConvAlgo::Gemm1x1
    );
    // Layer1's shape (tiles cut by both edges), layer3's dilated one, the RPN's, two images.
    check_conv(p, 1, 19, 23, 40);
    check_conv(
        Conv2dParams::new(32, 48, 3).padding(2).dilation(2),
        1,
        17,
        22,
        41,
    );
    check_conv(Conv2dParams::new(24, 40, 3).padding(1), 2, 9, 13, 42);
    check_conv(Conv2dParams::new(16, 16, 3), 1, 11, 10, 43); // no padding
    check_conv(
        Conv2dParams::new(16, 16, 3).padding(1).dilation(3),
        1,
        5,
        26,
        44,
    ); // dilation > tile
}

#[test]
fn conv_rejects_bad_shapes_by_name() {
    let p = Conv2dParams::new(4, 8, 3);
    let conv = Conv2d::new(p, &vec![0.0; p.weight_len()], None, None).unwrap();
    for (input, output, named) in [
        (
            Nhwc::new(1, 5, 5, 3),
            Nhwc::new(1, 3, 3, 8),
            "input channels",
        ),
        (Nhwc::new(1, 5, 5, 4), Nhwc::new(1, 4, 3, 8), "output shape"),
    ] {
        let x = Tensor::zeros(input);
        let mut y = Tensor::zeros(output);
        let e = conv
            .forward(x.view(), y.view_mut(), Epilogue::NONE, par_threads(1))
            .unwrap_err();
        assert!(e.to_string().contains(named), "{e}");
    }
    let small = Tensor::zeros(Nhwc::new(1, 2, 2, 4));
    assert!(conv.output_shape(small.shape()).is_err());
    let e = Conv2d::new(p, &[0.0; 5], None, None).unwrap_err();
    assert!(e.to_string().contains("weight length"), "{e}");
    let res = Tensor::zeros(Nhwc::new(1, 3, 3, 7));
    let x = Tensor::zeros(Nhwc::new(1, 5, 5, 4));
    let mut y = Tensor::zeros(Nhwc::new(1, 3, 3, 8));
    let e = conv
        .forward(
            x.view(),
            y.view_mut(),
            Epilogue::residual_relu(res.view()),
            par_threads(1),
        )
        .unwrap_err();
    assert!(e.to_string().contains("residual"), "{e}");
}

fn random_bn(r: &mut rand_chacha::ChaCha8Rng, c: usize) -> BatchNorm {
    BatchNorm {
        weight: uniform(r, c),
        bias: uniform(r, c),
        running_mean: uniform(r, c),
        running_var: uniform(r, c).iter().map(|v| v.abs() + 0.1).collect(),
        eps: 1e-5,
    }
}

#[test]
fn batch_norm_with_each_images_statistics_matches_its_reference() {
    for (i, shape) in [
        Nhwc::new(1, 9, 11, 5),
        Nhwc::new(3, 4, 7, 17),
        Nhwc::new(2, 1, 1, 3),
    ]
    .into_iter()
    .enumerate()
    {
        let mut r = rng(60 + i as u64);
        let bn = random_bn(&mut r, shape.c);
        // An offset and scale per sample, as different images give.
        let mut x = random_tensor(&mut r, shape);
        let per = shape.h * shape.w * shape.c;
        for (n, chunk) in x.data_mut().chunks_exact_mut(per).enumerate() {
            chunk
                .iter_mut()
                .for_each(|v| *v = *v * (1.0 + n as f32) + 2.0 * n as f32);
        }
        let res = random_tensor(&mut r, shape);
        for epilogue in [Epilogue::NONE, Epilogue::residual_relu(res.view())] {
            let mut want = x.clone();
            bn.apply_image_stats_reference(want.view_mut(), epilogue)
                .unwrap();
            let mut got = x.clone();
            bn.apply_image_stats(got.view_mut(), epilogue, par_threads(2))
                .unwrap();
            let e = max_rel_err(got.data(), want.data());
            assert!(e < 1e-5, "{shape}: rel err {e}");
        }
        // Without the epilogue each sample's channel has mean β and spread |γ| (unless one pixel).
        let mut y = x.clone();
        bn.apply_image_stats(y.view_mut(), Epilogue::NONE, par_threads(1))
            .unwrap();
        if shape.h * shape.w > 1 {
            for n in 0..shape.n {
                let vals: Vec<f32> = y.data()[n * per..(n + 1) * per]
                    .iter()
                    .skip(2)
                    .step_by(shape.c)
                    .copied()
                    .collect();
                let mean = vals.iter().sum::<f32>() / vals.len() as f32;
                assert!(
                    (mean - bn.bias[2]).abs() < 1e-4,
                    "{shape} sample {n}: mean {mean}"
                );
            }
        }
    }
    let bn = random_bn(&mut rng(70), 4);
    let mut x = Tensor::zeros(Nhwc::new(1, 2, 2, 3));
    let e = bn
        .apply_image_stats(x.view_mut(), Epilogue::NONE, par_threads(1))
        .unwrap_err();
    assert!(e.to_string().contains("weight"), "{e}");
}

#[test]
fn batch_norm_fold_matches_conv_then_bn() {
    for (i, p) in [
        Conv2dParams::new(5, 7, 3).padding(1),
        Conv2dParams::new(16, 17, 1),
        Conv2dParams::new(3, 4, 7).stride(2).padding(3),
    ]
    .into_iter()
    .enumerate()
    {
        let mut r = rng(40 + i as u64);
        let x = random_tensor(&mut r, Nhwc::new(1, 9, 11, p.in_channels));
        let w = uniform(&mut r, p.weight_len());
        let b = uniform(&mut r, p.out_channels);
        let bn = random_bn(&mut r, p.out_channels);
        let os = p.output_shape(x.shape()).unwrap();
        let mut want = Tensor::zeros(os);
        conv2d_reference(x.view(), &w, Some(&b), &p, want.view_mut()).unwrap();
        bn.apply_reference(want.view_mut()).unwrap();
        let folded = Conv2d::new(p, &w, Some(&b), Some(&bn)).unwrap();
        let mut got = Tensor::zeros(os);
        folded
            .forward(x.view(), got.view_mut(), Epilogue::NONE, par_threads(2))
            .unwrap();
        let e = max_rel_err(got.data(), want.data());
        assert!(e < 1e-5, "{p:?}: {e}");
        let mut got_ref = Tensor::zeros(os);
        folded
            .forward_reference(x.view(), got_ref.view_mut(), Epilogue::NONE)
            .unwrap();
        assert!(max_rel_err(got_ref.data(), want.data()) < 1e-5);
    }
    let p = Conv2dParams::new(2, 3, 1);
    let mut bn = random_bn(&mut rng(1), 3);
    bn.running_var.pop();
    let e = Conv2d::new(p, &[0.0; 6], None, Some(&bn)).unwrap_err();
    assert!(e.to_string().contains("running_var"), "{e}");
}

#[test]
fn max_pool_matches_reference() {
    let mut r = rng(50);
    let cases = [
        (Pool2dParams::new(3, 2, 1), 17, 16, 5),
        (Pool2dParams::new(3, 2, 1), 1, 1, 3),
        (Pool2dParams::new(3, 2, 1), 2, 3, 64),
        (Pool2dParams::new(3, 2, 0), 9, 8, 7),
        (Pool2dParams::new(2, 2, 0), 8, 9, 4),
        (Pool2dParams::new(3, 1, 1), 6, 5, 129),
    ];
    for (p, h, w, c) in cases {
        // Negative values everywhere: padding must never win the max.
        let x = Tensor::from_vec(
            Nhwc::new(2, h, w, c),
            uniform(&mut r, 2 * h * w * c)
                .iter()
                .map(|v| v - 2.0)
                .collect(),
        )
        .unwrap();
        let os = p.output_shape(x.shape()).unwrap();
        let mut want = Tensor::zeros(os);
        max_pool2d_reference(x.view(), want.view_mut(), p).unwrap();
        for t in [1, 2] {
            let mut got = Tensor::zeros(os);
            max_pool2d(x.view(), got.view_mut(), p, par_threads(t)).unwrap();
            assert_eq!(got.data(), want.data(), "{p:?} {h}×{w}×{c}");
        }
        assert!(want.data().iter().all(|v| *v < -0.9));
    }
    // Shape rules: PyTorch floor mode, 3×3/2/1 of 480 is 240.
    let p = Pool2dParams::new(3, 2, 1);
    assert_eq!(
        p.output_shape(Nhwc::new(1, 360, 640, 64)).unwrap(),
        Nhwc::new(1, 180, 320, 64)
    );
    assert_eq!(
        p.output_shape(Nhwc::new(1, 5, 4, 1)).unwrap(),
        Nhwc::new(1, 3, 2, 1)
    );
    assert!(Pool2dParams::new(3, 2, 2)
        .output_shape(Nhwc::new(1, 4, 4, 1))
        .is_err());
}

#[test]
fn global_pools_match_reference() {
    let mut r = rng(60);
    for (h, w, c) in [(1, 1, 1), (3, 5, 17), (16, 15, 128)] {
        let x = random_tensor(&mut r, Nhwc::new(2, h, w, c));
        let a = global_max_pool(x.view()).unwrap();
        let b = global_max_pool_reference(x.view()).unwrap();
        assert_eq!(a, b);
        let a = global_mean_pool(x.view()).unwrap();
        let b = global_mean_pool_reference(x.view()).unwrap();
        assert!(max_rel_err(a.data(), b.data()) < 1e-5);
        assert_eq!(a.shape(), Nhwc::new(2, 1, 1, c));
    }
}

#[test]
fn linear_matches_reference_and_folds_bn() {
    let mut r = rng(70);
    for (rows, i, o) in [(1, 1, 1), (7, 15, 17), (33, 128, 129), (5, 512, 1024)] {
        let x = uniform(&mut r, rows * i);
        let w = uniform(&mut r, o * i);
        let b = uniform(&mut r, o);
        let bn = random_bn(&mut r, o);
        let xm = faer::MatRef::from_row_major_slice(&x, rows, i);
        // Unfolded truth: y = relu(bn(x·Wᵀ + b)), computed here in f64.
        let (scale, shift) = bn.scale_shift();
        let mut want = vec![0.0f32; rows * o];
        for rr in 0..rows {
            for oo in 0..o {
                let mut acc = b[oo] as f64;
                for ii in 0..i {
                    acc += x[rr * i + ii] as f64 * w[oo * i + ii] as f64;
                }
                want[rr * o + oo] = ((acc as f32) * scale[oo] + shift[oo]).max(0.0);
            }
        }
        let lin = Linear::new(i, o, &w, Some(&b), Some(&bn)).unwrap();
        let mut got = vec![0.0f32; rows * o];
        lin.forward(
            xm,
            faer::MatMut::from_row_major_slice_mut(&mut got, rows, o),
            true,
            par_threads(2),
        )
        .unwrap();
        assert!(max_rel_err(&got, &want) < 1e-4, "{rows}×{i}→{o}");
        let mut got_ref = vec![0.0f32; rows * o];
        lin.forward_reference(
            xm,
            faer::MatMut::from_row_major_slice_mut(&mut got_ref, rows, o),
            true,
        )
        .unwrap();
        assert!(max_rel_err(&got_ref, &want) < 1e-4);
    }
    let lin = Linear::new(3, 2, &[0.0; 6], None, None).unwrap();
    let x = [0.0f32; 8];
    let mut y = [0.0f32; 4];
    let e = lin
        .forward(
            faer::MatRef::from_row_major_slice(&x, 2, 4),
            faer::MatMut::from_row_major_slice_mut(&mut y, 2, 2),
            false,
            par_threads(1),
        )
        .unwrap_err();
    assert!(e.to_string().contains("input columns"), "{e}");
    assert!(Linear::new(3, 2, &[0.0; 5], None, None).is_err());
}

/// Winograd's scratch is per call (taken from the thread, put back after): many convolutions at
/// once on one rayon pool, each itself on two threads, give the one-thread result bit for bit.
#[test]
fn winograd_convolutions_run_at_once_on_one_pool() {
    use rayon::prelude::*;
    let p = Conv2dParams::new(16, 24, 3).padding(1);
    let mut r = rng(50);
    let weight = uniform(&mut r, p.weight_len());
    let conv = Conv2d::new(p, &weight, None, None).unwrap();
    assert_eq!(conv.algo(), ConvAlgo::Winograd);
    let input = random_tensor(&mut r, Nhwc::new(1, 120, 100, 16));
    let os = conv.output_shape(input.shape()).unwrap();
    let mut want = Tensor::zeros(os);
    conv.forward(
        input.view(),
        want.view_mut(),
        Epilogue::NONE,
        par_threads(1),
    )
    .unwrap();
    let got: Vec<Tensor> = (0..200)
        .into_par_iter()
        .map(|_| {
            let mut out = Tensor::zeros(os);
            conv.forward(input.view(), out.view_mut(), Epilogue::NONE, par_threads(2))
                .unwrap();
            out
        })
        .collect();
    assert!(got.iter().all(|g| g.data() == want.data()));
}
