//! A backend that times every op of another: where a training step's time goes, op by op and
//! shape by shape (`visor bench train --profile`).
//!
//! Whole-step rates say how fast a step is, not what to make faster. A sampling profiler names
//! kernels, and one kernel serves a layer's forward product, another's weight gradient and a
//! third's input gradient alike. [`Profiled`] wraps any [`Backend`] and keeps, for every op and
//! shape, the calls, the time and the work (FLOPs of a product, elements of a pass), so a
//! profile reads as "the critics' 8 × 256 × 256 forward took 16% of the step at 113 GFLOP/s"
//! (two threads of a Zen 3, batch 8: README, Benchmarks).
//! It changes nothing the inner backend computes (every call is passed through as it is, fused
//! ops to the inner backend's fused bodies), so a profiled run trains the same bits. After every
//! op it calls [`Backend::sync`]: free on the CPU; on a GPU it makes each op's time its latency
//! from submission to completion, which is not what the same ops cost queued back to back.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use super::backend::{Act, AdamStep, Backend, MatMul, SplitTimes, StackReduce};

/// One op at one shape, totalled over every call since the last [`Profiled::reset`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct OpTime {
    /// The backend method (`matmul_bias_act`, `adam`, ...).
    pub op: &'static str,
    /// The shape it ran at: for products `G × m×n×k` with the transposes (`ᵀA`, `ᵀB`) and
    /// `+soft` where a soft update rode along; for other ops the length of the buffer they
    /// write (`fill_indices`: its number of streams, one per agent).
    pub shape: String,
    pub calls: u64,
    pub seconds: f64,
    /// A product's FLOPs (2·G·m·n·k a call; for `matmul_adam`, the product's alone).
    pub flops: u64,
    /// Elements the op writes (for `matmul_adam`, the parameters it updates).
    pub elements: u64,
    /// How its calls' two parts ran on the two cores, where the backend split them
    /// ([`Backend::take_split_times`]; zero runs elsewhere).
    pub split: SplitTimes,
}

#[derive(Clone, Copy, PartialEq, Eq, Hash)]
struct Key {
    op: &'static str,
    dims: [usize; 4],
    flags: u8,
}

/// One op and shape of a [`StepProfile`], per training step.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct OpShare {
    pub op: &'static str,
    pub shape: String,
    pub calls_per_step: f64,
    pub us_per_step: f64,
    /// Of the whole step's wall time.
    pub share: f64,
    /// A product's rate (none for other ops).
    pub gflops: Option<f64>,
    /// Time per element written (none for products, whose rate is `gflops`, and for
    /// `fill_indices`; for `matmul_adam`, per parameter updated, its product included).
    pub ns_per_element: Option<f64>,
    /// Its hand-offs to the second core, per step (none for an op never split).
    pub split: Option<SplitShare>,
}

/// [`SplitTimes`] per training step, in µs: where the ops split over two cores spend their time
/// besides their work. Two parts that take unequal time leave one core spinning; on a shared
/// host that is mostly the core that other tenants load, and it moves from run to run.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SplitShare {
    pub runs_per_step: f64,
    /// The caller's own parts and the worker's.
    pub caller_us: f64,
    pub worker_us: f64,
    /// The caller spinning on a worker that finished later.
    pub caller_waited_us: f64,
    /// The worker done first, idle until the caller's part ended.
    pub worker_waited_us: f64,
    /// From each post to the worker starting on it.
    pub late_us: f64,
}

impl SplitShare {
    fn of(t: &SplitTimes, steps: f64) -> Option<Self> {
        let us = |s: f64| s * 1e6 / steps;
        (t.runs > 0).then(|| SplitShare {
            runs_per_step: t.runs as f64 / steps,
            caller_us: us(t.caller_s),
            worker_us: us(t.worker_s),
            caller_waited_us: us(t.caller_waited_s),
            worker_waited_us: us(t.worker_waited_s),
            late_us: us(t.late_s),
        })
    }
}

/// Where the time of `steps` training steps went: every op and shape by time per step, the
/// largest first, and what the step spent outside the backend's ops (the trainer's own code).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct StepProfile {
    pub steps: u64,
    pub us_per_step: f64,
    /// Step time not inside any op, and its share of the step.
    pub outside_us_per_step: f64,
    pub outside_share: f64,
    pub ops: Vec<OpShare>,
    /// Every op's hand-offs together (none where nothing was split).
    pub split: Option<SplitShare>,
}

impl StepProfile {
    /// The profile of `ops` timed over `steps` steps that took `wall` in all.
    pub fn of(ops: &[OpTime], steps: u64, wall: Duration) -> Self {
        let steps = steps.max(1);
        let per = |x: f64| x / steps as f64;
        // A positive step time, so that shares stay finite however short the run.
        let step_s = per(wall.as_secs_f64()).max(1e-12);
        let mut shares: Vec<OpShare> = ops
            .iter()
            .map(|o| OpShare {
                op: o.op,
                shape: o.shape.clone(),
                calls_per_step: per(o.calls as f64),
                us_per_step: per(o.seconds) * 1e6,
                share: per(o.seconds) / step_s,
                gflops: (o.flops > 0 && o.seconds > 0.0).then(|| o.flops as f64 / o.seconds / 1e9),
                ns_per_element: ((o.flops == 0 || o.op == "matmul_adam") && o.elements > 0)
                    .then(|| o.seconds * 1e9 / o.elements as f64),
                split: SplitShare::of(&o.split, steps as f64),
            })
            .collect();
        shares.sort_by(|a, b| b.us_per_step.total_cmp(&a.us_per_step));
        let inside: f64 = shares.iter().map(|s| s.us_per_step).sum();
        let outside = (step_s * 1e6 - inside).max(0.0);
        let all = ops
            .iter()
            .fold(SplitTimes::default(), |t, o| t.plus(o.split));
        StepProfile {
            steps,
            us_per_step: step_s * 1e6,
            outside_us_per_step: outside,
            outside_share: outside / (step_s * 1e6),
            ops: shares,
            split: SplitShare::of(&all, steps as f64),
        }
    }
}

/// See the module docs.
pub struct Profiled<B> {
    inner: B,
    ops: Vec<OpTime>,
    index: HashMap<Key, usize>,
}

impl<B: Backend> Profiled<B> {
    /// Wraps `inner`, timing its ops and, where it splits them over two cores, their parts.
    pub fn new(mut inner: B) -> Self {
        inner.time_splits(true);
        Profiled {
            inner,
            ops: Vec::new(),
            index: HashMap::new(),
        }
    }

    /// Forgets what was timed so far (after a warm-up, say).
    pub fn reset(&mut self) {
        self.ops.clear();
        self.index.clear();
    }

    /// Every op and shape timed since the last reset, in the order first seen.
    pub fn ops(&self) -> &[OpTime] {
        &self.ops
    }

    /// Runs `f` on the inner backend, waits for it, and books its time under `op` at `work`'s
    /// shape.
    fn time<R>(&mut self, op: &'static str, work: Work, f: impl FnOnce(&mut B) -> R) -> R {
        let t0 = Instant::now();
        let out = f(&mut self.inner);
        self.inner.sync();
        let took = t0.elapsed();
        let split = self.inner.take_split_times().unwrap_or_default();
        let key = Key {
            op,
            dims: work.dims,
            flags: work.flags,
        };
        self.book(key, took, work.flops, work.elements, split);
        out
    }

    fn book(&mut self, key: Key, took: Duration, flops: u64, elements: u64, split: SplitTimes) {
        let at = match self.index.get(&key) {
            Some(&i) => i,
            None => {
                self.ops.push(OpTime {
                    op: key.op,
                    shape: shape_label(&key),
                    calls: 0,
                    seconds: 0.0,
                    flops: 0,
                    elements: 0,
                    split: SplitTimes::default(),
                });
                self.index.insert(key, self.ops.len() - 1);
                self.ops.len() - 1
            }
        };
        let e = &mut self.ops[at];
        e.calls += 1;
        e.seconds += took.as_secs_f64();
        e.flops += flops;
        e.elements += elements;
        e.split = e.split.plus(split);
    }
}

/// The label of a key: products as `G × m×n×k` and their transposes, other ops by length.
fn shape_label(key: &Key) -> String {
    let [g, m, n, k] = key.dims;
    if key.flags & PRODUCT == 0 {
        return g.to_string();
    }
    let mut s = format!("{g} × {m}×{n}×{k}");
    if key.flags & A_T != 0 {
        s.push_str(" ᵀA");
    }
    if key.flags & B_T != 0 {
        s.push_str(" ᵀB");
    }
    if key.flags & SOFT != 0 {
        s.push_str(" +soft");
    }
    s
}

const PRODUCT: u8 = 1;
const A_T: u8 = 2;
const B_T: u8 = 4;
const SOFT: u8 = 8;

/// What one call did: the shape it is keyed by, and its FLOPs and elements written.
#[derive(Clone, Copy)]
struct Work {
    dims: [usize; 4],
    flags: u8,
    flops: u64,
    elements: u64,
}

/// A product: keyed by its dimensions and transposes; its FLOPs, and C's elements.
fn product(mm: &MatMul) -> Work {
    let flags = PRODUCT | if mm.a_t { A_T } else { 0 } | if mm.b_t { B_T } else { 0 };
    Work {
        dims: [mm.batch, mm.m, mm.n, mm.k],
        flags,
        flops: mm.flops(),
        elements: (mm.batch * mm.m * mm.n) as u64,
    }
}

/// A pass writing `len` elements.
fn pass(len: usize) -> Work {
    Work {
        dims: [len, 0, 0, 0],
        flags: 0,
        flops: 0,
        elements: len as u64,
    }
}

impl<B: Backend> Backend for Profiled<B> {
    type Buf = B::Buf;
    type Idx = B::Idx;

    fn name(&self) -> String {
        format!("{} (profiled)", self.inner.name())
    }
    fn kernels(&self) -> String {
        self.inner.kernels()
    }
    fn memory_available(&self) -> Option<u64> {
        self.inner.memory_available()
    }
    fn max_buffer_len(&self) -> Option<u64> {
        self.inner.max_buffer_len()
    }
    fn zeros(&mut self, len: usize) -> B::Buf {
        self.inner.zeros(len)
    }
    fn upload(&mut self, data: &[f32]) -> B::Buf {
        self.inner.upload(data)
    }
    fn upload_vec(&mut self, data: Vec<f32>) -> B::Buf {
        self.inner.upload_vec(data)
    }
    fn upload_vec_moves(&self) -> bool {
        self.inner.upload_vec_moves()
    }
    fn idx_zeros(&mut self, len: usize) -> B::Idx {
        self.inner.idx_zeros(len)
    }
    fn write(&mut self, dst: &mut B::Buf, data: &[f32]) {
        self.inner.write(dst, data)
    }
    fn read(&mut self, src: &B::Buf) -> Vec<f32> {
        let n = self.inner.len(src);
        self.time("read", pass(n), |b| b.read(src))
    }
    fn read_idx(&mut self, src: &B::Idx) -> Vec<u32> {
        self.inner.read_idx(src)
    }
    fn len(&self, buf: &B::Buf) -> usize {
        self.inner.len(buf)
    }

    fn copy(&mut self, src: &B::Buf, dst: &mut B::Buf) {
        let n = self.inner.len(dst);
        self.time("copy", pass(n), |b| b.copy(src, dst))
    }
    fn fill(&mut self, dst: &mut B::Buf, value: f32) {
        let n = self.inner.len(dst);
        self.time("fill", pass(n), |b| b.fill(dst, value))
    }
    fn matmul(&mut self, mm: &MatMul, a: &B::Buf, b: &B::Buf, c: &mut B::Buf) {
        self.time("matmul", product(mm), |be| be.matmul(mm, a, b, c))
    }
    fn bias_act(
        &mut self,
        x: &mut B::Buf,
        bias: &B::Buf,
        groups: usize,
        rows: usize,
        cols: usize,
        act: Act,
    ) {
        let n = groups * rows * cols;
        self.time("bias_act", pass(n), |b| {
            b.bias_act(x, bias, groups, rows, cols, act)
        })
    }
    fn act_backward(&mut self, dy: &mut B::Buf, y: &B::Buf, act: Act) {
        let n = self.inner.len(dy);
        self.time("act_backward", pass(n), |b| b.act_backward(dy, y, act))
    }
    fn bias_grad(&mut self, dy: &B::Buf, db: &mut B::Buf, groups: usize, rows: usize, cols: usize) {
        let n = groups * cols;
        self.time("bias_grad", pass(n), |b| {
            b.bias_grad(dy, db, groups, rows, cols)
        })
    }
    #[allow(clippy::too_many_arguments)]
    fn copy_cols(
        &mut self,
        src: &B::Buf,
        src_cols: usize,
        src_off: usize,
        dst: &mut B::Buf,
        dst_cols: usize,
        dst_off: usize,
        width: usize,
        rows: usize,
    ) {
        let n = width * rows;
        self.time("copy_cols", pass(n), |b| {
            b.copy_cols(src, src_cols, src_off, dst, dst_cols, dst_off, width, rows)
        })
    }
    fn gather_rows(&mut self, src: &B::Buf, cols: usize, idx: &B::Idx, dst: &mut B::Buf) {
        let n = self.inner.len(dst);
        self.time("gather_rows", pass(n), |b| {
            b.gather_rows(src, cols, idx, dst)
        })
    }
    fn axpby(&mut self, a: f32, x: &B::Buf, b: f32, y: &mut B::Buf) {
        let n = self.inner.len(y);
        self.time("axpby", pass(n), |be| be.axpby(a, x, b, y))
    }
    fn clamp(&mut self, x: &mut B::Buf, lo: f32, hi: f32) {
        let n = self.inner.len(x);
        self.time("clamp", pass(n), |b| b.clamp(x, lo, hi))
    }
    fn reduce_stack(
        &mut self,
        x: &B::Buf,
        per: usize,
        len: usize,
        op: StackReduce,
        out: &mut B::Buf,
    ) {
        let n = self.inner.len(out);
        self.time("reduce_stack", pass(n), |b| {
            b.reduce_stack(x, per, len, op, out)
        })
    }
    #[allow(clippy::too_many_arguments)]
    fn sq_err_grad(
        &mut self,
        x: &B::Buf,
        y: &B::Buf,
        per: usize,
        len: usize,
        scale: f32,
        out: &mut B::Buf,
        loss: &mut B::Buf,
    ) {
        let n = self.inner.len(out);
        self.time("sq_err_grad", pass(n), |b| {
            b.sq_err_grad(x, y, per, len, scale, out, loss)
        })
    }
    fn td_target(&mut self, q: &mut B::Buf, r: &B::Buf, term: &B::Buf, gamma: f32) {
        let n = self.inner.len(q);
        self.time("td_target", pass(n), |b| b.td_target(q, r, term, gamma))
    }
    fn mean_abs(&mut self, x: &B::Buf, groups: usize, out: &mut B::Buf) {
        self.time("mean_abs", pass(groups), |b| b.mean_abs(x, groups, out))
    }
    fn scale_by_inv(&mut self, x: &mut B::Buf, s: &B::Buf, groups: usize, coef: f32, floor: f32) {
        let n = self.inner.len(x);
        self.time("scale_by_inv", pass(n), |b| {
            b.scale_by_inv(x, s, groups, coef, floor)
        })
    }
    fn sum_into(&mut self, x: &B::Buf, out: &mut B::Buf, slot: usize, accumulate: bool) {
        self.time("sum_into", pass(1), |b| {
            b.sum_into(x, out, slot, accumulate)
        })
    }
    fn fill_normal(&mut self, dst: &mut B::Buf, seeds: &[u64], counter: u64, std: f32) {
        let n = self.inner.len(dst);
        self.time("fill_normal", pass(n), |b| {
            b.fill_normal(dst, seeds, counter, std)
        })
    }
    fn fill_uniform(&mut self, dst: &mut B::Buf, seeds: &[u64], counter: u64, lo: f32, hi: f32) {
        let n = self.inner.len(dst);
        self.time("fill_uniform", pass(n), |b| {
            b.fill_uniform(dst, seeds, counter, lo, hi)
        })
    }
    fn fill_indices(&mut self, dst: &mut B::Idx, seeds: &[u64], counter: u64, n: u32) {
        // An index buffer's length is not known here: keyed by its streams, no element count.
        let work = Work {
            elements: 0,
            ..pass(seeds.len())
        };
        self.time("fill_indices", work, |b| {
            b.fill_indices(dst, seeds, counter, n)
        })
    }
    fn adam(
        &mut self,
        param: &mut B::Buf,
        grad: &B::Buf,
        m: &mut B::Buf,
        v: &mut B::Buf,
        step: &AdamStep,
    ) {
        let n = self.inner.len(param);
        self.time("adam", pass(n), |b| b.adam(param, grad, m, v, step))
    }
    fn matmul_bias_act(
        &mut self,
        mm: &MatMul,
        a: &B::Buf,
        b: &B::Buf,
        c: &mut B::Buf,
        bias: &B::Buf,
        act: Act,
    ) {
        self.time("matmul_bias_act", product(mm), |be| {
            be.matmul_bias_act(mm, a, b, c, bias, act)
        })
    }
    fn matmul_act_backward(
        &mut self,
        mm: &MatMul,
        abc: (&B::Buf, &B::Buf, &mut B::Buf),
        y: &B::Buf,
        act: Act,
    ) {
        self.time("matmul_act_backward", product(mm), |be| {
            be.matmul_act_backward(mm, abc, y, act)
        })
    }
    #[allow(clippy::too_many_arguments)]
    fn matmul_adam(
        &mut self,
        mm: &MatMul,
        a: &B::Buf,
        b: &B::Buf,
        grad: &mut B::Buf,
        pmv: (&mut B::Buf, &mut B::Buf, &mut B::Buf),
        step: &AdamStep,
        soft: Option<(&mut B::Buf, f32)>,
    ) {
        // C's elements are the parameters it updates.
        let mut work = product(mm);
        if soft.is_some() {
            work.flags |= SOFT;
        }
        self.time("matmul_adam", work, |be| {
            be.matmul_adam(mm, a, b, grad, pmv, step, soft)
        })
    }
    fn bias_adam(
        &mut self,
        dg: (&B::Buf, &mut B::Buf),
        shape: (usize, usize, usize),
        bmv: (&mut B::Buf, &mut B::Buf, &mut B::Buf),
        step: &AdamStep,
        soft: Option<(&mut B::Buf, f32)>,
    ) {
        let mut work = pass(shape.0 * shape.2);
        if soft.is_some() {
            work.flags |= SOFT;
        }
        self.time("bias_adam", work, |b| {
            b.bias_adam(dg, shape, bmv, step, soft)
        })
    }
    fn soft_update(&mut self, src: &B::Buf, target: &mut B::Buf, tau: f32) {
        let n = self.inner.len(target);
        self.time("soft_update", pass(n), |b| b.soft_update(src, target, tau))
    }
    fn sync(&mut self) {
        self.inner.sync()
    }
    fn error(&mut self) -> Option<String> {
        self.inner.error()
    }
}
