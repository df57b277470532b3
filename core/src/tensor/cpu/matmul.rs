//! Batched sgemm over stacked groups, split in two parts for the two-thread [`Pool`].
//!
//! The split follows the *weight rows*: in the forward pass `H = X·W` (B's rows), in the weight
//! gradient `gW = Xᵀ·dY` (C's rows) and in the input gradient `dX = dY·Wᵀ` (B's rows, C's
//! columns), row `i` of a stacked `[G, in, out]` weight always goes to the same part, and that part
//! is the half of the flat buffer that Adam and the soft update give the same thread. So at batch
//! 8, where every product is a pass over a weight, each core keeps reading and writing its own half
//! of every weight, gradient and moment, and only the small activations cross between cores. Every
//! group's thin forward product is summed over two halves of k (the second into a scratch buffer,
//! added after), so the cut between the cores falls between halves and no sum depends on the
//! number of groups. Large-batch forward products split C's rows instead.
//!
//! With AVX-512 every product goes to the unpacked kernels (at batch 256 they run about twice as
//! fast as `matrixmultiply`'s packed AVX2 sgemm on one core); with AVX2 only thin products do,
//! and the rest go to `matrixmultiply`, as they do on other targets (wasm32).

use super::buf::CpuBuf;
use super::elementwise;
use super::pool::{Pool, SendPtr};
use super::simd::Simd;
use crate::tensor::backend::{Act, MatMul};

/// With AVX2, sub-products whose smallest dimension is at most this go to the unpacked kernels.
#[cfg(target_arch = "x86_64")]
const SMALL: usize = 32;
/// Products below this many FLOPs are not worth a hand-off to the worker (both parts run here).
const PARALLEL_FLOPS: u64 = 40_000;
/// Forward products with at least this many rows split C's rows rather than k.
const ROW_SPLIT: usize = 64;

/// `A·Bᵀ` sub-products with at least this many rows run on a transposed copy of B (AVX-512).
#[cfg(target_arch = "x86_64")]
const TRANSPOSE_M: usize = 64;

#[cfg(target_arch = "x86_64")]
thread_local! {
    /// Each thread's transposed copy of B (grown once to the largest block, then reused).
    static TRANSPOSED: std::cell::RefCell<CpuBuf> = const { std::cell::RefCell::new(CpuBuf::new()) };
}

/// `out[kk·n + j] = b[j·ld + kk]` for j < n, kk < k, in 16 × 16 blocks.
///
/// # Safety
/// `b` addresses n rows of k elements with stride `ld`; the CPU supports AVX-512F.
#[cfg(target_arch = "x86_64")]
unsafe fn transpose(b: *const f32, ld: usize, n: usize, k: usize, out: &mut CpuBuf) {
    out.make_room(n * k);
    for j0 in (0..n).step_by(16) {
        for k0 in (0..k).step_by(16) {
            if j0 + 16 <= n && k0 + 16 <= k {
                // SAFETY: rows j0..j0 + 16, columns k0..k0 + 16 of b (as the caller
                // guarantees) and of out (room made above); this path runs under AVX-512 only.
                unsafe {
                    super::small_gemm512::transpose16(
                        b.add(j0 * ld + k0),
                        ld,
                        out.as_mut_ptr().add(k0 * n + j0),
                        n,
                    );
                }
                continue;
            }
            for j in j0..(j0 + 16).min(n) {
                for kk in k0..(k0 + 16).min(k) {
                    // SAFETY: j < n, kk < k.
                    out[kk * n + j] = unsafe { *b.add(j * ld + kk) };
                }
            }
        }
    }
}

/// One sub-product `C (+)= op(A) · op(B)` with explicit strides (C's columns are contiguous).
#[derive(Clone, Copy)]
struct Sub {
    m: usize,
    n: usize,
    k: usize,
    a: *const f32,
    rsa: usize,
    csa: usize,
    b: *const f32,
    rsb: usize,
    csb: usize,
    c: *mut f32,
    ldc: usize,
    acc: bool,
}

/// Runs one sub-product with the fastest kernel for its shape.
///
/// # Safety
/// The pointers address the elements the dimensions and strides reach; C is not aliased.
unsafe fn run_sub(simd: Simd, s: &Sub) {
    if s.m == 0 || s.n == 0 {
        return;
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = simd;
    #[cfg(target_arch = "x86_64")]
    if s.m.min(s.k) <= SMALL || simd == Simd::Avx512 {
        // SAFETY: `simd` is capped at the detected level; extents as the caller guarantees.
        unsafe {
            if s.csb == 1 {
                if simd == Simd::Avx512 {
                    return super::small_gemm512::gemm_nn(
                        s.m, s.n, s.k, s.a, s.rsa, s.csa, s.b, s.rsb, s.c, s.ldc, s.acc,
                    );
                }
                if simd == Simd::Avx2 {
                    return super::small_gemm::gemm_nn(
                        s.m, s.n, s.k, s.a, s.rsa, s.csa, s.b, s.rsb, s.c, s.ldc, s.acc,
                    );
                }
            } else if s.rsb == 1 && simd == Simd::Avx512 && (s.m >= TRANSPOSE_M || s.k == 1) {
                // Many rows of A against Bᵀ: the broadcast kernel on a transposed copy of B
                // beats the dot-product kernel by far more than the copy costs. So does k = 1
                // (the input gradient of a 1-wide output layer, an outer product), where the
                // dot-product kernel spends a 16-way reduction on every single product; both
                // kernels round each product once there, so the bits are the same.
                return TRANSPOSED.with(|t| {
                    let mut t = t.borrow_mut();
                    transpose(s.b, s.csb, s.n, s.k, &mut t);
                    super::small_gemm512::gemm_nn(
                        s.m,
                        s.n,
                        s.k,
                        s.a,
                        s.rsa,
                        s.csa,
                        t.as_ptr(),
                        s.n,
                        s.c,
                        s.ldc,
                        s.acc,
                    )
                });
            } else if s.rsb == 1 && s.csa == 1 {
                if simd == Simd::Avx512 {
                    return super::small_gemm512::gemm_nt(
                        s.m, s.n, s.k, s.a, s.rsa, s.b, s.csb, s.c, s.ldc, s.acc,
                    );
                }
                if simd == Simd::Avx2 {
                    return super::small_gemm::gemm_nt(
                        s.m, s.n, s.k, s.a, s.rsa, s.b, s.csb, s.c, s.ldc, s.acc,
                    );
                }
            }
        }
    }
    if s.k == 0 {
        if !s.acc {
            for i in 0..s.m {
                // SAFETY: row i of C, n elements.
                unsafe { std::slice::from_raw_parts_mut(s.c.add(i * s.ldc), s.n).fill(0.0) };
            }
        }
        return;
    }
    // SAFETY: as above; matrixmultiply reads only the addressed elements.
    unsafe {
        matrixmultiply::sgemm(
            s.m,
            s.k,
            s.n,
            1.0,
            s.a,
            s.rsa as isize,
            s.csa as isize,
            s.b,
            s.rsb as isize,
            s.csb as isize,
            if s.acc { 1.0 } else { 0.0 },
            s.c,
            s.ldc as isize,
            1,
        );
    }
}

/// Which rows of a per-group range of `per` rows fall in part `p` of `groups · per` rows split in
/// two at the middle: `(from, to)` local to group g, empty when `from >= to`.
fn part_rows(p: usize, g: usize, groups: usize, per: usize) -> (usize, usize) {
    let total = groups * per;
    let split = total / 2;
    let (lo, hi) = if p == 0 { (0, split) } else { (split, total) };
    let base = g * per;
    (lo.max(base) - base, hi.min(base + per).max(base) - base)
}

/// Panics unless A and B hold every group `mm` reads (`op` names the caller's op).
fn check_inputs(op: &str, mm: &MatMul, a: &[f32], b: &[f32]) {
    let groups = mm.batch;
    assert!(
        a.len() >= groups.div_ceil(mm.a_div) * mm.m * mm.k,
        "{op}: A too short"
    );
    assert!(
        b.len() >= groups.div_ceil(mm.b_div) * mm.k * mm.n,
        "{op}: B too short"
    );
}

/// Half-products `0..groups` of a stack summed in halves of k (group g's are `2g` and `2g + 1`)
/// run in part 0, the rest in part 1: part 0 gets the first half of the flat weight buffer.
fn half_part(h: usize, groups: usize) -> usize {
    usize::from(h >= groups)
}

/// What [`batched`] does to C once the product is done.
#[derive(Clone, Copy)]
pub enum Post<'a> {
    None,
    /// `C = act(C + bias)`, as `bias_act` computes it.
    BiasAct(&'a [f32], Act),
    /// `C = C ⊙ act'(y)` with `y` laid out like C, as `act_backward` computes it: an input
    /// gradient taken through the activation of the layer below.
    ActBackward(&'a [f32], Act),
}

/// `C (+)= op(A)·op(B)`, then `post`, each part on the rows (or, for an input gradient, the
/// columns) it wrote while they are in its cache (see [`batched`]'s notes on the thin forward
/// products): one pass over C fewer, and one hand-off to the worker fewer, than a second op.
#[allow(clippy::too_many_arguments)]
pub fn batched(
    pool: &mut Pool,
    simd: Simd,
    scratch: &mut CpuBuf,
    mm: &MatMul,
    a: &[f32],
    b: &[f32],
    c: &mut [f32],
    post: Post,
) {
    let (m, n, k) = (mm.m, mm.n, mm.k);
    let (a_sz, b_sz, c_sz) = (m * k, k * n, m * n);
    let groups = mm.batch;
    check_inputs("matmul", mm, a, b);
    assert!(c.len() >= groups * c_sz, "matmul: C too short");
    // Row-major op(A) is m × k: stored as m × k (rs = k, cs = 1) or, transposed, as k × m.
    let (rsa, csa) = if mm.a_t { (1, m) } else { (k, 1) };
    let (rsb, csb) = if mm.b_t { (1, k) } else { (n, 1) };
    match post {
        Post::BiasAct(bias, _) => assert!(bias.len() >= groups * n, "matmul: bias too short"),
        Post::ActBackward(y, _) => assert!(y.len() >= groups * c_sz, "matmul: y too short"),
        Post::None => {}
    }
    let k_split = !mm.a_t && !mm.b_t && m < ROW_SPLIT;
    // Thin forward products: every group is summed as two halves of k, the second into its own
    // scratch block and added after, whether or not the cores split there. The order of every
    // sum is then a function of the group's shape alone, so a group computes the same bits in a
    // stack of any size (a stacked agent trains exactly as a lone run of its seed).
    let half = k / 2;
    let halves = k_split && k > 1;
    if halves {
        scratch.make_room(groups * c_sz);
    }
    let (ap, bp) = (a.as_ptr() as usize, b.as_ptr() as usize);
    let cp = SendPtr(c.as_mut_ptr());
    let sp = SendPtr(scratch.as_mut_ptr());
    // Part p's share of group g, or None when it has none.
    let share = |p: usize, g: usize| -> Option<Sub> {
        let (cp, sp) = (cp, sp);
        // SAFETY (whole closure): group offsets and sub-blocks stay inside the asserted lengths.
        unsafe {
            let ag = (ap as *const f32).add((g / mm.a_div) * a_sz);
            let bg = (bp as *const f32).add((g / mm.b_div) * b_sz);
            let cg = cp.ptr().add(g * c_sz);
            let whole = Sub {
                m,
                n,
                k,
                a: ag,
                rsa,
                csa,
                b: bg,
                rsb,
                csb,
                c: cg,
                ldc: n,
                acc: mm.accumulate,
            };
            let nonempty = |(lo, hi): (usize, usize)| (lo < hi).then_some((lo, hi));
            match (mm.a_t, mm.b_t) {
                (false, false) if halves => {
                    let own = |h: usize| half_part(2 * g + h, groups) == p;
                    let sub = |h: usize| {
                        let (k0, k1) = if h == 0 { (0, half) } else { (half, k) };
                        Sub {
                            k: k1 - k0,
                            a: ag.add(k0),
                            b: bg.add(k0 * n),
                            c: if h == 1 { sp.ptr().add(g * c_sz) } else { cg },
                            acc: mm.accumulate && h == 0,
                            ..whole
                        }
                    };
                    match (own(0), own(1)) {
                        (true, true) => {
                            run_sub(simd, &sub(0));
                            Some(sub(1))
                        }
                        (true, false) => Some(sub(0)),
                        (false, true) => Some(sub(1)),
                        (false, false) => None,
                    }
                }
                (false, false) => {
                    let (i0, i1) = part_rows(p, 0, 1, m);
                    Some(Sub {
                        m: i1 - i0,
                        a: ag.add(i0 * k),
                        c: cg.add(i0 * n),
                        ..whole
                    })
                }
                (true, false) => {
                    let (i0, i1) = nonempty(part_rows(p, g, groups, m))?;
                    Some(Sub {
                        m: i1 - i0,
                        a: ag.add(i0),
                        c: cg.add(i0 * n),
                        ..whole
                    })
                }
                (false, true) => {
                    let (j0, j1) = nonempty(part_rows(p, g, groups, n))?;
                    Some(Sub {
                        n: j1 - j0,
                        b: bg.add(j0 * k),
                        c: cg.add(j0),
                        ..whole
                    })
                }
                (true, true) => (p == 0).then_some(whole),
            }
        }
    };
    // A group's rows of C, finished: its second half of k added (when it has one) and `post`
    // applied, rows `r0..r1` of the group.
    let finish = |g: usize, (r0, r1): (usize, usize)| {
        let (cp, sp) = (cp, sp);
        // SAFETY: rows r0..r1 of group g of C (and of the scratch buffer), inside the asserted
        // lengths; the part calling this wrote them and no other part touches them.
        let rows = unsafe { cp.slice(g * c_sz + r0 * n, g * c_sz + r1 * n) };
        if halves {
            let second = unsafe { sp.slice(g * c_sz + r0 * n, g * c_sz + r1 * n) };
            rows.iter_mut()
                .zip(second.iter())
                .for_each(|(d, s)| *d += s);
        }
        if let Post::BiasAct(bias, act) = post {
            elementwise::bias_act_rows(rows, g * m + r0, bias, m, n, act);
        }
    };
    // With halves, a group whose two halves ran in one part is finished by that part; the one
    // whose halves straddle the parts (the middle group of an odd stack) after both.
    let whole_in = |g: usize| {
        let part = half_part(2 * g, groups);
        (part == half_part(2 * g + 1, groups)).then_some(part)
    };
    let straddler = (0..groups).find(|&g| halves && whole_in(g).is_none());
    // Forward products finish in their parts; the gradient layouts (which `post` rarely meets)
    // after both parts are done, on this thread.
    let forward = !mm.a_t && !mm.b_t;
    let bias_act = matches!(post, Post::BiasAct(..));
    let finished_in_part = halves || (forward && bias_act);
    // An input gradient (`A·Bᵀ`) is split by C's columns: each part takes its columns through
    // the activation; other layouts do it after both parts, on this thread.
    let act_in_part = match post {
        Post::ActBackward(y, act) if !mm.a_t && mm.b_t => Some((y, act)),
        _ => None,
    };
    pool.run(mm.flops() >= PARALLEL_FLOPS, &|p| {
        for g in 0..groups {
            if let Some(sub) = share(p, g) {
                // SAFETY: the two parts write disjoint parts of C (or C and the scratch buffer).
                unsafe { run_sub(simd, &sub) };
            }
        }
        if let Some((y, act)) = act_in_part {
            for g in 0..groups {
                let (j0, j1) = part_rows(p, g, groups, n);
                if j0 >= j1 {
                    continue;
                }
                for r in 0..m {
                    let at = g * c_sz + r * n;
                    // SAFETY: columns j0..j1 of group g, the ones this part wrote.
                    let dy = unsafe { cp.slice(at + j0, at + j1) };
                    elementwise::act_backward(dy, &y[at + j0..at + j1], act);
                }
            }
        }
        if !finished_in_part {
            return;
        }
        for g in 0..groups {
            if halves {
                if whole_in(g) == Some(p) {
                    finish(g, (0, m));
                }
            } else {
                // Row-split forward products: each part its own rows.
                finish(g, part_rows(p, 0, 1, m));
            }
        }
    });
    if let Some(g) = straddler {
        finish(g, (0, m));
    }
    if bias_act && !forward {
        (0..groups).for_each(|g| finish(g, (0, m)));
    }
    if let (Post::ActBackward(y, act), None) = (post, act_in_part) {
        let all = groups * c_sz;
        elementwise::act_backward(&mut c[..all], &y[..all], act);
    }
}

/// Whether [`batched_adam`] takes this weight-gradient product: AVX-512, `op(A)ᵀ`-shaped weight
/// gradients (`a_t`, B plain, overwriting) whose rows are whole 16-lane blocks, so that the fused
/// update touches exactly the lanes, in exactly the blocks, that a flat Adam pass would.
pub fn fusable_adam(simd: Simd, mm: &MatMul) -> bool {
    cfg!(target_arch = "x86_64")
        && simd == Simd::Avx512
        && mm.a_t
        && !mm.b_t
        && !mm.accumulate
        && mm.b_div == 1
        && mm.n.is_multiple_of(16)
}

/// The weight gradient `op(A)·B` of a stacked layer fed straight to Adam on `param` (see
/// `small_gemm512::gemm_nn_adam`): split over the weight rows exactly as [`batched`] splits
/// this product, so each core updates its own half of the parameters and moments, the half a
/// flat Adam pass would give it. The caller checked [`fusable_adam`].
#[allow(clippy::too_many_arguments)]
pub fn batched_adam(
    pool: &mut Pool,
    mm: &MatMul,
    a: &[f32],
    b: &[f32],
    (param, m1, m2): (&mut [f32], &mut [f32], &mut [f32]),
    st: &crate::tensor::AdamStep,
    soft: Option<(&mut [f32], f32)>,
) {
    let (m, n, k) = (mm.m, mm.n, mm.k);
    let (a_sz, b_sz, c_sz) = (m * k, k * n, m * n);
    let groups = mm.batch;
    check_inputs("matmul_adam", mm, a, b);
    assert!(
        param.len() >= groups * c_sz && m1.len() >= groups * c_sz && m2.len() >= groups * c_sz,
        "matmul_adam: parameters or moments too short"
    );
    let (tp, tau) = match soft {
        Some((t, tau)) => {
            assert!(t.len() >= groups * c_sz, "matmul_adam: target too short");
            (SendPtr(t.as_mut_ptr()), tau)
        }
        None => (SendPtr(std::ptr::null_mut()), 0.0),
    };
    let (ap, bp) = (a.as_ptr() as usize, b.as_ptr() as usize);
    let (pp, mp, vp) = (
        SendPtr(param.as_mut_ptr()),
        SendPtr(m1.as_mut_ptr()),
        SendPtr(m2.as_mut_ptr()),
    );
    pool.run(mm.flops() >= PARALLEL_FLOPS, &|p| {
        let (pp, mp, vp, tp) = (pp, mp, vp, tp);
        for g in 0..groups {
            let (i0, i1) = part_rows(p, g, groups, m);
            if i0 >= i1 {
                continue;
            }
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AVX-512F was detected (fusable_adam); rows i0..i1 of group g lie inside
            // the asserted lengths, and the two parts update disjoint rows.
            unsafe {
                let ag = (ap as *const f32).add((g / mm.a_div) * a_sz + i0);
                let bg = (bp as *const f32).add(g * b_sz);
                let off = g * c_sz + i0 * n;
                super::small_gemm512::gemm_nn_adam(
                    i1 - i0,
                    n,
                    k,
                    (ag, 1, m),
                    (bg, n),
                    (pp.ptr().add(off), mp.ptr().add(off), vp.ptr().add(off), n),
                    st,
                    (!tp.ptr().is_null()).then(|| (tp.ptr().add(off), tau)),
                );
            }
            #[cfg(not(target_arch = "x86_64"))]
            let _ = (ap, bp, pp, mp, vp, tp, tau, k, i1, st, a_sz, b_sz);
        }
    });
}
