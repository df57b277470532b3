//! Register-blocked AVX2/FMA kernels: unpacked for the thin products of small-batch training,
//! packed strips for the large products of large batches.
//!
//! At batch 8 every GEMM has one tiny dimension (m = 8 rows, or k = 8 in the weight gradient),
//! where a general sgemm spends more time packing its panels than multiplying. These kernels
//! skip packing: C is blocked 4 × 24 into twelve ymm accumulators (4 × 16 for the last one or
//! two strips), A's elements are broadcast straight from memory (any strides, so Aᵀ costs
//! nothing) and B's rows are streamed from cache.
//! `A·Bᵀ` products (the input gradient) use a dot-product kernel instead. The last rows of a
//! product go through narrower tiles of the same kernel, its last columns (a critic's single
//! output, an actor's few) through tiles that put eight rows in a vector's lanes, and only what
//! neither covers through scalar loops. Products large in every dimension go through
//! [`gemm_panels`], which packs B (and a transposed A) once and runs 6 × 16 tiles. All pointers
//! address row-major blocks with the given leading dimensions, so the caller can hand each
//! thread a sub-block.

use std::arch::x86_64::*;

/// Twelve FMA chains, four rows of A × three vectors of B, in assembly (see [`Nn::tile4x24`]
/// for why not intrinsics): `$n` steps, each loading B's three vectors at `[{bp}]`, `$b1` and
/// `$b2`, then each row's A operand with `$a_load` at `ap + r·a_row` and three FMAs into that
/// row's accumulators, then advancing `ap` by `a_step` and `bp` by `b_step` (strides in
/// bytes). The B addresses are the caller's so that a fixed stride stays an immediate offset
/// (a register index cost the forward tile 3% on a Zen 3); operands they name follow the rest.
/// Evaluates to the accumulators, `[row][vector]`, zero when `$n` is 0. The caller guarantees
/// that every address read lies inside its operands and that AVX2 and FMA exist.
macro_rules! fma_tile_4x3 {
    ($a_load:literal, b1: $b1:literal, b2: $b2:literal, n: $n:expr, ap: $ap:expr,
     a_row: $a_row:expr, a_step: $a_step:expr, bp: $bp:expr, b_step: $b_step:expr
     $(, $extra:ident = $extra_val:expr)*) => {{
        let [mut c00, mut c01, mut c02, mut c10, mut c11, mut c12] = [_mm256_setzero_ps(); 6];
        let [mut c20, mut c21, mut c22, mut c30, mut c31, mut c32] = [_mm256_setzero_ps(); 6];
        let n: usize = $n;
        if n > 0 {
            let a_row: usize = $a_row;
            std::arch::asm!(
                "2:",
                "vmovups {b0}, ymmword ptr [{bp}]",
                concat!("vmovups {b1}, ymmword ptr ", $b1),
                concat!("vmovups {b2}, ymmword ptr ", $b2),
                concat!($a_load, " {t}, [{ap}]"),
                "vfmadd231ps {c00}, {t}, {b0}",
                "vfmadd231ps {c01}, {t}, {b1}",
                "vfmadd231ps {c02}, {t}, {b2}",
                concat!($a_load, " {t}, [{ap} + {rs}]"),
                "vfmadd231ps {c10}, {t}, {b0}",
                "vfmadd231ps {c11}, {t}, {b1}",
                "vfmadd231ps {c12}, {t}, {b2}",
                concat!($a_load, " {t}, [{ap} + {rs}*2]"),
                "vfmadd231ps {c20}, {t}, {b0}",
                "vfmadd231ps {c21}, {t}, {b1}",
                "vfmadd231ps {c22}, {t}, {b2}",
                concat!($a_load, " {t}, [{ap} + {rs3}]"),
                "vfmadd231ps {c30}, {t}, {b0}",
                "vfmadd231ps {c31}, {t}, {b1}",
                "vfmadd231ps {c32}, {t}, {b2}",
                "add {ap}, {astep}",
                "add {bp}, {bstep}",
                "dec {n}",
                "jnz 2b",
                ap = inout(reg) $ap => _,
                bp = inout(reg) $bp => _,
                n = inout(reg) n => _,
                rs = in(reg) a_row,
                rs3 = in(reg) 3 * a_row,
                astep = in(reg) $a_step,
                bstep = in(reg) $b_step,
                $($extra = in(reg) $extra_val,)*
                b0 = out(ymm_reg) _,
                b1 = out(ymm_reg) _,
                b2 = out(ymm_reg) _,
                t = out(ymm_reg) _,
                c00 = inout(ymm_reg) c00,
                c01 = inout(ymm_reg) c01,
                c02 = inout(ymm_reg) c02,
                c10 = inout(ymm_reg) c10,
                c11 = inout(ymm_reg) c11,
                c12 = inout(ymm_reg) c12,
                c20 = inout(ymm_reg) c20,
                c21 = inout(ymm_reg) c21,
                c22 = inout(ymm_reg) c22,
                c30 = inout(ymm_reg) c30,
                c31 = inout(ymm_reg) c31,
                c32 = inout(ymm_reg) c32,
                options(nostack, readonly),
            );
        }
        [
            [c00, c01, c02],
            [c10, c11, c12],
            [c20, c21, c22],
            [c30, c31, c32],
        ]
    }};
}

/// `C[m×n] (+)= A · B`, A addressed as `a[i·rsa + kk·csa]`, B as `b[kk·ldb + j]`, C as
/// `c[i·ldc + j]`.
///
/// # Safety
/// The CPU must support AVX2 and FMA ([`super::simd::Simd::Avx2`]); the pointers must address the
/// elements the dimensions and strides reach.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub unsafe fn gemm_nn(
    m: usize,
    n: usize,
    k: usize,
    ap: *const f32,
    rsa: usize,
    csa: usize,
    bp: *const f32,
    ldb: usize,
    cp: *mut f32,
    ldc: usize,
    acc: bool,
) {
    let t = Nn {
        k,
        ap,
        rsa,
        csa,
        bp,
        ldb,
        cp,
        ldc,
        acc,
    };
    let (m8, n16) = (m / 8 * 8, n / 16 * 16);
    // SAFETY (whole body): every tile lies inside the m × n block the caller guarantees.
    unsafe {
        // Column strips outer: the rows' tiles of one strip read the same block of B, from L1
        // after the first (1.7% of a batch-8 step on a Zen 3, against rows outer). The first
        // 16-column strips go in pairs of three vectors (4 × 24 tiles, twelve accumulators),
        // the rest (at most two) as two-vector strips, so the same columns are covered.
        let n24 = n16 / 48 * 48;
        for j in (0..n24).step_by(24) {
            t.strip_rows::<3>(m, j);
        }
        for j in (n24..n16).step_by(16) {
            t.strip_rows::<2>(m, j);
        }
        if n16 < n {
            t.lanes(m8, n16, n);
            t.corner((m8, m), (n16, n));
        }
    }
}

/// Columns of op(B) per [`gemm_panels`] strip.
const PANEL: usize = 16;
/// Elements of packing space a product takes for the whole of a plain B, and for a transposed
/// A in one block: past them B is packed strip by strip and A in blocks of rows, so a wide layer
/// at a large batch packs within a few MB per thread (every strip is then packed once per block).
const PACK_LIMIT: usize = 1 << 20;
/// Rows of C per [`gemm_panels`] tile: 6 × 16 takes 12 of AVX2's 16 registers as accumulators,
/// two for B's row and one for A's broadcast.
const TILE: usize = 6;

/// One thread's packing space for [`gemm_panels`] (grown once to the largest product, then
/// reused, so a training step allocates nothing).
pub struct Panels {
    /// op(B)'s strips: k rows of 16 each (all of them for a plain B within [`PACK_LIMIT`], else
    /// one).
    b: super::buf::CpuBuf,
    /// A transposed A (a block of its rows) in tiles of 6 rows: tile t's k columns of 6, one
    /// after another.
    a: super::buf::CpuBuf,
}

impl Panels {
    pub const fn new() -> Self {
        Panels {
            b: super::buf::CpuBuf::new(),
            a: super::buf::CpuBuf::new(),
        }
    }
}

/// `C[m×n] (+)= A · op(B)` for products large in every dimension (at batch 256, all but a
/// network's first layer), with A as `a[i·rsa + kk·csa]` and B as `b[kk·rsb + j·csb]`, either
/// plain (`csb` = 1) or transposed (`rsb` = 1, an input gradient's `Wᵀ`).
///
/// `matrixmultiply`'s packed sgemm, which ran these before, spent 13% of a batch-256 step
/// packing A and B on a Zen 3 and keeps 8 of the 16 registers as accumulators. Here op(B) is
/// copied into strips of 16 columns (k rows of 16, zero past n; a plain B of up to 4 MB in one
/// sequential pass over its rows, a transposed one strip by strip through 8 × 8 register
/// transposes), and C's rows run over each strip in tiles of 6 × 16, 12 accumulators, the strip
/// staying in L1. A's rows are broadcast from where they lie when they are contiguous (a
/// forward product's X, an input gradient's dY). A transposed A (a weight gradient's Xᵀ, whose
/// 6-row tile is a column of k elements a whole row of X apart, reread from L2 by every strip)
/// is first packed in tiles of 6 rows, once for all the strips (in blocks of rows past
/// [`PACK_LIMIT`]). The last columns go through the same tile with masked stores, or, when they
/// are fewer than 8 over whole 8-row blocks, through [`Nn::lanes`].
///
/// Every element is one chain of FMAs over k in order from zero (then `+ C`), as in
/// [`gemm_nn`]: the bits of any other tile of this file, and of `matrixmultiply` for k up to its
/// 256-deep blocks.
///
/// # Safety
/// As [`gemm_nn`]; `csb` = 1 or `rsb` = 1.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub unsafe fn gemm_panels(
    m: usize,
    n: usize,
    k: usize,
    (ap, rsa, csa): (*const f32, usize, usize),
    (bp, rsb, csb): (*const f32, usize, usize),
    (cp, ldc): (*mut f32, usize),
    acc: bool,
    space: &mut Panels,
) {
    debug_assert!(
        csb == 1 || rsb == 1,
        "gemm_panels: B neither plain nor transposed"
    );
    let packed_a = rsa == 1 && csa != 1;
    // A plain B is packed whole, row by row, before the first strip: one sequential pass over B
    // instead of a pass per strip down a column of lines a B row apart (unless it is large).
    let strips = n.div_ceil(PANEL);
    let whole_b = csb == 1 && strips * k * PANEL <= PACK_LIMIT;
    space
        .b
        .make_room(if whole_b { strips } else { 1 } * k * PANEL);
    let pp = space.b.as_mut_ptr();
    if whole_b {
        // SAFETY: B's k × n block as the caller guarantees; the space holds every strip.
        unsafe { pack_rows(bp, rsb, k, n, pp) };
    }
    // A packed Aᵀ goes in blocks of rows within the limit (a multiple of 24, so whole 6-row
    // tiles and, where m is a multiple of 8, whole 8-row blocks for the lane tiles).
    let block = if packed_a {
        (PACK_LIMIT / k.max(1) / 24 * 24).max(24).min(m)
    } else {
        m
    };
    if packed_a {
        space.a.make_room(block.div_ceil(TILE) * TILE * k + 2);
    }
    for i0 in (0..m).step_by(block.max(1)) {
        let rows = block.min(m - i0);
        // SAFETY (whole body): every block, strip and tile lies inside the m × n block the
        // caller guarantees, and the spaces hold what is packed into them.
        unsafe {
            let (ab, cb) = (ap.add(i0 * rsa), cp.add(i0 * ldc));
            if packed_a {
                pack_a(ab, csa, rows, k, space.a.as_mut_ptr());
            }
            for j in (0..n).step_by(PANEL) {
                let w = PANEL.min(n - j);
                let panel = if whole_b {
                    pp.add(j * k)
                } else if csb == 1 {
                    pack_rows(bp.add(j), rsb, k, w, pp);
                    pp
                } else {
                    pack_t(bp.add(j * csb), csb, k, w, pp);
                    pp
                };
                let t = Nn {
                    k,
                    ap: ab,
                    rsa,
                    csa,
                    bp: panel,
                    ldb: PANEL,
                    cp: cb.add(j),
                    ldc,
                    acc,
                };
                if w < PANEL / 2 && rows.is_multiple_of(8) {
                    // A few last columns of whole 8-row blocks: eight rows in a vector's lanes
                    // waste less than a tile of 16 mostly zero columns (with rows left over,
                    // their scalar corner would cost more than the zeros).
                    t.lanes(rows, 0, w);
                } else if packed_a {
                    t.panel_rows::<true>(rows, space.a.as_ptr(), w);
                } else {
                    t.panel_rows::<false>(rows, ab, w);
                }
            }
        }
    }
}

/// `out[t·6k + kk·6 + r] = a[(6t + r) + kk·csa]` for rows 6t + r < m, 0 past them.
///
/// # Safety
/// `a` addresses the m × k block of a transposed A; `out` holds `⌈m / 6⌉ · 6k + 2` elements
/// (each column of 6 is stored as a vector of 8, the next column's first two overwritten after).
#[target_feature(enable = "avx2,fma")]
unsafe fn pack_a(a: *const f32, csa: usize, m: usize, k: usize, out: *mut f32) {
    for t in 0..m.div_ceil(TILE) {
        let mask = lanes_below(TILE.min(m - t * TILE));
        // SAFETY: rows 6t..6t + 6 of A where they exist (masked), tile t of out and two
        // elements past it.
        unsafe {
            let (src, dst) = (a.add(t * TILE), out.add(t * TILE * k));
            for kk in 0..k {
                let col = _mm256_maskload_ps(src.add(kk * csa), mask);
                _mm256_storeu_ps(dst.add(kk * TILE), col);
            }
        }
    }
}

/// The mask of a vector's lanes below `n` (n ≤ 8).
#[target_feature(enable = "avx2,fma")]
fn lanes_below(n: usize) -> __m256i {
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), lane)
}

/// The masks of a strip's first `w` of 16 columns, in its two vectors.
#[target_feature(enable = "avx2,fma")]
fn strip_masks(w: usize) -> (__m256i, __m256i) {
    (lanes_below(w.min(8)), lanes_below(w.saturating_sub(8)))
}

impl Nn {
    /// Rows `0..m` against a full panel (B is the panel: `ldb` = 16, j = 0), in tiles of 6.
    /// `PACKED`: `a` holds A in tiles of 6 rows ([`pack_a`]); else `a` is A itself, rows
    /// contiguous (`csa` = 1).
    ///
    /// # Safety
    /// As [`gemm_panels`].
    #[target_feature(enable = "avx2,fma")]
    unsafe fn panel_rows<const PACKED: bool>(&self, m: usize, a: *const f32, w: usize) {
        let m6 = m / TILE * TILE;
        // SAFETY: every tile lies inside rows 0..m, as the caller guarantees.
        unsafe {
            for i in (0..m6).step_by(TILE) {
                self.panel_tile::<6, PACKED>(a, i, w);
            }
            match m - m6 {
                1 => self.panel_tile::<1, PACKED>(a, m6, w),
                2 => self.panel_tile::<2, PACKED>(a, m6, w),
                3 => self.panel_tile::<3, PACKED>(a, m6, w),
                4 => self.panel_tile::<4, PACKED>(a, m6, w),
                5 => self.panel_tile::<5, PACKED>(a, m6, w),
                _ => {}
            }
        }
    }

    /// Rows `i..i + R` (R ≤ 6), columns `0..w` of C against the panel (zero past w), A as
    /// [`Nn::panel_rows`] takes it, k unrolled by four. One of A's strides is the constant 1 in
    /// every instance, so a step's broadcasts take fixed offsets from a few pointers (a
    /// generic-stride loop spent as many instructions on addresses as on FMAs, and ran at the
    /// speed of `matrixmultiply`).
    ///
    /// # Safety
    /// As [`Nn::panel_rows`].
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn panel_tile<const R: usize, const PACKED: bool>(
        &self,
        a: *const f32,
        i: usize,
        w: usize,
    ) {
        let (k, pp, cp, ldc) = (self.k, self.bp, self.cp, self.ldc);
        // Where row i's A starts, and its strides over rows and over k.
        let (a0, rs, cs) = if PACKED {
            (a.wrapping_add(i * k), 1, TILE)
        } else {
            (a.wrapping_add(i * self.rsa), self.rsa, 1)
        };
        // SAFETY: rows i..i + R of A and C, k rows of the panel.
        unsafe {
            let mut c = [[_mm256_setzero_ps(); 2]; R];
            let step = |c: &mut [[__m256; 2]; R], kk: usize| {
                let b0 = _mm256_load_ps(pp.add(kk * PANEL));
                let b1 = _mm256_load_ps(pp.add(kk * PANEL + 8));
                for (r, row) in c.iter_mut().enumerate() {
                    let a = _mm256_broadcast_ss(&*a0.add(r * rs + kk * cs));
                    row[0] = _mm256_fmadd_ps(a, b0, row[0]);
                    row[1] = _mm256_fmadd_ps(a, b1, row[1]);
                }
            };
            let mut kk = 0;
            while kk + 4 <= k {
                step(&mut c, kk);
                step(&mut c, kk + 1);
                step(&mut c, kk + 2);
                step(&mut c, kk + 3);
                kk += 4;
            }
            for kk in kk..k {
                step(&mut c, kk);
            }
            store_rows(c, cp.add(i * ldc), ldc, self.acc, w);
        }
    }
}

/// Stores R rows of 16 accumulated columns at `dst` (row stride `ldc`), adding them to what is
/// there when `acc`; only columns `0..w` when w < 16.
///
/// # Safety
/// The R × w block at `dst` is writable; the CPU supports AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn store_rows<const R: usize>(
    c: [[__m256; 2]; R],
    dst: *mut f32,
    ldc: usize,
    acc: bool,
    w: usize,
) {
    // SAFETY (whole body): row r's first w columns, as the caller guarantees.
    unsafe {
        if w < PANEL {
            let (mlo, mhi) = strip_masks(w);
            for (r, [lo, hi]) in c.into_iter().enumerate() {
                let d = dst.add(r * ldc);
                let (lo, hi) = if acc {
                    (
                        _mm256_add_ps(lo, _mm256_maskload_ps(d, mlo)),
                        _mm256_add_ps(hi, _mm256_maskload_ps(d.add(8), mhi)),
                    )
                } else {
                    (lo, hi)
                };
                _mm256_maskstore_ps(d, mlo, lo);
                _mm256_maskstore_ps(d.add(8), mhi, hi);
            }
            return;
        }
        for (r, [lo, hi]) in c.into_iter().enumerate() {
            let d = dst.add(r * ldc);
            if acc {
                _mm256_storeu_ps(d, _mm256_add_ps(lo, _mm256_loadu_ps(d)));
                _mm256_storeu_ps(d.add(8), _mm256_add_ps(hi, _mm256_loadu_ps(d.add(8))));
            } else {
                _mm256_storeu_ps(d, lo);
                _mm256_storeu_ps(d.add(8), hi);
            }
        }
    }
}

/// Every strip of a plain B: `out[s·16k + kk·16 + c] = b[kk·ldb + 16 s + c]` for columns
/// 16 s + c < n, 0 past them.
///
/// # Safety
/// `b` addresses the k × n block; `out` holds `⌈n / 16⌉ · 16k` elements and starts on a 32-byte
/// boundary; the CPU supports AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
unsafe fn pack_rows(b: *const f32, ldb: usize, k: usize, n: usize, out: *mut f32) {
    let n16 = n / PANEL * PANEL;
    let w = n - n16;
    let (lo, hi) = strip_masks(w);
    // SAFETY (whole body): as the caller guarantees.
    unsafe {
        for kk in 0..k {
            let row = b.add(kk * ldb);
            for j in (0..n16).step_by(PANEL) {
                let dst = out.add(j * k + kk * PANEL);
                _mm256_store_ps(dst, _mm256_loadu_ps(row.add(j)));
                _mm256_store_ps(dst.add(8), _mm256_loadu_ps(row.add(j + 8)));
            }
            if w > 0 {
                let dst = out.add(n16 * k + kk * PANEL);
                _mm256_store_ps(dst, _mm256_maskload_ps(row.add(n16), lo));
                _mm256_store_ps(dst.add(8), _mm256_maskload_ps(row.add(n16 + 8), hi));
            }
        }
    }
}

/// One strip of a transposed B, `b[j·ldb + kk]` (a weight's rows): `out[kk·16 + c] = b[c·ldb +
/// kk]` for c < w, 0 for w ≤ c < 16, kk < k, eight rows by eight of k at a time transposed in
/// registers.
///
/// # Safety
/// `b` addresses the w rows of k; `out` holds k rows of 16 and starts on a 32-byte boundary; the
/// CPU supports AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
unsafe fn pack_t(b: *const f32, ldb: usize, k: usize, w: usize, out: *mut f32) {
    let k8 = k / 8 * 8;
    // SAFETY (whole body): as the caller guarantees.
    unsafe {
        for h in 0..2 {
            for kk in (0..k8).step_by(8) {
                let rows: [__m256; 8] = std::array::from_fn(|r| {
                    let c = 8 * h + r;
                    if c < w {
                        _mm256_loadu_ps(b.add(c * ldb + kk))
                    } else {
                        _mm256_setzero_ps()
                    }
                });
                for (c, col) in transpose8(rows).into_iter().enumerate() {
                    _mm256_store_ps(out.add((kk + c) * PANEL + 8 * h), col);
                }
            }
        }
        for kk in k8..k {
            for c in 0..PANEL {
                *out.add(kk * PANEL + c) = if c < w { *b.add(c * ldb + kk) } else { 0.0 };
            }
        }
    }
}

/// The operands of one [`gemm_nn`]. Every element of C is one chain of FMAs over k in order
/// from zero (then `+ C` when accumulating), whichever of the kernels below computes it: a tile
/// along C's columns ([`Nn::strip`]) or one along its rows ([`Nn::lanes`]). So an element's
/// bits do not depend on where it sits in the product.
#[derive(Clone, Copy)]
struct Nn {
    k: usize,
    ap: *const f32,
    rsa: usize,
    csa: usize,
    bp: *const f32,
    ldb: usize,
    cp: *mut f32,
    ldc: usize,
    acc: bool,
}

impl Nn {
    /// Rows `0..m`, columns `j..j + 8V`, in tiles of four rows and the last one to three.
    ///
    /// # Safety
    /// As [`gemm_nn`], for these columns; the CPU supports AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn strip_rows<const V: usize>(&self, m: usize, j: usize) {
        let m4 = m / 4 * 4;
        // SAFETY: every tile lies inside rows 0..m, as the caller guarantees.
        unsafe {
            for i in (0..m4).step_by(4) {
                if V == 3 {
                    self.tile4x24(i, j);
                } else {
                    self.strip::<4, V>(i, j);
                }
            }
            match m - m4 {
                1 => self.strip::<1, V>(m4, j),
                2 => self.strip::<2, V>(m4, j),
                3 => self.strip::<3, V>(m4, j),
                _ => {}
            }
        }
    }

    /// Rows `i..i + R` (R ≤ 4), columns `j..j + 8V` (V ≤ 3): A's elements broadcast, B's rows
    /// loaded.
    ///
    /// # Safety
    /// As [`gemm_nn`], for this tile; the CPU supports AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn strip<const R: usize, const V: usize>(&self, i: usize, j: usize) {
        let (k, ap, rsa, csa, bp, ldb) = (self.k, self.ap, self.rsa, self.csa, self.bp, self.ldb);
        // SAFETY: rows i..i + R of A and C, columns j..j + 8V of B and C.
        unsafe {
            let mut c = [[_mm256_setzero_ps(); V]; R];
            for kk in 0..k {
                let b: [__m256; V] =
                    std::array::from_fn(|v| _mm256_loadu_ps(bp.add(kk * ldb + j + 8 * v)));
                for (r, row) in c.iter_mut().enumerate() {
                    let a = _mm256_broadcast_ss(&*ap.add((i + r) * rsa + kk * csa));
                    for (cv, bv) in row.iter_mut().zip(&b) {
                        *cv = _mm256_fmadd_ps(a, *bv, *cv);
                    }
                }
            }
            self.store(c, i, j);
        }
    }

    /// [`Nn::strip`] for R = 4, V = 3, in assembly. With two vectors a row, a 4-row tile keeps
    /// eight FMA chains in flight, which two FMA pipes of four cycles' latency need all of, so
    /// any late load stalls them: a batch-8 critic forward ran at 64% of the measured FMA peak.
    /// Three vectors keep twelve chains, but twelve accumulators, B's three vectors and A's
    /// broadcast take all sixteen ymm registers, and LLVM's allocator, given the intrinsics
    /// loop, spilled an accumulator to the stack every step: a store and a reload on that chain,
    /// 0.6× the 4 × 16 tile's rate. Here every lane is the same FMA chain over k in order from
    /// zero, so the bits are those of any other tile.
    ///
    /// # Safety
    /// As [`Nn::strip`], for rows `i..i + 4` and columns `j..j + 24`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn tile4x24(&self, i: usize, j: usize) {
        // SAFETY: reads rows i..i + 4 of A (k elements each, `csa` apart) and k rows of 24
        // columns of B from column j, as the caller guarantees; AVX2 and FMA as the caller
        // guarantees.
        let c = unsafe {
            fma_tile_4x3!(
                "vbroadcastss",
                b1: "[{bp} + 32]",
                b2: "[{bp} + 64]",
                n: self.k,
                ap: self.ap.add(i * self.rsa),
                a_row: self.rsa * 4,
                a_step: self.csa * 4,
                bp: self.bp.add(j),
                b_step: self.ldb * 4
            )
        };
        // SAFETY: rows i..i + 4, columns j..j + 24 of C, as the caller guarantees.
        unsafe { self.store(c, i, j) };
    }

    /// Writes (or, with `acc`, adds) a finished R × 8V tile at rows `i..`, columns `j..` of C.
    ///
    /// # Safety
    /// The tile lies inside C; the CPU supports AVX2.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn store<const R: usize, const V: usize>(
        &self,
        c: [[__m256; V]; R],
        i: usize,
        j: usize,
    ) {
        for (r, row) in c.iter().enumerate() {
            for (v, cv) in row.iter().enumerate() {
                // SAFETY: inside the tile, as the caller guarantees.
                unsafe {
                    let d = self.cp.add((i + r) * self.ldc + j + 8 * v);
                    let sum = if self.acc {
                        _mm256_add_ps(*cv, _mm256_loadu_ps(d))
                    } else {
                        *cv
                    };
                    _mm256_storeu_ps(d, sum);
                }
            }
        }
    }

    /// Columns `j0..j1` (fewer than 16: the 1-wide output of a critic, the few of an actor)
    /// of rows `0..rows` (a multiple of 8), eight rows in the lanes of a vector. A scalar loop
    /// ran each of these elements as a chain of dependent FMAs, four cycles apiece (the
    /// critics' last layers took 5 µs for 12 KFLOP at batch 8); here lane `r` runs row `i + r`'s
    /// chain, and the tile's 8 / R columns and R row vectors run side by side.
    ///
    /// # Safety
    /// As [`gemm_nn`], for these elements; the CPU supports AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn lanes(&self, rows: usize, j0: usize, j1: usize) {
        // SAFETY (whole body): every tile lies inside the block the caller guarantees.
        unsafe {
            let mut i = 0;
            // Several row vectors a tile, so that even one column runs chains side by side
            // (one alone waits out each FMA's latency): four where A's columns are contiguous
            // (a weight gradient's Aᵀ), and where its rows are (a forward product's X, each
            // vector's block transposed), four for one column and two for a few, whose tile of
            // up to four columns then reads and transposes A once (a large batch's output
            // layers: a batch-256 critic stack's took 16 µs a call on a Zen 5 core with one).
            if self.rsa == 1 || (self.csa == 1 && j1 - j0 == 1) {
                while i + 32 <= rows {
                    self.lanes_over::<4>(i, j0, j1);
                    i += 32;
                }
            }
            if self.csa == 1 {
                while i + 16 <= rows {
                    self.lanes_over::<2>(i, j0, j1);
                    i += 16;
                }
            }
            while i < rows {
                self.lanes_over::<1>(i, j0, j1);
                i += 8;
            }
        }
    }

    /// `R` row vectors from row `i`, columns `j0..j1` in tiles of up to `8 / R` columns. An
    /// actor's 3-wide output is one tile of three: as tiles of two and one, each pass re-read and
    /// re-transposed A and ran its chains 256 FMAs deep alone (1.4–2.0 µs a batch-8 call on a
    /// Zen 3, 1.1–1.3 as one tile).
    ///
    /// # Safety
    /// As [`Nn::lanes`].
    #[target_feature(enable = "avx2,fma")]
    unsafe fn lanes_over<const R: usize>(&self, i: usize, j0: usize, j1: usize) {
        let mut j = j0;
        while j < j1 {
            let w = [8, 4, 3, 2, 1]
                .into_iter()
                .find(|&w| w * R <= 8 && w <= j1 - j)
                .unwrap_or(1);
            // SAFETY: as the caller guarantees, columns j..j + w.
            unsafe {
                match w {
                    8 => self.lanes_tile::<R, 8>(i, j),
                    4 => self.lanes_tile::<R, 4>(i, j),
                    3 => self.lanes_tile::<R, 3>(i, j),
                    2 => self.lanes_tile::<R, 2>(i, j),
                    _ => self.lanes_tile::<R, 1>(i, j),
                }
            }
            j += w;
        }
    }

    /// Rows `i..i + 8 R`, columns `j..j + C`.
    ///
    /// # Safety
    /// As [`Nn::lanes`].
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn lanes_tile<const R: usize, const C: usize>(&self, i: usize, j: usize) {
        let (k, ap, rsa, csa) = (self.k, self.ap, self.rsa, self.csa);
        let (bp, ldb, cp, ldc) = (self.bp, self.ldb, self.cp, self.ldc);
        // SAFETY: rows i..i + 8 R of A and C, columns j..j + C of B and C, as the caller
        // guarantees.
        unsafe {
            let mut s = [[_mm256_setzero_ps(); C]; R];
            let step = |s: &mut [[__m256; C]; R], kk: usize, a: [__m256; R]| {
                let b: [__m256; C] =
                    std::array::from_fn(|c| _mm256_broadcast_ss(&*bp.add(kk * ldb + j + c)));
                for (row, av) in s.iter_mut().zip(a) {
                    for (sc, bc) in row.iter_mut().zip(b) {
                        *sc = _mm256_fmadd_ps(av, bc, *sc);
                    }
                }
            };
            let mut kk = 0;
            if rsa == 1 {
                // A's columns are contiguous: lane r of vector v is row i + 8 v + r.
                for kk in 0..k {
                    let a = std::array::from_fn(|v| _mm256_loadu_ps(ap.add(i + 8 * v + kk * csa)));
                    step(&mut s, kk, a);
                }
                kk = k;
            } else if csa == 1 {
                // A's rows are contiguous (a forward product's X): each row vector's eight rows
                // by eight of k at a time, transposed in registers (a gather costs far more on
                // these cores).
                while kk + 8 <= k {
                    let cols: [[__m256; 8]; R] = std::array::from_fn(|v| {
                        transpose8(std::array::from_fn(|r| {
                            _mm256_loadu_ps(ap.add((i + 8 * v + r) * rsa + kk))
                        }))
                    });
                    let by_k: [[__m256; R]; 8] =
                        std::array::from_fn(|c| std::array::from_fn(|v| cols[v][c]));
                    for (c, a) in by_k.into_iter().enumerate() {
                        step(&mut s, kk + c, a);
                    }
                    kk += 8;
                }
            }
            for kk in kk..k {
                let a = std::array::from_fn(|v| {
                    let at = |r: usize| *ap.add((i + 8 * v + r) * rsa + kk * csa);
                    _mm256_setr_ps(at(0), at(1), at(2), at(3), at(4), at(5), at(6), at(7))
                });
                step(&mut s, kk, a);
            }
            for (v, row) in s.iter().enumerate() {
                for (c, sc) in row.iter().enumerate() {
                    let mut lanes = [0f32; 8];
                    _mm256_storeu_ps(lanes.as_mut_ptr(), *sc);
                    for (r, x) in lanes.into_iter().enumerate() {
                        let dst = cp.add((i + 8 * v + r) * ldc + j + c);
                        *dst = if self.acc { *dst + x } else { x };
                    }
                }
            }
        }
    }

    /// Rows `i0..i1`, columns `j0..j1`, one element at a time: what no tile covers.
    ///
    /// # Safety
    /// As [`gemm_nn`], for these elements; the CPU supports AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn corner(&self, (i0, i1): (usize, usize), (j0, j1): (usize, usize)) {
        let (k, ap, rsa, csa) = (self.k, self.ap, self.rsa, self.csa);
        let (bp, ldb, cp, ldc) = (self.bp, self.ldb, self.cp, self.ldc);
        for i in i0..i1 {
            for j in j0..j1 {
                // SAFETY: row i of A and C, column j of B and C, as the caller guarantees.
                unsafe {
                    let mut s = 0f32;
                    for kk in 0..k {
                        s = (*ap.add(i * rsa + kk * csa)).mul_add(*bp.add(kk * ldb + j), s);
                    }
                    let dst = cp.add(i * ldc + j);
                    *dst = if self.acc { *dst + s } else { s };
                }
            }
        }
    }
}

/// `C (+)= a · bᵀ` (an outer product: k = 1) through the ReLU's derivative, `C = 0` where
/// `y ≤ 0`: the input gradient of a 1-wide output layer (a critic's) with the activation of the
/// layer below, in one pass. Each product is one rounding, `fma(a, b, 0)`, as every product
/// kernel computes it at k = 1 (then `+ C` when accumulating), and the mask is
/// [`relu_backward`](super::elementwise::act_backward)'s: +0.0 where `y > 0` fails. The product
/// kernel and a pass over C and y after it took 1.1 µs for a batch-8 stack of three critics'
/// 6,144 elements, most of it the second pass and its per-row calls.
///
/// # Safety
/// The CPU supports AVX2 and FMA; `a` holds m elements `rsa` apart, `b` n contiguous ones, `c`
/// and `y` m rows of n elements `ldc` apart.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub unsafe fn outer_relu(
    m: usize,
    n: usize,
    (a, rsa): (*const f32, usize),
    b: *const f32,
    (c, y, ldc): (*mut f32, *const f32, usize),
    acc: bool,
) {
    let n8 = n / 8 * 8;
    let zero = _mm256_setzero_ps();
    // SAFETY (whole body): rows 0..m, columns 0..n of C and y, as the caller guarantees.
    unsafe {
        for i in 0..m {
            let ai = *a.add(i * rsa);
            let av = _mm256_set1_ps(ai);
            let (ci, yi) = (c.add(i * ldc), y.add(i * ldc));
            for j in (0..n8).step_by(8) {
                let mut p = _mm256_fmadd_ps(av, _mm256_loadu_ps(b.add(j)), zero);
                if acc {
                    p = _mm256_add_ps(_mm256_loadu_ps(ci.add(j)), p);
                }
                let keep = _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_loadu_ps(yi.add(j)), zero);
                _mm256_storeu_ps(ci.add(j), _mm256_and_ps(p, keep));
            }
            for j in n8..n {
                let mut p = ai.mul_add(*b.add(j), 0.0);
                if acc {
                    p += *ci.add(j);
                }
                *ci.add(j) = if *yi.add(j) > 0.0 { p } else { 0.0 };
            }
        }
    }
}

/// The 8 × 8 transpose of `rows`: lane r of the result's vector c is lane c of `rows[r]`.
#[target_feature(enable = "avx2,fma")]
fn transpose8(r: [__m256; 8]) -> [__m256; 8] {
    let t0 = _mm256_unpacklo_ps(r[0], r[1]);
    let t1 = _mm256_unpackhi_ps(r[0], r[1]);
    let t2 = _mm256_unpacklo_ps(r[2], r[3]);
    let t3 = _mm256_unpackhi_ps(r[2], r[3]);
    let t4 = _mm256_unpacklo_ps(r[4], r[5]);
    let t5 = _mm256_unpackhi_ps(r[4], r[5]);
    let t6 = _mm256_unpacklo_ps(r[6], r[7]);
    let t7 = _mm256_unpackhi_ps(r[6], r[7]);
    let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
    let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
    let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
    let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
    let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
    let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
    let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
    let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
    [
        _mm256_permute2f128_ps::<0x20>(u0, u4),
        _mm256_permute2f128_ps::<0x20>(u1, u5),
        _mm256_permute2f128_ps::<0x20>(u2, u6),
        _mm256_permute2f128_ps::<0x20>(u3, u7),
        _mm256_permute2f128_ps::<0x31>(u0, u4),
        _mm256_permute2f128_ps::<0x31>(u1, u5),
        _mm256_permute2f128_ps::<0x31>(u2, u6),
        _mm256_permute2f128_ps::<0x31>(u3, u7),
    ]
}

/// Horizontal sum of a ymm register.
#[target_feature(enable = "avx2,fma")]
fn hsum(v: __m256) -> f32 {
    let lo = _mm256_castps256_ps128(v);
    let hi = _mm256_extractf128_ps(v, 1);
    let s = _mm_add_ps(lo, hi);
    let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    let s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 1));
    _mm_cvtss_f32(s)
}

/// `C[m×n] (+)= A · Bᵀ`: A as `a[i·lda + kk]`, B as `b[j·ldb + kk]` (dot products along k), C as
/// `c[i·ldc + j]`.
///
/// Every element is summed the same way wherever it sits in C: eight lanes over the whole
/// chunks of k, their horizontal sum, then the k tail in order. Tiles of 4 × 3 cover C, and its
/// last one or two columns and last rows go through smaller tiles of the same sums. A part of a
/// split product may start at any column (the cut of a stack of 3 critics with 18 inputs falls
/// in the middle of the second), and with a last column summed by a scalar loop instead, agent
/// 0 of a stack trained differently from its lone run.
///
/// # Safety
/// As [`gemm_nn`].
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub unsafe fn gemm_nt(
    m: usize,
    n: usize,
    k: usize,
    ap: *const f32,
    lda: usize,
    bp: *const f32,
    ldb: usize,
    cp: *mut f32,
    ldc: usize,
    acc: bool,
) {
    let t = TileNt {
        k,
        ap,
        lda,
        bp,
        ldb,
        cp,
        ldc,
        acc,
    };
    let (m4, n2, n3) = (m / 4 * 4, n / 2 * 2, n / 3 * 3);
    // SAFETY: every tile lies inside the m × n block the caller guarantees.
    unsafe {
        // Column triples outer, as `gemm_nn` walks its strips: the row tiles of one triple read
        // the same three rows of B back to back, from L1 after the first (1.3% of a batch-8
        // step on one Zen 3 core, even on two, with pairs).
        for j in (0..n3).step_by(3) {
            for i in (0..m4).step_by(4) {
                t.tile4x3(i, j);
            }
        }
        for i in (0..m4).step_by(4) {
            match n - n3 {
                2 => t.tile::<4, 2>(i, n3),
                1 => t.tile::<4, 1>(i, n3),
                _ => {}
            }
        }
        for i in m4..m {
            for j in (0..n2).step_by(2) {
                t.tile::<1, 2>(i, j);
            }
            if n2 < n {
                t.tile::<1, 1>(i, n2);
            }
        }
    }
}

/// The operands of one [`gemm_nt`].
struct TileNt {
    k: usize,
    ap: *const f32,
    lda: usize,
    bp: *const f32,
    ldb: usize,
    cp: *mut f32,
    ldc: usize,
    acc: bool,
}

impl TileNt {
    /// The R × C dot products at rows `i..`, columns `j..` of C.
    ///
    /// # Safety
    /// The tile lies inside the caller's block; the CPU supports AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn tile<const R: usize, const C: usize>(&self, i: usize, j: usize) {
        let TileNt {
            k,
            ap,
            lda,
            bp,
            ldb,
            ..
        } = *self;
        // SAFETY: rows i..i + R of A, rows j..j + C of B, as the caller guarantees.
        unsafe {
            let mut s = [[_mm256_setzero_ps(); C]; R];
            for kk in (0..k / 8 * 8).step_by(8) {
                let b: [__m256; C] =
                    std::array::from_fn(|c| _mm256_loadu_ps(bp.add((j + c) * ldb + kk)));
                for (r, row) in s.iter_mut().enumerate() {
                    let av = _mm256_loadu_ps(ap.add((i + r) * lda + kk));
                    for (sc, bc) in row.iter_mut().zip(&b) {
                        *sc = _mm256_fmadd_ps(av, *bc, *sc);
                    }
                }
            }
            self.finish(s, i, j);
        }
    }

    /// [`TileNt::tile`] for R = 4, C = 3, in assembly, for the reason [`Nn::tile4x24`] gives:
    /// 4 × 2 tiles keep eight FMA chains in flight, no more than the FMA pipes' latency takes,
    /// and twelve accumulators with B's three vectors and A's one fill all sixteen registers,
    /// where LLVM's allocator would spill. Every lane is the same chain as in `tile`.
    ///
    /// # Safety
    /// As [`TileNt::tile`], for rows `i..i + 4` and columns `j..j + 3`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn tile4x3(&self, i: usize, j: usize) {
        // SAFETY: reads the first 8 · (k / 8) elements of rows i..i + 4 of A and of rows
        // j..j + 3 of B, as the caller guarantees; AVX2 and FMA as the caller guarantees.
        let s = unsafe {
            fma_tile_4x3!(
                "vmovups",
                b1: "[{bp} + {bv}]",
                b2: "[{bp} + {bv}*2]",
                n: self.k / 8,
                ap: self.ap.add(i * self.lda),
                a_row: self.lda * 4,
                a_step: 32usize,
                bp: self.bp.add(j * self.ldb),
                b_step: 32usize,
                bv = self.ldb * 4
            )
        };
        // SAFETY: as the caller guarantees.
        unsafe { self.finish(s, i, j) };
    }

    /// Each lane-summed dot product of a tile: its horizontal sum plus the k tail in order,
    /// written (or, with `acc`, added) at rows `i..`, columns `j..` of C.
    ///
    /// # Safety
    /// The tile lies inside the caller's block; the CPU supports AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn finish<const R: usize, const C: usize>(
        &self,
        s: [[__m256; C]; R],
        i: usize,
        j: usize,
    ) {
        let TileNt {
            k,
            ap,
            lda,
            bp,
            ldb,
            cp,
            ldc,
            acc,
        } = *self;
        for (r, row) in s.iter().enumerate() {
            for (c, sc) in row.iter().enumerate() {
                let (ii, jj) = (i + r, j + c);
                let mut v = 0f32;
                // SAFETY: row ii of A and C, row jj of B, inside the tile.
                unsafe {
                    for kk in k / 8 * 8..k {
                        v = (*ap.add(ii * lda + kk)).mul_add(*bp.add(jj * ldb + kk), v);
                    }
                    let v = hsum(*sc) + v;
                    let dst = cp.add(ii * ldc + jj);
                    *dst = if acc { *dst + v } else { v };
                }
            }
        }
    }
}
