//! The thin-product kernels of [`super::small_gemm`] for AVX-512: 16 lanes and 32 registers.
//!
//! `A·B` holds an 8 × 32 tile of C in sixteen zmm accumulators, so at batch 8 every row of B (a
//! weight row in the forward pass) is loaded once and feeds 16 FMAs; column tails use masked loads
//! instead of scalar loops. `A·Bᵀ` keeps an 8 × 2 tile of dot products in sixteen accumulators and
//! folds all sixteen into one register with a transpose-and-add network (45 shuffles and adds
//! instead of sixteen horizontal sums); k tails are masked too.

use std::arch::x86_64::*;

use super::adam::{Lanes16, step16};

/// Mask with the low `n` of 16 lanes set.
fn lanes(n: usize) -> __mmask16 {
    if n >= 16 { 0xffff } else { (1u16 << n) - 1 }
}

/// `C[m×n] (+)= A · B`; same addressing and safety contract as [`super::small_gemm::gemm_nn`],
/// with AVX-512F instead of AVX2.
///
/// # Safety
/// The CPU must support AVX-512F; the pointers must address what the dimensions and strides reach.
#[target_feature(enable = "avx512f")]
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
    // SAFETY: as the caller guarantees.
    unsafe {
        column_blocks::<false>(
            m,
            n,
            k,
            (ap, rsa, csa),
            (bp, ldb),
            (cp, ldc, acc),
            Epi::Store,
        )
    }
}

/// All column blocks of `C (+)= A · B`, 48 columns at a time; `epi`'s moments address column 0
/// like C. `ADAM` is `epi`'s variant as a constant, so that each tile is compiled for its own
/// epilogue: chosen at run time inside the tile, it cost about 15% of a batch-8 step.
///
/// # Safety
/// As [`gemm_nn`].
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn column_blocks<const ADAM: bool>(
    m: usize,
    n: usize,
    k: usize,
    (ap, rsa, csa): (*const f32, usize, usize),
    (bp, ldb): (*const f32, usize),
    (cp, ldc, acc): (*mut f32, usize, bool),
    epi: Epi,
) {
    let mut j = 0;
    while j < n {
        let w = (n - j).min(48);
        // SAFETY: column j of the moments, as of C.
        let t = TileNn::block(k, (rsa, csa, ldb, ldc), w, acc, unsafe { epi.offset(j) });
        // SAFETY: the tiles address rows i.., columns j..j+w of the caller's blocks.
        unsafe {
            match w.div_ceil(16) {
                3 => rows_nn::<3, ADAM>(&t, m, ap, bp.add(j), cp.add(j)),
                2 => rows_nn::<2, ADAM>(&t, m, ap, bp.add(j), cp.add(j)),
                _ => rows_nn::<1, ADAM>(&t, m, ap, bp.add(j), cp.add(j)),
            }
        }
        j += w;
    }
}

/// `P[m×n] -= Adam(A · B)`: the product as [`gemm_nn`] computes it (same FMA order), taken as
/// the gradient of the parameters `P` (row stride `ldp`, moments `M`, `V` laid out alike) and
/// applied by Adam (the step's constants `st`, taken once for the whole update) as `adam::adam`
/// applies a stored gradient, tile by tile while it is in registers. A weight-gradient product
/// followed by Adam then reads and writes the parameters and moments once, and the gradient
/// never reaches memory.
///
/// # Safety
/// The CPU must support AVX-512F; `n` is a multiple of 16; the pointers address what the
/// dimensions and strides reach.
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
pub unsafe fn gemm_nn_adam(
    m: usize,
    n: usize,
    k: usize,
    (ap, rsa, csa): (*const f32, usize, usize),
    (bp, ldb): (*const f32, usize),
    (pp, mp, vp, ldp): (*mut f32, *mut f32, *mut f32, usize),
    st: &super::adam::Consts,
    soft: Option<(*mut f32, f32)>,
) {
    debug_assert_eq!(n % 16, 0);
    // SAFETY: AVX-512F as the caller guarantees; column blocks inside the caller's extents.
    unsafe {
        let consts = Lanes16::new(st);
        let (t, tau) = soft.unwrap_or((std::ptr::null_mut(), 0.0));
        let lanes = EpiLanes {
            adam: consts,
            tau: _mm512_set1_ps(tau),
            keep: _mm512_set1_ps(1.0 - tau),
        };
        let epi = Epi::Adam {
            m: mp,
            v: vp,
            t,
            k: &lanes,
        };
        if k <= ROW_ORDER_K {
            adam_rows(m, n, k, (ap, rsa, csa), (bp, ldb), (pp, ldp), epi);
        } else {
            column_blocks::<true>(m, n, k, (ap, rsa, csa), (bp, ldb), (pp, ldp, false), epi);
        }
    }
}

/// Adam products with at most this many rows in the batch (k) walk their tiles in memory order
/// ([`adam_rows`]); longer ones walk column blocks as [`gemm_nn`] does, so that a block of B is
/// reused down all the rows while it is in L1 (at batch 256 the memory-order walk re-reads all
/// of B every four rows). Measured in whole training steps: 1.05–1.07× at batch 8, even at 16–64.
const ROW_ORDER_K: usize = 16;

/// The Adam product's tiles in memory order: 4 rows × 48 columns at a time along the rows, then
/// the next 4 rows. At batch 8, A and B are a few KB that stay in L1, and what streams is the
/// output side: parameters and moments (and the target), 12–16 bytes each way per element.
/// Walked this way they are a dozen sequential streams the prefetchers follow; walked down
/// 48-column blocks, every tile touched a fresh line in each of 24 rows a kilobyte apart, and the
/// update alone ran 1.3× slower (three 256 × 256 layers, one core). Eight-row tiles measured
/// 1.1× slower than four here (twice the streams for the same reuse of B); prefetching ahead did
/// not help. Each element's FMA chain is the same whatever the tile, so the bits are too.
///
/// # Safety
/// As [`gemm_nn_adam`].
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn adam_rows(
    m: usize,
    n: usize,
    k: usize,
    (ap, rsa, csa): (*const f32, usize, usize),
    (bp, ldb): (*const f32, usize),
    (pp, ldp): (*mut f32, usize),
    epi: Epi,
) {
    let mut i = 0;
    while i < m {
        let r = if i + 4 <= m { 4 } else { 1 };
        let mut j = 0;
        while j < n {
            let w = (n - j).min(48);
            // SAFETY: row i, column j of the moments, as of the parameters.
            let epi = unsafe { epi.offset(i * ldp + j) };
            let t = TileNn::block(k, (rsa, csa, ldb, ldp), w, false, epi);
            // SAFETY: rows i..i + r, columns j..j + w (n is a multiple of 16) inside the
            // caller's extents.
            unsafe {
                let at = (ap.add(i * rsa), bp.add(j), pp.add(i * ldp + j));
                match (r, w / 16) {
                    (4, 3) => tile_nn::<4, 3, true>(&t, at),
                    (4, 2) => tile_nn::<4, 2, true>(&t, at),
                    (4, _) => tile_nn::<4, 1, true>(&t, at),
                    (_, 3) => tile_nn::<1, 3, true>(&t, at),
                    (_, 2) => tile_nn::<1, 2, true>(&t, at),
                    _ => tile_nn::<1, 1, true>(&t, at),
                }
            }
            j += w;
        }
        i += r;
    }
}

/// All rows of one column block of V vectors: tiles of 8 rows, then 4, then 1.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn rows_nn<const V: usize, const ADAM: bool>(
    t: &TileNn,
    m: usize,
    ap: *const f32,
    bp: *const f32,
    cp: *mut f32,
) {
    let mut i = 0;
    // SAFETY: rows i.. of A and C inside the caller's extents.
    unsafe {
        let at = |i: usize| (ap.add(i * t.rsa), bp, cp.add(i * t.ldc));
        let row = |i: usize| TileNn {
            epi: t.epi.offset(i * t.ldc),
            ..*t
        };
        while i + 8 <= m {
            tile_nn::<8, V, ADAM>(&row(i), at(i));
            i += 8;
        }
        while i + 4 <= m {
            tile_nn::<4, V, ADAM>(&row(i), at(i));
            i += 4;
        }
        while i < m {
            tile_nn::<1, V, ADAM>(&row(i), at(i));
            i += 1;
        }
    }
}

#[derive(Clone, Copy)]
/// What the tiles of one column block share: k, strides, column masks, accumulate.
struct TileNn {
    k: usize,
    rsa: usize,
    csa: usize,
    ldb: usize,
    ldc: usize,
    masks: [__mmask16; 3],
    acc: bool,
    /// Where the finished tile goes.
    epi: Epi,
}

impl TileNn {
    /// The tiles of a block `w` ≤ 48 columns wide.
    fn block(
        k: usize,
        (rsa, csa, ldb, ldc): (usize, usize, usize, usize),
        w: usize,
        acc: bool,
        epi: Epi,
    ) -> Self {
        TileNn {
            k,
            rsa,
            csa,
            ldb,
            ldc,
            masks: [
                lanes(w),
                lanes(w.saturating_sub(16)),
                lanes(w.saturating_sub(32)),
            ],
            acc,
            epi,
        }
    }
}

/// What a finished tile of C does: stored (or added), or taken as the gradient of the
/// parameters at C's place, updated there by Adam with moments laid out like C.
#[derive(Clone, Copy)]
enum Epi {
    Store,
    /// The moments and the soft update's target (null: none) of the block, laid out like C,
    /// and the constants.
    Adam {
        m: *mut f32,
        v: *mut f32,
        t: *mut f32,
        k: *const EpiLanes,
    },
}

impl Epi {
    /// The same epilogue for the block `o` elements further on (as C's pointer moves).
    ///
    /// # Safety
    /// The moments (and target) extend at least as far as C does.
    unsafe fn offset(self, o: usize) -> Epi {
        match self {
            Epi::Store => Epi::Store,
            // SAFETY: as the caller guarantees.
            Epi::Adam { m, v, t, k } => unsafe {
                Epi::Adam {
                    m: m.add(o),
                    v: v.add(o),
                    t: if t.is_null() { t } else { t.add(o) },
                    k,
                }
            },
        }
    }
}

/// The fused epilogue's constants: Adam's, and the soft update's `T = τ · p + (1 − τ) · T`,
/// computed as `axpby` computes it.
struct EpiLanes {
    adam: Lanes16,
    tau: __m512,
    keep: __m512,
}

/// An R × 16V tile at `(A, B, C)` (lanes beyond the masks are neither loaded nor stored): R
/// broadcasts of A and V loads of B feed R·V FMAs per k, so 8 × 48 (24 accumulators) needs a
/// third fewer broadcasts per FMA than 8 × 32.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn tile_nn<const R: usize, const V: usize, const ADAM: bool>(
    t: &TileNn,
    (ap, bp, cp): (*const f32, *const f32, *mut f32),
) {
    let TileNn {
        k,
        rsa,
        csa,
        ldb,
        ldc,
        masks,
        acc,
        epi,
    } = *t;
    let mut c = [[_mm512_setzero_ps(); V]; R];
    // SAFETY: the caller's extents cover R rows of A, k rows of B and the masked columns.
    unsafe {
        for kk in 0..k {
            let mut b = [_mm512_setzero_ps(); V];
            for (v, bv) in b.iter_mut().enumerate() {
                *bv = _mm512_maskz_loadu_ps(masks[v], bp.add(kk * ldb + 16 * v));
            }
            for (r, row) in c.iter_mut().enumerate() {
                let a = _mm512_set1_ps(*ap.add(r * rsa + kk * csa));
                for (cv, bv) in row.iter_mut().zip(&b) {
                    *cv = _mm512_fmadd_ps(a, *bv, *cv);
                }
            }
        }
        if let (true, Epi::Adam { m, v, t, k }) = (ADAM, epi) {
            let k = &*k;
            // Full lanes only (the caller checked that n is a multiple of 16).
            // A row's V vectors at once (see `step16`).
            for (r, row) in c.iter().enumerate() {
                let at = |base: *mut f32| -> [*mut f32; V] {
                    std::array::from_fn(|j| base.add(r * ldc + 16 * j))
                };
                let p = step16(&k.adam, *row, at(cp), at(m), at(v));
                if !t.is_null() {
                    for (tp, p) in at(t).into_iter().zip(p) {
                        let old = _mm512_loadu_ps(tp);
                        let new =
                            _mm512_add_ps(_mm512_mul_ps(k.tau, p), _mm512_mul_ps(k.keep, old));
                        _mm512_storeu_ps(tp, new);
                    }
                }
            }
            return;
        }
        for (r, row) in c.iter_mut().enumerate() {
            let dst = cp.add(r * ldc);
            for (v, cv) in row.iter_mut().enumerate() {
                if acc {
                    *cv = _mm512_add_ps(*cv, _mm512_maskz_loadu_ps(masks[v], dst.add(16 * v)));
                }
                _mm512_mask_storeu_ps(dst.add(16 * v), masks[v], *cv);
            }
        }
    }
}

/// `C[m×n] (+)= A · Bᵀ`; same addressing and safety contract as [`super::small_gemm::gemm_nt`].
///
/// # Safety
/// The CPU must support AVX-512F; the pointers must address what the dimensions and strides reach.
#[target_feature(enable = "avx512f")]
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
    let mut i = 0;
    // SAFETY: each tile addresses rows i.. of A and C and rows j.. of B inside the caller's extents.
    unsafe {
        while i < m {
            let r = (m - i).min(8);
            let mut j = 0;
            while j < n {
                let c = (n - j).min(2);
                let (a, b, cc) = (ap.add(i * lda), bp.add(j * ldb), cp.add(i * ldc + j));
                if r == 8 && c == 2 {
                    tile_nt_full(k, a, lda, b, ldb, cc, ldc, acc);
                } else {
                    tile_nt_part(r, c, k, a, lda, b, ldb, cc, ldc, acc);
                }
                j += c;
            }
            i += r;
        }
    }
}

/// An 8 × 2 tile of dot products.
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
#[inline]
unsafe fn tile_nt_full(
    k: usize,
    ap: *const f32,
    lda: usize,
    bp: *const f32,
    ldb: usize,
    cp: *mut f32,
    ldc: usize,
    acc: bool,
) {
    let mut s = [_mm512_setzero_ps(); 16];
    // One chunk of 16 columns of k into the 16 dot products.
    let chunk = |s: &mut [__m512; 16], kk: usize, mk: __mmask16| {
        // SAFETY: 8 rows of A and 2 rows of B at columns kk.., lanes past k masked off.
        unsafe {
            let b0 = _mm512_maskz_loadu_ps(mk, bp.add(kk));
            let b1 = _mm512_maskz_loadu_ps(mk, bp.add(ldb + kk));
            for r in 0..8 {
                let a = _mm512_maskz_loadu_ps(mk, ap.add(r * lda + kk));
                s[2 * r] = _mm512_fmadd_ps(a, b0, s[2 * r]);
                s[2 * r + 1] = _mm512_fmadd_ps(a, b1, s[2 * r + 1]);
            }
        }
    };
    // Whole chunks with a constant mask (plain loads): working the mask out inside the loop put
    // a shift-compare-move chain in front of every chunk's loads, and the kernel ran 1.15× faster
    // at k = 256 without it. Only the tail chunk is masked, as before, so the sums are the same.
    let whole = k / 16 * 16;
    for kk in (0..whole).step_by(16) {
        chunk(&mut s, kk, 0xffff);
    }
    if whole < k {
        chunk(&mut s, whole, lanes(k - whole));
    }
    // SAFETY: the 16 outputs of the 8 × 2 tile at cp.
    unsafe {
        let mut out = [0f32; 16];
        _mm512_storeu_ps(out.as_mut_ptr(), reduce16(&s));
        // Lane L of the network's result holds the sum of s[L / 4 + 4 · (L % 4)].
        for (l, &v) in out.iter().enumerate() {
            let src = l / 4 + 4 * (l % 4);
            let dst = cp.add((src / 2) * ldc + src % 2);
            *dst = if acc { *dst + v } else { v };
        }
    }
}

/// A tile of at most 8 × 2 at the edges, with one horizontal sum per output.
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn tile_nt_part(
    r: usize,
    c: usize,
    k: usize,
    ap: *const f32,
    lda: usize,
    bp: *const f32,
    ldb: usize,
    cp: *mut f32,
    ldc: usize,
    acc: bool,
) {
    // SAFETY: r ≤ 8 rows of A, c ≤ 2 rows of B, k columns each.
    unsafe {
        for ri in 0..r {
            for ci in 0..c {
                let mut s = _mm512_setzero_ps();
                let mut kk = 0;
                while kk < k {
                    let mk = lanes(k - kk);
                    let a = _mm512_maskz_loadu_ps(mk, ap.add(ri * lda + kk));
                    let b = _mm512_maskz_loadu_ps(mk, bp.add(ci * ldb + kk));
                    s = _mm512_fmadd_ps(a, b, s);
                    kk += 16;
                }
                let v = _mm512_reduce_add_ps(s);
                let dst = cp.add(ri * ldc + ci);
                *dst = if acc { *dst + v } else { v };
            }
        }
    }
}

/// Folds sixteen registers into one: lane `L` of the result is the sum of the lanes of
/// `v[L / 4 + 4 · (L % 4)]`.
#[target_feature(enable = "avx512f")]
#[inline]
fn reduce16(v: &[__m512; 16]) -> __m512 {
    // 16 → 8: add 256-bit halves; w[p] holds v[2p] in 128-bit blocks 0–1 and v[2p+1] in 2–3.
    let mut w = [_mm512_setzero_ps(); 8];
    for p in 0..8 {
        let (a, b) = (v[2 * p], v[2 * p + 1]);
        let x = _mm512_shuffle_f32x4::<0b01_00_01_00>(a, b);
        let y = _mm512_shuffle_f32x4::<0b11_10_11_10>(a, b);
        w[p] = _mm512_add_ps(x, y);
    }
    // 8 → 4: add 128-bit blocks; z[q] holds v[4q + t] in block t.
    let mut z = [_mm512_setzero_ps(); 4];
    for q in 0..4 {
        let (a, b) = (w[2 * q], w[2 * q + 1]);
        let x = _mm512_shuffle_f32x4::<0b10_00_10_00>(a, b);
        let y = _mm512_shuffle_f32x4::<0b11_01_11_01>(a, b);
        z[q] = _mm512_add_ps(x, y);
    }
    // 4 → 2: pairs of floats within each block; block t of u[h] holds v[8h + t] (lanes 0–1)
    // and v[8h + 4 + t] (lanes 2–3).
    let mut u = [_mm512_setzero_ps(); 2];
    for h in 0..2 {
        let (a, b) = (z[2 * h], z[2 * h + 1]);
        let x = _mm512_shuffle_ps::<0b01_00_01_00>(a, b);
        let y = _mm512_shuffle_ps::<0b11_10_11_10>(a, b);
        u[h] = _mm512_add_ps(x, y);
    }
    // 2 → 1: block t holds the sums of v[t], v[4 + t], v[8 + t], v[12 + t].
    let x = _mm512_shuffle_ps::<0b10_00_10_00>(u[0], u[1]);
    let y = _mm512_shuffle_ps::<0b11_01_11_01>(u[0], u[1]);
    _mm512_add_ps(x, y)
}

/// `dst[c · ldd + i] = src[i · ld + c]` for a 16 × 16 block, in 64 shuffles (unpack, shuffle
/// within 128-bit blocks, then two rounds across them) instead of 256 scalar moves: the copy
/// that lets a batch-256 input gradient run on the broadcast kernel took ~3% of the step as
/// scalar code.
///
/// # Safety
/// The CPU must support AVX-512F; `src` addresses 16 rows of 16 floats at stride `ld`, `dst` 16
/// rows of 16 at stride `ldd`.
#[target_feature(enable = "avx512f")]
pub unsafe fn transpose16(src: *const f32, ld: usize, dst: *mut f32, ldd: usize) {
    // SAFETY: the 16 rows of 16 floats on each side, as the caller guarantees.
    unsafe {
        let r: [__m512; 16] = std::array::from_fn(|i| _mm512_loadu_ps(src.add(i * ld)));
        // Block L of t[2p] holds rows 2p, 2p + 1 at columns 4L, 4L + 1 (interleaved); t[2p + 1]
        // the same at 4L + 2, 4L + 3.
        let mut t = [_mm512_setzero_ps(); 16];
        for p in 0..8 {
            t[2 * p] = _mm512_unpacklo_ps(r[2 * p], r[2 * p + 1]);
            t[2 * p + 1] = _mm512_unpackhi_ps(r[2 * p], r[2 * p + 1]);
        }
        // Block L of u[4g + c] holds rows 4g..4g + 4 at column 4L + c.
        let mut u = [_mm512_setzero_ps(); 16];
        for g in 0..4 {
            let (a, b, c, d) = (t[4 * g], t[4 * g + 1], t[4 * g + 2], t[4 * g + 3]);
            u[4 * g] = _mm512_shuffle_ps::<0b01_00_01_00>(a, c);
            u[4 * g + 1] = _mm512_shuffle_ps::<0b11_10_11_10>(a, c);
            u[4 * g + 2] = _mm512_shuffle_ps::<0b01_00_01_00>(b, d);
            u[4 * g + 3] = _mm512_shuffle_ps::<0b11_10_11_10>(b, d);
        }
        // Output row 4L + c gathers block L of u[c], u[4 + c], u[8 + c], u[12 + c].
        for c in 0..4 {
            let v0 = _mm512_shuffle_f32x4::<0b01_00_01_00>(u[c], u[4 + c]);
            let v1 = _mm512_shuffle_f32x4::<0b11_10_11_10>(u[c], u[4 + c]);
            let v2 = _mm512_shuffle_f32x4::<0b01_00_01_00>(u[8 + c], u[12 + c]);
            let v3 = _mm512_shuffle_f32x4::<0b11_10_11_10>(u[8 + c], u[12 + c]);
            let rows = [
                _mm512_shuffle_f32x4::<0b10_00_10_00>(v0, v2),
                _mm512_shuffle_f32x4::<0b11_01_11_01>(v0, v2),
                _mm512_shuffle_f32x4::<0b10_00_10_00>(v1, v3),
                _mm512_shuffle_f32x4::<0b11_01_11_01>(v1, v3),
            ];
            for (l, row) in rows.into_iter().enumerate() {
                _mm512_storeu_ps(dst.add((4 * l + c) * ldd), row);
            }
        }
    }
}
