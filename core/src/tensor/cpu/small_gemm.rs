//! Register-blocked AVX2/FMA kernels for the thin products of small-batch training.
//!
//! At batch 8 every GEMM has one tiny dimension (m = 8 rows, or k = 8 in the weight gradient),
//! where a general sgemm spends more time packing its panels than multiplying. These kernels
//! skip packing: C is blocked 4 × 16 into eight ymm accumulators, A's elements are broadcast
//! straight from memory (any strides, so Aᵀ costs nothing) and B's rows are streamed from cache.
//! `A·Bᵀ` products (the input gradient) use a dot-product kernel instead. Remainders fall back
//! to scalar loops. All pointers address row-major blocks with the given leading dimensions, so
//! the caller can hand each thread a sub-block.

use std::arch::x86_64::*;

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
    let m4 = m / 4 * 4;
    let n16 = n / 16 * 16;
    // SAFETY (whole body): every offset is inside the extents the caller guarantees.
    unsafe {
        for i in (0..m4).step_by(4) {
            for j in (0..n16).step_by(16) {
                let mut c00 = _mm256_setzero_ps();
                let mut c01 = _mm256_setzero_ps();
                let mut c10 = _mm256_setzero_ps();
                let mut c11 = _mm256_setzero_ps();
                let mut c20 = _mm256_setzero_ps();
                let mut c21 = _mm256_setzero_ps();
                let mut c30 = _mm256_setzero_ps();
                let mut c31 = _mm256_setzero_ps();
                for kk in 0..k {
                    let b0 = _mm256_loadu_ps(bp.add(kk * ldb + j));
                    let b1 = _mm256_loadu_ps(bp.add(kk * ldb + j + 8));
                    let a0 = _mm256_broadcast_ss(&*ap.add(i * rsa + kk * csa));
                    c00 = _mm256_fmadd_ps(a0, b0, c00);
                    c01 = _mm256_fmadd_ps(a0, b1, c01);
                    let a1 = _mm256_broadcast_ss(&*ap.add((i + 1) * rsa + kk * csa));
                    c10 = _mm256_fmadd_ps(a1, b0, c10);
                    c11 = _mm256_fmadd_ps(a1, b1, c11);
                    let a2 = _mm256_broadcast_ss(&*ap.add((i + 2) * rsa + kk * csa));
                    c20 = _mm256_fmadd_ps(a2, b0, c20);
                    c21 = _mm256_fmadd_ps(a2, b1, c21);
                    let a3 = _mm256_broadcast_ss(&*ap.add((i + 3) * rsa + kk * csa));
                    c30 = _mm256_fmadd_ps(a3, b0, c30);
                    c31 = _mm256_fmadd_ps(a3, b1, c31);
                }
                let rows = [(c00, c01), (c10, c11), (c20, c21), (c30, c31)];
                for (r, (lo, hi)) in rows.into_iter().enumerate() {
                    let dst = cp.add((i + r) * ldc + j);
                    if acc {
                        _mm256_storeu_ps(dst, _mm256_add_ps(lo, _mm256_loadu_ps(dst)));
                        _mm256_storeu_ps(
                            dst.add(8),
                            _mm256_add_ps(hi, _mm256_loadu_ps(dst.add(8))),
                        );
                    } else {
                        _mm256_storeu_ps(dst, lo);
                        _mm256_storeu_ps(dst.add(8), hi);
                    }
                }
            }
        }
        // Remainders: rows m4..m over all columns, and columns n16..n over the blocked rows.
        for i in 0..m {
            let from = if i < m4 { n16 } else { 0 };
            for j in from..n {
                let mut s = 0f32;
                for kk in 0..k {
                    s = (*ap.add(i * rsa + kk * csa)).mul_add(*bp.add(kk * ldb + j), s);
                }
                let dst = cp.add(i * ldc + j);
                *dst = if acc { *dst + s } else { s };
            }
        }
    }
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
/// chunks of k, their horizontal sum, then the k tail in order. Tiles of 4 × 2 cover C, and its
/// last odd column and last rows go through smaller tiles of the same sums. A part of a split
/// product may start at an odd column (the cut of a stack of 3 critics with 18 inputs falls in
/// the middle of the second), and with that column summed by a scalar loop instead, agent 0 of
/// a stack trained differently from its lone run.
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
    let (m4, n2) = (m / 4 * 4, n / 2 * 2);
    // SAFETY: every tile lies inside the m × n block the caller guarantees.
    unsafe {
        for i in (0..m4).step_by(4) {
            for j in (0..n2).step_by(2) {
                t.tile::<4, 2>(i, j);
            }
            if n2 < n {
                t.tile::<4, 1>(i, n2);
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
            cp,
            ldc,
            acc,
        } = *self;
        let k8 = k / 8 * 8;
        // SAFETY: rows i..i + R of A and C, rows j..j + C of B, as the caller guarantees.
        unsafe {
            let mut s = [[_mm256_setzero_ps(); C]; R];
            for kk in (0..k8).step_by(8) {
                let b: [__m256; C] =
                    std::array::from_fn(|c| _mm256_loadu_ps(bp.add((j + c) * ldb + kk)));
                for (r, row) in s.iter_mut().enumerate() {
                    let av = _mm256_loadu_ps(ap.add((i + r) * lda + kk));
                    for (sc, bc) in row.iter_mut().zip(&b) {
                        *sc = _mm256_fmadd_ps(av, *bc, *sc);
                    }
                }
            }
            for (r, row) in s.iter().enumerate() {
                for (c, sc) in row.iter().enumerate() {
                    let (ii, jj) = (i + r, j + c);
                    let mut v = 0f32;
                    for kk in k8..k {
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
