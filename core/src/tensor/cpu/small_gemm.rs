//! Register-blocked AVX2/FMA kernels for the thin products of small-batch training.
//!
//! At batch 8 every GEMM has one tiny dimension (m = 8 rows, or k = 8 in the weight gradient),
//! where a general sgemm spends more time packing its panels than multiplying. These kernels
//! skip packing: C is blocked 4 × 16 into eight ymm accumulators, A's elements are broadcast
//! straight from memory (any strides, so Aᵀ costs nothing) and B's rows are streamed from cache.
//! `C·Bᵀ` products (the input gradient) use a dot-product kernel instead. Remainders fall back
//! to scalar loops.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// Whether the kernels can run on this CPU (checked once per call site by the caller).
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `C[m×n] (+)= A · B` with A addressed as `a[i·rsa + kk·csa]` and B row-major `k × n`.
///
/// # Safety
/// The CPU must support AVX2 and FMA ([`available`]); `a`, `b`, `c` must hold the elements the
/// dimensions and strides address.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub unsafe fn gemm_nn(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &[f32],
    c: &mut [f32],
    acc: bool,
) {
    let ap = a.as_ptr();
    let bp = b.as_ptr();
    let cp = c.as_mut_ptr();
    let m4 = m / 4 * 4;
    let n16 = n / 16 * 16;
    // SAFETY (whole block): every pointer offset below is < the addressed extent of its slice,
    // which the caller guarantees.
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
                    let b0 = _mm256_loadu_ps(bp.add(kk * n + j));
                    let b1 = _mm256_loadu_ps(bp.add(kk * n + j + 8));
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
                    let dst = cp.add((i + r) * n + j);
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
    }
    // Remainders: rows m4..m over all columns, and columns n16..n over the blocked rows.
    let scalar = |i: usize, j: usize, c: &mut [f32]| {
        let mut s = 0f32;
        for kk in 0..k {
            s = a[i * rsa + kk * csa].mul_add(b[kk * n + j], s);
        }
        let dst = &mut c[i * n + j];
        *dst = if acc { *dst + s } else { s };
    };
    for i in m4..m {
        for j in 0..n {
            scalar(i, j, c);
        }
    }
    for i in 0..m4 {
        for j in n16..n {
            scalar(i, j, c);
        }
    }
}

/// Horizontal sum of a ymm register.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn hsum(v: __m256) -> f32 {
    let lo = _mm256_castps256_ps128(v);
    let hi = _mm256_extractf128_ps(v, 1);
    let s = _mm_add_ps(lo, hi);
    let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    let s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 1));
    _mm_cvtss_f32(s)
}

/// `C[m×n] (+)= A · Bᵀ` with A row-major `m × k` and B row-major `n × k` (dot products along k).
///
/// # Safety
/// As [`gemm_nn`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub unsafe fn gemm_nt(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    b: &[f32],
    c: &mut [f32],
    acc: bool,
) {
    let ap = a.as_ptr();
    let bp = b.as_ptr();
    let k8 = k / 8 * 8;
    let m4 = m / 4 * 4;
    let n2 = n / 2 * 2;
    let tail = |i: usize, j: usize, from: usize| {
        let mut s = 0f32;
        for kk in from..k {
            s = a[i * k + kk].mul_add(b[j * k + kk], s);
        }
        s
    };
    let put = |c: &mut [f32], i: usize, j: usize, s: f32| {
        let dst = &mut c[i * n + j];
        *dst = if acc { *dst + s } else { s };
    };
    // SAFETY: offsets stay below m·k for A and n·k for B, which the caller guarantees.
    unsafe {
        for i in (0..m4).step_by(4) {
            for j in (0..n2).step_by(2) {
                let mut s = [_mm256_setzero_ps(); 8];
                for kk in (0..k8).step_by(8) {
                    let b0 = _mm256_loadu_ps(bp.add(j * k + kk));
                    let b1 = _mm256_loadu_ps(bp.add((j + 1) * k + kk));
                    for r in 0..4 {
                        let av = _mm256_loadu_ps(ap.add((i + r) * k + kk));
                        s[2 * r] = _mm256_fmadd_ps(av, b0, s[2 * r]);
                        s[2 * r + 1] = _mm256_fmadd_ps(av, b1, s[2 * r + 1]);
                    }
                }
                for r in 0..4 {
                    let v0 = hsum(s[2 * r]) + tail(i + r, j, k8);
                    let v1 = hsum(s[2 * r + 1]) + tail(i + r, j + 1, k8);
                    put(c, i + r, j, v0);
                    put(c, i + r, j + 1, v1);
                }
            }
        }
    }
    for i in 0..m {
        let js: Box<dyn Iterator<Item = usize>> = if i < m4 {
            Box::new(n2..n)
        } else {
            Box::new(0..n)
        };
        for j in js {
            let s = tail(i, j, 0);
            put(c, i, j, s);
        }
    }
}
