//! The step a robot may be sent: within the action bound and the joint limits, finite.
//!
//! The servo environment clamps whatever it is given, but a user's own control loop (another
//! simulator, a real arm, the policy server) may not: [`Bounded`] puts the same clamp on the
//! controller's side, so that no controller it wraps ever commands a step outside the bound or
//! the limits, whatever the state (a target far away, behind the camera, out of the image, NaN
//! from a lost feature) or the policy's weights. Joint limits are the robot's own, known without
//! any camera calibration, so an uncalibrated controller may use them.

use super::Controller;

/// The bound on every joint's step and the controlled joints' limits.
#[derive(Clone, Debug, PartialEq)]
pub struct StepLimits {
    pub bound: f64,
    pub limits: Vec<(f64, f64)>,
}

impl StepLimits {
    pub fn new(bound: f64, limits: Vec<(f64, f64)>) -> Self {
        StepLimits { bound, limits }
    }

    /// Clamps `dq` in place for joints at `q`: a non-finite step (or joint) moves nothing; each
    /// step is cut to ±bound, then so that `q + dq` stays within the joint's limits (a joint
    /// already outside its limits may move back toward them, by at most the bound).
    pub fn apply(&self, q: &[f64], dq: &mut [f64]) {
        let b = self.bound;
        for (i, d) in dq.iter_mut().enumerate() {
            let qi = q.get(i).copied().unwrap_or(f64::NAN);
            if !d.is_finite() || !qi.is_finite() {
                *d = 0.0;
                continue;
            }
            *d = d.clamp(-b, b);
            if let Some(&(lo, hi)) = self.limits.get(i) {
                let to = qi + *d;
                if to > hi || to < lo {
                    *d = (to.clamp(lo, hi) - qi).clamp(-b, b);
                }
            }
        }
    }
}

/// A controller whose every step is clamped by [`StepLimits`].
pub struct Bounded<C> {
    pub inner: C,
    pub limits: StepLimits,
    /// The controlled joints' offset in the state `[f, f*, q]`.
    q_at: usize,
}

impl<C: Controller> Bounded<C> {
    pub fn new(inner: C, limits: StepLimits) -> Self {
        Bounded {
            inner,
            limits,
            q_at: 6,
        }
    }
}

impl<C: Controller> Controller for Bounded<C> {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn reset(&mut self) {
        self.inner.reset();
    }
    fn act(&mut self, s: &[f64], dq: &mut [f64]) {
        self.inner.act(s, dq);
        self.limits.apply(s.get(self.q_at..).unwrap_or(&[]), dq);
    }
}
