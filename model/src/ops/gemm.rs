//! A convolution's GEMM, `C = A·B` then `act(C + bias + residual)`, on weights packed once at
//! construction, with the epilogue applied in registers as each tile is stored.
//!
//! faer's GEMM ran the trunk's 1×1 convolutions at about half of this core's FMA peak and needs a
//! second pass over the output for the epilogue (8 % of the trunk): here `B` (`K × N`, the weights)
//! is packed into column panels of `NR` columns, `K` rows each, and a register tile of `MR` rows
//! × `NR` columns of `C` accumulates over a block of `K` at a time. `A`'s rows are given as
//! pointers, so a strided 1×1 convolution reads its input pixels in place.
//!
//! Kernels are chosen at run time: AVX-512 (`MR = 12`, `NR = 32`), AVX2 + FMA (`MR = 6`,
//! `NR = 16`). Elsewhere, or when `N` is not a multiple of the vector width, [`PackedB::new`]
//! returns `None` and callers keep faer.

/// The instruction set a packed matrix was laid out for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    Avx512,
    Avx2,
}

impl Isa {
    /// The widest one this CPU runs, if any.
    pub fn detect() -> Option<Self> {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Some(Isa::Avx512);
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Some(Isa::Avx2);
            }
        }
        None
    }

    fn lanes(self) -> usize {
        match self {
            Isa::Avx512 => 16,
            Isa::Avx2 => 8,
        }
    }

    /// Rows of the register tile.
    fn mr(self) -> usize {
        match self {
            Isa::Avx512 => 12,
            Isa::Avx2 => 6,
        }
    }

    /// Columns of a full panel: two vectors.
    fn nr(self) -> usize {
        2 * self.lanes()
    }

    /// Whether this CPU can run it (tests force the narrower one on a wider CPU).
    pub fn available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            match self {
                Isa::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
                Isa::Avx2 => {
                    std::arch::is_x86_feature_detected!("avx2")
                        && std::arch::is_x86_feature_detected!("fma")
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }
}

/// `B` (`K × N`) in column panels: the panel of columns `j0..j0 + w` (`w = NR`, the last one
/// possibly one vector) holds its `K` rows of `w` values contiguously, from `j0·K`.
#[derive(Clone, Debug)]
pub struct PackedB {
    k: usize,
    n: usize,
    isa: Isa,
    data: Vec<f32>,
}

/// What the tiles add as they are stored: `bias[N]`, and a residual of `C`'s shape whose rows
/// start where `C`'s do (row `i` at `residual + i·N`); then the ReLU.
#[derive(Clone, Copy)]
pub struct Epilogue<'a> {
    pub bias: Option<&'a [f32]>,
    pub residual: Option<*const f32>,
    pub relu: bool,
}

impl Epilogue<'_> {
    /// `C = A·B`, nothing added.
    pub const NONE: Epilogue<'static> = Epilogue {
        bias: None,
        residual: None,
        relu: false,
    };

    fn is_none(&self) -> bool {
        self.bias.is_none() && self.residual.is_none() && !self.relu
    }
}

impl PackedB {
    /// Packs row-major `b` (`k × n`) for this CPU; `None` when no kernel applies.
    pub fn new(b: &[f32], k: usize, n: usize) -> Option<Self> {
        Self::for_isa(Isa::detect()?, b, k, n)
    }

    /// Packs for `isa` (`None` when `n` is not a multiple of its vector width, or `k` is 0).
    pub fn for_isa(isa: Isa, b: &[f32], k: usize, n: usize) -> Option<Self> {
        assert_eq!(b.len(), k * n, "B is k × n");
        if k == 0 || n == 0 || !n.is_multiple_of(isa.lanes()) {
            return None;
        }
        let mut data = vec![0.0; k * n];
        let mut j0 = 0;
        while j0 < n {
            let w = isa.nr().min(n - j0);
            let panel = &mut data[j0 * k..(j0 + w) * k];
            for (p, row) in panel.chunks_exact_mut(w).enumerate() {
                row.copy_from_slice(&b[p * n + j0..p * n + j0 + w]);
            }
            j0 += w;
        }
        Some(Self { k, n, isa, data })
    }

    pub fn k(&self) -> usize {
        self.k
    }
    pub fn n(&self) -> usize {
        self.n
    }
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// `C[i, ·] = act(Σ_p A[i, p]·B[p, ·] + bias + residual[i, ·])` for `i < m`, where row `i` of
    /// `A` is the `K` floats at `a_row(i)` and `C` is row-major `m × N` at `c`.
    ///
    /// # Safety
    /// Every `a_row(i)`, `i < m`, points at `K` readable floats; `c` at `m·N` writable floats that
    /// nothing else touches during the call; the residual, if any, at `m·N` readable floats;
    /// the bias, if any, holds `N` values.
    pub unsafe fn run(
        &self,
        m: usize,
        a_row: impl Fn(usize) -> *const f32,
        c: *mut f32,
        epi: Epilogue<'_>,
    ) {
        if let Some(b) = epi.bias {
            assert_eq!(b.len(), self.n, "one bias per column");
        }
        let (k, n, mr) = (self.k, self.n, self.isa.mr());
        // K in near-equal blocks of at most 320: an A tile (MR × KC) stays in L1 across the panels.
        let k_blocks = k.div_ceil(320);
        let kc_step = k.div_ceil(k_blocks);
        // Columns per pass: the passes' B block (KC × NC) stays in L2.
        let nc = ((1 << 17) / kc_step.max(1) / self.isa.nr()).max(1) * self.isa.nr();
        // The A tile's rows are copied side by side, `stride` apart: rows of A whose stride is a
        // multiple of 4 KiB (K = 1024) all fall in one L1 set, and the tile thrashed it.
        let stride = kc_step + 16;
        let mut a_tile = vec![0.0f32; mr * stride];
        let mut rows = [std::ptr::null::<f32>(); 12];
        for j0 in (0..n).step_by(nc) {
            let j1 = n.min(j0 + nc);
            for p0 in (0..k).step_by(kc_step) {
                let kc = kc_step.min(k - p0);
                let last = p0 + kc == k;
                for i0 in (0..m).step_by(mr) {
                    let h = mr.min(m - i0);
                    for (i, r) in rows.iter_mut().take(h).enumerate() {
                        // SAFETY: row i0 + i < m has K floats at a_row, p0 + kc <= K of them.
                        let src = unsafe { std::slice::from_raw_parts(a_row(i0 + i).add(p0), kc) };
                        let dst = &mut a_tile[i * stride..i * stride + kc];
                        dst.copy_from_slice(src);
                        *r = dst.as_ptr();
                    }
                    let mut j = j0;
                    while j < j1 {
                        let w = self.isa.nr().min(j1 - j);
                        let tile = Tile {
                            rows: &rows[..h],
                            kc,
                            // SAFETY: the panel at column j holds K·w floats from j·K.
                            b: unsafe { self.data.as_ptr().add(j * k + p0 * w) },
                            w,
                            // SAFETY: rows i0..i0 + h, columns j.. of C are in bounds.
                            c: unsafe { c.add(i0 * n + j) },
                            ldc: n,
                            accumulate: p0 > 0,
                            epi: (last && !epi.is_none()).then(|| TileEpilogue {
                                bias: epi.bias.map(|b| &b[j..j + w]),
                                // SAFETY: same offsets in the residual, which has C's shape.
                                residual: epi.residual.map(|r| unsafe { r.add(i0 * n + j) }),
                                relu: epi.relu,
                            }),
                        };
                        // SAFETY: the pointers above satisfy the tile's contract, and the ISA
                        // was detected when this matrix was packed.
                        unsafe { tile.run(self.isa) };
                        j += w;
                    }
                }
            }
        }
    }
}

/// One register tile: `h <= MR` rows of `C`, `w` (one or two vectors) columns.
struct Tile<'a> {
    rows: &'a [*const f32],
    kc: usize,
    b: *const f32,
    w: usize,
    c: *mut f32,
    ldc: usize,
    accumulate: bool,
    epi: Option<TileEpilogue<'a>>,
}

/// The epilogue of a tile's columns, when this is the tile's last K block.
struct TileEpilogue<'a> {
    bias: Option<&'a [f32]>,
    residual: Option<*const f32>,
    relu: bool,
}

impl Tile<'_> {
    /// # Safety
    /// `rows[i]` point at `kc` floats, `b` at `kc·w`, `c` (row stride `ldc`) and the residual at
    /// `rows.len()` rows of `w`; the CPU runs `isa`.
    unsafe fn run(&self, isa: Isa) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: forwarded from the caller.
        unsafe {
            match isa {
                Isa::Avx512 => x86::tile_avx512(self),
                Isa::Avx2 => x86::tile_avx2(self),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = isa;
            unreachable!("no kernels are packed off x86-64");
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::Tile;
    use std::arch::x86_64::*;

    /// `body::<rows, NV>(t)` for the tile's row count.
    macro_rules! by_rows {
        ($t:expr, $nv:literal) => {
            match $t.rows.len() {
                1 => body::<1, $nv>($t),
                2 => body::<2, $nv>($t),
                3 => body::<3, $nv>($t),
                4 => body::<4, $nv>($t),
                5 => body::<5, $nv>($t),
                6 => body::<6, $nv>($t),
                7 => body::<7, $nv>($t),
                8 => body::<8, $nv>($t),
                9 => body::<9, $nv>($t),
                10 => body::<10, $nv>($t),
                11 => body::<11, $nv>($t),
                12 => body::<12, $nv>($t),
                _ => unreachable!("1..=12 rows"),
            }
        };
    }

    /// A tile kernel for one vector type: `$mr` rows at most, one or two vectors of columns.
    macro_rules! tile_kernel {
        ($name:ident, $feature:literal, $v:ty, $lanes:literal, $mr:literal,
         $zero:ident, $set1:ident, $load:ident, $store:ident, $fmadd:ident, $add:ident, $max:ident) => {
            /// # Safety
            /// As [`Tile::run`]; the CPU has the target features.
            #[target_feature(enable = $feature)]
            pub(in super::super) unsafe fn $name(t: &Tile<'_>) {
                // SAFETY: forwarded from the caller.
                unsafe {
                    if t.w == 2 * $lanes {
                        by_rows!(t, 2)
                    } else {
                        by_rows!(t, 1)
                    }
                }
            }

            #[target_feature(enable = $feature)]
            #[inline]
            unsafe fn body<const H: usize, const NV: usize>(t: &Tile<'_>) {
                if H > $mr {
                    unreachable!("at most MR rows");
                }
                // SAFETY (whole body): the caller's contract on every pointer.
                unsafe {
                    let mut acc = [[$zero(); NV]; H];
                    if t.accumulate {
                        for i in 0..H {
                            for v in 0..NV {
                                acc[i][v] = $load(t.c.add(i * t.ldc + v * $lanes));
                            }
                        }
                    }
                    let w = NV * $lanes;
                    for p in 0..t.kc {
                        let mut b = [$zero(); NV];
                        for v in 0..NV {
                            b[v] = $load(t.b.add(p * w + v * $lanes));
                        }
                        for i in 0..H {
                            let a = $set1(*t.rows[i].add(p));
                            for v in 0..NV {
                                acc[i][v] = $fmadd(a, b[v], acc[i][v]);
                            }
                        }
                    }
                    if let Some(e) = &t.epi {
                        let zero = $zero();
                        for v in 0..NV {
                            let bias = e.bias.map(|b| $load(b.as_ptr().add(v * $lanes)));
                            for i in 0..H {
                                let mut x = acc[i][v];
                                if let Some(bias) = bias {
                                    x = $add(x, bias);
                                }
                                if let Some(r) = e.residual {
                                    x = $add(x, $load(r.add(i * t.ldc + v * $lanes)));
                                }
                                if e.relu {
                                    x = $max(x, zero);
                                }
                                acc[i][v] = x;
                            }
                        }
                    }
                    for i in 0..H {
                        for v in 0..NV {
                            $store(t.c.add(i * t.ldc + v * $lanes), acc[i][v]);
                        }
                    }
                }
            }
        };
    }

    mod wide {
        use super::*;
        tile_kernel!(
            tile,
            "avx512f",
            __m512,
            16,
            12,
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
        tile_kernel!(
            tile,
            "avx2,fma",
            __m256,
            8,
            6,
            _mm256_setzero_ps,
            _mm256_set1_ps,
            _mm256_loadu_ps,
            _mm256_storeu_ps,
            _mm256_fmadd_ps,
            _mm256_add_ps,
            _mm256_max_ps
        );
    }

    pub(super) use medium::tile as tile_avx2;
    pub(super) use wide::tile as tile_avx512;
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// `C = act(A·B + bias + residual)` by direct loops, f64 accumulation.
    fn reference(
        a: &[f32],
        b: &[f32],
        m: usize,
        k: usize,
        n: usize,
        epi: &Epilogue<'_>,
    ) -> Vec<f32> {
        let mut c = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut acc: f64 = (0..k)
                    .map(|p| a[i * k + p] as f64 * b[p * n + j] as f64)
                    .sum();
                if let Some(bias) = epi.bias {
                    acc += bias[j] as f64;
                }
                if let Some(r) = epi.residual {
                    // SAFETY: the test's residual holds m·n floats.
                    acc += unsafe { *r.add(i * n + j) } as f64;
                }
                if epi.relu {
                    acc = acc.max(0.0);
                }
                c[i * n + j] = acc as f32;
            }
        }
        c
    }

    /// Every row count up to two tiles and a remainder, one- and two-vector panels, several K
    /// blocks and several column passes, each epilogue, on every kernel this CPU runs.
    #[test]
    fn packed_gemm_matches_the_reference() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut checked = 0;
        for isa in [Isa::Avx512, Isa::Avx2] {
            if !isa.available() {
                continue;
            }
            for &(m, k, n) in &[
                (1, 1, 8),
                (5, 3, 16),
                (13, 147, 24),
                (25, 64, 48),
                (30, 321, 64),
                (7, 700, 16),
                (40, 330, 416),
            ] {
                let a: Vec<f32> = (0..m * k).map(|_| r.random_range(-1.0..1.0)).collect();
                let b: Vec<f32> = (0..k * n).map(|_| r.random_range(-1.0..1.0)).collect();
                let bias: Vec<f32> = (0..n).map(|_| r.random_range(-1.0..1.0)).collect();
                let res: Vec<f32> = (0..m * n).map(|_| r.random_range(-1.0..1.0)).collect();
                let Some(packed) = PackedB::for_isa(isa, &b, k, n) else {
                    assert!(!n.is_multiple_of(isa.lanes()), "{isa:?} packs n = {n}");
                    continue;
                };
                for epi in [
                    Epilogue::NONE,
                    Epilogue {
                        bias: Some(&bias),
                        residual: None,
                        relu: true,
                    },
                    Epilogue {
                        bias: Some(&bias),
                        residual: Some(res.as_ptr()),
                        relu: false,
                    },
                    Epilogue {
                        bias: None,
                        residual: Some(res.as_ptr()),
                        relu: true,
                    },
                ] {
                    let mut c = vec![f32::NAN; m * n];
                    // SAFETY: A's rows hold k floats, C m·n, the residual m·n, the bias n.
                    unsafe { packed.run(m, |i| a.as_ptr().add(i * k), c.as_mut_ptr(), epi) };
                    let want = reference(&a, &b, m, k, n, &epi);
                    let scale = want.iter().fold(1.0f32, |s, v| s.max(v.abs()));
                    let err = c
                        .iter()
                        .zip(&want)
                        .fold(0.0f32, |e, (x, y)| e.max((x - y).abs()));
                    assert!(
                        err / scale < 1e-5,
                        "{isa:?} {m}×{k}×{n}: rel err {}",
                        err / scale
                    );
                    checked += 1;
                }
            }
        }
        if Isa::detect().is_some() {
            assert!(checked >= 28, "only {checked} cases ran");
        }
    }

    #[test]
    fn widths_off_the_vector_are_left_to_faer() {
        let b = vec![0.0; 4 * 12];
        assert!(PackedB::for_isa(Isa::Avx2, &b, 4, 12).is_none());
        assert!(PackedB::for_isa(Isa::Avx512, &b, 4, 12).is_none());
        assert!(PackedB::for_isa(Isa::Avx2, &[], 0, 8).is_none());
    }
}
