//! The CPU backend: flat `Vec<f32>` buffers, sgemm from `matrixmultiply`, plain loops that the
//! compiler vectorises for everything else.

mod elementwise;
mod matmul;
#[cfg(target_arch = "x86_64")]
mod small_gemm;

use super::backend::{Act, AdamStep, Backend, MatMul, StackReduce};
use super::rng;

/// The CPU backend. Stateless: deterministic for a given seed by construction.
#[derive(Clone, Debug, Default)]
pub struct Cpu;

impl Cpu {
    pub fn new() -> Self {
        Cpu
    }
}

impl Backend for Cpu {
    type Buf = Vec<f32>;
    type Idx = Vec<u32>;

    fn name(&self) -> String {
        "cpu".into()
    }

    fn zeros(&mut self, len: usize) -> Vec<f32> {
        vec![0.0; len]
    }

    fn upload(&mut self, data: &[f32]) -> Vec<f32> {
        data.to_vec()
    }

    fn idx_zeros(&mut self, len: usize) -> Vec<u32> {
        vec![0; len]
    }

    fn write(&mut self, dst: &mut Vec<f32>, data: &[f32]) {
        dst.copy_from_slice(data);
    }

    fn read(&mut self, src: &Vec<f32>) -> Vec<f32> {
        src.clone()
    }

    fn read_idx(&mut self, src: &Vec<u32>) -> Vec<u32> {
        src.clone()
    }

    fn len(&self, buf: &Vec<f32>) -> usize {
        buf.len()
    }

    fn copy(&mut self, src: &Vec<f32>, dst: &mut Vec<f32>) {
        dst.copy_from_slice(src);
    }

    fn fill(&mut self, dst: &mut Vec<f32>, value: f32) {
        dst.fill(value);
    }

    fn matmul(&mut self, mm: &MatMul, a: &Vec<f32>, b: &Vec<f32>, c: &mut Vec<f32>) {
        matmul::batched(mm, a, b, c);
    }

    fn bias_act(
        &mut self,
        x: &mut Vec<f32>,
        bias: &Vec<f32>,
        groups: usize,
        rows: usize,
        cols: usize,
        act: Act,
    ) {
        elementwise::bias_act(x, bias, groups, rows, cols, act);
    }

    fn act_backward(&mut self, dy: &mut Vec<f32>, y: &Vec<f32>, act: Act) {
        elementwise::act_backward(dy, y, act);
    }

    fn bias_grad(
        &mut self,
        dy: &Vec<f32>,
        db: &mut Vec<f32>,
        groups: usize,
        rows: usize,
        cols: usize,
    ) {
        elementwise::bias_grad(dy, db, groups, rows, cols);
    }

    fn copy_cols(
        &mut self,
        src: &Vec<f32>,
        src_cols: usize,
        src_off: usize,
        dst: &mut Vec<f32>,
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

    fn gather_rows(&mut self, src: &Vec<f32>, cols: usize, idx: &Vec<u32>, dst: &mut Vec<f32>) {
        for (i, &row) in idx.iter().enumerate() {
            let s = row as usize * cols;
            dst[i * cols..(i + 1) * cols].copy_from_slice(&src[s..s + cols]);
        }
    }

    fn axpby(&mut self, a: f32, x: &Vec<f32>, b: f32, y: &mut Vec<f32>) {
        elementwise::axpby(a, x, b, y);
    }

    fn clamp(&mut self, x: &mut Vec<f32>, lo: f32, hi: f32) {
        for v in x.iter_mut() {
            *v = v.clamp(lo, hi);
        }
    }

    fn reduce_stack(
        &mut self,
        x: &Vec<f32>,
        per: usize,
        len: usize,
        op: StackReduce,
        out: &mut Vec<f32>,
    ) {
        elementwise::reduce_stack(x, per, len, op, out);
    }

    fn sq_err_grad(
        &mut self,
        x: &Vec<f32>,
        y: &Vec<f32>,
        per: usize,
        len: usize,
        scale: f32,
        out: &mut Vec<f32>,
        loss: &mut Vec<f32>,
    ) {
        elementwise::sq_err_grad(x, y, per, len, scale, out, loss);
    }

    fn td_target(&mut self, q: &mut Vec<f32>, r: &Vec<f32>, term: &Vec<f32>, gamma: f32) {
        for ((q, &r), &d) in q.iter_mut().zip(r).zip(term) {
            *q = r + gamma * (1.0 - d) * *q;
        }
    }

    fn mean_abs(&mut self, x: &Vec<f32>, groups: usize, out: &mut Vec<f32>) {
        let len = x.len() / groups;
        for (k, o) in out.iter_mut().take(groups).enumerate() {
            *o = x[k * len..(k + 1) * len]
                .iter()
                .map(|v| v.abs())
                .sum::<f32>()
                / len as f32;
        }
    }

    fn scale_by_inv(
        &mut self,
        x: &mut Vec<f32>,
        s: &Vec<f32>,
        groups: usize,
        coef: f32,
        floor: f32,
    ) {
        let len = x.len() / groups;
        for k in 0..groups {
            let f = coef / s[k].max(floor);
            for v in &mut x[k * len..(k + 1) * len] {
                *v *= f;
            }
        }
    }

    fn sum_into(&mut self, x: &Vec<f32>, out: &mut Vec<f32>, slot: usize, accumulate: bool) {
        let s: f32 = x.iter().sum();
        out[slot] = if accumulate { out[slot] + s } else { s };
    }

    fn fill_normal(&mut self, dst: &mut Vec<f32>, seed: u64, counter: u64, std: f32) {
        let key = rng::key(seed, counter);
        let lo = counter as u32;
        for (i, v) in dst.iter_mut().enumerate() {
            *v = std * rng::normal(key, lo.wrapping_add(i as u32));
        }
    }

    fn fill_uniform(&mut self, dst: &mut Vec<f32>, seed: u64, counter: u64, lo_v: f32, hi_v: f32) {
        let key = rng::key(seed, counter);
        let lo = counter as u32;
        for (i, v) in dst.iter_mut().enumerate() {
            *v = lo_v + (hi_v - lo_v) * rng::unit(rng::words(key, lo.wrapping_add(i as u32)).0);
        }
    }

    fn fill_indices(&mut self, dst: &mut Vec<u32>, seed: u64, counter: u64, n: u32) {
        let key = rng::key(seed, counter);
        let lo = counter as u32;
        for (i, v) in dst.iter_mut().enumerate() {
            *v = rng::index(key, lo.wrapping_add(i as u32), n);
        }
    }

    fn adam(
        &mut self,
        param: &mut Vec<f32>,
        grad: &Vec<f32>,
        m: &mut Vec<f32>,
        v: &mut Vec<f32>,
        st: &AdamStep,
    ) {
        elementwise::adam(param, grad, m, v, st);
    }
}
