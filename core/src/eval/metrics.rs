//! Metrics of one run, from its per-step feature errors.

use serde::Serialize;

use crate::camera::{Features, feature_distance};

/// Metrics of one run of one controller on one experiment.
///
/// The error at step k (k = 1..N) is `e_k = ‖f_k − f*_k‖₂` (eq. 15): the distance between the
/// features reached after the k-th action and the target for that step.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RunMetrics {
    /// Mean of e_k over all steps (Table 4 "Mean Error", Tables 6–7 "Mean Feature Error").
    pub mean_error: f64,
    /// Population variance of e_k over all steps (Table 4 "Variance", Table 7).
    pub error_variance: f64,
    /// First step k such that e_j < threshold for every j ≥ k; N + 1 if never.
    pub convergence_steps: usize,
    /// Mean |u − u*|, |v − v*|, |d − d*| over all steps.
    pub component_error: [f64; 3],
    /// Mean |·| over the three components at the last step (Table 5's MAE).
    pub final_mae: f64,
    /// Mean e_k before the steady state (the convergence phase).
    pub transient_error: f64,
    /// Mean |u − u*|, |v − v*|, |d − d*| in the steady state: from the convergence step on, or
    /// over the second half of a run that never converges (so both phases are always defined).
    pub steady_component: [f64; 3],
    /// Mean e_k in the steady state.
    pub steady_error: f64,
    /// Steps at which the feature was lost (not visible).
    pub feature_losses: usize,
    pub steps: usize,
}

/// Computes the metrics from reached features `f[k]` and targets `t[k]` (same length: steps
/// 1..N), the lost flags, and the convergence threshold.
pub fn run_metrics(f: &[Features], t: &[Features], lost: &[bool], threshold: f64) -> RunMetrics {
    let n = f.len().min(t.len());
    if n == 0 {
        return RunMetrics::default();
    }
    let errs: Vec<f64> = (0..n).map(|k| feature_distance(&f[k], &t[k])).collect();
    let mean = errs.iter().sum::<f64>() / n as f64;
    let var = errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n as f64;
    let mut conv = n + 1;
    for k in (0..n).rev() {
        if errs[k] < threshold {
            conv = k + 1;
        } else {
            break;
        }
    }
    let mut comp = [0.0; 3];
    for k in 0..n {
        for c in 0..3 {
            comp[c] += (f[k][c] - t[k][c]).abs() / n as f64;
        }
    }
    // The steady state starts at the convergence step (k = conv, 1-based), at most half-way.
    let settle = (conv - 1).min(n / 2);
    let mean_of = |r: std::ops::Range<usize>| -> f64 {
        if r.is_empty() {
            0.0
        } else {
            let len = r.len() as f64;
            errs[r].iter().sum::<f64>() / len
        }
    };
    let transient_error = mean_of(0..settle);
    let steady_error = mean_of(settle..n);
    let mut steady_component = [0.0; 3];
    for k in settle..n {
        for c in 0..3 {
            steady_component[c] += (f[k][c] - t[k][c]).abs() / (n - settle) as f64;
        }
    }
    let last = n - 1;
    let final_mae = (0..3).map(|c| (f[last][c] - t[last][c]).abs()).sum::<f64>() / 3.0;
    RunMetrics {
        mean_error: mean,
        error_variance: var,
        convergence_steps: conv,
        component_error: comp,
        final_mae,
        transient_error,
        steady_component,
        steady_error,
        feature_losses: lost.iter().filter(|&&l| l).count(),
        steps: n,
    }
}
