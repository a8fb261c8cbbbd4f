//! 2-D convolution on NHWC tensors, with batch-norm folded in at load time and bias, residual add
//! and ReLU fused into the epilogue.
//!
//! `out[n, y, x, o] = act(b[o] + Σ_{ky,kx,c} in[n, y·sy + ky·dy − py, x·sx + kx·dx − px, c] ·
//! w[o, c, ky, kx] + res[n, y, x, o])`, taps outside the input reading zero. Output size per axis:
//! `(H + 2p − d·(k − 1) − 1) / s + 1` (floor), as in PyTorch.
//!
//! Fast path ([`ConvAlgo`], chosen once at construction): the output pixels are cut into row blocks;
//! each block is one GEMM `patch (R × K) · W (K × O)` with `K = kh·kw·C` (a 1×1 convolution reads
//! its input pixels in place, anything else gathers an im2col patch into a per-thread scratch
//! buffer), with the epilogue. Where [`packed_gemm_pays`] the GEMM runs on this CPU's kernel on
//! weights packed at construction ([`super::gemm`]), which applies the epilogue in registers;
//! otherwise on faer, the epilogue in a second pass over the block. Blocks run in parallel.
//! Stride-1 3×3 convolutions go by Winograd ([`super::winograd`]). Folding BN:
//! `w' = w·γ/√(σ²+ε)`, `b' = (b − μ)·γ/√(σ²+ε) + β`.

use super::batch_norm::fold_bias;
pub use super::batch_norm::BatchNorm;
use super::direct;
use super::gemm::{self, Isa, PackedB};
use super::winograd::{self, WinogradWeights};
use super::{for_each_block, SyncPtr};
use crate::tensor::{Nhwc, ShapeError, TensorView, TensorViewMut};
use faer::prelude::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};
use std::cell::RefCell;

/// Geometry of a convolution: `[vertical, horizontal]` pairs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dParams {
    pub in_channels: usize,
    pub out_channels: usize,
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
    pub padding: [usize; 2],
    pub dilation: [usize; 2],
}

impl Conv2dParams {
    /// A square `k × k` convolution with stride 1, no padding, no dilation.
    pub fn new(in_channels: usize, out_channels: usize, k: usize) -> Self {
        Self {
            in_channels,
            out_channels,
            kernel: [k, k],
            stride: [1, 1],
            padding: [0, 0],
            dilation: [1, 1],
        }
    }
    pub fn stride(mut self, s: usize) -> Self {
        self.stride = [s, s];
        self
    }
    pub fn padding(mut self, p: usize) -> Self {
        self.padding = [p, p];
        self
    }
    pub fn dilation(mut self, d: usize) -> Self {
        self.dilation = [d, d];
        self
    }
    /// Weight elements `O·C·kh·kw`.
    pub fn weight_len(&self) -> usize {
        self.out_channels * self.in_channels * self.kernel[0] * self.kernel[1]
    }
    /// Multiply-accumulates for one output of shape `out`.
    pub fn macs(&self, out: Nhwc) -> u64 {
        out.len() as u64 * (self.in_channels * self.kernel[0] * self.kernel[1]) as u64
    }
    fn validate(&self) -> Result<(), ShapeError> {
        let bad = |why: &str| {
            Err(ShapeError::Invalid {
                op: "conv2d",
                why: format!("{why} ({self:?})"),
            })
        };
        if self.in_channels == 0 || self.out_channels == 0 {
            return bad("channel counts must be positive");
        }
        if self.kernel.contains(&0) || self.stride.contains(&0) || self.dilation.contains(&0) {
            return bad("kernel, stride and dilation must be positive");
        }
        Ok(())
    }
    /// Output shape for an input shape, or why there is none.
    pub fn output_shape(&self, input: Nhwc) -> Result<Nhwc, ShapeError> {
        self.validate()?;
        ShapeError::expect_eq("conv2d", "input channels", self.in_channels, input.c)?;
        let axis = |size: usize, a: usize| -> Result<usize, ShapeError> {
            let span = self.dilation[a] * (self.kernel[a] - 1) + 1;
            let padded = size + 2 * self.padding[a];
            if padded < span {
                return Err(ShapeError::Invalid {
                    op: "conv2d",
                    why: format!(
                        "input {input} is smaller than the kernel's span {span} after padding"
                    ),
                });
            }
            Ok((padded - span) / self.stride[a] + 1)
        };
        Ok(Nhwc::new(
            input.n,
            axis(input.h, 0)?,
            axis(input.w, 1)?,
            self.out_channels,
        ))
    }
}

/// What happens to a convolution's accumulator before it is stored (after the bias).
#[derive(Clone, Copy, Debug, Default)]
pub struct Epilogue<'a> {
    /// Added after the bias (a ResNet block's shortcut); same shape as the output.
    pub residual: Option<TensorView<'a>>,
    /// ReLU last, after the residual add.
    pub relu: bool,
}

impl<'a> Epilogue<'a> {
    pub const NONE: Epilogue<'static> = Epilogue {
        residual: None,
        relu: false,
    };
    pub const RELU: Epilogue<'static> = Epilogue {
        residual: None,
        relu: true,
    };
    /// `relu(conv + residual)`, the end of a ResNet block.
    pub fn residual_relu(residual: TensorView<'a>) -> Self {
        Self {
            residual: Some(residual),
            relu: true,
        }
    }
}

/// How the fast path computes a convolution; fixed at construction from the geometry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvAlgo {
    /// 1×1, stride 1, no padding: the input rows are the GEMM's left operand, read in place.
    Gemm1x1,
    /// 1×1 with a stride, no padding: the GEMM reads the strided input pixels in place, where a
    /// packed kernel runs ([`super::gemm`]); otherwise as `Im2col`.
    Strided1x1,
    /// Anything else: im2col patch per row block, then one GEMM.
    Im2col,
    /// 3×3, stride 1 (any padding, the same dilation both ways), 16+ channels in and out:
    /// Winograd F(4×4, 3×3), see [`super::winograd`].
    Winograd,
}

impl ConvAlgo {
    /// The algorithm for these parameters, by rule: Winograd needs a 3×3 stride-1 kernel and
    /// pays for its transforms from 16 channels in and out.
    pub fn choose(p: &Conv2dParams) -> Self {
        if Self::gemm1x1_fits(p) {
            return ConvAlgo::Gemm1x1;
        }
        if Self::strided1x1_fits(p) {
            return ConvAlgo::Strided1x1;
        }
        if Self::winograd_fits(p) && p.in_channels >= 16 && p.out_channels >= 16 {
            ConvAlgo::Winograd
        } else {
            ConvAlgo::Im2col
        }
    }

    fn gemm1x1_fits(p: &Conv2dParams) -> bool {
        p.kernel == [1, 1] && p.stride == [1, 1] && p.padding == [0, 0]
    }

    fn strided1x1_fits(p: &Conv2dParams) -> bool {
        p.kernel == [1, 1] && p.padding == [0, 0]
    }

    fn winograd_fits(p: &Conv2dParams) -> bool {
        p.kernel == [3, 3] && p.stride == [1, 1] && p.dilation[0] == p.dilation[1]
    }
}

/// A convolution with BN (if any) folded into its weights and bias.
#[derive(Clone, Debug)]
pub struct Conv2d {
    params: Conv2dParams,
    /// Folded weights in GEMM layout: row `(ky·kw + kx)·C + c`, column `o` (`K × O`, row-major).
    weight_kxo: Vec<f32>,
    bias: Vec<f32>,
    algo: ConvAlgo,
    /// The transformed weights, when the algorithm is Winograd.
    winograd: Option<WinogradWeights>,
    /// `weight_kxo` packed for this CPU's GEMM kernel, when one applies (not for Winograd).
    packed: Option<PackedB>,
    /// The instruction set of the direct kernel for few input channels, when it applies.
    direct: Option<Isa>,
}

thread_local! {
    // im2col scratch per worker thread, reused across calls so the hot path does not allocate.
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

impl Conv2d {
    /// Builds from PyTorch-layout weights `[O, C, kh, kw]`, an optional bias `[O]` and an optional
    /// batch norm over the `O` outputs, folded in here.
    pub fn new(
        params: Conv2dParams,
        weight_oihw: &[f32],
        bias: Option<&[f32]>,
        bn: Option<&BatchNorm>,
    ) -> Result<Self, ShapeError> {
        params.validate()?;
        if weight_oihw.len() != params.weight_len() {
            return Err(ShapeError::mismatch(
                "conv2d",
                "weight length",
                format!(
                    "{} (= {}×{}×{}×{})",
                    params.weight_len(),
                    params.out_channels,
                    params.in_channels,
                    params.kernel[0],
                    params.kernel[1]
                ),
                weight_oihw.len(),
            ));
        }
        let o_n = params.out_channels;
        let (b, scale) = fold_bias("conv2d", bias, o_n, bn, |bn| bn.check(o_n, "conv2d"))?;
        let (c_n, kh, kw) = (params.in_channels, params.kernel[0], params.kernel[1]);
        let k_n = kh * kw * c_n;
        let mut weight_kxo = vec![0.0f32; k_n * o_n];
        for o in 0..o_n {
            for c in 0..c_n {
                for ky in 0..kh {
                    for kx in 0..kw {
                        let src = ((o * c_n + c) * kh + ky) * kw + kx;
                        let row = (ky * kw + kx) * c_n + c;
                        weight_kxo[row * o_n + o] = weight_oihw[src] * scale[o];
                    }
                }
            }
        }
        let conv = Self {
            params,
            weight_kxo,
            bias: b,
            algo: ConvAlgo::Im2col,
            winograd: None,
            packed: None,
            direct: None,
        };
        conv.with_algo(ConvAlgo::choose(&params))
    }

    /// The same convolution computed by `algo` (tests and benchmarks compare them); refused
    /// where the algorithm does not apply.
    pub fn with_algo(mut self, algo: ConvAlgo) -> Result<Self, ShapeError> {
        let p = &self.params;
        let fits = match algo {
            ConvAlgo::Gemm1x1 => ConvAlgo::gemm1x1_fits(p),
            ConvAlgo::Strided1x1 => ConvAlgo::strided1x1_fits(p),
            ConvAlgo::Im2col => true,
            ConvAlgo::Winograd => ConvAlgo::winograd_fits(p),
        };
        if !fits {
            return Err(ShapeError::mismatch(
                "conv2d",
                "algorithm",
                format!("one that fits kernel {:?} stride {:?}", p.kernel, p.stride),
                format!("{algo:?}"),
            ));
        }
        self.winograd = (algo == ConvAlgo::Winograd)
            .then(|| WinogradWeights::from_kxo(&self.weight_kxo, p.in_channels, p.out_channels));
        let k_n = self.weight_kxo.len() / p.out_channels;
        self.packed = (algo != ConvAlgo::Winograd && packed_gemm_pays(k_n, p.out_channels))
            .then(|| PackedB::new(&self.weight_kxo, k_n, p.out_channels))
            .flatten();
        self.direct = (algo == ConvAlgo::Im2col)
            .then(|| direct::fits(p))
            .flatten();
        self.algo = algo;
        Ok(self)
    }

    /// The same convolution with its GEMMs on faer rather than this CPU's packed kernel
    /// ([`super::gemm`]): tests and benchmarks compare the two.
    pub fn with_faer_gemm(mut self) -> Self {
        self.packed = None;
        self.direct = None;
        let (c_n, o_n) = (self.params.in_channels, self.params.out_channels);
        if self.winograd.is_some() {
            let w = WinogradWeights::from_kxo_on_faer(&self.weight_kxo, c_n, o_n);
            self.winograd = Some(w);
        }
        self
    }

    /// Whether the GEMMs run on this CPU's packed kernel.
    pub fn packed_gemm(&self) -> bool {
        self.packed.is_some()
            || self
                .winograd
                .as_ref()
                .is_some_and(WinogradWeights::is_packed)
    }

    /// Whether it runs on the direct kernel for few input channels ([`super::direct`]).
    pub fn direct_kernel(&self) -> bool {
        self.direct.is_some()
    }

    pub fn params(&self) -> &Conv2dParams {
        &self.params
    }
    pub fn algo(&self) -> ConvAlgo {
        self.algo
    }
    /// The folded bias.
    pub fn bias(&self) -> &[f32] {
        &self.bias
    }
    /// The folded weights in GEMM layout: row `(ky·kw + kx)·C + c`, column `o`.
    #[cfg(test)]
    pub(crate) fn weight_kxo(&self) -> &[f32] {
        &self.weight_kxo
    }
    /// The folded weights back in PyTorch layout `[O, C, kh, kw]`.
    pub fn weight_oihw(&self) -> Vec<f32> {
        let p = &self.params;
        let (o_n, c_n, kh, kw) = (p.out_channels, p.in_channels, p.kernel[0], p.kernel[1]);
        let mut w = vec![0.0; p.weight_len()];
        for o in 0..o_n {
            for c in 0..c_n {
                for ky in 0..kh {
                    for kx in 0..kw {
                        w[((o * c_n + c) * kh + ky) * kw + kx] =
                            self.weight_kxo[((ky * kw + kx) * c_n + c) * o_n + o];
                    }
                }
            }
        }
        w
    }
    pub fn output_shape(&self, input: Nhwc) -> Result<Nhwc, ShapeError> {
        self.params.output_shape(input)
    }

    fn check_io(
        &self,
        input: Nhwc,
        output: Nhwc,
        epilogue: &Epilogue<'_>,
    ) -> Result<(), ShapeError> {
        let want = self.output_shape(input)?;
        ShapeError::expect_eq("conv2d", "output shape", want, output)?;
        if let Some(r) = epilogue.residual {
            ShapeError::expect_eq("conv2d", "residual shape", want, r.shape())?;
        }
        Ok(())
    }

    /// The fast path: blocked GEMMs on faer with the epilogue fused per block.
    pub fn forward(
        &self,
        input: TensorView<'_>,
        mut output: TensorViewMut<'_>,
        epilogue: Epilogue<'_>,
        par: Par,
    ) -> Result<(), ShapeError> {
        let (is, os) = (input.shape(), output.shape());
        self.check_io(is, os, &epilogue)?;
        if let Some(w) = &self.winograd {
            winograd::forward(
                w,
                &self.bias,
                self.params.dilation[0],
                self.params.padding,
                input,
                output.data_mut(),
                os,
                epilogue.residual.map(|r| r.data()),
                epilogue.relu,
                par,
            );
            return Ok(());
        }
        if let Some(isa) = self.direct {
            let d = direct::Direct {
                params: &self.params,
                weight_kxo: &self.weight_kxo,
                bias: &self.bias,
                residual: epilogue.residual.map(|r| r.data()),
                relu: epilogue.relu,
            };
            d.forward(isa, input, output.data_mut(), os, par);
            return Ok(());
        }
        let rows = os.rows();
        let (k_n, o_n) = (self.weight_kxo.len() / os.c, os.c);
        let block = block_rows(rows, k_n, par.degree());
        let blocks = rows.div_ceil(block);
        let out = SyncPtr(output.data_mut().as_mut_ptr());
        if let Some(packed) = &self.packed {
            self.forward_packed(packed, input, os, out, epilogue, block, par);
            return Ok(());
        }
        let rhs = MatRef::from_row_major_slice(&self.weight_kxo, k_n, o_n);
        for_each_block(blocks, par, |b| {
            let r0 = b * block;
            let len = block.min(rows - r0);
            // SAFETY: block `b` owns output rows r0..r0+len, disjoint from every other block and in
            // bounds since r0 + len <= rows and the output holds rows·O elements (checked above).
            let dst = unsafe { out.slice(r0 * o_n, len * o_n) };
            let mut dst_mat = MatMut::from_row_major_slice_mut(dst, len, o_n);
            match self.algo {
                ConvAlgo::Gemm1x1 => {
                    let lhs = MatRef::from_row_major_slice(
                        &input.data()[r0 * is.c..(r0 + len) * is.c],
                        len,
                        is.c,
                    );
                    faer::linalg::matmul::matmul(
                        dst_mat.rb_mut(),
                        Accum::Replace,
                        lhs,
                        rhs,
                        1.0,
                        Par::Seq,
                    );
                }
                ConvAlgo::Winograd => unreachable!("computed above"),
                ConvAlgo::Strided1x1 | ConvAlgo::Im2col => SCRATCH.with(|s| {
                    let mut s = s.borrow_mut();
                    if s.len() < len * k_n {
                        s.resize(len * k_n, 0.0);
                    }
                    let patch = &mut s[..len * k_n];
                    self.im2col(input, os, r0, len, patch);
                    let lhs = MatRef::from_row_major_slice(patch, len, k_n);
                    faer::linalg::matmul::matmul(
                        dst_mat.rb_mut(),
                        Accum::Replace,
                        lhs,
                        rhs,
                        1.0,
                        Par::Seq,
                    );
                }),
            }
            let res = epilogue
                .residual
                .map(|r| &r.data()[r0 * o_n..(r0 + len) * o_n]);
            // SAFETY: same disjoint range as above; `dst_mat` is no longer used.
            let dst = unsafe { out.slice(r0 * o_n, len * o_n) };
            apply_epilogue(dst, &self.bias, res, epilogue.relu);
        });
        Ok(())
    }

    /// The fast path on this CPU's packed GEMM kernel: the epilogue is applied as each register
    /// tile is stored, and 1×1 convolutions read their input pixels in place.
    #[allow(clippy::too_many_arguments)]
    fn forward_packed(
        &self,
        packed: &PackedB,
        input: TensorView<'_>,
        os: Nhwc,
        out: SyncPtr,
        epilogue: Epilogue<'_>,
        block: usize,
        par: Par,
    ) {
        let (rows, o_n, is) = (os.rows(), os.c, input.shape());
        let k_n = packed.k();
        let data = input.data();
        let [sy, sx] = self.params.stride;
        for_each_block(rows.div_ceil(block), par, |b| {
            let r0 = b * block;
            let len = block.min(rows - r0);
            // SAFETY: block `b` owns output rows r0..r0+len (disjoint from every other block, in
            // bounds: the output holds rows·O floats, checked by the caller), the residual has
            // the output's shape (checked), and each row pointer below has K floats after it.
            unsafe {
                let c = out.offset(r0 * o_n).0;
                let epi = gemm::Epilogue {
                    bias: Some(&self.bias),
                    residual: epilogue.residual.map(|r| r.data().as_ptr().add(r0 * o_n)),
                    relu: epilogue.relu,
                };
                match self.algo {
                    ConvAlgo::Gemm1x1 => {
                        packed.run(len, |i| data.as_ptr().add((r0 + i) * is.c), c, epi);
                    }
                    ConvAlgo::Strided1x1 => {
                        let pixel = |i: usize| {
                            let r = r0 + i;
                            let (ox, oy, n) = (r % os.w, (r / os.w) % os.h, r / (os.w * os.h));
                            data.as_ptr().add(is.index(n, oy * sy, ox * sx, 0))
                        };
                        packed.run(len, pixel, c, epi);
                    }
                    ConvAlgo::Im2col => SCRATCH.with(|s| {
                        let mut s = s.borrow_mut();
                        if s.len() < len * k_n {
                            s.resize(len * k_n, 0.0);
                        }
                        let patch = &mut s[..len * k_n];
                        self.im2col(input, os, r0, len, patch);
                        packed.run(len, |i| patch.as_ptr().add(i * k_n), c, epi);
                    }),
                    ConvAlgo::Winograd => unreachable!("Winograd has no packed B"),
                }
            }
        });
    }

    /// Gathers the receptive fields of output rows `r0..r0+len` into `patch` (`len × K`).
    fn im2col(&self, input: TensorView<'_>, os: Nhwc, r0: usize, len: usize, patch: &mut [f32]) {
        let is = input.shape();
        let p = &self.params;
        let (c_n, kh, kw) = (is.c, p.kernel[0], p.kernel[1]);
        let k_n = kh * kw * c_n;
        let data = input.data();
        for i in 0..len {
            let r = r0 + i;
            let ox = r % os.w;
            let oy = (r / os.w) % os.h;
            let n = r / (os.w * os.h);
            let row = &mut patch[i * k_n..(i + 1) * k_n];
            for ky in 0..kh {
                let iy = (oy * p.stride[0] + ky * p.dilation[0]) as isize - p.padding[0] as isize;
                let ix0 = (ox * p.stride[1]) as isize - p.padding[1] as isize;
                let inside = iy >= 0 && (iy as usize) < is.h && ix0 >= 0;
                if inside && p.dilation[1] == 1 && ix0 as usize + kw <= is.w {
                    // The kernel row's pixels are adjacent in the input: one copy (the stem's
                    // 3 channels would otherwise be 7 copies of 3 floats).
                    let at = is.index(n, iy as usize, ix0 as usize, 0);
                    row[ky * kw * c_n..(ky + 1) * kw * c_n]
                        .copy_from_slice(&data[at..at + kw * c_n]);
                    continue;
                }
                for kx in 0..kw {
                    let ix =
                        (ox * p.stride[1] + kx * p.dilation[1]) as isize - p.padding[1] as isize;
                    let dst = &mut row[(ky * kw + kx) * c_n..(ky * kw + kx + 1) * c_n];
                    if iy < 0 || ix < 0 || iy >= is.h as isize || ix >= is.w as isize {
                        dst.fill(0.0);
                    } else {
                        let at = is.index(n, iy as usize, ix as usize, 0);
                        dst.copy_from_slice(&data[at..at + c_n]);
                    }
                }
            }
        }
    }

    /// Reference on the folded weights: direct loops, f64 accumulation.
    pub fn forward_reference(
        &self,
        input: TensorView<'_>,
        mut output: TensorViewMut<'_>,
        epilogue: Epilogue<'_>,
    ) -> Result<(), ShapeError> {
        self.check_io(input.shape(), output.shape(), &epilogue)?;
        conv2d_reference(
            input,
            &self.weight_oihw(),
            Some(&self.bias),
            &self.params,
            output.rb_mut(),
        )?;
        let res = epilogue.residual.map(|r| r.data());
        for (i, v) in output.data_mut().iter_mut().enumerate() {
            let mut x = *v;
            if let Some(r) = res {
                x += r[i];
            }
            if epilogue.relu {
                x = x.max(0.0);
            }
            *v = x;
        }
        Ok(())
    }
}

/// `dst[r, o] = act(dst[r, o] + bias[o] + res[r, o])` over a row-major block.
fn apply_epilogue(dst: &mut [f32], bias: &[f32], res: Option<&[f32]>, relu: bool) {
    let o_n = bias.len();
    match (res, relu) {
        (Some(res), true) => {
            for (d, r) in dst.chunks_exact_mut(o_n).zip(res.chunks_exact(o_n)) {
                for o in 0..o_n {
                    d[o] = (d[o] + bias[o] + r[o]).max(0.0);
                }
            }
        }
        (Some(res), false) => {
            for (d, r) in dst.chunks_exact_mut(o_n).zip(res.chunks_exact(o_n)) {
                for o in 0..o_n {
                    d[o] += bias[o] + r[o];
                }
            }
        }
        (None, true) => {
            for d in dst.chunks_exact_mut(o_n) {
                for o in 0..o_n {
                    d[o] = (d[o] + bias[o]).max(0.0);
                }
            }
        }
        (None, false) => {
            for d in dst.chunks_exact_mut(o_n) {
                for o in 0..o_n {
                    d[o] += bias[o];
                }
            }
        }
    }
}

/// Whether a `K × N` GEMM (not Winograd's) runs on the packed kernel rather than faer's: the
/// kernel's gain is the epilogue's pass over the output that it saves, worth most when `K` is
/// small beside `N`. By the ResNet-50 layers at 640×480 (`examples/trunk_layers.rs`): faster
/// from `N = 128` where `N ≥ K/2` (1×1 expansions, downsamples), slower on the stem (`N = 64`)
/// and on 512 → 128.
fn packed_gemm_pays(k: usize, n: usize) -> bool {
    n >= 128 && 2 * n >= k
}

/// Rows per GEMM block: enough to amortise packing the weights, small enough for the patch to stay
/// near cache, and enough blocks to keep every thread busy.
fn block_rows(rows: usize, k: usize, threads: usize) -> usize {
    const MAX_PATCH: usize = 1 << 19; // floats (2 MiB)
    let by_cache = (MAX_PATCH / k.max(1)).clamp(128, 2048);
    let by_balance = rows.div_ceil(4 * threads.max(1)).max(64);
    by_cache.min(by_balance).min(rows.max(1))
}

/// Reference convolution, PyTorch weights `[O, C, kh, kw]`, optional bias: direct loops over NHWC
/// with f64 accumulation. The ground truth the fast path is tested against.
pub fn conv2d_reference(
    input: TensorView<'_>,
    weight_oihw: &[f32],
    bias: Option<&[f32]>,
    params: &Conv2dParams,
    mut output: TensorViewMut<'_>,
) -> Result<(), ShapeError> {
    let is = input.shape();
    let os = params.output_shape(is)?;
    ShapeError::expect_eq("conv2d_reference", "output shape", os, output.shape())?;
    ShapeError::expect_eq(
        "conv2d_reference",
        "weight length",
        params.weight_len(),
        weight_oihw.len(),
    )?;
    let (kh, kw, c_n) = (params.kernel[0], params.kernel[1], is.c);
    let out = output.data_mut();
    for n in 0..os.n {
        for oy in 0..os.h {
            for ox in 0..os.w {
                for o in 0..os.c {
                    let mut acc = bias.map_or(0.0, |b| b[o] as f64);
                    for ky in 0..kh {
                        let iy = (oy * params.stride[0] + ky * params.dilation[0]) as isize
                            - params.padding[0] as isize;
                        if iy < 0 || iy >= is.h as isize {
                            continue;
                        }
                        for kx in 0..kw {
                            let ix = (ox * params.stride[1] + kx * params.dilation[1]) as isize
                                - params.padding[1] as isize;
                            if ix < 0 || ix >= is.w as isize {
                                continue;
                            }
                            for c in 0..c_n {
                                let w = weight_oihw[((o * c_n + c) * kh + ky) * kw + kx];
                                acc += input.at(n, iy as usize, ix as usize, c) as f64 * w as f64;
                            }
                        }
                    }
                    out[os.index(n, oy, ox, o)] = acc as f32;
                }
            }
        }
    }
    Ok(())
}
