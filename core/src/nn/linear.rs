//! A stacked linear layer: `G` independent `in × out` layers evaluated as one batched matmul.

use crate::tensor::{AdamStep, Backend, rng};

/// Weights `[G, in, out]` (so that `y = x · W + b`), bias `[G, out]`, their gradients and Adam
/// moments (the latter only when trainable).
pub struct StackedLinear<B: Backend> {
    pub groups: usize,
    pub inp: usize,
    pub out: usize,
    pub w: B::Buf,
    pub b: B::Buf,
    pub grads: Option<Grads<B>>,
}

/// Gradients and Adam moments of one layer.
pub struct Grads<B: Backend> {
    pub gw: B::Buf,
    pub gb: B::Buf,
    pub mw: B::Buf,
    pub vw: B::Buf,
    pub mb: B::Buf,
    pub vb: B::Buf,
}

impl<B: Backend> StackedLinear<B> {
    /// PyTorch's default `nn.Linear` initialisation: `kaiming_uniform_(a = √5)` on the weight,
    /// which is U(−1/√in, 1/√in), and the bias from the same bound.
    ///
    /// `streams[g]` = (seed, counter) of group g: each stacked member draws from its own stream,
    /// so agent k of a batched run starts from the weights a lone run with its seed would.
    /// Initialisation runs once, on the host, and is uploaded.
    pub fn new(
        be: &mut B,
        inp: usize,
        out: usize,
        streams: &[(u64, u64)],
        trainable: bool,
    ) -> Self {
        let groups = streams.len();
        let bound = 1.0 / (inp as f32).sqrt();
        let mut wh = vec![0f32; groups * inp * out];
        let mut bh = vec![0f32; groups * out];
        for (g, &(seed, counter)) in streams.iter().enumerate() {
            let key = rng::key(seed, counter);
            let lo = counter as u32;
            let u = |i: usize| {
                -bound + 2.0 * bound * rng::unit(rng::words(key, lo.wrapping_add(i as u32)).0)
            };
            // Drawn in PyTorch's [out, in] order, stored transposed as [in, out].
            for o in 0..out {
                for i in 0..inp {
                    wh[g * inp * out + i * out + o] = u(o * inp + i);
                }
            }
            for o in 0..out {
                bh[g * out + o] = u(inp * out + o);
            }
        }
        // Copied, not handed over: the CPU backend's own buffers start on a cache line, which
        // the product kernels' row loads want, and a host vector does not.
        let w = be.upload(&wh);
        let b = be.upload(&bh);
        let grads = trainable.then(|| Grads {
            gw: be.zeros(groups * inp * out),
            gb: be.zeros(groups * out),
            mw: be.zeros(groups * inp * out),
            vw: be.zeros(groups * inp * out),
            mb: be.zeros(groups * out),
            vb: be.zeros(groups * out),
        });
        StackedLinear {
            groups,
            inp,
            out,
            w,
            b,
            grads,
        }
    }

    /// One Adam step on weights and bias from the stored gradients.
    pub fn adam(&mut self, be: &mut B, st: &AdamStep) {
        let g = self.grads.as_mut().expect("adam on a non-trainable layer");
        be.adam(&mut self.w, &g.gw, &mut g.mw, &mut g.vw, st);
        be.adam(&mut self.b, &g.gb, &mut g.mb, &mut g.vb, st);
    }

    /// `self = τ · src + (1 − τ) · self`.
    pub fn soft_update_from(&mut self, be: &mut B, src: &Self, tau: f32) {
        be.soft_update(&src.w, &mut self.w, tau);
        be.soft_update(&src.b, &mut self.b, tau);
    }

    /// `self = src` (parameters only).
    pub fn copy_from(&mut self, be: &mut B, src: &Self) {
        be.copy(&src.w, &mut self.w);
        be.copy(&src.b, &mut self.b);
    }
}
