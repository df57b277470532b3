//! Calibrated image-based visual servoing: the classical controller with the *true* model (the
//! feature Jacobian ∂f/∂q from the camera and arm models), by damped least squares. It is the
//! calibrated reference the paper argues one can do without.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::Controller;
use crate::rig::Rig;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IbvsConfig {
    /// Fraction of the feature error corrected per step.
    pub gain: f64,
    /// Damping of the least-squares inverse (in feature units).
    pub damping: f64,
}

impl Default for IbvsConfig {
    fn default() -> Self {
        IbvsConfig {
            gain: 0.8,
            damping: 1.0,
        }
    }
}

pub struct Ibvs {
    rig: Rig,
    cfg: IbvsConfig,
}

impl Ibvs {
    pub fn new(rig: Rig, cfg: IbvsConfig) -> Self {
        Ibvs { rig, cfg }
    }

    /// `∂f/∂q` (3 × n) at joints `q`: camera Jacobian times the arm's position Jacobian.
    pub fn feature_jacobian(&self, q: &[f64]) -> DMatrix<f64> {
        let p = self.rig.arm.tool_point(q);
        let jc = self.rig.camera.feature_jacobian(&p);
        let jc = DMatrix::from_fn(3, 3, |r, c| jc[(r, c)]);
        jc * self.rig.arm.jacobian(q)
    }
}

impl Controller for Ibvs {
    fn name(&self) -> String {
        "IBVS (calibrated)".into()
    }
    fn reset(&mut self) {}
    fn act(&mut self, s: &[f64], dq: &mut [f64]) {
        let n = self.rig.arm.n();
        let q = &s[6..6 + n];
        let j = self.feature_jacobian(q);
        let e = DVector::from_column_slice(&[s[3] - s[0], s[4] - s[1], s[5] - s[2]]);
        let jjt =
            &j * j.transpose() + DMatrix::identity(3, 3) * (self.cfg.damping * self.cfg.damping);
        let step = match jjt.try_inverse() {
            Some(inv) => j.transpose() * inv * e * self.cfg.gain,
            None => DVector::zeros(n),
        };
        dq.copy_from_slice(step.as_slice());
    }
}
