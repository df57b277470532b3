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
//! number of groups. Large-batch forward products, and thin ones over a short k (a network's
//! first layer), split C's rows instead. From batch 64 up, a big product's two halves go in
//! chunks, and a core done with its own half takes what is left of the other's ([`Chunks`]): the
//! cut moves with the cores' speeds, and no element's sum depends on where it falls.
//!
//! With AVX-512 every product goes to the unpacked kernels (at batch 256 they run about twice as
//! fast as `matrixmultiply`'s packed AVX2 sgemm on one core): AVX-512's own, but for a product's
//! last few columns and the AVX2 passes named below, which every AVX-512 CPU also runs. With AVX2
//! thin products do, and the rest go to the packed strips of `small_gemm::gemm_panels`;
//! `matrixmultiply` runs them at the scalar level and on other targets (wasm32).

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
/// Thin forward products over a shorter k split C's rows too, each element one chain over the
/// whole of k. Their weights are a few KB, so keeping each core on its own half of them gains
/// nothing, while halves of 6 (a critic's first layer, 12 inputs) spent a tile's stores and a
/// pass adding the halves on six FMAs an element: a batch-8 critic stack's first layer on a Zen 3
/// took 2.6 µs a call instead of 3.3 on one thread, 2.1–2.2 instead of 2.9–4.3 on two.
const HALVES_MIN_K: usize = 32;

/// `A·Bᵀ` sub-products with at least this many rows run on a transposed copy of B (AVX-512).
#[cfg(target_arch = "x86_64")]
const TRANSPOSE_M: usize = 64;

#[cfg(target_arch = "x86_64")]
thread_local! {
    /// Each thread's transposed copy of B (grown once to the largest block, then reused).
    static TRANSPOSED: std::cell::RefCell<CpuBuf> = const { std::cell::RefCell::new(CpuBuf::new()) };
}

#[cfg(target_arch = "x86_64")]
thread_local! {
    /// Each thread's packing space for `small_gemm::gemm_panels` (grown once, then reused).
    static PANELS: std::cell::RefCell<super::small_gemm::Panels> =
        const { std::cell::RefCell::new(super::small_gemm::Panels::new()) };
}

#[cfg(target_arch = "x86_64")]
thread_local! {
    /// Each thread's block of a weight gradient on its way to Adam ([`block_rows`]).
    static GRAD_BLOCK: std::cell::RefCell<CpuBuf> = const { std::cell::RefCell::new(CpuBuf::new()) };
}

/// Elements of a weight gradient computed ahead of its Adam step in [`block_rows`]:
/// small enough that the block and the product's B (a batch-8 `dY`, 8 KB at 256 wide) stay in
/// a 32 KB L1 between the product writing the block and Adam reading it. 1,024 to 8,192 measured
/// alike on a Zen 3.
#[cfg(target_arch = "x86_64")]
const GRAD_BLOCK_LEN: usize = 2048;

/// `out[kk·n + j] = b[j·ld + kk]` for j < n, kk < k, in 16 × 16 blocks.
///
/// # Safety
/// `b` addresses n rows of k elements with stride `ld`; the CPU supports AVX-512F where k ≥ 16
/// (narrower B goes through the scalar copy alone).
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

/// A broadcast kernel's signature (`small_gemm::gemm_nn`, `small_gemm512::gemm_nn`).
#[cfg(target_arch = "x86_64")]
type NnKernel = unsafe fn(
    usize,
    usize,
    usize,
    *const f32,
    usize,
    usize,
    *const f32,
    usize,
    *mut f32,
    usize,
    bool,
);

/// `s` (an `A·Bᵀ`, `s.rsb == 1`) through the broadcast kernel `nn` on this thread's transposed
/// copy of B.
///
/// # Safety
/// As [`run_sub`]; the CPU supports what `nn` and [`transpose`] need.
#[cfg(target_arch = "x86_64")]
unsafe fn on_transposed_b(s: &Sub, nn: NnKernel) {
    TRANSPOSED.with(|t| {
        let mut t = t.borrow_mut();
        // SAFETY: as the caller guarantees.
        unsafe {
            transpose(s.b, s.csb, s.n, s.k, &mut t);
            nn(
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
        }
    })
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
    if simd == Simd::Avx512 {
        // SAFETY: `simd` is capped at the detected level; extents as the caller guarantees.
        unsafe {
            if s.csb == 1 && s.n < 16 {
                // A few columns (a critic's single output, an actor's three): AVX2's row-lane
                // tiles use every lane, where the 16-lane tile's masked columns use one to three
                // of sixteen. Each element is the same chain of FMAs over k from zero in both
                // (then `+ C`), so the bits are AVX-512's as before. A batch-256 stack of three
                // critics' outputs took 29 µs a call on a Zen 5 core, 16 through the lanes.
                return super::small_gemm::gemm_nn(
                    s.m, s.n, s.k, s.a, s.rsa, s.csa, s.b, s.rsb, s.c, s.ldc, s.acc,
                );
            } else if s.csb == 1 {
                return super::small_gemm512::gemm_nn(
                    s.m, s.n, s.k, s.a, s.rsa, s.csa, s.b, s.rsb, s.c, s.ldc, s.acc,
                );
            } else if s.rsb == 1 && (s.m >= TRANSPOSE_M || s.k == 1) {
                // Many rows of A against Bᵀ: the broadcast kernel on a transposed copy of B
                // beats the dot-product kernel by far more than the copy costs. So does k = 1
                // (the input gradient of a 1-wide output layer, an outer product), where the
                // dot-product kernel spends a 16-way reduction on every single product; both
                // kernels round each product once there, so the bits are the same.
                return on_transposed_b(s, super::small_gemm512::gemm_nn);
            } else if s.rsb == 1 && s.csa == 1 {
                return super::small_gemm512::gemm_nt(
                    s.m, s.n, s.k, s.a, s.rsa, s.b, s.csb, s.c, s.ldc, s.acc,
                );
            }
        }
    }
    #[cfg(target_arch = "x86_64")]
    if simd == Simd::Avx2 {
        let thin = s.m.min(s.k) <= SMALL;
        // SAFETY: as above.
        unsafe {
            if s.csb == 1 && (thin || s.n < 16) {
                // Thin products, and a few columns (a critic's single output), whose row-lane
                // tiles take them straight from B.
                return super::small_gemm::gemm_nn(
                    s.m, s.n, s.k, s.a, s.rsa, s.csa, s.b, s.rsb, s.c, s.ldc, s.acc,
                );
            } else if s.rsb == 1 && s.csa == 1 && s.k < 8 {
                // Under one vector of k (the input gradient of the actor's 3-wide output layer;
                // k = 1 took the branch above) the dot-product kernel has no lanes to fill and
                // sums every element in a scalar loop. The broadcast kernel on a transposed copy
                // of B computes the same chain (FMAs over k in order from zero, then `+ C`; the
                // dot-product kernel's zero lanes add +0.0 to a chain that cannot be −0.0) eight
                // columns at a time.
                return on_transposed_b(s, super::small_gemm::gemm_nn);
            } else if thin && s.rsb == 1 && s.csa == 1 {
                return super::small_gemm::gemm_nt(
                    s.m, s.n, s.k, s.a, s.rsa, s.b, s.csb, s.c, s.ldc, s.acc,
                );
            } else if s.k > 0 && (s.csb == 1 || s.rsb == 1) {
                return PANELS.with(|p| {
                    super::small_gemm::gemm_panels(
                        s.m,
                        s.n,
                        s.k,
                        (s.a, s.rsa, s.csa),
                        (s.b, s.rsb, s.csb),
                        (s.c, s.ldc),
                        s.acc,
                        &mut p.borrow_mut(),
                    )
                });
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
    let (lo, hi) = half(p, groups * per);
    let base = g * per;
    (lo.max(base) - base, hi.min(base + per).max(base) - base)
}

/// Part p's half of `0..total`, cut at the middle.
fn half(p: usize, total: usize) -> (usize, usize) {
    let split = total / 2;
    if p == 0 { (0, split) } else { (split, total) }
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

/// Products of at least this many FLOPs over a minibatch of at least 64 rows (`ROW_SPLIT`: the
/// 256-wide layers from batch 64 up) go in chunks that a core done with its own half takes from
/// the other's (`Chunks`). Each core's speed varies with the host from call to call, so with
/// fixed halves the faster core spun on the slower: about a tenth of a batch-256 step on a Zen 5
/// (`--profile`'s split line). Thin batches keep the fixed halves: there each core keeps its own
/// half of every weight in its cache (see the module docs), and chunks taken from the other's
/// measured 0.95–1.00 at batch 8 on a Zen 3, 0.90–1.03 on a Zen 5.
pub const STEAL_FLOPS: u64 = 16 << 20;

/// Rows (or columns) of a product's split dimension one chunk holds: a 256 × 256 layer's chunk
/// is 4 MFLOP at batch 256, some 20 µs on a core. Chunks of 16 and 64 measured alike within the
/// noise on a Zen 5 (1.05 and 1.04 over the fixed halves, against 1.07).
const STEAL_CHUNK: usize = 32;

/// The chunks of `mm`'s split dimension (`per` rows a group), whose minibatch has `batch` rows,
/// where it is big enough to go in stolen chunks. The callers take only their SIMD levels' kernels
/// this way (AVX2 and up, which sum every element of C on its own): `matrixmultiply`'s bits were
/// not checked against a cut that moves.
fn stolen_chunks(mm: &MatMul, batch: usize, per: usize) -> Option<Chunks> {
    (batch >= ROW_SPLIT && mm.flops() >= STEAL_FLOPS).then(|| Chunks::new(mm.batch * per))
}

/// A claim counter on its own cache line: each part's is written by that part alone until the
/// other, done with its own, starts taking from it.
#[repr(align(128))]
struct Counter(std::sync::atomic::AtomicUsize);

/// The two halves of a split dimension `0..total` (cut where [`part_rows`] cuts it), each in
/// chunks of [`STEAL_CHUNK`] claimed in order through its own counter. Which core computes a chunk
/// changes no bit: every row (or column) of C is its own sum whatever sub-product holds it.
struct Chunks {
    total: usize,
    next: [Counter; 2],
}

impl Chunks {
    fn new(total: usize) -> Self {
        let c = || Counter(std::sync::atomic::AtomicUsize::new(0));
        Chunks {
            total,
            next: [c(), c()],
        }
    }

    /// Part p's chunks, then whatever is left of the other part's, each as `f(g, (r0, r1))`
    /// on the pieces of it that fall in group g (`per` rows a group).
    fn run(&self, p: usize, per: usize, f: &dyn Fn(usize, (usize, usize))) {
        for h in [p, 1 - p] {
            let (lo, hi) = half(h, self.total);
            loop {
                let c = self.next[h]
                    .0
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let s = lo.saturating_add(c.saturating_mul(STEAL_CHUNK));
                if s >= hi {
                    break;
                }
                let e = (s + STEAL_CHUNK).min(hi);
                let mut at = s;
                while at < e {
                    let g = at / per;
                    let end = e.min((g + 1) * per);
                    f(g, (at - g * per, end - g * per));
                    at = end;
                }
            }
        }
    }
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
    // Thin forward products over k ≥ HALVES_MIN_K: every group is summed as two halves of k, the
    // second into its own scratch block and added after, whether or not the cores split there
    // (over a shorter k, by rows, each element whole, as below). The order of every
    // sum is then a function of the group's shape alone, so a group computes the same bits in a
    // stack of any size (a stacked agent trains exactly as a lone run of its seed).
    let half = k / 2;
    let halves = k_split && k >= HALVES_MIN_K;
    // With AVX2 or AVX-512, thin forward products over a short k (a network's first layer) split
    // by each group's columns instead of C's rows: the cut of the layer's output H that the next
    // layer's halves of k read and that its input gradient (`A·Bᵀ`, by C's columns) writes, so
    // each core finds its part of H, and later of dH, in its own cache. Cut by rows, each core
    // read half of H from the other's L2 in both of those products (see `tensor::cpu` on data
    // that crosses). Every element is one chain over the whole of k either way, so the bits are
    // the same. (Measured first on a Zen 3, AVX2 only; on a Zen 5 with AVX-512 this split, the
    // outer product below and the last few columns through AVX2's row lanes ran 1.02–1.03× as a
    // batch-8 step.)
    #[cfg(target_arch = "x86_64")]
    let col_split = k_split && !halves && simd >= Simd::Avx2;
    #[cfg(not(target_arch = "x86_64"))]
    let col_split = false;
    if halves {
        scratch.make_room(groups * c_sz);
    }
    let (ap, bp) = (a.as_ptr() as usize, b.as_ptr() as usize);
    let cp = SendPtr(c.as_mut_ptr());
    let sp = SendPtr(scratch.as_mut_ptr());
    // Group g's whole product.
    let whole = |g: usize| -> Sub {
        // SAFETY: group offsets inside the asserted lengths.
        unsafe {
            Sub {
                m,
                n,
                k,
                a: (ap as *const f32).add((g / mm.a_div) * a_sz),
                rsa,
                csa,
                b: (bp as *const f32).add((g / mm.b_div) * b_sz),
                rsb,
                csb,
                c: cp.ptr().add(g * c_sz),
                ldc: n,
                acc: mm.accumulate,
            }
        }
    };
    // Rows r0..r1 of group g's split dimension (C's rows, or for an input gradient C's columns)
    // as a sub-product: what a part's share, or a stolen chunk, of the group computes. Never
    // asked of `ᵀA·ᵀB`, which is not split (one part takes each group whole), so the last arm
    // is the forward product's.
    let rows_of = |g: usize, (r0, r1): (usize, usize)| -> Sub {
        debug_assert!(!(mm.a_t && mm.b_t), "a ᵀA·ᵀB product is not split by rows");
        let whole = whole(g);
        // SAFETY: sub-blocks of the group inside the asserted lengths.
        unsafe {
            match (mm.a_t, mm.b_t) {
                (false, true) => Sub {
                    n: r1 - r0,
                    b: whole.b.add(r0 * k),
                    c: whole.c.add(r0),
                    ..whole
                },
                (true, false) => Sub {
                    m: r1 - r0,
                    a: whole.a.add(r0),
                    c: whole.c.add(r0 * n),
                    ..whole
                },
                _ => Sub {
                    m: r1 - r0,
                    a: whole.a.add(r0 * k),
                    c: whole.c.add(r0 * n),
                    ..whole
                },
            }
        }
    };
    // Part p's share of group g, or None when it has none.
    let share = |p: usize, g: usize| -> Option<Sub> {
        let whole = whole(g);
        let (ag, bg, cg) = (whole.a, whole.b, whole.c);
        // SAFETY (whole closure): group offsets and sub-blocks stay inside the asserted lengths.
        unsafe {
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
                (false, false) if col_split => {
                    let (j0, j1) = nonempty(part_rows(p, g, groups, n))?;
                    Some(Sub {
                        n: j1 - j0,
                        b: bg.add(j0),
                        c: cg.add(j0),
                        ..whole
                    })
                }
                (false, false) => Some(rows_of(g, part_rows(p, 0, 1, m))),
                (true, false) => Some(rows_of(g, nonempty(part_rows(p, g, groups, m))?)),
                (false, true) => Some(rows_of(g, nonempty(part_rows(p, g, groups, n))?)),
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
    // With AVX2 or AVX-512 (whose CPUs all have AVX2 and FMA: `Simd::detect`), an outer
    // product's input gradient (k = 1: a critic's 1-wide output layer) through the ReLU below in
    // one pass ([`small_gemm::outer_relu`]).
    // `outer` holds the activation's output y where it applies.
    #[cfg(target_arch = "x86_64")]
    let outer = act_in_part
        .filter(|&(_, act)| simd >= Simd::Avx2 && k == 1 && act == Act::Relu)
        .map(|(y, _)| y);
    #[cfg(not(target_arch = "x86_64"))]
    let outer: Option<&[f32]> = None;
    // Big products over a large batch in chunks that a core done with its own half takes from
    // the other's ([`STEAL_FLOPS`]): forward products split by rows, and the gradients. (A
    // forward product of ROW_SPLIT rows or more is never split over k.)
    let batch_rows = if mm.a_t { k } else { m };
    let per = if mm.b_t { n } else { m };
    let chunks = stolen_chunks(mm, batch_rows, per)
        .filter(|_| simd >= Simd::Avx2 && !(mm.a_t && mm.b_t) && outer.is_none());
    // Columns j0..j1 of group g's input gradient through the activation below, once the caller
    // (the part or chunk that wrote them) is done with them.
    let act_cols = |g: usize, (j0, j1): (usize, usize), y: &[f32], act: Act| {
        for r in 0..m {
            let at = g * c_sz + r * n;
            // SAFETY: columns j0..j1 of group g, written by the caller alone.
            let dy = unsafe { cp.slice(at + j0, at + j1) };
            elementwise::act_backward(dy, &y[at + j0..at + j1], act);
        }
    };
    pool.run(mm.flops() >= PARALLEL_FLOPS, &|p| {
        if let Some(chunks) = &chunks {
            chunks.run(p, per, &|g, rows| {
                // SAFETY: the chunk's rows (or columns) of C: only the part that claimed the
                // chunk writes them.
                unsafe { run_sub(simd, &rows_of(g, rows)) };
                if let Some((y, act)) = act_in_part {
                    act_cols(g, rows, y, act);
                } else if forward && bias_act {
                    finish(g, rows);
                }
            });
            return;
        }
        for g in 0..groups {
            if let Some(sub) = share(p, g) {
                #[cfg(target_arch = "x86_64")]
                if let Some(y) = outer {
                    let (j0, _) = part_rows(p, g, groups, n);
                    // SAFETY: the detected level is AVX2 or above, so AVX2 and FMA exist; the
                    // part's columns j0.. of group g, inside the asserted lengths (y laid out
                    // like C), written by no other part.
                    unsafe {
                        super::small_gemm::outer_relu(
                            sub.m,
                            sub.n,
                            (sub.a, sub.rsa),
                            sub.b,
                            (sub.c, y.as_ptr().add(g * c_sz + j0), sub.ldc),
                            sub.acc,
                        );
                    }
                    continue;
                }
                // SAFETY: the two parts write disjoint parts of C (or C and the scratch buffer).
                unsafe { run_sub(simd, &sub) };
            }
        }
        if let Some((y, act)) = act_in_part.filter(|_| outer.is_none()) {
            for g in 0..groups {
                let (j0, j1) = part_rows(p, g, groups, n);
                if j0 < j1 {
                    act_cols(g, (j0, j1), y, act);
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
            } else if col_split {
                // Each part its own columns of every group's rows.
                let (j0, j1) = part_rows(p, g, groups, n);
                if let (Post::BiasAct(bias, act), true) = (post, j0 < j1) {
                    for r in 0..m {
                        let at = g * c_sz + r * n;
                        // SAFETY: columns j0..j1 of group g, the ones this part wrote.
                        let row = unsafe { cp.slice(at + j0, at + j1) };
                        let b = &bias[g * n + j0..g * n + j1];
                        elementwise::bias_act_rows(row, 0, b, 1, j1 - j0, act);
                    }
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

/// How [`batched_adam`] feeds a weight gradient to Adam.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FusedAdam {
    /// AVX-512: Adam and the soft update as the product tile's epilogue, while the gradient is in
    /// registers (`small_gemm512::gemm_nn_adam`, split as the flat pass is).
    Tile,
    /// AVX2 at thin batches: [`GRAD_BLOCK_LEN`] elements of the gradient at a time into a block
    /// of the part's own, then the flat Adam pass and the soft update over the block while it is
    /// in L1 ([`block_rows`]).
    Blocks,
}

/// Which fused update, if any, takes this product. Both take `op(A)ᵀ`-shaped weight gradients
/// (`a_t`, B plain, overwriting). The tile needs rows of whole 16-lane blocks, so that it touches
/// exactly the lanes, in exactly the blocks, that a flat Adam pass would; the blocks need a thin
/// batch (k at most [`SMALL`]), the products the unfused path also gives the unpacked kernel, so
/// that the gradient's bits are the ones it would store.
#[cfg(target_arch = "x86_64")]
pub fn fused_adam(simd: Simd, mm: &MatMul) -> Option<FusedAdam> {
    let weight_grad = mm.a_t && !mm.b_t && !mm.accumulate && mm.b_div == 1;
    match simd {
        Simd::Avx512 if weight_grad && mm.n.is_multiple_of(16) => Some(FusedAdam::Tile),
        Simd::Avx2 if weight_grad && mm.k <= SMALL => Some(FusedAdam::Blocks),
        _ => None,
    }
}

/// The operands of a weight gradient fed to Adam, checked against the product's shape and
/// shared by the two parts: A and B, the parameters and moments, and with a soft update the
/// target and τ.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Update {
    a: *const f32,
    b: *const f32,
    p: SendPtr,
    m: SendPtr,
    v: SendPtr,
    soft: Option<(SendPtr, f32)>,
    /// Adam's constants for this step, taken once for every tile or block of the update.
    consts: super::adam::Consts,
}

// SAFETY: the parts read A and B and write disjoint rows of the rest; the caller waits for both.
#[cfg(target_arch = "x86_64")]
unsafe impl Sync for Update {}

/// The weight gradient `op(A)·B` of a stacked layer fed straight to Adam on `param`, and with
/// `soft` the soft update of the target from the new weights, `how` the caller chose by
/// [`fused_adam`]: split over the weight rows exactly as [`batched`] splits this product, so
/// each core updates its own half of the parameters and moments, the half a flat Adam pass would
/// give it, and one hand-off does what the unfused ops do in three. From batch 64 up the halves
/// go in stolen chunks of rows, as the product's would ([`STEAL_FLOPS`]).
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
pub fn batched_adam(
    pool: &mut Pool,
    mm: &MatMul,
    (a, b): (&[f32], &[f32]),
    (param, m1, m2): (&mut [f32], &mut [f32], &mut [f32]),
    st: &crate::tensor::AdamStep,
    soft: Option<(&mut [f32], f32)>,
    how: FusedAdam,
) {
    let groups = mm.batch;
    let c_len = groups * mm.m * mm.n;
    check_inputs("matmul_adam", mm, a, b);
    assert!(
        param.len() >= c_len && m1.len() >= c_len && m2.len() >= c_len,
        "matmul_adam: parameters or moments too short"
    );
    let soft = soft.map(|(t, tau)| {
        assert!(t.len() >= c_len, "matmul_adam: target too short");
        (SendPtr(t.as_mut_ptr()), tau)
    });
    let u = Update {
        a: a.as_ptr(),
        b: b.as_ptr(),
        p: SendPtr(param.as_mut_ptr()),
        m: SendPtr(m1.as_mut_ptr()),
        v: SendPtr(m2.as_mut_ptr()),
        soft,
        consts: super::adam::Consts::of(st),
    };
    // Rows i0..i1 of group g's weights.
    let rows = |g: usize, (i0, i1): (usize, usize)| {
        let (m, n, k) = (mm.m, mm.n, mm.k);
        // SAFETY: `fused_adam` chose `how` for the detected level; rows i0..i1 of group g
        // lie inside the asserted lengths, and the two parts update disjoint rows.
        unsafe {
            match how {
                FusedAdam::Tile => {
                    let off = g * m * n + i0 * n;
                    super::small_gemm512::gemm_nn_adam(
                        i1 - i0,
                        n,
                        k,
                        (u.a.add((g / mm.a_div) * m * k + i0), 1, m),
                        (u.b.add(g * k * n), n),
                        (
                            u.p.ptr().add(off),
                            u.m.ptr().add(off),
                            u.v.ptr().add(off),
                            n,
                        ),
                        &u.consts,
                        u.soft.map(|(t, tau)| (t.ptr().add(off), tau)),
                    );
                }
                FusedAdam::Blocks => block_rows(&u, mm, g, (i0, i1)),
            }
        }
    };
    // Both fused updates run at AVX2 or AVX-512 (`fused_adam`), so the chunks need no level check.
    let chunks = stolen_chunks(mm, mm.k, mm.m);
    pool.run(mm.flops() >= PARALLEL_FLOPS, &|p| {
        if let Some(chunks) = &chunks {
            chunks.run(p, mm.m, &rows);
            return;
        }
        for g in 0..groups {
            let (i0, i1) = part_rows(p, g, groups, mm.m);
            if i0 < i1 {
                rows(g, (i0, i1));
            }
        }
    });
}

/// [`FusedAdam::Blocks`] on rows `i0..i1` of group g. The unfused path writes the whole
/// gradient, reads it back in a second pass and the new weights again in a third, and hands off
/// to the worker three times: `2 P` more parameter traffic per update and `P` more per soft
/// update (`Trainer::bytes_per_step`). AVX2's 16 registers cannot hold Adam's constants beside
/// the product's accumulators, so an update in the product's tile measured slower on a Zen 3; in
/// blocks, the product and the update each keep their own kernel. Every element goes through the
/// same product kernel (its sum over k does not depend on where the element sits), the same
/// vector Adam (see [`adam::adam`](super::adam::adam)) and the same soft update, so the bits
/// are the unfused path's.
///
/// On a Zen 3 EPYC at batch 8 (in-process A/B, blocks of two steps in ABBA order): even on a
/// quiet host (0.99–1.02 on one and two threads, A/A 0.99–1.01), 1.04–1.15 while other tenants
/// loaded the host's memory (triad at 40–70% of its quiet figure).
///
/// # Safety
/// The CPU supports AVX2 and FMA; the rows lie inside `u`'s buffers and no other part touches
/// them.
#[cfg(target_arch = "x86_64")]
unsafe fn block_rows(u: &Update, mm: &MatMul, g: usize, (i0, i1): (usize, usize)) {
    let (m, n, k) = (mm.m, mm.n, mm.k);
    // A block is whole rows of C where a row fits, else a run of columns of one row: either way
    // contiguous in C.
    let width = n.min(GRAD_BLOCK_LEN);
    let rows_per = GRAD_BLOCK_LEN / width;
    GRAD_BLOCK.with(|blk| {
        let mut blk = blk.borrow_mut();
        blk.make_room(rows_per * width);
        for r0 in (i0..i1).step_by(rows_per) {
            let rows = rows_per.min(i1 - r0);
            for c0 in (0..n).step_by(width) {
                let w = width.min(n - c0);
                let (off, len) = (g * m * n + r0 * n + c0, rows * w);
                // SAFETY: as the caller guarantees; the block holds rows · w elements.
                let (pr, mr, vr) = unsafe {
                    super::small_gemm::gemm_nn(
                        rows,
                        w,
                        k,
                        u.a.add((g / mm.a_div) * m * k + r0),
                        1,
                        m,
                        u.b.add(g * k * n + c0),
                        n,
                        blk.as_mut_ptr(),
                        w,
                        false,
                    );
                    (
                        u.p.slice(off, off + len),
                        u.m.slice(off, off + len),
                        u.v.slice(off, off + len),
                    )
                };
                super::adam::adam_with(Simd::Avx2, pr, &blk[..len], mr, vr, &u.consts);
                if let Some((t, tau)) = u.soft {
                    // SAFETY: as above, in the target.
                    let tr = unsafe { t.slice(off, off + len) };
                    elementwise::axpby(tau, pr, 1.0 - tau, tr);
                }
            }
        }
    });
}
