//! Where the error comes from: a controller as a one-step inverse model.
//!
//! From random visible poses, a target is placed where a random joint change of a given size
//! would put the tool: within one step of the action bound (near), 1–3 steps (mid) or 3–8 steps
//! away (far). One action is taken, and the share of the feature error it removes is measured:
//! 1 − ‖f(q + a) − f*‖ / ‖f(q) − f*‖. A perfect one-step inverse model scores 1 on near
//! targets; on far ones the bound caps what any controller can remove in one step, so the
//! calibrated IBVS step is the reference there.

use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::Serialize;

use super::stats::{Estimate, estimate};
use crate::algo::Policy;
use crate::camera::feature_distance;
use crate::control::{Controller, Ibvs, IbvsConfig, PolicyController};
use crate::dataset::random_visible_joints;
use crate::env::{EnvConfig, ServoEnv};
use crate::error::Result;
use crate::rig::Rig;

/// The one-step test's cases per bin and seed in `visor reproduce`'s report (and the defaults of
/// `visor inspect policy`, so that it prints the report's figures for the same file).
pub const ONE_STEP_CASES: usize = 200;
pub const ONE_STEP_SEED: u64 = 11;

/// The distance bins, in multiples of the action bound per joint.
pub const BINS: [(&str, f64, f64); 3] = [("near", 0.2, 1.0), ("mid", 1.0, 3.0), ("far", 3.0, 8.0)];

/// One bin's result for one controller.
#[derive(Clone, Debug, Serialize)]
pub struct StepBin {
    pub bin: String,
    /// Mean starting error ‖f(q) − f*‖ of the bin's cases.
    pub start_error: f64,
    /// Share of the error one action removes (1 = all; negative = the action made it worse).
    pub removed: Estimate,
}

/// The one-step test of `ctrl` on `cases` random cases per bin (deterministic in `seed`).
pub fn one_step(
    rig: &Rig,
    ctrl: &mut dyn Controller,
    cases: usize,
    seed: u64,
) -> Result<Vec<StepBin>> {
    let env_cfg = EnvConfig::default();
    let bound = env_cfg.action_bound;
    let mut env = ServoEnv::new(rig.clone(), env_cfg, 0)?;
    let lims = rig.arm.controlled_limits();
    // Targets are kept away from the image border, as the start poses are.
    let (w, h) = (
        rig.camera.intrinsics.width as f64,
        rig.camera.intrinsics.height as f64,
    );
    let inside =
        |f: &[f64; 3]| f[0] > 0.1 * w && f[0] < 0.9 * w && f[1] > 0.1 * h && f[1] < 0.9 * h;
    let mut out = Vec::new();
    for (bi, &(name, lo, hi)) in BINS.iter().enumerate() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ ((bi as u64 + 1) << 20));
        let mut removed = Vec::new();
        let mut start_sum = 0.0;
        let mut tries = 0;
        while removed.len() < cases && tries < cases * 1000 {
            tries += 1;
            let q = random_visible_joints(rig, 0.1, &mut rng)?;
            let o = rig.observe(&q);
            // A joint change whose largest component is `scale` bounds.
            let scale = rng.random_range(lo..hi) * bound;
            let mut d: Vec<f64> = (0..q.len()).map(|_| rng.random_range(-1.0..1.0)).collect();
            let m = d.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-9);
            d.iter_mut().for_each(|x| *x *= scale / m);
            let q2: Vec<f64> = q.iter().zip(&d).map(|(a, b)| a + b).collect();
            if q2.iter().zip(&lims).any(|(x, &(a, b))| *x < a || *x > b) {
                continue;
            }
            let target = rig.observe(&q2);
            if !target.visible() || !inside(&target.features) {
                continue;
            }
            let e0 = feature_distance(&o.features, &target.features);
            if e0 < 1e-6 {
                continue;
            }
            env.reset(&q)?;
            env.set_target(target.features);
            ctrl.reset();
            let mut a = vec![0.0; q.len()];
            ctrl.act(&env.state(), &mut a);
            env.step(&a)?;
            let e1 = feature_distance(&env.features(), &target.features);
            removed.push(1.0 - e1 / e0);
            start_sum += e0;
        }
        out.push(StepBin {
            bin: name.into(),
            start_error: start_sum / removed.len().max(1) as f64,
            removed: estimate(&removed),
        });
    }
    Ok(out)
}

/// A policy's one-step test on the rig it was trained for, beside calibrated IBVS's on the same
/// cases: what `visor inspect policy` reports.
#[derive(Clone, Debug, Serialize)]
pub struct PolicyOneStep {
    pub cases: usize,
    pub seed: u64,
    pub policy: Vec<StepBin>,
    pub ibvs: Vec<StepBin>,
}

/// [`one_step`] of `policy` (the whole learned controller) and of IBVS on the policy's own rig.
/// With [`ONE_STEP_CASES`] and [`ONE_STEP_SEED`] it gives the report's figures.
pub fn policy_one_step(policy: &Policy, cases: usize, seed: u64) -> Result<PolicyOneStep> {
    let rig = Rig::from_spec(policy.rig.clone())?;
    let mut ctrl = PolicyController::new(policy.clone());
    let mut ibvs = Ibvs::new(rig.clone(), IbvsConfig::default());
    Ok(PolicyOneStep {
        cases,
        seed,
        policy: one_step(&rig, &mut ctrl, cases, seed)?,
        ibvs: one_step(&rig, &mut ibvs, cases, seed)?,
    })
}
