//! `GpuBackend`: visor-core's `Backend` on wgpu compute shaders.
//!
//! Ops are recorded into one open command encoder and submitted together when something is
//! read back (or on `sync`), so a training step is one submission. Errors are sticky: the first
//! one (shader, validation, out of memory, device lost, timeout) is kept with the op and sizes it
//! happened at, later ops are skipped, and [`Backend::error`] reports it.

use std::sync::atomic::{AtomicU64, Ordering};

use visor_core::tensor::{Act, AdamStep, Backend, MatMul, StackReduce, rng};
use wgpu::util::DeviceExt;

use crate::context::{Context, OpTag, Params};
use crate::error::GpuError;
use crate::kernels::{adam, elementwise as ew, groups_1d, matmul, reduce, rng as krng};

static NEXT_ID: AtomicU64 = AtomicU64::new(1);

/// A device buffer of f32 (or u32 for indices) with its element count.
pub struct GpuBuf {
    buf: wgpu::Buffer,
    len: usize,
    id: u64,
}

pub struct GpuBackend {
    ctx: Context,
}

fn act_code(a: Act) -> u32 {
    match a {
        Act::Identity => 0,
        Act::Relu => 1,
        Act::Tanh => 2,
    }
}

fn tag(name: &'static str, s: [usize; 4]) -> OpTag {
    OpTag { name, sizes: s }
}

fn p(u0: [u32; 4], u1: [u32; 4], f0: [f32; 4]) -> Params {
    Params { u0, u1, f0 }
}

/// `(offset, len, seed)` of each of `seeds.len()` equal blocks of a `len`-element fill, as the
/// CPU backend cuts them.
fn blocks(len: usize, seeds: &[u64]) -> impl Iterator<Item = (usize, usize, u64)> + '_ {
    let block = len.div_ceil(seeds.len().max(1)).max(1);
    seeds
        .iter()
        .enumerate()
        .map(move |(j, &s)| (j * block, block.min(len.saturating_sub(j * block)), s))
        .filter(|b| b.1 > 0)
}

impl GpuBackend {
    /// Opens the first adapter; fails with a hint when there is none.
    pub fn new() -> Result<Self, GpuError> {
        Ok(GpuBackend {
            ctx: Context::new()?,
        })
    }

    /// The adapter's name and API.
    pub fn adapter(&self) -> &str {
        &self.ctx.adapter_name
    }

    /// Whether the adapter is a software rasteriser running on the CPU (e.g. Mesa's lavapipe).
    pub fn is_software(&self) -> bool {
        self.ctx.software
    }

    fn buffer(&self, bytes: &[u8], len: usize) -> GpuBuf {
        let usage = wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST;
        // Zero-length buffers cannot be bound; keep 4 bytes behind an empty view.
        let buf = if bytes.is_empty() {
            self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: None,
                size: 4,
                usage,
                mapped_at_creation: false,
            })
        } else {
            self.ctx
                .device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: None,
                    contents: bytes,
                    usage,
                })
        };
        GpuBuf {
            buf,
            len,
            id: NEXT_ID.fetch_add(1, Ordering::Relaxed),
        }
    }

    fn zeroed(&self, len: usize) -> GpuBuf {
        let usage = wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST;
        let buf = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: None,
            size: (len.max(1) * 4) as u64,
            usage,
            mapped_at_creation: false,
        });
        GpuBuf {
            buf,
            len,
            id: NEXT_ID.fetch_add(1, Ordering::Relaxed),
        }
    }

    /// One dispatch per block (stacked agent): block j starts at `offset` and has its own key.
    fn fill_float(
        &mut self,
        dst: &mut GpuBuf,
        seeds: &[u64],
        counter: u64,
        mode: u32,
        f: [f32; 2],
    ) {
        for (offset, len, seed) in blocks(dst.len, seeds) {
            let params = p(
                [len as u32, rng::key(seed, counter), counter as u32, mode],
                [0, offset as u32, 0, 0],
                [f[0], f[1], 0.0, 0.0],
            );
            self.ctx.dispatch(
                tag("fill_random", [len, offset, 0, 0]),
                krng::FILL_FLOAT,
                params,
                &[(&dst.buf, dst.id)],
                groups_1d(len),
            );
        }
    }
}

impl Backend for GpuBackend {
    type Buf = GpuBuf;
    type Idx = GpuBuf;

    fn name(&self) -> String {
        format!("wgpu: {}", self.ctx.adapter_name)
    }

    fn max_buffer_len(&self) -> Option<u64> {
        let limits = self.ctx.device.limits();
        let bytes = limits
            .max_buffer_size
            .min(limits.max_storage_buffer_binding_size);
        Some(bytes / 4)
    }

    fn zeros(&mut self, len: usize) -> GpuBuf {
        self.zeroed(len)
    }

    fn upload(&mut self, data: &[f32]) -> GpuBuf {
        self.buffer(bytemuck::cast_slice(data), data.len())
    }

    fn idx_zeros(&mut self, len: usize) -> GpuBuf {
        self.zeroed(len)
    }

    fn write(&mut self, dst: &mut GpuBuf, data: &[f32]) {
        assert_eq!(dst.len, data.len(), "write: length mismatch");
        // Recorded ops must see the buffer as it was: submit them first.
        self.ctx.flush();
        if !data.is_empty() {
            self.ctx
                .queue
                .write_buffer(&dst.buf, 0, bytemuck::cast_slice(data));
        }
    }

    fn read(&mut self, src: &GpuBuf) -> Vec<f32> {
        let bytes = self.ctx.read_bytes(&src.buf, (src.len * 4) as u64);
        bytemuck::pod_collect_to_vec(&bytes)
    }

    fn read_idx(&mut self, src: &GpuBuf) -> Vec<u32> {
        let bytes = self.ctx.read_bytes(&src.buf, (src.len * 4) as u64);
        bytemuck::pod_collect_to_vec(&bytes)
    }

    fn len(&self, buf: &GpuBuf) -> usize {
        buf.len
    }

    fn copy(&mut self, src: &GpuBuf, dst: &mut GpuBuf) {
        let n = src.len.min(dst.len);
        self.ctx.dispatch(
            tag("copy", [n, 0, 0, 0]),
            ew::COPY,
            p([n as u32, 0, 0, 0], [0; 4], [0.0; 4]),
            &[(&src.buf, src.id), (&dst.buf, dst.id)],
            groups_1d(n),
        );
    }

    fn fill(&mut self, dst: &mut GpuBuf, value: f32) {
        let n = dst.len;
        self.ctx.dispatch(
            tag("fill", [n, 0, 0, 0]),
            ew::FILL_CLAMP,
            p([n as u32, 0, 0, 0], [0; 4], [value, 0.0, 0.0, 0.0]),
            &[(&dst.buf, dst.id)],
            groups_1d(n),
        );
    }

    fn matmul(&mut self, mm: &MatMul, a: &GpuBuf, b: &GpuBuf, c: &mut GpuBuf) {
        let params = p(
            [mm.batch as u32, mm.m as u32, mm.n as u32, mm.k as u32],
            [
                mm.a_t as u32,
                mm.b_t as u32,
                mm.a_div as u32,
                mm.b_div as u32,
            ],
            [if mm.accumulate { 1.0 } else { 0.0 }, 0.0, 0.0, 0.0],
        );
        let groups = [
            mm.n.div_ceil(16) as u32,
            mm.m.div_ceil(16) as u32,
            mm.batch as u32,
        ];
        self.ctx.dispatch(
            tag("matmul", [mm.batch, mm.m, mm.n, mm.k]),
            matmul::MATMUL,
            params,
            &[(&a.buf, a.id), (&b.buf, b.id), (&c.buf, c.id)],
            groups,
        );
    }

    fn bias_act(
        &mut self,
        x: &mut GpuBuf,
        bias: &GpuBuf,
        groups: usize,
        rows: usize,
        cols: usize,
        act: Act,
    ) {
        let params = p(
            [groups as u32, rows as u32, cols as u32, act_code(act)],
            [0; 4],
            [0.0; 4],
        );
        self.ctx.dispatch(
            tag("bias_act", [groups, rows, cols, 0]),
            ew::BIAS_ACT,
            params,
            &[(&bias.buf, bias.id), (&x.buf, x.id)],
            groups_1d(groups * rows * cols),
        );
    }

    fn act_backward(&mut self, dy: &mut GpuBuf, y: &GpuBuf, act: Act) {
        let n = dy.len;
        self.ctx.dispatch(
            tag("act_backward", [n, 0, 0, 0]),
            ew::ACT_BACKWARD,
            p([n as u32, act_code(act), 0, 0], [0; 4], [0.0; 4]),
            &[(&y.buf, y.id), (&dy.buf, dy.id)],
            groups_1d(n),
        );
    }

    fn bias_grad(&mut self, dy: &GpuBuf, db: &mut GpuBuf, groups: usize, rows: usize, cols: usize) {
        let params = p(
            [groups as u32, rows as u32, cols as u32, 0],
            [0; 4],
            [0.0; 4],
        );
        self.ctx.dispatch(
            tag("bias_grad", [groups, rows, cols, 0]),
            ew::BIAS_GRAD,
            params,
            &[(&dy.buf, dy.id), (&db.buf, db.id)],
            groups_1d(groups * cols),
        );
    }

    fn copy_cols(
        &mut self,
        src: &GpuBuf,
        src_cols: usize,
        src_off: usize,
        dst: &mut GpuBuf,
        dst_cols: usize,
        dst_off: usize,
        width: usize,
        rows: usize,
    ) {
        let params = p(
            [
                src_cols as u32,
                src_off as u32,
                dst_cols as u32,
                dst_off as u32,
            ],
            [width as u32, rows as u32, 0, 0],
            [0.0; 4],
        );
        self.ctx.dispatch(
            tag("copy_cols", [src_cols, dst_cols, width, rows]),
            ew::COPY_COLS,
            params,
            &[(&src.buf, src.id), (&dst.buf, dst.id)],
            groups_1d(width * rows),
        );
    }

    fn gather_rows(&mut self, src: &GpuBuf, cols: usize, idx: &GpuBuf, dst: &mut GpuBuf) {
        let params = p([cols as u32, idx.len as u32, 0, 0], [0; 4], [0.0; 4]);
        self.ctx.dispatch(
            tag("gather_rows", [src.len, cols, idx.len, 0]),
            ew::GATHER_ROWS,
            params,
            &[(&src.buf, src.id), (&idx.buf, idx.id), (&dst.buf, dst.id)],
            groups_1d(cols * idx.len),
        );
    }

    fn axpby(&mut self, a: f32, x: &GpuBuf, b: f32, y: &mut GpuBuf) {
        let n = y.len;
        self.ctx.dispatch(
            tag("axpby", [n, 0, 0, 0]),
            ew::AXPBY,
            p([n as u32, 0, 0, 0], [0; 4], [a, b, 0.0, 0.0]),
            &[(&x.buf, x.id), (&y.buf, y.id)],
            groups_1d(n),
        );
    }

    fn clamp(&mut self, x: &mut GpuBuf, lo: f32, hi: f32) {
        let n = x.len;
        self.ctx.dispatch(
            tag("clamp", [n, 0, 0, 0]),
            ew::FILL_CLAMP,
            p([n as u32, 1, 0, 0], [0; 4], [lo, hi, 0.0, 0.0]),
            &[(&x.buf, x.id)],
            groups_1d(n),
        );
    }

    fn reduce_stack(
        &mut self,
        x: &GpuBuf,
        per: usize,
        len: usize,
        op: StackReduce,
        out: &mut GpuBuf,
    ) {
        let groups = x.len / (per * len);
        let code = match op {
            StackReduce::Mean => 0,
            StackReduce::Min => 1,
            StackReduce::Sum => 2,
        };
        let params = p(
            [groups as u32, per as u32, len as u32, code],
            [0; 4],
            [0.0; 4],
        );
        self.ctx.dispatch(
            tag("reduce_stack", [groups, per, len, 0]),
            ew::REDUCE_STACK,
            params,
            &[(&x.buf, x.id), (&out.buf, out.id)],
            groups_1d(groups * len),
        );
    }

    fn sq_err_grad(
        &mut self,
        x: &GpuBuf,
        y: &GpuBuf,
        per: usize,
        len: usize,
        scale: f32,
        out: &mut GpuBuf,
        loss: &mut GpuBuf,
    ) {
        let total = x.len;
        let params = p(
            [total as u32, per as u32, len as u32, 0],
            [0; 4],
            [scale, 0.0, 0.0, 0.0],
        );
        self.ctx.dispatch(
            tag("sq_err_grad", [total, per, len, 0]),
            ew::SQ_ERR_GRAD,
            params,
            &[(&x.buf, x.id), (&y.buf, y.id), (&out.buf, out.id)],
            groups_1d(total),
        );
        let group_len = per * len;
        let groups = total / group_len.max(1);
        let params = p(
            [group_len as u32, 0, 0, 0],
            [per as u32, len as u32, 0, 0],
            [0.0; 4],
        );
        self.ctx.dispatch(
            tag("sq_err_loss", [total, per, len, 0]),
            reduce::REDUCE_GROUPS,
            params,
            &[(&x.buf, x.id), (&y.buf, y.id), (&loss.buf, loss.id)],
            [groups as u32, 1, 1],
        );
    }

    fn td_target(&mut self, q: &mut GpuBuf, r: &GpuBuf, term: &GpuBuf, gamma: f32) {
        let n = q.len;
        self.ctx.dispatch(
            tag("td_target", [n, 0, 0, 0]),
            ew::TD_TARGET,
            p([n as u32, 0, 0, 0], [0; 4], [gamma, 0.0, 0.0, 0.0]),
            &[(&r.buf, r.id), (&term.buf, term.id), (&q.buf, q.id)],
            groups_1d(n),
        );
    }

    fn mean_abs(&mut self, x: &GpuBuf, groups: usize, out: &mut GpuBuf) {
        let len = x.len / groups.max(1);
        self.ctx.dispatch(
            tag("mean_abs", [x.len, groups, 0, 0]),
            reduce::REDUCE_GROUPS,
            p([len as u32, 1, 0, 0], [0; 4], [0.0; 4]),
            &[(&x.buf, x.id), (&x.buf, x.id), (&out.buf, out.id)],
            [groups as u32, 1, 1],
        );
    }

    fn scale_by_inv(&mut self, x: &mut GpuBuf, s: &GpuBuf, groups: usize, coef: f32, floor: f32) {
        let len = x.len / groups.max(1);
        let params = p(
            [groups as u32, len as u32, 0, 0],
            [0; 4],
            [coef, floor, 0.0, 0.0],
        );
        self.ctx.dispatch(
            tag("scale_by_inv", [x.len, groups, 0, 0]),
            ew::SCALE_BY_INV,
            params,
            &[(&s.buf, s.id), (&x.buf, x.id)],
            groups_1d(x.len),
        );
    }

    fn sum_into(&mut self, x: &GpuBuf, out: &mut GpuBuf, slot: usize, accumulate: bool) {
        let params = p(
            [x.len as u32, 2, slot as u32, accumulate as u32],
            [0; 4],
            [0.0; 4],
        );
        self.ctx.dispatch(
            tag("sum_into", [x.len, slot, 0, 0]),
            reduce::REDUCE_GROUPS,
            params,
            &[(&x.buf, x.id), (&x.buf, x.id), (&out.buf, out.id)],
            [1, 1, 1],
        );
    }

    fn fill_normal(&mut self, dst: &mut GpuBuf, seeds: &[u64], counter: u64, std: f32) {
        self.fill_float(dst, seeds, counter, 0, [std, 0.0]);
    }

    fn fill_uniform(&mut self, dst: &mut GpuBuf, seeds: &[u64], counter: u64, lo: f32, hi: f32) {
        self.fill_float(dst, seeds, counter, 1, [lo, hi]);
    }

    fn fill_indices(&mut self, dst: &mut GpuBuf, seeds: &[u64], counter: u64, n: u32) {
        for (offset, len, seed) in blocks(dst.len, seeds) {
            let params = p(
                [len as u32, rng::key(seed, counter), counter as u32, 2],
                [n, offset as u32, 0, 0],
                [0.0; 4],
            );
            self.ctx.dispatch(
                tag("fill_indices", [len, n as usize, offset, 0]),
                krng::FILL_INDEX,
                params,
                &[(&dst.buf, dst.id)],
                groups_1d(len),
            );
        }
    }

    fn adam(
        &mut self,
        param: &mut GpuBuf,
        grad: &GpuBuf,
        m: &mut GpuBuf,
        v: &mut GpuBuf,
        st: &AdamStep,
    ) {
        let bc1 = 1.0 - st.beta1.powi(st.t as i32);
        let bc2_sqrt = (1.0 - st.beta2.powi(st.t as i32)).sqrt();
        let n = param.len;
        let params = p(
            [n as u32, 0, 0, 0],
            [bc2_sqrt.to_bits(), 0, 0, 0],
            [st.lr / bc1, st.beta1, st.beta2, st.eps],
        );
        self.ctx.dispatch(
            tag("adam", [n, st.t as usize, 0, 0]),
            adam::ADAM,
            params,
            &[
                (&grad.buf, grad.id),
                (&param.buf, param.id),
                (&m.buf, m.id),
                (&v.buf, v.id),
            ],
            groups_1d(n),
        );
    }

    fn sync(&mut self) {
        self.ctx.flush();
        self.ctx.wait();
    }

    fn error(&mut self) -> Option<String> {
        self.ctx.error().map(|e| e.to_string())
    }
}
