//! Controllers: what turns the state `[f, f*, q]` into a joint increment `Δq`.
//!
//! Every controller's output passes through the action bound and joint limits ([`StepLimits`],
//! in the evaluation runner, and again in `ServoEnv::step`), so none gets an advantage from
//! larger moves; [`Bounded`] gives a user's own loop the same guarantee.

mod bounded;
mod ibvs;
mod mfac;
mod policy;

pub use bounded::{Bounded, StepLimits};
pub use ibvs::{Ibvs, IbvsConfig};
pub use mfac::{Mfac, MfacConfig, MfacLaw};
pub use policy::{GuardConfig, PolicyController};

/// A feedback controller over the servo state.
pub trait Controller {
    /// Short label used in tables and figures (e.g. "MN-MD3+BC").
    fn name(&self) -> String;
    /// Forgets everything learned online (a new episode).
    fn reset(&mut self);
    /// The joint increment for state `s = [f, f*, q]` (eq. 12) into `dq`.
    fn act(&mut self, s: &[f64], dq: &mut [f64]);
}

/// Outputs zero: the sanity floor every controller must beat.
#[derive(Clone, Debug, Default)]
pub struct Zero;

impl Controller for Zero {
    fn name(&self) -> String {
        "zero".into()
    }
    fn reset(&mut self) {}
    fn act(&mut self, _s: &[f64], dq: &mut [f64]) {
        dq.fill(0.0);
    }
}
