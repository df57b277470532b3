//! Adam with `torch.optim.Adam`'s semantics (amsgrad = False, no weight decay):
//!
//! ```text
//! m = β1 m + (1 − β1) g;   v = β2 v + (1 − β2) g²
//! p −= lr / (1 − β1^t) · m / (sqrt(v) / sqrt(1 − β2^t) + eps)
//! ```
//!
//! Written as torch's single-tensor path, Adam is bound by the divider, not by memory: a square
//! root and two divisions per element cost ~11 cycles per 8 lanes on these cores, which made the
//! optimiser a quarter of a batch-8 training step. The SIMD paths below keep the formula and
//! take the division as a reciprocal from the hardware estimate refined by one Newton step, so it
//! runs on the FMA units (relative error ≈ 1e-7, a few ulp of the update; the scalar path is
//! exact). The AVX-512 path takes the square root the same way (`v · rsqrt(v)`, refined); the
//! AVX2 path takes the exact `vsqrtps`, whose latency is its cost there, and reorders the rest
//! to shorten each vector's chain (see `step8`). One binary on one CPU gives the same bits every
//! run, which is what `--resume` needs.
//!
//! Moments below 1e-30 are flushed to zero: a dead unit's m decays by 0.9 a step into subnormal
//! floats within a few hundred steps, which cost ~100 cycles each on x86 (Adam took 70% of a
//! batch-8 step), while their effect on p is below 1e-22·lr.

use super::simd::Simd;
use crate::tensor::backend::AdamStep;

/// Flush threshold for the moments (see the module docs).
const TINY: f32 = 1e-30;

/// One step's constants: `β1, β2, eps, lr / (1 − β1^t), 1 / sqrt(1 − β2^t)`. Taken once for a
/// whole update and handed to every block of it ([`adam_with`]): the two `powi` calls, a loop
/// over the bits of t, were 2.6% of a batch-8 step when each 2,048-element block of a fused
/// weight-gradient update took them again.
#[derive(Clone, Copy, Debug)]
pub struct Consts {
    b1: f32,
    b2: f32,
    eps: f32,
    step: f32,
    inv_bc2: f32,
}

impl Consts {
    pub fn of(st: &AdamStep) -> Self {
        let bc1 = 1.0 - st.beta1.powi(st.t as i32);
        let bc2_sqrt = (1.0 - st.beta2.powi(st.t as i32)).sqrt();
        Consts {
            b1: st.beta1,
            b2: st.beta2,
            eps: st.eps,
            step: st.lr / bc1,
            inv_bc2: 1.0 / bc2_sqrt,
        }
    }
}

/// Adam over flat buffers. With SIMD, a tail shorter than one vector goes through the same
/// vector code in a zero-padded block rather than through the exact scalar path: an element's
/// update then does not depend on where it sits in the buffer, so the last layers' biases
/// (`K · M` and `K · A` values in a stack of K agents) train in a stack as in a lone run. The
/// scalar path runs alone at `Simd::Scalar`.
pub fn adam(simd: Simd, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], st: &AdamStep) {
    adam_with(simd, p, g, m, v, &Consts::of(st));
}

/// [`adam`] with the step's constants already taken.
pub fn adam_with(simd: Simd, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], st: &Consts) {
    let n = p.len().min(g.len()).min(m.len()).min(v.len());
    #[cfg(not(target_arch = "x86_64"))]
    let done = {
        let _ = simd;
        0
    };
    #[cfg(target_arch = "x86_64")]
    let done = {
        let run = |p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]| {
            // SAFETY: `simd` is capped at the detected level; four slices of one length.
            unsafe {
                match simd {
                    Simd::Avx512 => adam_avx512(p, g, m, v, st),
                    Simd::Avx2 => adam_avx2(p, g, m, v, st),
                    Simd::Scalar => 0,
                }
            }
        };
        let done = run(&mut p[..n], &g[..n], &mut m[..n], &mut v[..n]);
        let rest = n - done;
        if rest > 0 && simd != Simd::Scalar {
            // Zero lanes stay zero (g = m = v = 0 gives no update), whatever p holds.
            let mut blk = [[0f32; 16]; 4];
            blk[0][..rest].copy_from_slice(&p[done..n]);
            blk[1][..rest].copy_from_slice(&g[done..n]);
            blk[2][..rest].copy_from_slice(&m[done..n]);
            blk[3][..rest].copy_from_slice(&v[done..n]);
            let [bp, bg, bm, bv] = &mut blk;
            run(bp, bg, bm, bv);
            p[done..n].copy_from_slice(&blk[0][..rest]);
            m[done..n].copy_from_slice(&blk[2][..rest]);
            v[done..n].copy_from_slice(&blk[3][..rest]);
            n
        } else {
            done
        }
    };
    adam_scalar(
        &mut p[done..n],
        &g[done..n],
        &mut m[done..n],
        &mut v[done..n],
        st,
    );
}

/// The exact path (torch's operation order), for `Simd::Scalar` and targets without SIMD.
fn adam_scalar(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], st: &Consts) {
    let Consts {
        b1,
        b2,
        eps,
        step,
        inv_bc2,
    } = *st;
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        let mn = b1 * *m + (1.0 - b1) * g;
        let vn = b2 * *v + (1.0 - b2) * g * g;
        *m = if mn.abs() < TINY { 0.0 } else { mn };
        *v = if vn < TINY { 0.0 } else { vn };
        let denom = v.sqrt() * inv_bc2 + eps;
        *p -= step * *m / denom;
    }
}

/// Adam's per-step constants in AVX-512 registers, shared by the flat update below and the one
/// fused into the weight-gradient product (`small_gemm512::gemm_nn_adam`): both run
/// [`step16`], so a fused update gives the same bits as a stored gradient and a flat pass.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
pub struct Lanes16 {
    b1: std::arch::x86_64::__m512,
    c1: std::arch::x86_64::__m512,
    b2: std::arch::x86_64::__m512,
    c2: std::arch::x86_64::__m512,
    tiny: std::arch::x86_64::__m512,
    eps: std::arch::x86_64::__m512,
    step: std::arch::x86_64::__m512,
    inv_bc2: std::arch::x86_64::__m512,
}

#[cfg(target_arch = "x86_64")]
impl Lanes16 {
    /// # Safety
    /// The CPU must support AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn new(st: &Consts) -> Self {
        use std::arch::x86_64::*;
        let Consts { b1, b2, .. } = *st;
        Lanes16 {
            b1: _mm512_set1_ps(b1),
            c1: _mm512_set1_ps(1.0 - b1),
            b2: _mm512_set1_ps(b2),
            c2: _mm512_set1_ps(1.0 - b2),
            tiny: _mm512_set1_ps(TINY),
            eps: _mm512_set1_ps(st.eps),
            step: _mm512_set1_ps(st.step),
            inv_bc2: _mm512_set1_ps(st.inv_bc2),
        }
    }
}

/// One Adam update of `N` vectors of 16 parameters (`pp[i]`, moments at `mp[i]`, `vp[i]`) from
/// the gradients `gv`; returns the new parameters. Each operation is applied to all `N` vectors
/// before the next, so that `N` independent chains of ~20 dependent operations (two hardware
/// estimates among them) are interleaved in program order: one vector's chain alone fills the
/// FP scheduler with operations waiting on their inputs, while `N` of them side by side keep the
/// units busy. Every lane gets the same operations in the same order whatever `N` is, so the
/// bits are those of one vector at a time.
///
/// # Safety
/// The CPU must support AVX-512F; each pointer addresses 16 floats.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub unsafe fn step16<const N: usize>(
    k: &Lanes16,
    gv: [std::arch::x86_64::__m512; N],
    pp: [*mut f32; N],
    mp: [*mut f32; N],
    vp: [*mut f32; N],
) -> [std::arch::x86_64::__m512; N] {
    use std::arch::x86_64::*;
    let half = _mm512_set1_ps(0.5);
    let two = _mm512_set1_ps(2.0);
    let sign = _mm512_set1_epi32(0x7fff_ffff);
    let each = |f: &mut dyn FnMut(usize) -> __m512| -> [__m512; N] { std::array::from_fn(f) };
    // SAFETY: 16 floats at each pointer.
    unsafe {
        let mn = each(&mut |i| {
            _mm512_fmadd_ps(k.b1, _mm512_loadu_ps(mp[i]), _mm512_mul_ps(k.c1, gv[i]))
        });
        let vn = each(&mut |i| {
            _mm512_fmadd_ps(
                k.b2,
                _mm512_loadu_ps(vp[i]),
                _mm512_mul_ps(_mm512_mul_ps(k.c2, gv[i]), gv[i]),
            )
        });
        let mn = each(&mut |i| {
            let m_abs = _mm512_castsi512_ps(_mm512_and_si512(_mm512_castps_si512(mn[i]), sign));
            _mm512_maskz_mov_ps(_mm512_cmp_ps_mask::<_CMP_GE_OQ>(m_abs, k.tiny), mn[i])
        });
        let live: [__mmask16; N] =
            std::array::from_fn(|i| _mm512_cmp_ps_mask::<_CMP_GE_OQ>(vn[i], k.tiny));
        let vn = each(&mut |i| _mm512_maskz_mov_ps(live[i], vn[i]));
        for i in 0..N {
            _mm512_storeu_ps(mp[i], mn[i]);
            _mm512_storeu_ps(vp[i], vn[i]);
        }
        // sqrt(v) from r = rsqrt(v) (zero where v = 0) and one Newton step taken on the root
        // itself: s = v r, s ← s + s (0.5 − s r / 2), which is v · r (1.5 − 0.5 v r²).
        let r = each(&mut |i| _mm512_maskz_rsqrt14_ps(live[i], vn[i]));
        let s0 = each(&mut |i| _mm512_mul_ps(vn[i], r[i]));
        let hr = each(&mut |i| _mm512_mul_ps(half, r[i]));
        let s = each(&mut |i| _mm512_fmadd_ps(s0[i], _mm512_fnmadd_ps(s0[i], hr[i], half), s0[i]));
        // 1 / denom by the estimate and one Newton step, q ← q (2 − d q).
        let denom = each(&mut |i| _mm512_fmadd_ps(s[i], k.inv_bc2, k.eps));
        let q = each(&mut |i| _mm512_rcp14_ps(denom[i]));
        let q = each(&mut |i| _mm512_mul_ps(q[i], _mm512_fnmadd_ps(denom[i], q[i], two)));
        let upd = each(&mut |i| _mm512_mul_ps(_mm512_mul_ps(k.step, mn[i]), q[i]));
        let p = each(&mut |i| _mm512_sub_ps(_mm512_loadu_ps(pp[i]), upd[i]));
        for i in 0..N {
            _mm512_storeu_ps(pp[i], p[i]);
        }
        p
    }
}

/// 16 lanes at a time; returns how many elements it did (a multiple of 16).
///
/// # Safety
/// The CPU must support AVX-512F; all four slices have the same length.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn adam_avx512(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    st: &Consts,
) -> usize {
    use std::arch::x86_64::*;
    let n = p.len() / 16 * 16;
    let (pp, gp, mp, vp) = (p.as_mut_ptr(), g.as_ptr(), m.as_mut_ptr(), v.as_mut_ptr());
    /// Vectors interleaved per call (see `step16`).
    const N: usize = 4;
    // SAFETY: every vector starts at i + 16 j with i + 16 (j + 1) <= n <= the length of every
    // slice; AVX-512F as the caller guarantees.
    unsafe {
        let k = Lanes16::new(st);
        let at = |base: *mut f32, i: usize| -> [*mut f32; N] {
            std::array::from_fn(|j| base.add(i + 16 * j))
        };
        let mut i = 0;
        while i + 16 * N <= n {
            let gv = std::array::from_fn(|j| _mm512_loadu_ps(gp.add(i + 16 * j)));
            step16::<N>(&k, gv, at(pp, i), at(mp, i), at(vp, i));
            i += 16 * N;
        }
        while i < n {
            step16(
                &k,
                [_mm512_loadu_ps(gp.add(i))],
                [pp.add(i)],
                [mp.add(i)],
                [vp.add(i)],
            );
            i += 16;
        }
    }
    n
}

/// Adam's per-step constants in AVX2 registers, for [`step8`].
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Lanes8 {
    c1: std::arch::x86_64::__m256,
    c2: std::arch::x86_64::__m256,
    tiny: std::arch::x86_64::__m256,
    /// `eps · sqrt(1 − β2^t)`: the root's bias correction moved out of the denominator.
    eps_s: std::arch::x86_64::__m256,
    /// `lr · sqrt(1 − β2^t) / (1 − β1^t)`.
    step_s: std::arch::x86_64::__m256,
}

#[cfg(target_arch = "x86_64")]
impl Lanes8 {
    /// # Safety
    /// The CPU must support AVX2.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn new(st: &Consts) -> Self {
        use std::arch::x86_64::*;
        let Consts { b1, b2, .. } = *st;
        Lanes8 {
            c1: _mm256_set1_ps(1.0 - b1),
            c2: _mm256_set1_ps(1.0 - b2),
            tiny: _mm256_set1_ps(TINY),
            eps_s: _mm256_set1_ps(st.eps / st.inv_bc2),
            step_s: _mm256_set1_ps(st.step / st.inv_bc2),
        }
    }
}

/// One Adam update of `N` vectors of 8 parameters starting at element `i`, each operation
/// applied to all `N` before the next. Every lane gets the same operations in the same order
/// whatever `N` is, so the bits are those of one vector at a time.
///
/// On a Zen 3 this loop was bound by its chain's latency, not by a unit or by memory: with L1
/// data, dropping the root from a first version of this kernel made the loop 0.78× as long, the
/// flush masks 0.86× and the Newton step 0.90×, while four vectors a call beat two and eight.
/// A vector's chain of ~45 cycles fills the FP scheduler with operations waiting for their
/// inputs, which leaves room for only about four vectors in flight. So the chain is made short:
/// - the root is `vsqrtps` (exact, 14 cycles, on the divider beside the FMA pipes) of v as
///   computed, before the flush: a v under 1e-30 has a root under 1e-15, against an `eps_s`
///   of at least 3e-10 (eps·sqrt(1 − β2) at t = 1), so the flush would change the denominator
///   by under 3e-6 of it, and only where v, and so the update, is that small;
/// - the root's bias correction is moved into the constants (`eps_s`, `step_s`), so the
///   denominator is one add;
/// - the moments are updated as `m + (1 − β1)(g − m)` (torch's `lerp`) and
///   `v + (1 − β2)(g² − v)`;
/// - the step factor meets q while the Newton term `2 − d·q` is formed, and the last product is
///   fused into the subtraction from p.
///
/// Measured on one Zen 3 core, with L1 data: 7.5 cycles a vector, against 9.6 for the kernel
/// before (an rsqrt estimate and a Newton step for the root, then
/// `fma(s, 1/sqrt(1 − β2^t), eps)`). In a batch-8 step's fused critic updates: 0.31–0.33 and
/// 0.37–0.39 ns a parameter (plain, with the soft update), against 0.37–0.42 and 0.43–0.49
/// (three profiled runs of each build in turns).
///
/// # Safety
/// The CPU must support AVX2 and FMA; `i + 8 N` is within every slice's length.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn step8<const N: usize>(
    k: &Lanes8,
    (pp, gp, mp, vp): (*mut f32, *const f32, *mut f32, *mut f32),
    i: usize,
) {
    use std::arch::x86_64::*;
    let two = _mm256_set1_ps(2.0);
    let sign = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
    let at = |j: usize| i + 8 * j;
    // SAFETY: 8 N floats from i in every slice, as the caller guarantees.
    unsafe {
        let g: [__m256; N] = std::array::from_fn(|j| _mm256_loadu_ps(gp.add(at(j))));
        let mn: [__m256; N] = std::array::from_fn(|j| {
            let m = _mm256_loadu_ps(mp.add(at(j)));
            _mm256_fmadd_ps(k.c1, _mm256_sub_ps(g[j], m), m)
        });
        let vn: [__m256; N] = std::array::from_fn(|j| {
            let v = _mm256_loadu_ps(vp.add(at(j)));
            _mm256_fmadd_ps(k.c2, _mm256_fmsub_ps(g[j], g[j], v), v)
        });
        // Keep where |m| ≥ tiny (andnot of the "small" mask), and v where v ≥ tiny.
        let mn: [__m256; N] = std::array::from_fn(|j| {
            let small = _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(mn[j], sign), k.tiny);
            _mm256_andnot_ps(small, mn[j])
        });
        let vraw = vn;
        let vn: [__m256; N] = std::array::from_fn(|j| {
            _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(vn[j], k.tiny), vn[j])
        });
        for j in 0..N {
            _mm256_storeu_ps(mp.add(at(j)), mn[j]);
            _mm256_storeu_ps(vp.add(at(j)), vn[j]);
        }
        // The root of v before the flush (see above: the difference is under 3e-6 of the
        // denominator, only where v < 1e-30), so the root's 14 cycles do not wait for it.
        let denom: [__m256; N] =
            std::array::from_fn(|j| _mm256_add_ps(_mm256_sqrt_ps(vraw[j]), k.eps_s));
        // The reciprocal q from the hardware estimate (12 bits) and one Newton step (~22):
        // p − s·m·q·(2 − d·q), the step's factor taken with q while the Newton term is formed
        // and the last product fused into the subtraction.
        let q: [__m256; N] = std::array::from_fn(|j| _mm256_rcp_ps(denom[j]));
        let sq: [__m256; N] =
            std::array::from_fn(|j| _mm256_mul_ps(_mm256_mul_ps(k.step_s, mn[j]), q[j]));
        let e: [__m256; N] = std::array::from_fn(|j| _mm256_fnmadd_ps(denom[j], q[j], two));
        for j in 0..N {
            let p = pp.add(at(j));
            _mm256_storeu_ps(p, _mm256_fnmadd_ps(sq[j], e[j], _mm256_loadu_ps(p)));
        }
    }
}

/// 8 lanes at a time, [`step8`] four vectors at once; returns how many elements it did (a
/// multiple of 8).
///
/// # Safety
/// The CPU must support AVX2 and FMA; all four slices have the same length.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn adam_avx2(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], st: &Consts) -> usize {
    /// Vectors interleaved per call (see `step8`).
    const N: usize = 4;
    let n = p.len() / 8 * 8;
    let ptrs = (p.as_mut_ptr(), g.as_ptr(), m.as_mut_ptr(), v.as_mut_ptr());
    // SAFETY: every call covers elements below n <= the length of every slice; AVX2 and FMA as
    // the caller guarantees.
    unsafe {
        let k = Lanes8::new(st);
        let mut i = 0;
        while i + 8 * N <= n {
            step8::<N>(&k, ptrs, i);
            i += 8 * N;
        }
        while i < n {
            step8::<1>(&k, ptrs, i);
            i += 8;
        }
    }
    n
}
