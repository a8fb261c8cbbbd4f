//! Winograd F(4×4, 3×3) for stride-1 3×3 convolutions (Lavin & Gray 2016): each 4×4 output tile
//! comes from a 6×6 input tile in 36 products per channel pair instead of 144, i.e. 36
//! independent `tiles × C` by `C × O` GEMMs per block of tiles. A dilated convolution (dilation
//! `d`) is the same on its dilated grid: a tile's 6×6 inputs and 4×4 outputs are `d` pixels
//! apart. The input transform reads NHWC rows in place (zeros outside the image); the output
//! transform adds the bias, the residual and the ReLU as it writes.
//!
//! With this CPU's packed GEMM kernel ([`super::gemm`], the `U[ξ]` packed once), blocks are small
//! enough for their `V` and `M` to stay in cache, and each runs whole on one thread
//! (`forward_cached`), since every block reads all of `U`. Where `U` outgrows the cache (the
//! paper's RPN: 1024 → 512 channels, 75 MB), that would stream it from memory once per block;
//! there, as on faer (which packs the weights on every call), blocks are large and each phase is
//! split across the threads. All compute the same values in the same order.

use std::cell::RefCell;

use faer::mat::{MatMut, MatRef};
use faer::{Accum, Par};

use super::gemm::{Epilogue, PackedB};
use super::{for_each_block, SyncPtr};
use crate::tensor::{Nhwc, TensorView};

/// Output tile side (m) and input tile side (m + 2).
const M: usize = 4;
const T6: usize = 6;
/// Channels per vector step of the transforms, per vector unit: one AVX-512 or two AVX2
/// vectors (16 on AVX-512 ran the transforms 1.2-1.7× faster than 8).
const L_WIDE: usize = 16;
const L_MEDIUM: usize = 8;

/// `G`: the weight transform.
const G: [[f64; 3]; 6] = [
    [0.25, 0.0, 0.0],
    [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
    [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
    [0.0, 0.0, 1.0],
];
/// The transformed weights of one 3×3 convolution: `U[ξ]` (`C × O`, row-major) for each of the
/// 36 positions ξ of the 6×6 tile, kept in one layout only (they are 4× the 3×3 weights).
#[derive(Clone, Debug)]
pub struct WinogradWeights {
    u: TransformedWeights,
    c_n: usize,
    o_n: usize,
    /// Packed weights too large for cache-sized blocks ([`streams_weights`]).
    streamed: bool,
}

#[derive(Clone, Debug)]
enum TransformedWeights {
    /// For faer's GEMM: the 36 `U[ξ]` one after the other.
    Faer(Vec<f32>),
    /// Each `U[ξ]` packed for this CPU's GEMM kernel.
    Packed(Vec<PackedB>),
}

impl WinogradWeights {
    /// From weights in GEMM layout: row `(ky·3 + kx)·C + c`, column `o` (`9C × O`); packed for
    /// this CPU's GEMM kernel where one applies.
    pub fn from_kxo(weight_kxo: &[f32], c_n: usize, o_n: usize) -> Self {
        let u = transform(weight_kxo, c_n, o_n);
        let packed: Option<Vec<PackedB>> = (0..36)
            .map(|xi| PackedB::new(&u[xi * c_n * o_n..][..c_n * o_n], c_n, o_n))
            .collect();
        let u = packed.map_or(TransformedWeights::Faer(u), TransformedWeights::Packed);
        let streamed = streams_weights(c_n, o_n);
        Self {
            u,
            c_n,
            o_n,
            streamed,
        }
    }

    /// The same, with the 36 GEMMs on faer (tests and benchmarks compare the two).
    pub(crate) fn from_kxo_on_faer(weight_kxo: &[f32], c_n: usize, o_n: usize) -> Self {
        let u = TransformedWeights::Faer(transform(weight_kxo, c_n, o_n));
        let streamed = streams_weights(c_n, o_n);
        Self {
            u,
            c_n,
            o_n,
            streamed,
        }
    }

    pub(crate) fn is_packed(&self) -> bool {
        matches!(self.u, TransformedWeights::Packed(_))
    }
}

/// `U[ξ] = G g Gᵀ` for every channel pair, in f64.
fn transform(weight_kxo: &[f32], c_n: usize, o_n: usize) -> Vec<f32> {
    assert_eq!(weight_kxo.len(), 9 * c_n * o_n, "3×3 weights");
    let mut u = vec![0.0f32; 36 * c_n * o_n];
    for c in 0..c_n {
        for o in 0..o_n {
            let g = |ky: usize, kx: usize| weight_kxo[((ky * 3 + kx) * c_n + c) * o_n + o] as f64;
            let mut gg = [[0.0f64; 3]; 6];
            for (i, row) in gg.iter_mut().enumerate() {
                for (kx, v) in row.iter_mut().enumerate() {
                    *v = (0..3).map(|ky| G[i][ky] * g(ky, kx)).sum();
                }
            }
            for i in 0..6 {
                for j in 0..6 {
                    let v: f64 = (0..3).map(|kx| gg[i][kx] * G[j][kx]).sum();
                    u[((i * 6 + j) * c_n + c) * o_n + o] = v as f32;
                }
            }
        }
    }
    u
}

/// Where a convolution's tiles lie: the output is cut into 4×4 tiles of pixels `d` apart, one
/// set of tiles per phase `(oy mod d, ox mod d)`.
#[derive(Clone, Copy)]
struct Tiling {
    os: Nhwc,
    dilation: usize,
    padding: [usize; 2],
    /// Tiles per phase row and column, for phase 0 (the most).
    per_phase: [usize; 2],
}

impl Tiling {
    fn new(os: Nhwc, dilation: usize, padding: [usize; 2]) -> Self {
        let d = dilation;
        let per_phase = [os.h.div_ceil(d).div_ceil(M), os.w.div_ceil(d).div_ceil(M)];
        Self {
            os,
            dilation,
            padding,
            per_phase,
        }
    }

    fn count(&self) -> usize {
        self.os.n * self.dilation * self.dilation * self.per_phase[0] * self.per_phase[1]
    }

    /// Tile `t`'s image and the output pixel of its top-left corner (which may be past the
    /// image's edge: such outputs are computed and not written).
    fn origin(&self, t: usize) -> (usize, usize, usize) {
        let [th, tw] = self.per_phase;
        let d = self.dilation;
        let tx = t % tw;
        let ty = (t / tw) % th;
        let ph = t / (tw * th);
        let (phx, phy) = (ph % d, (ph / d) % d);
        let n = ph / (d * d);
        (n, phy + ty * M * d, phx + tx * M * d)
    }
}

/// Scratch of one block of tiles: the transformed inputs `V[ξ]` (`tiles × C`) and the GEMM
/// results `Mξ` (`tiles × O`).
#[derive(Default)]
struct Scratch {
    v: Vec<f32>,
    m: Vec<f32>,
}

thread_local! {
    // On the calling thread: the workers of a forward pass write into it through pointers.
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// Tiles per block: `V` of about 8 MiB (each GEMM reads one 36th of it), and long GEMMs (at
/// least 64 rows): short ones spend their time packing the weights.
fn block_tiles(c_n: usize, o_n: usize, tiles: usize) -> usize {
    let by_size = (1usize << 21) / (36 * c_n.max(o_n).max(1));
    by_size.clamp(64, 1024).min(tiles.max(1))
}

/// `U` (all 36 `U[ξ]`) larger than this streams from memory, not cache: half this machine's
/// 32 MiB L3, and above the largest trunk layer's (ResNet-50 layer3, 256 → 256: 9.4 MB).
const CACHED_U_MAX_BYTES: usize = 16 << 20;

/// Whether the packed weights are too large for cache-sized blocks, each of which reads all of
/// `U`: then blocks are large and phased instead (`forward` with the packed kernel).
fn streams_weights(c_n: usize, o_n: usize) -> bool {
    36 * c_n * o_n * std::mem::size_of::<f32>() > CACHED_U_MAX_BYTES
}

/// Tiles per block when `U` streams: at least `C·O / (C + O)`, so that reading `U` once per
/// block moves no more than writing and reading the block's `V` and `M`.
fn streamed_block_tiles(c_n: usize, o_n: usize, tiles: usize) -> usize {
    let balanced = (c_n * o_n).div_ceil((c_n + o_n).max(1));
    balanced.max(block_tiles(c_n, o_n, tiles)).min(tiles.max(1))
}

/// A 3×3, stride-1 convolution by Winograd F(4×4, 3×3): `out = act(conv(input) + bias [+
/// residual])`. The output shape is checked by the caller (`Conv2d::forward`). Small packed
/// weights run in cache-sized blocks (`forward_cached`); otherwise each block of tiles runs in
/// three phases, each split across the threads: the input transform (by tiles), the 36 GEMMs
/// (by ξ), the output transform (by tiles).
#[allow(clippy::too_many_arguments)]
pub(crate) fn forward(
    w: &WinogradWeights,
    bias: &[f32],
    dilation: usize,
    padding: [usize; 2],
    input: TensorView<'_>,
    output: &mut [f32],
    os: Nhwc,
    residual: Option<&[f32]>,
    relu: bool,
    par: Par,
) {
    let tiling = Tiling::new(os, dilation, padding);
    let tiles = tiling.count();
    let (c_n, o_n) = (w.c_n, w.o_n);
    let epi = Epi {
        bias,
        residual,
        relu,
        out: SyncPtr(output.as_mut_ptr()),
        out_len: output.len(),
    };
    let block = match &w.u {
        TransformedWeights::Packed(packed) if !w.streamed => {
            forward_cached(packed, &tiling, input, c_n, o_n, &epi, par);
            return;
        }
        TransformedWeights::Packed(_) => streamed_block_tiles(c_n, o_n, tiles),
        TransformedWeights::Faer(_) => block_tiles(c_n, o_n, tiles),
    };
    // Taken out of the thread's slot for the call, not borrowed: while this thread waits for the
    // phases below, rayon may run another convolution on it, which then makes its own.
    let mut scratch = SCRATCH.with(RefCell::take);
    {
        let s = &mut scratch;
        s.v.resize(36 * block * c_n, 0.0);
        s.m.resize(36 * block * o_n, 0.0);
        let (v, m) = (SyncPtr(s.v.as_mut_ptr()), SyncPtr(s.m.as_mut_ptr()));
        for t0 in (0..tiles).step_by(block) {
            let len = block.min(tiles - t0);
            let chunk = len.div_ceil(4 * par.degree()).max(8);
            let chunks = len.div_ceil(chunk);
            let range = |k: usize| (k * chunk, len.min((k + 1) * chunk));
            for_each_block(chunks, par, |k| {
                let (a, b) = range(k);
                crate::vectorised!(input_transform::<L_WIDE, L_MEDIUM>(
                    &tiling,
                    input,
                    t0,
                    len,
                    a..b,
                    v
                ));
            });
            for_each_block(36, par, |xi| {
                // SAFETY: V is written (above) and read here in turn; each ξ's slices of V, U and
                // M are in bounds (sized for `block >= len` tiles), and M[ξ] is this task's own.
                let (vx, mx) = unsafe {
                    (
                        &*v.slice(xi * len * c_n, len * c_n),
                        m.slice(xi * len * o_n, len * o_n),
                    )
                };
                match &w.u {
                    TransformedWeights::Packed(packed) => {
                        // SAFETY: V[ξ] holds len rows of C floats, M[ξ] len·O floats, this task's.
                        unsafe {
                            let vp = vx.as_ptr();
                            packed[xi].run(
                                len,
                                |t| vp.add(t * c_n),
                                mx.as_mut_ptr(),
                                Epilogue::NONE,
                            );
                        }
                    }
                    TransformedWeights::Faer(u) => {
                        let lhs = MatRef::from_row_major_slice(vx, len, c_n);
                        let u = &u[xi * c_n * o_n..][..c_n * o_n];
                        let rhs = MatRef::from_row_major_slice(u, c_n, o_n);
                        let dst = MatMut::from_row_major_slice_mut(mx, len, o_n);
                        faer::linalg::matmul::matmul(dst, Accum::Replace, lhs, rhs, 1.0, Par::Seq);
                    }
                }
            });
            // SAFETY: M is complete (the GEMM phase has joined) and only read from here on.
            let mref = unsafe { &*m.slice(0, 36 * len * o_n) };
            for_each_block(chunks, par, |k| {
                let (a, b) = range(k);
                crate::vectorised!(output_transform::<L_WIDE, L_MEDIUM>(
                    &tiling,
                    mref,
                    t0,
                    len,
                    a..b,
                    o_n,
                    &epi
                ));
            });
        }
    }
    SCRATCH.with(|slot| slot.replace(scratch));
}

/// Tiles per block when each block runs whole on one thread: `V` and `M` together about 2 MiB
/// (256 KiB and 1 MiB measured slower on ResNet-50's layers, 4 MiB no faster), at least two
/// blocks per thread.
fn cached_block_tiles(c_n: usize, o_n: usize, tiles: usize, threads: usize) -> usize {
    let by_size = ((1 << 19) / (36 * (c_n + o_n))).max(8);
    by_size.min(tiles.div_ceil(2 * threads)).max(1)
}

/// Winograd with the packed GEMM kernel: no weights are packed per call, so blocks can be small
/// enough for `V` and `M` to stay in cache, and each runs whole (input transform, 36 GEMMs,
/// output transform) on one thread.
fn forward_cached(
    packed: &[PackedB],
    tiling: &Tiling,
    input: TensorView<'_>,
    c_n: usize,
    o_n: usize,
    epi: &Epi<'_>,
    par: Par,
) {
    let tiles = tiling.count();
    let block = cached_block_tiles(c_n, o_n, tiles, par.degree());
    for_each_block(tiles.div_ceil(block), par, |b| {
        let t0 = b * block;
        let len = block.min(tiles - t0);
        // Taken out of the thread's slot, not borrowed (see `forward`).
        let mut s = SCRATCH.with(RefCell::take);
        s.v.resize(36 * block * c_n, 0.0);
        s.m.resize(36 * block * o_n, 0.0);
        let v = SyncPtr(s.v.as_mut_ptr());
        crate::vectorised!(input_transform::<L_WIDE, L_MEDIUM>(
            tiling,
            input,
            t0,
            len,
            0..len,
            v
        ));
        for (xi, u) in packed.iter().enumerate() {
            // SAFETY: V[ξ] holds len rows of C floats, M[ξ] len·O floats, both this thread's.
            unsafe {
                let vx = s.v.as_ptr().add(xi * len * c_n);
                let mx = s.m.as_mut_ptr().add(xi * len * o_n);
                u.run(len, |t| vx.add(t * c_n), mx, Epilogue::NONE);
            }
        }
        let m = &s.m[..36 * len * o_n];
        crate::vectorised!(output_transform::<L_WIDE, L_MEDIUM>(
            tiling,
            m,
            t0,
            len,
            0..len,
            o_n,
            epi
        ));
        SCRATCH.with(|slot| slot.replace(s));
    });
}

/// What the output transform adds, and where it writes: blocks write through a shared pointer
/// because their tiles' pixels interleave in memory, though no pixel is in two tiles.
struct Epi<'a> {
    bias: &'a [f32],
    residual: Option<&'a [f32]>,
    relu: bool,
    out: SyncPtr,
    out_len: usize,
}

/// `L` values from `at`: a fixed-size copy (vector moves, not a `memmove` call).
#[inline(always)]
fn lanes_at<const L: usize>(data: &[f32], at: usize) -> [f32; L] {
    data[at..at + L].try_into().expect("L values")
}

/// `lanes <= L` values from `at`, zeros after them.
#[inline(always)]
fn padded<const L: usize>(data: &[f32], at: usize, lanes: usize) -> [f32; L] {
    if lanes == L {
        return lanes_at(data, at);
    }
    let mut p = [0.0; L];
    p[..lanes].copy_from_slice(&data[at..at + lanes]);
    p
}

#[inline(always)]
fn store_lanes<const L: usize>(dst: &mut [f32], v: &[f32; L]) {
    let dst: &mut [f32; L] = dst.try_into().expect("L values");
    *dst = *v;
}

/// `y = Bᵀ x` for six `L`-channel vectors (`x[j]` the j-th).
#[inline(always)]
fn bt6<const L: usize>(x: &[[f32; L]; 6], y: &mut [[f32; L]; 6]) {
    for l in 0..L {
        let [d0, d1, d2, d3, d4, d5] = [x[0][l], x[1][l], x[2][l], x[3][l], x[4][l], x[5][l]];
        y[0][l] = 4.0 * d0 - 5.0 * d2 + d4;
        y[1][l] = -4.0 * d1 - 4.0 * d2 + d3 + d4;
        y[2][l] = 4.0 * d1 - 4.0 * d2 - d3 + d4;
        y[3][l] = -2.0 * d1 - d2 + 2.0 * d3 + d4;
        y[4][l] = 2.0 * d1 - d2 - 2.0 * d3 + d4;
        y[5][l] = 4.0 * d1 - 5.0 * d3 + d5;
    }
}

/// `y = Aᵀ x` for six `L`-channel vectors.
#[inline(always)]
fn at6<const L: usize>(x: &[[f32; L]; 6], y: &mut [[f32; L]; 4]) {
    for l in 0..L {
        let [m0, m1, m2, m3, m4, m5] = [x[0][l], x[1][l], x[2][l], x[3][l], x[4][l], x[5][l]];
        let (a, b) = (m1 + m2, m1 - m2);
        let (c, e) = (m3 + m4, m3 - m4);
        y[0][l] = m0 + a + c;
        y[1][l] = b + 2.0 * e;
        y[2][l] = a + 4.0 * c;
        y[3][l] = b + 8.0 * e + m5;
    }
}

/// `V[ξ][t][c] = (Bᵀ d B)[ξ]` for tiles `tiles` of the block at `t0`, `d` the tile's 6×6
/// inputs of channel `c`.
#[inline(always)]
fn input_transform<const L: usize>(
    tiling: &Tiling,
    input: TensorView<'_>,
    t0: usize,
    len: usize,
    tiles: std::ops::Range<usize>,
    v: SyncPtr,
) {
    let is = input.shape();
    let c_n = is.c;
    let data = input.data();
    let d = tiling.dilation;
    // Overwritten whole for every tile and channel group.
    let mut row = [[0.0f32; L]; T6];
    let mut rows = [[[0.0f32; L]; T6]; T6]; // rows[j] = (d B) row j
    let mut col = [[0.0f32; L]; T6];
    let mut out = [[0.0f32; L]; T6];
    for t in tiles {
        let (n, oy0, ox0) = tiling.origin(t0 + t);
        // The 6×6 input pixels' offsets, None outside the image.
        let mut at = [[None; T6]; T6];
        for (j, r) in at.iter_mut().enumerate() {
            let iy = (oy0 + j * d) as isize - tiling.padding[0] as isize;
            for (k, a) in r.iter_mut().enumerate() {
                let ix = (ox0 + k * d) as isize - tiling.padding[1] as isize;
                if iy >= 0 && ix >= 0 && (iy as usize) < is.h && (ix as usize) < is.w {
                    *a = Some(is.index(n, iy as usize, ix as usize, 0));
                }
            }
        }
        for c0 in (0..c_n).step_by(L) {
            let lanes = L.min(c_n - c0);
            // Along each row first (d B), then down each column (Bᵀ (d B)).
            for j in 0..T6 {
                for k in 0..T6 {
                    row[k] = match at[j][k] {
                        Some(a) => padded(data, a + c0, lanes),
                        None => [0.0; L],
                    };
                }
                bt6(&row, &mut rows[j]);
            }
            for jj in 0..T6 {
                for j in 0..T6 {
                    col[j] = rows[j][jj];
                }
                bt6(&col, &mut out);
                for (i, yv) in out.iter().enumerate() {
                    let at = ((i * 6 + jj) * len + t) * c_n + c0;
                    // SAFETY: inside V (sized 36 · len · C); tile t's values are this task's.
                    let dst = unsafe { v.slice(at, lanes) };
                    if lanes == L {
                        store_lanes(dst, yv);
                    } else {
                        dst.copy_from_slice(&yv[..lanes]);
                    }
                }
            }
        }
    }
}

/// The 4×4 outputs of each tile from `M[ξ][t][o]`: `Aᵀ M A`, then the bias, residual and ReLU,
/// written where the tile's pixels are inside the image.
#[inline(always)]
fn output_transform<const L: usize>(
    tiling: &Tiling,
    m: &[f32],
    t0: usize,
    len: usize,
    tiles: std::ops::Range<usize>,
    o_n: usize,
    epi: &Epi<'_>,
) {
    let os = tiling.os;
    let d = tiling.dilation;
    let mut x = [[0.0f32; L]; T6];
    let mut rows = [[[0.0f32; L]; M]; T6]; // rows[i] = (M A) row i
    let mut col = [[0.0f32; L]; T6];
    let mut y = [[0.0f32; L]; M];
    for t in tiles {
        let (n, oy0, ox0) = tiling.origin(t0 + t);
        for o0 in (0..o_n).step_by(L) {
            let lanes = L.min(o_n - o0);
            let bias: [f32; L] = padded(epi.bias, o0, lanes);
            for i in 0..T6 {
                for (j, xv) in x.iter_mut().enumerate() {
                    *xv = padded(m, ((i * 6 + j) * len + t) * o_n + o0, lanes);
                }
                at6(&x, &mut rows[i]);
            }
            for xi in 0..M {
                let ox = ox0 + xi * d;
                if ox >= os.w {
                    break;
                }
                for i in 0..T6 {
                    col[i] = rows[i][xi];
                }
                at6(&col, &mut y);
                for (yi, yv) in y.iter().enumerate() {
                    let oy = oy0 + yi * d;
                    if oy >= os.h {
                        break;
                    }
                    let at = os.index(n, oy, ox, o0);
                    assert!(at + lanes <= epi.out_len, "inside the output");
                    // SAFETY: in bounds (just checked); pixel (n, oy, ox) belongs to this tile
                    // alone, and each tile to one block, so no other thread touches these values.
                    let dst = unsafe { epi.out.slice(at, lanes) };
                    let mut val = [0.0f32; L];
                    for l in 0..L {
                        val[l] = yv[l] + bias[l];
                    }
                    if let Some(r) = epi.residual {
                        let r: [f32; L] = padded(r, at, lanes);
                        for l in 0..L {
                            val[l] += r[l];
                        }
                    }
                    if epi.relu {
                        for v in &mut val {
                            *v = v.max(0.0);
                        }
                    }
                    if lanes == L {
                        store_lanes(dst, &val);
                    } else {
                        dst.copy_from_slice(&val[..lanes]);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `Bᵀ`: the input transform.
    const BT: [[f64; 6]; 6] = [
        [4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
        [0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
        [0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
        [0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
        [0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
        [0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
    ];
    /// `Aᵀ`: the output transform.
    const AT: [[f64; 6]; 4] = [
        [1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
        [0.0, 1.0, -1.0, 2.0, -2.0, 0.0],
        [0.0, 1.0, 1.0, 4.0, 4.0, 0.0],
        [0.0, 1.0, -1.0, 8.0, -8.0, 1.0],
    ];

    #[test]
    fn only_weights_beyond_the_cache_stream() {
        // The trunks' 3×3 layers (ResNet-50 up to layer3, the shipped model's, its RPN) stay in
        // cache-sized blocks; the paper's RPN (1024 → 512) and ResNet-50's layer4 (512) stream.
        for c in [32, 64, 128, 256] {
            assert!(!streams_weights(c, c), "{c} → {c}");
        }
        assert!(streams_weights(1024, 512));
        assert!(streams_weights(512, 512));
        // Blocks then hold at least C·O / (C + O) tiles, or every tile there is.
        assert_eq!(streamed_block_tiles(1024, 512, 240), 240);
        assert_eq!(streamed_block_tiles(1024, 512, 2000), 342);
    }

    /// Both blockings of the packed kernel give the same values bit for bit, and the reference's.
    #[test]
    fn streamed_blocks_equal_cached_blocks_and_the_reference() {
        use crate::ops::test_support::Case;
        use crate::ops::{par_threads, Conv2dParams};
        // (C, O, H, W, dilation): tiles cut by both edges, a dilated grid, two vectors of O.
        for (c_n, o_n, h, w, d) in [(24, 32, 13, 18, 1), (16, 48, 11, 9, 2), (40, 64, 8, 21, 1)] {
            let p = Conv2dParams::new(c_n, o_n, 3).padding(d).dilation(d);
            let case = Case::new(&p, 1, h, w, 0.2, 0x2545_f491 + c_n as u64);
            let wts = WinogradWeights::from_kxo(&case.weight_kxo, c_n, o_n);
            if !wts.is_packed() {
                return; // no packed kernel on this CPU: there is one blocking only
            }
            let run = |streamed: bool, threads: usize| {
                let wts = WinogradWeights {
                    streamed,
                    ..wts.clone()
                };
                let mut out = vec![0.0; case.output_shape.len()];
                forward(
                    &wts,
                    &case.bias,
                    d,
                    [d, d],
                    case.input.view(),
                    &mut out,
                    case.output_shape,
                    Some(&case.residual),
                    true,
                    par_threads(threads),
                );
                out
            };
            let cached = run(false, 1);
            for threads in [1, 2] {
                assert_eq!(
                    run(true, threads),
                    cached,
                    "C {c_n} O {o_n}, {threads} thread(s)"
                );
            }
            let scale = case.want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let err = case.max_abs_err(&cached);
            assert!(
                err <= 1e-5 * scale,
                "C {c_n} O {o_n}: err {err}, scale {scale}"
            );
        }
    }

    /// The explicit formulas of [`bt6`] and [`at6`] are `Bᵀ` and `Aᵀ`, and with `G` they
    /// compute the 1-D correlation F(4, 3): `y = Aᵀ [(G g) ⊙ (Bᵀ d)]`, `y_i = Σ_k g_k d_(i+k)`.
    const L: usize = L_MEDIUM;

    #[test]
    fn the_transforms_compute_a_correlation_of_four_outputs() {
        let d: [f32; 6] = [0.3, -1.2, 2.5, 0.7, -0.4, 1.9];
        let g: [f32; 3] = [0.8, -0.6, 1.1];
        let lanes = |v: &[f32; 6]| -> [[f32; L]; 6] { std::array::from_fn(|j| [v[j]; L]) };
        let mut btd = [[0.0f32; L]; 6];
        bt6(&lanes(&d), &mut btd);
        for (i, row) in BT.iter().enumerate() {
            let want: f64 = (0..6).map(|j| row[j] * d[j] as f64).sum();
            assert!((btd[i][0] as f64 - want).abs() < 1e-5, "Bᵀ row {i}");
        }
        let gg: [f32; 6] =
            std::array::from_fn(|i| (0..3).map(|k| G[i][k] * g[k] as f64).sum::<f64>() as f32);
        let prod: [f32; 6] = std::array::from_fn(|i| gg[i] * btd[i][0]);
        let mut y = [[0.0f32; L]; 4];
        at6(&lanes(&prod), &mut y);
        for (i, row) in AT.iter().enumerate() {
            let via_at: f64 = (0..6).map(|j| row[j] * prod[j] as f64).sum();
            assert!((y[i][0] as f64 - via_at).abs() < 1e-5, "Aᵀ row {i}");
            let want: f32 = (0..3).map(|k| g[k] * d[i + k]).sum();
            assert!(
                (y[i][0] - want).abs() < 1e-5,
                "output {i}: {} vs {want}",
                y[i][0]
            );
        }
    }
}
