//! Batched sgemm over stacked groups, through `matrixmultiply` (packing, AVX2/FMA kernels,
//! threads for large products).

use crate::tensor::backend::MatMul;

/// Products whose smallest dimension is at most this go to the unpacked kernels.
#[cfg(target_arch = "x86_64")]
const SMALL: usize = 32;

pub fn batched(mm: &MatMul, a: &[f32], b: &[f32], c: &mut [f32]) {
    let (m, n, k) = (mm.m, mm.n, mm.k);
    let (a_sz, b_sz, c_sz) = (m * k, k * n, m * n);
    assert!(
        a.len() >= mm.batch.div_ceil(mm.a_div) * a_sz,
        "matmul: A too short"
    );
    assert!(
        b.len() >= mm.batch.div_ceil(mm.b_div) * b_sz,
        "matmul: B too short"
    );
    assert!(c.len() >= mm.batch * c_sz, "matmul: C too short");
    // Row-major op(A) is m × k: stored as m × k (rs = k, cs = 1) or, transposed, as k × m.
    let (rsa, csa) = if mm.a_t {
        (1, m as isize)
    } else {
        (k as isize, 1)
    };
    let (rsb, csb) = if mm.b_t {
        (1, k as isize)
    } else {
        (n as isize, 1)
    };
    let beta = if mm.accumulate { 1.0 } else { 0.0 };
    #[cfg(target_arch = "x86_64")]
    let small = m.min(k) <= SMALL && super::small_gemm::available();
    for g in 0..mm.batch {
        let ap = &a[(g / mm.a_div) * a_sz..][..a_sz];
        let bp = &b[(g / mm.b_div) * b_sz..][..b_sz];
        let cp = &mut c[g * c_sz..][..c_sz];
        #[cfg(target_arch = "x86_64")]
        if small {
            // SAFETY: `available()` checked AVX2/FMA; the slices hold the addressed elements.
            unsafe {
                match (mm.a_t, mm.b_t) {
                    (false, false) => {
                        super::small_gemm::gemm_nn(m, n, k, ap, k, 1, bp, cp, mm.accumulate)
                    }
                    (true, false) => {
                        super::small_gemm::gemm_nn(m, n, k, ap, 1, m, bp, cp, mm.accumulate)
                    }
                    (false, true) => super::small_gemm::gemm_nt(m, n, k, ap, bp, cp, mm.accumulate),
                    (true, true) => small_fallback(mm, ap, bp, cp),
                }
            }
            continue;
        }
        // SAFETY: the slices above hold exactly the m×k, k×n and m×n elements the strides address.
        unsafe {
            matrixmultiply::sgemm(
                m,
                k,
                n,
                1.0,
                ap.as_ptr(),
                rsa,
                csa,
                bp.as_ptr(),
                rsb,
                csb,
                beta,
                cp.as_mut_ptr(),
                n as isize,
                1,
            );
        }
    }
}

/// The one layout the unpacked kernels do not cover (unused by training); plain sgemm.
#[cfg(target_arch = "x86_64")]
fn small_fallback(mm: &MatMul, a: &[f32], b: &[f32], c: &mut [f32]) {
    let one = MatMul {
        batch: 1,
        a_div: 1,
        b_div: 1,
        ..*mm
    };
    let (m, n, k) = (mm.m, mm.n, mm.k);
    // SAFETY: single group, slices sized by the caller.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            1,
            m as isize,
            b.as_ptr(),
            1,
            k as isize,
            if one.accumulate { 1.0 } else { 0.0 },
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}
