//! The learned controller: a trained actor in the loop of the paper's Figure 3.

use super::Controller;
use crate::algo::{Algo, Policy};

pub struct PolicyController {
    pub policy: Policy,
    label: String,
    scratch: [Vec<f32>; 2],
}

impl PolicyController {
    pub fn new(policy: Policy) -> Self {
        let label = match policy.config.algo {
            Algo::Mnmd3bc => "MN-MD3+BC",
            Algo::Td3bc => "TD3+BC",
        };
        PolicyController {
            label: label.into(),
            policy,
            scratch: [Vec::new(), Vec::new()],
        }
    }

    /// Overrides the label (e.g. to tell apart policies trained on different datasets).
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = label.into();
        self
    }
}

impl Controller for PolicyController {
    fn name(&self) -> String {
        self.label.clone()
    }
    fn reset(&mut self) {}
    fn act(&mut self, s: &[f64], dq: &mut [f64]) {
        self.policy.act_into(s, dq, &mut self.scratch);
    }
}
