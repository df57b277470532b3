//! The CPU backend: flat buffers that start on a cache line ([`CpuBuf`]), unpacked SIMD kernels
//! for thin products (for every product with AVX-512), packed AVX2 strips for the rest
//! (`matrixmultiply` at the scalar level), Adam on the FMA units, plain loops that the compiler
//! vectorises for everything else, and the two-part split of [`pool`] over both cores.
//!
//! **Data that crosses between the cores.** At batch 8 an op's operands are a few KB to a few
//! dozen, written by the op before it; a line the other core wrote last comes from its L2, not
//! from this core's. Read and rewritten on one Zen 3 core, 24 KB took 2.5 µs where the other core
//! had written it and 0.9 µs where this one had, and the ops that run on the caller alone (below
//! the split's thresholds) ran 1.4–3.8× as long a call on two threads as on one in profiles of
//! the same step on a busy host. So the splits follow one cut of each buffer where they can: a
//! weight's rows, and an activation's columns per group (see `matmul`).

mod adam;
mod buf;
mod elementwise;
mod matmul;
mod peak;
mod pool;
mod simd;

pub use buf::CpuBuf;
pub use matmul::STEAL_FLOPS;
pub use peak::{peak_gflops, stream_gbps};
pub use pool::SplitStats;
pub use simd::Simd;
#[cfg(target_arch = "x86_64")]
mod small_gemm;
#[cfg(target_arch = "x86_64")]
mod small_gemm512;

use super::backend::{
    Act, AdamStep, Backend, MatMul, SplitTimes, StackReduce, matmul_adam_unfused,
};
use super::rng;

/// Elementwise ops over at least this many elements are split over the two parts.
const PARALLEL_LEN: usize = 8_192;

/// [`Backend::bias_adam`] over a dY of at least this many elements is split over the two parts.
/// Lower than [`PARALLEL_LEN`]: each part sums its own columns of a layer's dY, the columns
/// its products wrote (a batch-8 critic stack's 8 × 768), and then updates those biases, where
/// one core alone read the other's half of dY first.
const BIAS_PARALLEL_LEN: usize = 2_048;

/// The CPU backend. Deterministic for a given seed, and the same bits on one thread or two: every
/// op is split into the same two parts either way (see [`pool`]).
#[derive(Debug)]
pub struct Cpu {
    pool: pool::Pool,
    simd: Simd,
    /// The second half of a forward product whose k range the split cuts (grown once).
    scratch: CpuBuf,
}

impl Default for Cpu {
    fn default() -> Self {
        Cpu::new()
    }
}

impl Clone for Cpu {
    /// A backend of its own (a pool serves one caller at a time) with the same thread count.
    fn clone(&self) -> Self {
        Cpu::with_threads(self.threads()).with_simd(self.simd)
    }
}

impl Cpu {
    /// One thread: for running several trainings side by side, one per core.
    pub fn new() -> Self {
        Cpu::with_threads(1)
    }

    /// `threads` = 2 puts a worker on the second core (more are clamped to 2; wasm32 has one).
    pub fn with_threads(threads: usize) -> Self {
        Cpu {
            pool: pool::Pool::new(threads),
            simd: Simd::detect(),
            scratch: CpuBuf::new(),
        }
    }

    /// Runs the kernels of `simd` (lowered to what the CPU has) instead of the best ones.
    pub fn with_simd(mut self, simd: Simd) -> Self {
        self.simd = simd.capped();
        self
    }

    pub fn simd(&self) -> Simd {
        self.simd
    }

    /// [`Backend::kernels`] of a backend built `with_simd(simd)`, without building one: what a
    /// study that trains on many backends writes into its report.
    pub fn kernels_of(simd: Simd) -> String {
        format!("cpu {}", simd.capped().name())
    }

    pub fn threads(&self) -> usize {
        self.pool.threads()
    }

    /// `C (+)= op(A)·op(B)` and what follows it in the same pass (see [`matmul::batched`]).
    fn product(
        &mut self,
        mm: &MatMul,
        (a, b, c): (&[f32], &[f32], &mut [f32]),
        post: matmul::Post,
    ) {
        let (pool, scratch) = (&mut self.pool, &mut self.scratch);
        matmul::batched(pool, self.simd, scratch, mm, a, b, c, post);
    }

    /// The two-thread split's record: parallel runs, those whose second part the caller took
    /// back from a late worker, and how many of them ran solo because that measured faster.
    pub fn split_stats(&self) -> SplitStats {
        self.pool.stats()
    }

    /// Runs `f(lo, hi)` on the two halves of `[0, len)`, cut at a multiple of `align` (16 for
    /// flat ops, so SIMD kernels see the same blocks whatever the thread count; a row length for
    /// row-wise ops), on both cores when `len` is large.
    fn split(&mut self, len: usize, align: usize, f: &(dyn Fn(usize, usize) + Sync)) {
        self.split_if(len >= PARALLEL_LEN, len, align, f);
    }

    /// [`Cpu::split`], on both cores when `parallel`: for ops whose work is not their output's
    /// length (a bias gradient reads `rows` elements of dY for each bias it writes).
    fn split_if(
        &mut self,
        parallel: bool,
        len: usize,
        align: usize,
        f: &(dyn Fn(usize, usize) + Sync),
    ) {
        let align = align.max(1);
        let mid = (len / 2) / align * align;
        let part = |p: usize| if p == 0 { f(0, mid) } else { f(mid, len) };
        self.pool.run(parallel, &part);
    }
}

impl Backend for Cpu {
    type Buf = CpuBuf;
    type Idx = Vec<u32>;

    fn name(&self) -> String {
        match self.threads() {
            1 => "cpu".into(),
            t => format!("cpu ({t} threads)"),
        }
    }

    fn kernels(&self) -> String {
        Cpu::kernels_of(self.simd)
    }

    fn time_splits(&mut self, on: bool) {
        self.pool.time_splits(on);
    }

    fn take_split_times(&mut self) -> Option<SplitTimes> {
        self.pool.take_split_times()
    }

    fn memory_available(&self) -> Option<u64> {
        crate::memory::available()
    }

    fn zeros(&mut self, len: usize) -> CpuBuf {
        CpuBuf::zeros(len)
    }

    fn upload(&mut self, data: &[f32]) -> CpuBuf {
        CpuBuf::from_slice(data)
    }

    fn upload_vec(&mut self, data: Vec<f32>) -> CpuBuf {
        CpuBuf::from_vec(data)
    }

    fn upload_vec_moves(&self) -> bool {
        true
    }

    fn idx_zeros(&mut self, len: usize) -> Vec<u32> {
        vec![0; len]
    }

    fn write(&mut self, dst: &mut CpuBuf, data: &[f32]) {
        dst.copy_from_slice(data);
    }

    fn read(&mut self, src: &CpuBuf) -> Vec<f32> {
        src.to_vec()
    }

    fn read_idx(&mut self, src: &Vec<u32>) -> Vec<u32> {
        src.clone()
    }

    fn len(&self, buf: &CpuBuf) -> usize {
        buf.len()
    }

    fn copy(&mut self, src: &CpuBuf, dst: &mut CpuBuf) {
        assert_eq!(src.len(), dst.len(), "copy: lengths differ");
        let dp = pool::SendPtr(dst.as_mut_ptr());
        self.split(src.len(), 16, &|lo, hi| {
            // SAFETY: each part takes its own range of dst.
            unsafe { dp.slice(lo, hi) }.copy_from_slice(&src[lo..hi]);
        });
    }

    fn fill(&mut self, dst: &mut CpuBuf, value: f32) {
        dst.fill(value);
    }

    fn matmul(&mut self, mm: &MatMul, a: &CpuBuf, b: &CpuBuf, c: &mut CpuBuf) {
        self.product(mm, (a, b, c), matmul::Post::None);
    }

    fn matmul_act_backward(
        &mut self,
        mm: &MatMul,
        (a, b, c): (&CpuBuf, &CpuBuf, &mut CpuBuf),
        y: &CpuBuf,
        act: Act,
    ) {
        self.product(mm, (a, b, c), matmul::Post::ActBackward(y, act));
    }

    fn matmul_bias_act(
        &mut self,
        mm: &MatMul,
        a: &CpuBuf,
        b: &CpuBuf,
        c: &mut CpuBuf,
        bias: &CpuBuf,
        act: Act,
    ) {
        self.product(mm, (a, b, c), matmul::Post::BiasAct(bias, act));
    }

    fn bias_act(
        &mut self,
        x: &mut CpuBuf,
        bias: &CpuBuf,
        groups: usize,
        rows: usize,
        cols: usize,
        act: Act,
    ) {
        assert!(x.len() >= groups * rows * cols && bias.len() >= groups * cols);
        let xp = pool::SendPtr(x.as_mut_ptr());
        // Split at a row, so that each part sees whole rows and their biases.
        self.split(groups * rows * cols, cols, &|lo, hi| {
            // SAFETY: each part takes its own rows of x.
            let x = unsafe { xp.slice(lo, hi) };
            elementwise::bias_act_rows(x, lo / cols.max(1), bias, rows.max(1), cols, act);
        });
    }

    fn act_backward(&mut self, dy: &mut CpuBuf, y: &CpuBuf, act: Act) {
        let n = dy.len().min(y.len());
        let dp = pool::SendPtr(dy.as_mut_ptr());
        self.split(n, 16, &|lo, hi| {
            // SAFETY: each part takes its own range of dy.
            elementwise::act_backward(unsafe { dp.slice(lo, hi) }, &y[lo..hi], act);
        });
    }

    fn bias_grad(&mut self, dy: &CpuBuf, db: &mut CpuBuf, groups: usize, rows: usize, cols: usize) {
        let n = groups * cols;
        assert!(
            dy.len() >= n * rows && db.len() >= n,
            "bias_grad: buffers too short"
        );
        let dp = pool::SendPtr(db.as_mut_ptr());
        // Split by biases: each part reads its columns of dY and writes its own biases.
        self.split_if(n * rows >= PARALLEL_LEN, n, 1, &|lo, hi| {
            // SAFETY: each part takes its own range of db.
            let out = unsafe { dp.slice(lo, hi) };
            elementwise::bias_grad_range(dy, out, lo, rows, cols);
        });
    }

    fn copy_cols(
        &mut self,
        src: &CpuBuf,
        src_cols: usize,
        src_off: usize,
        dst: &mut CpuBuf,
        dst_cols: usize,
        dst_off: usize,
        width: usize,
        rows: usize,
    ) {
        for r in 0..rows {
            let s = r * src_cols + src_off;
            let d = r * dst_cols + dst_off;
            dst[d..d + width].copy_from_slice(&src[s..s + width]);
        }
    }

    fn gather_rows(&mut self, src: &CpuBuf, cols: usize, idx: &Vec<u32>, dst: &mut CpuBuf) {
        for (i, &row) in idx.iter().enumerate() {
            let s = row as usize * cols;
            dst[i * cols..(i + 1) * cols].copy_from_slice(&src[s..s + cols]);
        }
    }

    fn axpby(&mut self, a: f32, x: &CpuBuf, b: f32, y: &mut CpuBuf) {
        let yp = pool::SendPtr(y.as_mut_ptr());
        let n = y.len().min(x.len());
        self.split(n, 16, &|lo, hi| {
            // SAFETY: each part takes its own range of y.
            elementwise::axpby(a, &x[lo..hi], b, unsafe { yp.slice(lo, hi) });
        });
    }

    fn clamp(&mut self, x: &mut CpuBuf, lo: f32, hi: f32) {
        for v in x.iter_mut() {
            *v = v.clamp(lo, hi);
        }
    }

    fn reduce_stack(
        &mut self,
        x: &CpuBuf,
        per: usize,
        len: usize,
        op: StackReduce,
        out: &mut CpuBuf,
    ) {
        elementwise::reduce_stack(x, per, len, op, out);
    }

    fn sq_err_grad(
        &mut self,
        x: &CpuBuf,
        y: &CpuBuf,
        per: usize,
        len: usize,
        scale: f32,
        out: &mut CpuBuf,
        loss: &mut CpuBuf,
    ) {
        elementwise::sq_err_grad(x, y, per, len, scale, out, loss);
    }

    fn td_target(&mut self, q: &mut CpuBuf, r: &CpuBuf, term: &CpuBuf, gamma: f32) {
        for ((q, &r), &d) in q.iter_mut().zip(r).zip(term) {
            *q = r + gamma * (1.0 - d) * *q;
        }
    }

    fn mean_abs(&mut self, x: &CpuBuf, groups: usize, out: &mut CpuBuf) {
        let len = x.len() / groups;
        for (k, o) in out.iter_mut().take(groups).enumerate() {
            *o = x[k * len..(k + 1) * len]
                .iter()
                .map(|v| v.abs())
                .sum::<f32>()
                / len as f32;
        }
    }

    fn scale_by_inv(&mut self, x: &mut CpuBuf, s: &CpuBuf, groups: usize, coef: f32, floor: f32) {
        let len = x.len() / groups;
        for k in 0..groups {
            let f = coef / s[k].max(floor);
            for v in &mut x[k * len..(k + 1) * len] {
                *v *= f;
            }
        }
    }

    fn sum_into(&mut self, x: &CpuBuf, out: &mut CpuBuf, slot: usize, accumulate: bool) {
        let s: f32 = x.iter().sum();
        out[slot] = if accumulate { out[slot] + s } else { s };
    }

    fn fill_normal(&mut self, dst: &mut CpuBuf, seeds: &[u64], counter: u64, std: f32) {
        fill_blocks(dst, seeds, counter, |key, lo| std * rng::normal(key, lo));
    }

    fn fill_uniform(
        &mut self,
        dst: &mut CpuBuf,
        seeds: &[u64],
        counter: u64,
        lo_v: f32,
        hi_v: f32,
    ) {
        fill_blocks(dst, seeds, counter, |key, lo| {
            lo_v + (hi_v - lo_v) * rng::unit(rng::words(key, lo).0)
        });
    }

    fn fill_indices(&mut self, dst: &mut Vec<u32>, seeds: &[u64], counter: u64, n: u32) {
        fill_blocks(dst, seeds, counter, |key, lo| rng::index(key, lo, n));
    }

    fn bias_adam(
        &mut self,
        (dy, grad): (&CpuBuf, &mut CpuBuf),
        (groups, rows, cols): (usize, usize, usize),
        (bias, m, v): (&mut CpuBuf, &mut CpuBuf, &mut CpuBuf),
        st: &AdamStep,
        soft: Option<(&mut CpuBuf, f32)>,
    ) {
        let n = groups * cols;
        let lens = [grad.len(), bias.len(), m.len(), v.len()];
        assert!(
            dy.len() >= n * rows && lens.iter().all(|&l| l >= n),
            "bias_adam: buffers too short"
        );
        let soft = soft.map(|(t, tau)| {
            assert!(t.len() >= n, "bias_adam: target too short");
            (pool::SendPtr(t.as_mut_ptr()), tau)
        });
        let ptrs = [
            grad.as_mut_ptr(),
            bias.as_mut_ptr(),
            m.as_mut_ptr(),
            v.as_mut_ptr(),
        ]
        .map(pool::SendPtr);
        let (simd, consts) = (self.simd, adam::Consts::of(st));
        // One pass in place of `bias_grad`, `adam` and `soft_update` (the same functions on the
        // same elements, so the same bits): split by biases as `bias_grad` is, each part sums
        // its columns of dY, then updates them. An element's Adam and soft update do not depend
        // on where the cut falls (`adam::adam`).
        self.split_if(n * rows >= BIAS_PARALLEL_LEN, n, 1, &|lo, hi| {
            let [g, b, m, v] = ptrs;
            // SAFETY: each part takes its own range of the bias, its moments, gradient and target.
            let (g, b, m, v) = unsafe {
                (
                    g.slice(lo, hi),
                    b.slice(lo, hi),
                    m.slice(lo, hi),
                    v.slice(lo, hi),
                )
            };
            elementwise::bias_grad_range(dy, g, lo, rows, cols);
            adam::adam_with(simd, b, g, m, v, &consts);
            if let Some((t, tau)) = soft {
                // SAFETY: as above, in the target.
                elementwise::axpby(tau, b, 1.0 - tau, unsafe { t.slice(lo, hi) });
            }
        });
    }

    fn matmul_adam(
        &mut self,
        mm: &MatMul,
        a: &CpuBuf,
        b: &CpuBuf,
        grad: &mut CpuBuf,
        (param, m, v): (&mut CpuBuf, &mut CpuBuf, &mut CpuBuf),
        st: &AdamStep,
        soft: Option<(&mut CpuBuf, f32)>,
    ) {
        #[cfg(target_arch = "x86_64")]
        if let Some(how) = matmul::fused_adam(self.simd, mm) {
            let soft = soft.map(|(t, tau)| (&mut **t, tau));
            let params = (&mut **param, &mut **m, &mut **v);
            return matmul::batched_adam(&mut self.pool, mm, (a, b), params, st, soft, how);
        }
        matmul_adam_unfused(self, mm, (a, b, grad), (param, m, v), st, soft);
    }

    fn adam(
        &mut self,
        param: &mut CpuBuf,
        grad: &CpuBuf,
        m: &mut CpuBuf,
        v: &mut CpuBuf,
        st: &AdamStep,
    ) {
        let n = param.len().min(grad.len()).min(m.len()).min(v.len());
        let (pp, mp, vp) = (
            pool::SendPtr(param.as_mut_ptr()),
            pool::SendPtr(m.as_mut_ptr()),
            pool::SendPtr(v.as_mut_ptr()),
        );
        let simd = self.simd;
        self.split(n, 16, &|lo, hi| {
            // SAFETY: each part takes its own range of p, m and v.
            let (p, m, v) = unsafe { (pp.slice(lo, hi), mp.slice(lo, hi), vp.slice(lo, hi)) };
            adam::adam(simd, p, &grad[lo..hi], m, v, st);
        });
    }
}

/// Fills `dst` as `seeds.len()` equal blocks, block j from the stream of `seeds[j]`.
fn fill_blocks<T>(dst: &mut [T], seeds: &[u64], counter: u64, draw: impl Fn(u32, u32) -> T) {
    if seeds.is_empty() || dst.is_empty() {
        return;
    }
    let block = dst.len().div_ceil(seeds.len());
    let lo = counter as u32;
    for (chunk, &seed) in dst.chunks_mut(block).zip(seeds) {
        let key = rng::key(seed, counter);
        for (i, v) in chunk.iter_mut().enumerate() {
            *v = draw(key, lo.wrapping_add(i as u32));
        }
    }
}
