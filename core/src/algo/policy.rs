//! A trained actor on the host: normalisation, the MLP, the action bound. This is what the
//! controllers, `visor act` and the browser run; it needs no backend.

use super::config::TrainConfig;
use super::encoding::InputMap;
use super::trainer::Normalizer;
use crate::error::{Error, Result};
use crate::rig::RigSpec;

/// One dense layer in PyTorch's layout: `weight` is `[out, in]`.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseLayer {
    pub inp: usize,
    pub out: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// The deployable policy.
#[derive(Clone, Debug, PartialEq)]
pub struct Policy {
    pub layers: Vec<DenseLayer>,
    /// Applied to `[f, f*, q]` before `norm`.
    pub input: InputMap,
    pub norm: Normalizer,
    /// Actions are `action_bound · tanh(·)`.
    pub action_bound: f32,
    pub rig: RigSpec,
    pub config: TrainConfig,
    /// Training steps behind these weights.
    pub step: u64,
}

impl Policy {
    pub fn state_dim(&self) -> usize {
        self.layers[0].inp
    }

    pub fn action_dim(&self) -> usize {
        self.layers.last().map_or(0, |l| l.out)
    }

    /// Checks that layer shapes chain and match the normaliser.
    pub fn validate(&self) -> Result<()> {
        if self.layers.is_empty() {
            return Err(Error::config("policy", "has no layers"));
        }
        for (i, l) in self.layers.iter().enumerate() {
            if l.weight.len() != l.inp * l.out || l.bias.len() != l.out {
                return Err(Error::ShapeMismatch {
                    what: format!("actor layer {i}"),
                    expected: l.inp * l.out,
                    got: l.weight.len(),
                });
            }
            if i > 0 && self.layers[i - 1].out != l.inp {
                return Err(Error::ShapeMismatch {
                    what: format!("actor layer {i} input"),
                    expected: self.layers[i - 1].out,
                    got: l.inp,
                });
            }
        }
        let s = self.state_dim();
        if self.norm.mean.len() != s || self.norm.std.len() != s {
            return Err(Error::ShapeMismatch {
                what: "normalisation stats".into(),
                expected: s,
                got: self.norm.mean.len(),
            });
        }
        if self.norm.std.iter().any(|&v| !(v > 0.0)) {
            return Err(Error::config("obs_std", "must be positive"));
        }
        if !(self.input.error_clip > 0.0) {
            return Err(Error::config("error_clip", "must be positive"));
        }
        if s < 6 {
            return Err(Error::config(
                "state_dim",
                format!("must be at least 6, got {s}"),
            ));
        }
        Ok(())
    }

    /// The network's input for `state` (`[f, f*, q]`) into `x`: the encoding, its clip, then
    /// the normalisation. The one place the controllers, `visor act` and the browser map a state.
    pub fn input_into(&self, state: &[f64], x: &mut [f32]) {
        let s = self.state_dim();
        self.input.encode(&state[..s], &mut x[..s]);
        self.norm.apply_in_place(&mut x[..s]);
    }

    /// `Δq = bound · π(normalise(s))`, in f32 as trained, into `out`; `scratch` avoids allocation
    /// (two buffers of the widest layer).
    pub fn act_into(&self, state: &[f64], out: &mut [f64], scratch: &mut [Vec<f32>; 2]) {
        let s = self.state_dim();
        let width = self
            .layers
            .iter()
            .map(|l| l.out.max(l.inp))
            .max()
            .unwrap_or(s);
        for b in scratch.iter_mut() {
            b.resize(width, 0.0);
        }
        let [x, y] = scratch;
        self.input_into(state, x);
        forward_in_place(&self.layers, x, y, true);
        for (o, v) in out.iter_mut().zip(x.iter()) {
            // Weights near f32's limits or a vanishing obs_std (a file can hold either) overflow
            // to Inf and then NaN; such an action is no move, never NaN (found by fuzzing).
            *o = if v.is_finite() {
                (*v * self.action_bound) as f64
            } else {
                0.0
            };
        }
    }

    /// Convenience wrapper of [`act_into`](Self::act_into) that allocates.
    pub fn act(&self, state: &[f64]) -> Result<Vec<f64>> {
        if state.len() != self.state_dim() {
            return Err(Error::ShapeMismatch {
                what: "state".into(),
                expected: self.state_dim(),
                got: state.len(),
            });
        }
        if let Some(i) = state.iter().position(|v| !v.is_finite()) {
            return Err(Error::config(
                "state",
                format!("component {i} is not finite"),
            ));
        }
        let mut out = vec![0.0; self.action_dim()];
        let mut scratch = [Vec::new(), Vec::new()];
        self.act_into(state, &mut out, &mut scratch);
        Ok(out)
    }
}

/// The dense layers' forward pass on `x` (ReLU between layers; the output layer `tanh` for an
/// actor, linear for a critic), with `y` as the other buffer; both must hold the widest layer.
/// The output is left in `x[..last.out]`.
fn forward_in_place(layers: &[DenseLayer], x: &mut Vec<f32>, y: &mut Vec<f32>, tanh_out: bool) {
    let last = layers.len().saturating_sub(1);
    for (li, l) in layers.iter().enumerate() {
        for (o, yo) in y.iter_mut().enumerate().take(l.out) {
            let w = &l.weight[o * l.inp..(o + 1) * l.inp];
            let mut acc = l.bias[o];
            for i in 0..l.inp {
                acc += w[i] * x[i];
            }
            *yo = if li < last {
                acc.max(0.0)
            } else if tanh_out {
                acc.tanh()
            } else {
                acc
            };
        }
        std::mem::swap(x, y);
    }
}

/// The actor with its weights transposed to `[in, out]`, for a policy that runs every control
/// step: the inner loop is an axpy over outputs, which vectorises, while each output still sums
/// `bias + w_0 x_0 + w_1 x_1 + ...` in order, so the actions are bit for bit those of
/// [`Policy::act_into`]. (A dot product per output is a float reduction the compiler may not
/// reorder; for the default 256-wide layers it cost about 75 µs an action against about 30.)
#[derive(Clone, Debug)]
pub struct FastActor {
    wt: Vec<Vec<f32>>,
    x: Vec<f32>,
    y: Vec<f32>,
}

impl FastActor {
    pub fn new(policy: &Policy) -> Self {
        let wt = policy
            .layers
            .iter()
            .map(|l| {
                let mut t = vec![0f32; l.inp * l.out];
                for o in 0..l.out {
                    for i in 0..l.inp {
                        t[i * l.out + o] = l.weight[o * l.inp + i];
                    }
                }
                t
            })
            .collect();
        let width = policy
            .layers
            .iter()
            .map(|l| l.inp.max(l.out))
            .max()
            .unwrap_or(0);
        FastActor {
            wt,
            x: vec![0.0; width],
            y: vec![0.0; width],
        }
    }

    /// `scale · bound · π(normalise(s))` into `out` (non-finite actions as 0, as
    /// [`Policy::act_into`]); `policy` must be the one this was built from.
    pub fn act(&mut self, policy: &Policy, state: &[f64], out: &mut [f64], scale: f64) {
        policy.input_into(state, &mut self.x);
        let last = policy.layers.len() - 1;
        for (li, (l, wt)) in policy.layers.iter().zip(&self.wt).enumerate() {
            let y = &mut self.y[..l.out];
            y.copy_from_slice(&l.bias);
            for (i, &xi) in self.x[..l.inp].iter().enumerate() {
                for (yo, &w) in y.iter_mut().zip(&wt[i * l.out..(i + 1) * l.out]) {
                    *yo += w * xi;
                }
            }
            if li == last {
                y.iter_mut().for_each(|v| *v = v.tanh());
            } else {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            std::mem::swap(&mut self.x, &mut self.y);
        }
        for (o, v) in out.iter_mut().zip(&self.x) {
            *o = if v.is_finite() {
                (*v * policy.action_bound) as f64 * scale
            } else {
                0.0
            };
        }
    }
}

/// A host forward pass of `x` through dense layers, allocating: for studies that evaluate an
/// actor or a critic away from the training step (see [`forward_in_place`]).
pub fn mlp_forward(layers: &[DenseLayer], x: &[f32], tanh_out: bool) -> Vec<f32> {
    let width = layers
        .iter()
        .map(|l| l.inp.max(l.out))
        .max()
        .unwrap_or(0)
        .max(x.len());
    let (mut a, mut b) = (vec![0f32; width], vec![0f32; width]);
    a[..x.len()].copy_from_slice(x);
    forward_in_place(layers, &mut a, &mut b, tanh_out);
    a.truncate(layers.last().map_or(x.len(), |l| l.out));
    a
}
