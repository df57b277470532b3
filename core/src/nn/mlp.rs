//! A stacked MLP with a hand-written backward pass and activation caches allocated once.

use super::linear::StackedLinear;
use crate::tensor::{Act, AdamStep, Backend, MatMul};

/// What a backward pass does with the weights.
enum Weights<'a, B: Backend> {
    /// Stores their gradients.
    Grads,
    /// Applies one Adam step with them (fused where the backend can), then the soft update of
    /// the target network, when given, from the new weights.
    Adam(&'a AdamStep, Option<(&'a mut StackedMlp<B>, f32)>),
}

/// `G` stacked MLPs `in → hidden… → out`, ReLU between layers and `out_act` at the end.
pub struct StackedMlp<B: Backend> {
    pub groups: usize,
    pub rows: usize,
    pub layers: Vec<StackedLinear<B>>,
    pub out_act: Act,
    /// Output of every layer, `[G, rows, out_i]`.
    pub h: Vec<B::Buf>,
    /// Gradient w.r.t. every layer's output (pre-activation after `act_backward`).
    pub d: Vec<B::Buf>,
    /// Gradient w.r.t. the input, `[G, rows, in]`, when asked for.
    pub dx: B::Buf,
    /// How many groups share one input block in the last `forward` (kept for `backward`).
    x_div: usize,
}

impl<B: Backend> StackedMlp<B> {
    /// `streams[g]` seeds member g (see [`StackedLinear::new`]); layer l of member g draws from
    /// `(seed, counter + l · 2³²)`.
    pub fn new(
        be: &mut B,
        rows: usize,
        sizes: &[usize],
        out_act: Act,
        streams: &[(u64, u64)],
        trainable: bool,
    ) -> Self {
        let groups = streams.len();
        let mut layers = Vec::new();
        let mut h = Vec::new();
        let mut d = Vec::new();
        for (l, w) in sizes.windows(2).enumerate() {
            let layer_streams: Vec<_> = streams
                .iter()
                .map(|&(s, c)| (s, c + ((l as u64) << 32)))
                .collect();
            layers.push(StackedLinear::new(
                be,
                w[0],
                w[1],
                &layer_streams,
                trainable,
            ));
            h.push(be.zeros(groups * rows * w[1]));
            d.push(be.zeros(groups * rows * w[1]));
        }
        let dx = be.zeros(if trainable {
            groups * rows * sizes[0]
        } else {
            0
        });
        StackedMlp {
            groups,
            rows,
            layers,
            out_act,
            h,
            d,
            dx,
            x_div: 1,
        }
    }

    fn act(&self, i: usize) -> Act {
        if i + 1 == self.layers.len() {
            self.out_act
        } else {
            Act::Relu
        }
    }

    /// Forward pass; `x` is `[G / x_div, rows, in]` (one input block shared by `x_div` groups).
    /// Returns the output buffer `[G, rows, out]`.
    pub fn forward(&mut self, be: &mut B, x: &B::Buf, x_div: usize) -> &B::Buf {
        self.x_div = x_div;
        for i in 0..self.layers.len() {
            let l = &self.layers[i];
            let mm = MatMul {
                a_div: if i == 0 { x_div } else { 1 },
                ..MatMul::new(self.groups, self.rows, l.out, l.inp)
            };
            let act = self.act(i);
            let (before, after) = self.h.split_at_mut(i);
            let input = if i == 0 { x } else { &before[i - 1] };
            be.matmul_bias_act(&mm, input, &l.w, &mut after[0], &l.b, act);
        }
        self.h.last().expect("at least one layer")
    }

    /// The buffer the caller fills with ∂L/∂output before [`backward`](Self::backward).
    pub fn grad_out(&mut self) -> &mut B::Buf {
        self.d.last_mut().expect("at least one layer")
    }

    /// Backward pass from `grad_out()` through the activations of the last `forward(x)`.
    /// `weights`: compute parameter gradients; `input`: compute `dx`. The actor update needs only
    /// the critics' input gradients, so it skips their weight gradients.
    pub fn backward(&mut self, be: &mut B, x: &B::Buf, weights: bool, input: bool) {
        self.backward_with(be, x, weights.then_some(Weights::Grads), input);
    }

    /// Backward pass and one Adam step on every layer, then, with `soft = Some((target, τ))`, the
    /// soft update of `target` (`backward(x, true, false)`, [`adam`](Self::adam) and
    /// `target.soft_update_from(self, τ)`, with the same result): each layer's weight gradient
    /// goes straight into its update through [`Backend::matmul_adam`], after the layer's input
    /// gradient has used the old weights, so a backend that fuses them passes over the weights
    /// once.
    pub fn backward_adam(
        &mut self,
        be: &mut B,
        x: &B::Buf,
        st: &AdamStep,
        soft: Option<(&mut StackedMlp<B>, f32)>,
    ) {
        self.backward_with(be, x, Some(Weights::Adam(st, soft)), false);
    }

    fn backward_with(
        &mut self,
        be: &mut B,
        x: &B::Buf,
        mut weights: Option<Weights<B>>,
        input: bool,
    ) {
        let n = self.layers.len();
        // The output layer's activation here; each layer below takes its own in the product
        // that makes its gradient.
        let out_act = self.act(n - 1);
        be.act_backward(&mut self.d[n - 1], &self.h[n - 1], out_act);
        for i in (0..n).rev() {
            let below = i.checked_sub(1).map(|j| self.act(j));
            let l = &mut self.layers[i];
            if i > 0 || input {
                // d_in[g] = d[g] · W[g]ᵀ  (rows × out) · (out × in), before W changes.
                let mm = MatMul {
                    b_t: true,
                    ..MatMul::new(self.groups, self.rows, l.inp, l.out)
                };
                let (before, after) = self.d.split_at_mut(i);
                match below {
                    None => be.matmul(&mm, &after[0], &l.w, &mut self.dx),
                    Some(act) => be.matmul_act_backward(
                        &mm,
                        (&after[0], &l.w, &mut before[i - 1]),
                        &self.h[i - 1],
                        act,
                    ),
                }
            }
            let Some(weights) = weights.as_mut() else {
                continue;
            };
            let g = l
                .grads
                .as_mut()
                .expect("backward on a non-trainable network");
            let input_buf = if i == 0 { x } else { &self.h[i - 1] };
            let a_div = if i == 0 { self.x_div } else { 1 };
            // gW[g] = in[g]ᵀ · d[g]  (in × rows) · (rows × out)
            let mm = MatMul {
                a_t: true,
                a_div,
                ..MatMul::new(self.groups, l.inp, l.out, self.rows)
            };
            let shape = (self.groups, self.rows, l.out);
            match weights {
                Weights::Grads => {
                    be.bias_grad(&self.d[i], &mut g.gb, shape.0, shape.1, shape.2);
                    be.matmul(&mm, input_buf, &self.d[i], &mut g.gw);
                }
                Weights::Adam(st, soft) => {
                    let soft_w = soft.as_mut().map(|(t, tau)| (&mut t.layers[i].w, *tau));
                    let params = (&mut l.w, &mut g.mw, &mut g.vw);
                    be.matmul_adam(&mm, input_buf, &self.d[i], &mut g.gw, params, st, soft_w);
                    let soft_b = soft.as_mut().map(|(t, tau)| (&mut t.layers[i].b, *tau));
                    let bias = (&mut l.b, &mut g.mb, &mut g.vb);
                    be.bias_adam((&self.d[i], &mut g.gb), shape, bias, st, soft_b);
                }
            }
        }
    }

    /// Parameters of the whole stack (weights and biases of every member).
    pub fn param_count(&self) -> usize {
        self.layers
            .iter()
            .map(|l| self.groups * (l.inp * l.out + l.out))
            .sum()
    }

    /// FLOPs of one forward pass.
    pub fn forward_flops(&self) -> u64 {
        self.layers
            .iter()
            .map(|l| 2 * (self.groups * self.rows * l.inp * l.out) as u64)
            .sum()
    }

    pub fn adam(&mut self, be: &mut B, st: &AdamStep) {
        for l in &mut self.layers {
            l.adam(be, st);
        }
    }

    pub fn soft_update_from(&mut self, be: &mut B, src: &Self, tau: f32) {
        for (t, s) in self.layers.iter_mut().zip(&src.layers) {
            t.soft_update_from(be, s, tau);
        }
    }

    pub fn copy_from(&mut self, be: &mut B, src: &Self) {
        for (t, s) in self.layers.iter_mut().zip(&src.layers) {
            t.copy_from(be, s);
        }
    }
}
