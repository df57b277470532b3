//! Closed-loop runs of controllers on experiments, aggregated over seeds.

use nalgebra::Vector3;
use serde::Serialize;

use super::experiments::{Episode, Experiment, episodes};
use super::metrics::{RunMetrics, run_metrics};
use super::stats::{Estimate, estimate};
use crate::camera::Features;
use crate::control::{Controller, StepLimits};
use crate::env::{EnvConfig, ServoEnv};
use crate::error::Result;
use crate::rig::Rig;

/// What one episode of one controller did, step by step (k = 1..N).
#[derive(Clone, Debug, Default)]
pub struct Trace {
    pub label: String,
    /// True (noise-free) features after each step: the metrics measure where the arm really is,
    /// while the controller sees the noisy measurement when noise is on.
    pub features: Vec<Features>,
    pub targets: Vec<Features>,
    pub lost: Vec<bool>,
    pub tool_points: Vec<Vector3<f64>>,
    pub target_points: Vec<Vector3<f64>>,
    /// Seconds per control step (controller + simulation), measured.
    pub step_seconds: f64,
}

/// Runs one episode.
pub fn run_episode(
    rig: &Rig,
    env_cfg: &EnvConfig,
    ctrl: &mut dyn Controller,
    ep: &Episode,
    seed: u64,
) -> Result<Trace> {
    let mut env = ServoEnv::new(rig.clone(), env_cfg.clone(), seed)?;
    env.reset(&ep.start_q)?;
    ctrl.reset();
    let n = rig.arm.n();
    let mut dq = vec![0.0; n];
    let limits = StepLimits::new(env_cfg.action_bound, rig.arm.controlled_limits());
    let mut tr = Trace {
        label: ep.label.clone(),
        ..Default::default()
    };
    let t0 = std::time::Instant::now();
    for (k, target) in ep.targets.iter().enumerate() {
        env.set_target(*target);
        let s = env.state();
        ctrl.act(&s, &mut dq);
        limits.apply(env.q(), &mut dq);
        let step = env.step(&dq)?;
        let p = rig.arm.tool_point(env.q());
        tr.features.push(rig.camera.project(&p).features);
        tr.targets.push(*target);
        tr.lost.push(step.lost);
        tr.tool_points.push(p);
        tr.target_points.push(ep.target_points[k]);
    }
    tr.step_seconds = t0.elapsed().as_secs_f64() / ep.targets.len().max(1) as f64;
    Ok(tr)
}

/// A named controller with one instance per training seed (or one, for MFAC and IBVS).
pub struct ControllerGroup {
    pub label: String,
    pub instances: Vec<Box<dyn Controller>>,
}

/// Aggregated results of one controller on one experiment.
#[derive(Clone, Debug, Serialize)]
pub struct ControllerResult {
    pub controller: String,
    /// Independent runs: instances (training seeds) × noise seeds.
    pub runs: usize,
    pub mean_error: Estimate,
    pub error_variance: Estimate,
    pub convergence_steps: Estimate,
    pub component_error: [Estimate; 3],
    pub final_mae: Estimate,
    /// Mean error in the convergence phase and in the steady state (see [`RunMetrics`]).
    pub transient_error: Estimate,
    pub steady_error: Estimate,
    /// Per component (u, v, depth) in the steady state.
    pub steady_component: [Estimate; 3],
    pub feature_losses: usize,
    /// Per episode, the features reached at the last step, first run (Table 5's columns).
    pub final_features: Vec<Features>,
    /// Mean seconds per control step.
    pub step_seconds: f64,
    #[serde(skip)]
    pub traces: Vec<Trace>,
    #[serde(skip)]
    pub per_run: Vec<RunMetrics>,
}

/// Results of one experiment.
#[derive(Clone, Debug, Serialize)]
pub struct ExperimentResult {
    pub experiment: String,
    pub arm: String,
    pub noise: bool,
    pub episodes: usize,
    pub steps_per_episode: usize,
    pub convergence_threshold: f64,
    pub controllers: Vec<ControllerResult>,
    /// Targets per episode (static experiments: the fixed target).
    pub targets: Vec<Features>,
}

fn mean_metrics(ms: &[RunMetrics]) -> RunMetrics {
    let n = ms.len().max(1) as f64;
    let mut out = RunMetrics::default();
    for m in ms {
        out.mean_error += m.mean_error / n;
        out.error_variance += m.error_variance / n;
        out.convergence_steps += m.convergence_steps;
        for c in 0..3 {
            out.component_error[c] += m.component_error[c] / n;
        }
        out.final_mae += m.final_mae / n;
        out.transient_error += m.transient_error / n;
        out.steady_error += m.steady_error / n;
        for c in 0..3 {
            out.steady_component[c] += m.steady_component[c] / n;
        }
        out.feature_losses += m.feature_losses;
        out.steps += m.steps;
    }
    out.convergence_steps = (out.convergence_steps as f64 / n).round() as usize;
    out
}

/// Runs every controller group on every episode of `exp` for `seeds` noise seeds.
pub fn evaluate(
    rig: &Rig,
    exp: &Experiment,
    groups: &mut [ControllerGroup],
    seeds: usize,
    episode_seed: u64,
) -> Result<ExperimentResult> {
    evaluate_with_noise(rig, exp, groups, seeds, episode_seed, exp.noisy())
}

/// [`evaluate`] with the camera noise on or off whatever the experiment's own setting: a path is
/// worth scoring both ways, since noise is where a learned inverse model and a calibrated law
/// part (`visor eval --noise`). An overridden setting is named in the result's experiment label.
pub fn evaluate_with_noise(
    rig: &Rig,
    exp: &Experiment,
    groups: &mut [ControllerGroup],
    seeds: usize,
    episode_seed: u64,
    noise: bool,
) -> Result<ExperimentResult> {
    let eps = episodes(rig, exp, episode_seed)?;
    let env_cfg = EnvConfig {
        noise,
        ..EnvConfig::default()
    };
    let thr = exp.threshold();
    let noise_seeds = if noise { seeds.max(1) } else { 1 };
    let mut results = Vec::new();
    for g in groups.iter_mut() {
        let mut per_run = Vec::new();
        let mut conv = Vec::new();
        let mut first_traces = Vec::new();
        let mut secs = Vec::new();
        for (ii, inst) in g.instances.iter_mut().enumerate() {
            for s in 0..noise_seeds {
                let mut ms = Vec::new();
                let mut conv_sum = 0.0;
                for ep in &eps {
                    let tr = run_episode(rig, &env_cfg, inst.as_mut(), ep, 1000 + s as u64)?;
                    let m = run_metrics(&tr.features, &tr.targets, &tr.lost, thr);
                    conv_sum += m.convergence_steps as f64;
                    secs.push(tr.step_seconds);
                    ms.push(m);
                    if ii == 0 && s == 0 {
                        first_traces.push(tr);
                    }
                }
                conv.push(conv_sum / eps.len() as f64);
                per_run.push(mean_metrics(&ms));
            }
        }
        let pick =
            |f: &dyn Fn(&RunMetrics) -> f64| estimate(&per_run.iter().map(f).collect::<Vec<_>>());
        results.push(ControllerResult {
            controller: g.label.clone(),
            runs: per_run.len(),
            mean_error: pick(&|m| m.mean_error),
            error_variance: pick(&|m| m.error_variance),
            convergence_steps: estimate(&conv),
            component_error: [
                pick(&|m| m.component_error[0]),
                pick(&|m| m.component_error[1]),
                pick(&|m| m.component_error[2]),
            ],
            final_mae: pick(&|m| m.final_mae),
            transient_error: pick(&|m| m.transient_error),
            steady_error: pick(&|m| m.steady_error),
            steady_component: [
                pick(&|m| m.steady_component[0]),
                pick(&|m| m.steady_component[1]),
                pick(&|m| m.steady_component[2]),
            ],
            feature_losses: per_run.iter().map(|m| m.feature_losses).sum(),
            final_features: first_traces
                .iter()
                .map(|t| *t.features.last().unwrap_or(&[f64::NAN; 3]))
                .collect(),
            step_seconds: secs.iter().sum::<f64>() / secs.len().max(1) as f64,
            traces: first_traces,
            per_run,
        });
    }
    let experiment = match (noise, exp.noisy()) {
        (true, false) => format!("{} (noise on)", exp.name()),
        (false, true) => format!("{} (noise off)", exp.name()),
        _ => exp.name(),
    };
    Ok(ExperimentResult {
        experiment,
        arm: rig.arm.name.clone(),
        noise,
        episodes: eps.len(),
        steps_per_episode: eps.first().map_or(0, |e| e.targets.len()),
        convergence_threshold: thr,
        controllers: results,
        targets: eps.iter().map(|e| e.targets[0]).collect(),
    })
}

/// One controller on one experiment: [`evaluate`] with a group of one.
pub fn evaluate_one(
    rig: &Rig,
    exp: &Experiment,
    ctrl: Box<dyn Controller>,
    seeds: usize,
    episode_seed: u64,
) -> Result<ControllerResult> {
    let mut g = vec![ControllerGroup {
        label: ctrl.name(),
        instances: vec![ctrl],
    }];
    Ok(evaluate(rig, exp, &mut g, seeds, episode_seed)?
        .controllers
        .remove(0))
}
