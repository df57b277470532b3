//! The tensor `Backend` trait: the few ops MLP actor-critic training needs, shaped for *stacked*
//! networks.
//!
//! A stacked linear layer holds `G` independent weight matrices `[G, in, out]`, so M critics, or
//! K agents × M critics, run as one batched matmul. Buffers are flat `f32` arrays allocated once;
//! ops take explicit dimensions (BLAS style) and write into caller-owned outputs, so a training
//! step allocates nothing. The algorithm is written once against this trait; only binaries pick a
//! backend.

/// Activation fused into [`Backend::bias_act`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Act {
    Identity,
    Relu,
    Tanh,
}

/// Reduction over the stack axis of `[G, len]` in groups: `out[k, :] = red_{j<per} x[k·per + j, :]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StackReduce {
    Mean,
    Min,
    Sum,
}

/// A batched matmul `C[g] (+)= op(A[g / a_div]) · op(B[g / b_div])` for `g < batch`.
///
/// After the optional transposes, `op(A)` is `m × k` and `op(B)` is `k × n`, all row-major and
/// contiguous per group. `a_div`/`b_div` let one input be shared by several groups: the same
/// minibatch of states feeds the M critics of one agent with `a_div = M`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MatMul {
    pub batch: usize,
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub a_t: bool,
    pub b_t: bool,
    pub a_div: usize,
    pub b_div: usize,
    /// Add into C instead of overwriting it.
    pub accumulate: bool,
}

impl MatMul {
    /// `C[g] = A[g] · B[g]`, no sharing, no transposes.
    pub fn new(batch: usize, m: usize, n: usize, k: usize) -> Self {
        MatMul {
            batch,
            m,
            n,
            k,
            a_t: false,
            b_t: false,
            a_div: 1,
            b_div: 1,
            accumulate: false,
        }
    }

    /// Floating-point operations of this call (2·m·n·k per group).
    pub fn flops(&self) -> u64 {
        2 * (self.batch * self.m * self.n * self.k) as u64
    }
}

/// How the hand-offs of some ops ran on the two cores ([`Backend::time_splits`]), in seconds
/// summed over them: where a split op's time goes besides its work, which whole-op timers
/// cannot tell apart.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct SplitTimes {
    /// Hand-offs whose second part the worker ran (those the caller took back from a late
    /// worker, and ops run whole on one core, are not counted).
    pub runs: u64,
    /// The caller's own part, and the worker's, of those.
    pub caller_s: f64,
    pub worker_s: f64,
    /// The caller spinning on the worker after its own part (the worker's part ending later).
    pub caller_waited_s: f64,
    /// The worker done before the caller's part was (idle until the next job).
    pub worker_waited_s: f64,
    /// From the post to the worker starting its part: its wake-up and the job's hand-over.
    pub late_s: f64,
}

impl SplitTimes {
    /// The sum of two records.
    pub fn plus(self, o: SplitTimes) -> SplitTimes {
        SplitTimes {
            runs: self.runs + o.runs,
            caller_s: self.caller_s + o.caller_s,
            worker_s: self.worker_s + o.worker_s,
            caller_waited_s: self.caller_waited_s + o.caller_waited_s,
            worker_waited_s: self.worker_waited_s + o.worker_waited_s,
            late_s: self.late_s + o.late_s,
        }
    }
}

/// Adam hyperparameters with `torch.optim.Adam` semantics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamStep {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// 1-based step count, for the bias corrections.
    pub t: u32,
}

/// The tensor backend.
pub trait Backend {
    /// A flat f32 buffer living on the backend.
    type Buf;
    /// A flat u32 buffer (minibatch indices).
    type Idx;

    /// Human-readable name (e.g. "cpu", "wgpu: NVIDIA H100").
    fn name(&self) -> String;

    /// The kernels that sum this backend's products (e.g. "cpu avx2"): with the configuration
    /// and the seed they set a run's bits, where the thread count does not. A checkpoint
    /// records them, so that a resume on other kernels can say that it will not end with an
    /// uninterrupted run's weights.
    fn kernels(&self) -> String {
        self.name()
    }

    /// Bytes the backend can still allocate, where it can tell (the CPU: the memory the OS and
    /// any cgroup limit leave). A trainer checks its buffers against it before it allocates, so
    /// that networks too big for the machine are an error that names them, not an allocation
    /// abort or the OOM killer's `kill -9` halfway through.
    fn memory_available(&self) -> Option<u64> {
        None
    }
    /// The longest buffer, in elements, the backend can allocate (a GPU's buffer and binding
    /// limits), where it has one.
    fn max_buffer_len(&self) -> Option<u64> {
        None
    }

    fn zeros(&mut self, len: usize) -> Self::Buf;
    fn upload(&mut self, data: &[f32]) -> Self::Buf;
    /// [`upload`](Self::upload) of a host vector the caller is done with: a backend whose
    /// buffers live in host memory takes it as it is, so building a trainer never holds the
    /// data twice.
    fn upload_vec(&mut self, data: Vec<f32>) -> Self::Buf {
        self.upload(&data)
    }
    /// Whether [`upload_vec`](Self::upload_vec) keeps the host vector as the buffer (no new
    /// memory): a trainer built from a dataset it owns then needs no room for the data.
    fn upload_vec_moves(&self) -> bool {
        false
    }
    fn idx_zeros(&mut self, len: usize) -> Self::Idx;
    fn write(&mut self, dst: &mut Self::Buf, data: &[f32]);
    /// Copies a buffer back to the host: the only readback, used for logging and saving.
    fn read(&mut self, src: &Self::Buf) -> Vec<f32>;
    fn read_idx(&mut self, src: &Self::Idx) -> Vec<u32>;
    fn len(&self, buf: &Self::Buf) -> usize;

    /// `dst = src`.
    fn copy(&mut self, src: &Self::Buf, dst: &mut Self::Buf);
    /// Sets every element to `value`.
    fn fill(&mut self, dst: &mut Self::Buf, value: f32);

    /// See [`MatMul`].
    fn matmul(&mut self, mm: &MatMul, a: &Self::Buf, b: &Self::Buf, c: &mut Self::Buf);

    /// `x[g, r, c] = act(x[g, r, c] + bias[g, c])` over `[groups, rows, cols]`.
    fn bias_act(
        &mut self,
        x: &mut Self::Buf,
        bias: &Self::Buf,
        groups: usize,
        rows: usize,
        cols: usize,
        act: Act,
    );
    /// `dy *= act'(·)` expressed through the activation's *output* `y`.
    fn act_backward(&mut self, dy: &mut Self::Buf, y: &Self::Buf, act: Act);
    /// `db[g, c] = Σ_r dy[g, r, c]`.
    fn bias_grad(
        &mut self,
        dy: &Self::Buf,
        db: &mut Self::Buf,
        groups: usize,
        rows: usize,
        cols: usize,
    );

    /// Copies a block of columns: for every row r < rows,
    /// `dst[r·dst_cols + dst_off + j] = src[r·src_cols + src_off + j]`, j < width.
    #[allow(clippy::too_many_arguments)]
    fn copy_cols(
        &mut self,
        src: &Self::Buf,
        src_cols: usize,
        src_off: usize,
        dst: &mut Self::Buf,
        dst_cols: usize,
        dst_off: usize,
        width: usize,
        rows: usize,
    );

    /// Row gather in groups: `dst[g, i, :] = src[idx[g·rows + i], :]` with `cols` columns, where
    /// `idx` holds `groups · rows` row numbers of `src`.
    fn gather_rows(&mut self, src: &Self::Buf, cols: usize, idx: &Self::Idx, dst: &mut Self::Buf);

    /// `y = a·x + b·y`.
    fn axpby(&mut self, a: f32, x: &Self::Buf, b: f32, y: &mut Self::Buf);
    /// `x = clamp(x, lo, hi)`.
    fn clamp(&mut self, x: &mut Self::Buf, lo: f32, hi: f32);
    /// Stack reduction over groups of `per` (see [`StackReduce`]); `x` is `[G, len]`, `out` is
    /// `[G / per, len]`.
    fn reduce_stack(
        &mut self,
        x: &Self::Buf,
        per: usize,
        len: usize,
        op: StackReduce,
        out: &mut Self::Buf,
    );
    /// `out[g, i] = scale · (x[g, i] − y[(g / per), i])`: the gradient of a squared error against a
    /// target shared by `per` stacked predictions; also writes `Σ (x − y)²` per target group into
    /// `loss[g / per]` (accumulated over its members).
    #[allow(clippy::too_many_arguments)]
    fn sq_err_grad(
        &mut self,
        x: &Self::Buf,
        y: &Self::Buf,
        per: usize,
        len: usize,
        scale: f32,
        out: &mut Self::Buf,
        loss: &mut Self::Buf,
    );
    /// TD target `y = r + γ · (1 − term) · q` in place on `q`; all three are laid out alike.
    fn td_target(&mut self, q: &mut Self::Buf, r: &Self::Buf, term: &Self::Buf, gamma: f32);
    /// `out[k] = mean |x[k, :]|` over `[groups, len]`.
    fn mean_abs(&mut self, x: &Self::Buf, groups: usize, out: &mut Self::Buf);
    /// `x[k, :] *= coef / max(s[k], floor)` over `[groups, len]`: divides by a per-group scalar
    /// that lives on the device (TD3+BC's mean |Q|) without reading it back.
    fn scale_by_inv(
        &mut self,
        x: &mut Self::Buf,
        s: &Self::Buf,
        groups: usize,
        coef: f32,
        floor: f32,
    );
    /// `Σ x` into `out[0]` (accumulating when `accumulate`).
    fn sum_into(&mut self, x: &Self::Buf, out: &mut Self::Buf, slot: usize, accumulate: bool);

    /// Standard normals from the counter-based generator. `dst` is `seeds.len()` equal blocks
    /// (one per stacked agent); element i of block j gets stream position `counter + i` under
    /// `seeds[j]`, so every backend draws the same numbers and a stacked agent draws exactly
    /// what a run of its seed alone would.
    fn fill_normal(&mut self, dst: &mut Self::Buf, seeds: &[u64], counter: u64, std: f32);
    /// Uniform `[lo, hi)` from the same generator, blocks as in `fill_normal`.
    fn fill_uniform(&mut self, dst: &mut Self::Buf, seeds: &[u64], counter: u64, lo: f32, hi: f32);
    /// Uniform integers in `[0, n)` from the same generator, blocks as in `fill_normal`.
    fn fill_indices(&mut self, dst: &mut Self::Idx, seeds: &[u64], counter: u64, n: u32);

    /// One Adam update of `param` from `grad` with moment buffers `m`, `v`.
    fn adam(
        &mut self,
        param: &mut Self::Buf,
        grad: &Self::Buf,
        m: &mut Self::Buf,
        v: &mut Self::Buf,
        step: &AdamStep,
    );
    /// A layer's forward pass: [`matmul`] then [`bias_act`] over `[mm.batch, mm.m, mm.n]` with
    /// `bias` `[mm.batch, mm.n]`. A backend may apply the bias and activation to each block of
    /// C as it finishes it (the CPU does, giving the same bits) instead of in a second pass.
    ///
    /// [`matmul`]: Backend::matmul
    /// [`bias_act`]: Backend::bias_act
    fn matmul_bias_act(
        &mut self,
        mm: &MatMul,
        a: &Self::Buf,
        b: &Self::Buf,
        c: &mut Self::Buf,
        bias: &Self::Buf,
        act: Act,
    ) {
        self.matmul(mm, a, b, c);
        self.bias_act(c, bias, mm.batch, mm.m, mm.n, act);
    }

    /// An input gradient taken on through the activation below it: [`matmul`] then
    /// [`act_backward`] of C with `y` (laid out like C). A backend may apply the activation's
    /// derivative to each part of C as it finishes it (the CPU does, giving the same bits).
    ///
    /// [`matmul`]: Backend::matmul
    /// [`act_backward`]: Backend::act_backward
    fn matmul_act_backward(
        &mut self,
        mm: &MatMul,
        (a, b, c): (&Self::Buf, &Self::Buf, &mut Self::Buf),
        y: &Self::Buf,
        act: Act,
    ) {
        self.matmul(mm, a, b, c);
        self.act_backward(c, y, act);
    }

    /// A weight gradient and the Adam step it feeds: `grad = op(A)·op(B)` as [`matmul`]
    /// computes it, then [`adam`] on `param` with it, then, with `soft = Some((target, τ))`,
    /// [`soft_update`] of `target` from the new `param`. A backend may apply the update straight
    /// from the product without storing it, and the soft update in the same pass (the CPU does,
    /// giving the same bits), so `grad` is scratch: its contents afterwards are unspecified.
    ///
    /// [`matmul`]: Backend::matmul
    /// [`adam`]: Backend::adam
    /// [`soft_update`]: Backend::soft_update
    #[allow(clippy::too_many_arguments)]
    fn matmul_adam(
        &mut self,
        mm: &MatMul,
        a: &Self::Buf,
        b: &Self::Buf,
        grad: &mut Self::Buf,
        (param, m, v): (&mut Self::Buf, &mut Self::Buf, &mut Self::Buf),
        step: &AdamStep,
        soft: Option<(&mut Self::Buf, f32)>,
    ) {
        matmul_adam_unfused(self, mm, (a, b, grad), (param, m, v), step, soft);
    }

    /// A layer's bias gradient and the Adam step it feeds: [`bias_grad`] of `dy` (`[groups,
    /// rows, cols]`) into `grad`, then [`adam`] on `bias` with it, then, with `soft = Some((target,
    /// τ))`, [`soft_update`] of `target` from the new bias. A backend may take the three in one
    /// pass (the CPU does, giving the same bits): a bias is a few hundred values, so each op's
    /// own cost outweighed its work.
    ///
    /// [`bias_grad`]: Backend::bias_grad
    /// [`adam`]: Backend::adam
    /// [`soft_update`]: Backend::soft_update
    fn bias_adam(
        &mut self,
        (dy, grad): (&Self::Buf, &mut Self::Buf),
        (groups, rows, cols): (usize, usize, usize),
        (bias, m, v): (&mut Self::Buf, &mut Self::Buf, &mut Self::Buf),
        step: &AdamStep,
        soft: Option<(&mut Self::Buf, f32)>,
    ) {
        self.bias_grad(dy, grad, groups, rows, cols);
        self.adam(bias, grad, m, v, step);
        if let Some((target, tau)) = soft {
            self.soft_update(bias, target, tau);
        }
    }

    /// `target = τ · src + (1 − τ) · target` (eq. 10–11).
    fn soft_update(&mut self, src: &Self::Buf, target: &mut Self::Buf, tau: f32) {
        self.axpby(tau, src, 1.0 - tau, target);
    }

    /// Waits for queued work (a no-op on the CPU).
    fn sync(&mut self) {}

    /// Starts (`true`) or stops timing the two parts of every op this backend splits over two
    /// cores, for [`Backend::take_split_times`] (`visor bench train --profile` turns it on). A
    /// no-op where nothing is split.
    fn time_splits(&mut self, _on: bool) {}

    /// How the ops split over two cores since the last call ran there, while
    /// [`Backend::time_splits`] is on; `None` where nothing is timed.
    fn take_split_times(&mut self) -> Option<SplitTimes> {
        None
    }

    /// The first error the device reported (shader, validation, out of memory, device lost,
    /// timeout), naming the op and sizes. Devices fail asynchronously, so ops cannot return it;
    /// callers check here at log points. Always `None` on the CPU.
    fn error(&mut self) -> Option<String> {
        None
    }
}

/// [`Backend::matmul_adam`] as its three separate ops: the trait's default, and what a backend
/// that fuses some shapes runs for the rest.
pub fn matmul_adam_unfused<B: Backend + ?Sized>(
    be: &mut B,
    mm: &MatMul,
    (a, b, grad): (&B::Buf, &B::Buf, &mut B::Buf),
    (param, m, v): (&mut B::Buf, &mut B::Buf, &mut B::Buf),
    step: &AdamStep,
    soft: Option<(&mut B::Buf, f32)>,
) {
    be.matmul(mm, a, b, grad);
    be.adam(param, grad, m, v, step);
    if let Some((target, tau)) = soft {
        be.soft_update(param, target, tau);
    }
}
