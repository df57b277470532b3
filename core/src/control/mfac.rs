//! Compact-form dynamic-linearisation model-free adaptive control for MIMO systems (Hou & Jin),
//! the paper's baseline, with Table 3's parameters.
//!
//! Input u = q (controlled joints), output y = f (features). The pseudo-Jacobian Φ (3 × n) is
//! estimated online from input/output increments only: no camera or arm model.
//!
//! The paper does not give the initial estimate Φ(1). Here it comes from what a practitioner can
//! do without calibration: at the start of an episode the controller makes one small probing
//! move per joint (`probe` rad) and takes the observed feature change as that joint's column.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::Controller;

/// MFAC parameters (Table 3) and the probing move.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MfacConfig {
    pub rho: f64,
    pub eta: f64,
    pub mu: f64,
    pub lambda: f64,
    /// Probing move per joint for Φ(1) (rad).
    pub probe: f64,
    /// Features are divided by this before the controller sees them (1 = Table 3's raw pixels
    /// and millimetres). With Φ in feature units per radian, ‖Φ‖² ≫ λ on raw features and λ stops
    /// mattering; scaled to units of about 100 px/mm, Φ is of order one and λ damps as intended.
    pub feature_scale: f64,
    /// Which control law turns Φ and the error into a step (Table 3's is `compact`).
    pub law: MfacLaw,
    /// Update Φ with the joint increment actually made (read from the joints in the state)
    /// instead of the commanded one. They differ when the action bound or a joint limit clips
    /// the command, and then Φ learns from a move that never happened. Off in Table 3's MFAC.
    pub measured_du: bool,
    /// Largest joint step the controller commands (rad; infinite = none). A longer step is
    /// scaled down as a whole, keeping its direction, instead of being clipped joint by joint
    /// by the action bound, which turns it. Off in Table 3's MFAC.
    pub max_step: f64,
    /// Return each probed joint before probing the next (Table 3's MFAC); without it probing
    /// takes n steps instead of 2n, and the arm ends n · probe rad from where it started.
    pub probe_return: bool,
}

/// The control law. Both minimise MFAC's one-step criterion
/// `‖y* − y(k+1)‖² + λ ‖Δu(k)‖²` with `y(k+1) = y(k) + Φ Δu(k)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MfacLaw {
    /// Hou & Jin's compact form: `Δu = ρ Φᵀ e / (λ + ‖Φ‖²)`, the criterion's minimiser with
    /// `ΦᵀΦ` replaced by the scalar `‖Φ‖²` (exact for one output). With three features the gain
    /// along each direction is `ρ σᵢ² / (λ + Σ σ²)`, so weakly observed directions (depth) are
    /// corrected far more slowly than strong ones, whatever ρ.
    #[default]
    Compact,
    /// The criterion's exact minimiser, `Δu = ρ Φᵀ (ΦΦᵀ + λ I)⁻¹ e`: a damped least-squares step
    /// on the estimated pseudo-Jacobian, which corrects every direction at the same rate. Same
    /// estimator, same parameters, no model.
    Exact,
}

impl Default for MfacConfig {
    fn default() -> Self {
        MfacConfig {
            rho: 0.05,
            eta: 1.096,
            mu: 0.92,
            lambda: 1.56,
            probe: 0.01,
            feature_scale: 1.0,
            law: MfacLaw::Compact,
            measured_du: false,
            max_step: f64::INFINITY,
            probe_return: true,
        }
    }
}

pub struct Mfac {
    cfg: MfacConfig,
    label: String,
    n: usize,
    phi: DMatrix<f64>,
    phi0: DMatrix<f64>,
    /// Probing phase: which joint is being probed next (n = done).
    probing: usize,
    prev_y: Option<DVector<f64>>,
    prev_du: DVector<f64>,
    /// The joints at the previous step (for `measured_du`).
    prev_q: Vec<f64>,
}

impl Mfac {
    /// "MFAC" in tables and figures.
    pub fn new(cfg: MfacConfig, n: usize) -> Self {
        Self::labelled(cfg, n, "MFAC")
    }

    pub fn labelled(cfg: MfacConfig, n: usize, label: &str) -> Self {
        Mfac {
            cfg,
            label: label.into(),
            n,
            phi: DMatrix::zeros(3, n),
            phi0: DMatrix::zeros(3, n),
            probing: 0,
            prev_y: None,
            prev_du: DVector::zeros(n),
            prev_q: Vec::with_capacity(n),
        }
    }

    /// The current pseudo-Jacobian estimate.
    pub fn phi(&self) -> &DMatrix<f64> {
        &self.phi
    }

    /// Probing step k's move: which joint, and which way.
    fn probe_move(&self, k: usize) -> (usize, f64) {
        match self.cfg.probe_return {
            true if k % 2 == 1 => (k / 2, -1.0),
            true => (k / 2, 1.0),
            false => (k, 1.0),
        }
    }

    /// The joint whose outward probe the features at probing step k answer, if any.
    fn probed_joint(&self, k: usize) -> Option<usize> {
        match self.cfg.probe_return {
            true => (k % 2 == 1).then_some(k / 2),
            false => k.checked_sub(1),
        }
    }
}

impl Controller for Mfac {
    fn name(&self) -> String {
        self.label.clone()
    }

    fn reset(&mut self) {
        self.probing = 0;
        self.prev_y = None;
        self.prev_du.fill(0.0);
        self.prev_q.clear();
        self.phi.fill(0.0);
        self.phi0.fill(0.0);
    }

    fn act(&mut self, s: &[f64], dq: &mut [f64]) {
        let y = DVector::from_column_slice(&s[..3]) / self.cfg.feature_scale;
        let y_star = DVector::from_column_slice(&s[3..6]) / self.cfg.feature_scale;
        // The last step's increment as the joints report it (see `measured_du`).
        let q = &s[6..6 + self.n];
        if self.cfg.measured_du && self.prev_q.len() == self.n {
            for (j, d) in self.prev_du.iter_mut().enumerate() {
                *d = q[j] - self.prev_q[j];
            }
        }
        self.prev_q.clear();
        self.prev_q.extend_from_slice(q);
        // Probing: move joint i by +probe, read the response next step, then move back (or,
        // without `probe_return`, go straight on to the next joint, and to control once the
        // last response is read).
        let probe_steps = if self.cfg.probe_return {
            2 * self.n
        } else {
            self.n
        };
        if self.probing <= probe_steps {
            if let (Some(prev), Some(j)) = (&self.prev_y, self.probed_joint(self.probing)) {
                let col = (&y - prev) / self.cfg.probe;
                self.phi0.set_column(j, &col);
            }
            if self.probing < probe_steps {
                let (j, sign) = self.probe_move(self.probing);
                dq.fill(0.0);
                dq[j] = sign * self.cfg.probe;
                self.probing += 1;
                self.prev_y = Some(y);
                self.prev_du = DVector::from_column_slice(dq);
                return;
            }
            self.phi = self.phi0.clone();
            self.probing += 1;
            if !self.cfg.probe_return {
                // The last probe's response is in Φ already: no update from it.
                self.prev_y = None;
            }
        }
        // Φ(k) = Φ(k−1) + η (Δy − Φ Δu) Δuᵀ / (μ + ‖Δu‖²)
        if let Some(prev) = &self.prev_y {
            let du = &self.prev_du;
            let dy = &y - prev;
            let dn = du.norm_squared();
            if dn > 1e-12 {
                let innov = &dy - &self.phi * du;
                self.phi += innov * du.transpose() * (self.cfg.eta / (self.cfg.mu + dn));
            }
            // Reset to Φ(1) when the estimate degenerates (vanishes or blows up).
            let norm = self.phi.norm();
            let norm0 = self.phi0.norm();
            if !norm.is_finite() || norm < 0.1 * norm0 || norm > 10.0 * norm0 {
                self.phi = self.phi0.clone();
            }
        }
        let e = &y_star - &y;
        let mut step = match self.cfg.law {
            // u(k) = u(k−1) + ρ Φᵀ (y* − y) / (λ + ‖Φ‖²)
            MfacLaw::Compact => {
                self.phi.transpose()
                    * e
                    * (self.cfg.rho / (self.cfg.lambda + self.phi.norm_squared()))
            }
            // u(k) = u(k−1) + ρ Φᵀ (ΦΦᵀ + λ I)⁻¹ (y* − y)
            MfacLaw::Exact => {
                let m = &self.phi * self.phi.transpose()
                    + DMatrix::identity(3, 3) * self.cfg.lambda.max(1e-9);
                match m.cholesky() {
                    Some(c) => self.phi.transpose() * c.solve(&e) * self.cfg.rho,
                    None => DVector::zeros(self.n),
                }
            }
        };
        let amax = step.amax();
        if amax > self.cfg.max_step {
            step *= self.cfg.max_step / amax;
        }
        dq.copy_from_slice(step.as_slice());
        self.prev_y = Some(y);
        self.prev_du = step;
    }
}
