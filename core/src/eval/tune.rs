//! "MFAC (tuned)": the fair version of the paper's baseline. Table 3's MFAC works on raw pixels
//! and millimetres, where its step corrects about ρ / 3 of the error (see `control/mfac.rs`), so
//! it lags far behind the paper's own MFAC figures. The tuned one keeps MFAC's estimator and
//! criterion and fixes what a practitioner would:
//! - features in units of 100 px/mm, so that Φ is of order one and λ damps as intended;
//! - the law: Table 3's compact form or the exact minimiser of the same one-step criterion (see
//!   [`MfacLaw`]); the search picks the exact one on both rigs, as the compact form's weakly
//!   observed directions lag whatever ρ;
//! - Φ learns from the joint increment actually made (the joints are in the state), not the
//!   command that the action bound clipped;
//! - a step longer than the action bound is shortened as a whole, keeping its direction;
//! - probing takes n steps (one per joint, no return), not 2n, so a moving target gets less of
//!   a head start.
//!
//! (law, ρ, λ, μ) are chosen by a grid search on tuning runs that no reported table uses: the
//! Lissajous path (three camera-noise draws) and ten static targets from a seed of their own.
//! The search is deterministic and takes about a second, so it runs for whatever rig is
//! evaluated.

use serde::Serialize;

use super::experiments::{Experiment, episodes};
use super::metrics::run_metrics;
use super::runner::run_episode;
use crate::control::{Controller, Ibvs, IbvsConfig, Mfac, MfacConfig, MfacLaw};
use crate::env::EnvConfig;
use crate::error::Result;
use crate::rig::Rig;

/// Seed of the tuning targets (the reported `static-random` uses 0).
pub const TUNING_TARGETS_SEED: u64 = 0x7u64 << 32;
/// Camera-noise seeds of the tuning path (the evaluation's noisy runs use seeds from 1000): a
/// gain that one noise draw happens to spare, and the next throws off the path, is no fair pick.
pub const TUNING_NOISE_SEEDS: u64 = 3;
/// The feature scale of the tuned MFAC (features in units of 100 px and 100 mm).
pub const TUNED_FEATURE_SCALE: f64 = 100.0;
/// The grid searched.
pub const RHO_GRID: [f64; 12] = [0.1, 0.2, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0];
pub const LAMBDA_GRID: [f64; 5] = [0.01, 0.1, 1.0, 10.0, 100.0];
/// μ damps the pseudo-Jacobian update by `μ + ‖Δu‖²`; with joint moves of a few hundredths of a
/// radian, Table 3's μ = 0.92 makes Φ adapt slowly, so smaller values are searched too.
pub const MU_GRID: [f64; 3] = [0.92, 0.01, 0.0001];
/// Both control laws of the same criterion (see [`MfacLaw`]).
pub const LAW_GRID: [MfacLaw; 2] = [MfacLaw::Compact, MfacLaw::Exact];

/// One grid point and what it scored.
#[derive(Clone, Debug, Serialize)]
pub struct MfacTrial {
    pub law: MfacLaw,
    pub rho: f64,
    pub lambda: f64,
    pub mu: f64,
    /// Mean feature error on the Lissajous path (camera noise on).
    pub path_error: f64,
    /// Mean feature error over the ten tuning targets (50 steps each).
    pub static_error: f64,
    /// Each error relative to calibrated IBVS's on the same runs, summed (lower is better), so
    /// that neither part swamps the other; infinite if the feature was lost.
    pub score: f64,
}

/// The search's outcome: the chosen config and every trial, best first.
#[derive(Clone, Debug, Serialize)]
pub struct MfacTuning {
    pub arm: String,
    pub best: MfacConfig,
    pub trials: Vec<MfacTrial>,
}

/// [`tune_mfac`], once per rig per process: the search is deterministic, and `reproduce` asks for
/// it on every experiment.
pub fn tune_mfac_cached(rig: &Rig) -> Result<MfacTuning> {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    static CACHE: OnceLock<Mutex<HashMap<String, MfacTuning>>> = OnceLock::new();
    let key = serde_json::to_string(&rig.spec()).unwrap_or_default();
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    if let Some(t) = cache.lock().expect("cache").get(&key) {
        return Ok(t.clone());
    }
    let t = tune_mfac(rig)?;
    cache.lock().expect("cache").insert(key, t.clone());
    Ok(t)
}

/// The tuned MFAC's settings around one grid point (see the module docs).
fn tuned_config(law: MfacLaw, rho: f64, lambda: f64, mu: f64) -> MfacConfig {
    MfacConfig {
        rho,
        lambda,
        mu,
        law,
        feature_scale: TUNED_FEATURE_SCALE,
        measured_du: true,
        max_step: EnvConfig::default().action_bound,
        probe_return: false,
        ..MfacConfig::default()
    }
}

/// Grid-searches (law, ρ, λ, μ) of MFAC with scaled features on `rig`'s tuning runs: the Lissajous
/// path with the camera's noise on (the tracking experiments are noisy, and a gain that only
/// works on clean features is no fair baseline), and ten noise-free static targets.
pub fn tune_mfac(rig: &Rig) -> Result<MfacTuning> {
    let path = episodes(rig, &Experiment::Lissajous, 0)?;
    let statics = episodes(rig, &Experiment::StaticRandom, TUNING_TARGETS_SEED)?;
    let statics = &statics[..statics.len().min(10)];
    let mean_of = |ctrl: &mut dyn Controller,
                   eps: &[super::Episode],
                   thr: f64,
                   noise: bool|
     -> Result<(f64, bool)> {
        let env = EnvConfig {
            noise,
            ..EnvConfig::default()
        };
        let seeds = if noise { TUNING_NOISE_SEEDS } else { 1 };
        let mut sum = 0.0;
        let mut lost = false;
        for ep in eps {
            for seed in 0..seeds {
                let tr = run_episode(rig, &env, ctrl, ep, seed)?;
                let m = run_metrics(&tr.features, &tr.targets, &tr.lost, thr);
                lost |= m.feature_losses > 0;
                sum += m.mean_error;
            }
        }
        Ok((sum / (eps.len() as u64 * seeds).max(1) as f64, lost))
    };
    let mut ibvs = Ibvs::new(rig.clone(), IbvsConfig::default());
    let ref_path = mean_of(&mut ibvs, &path, 10.0, true)?.0.max(1e-6);
    let ref_static = mean_of(&mut ibvs, statics, 5.0, false)?.0.max(1e-6);
    let mut trials = Vec::new();
    let grid = LAW_GRID.iter().flat_map(|&law| {
        RHO_GRID.iter().flat_map(move |&rho| {
            LAMBDA_GRID
                .iter()
                .flat_map(move |&lambda| MU_GRID.iter().map(move |&mu| (law, rho, lambda, mu)))
        })
    });
    for (law, rho, lambda, mu) in grid {
        let cfg = tuned_config(law, rho, lambda, mu);
        let mut ctrl = Mfac::new(cfg, rig.arm.n());
        let (path_error, lost_a) = mean_of(&mut ctrl, &path, 10.0, true)?;
        let (static_error, lost_b) = mean_of(&mut ctrl, statics, 5.0, false)?;
        let score = path_error / ref_path + static_error / ref_static;
        let score = if lost_a || lost_b || !score.is_finite() {
            f64::INFINITY
        } else {
            score
        };
        trials.push(MfacTrial {
            law,
            rho,
            lambda,
            mu,
            path_error,
            static_error,
            score,
        });
    }
    trials.sort_by(|a, b| a.score.total_cmp(&b.score));
    let t = &trials[0];
    let best = tuned_config(t.law, t.rho, t.lambda, t.mu);
    Ok(MfacTuning {
        arm: rig.arm.name.clone(),
        best,
        trials,
    })
}
