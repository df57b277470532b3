//! The learned controller: a trained actor in the loop of the paper's Figure 3.

use super::Controller;
use crate::algo::{Algo, Policy};

pub struct PolicyController {
    pub policy: Policy,
    label: String,
    /// Weights transposed to `[in, out]`, so the inner loop is an axpy over outputs, which
    /// vectorises (a dot product is a float reduction the compiler may not reorder). This is
    /// what keeps one control step in the browser well under 50 µs.
    wt: Vec<Vec<f32>>,
    x: Vec<f32>,
    y: Vec<f32>,
}

impl PolicyController {
    pub fn new(policy: Policy) -> Self {
        let label = match policy.config.algo {
            Algo::Mnmd3bc => "MN-MD3+BC",
            Algo::Td3bc => "TD3+BC",
        };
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
        PolicyController {
            label: label.into(),
            policy,
            wt,
            x: vec![0.0; width],
            y: vec![0.0; width],
        }
    }
}

impl Controller for PolicyController {
    fn name(&self) -> String {
        self.label.clone()
    }
    fn reset(&mut self) {}
    fn act(&mut self, s: &[f64], dq: &mut [f64]) {
        let p = &self.policy;
        p.input_into(s, &mut self.x);
        let last = p.layers.len() - 1;
        for (li, (l, wt)) in p.layers.iter().zip(&self.wt).enumerate() {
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
        for (o, v) in dq.iter_mut().zip(&self.x) {
            *o = (*v * p.action_bound) as f64;
        }
    }
}
