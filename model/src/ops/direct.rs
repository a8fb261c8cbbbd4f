//! A direct convolution for inputs of few channels (the stem: 3 channels, 7×7, stride 2).
//!
//! By im2col its `K = kh·kw·C` is small (147) and every receptive field is copied into a patch
//! first, then into the GEMM kernel's tile: the stem ran at half of ORT's speed. Here a register
//! tile of `P` output pixels × up to four vectors of output channels accumulates straight from a
//! zero-padded copy of the input: per tap and channel, the weight vectors are loaded once and
//! each pixel's input value is broadcast. The sum runs over `(ky, kx, c)` in im2col's order from
//! zero, then the bias, the residual and the ReLU are applied, as the packed GEMM kernel does.

use std::cell::RefCell;

use super::gemm::Isa;
use super::{for_each_block, Conv2dParams, SyncPtr};
use crate::tensor::{Nhwc, TensorView};
use faer::Par;

/// At most this many input channels: above, im2col's `K` is long enough for a GEMM.
const MAX_CHANNELS: usize = 4;

/// Whether the direct kernel runs this convolution on this CPU: few input channels, a kernel
/// larger than 1×1, no dilation, and whole vectors of output channels.
pub(crate) fn fits(p: &Conv2dParams) -> Option<Isa> {
    let isa = Isa::detect()?;
    let lanes = match isa {
        Isa::Avx512 => 16,
        Isa::Avx2 => 8,
    };
    let ok = p.in_channels <= MAX_CHANNELS
        && p.kernel[0] * p.kernel[1] > 1
        && p.dilation == [1, 1]
        && p.out_channels.is_multiple_of(lanes);
    ok.then_some(isa)
}

thread_local! {
    // The zero-padded input, per calling thread (taken for the call, as Winograd's scratch is).
    static PADDED: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// What one call computes: `out = act(conv(input) + bias [+ residual])`, NHWC.
pub(crate) struct Direct<'a> {
    pub params: &'a Conv2dParams,
    /// `(ky·kw + kx)·C + c` rows × `O` columns.
    pub weight_kxo: &'a [f32],
    pub bias: &'a [f32],
    pub residual: Option<&'a [f32]>,
    pub relu: bool,
}

impl Direct<'_> {
    /// Runs on `isa` (from [`fits`]); `output` has the convolution's output shape `os`
    /// (checked by the caller, with the residual's).
    pub(crate) fn forward(
        &self,
        isa: Isa,
        input: TensorView<'_>,
        output: &mut [f32],
        os: Nhwc,
        par: Par,
    ) {
        let (is, p) = (input.shape(), self.params);
        let [ph, pw] = p.padding;
        let (hp, wp, c_n) = (is.h + 2 * ph, is.w + 2 * pw, is.c);
        let mut padded = PADDED.with(RefCell::take);
        padded.clear();
        padded.resize(is.n * hp * wp * c_n, 0.0);
        for n in 0..is.n {
            for y in 0..is.h {
                let src = &input.data()[is.index(n, y, 0, 0)..][..is.w * c_n];
                let at = ((n * hp + y + ph) * wp + pw) * c_n;
                padded[at..at + is.w * c_n].copy_from_slice(src);
            }
        }
        let out = SyncPtr(output.as_mut_ptr());
        let rows = is.n * os.h;
        let per_block = rows.div_ceil(4 * par.degree().max(1)).max(1);
        let padded_ref = &padded;
        for_each_block(rows.div_ceil(per_block), par, |b| {
            let out = &out; // the wrapper, not its raw field
            for row in b * per_block..rows.min((b + 1) * per_block) {
                let (n, oy) = (row / os.h, row % os.h);
                let x = ((n * hp + oy * p.stride[0]) * wp) * c_n;
                // SAFETY: each output row is one task's; the padded input holds every tap of
                // this row's receptive fields (it is padded by the convolution's own padding).
                unsafe { self.row(isa, padded_ref.as_ptr().add(x), wp * c_n, out.0, os, row) };
            }
        });
        PADDED.with(|slot| slot.replace(padded));
    }

    /// One output row, `P` pixels and up to four vectors of channels at a time.
    ///
    /// # Safety
    /// `x` is the padded input at the row's first tap row, column 0; `out` the whole output.
    unsafe fn row(
        &self,
        isa: Isa,
        x: *const f32,
        row_floats: usize,
        out: *mut f32,
        os: Nhwc,
        row: usize,
    ) {
        let p = self.params;
        let (o_n, c_n) = (os.c, p.in_channels);
        let step = p.stride[1] * c_n;
        // Registers: 6 pixels × 4 vectors of sums and 4 of weights of AVX-512's 32; 6 × 2 and
        // 2 of AVX2's 16.
        let (pixels, lanes, max_nv) = match isa {
            Isa::Avx512 => (6, 16, 4),
            Isa::Avx2 => (6, 8, 2),
        };
        let mut ox = 0;
        while ox < os.w {
            let h = pixels.min(os.w - ox);
            let mut o0 = 0;
            while o0 < o_n {
                let nv = max_nv.min((o_n - o0) / lanes);
                let at = (row * os.w + ox) * o_n + o0;
                let t = Tile {
                    x: unsafe { x.add(ox * step) },
                    row_floats,
                    step,
                    kh: p.kernel[0],
                    kw: p.kernel[1],
                    c_n,
                    w: unsafe { self.weight_kxo.as_ptr().add(o0) },
                    o_n,
                    bias: unsafe { self.bias.as_ptr().add(o0) },
                    residual: self.residual.map(|r| unsafe { r.as_ptr().add(at) }),
                    relu: self.relu,
                    out: unsafe { out.add(at) },
                };
                // SAFETY: the tile's pointers cover h pixels × nv vectors (see `Tile`); the
                // CPU runs `isa` (from `fits`).
                unsafe { x86::tile(isa, &t, h, nv) };
                o0 += nv * lanes;
            }
            ox += h;
        }
    }
}

/// One register tile: pixels `p < h` at `x + p·step` (padded input, their first tap), channels
/// from the weight, bias, residual and output pointers, one vector after another.
struct Tile {
    x: *const f32,
    row_floats: usize,
    step: usize,
    kh: usize,
    kw: usize,
    c_n: usize,
    w: *const f32,
    o_n: usize,
    bias: *const f32,
    residual: Option<*const f32>,
    relu: bool,
    out: *mut f32,
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Isa, Tile};
    use std::arch::x86_64::*;

    /// # Safety
    /// As the tile's contract; the CPU runs `isa`.
    pub(super) unsafe fn tile(isa: Isa, t: &Tile, h: usize, nv: usize) {
        // SAFETY: forwarded.
        unsafe {
            match isa {
                Isa::Avx512 => wide::tile(t, h, nv),
                Isa::Avx2 => medium::tile(t, h, nv),
            }
        }
    }

    macro_rules! direct_kernel {
        ($feature:literal, $v:ty, $lanes:literal, $max_nv:literal,
         $zero:ident, $set1:ident, $load:ident, $store:ident, $fmadd:ident, $add:ident, $max:ident) => {
            /// # Safety
            /// As [`super::tile`].
            #[target_feature(enable = $feature)]
            pub(super) unsafe fn tile(t: &Tile, h: usize, nv: usize) {
                macro_rules! by_pixels {
                    ($nv:literal) => {
                        match h {
                            1 => body::<1, $nv>(t),
                            2 => body::<2, $nv>(t),
                            3 => body::<3, $nv>(t),
                            4 => body::<4, $nv>(t),
                            5 => body::<5, $nv>(t),
                            6 => body::<6, $nv>(t),
                            _ => unreachable!("1..=6 pixels"),
                        }
                    };
                }
                // SAFETY: forwarded.
                unsafe {
                    match nv {
                        1 => by_pixels!(1),
                        2 => by_pixels!(2),
                        3 if $max_nv >= 3 => by_pixels!(3),
                        4 if $max_nv >= 4 => by_pixels!(4),
                        _ => unreachable!("1..=MAX_NV vectors"),
                    }
                }
            }

            #[target_feature(enable = $feature)]
            #[inline]
            unsafe fn body<const H: usize, const NV: usize>(t: &Tile) {
                // SAFETY (whole body): the tile's contract on every pointer.
                unsafe {
                    let mut acc = [[$zero(); NV]; H];
                    let mut k = 0;
                    for ky in 0..t.kh {
                        for kx in 0..t.kw {
                            let tap = t.x.add(ky * t.row_floats + kx * t.c_n);
                            for c in 0..t.c_n {
                                let mut w = [$zero(); NV];
                                for v in 0..NV {
                                    w[v] = $load(t.w.add(k * t.o_n + v * $lanes));
                                }
                                for p in 0..H {
                                    let a = $set1(*tap.add(p * t.step + c));
                                    for v in 0..NV {
                                        acc[p][v] = $fmadd(a, w[v], acc[p][v]);
                                    }
                                }
                                k += 1;
                            }
                        }
                    }
                    let zero = $zero();
                    for v in 0..NV {
                        let bias = $load(t.bias.add(v * $lanes));
                        for p in 0..H {
                            let mut x = $add(acc[p][v], bias);
                            if let Some(r) = t.residual {
                                x = $add(x, $load(r.add(p * t.o_n + v * $lanes)));
                            }
                            if t.relu {
                                x = $max(x, zero);
                            }
                            $store(t.out.add(p * t.o_n + v * $lanes), x);
                        }
                    }
                }
            }
        };
    }

    mod wide {
        use super::*;
        direct_kernel!(
            "avx512f",
            __m512,
            16,
            4,
            _mm512_setzero_ps,
            _mm512_set1_ps,
            _mm512_loadu_ps,
            _mm512_storeu_ps,
            _mm512_fmadd_ps,
            _mm512_add_ps,
            _mm512_max_ps
        );
    }
    mod medium {
        use super::*;
        direct_kernel!(
            "avx2,fma",
            __m256,
            8,
            2,
            _mm256_setzero_ps,
            _mm256_set1_ps,
            _mm256_loadu_ps,
            _mm256_storeu_ps,
            _mm256_fmadd_ps,
            _mm256_add_ps,
            _mm256_max_ps
        );
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod x86 {
    use super::{Isa, Tile};
    pub(super) unsafe fn tile(_: Isa, _: &Tile, _: usize, _: usize) {
        unreachable!("`fits` finds no ISA off x86-64");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::par_threads;
    use crate::ops::test_support::Case;

    /// Each kernel this CPU runs (AVX2 too on an AVX-512 CPU) against the reference, with the
    /// residual and the ReLU, on the stem's shape and on channel counts that leave remainders.
    #[test]
    fn both_kernels_match_the_reference() {
        let cases = [
            (Conv2dParams::new(3, 64, 7).stride(2).padding(3), 2, 23, 31),
            (Conv2dParams::new(2, 48, 3).padding(1), 1, 7, 15),
            (Conv2dParams::new(4, 16, 5).stride(3).padding(2), 1, 13, 8),
        ];
        for (i, (p, n, h, w)) in cases.into_iter().enumerate() {
            let case = Case::new(&p, n, h, w, 1.0, 0x9e37_79b9 + i as u64);
            let direct = Direct {
                params: &p,
                weight_kxo: &case.weight_kxo,
                bias: &case.bias,
                residual: Some(&case.residual),
                relu: true,
            };
            for isa in [Isa::Avx512, Isa::Avx2] {
                if !isa.available() {
                    continue;
                }
                for threads in [1, 2] {
                    let os = case.output_shape;
                    let mut got = vec![f32::NAN; os.len()];
                    direct.forward(isa, case.input.view(), &mut got, os, par_threads(threads));
                    let err = case.max_abs_err(&got);
                    assert!(err < 1e-4, "{isa:?} {p:?}, {threads} thread(s): err {err}");
                }
            }
        }
    }
}
