//! The paper's claim, measured: does the mean of M critics reduce a single critic's estimation
//! bias?
//!
//! For each M and each target reduce (mean, as eq. 5; min, as TD3), agents are trained on the
//! paper's literal dataset (every transition follows the recorded path, so "the policy's return
//! from this state" has one meaning: tracking that path on). At log points the critic's estimate
//! `Q(s, π(s))` (the M critics combined as the target combines them) is compared with the true
//! discounted return of the policy from the same states, measured by rolling the policy out in
//! the simulator along the recorded targets, which we can do exactly. Bias = estimate − return,
//! in reward units; a positive bias is overestimation.

use serde::Serialize;

use super::jobs::{Progress, parallel_map};
use crate::algo::{DenseLayer, Policy, TargetReduce, TrainConfig, Trainer, mlp_forward};
use crate::control::{Controller, PolicyController};
use crate::dataset::{self, CollectConfig, Episode, RecombineConfig, Transitions, recombine};
use crate::env::{EnvConfig, ServoEnv};
use crate::error::{Error, Result};
use crate::eval::{Estimate, Experiment, estimate, evaluate_one};
use crate::rig::Rig;
use crate::tensor::{Cpu, Simd};

/// What the study runs.
#[derive(Clone, Debug, Serialize)]
pub struct BiasConfig {
    pub arm: String,
    pub critics: Vec<usize>,
    pub reduces: Vec<TargetReduce>,
    /// Training seeds per setting (stacked as agents).
    pub seeds: usize,
    pub steps: u64,
    /// Estimate and return are measured every this many steps.
    pub eval_every: u64,
    /// Recorded states the estimate and the return are measured from.
    pub states: usize,
    /// Roll-out length (γ^H of the return is left out: 0.99^500 < 0.7%).
    pub horizon: usize,
    pub collect: CollectConfig,
    /// The tracking experiment the final policies run.
    pub experiment: String,
}

impl BiasConfig {
    /// M ∈ {1, 2, 3, 5, 10} × {mean, min}, 3 seeds; `quick` is a smoke-test size.
    pub fn new(quick: bool) -> Self {
        BiasConfig {
            arm: "puma560".into(),
            critics: if quick {
                vec![1, 3]
            } else {
                vec![1, 2, 3, 5, 10]
            },
            reduces: vec![TargetReduce::Mean, TargetReduce::Min],
            seeds: if quick { 2 } else { 3 },
            steps: if quick { 600 } else { 40_000 },
            eval_every: if quick { 300 } else { 5_000 },
            states: if quick { 8 } else { 48 },
            horizon: if quick { 60 } else { 500 },
            // The roll-outs follow a recorded path for `horizon` steps, so the walks must be
            // longer than that: the paper's budget as 16 walks of 2,000 steps (the collection
            // default's 256 walks of 125 are too short to measure a 500-step return on).
            collect: if quick {
                CollectConfig::walks(4, 400)
            } else {
                CollectConfig::walks(16, 2000)
            },
            experiment: "spiral".into(),
        }
    }
}

/// One setting's curve and its final tracking error.
#[derive(Clone, Debug, Serialize)]
pub struct BiasSetting {
    pub critics: usize,
    pub reduce: TargetReduce,
    /// Per log point: (step, estimate, true return, bias, relative bias = bias / |return|), each
    /// over the seeds.
    pub curve: Vec<BiasPoint>,
    /// The final policies' mean feature error on the experiment, over the seeds.
    pub tracking_error: Estimate,
}

#[derive(Clone, Debug, Serialize)]
pub struct BiasPoint {
    pub step: u64,
    pub estimate: Estimate,
    pub true_return: Estimate,
    pub bias: Estimate,
    pub relative_bias: Estimate,
}

#[derive(Clone, Debug, Serialize)]
pub struct BiasReport {
    pub config: BiasConfig,
    pub settings: Vec<BiasSetting>,
    /// The CPU kernels every setting trained on ([`Backend::kernels`](crate::tensor::Backend::kernels)).
    pub kernels: String,
    pub seconds: f64,
}

/// Runs the study on `threads` threads (one setting per thread at a time), training on the CPU
/// kernels of `simd` (lowered to what the CPU has).
pub fn run_bias(
    cfg: &BiasConfig,
    threads: usize,
    simd: Simd,
    progress: &dyn Progress,
) -> Result<BiasReport> {
    let t0 = std::time::Instant::now();
    if cfg.critics.is_empty() || cfg.reduces.is_empty() || cfg.seeds == 0 || cfg.states == 0 {
        return Err(Error::config(
            "bias",
            "needs critics, reduces, seeds and states",
        ));
    }
    let rig = Rig::resolve(&cfg.arm)?;
    let env = EnvConfig::default();
    // One collection: its episodes for the roll-outs, its literal transitions for training.
    env.validate()?;
    let col = dataset::collect(&rig, &cfg.collect, |_, _| {})?;
    let data = recombine(
        &col.episodes,
        &RecombineConfig::literal(),
        env.alpha,
        env.beta,
        env.action_bound,
    )?;
    // The measured states: evenly spread over episodes, each with a horizon of recorded targets.
    let starts = pick_states(&col.episodes, cfg.states, cfg.horizon)?;
    let exp = Experiment::parse(&cfg.experiment)?;
    let mut settings = Vec::new();
    for &m in &cfg.critics {
        for &reduce in &cfg.reduces {
            settings.push(TrainConfig {
                critics: m,
                target: reduce,
                steps: cfg.steps,
                ..TrainConfig::default()
            });
        }
    }
    progress.stage("training", settings.len() as u64 * cfg.steps);
    let kernels = Cpu::kernels_of(simd);
    let setting = |tc: TrainConfig| {
        let be = Cpu::new().with_simd(simd);
        one_setting(
            be,
            &rig,
            &data,
            &col.episodes,
            &starts,
            cfg,
            tc,
            &exp,
            progress,
        )
    };
    let settings = parallel_map(settings, threads, setting)?;
    Ok(BiasReport {
        config: cfg.clone(),
        settings,
        kernels,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

fn pick_states(eps: &[Episode], n: usize, horizon: usize) -> Result<Vec<(usize, usize)>> {
    let usable: Vec<(usize, usize)> = eps
        .iter()
        .enumerate()
        .filter(|(_, e)| e.f.len() > horizon + 2)
        .map(|(i, e)| (i, e.f.len() - horizon - 2))
        .collect();
    if usable.is_empty() {
        return Err(Error::config(
            "bias",
            format!("no recorded episode is longer than the horizon ({horizon} steps)"),
        ));
    }
    Ok((0..n)
        .map(|j| {
            let (e, room) = usable[j % usable.len()];
            let t = (j / usable.len() * 97 + j * 31) % room.max(1);
            (e, t)
        })
        .collect())
}

#[allow(clippy::too_many_arguments)]
fn one_setting(
    mut be: Cpu,
    rig: &Rig,
    data: &Transitions,
    eps: &[Episode],
    starts: &[(usize, usize)],
    cfg: &BiasConfig,
    tc: TrainConfig,
    exp: &Experiment,
    progress: &dyn Progress,
) -> Result<BiasSetting> {
    let spec = rig.spec();
    let bound = EnvConfig::default().action_bound as f32;
    // One trainer per seed, each run a whole evaluation window at a time: a stacked agent
    // trains bit for bit as a lone run of its seed, and lone runs keep their weights and
    // moments in cache where a stack of 256-256 agents streams them all on every op (see
    // `algo::STACK_BYTES`). They share the first one's copy of the data.
    let first = Trainer::new(&mut be, tc.clone(), 1, data, bound)?;
    let shared = first.data().clone();
    let mut trainers = vec![first];
    for a in 1..cfg.seeds {
        let seed = TrainConfig {
            seed: tc.seed + a as u64,
            ..tc.clone()
        };
        trainers.push(Trainer::sharing(&mut be, seed, 1, &shared)?);
    }
    let gamma = tc.gamma as f64;
    let mut curve = Vec::new();
    let mut step = 0;
    while step < tc.steps {
        let next = (step + cfg.eval_every).min(tc.steps);
        for tr in &mut trainers {
            tr.train_to(&mut be, next);
            if !tr.stats(&mut be).critic_loss.is_finite() {
                return Err(Error::config(
                    "training",
                    format!(
                        "M = {} critic loss not finite at step {next} (seed {})",
                        tc.critics, tr.cfg.seed
                    ),
                ));
            }
        }
        progress.advance(next - step);
        step = next;
        let (mut est, mut ret, mut bias, mut rel) = (vec![], vec![], vec![], vec![]);
        for tr in &mut trainers {
            let pol = tr.policy(&mut be, 0, &spec);
            let critics = tr.critics_of(&mut be, 0);
            let mut ctrl = PolicyController::new(pol.clone());
            let (mut e_sum, mut g_sum, mut r_sum) = (0.0, 0.0, 0.0);
            for &(e, t) in starts {
                let q = estimate_q(&pol, &critics, tc.target, &eps[e], t);
                let g = rollout_return(rig, &mut ctrl, &eps[e], t, cfg.horizon, gamma)?;
                e_sum += q;
                g_sum += g;
                r_sum += (q - g) / g.abs().max(1e-9);
            }
            let n = starts.len() as f64;
            est.push(e_sum / n);
            ret.push(g_sum / n);
            bias.push((e_sum - g_sum) / n);
            rel.push(r_sum / n);
        }
        curve.push(BiasPoint {
            step,
            estimate: estimate(&est),
            true_return: estimate(&ret),
            bias: estimate(&bias),
            relative_bias: estimate(&rel),
        });
    }
    let mut errs = Vec::new();
    for tr in &mut trainers {
        let ctrl = Box::new(PolicyController::new(tr.policy(&mut be, 0, &spec)));
        errs.push(evaluate_one(rig, exp, ctrl, 1, 0)?.mean_error.mean);
    }
    Ok(BiasSetting {
        critics: tc.critics,
        reduce: tc.target,
        curve,
        tracking_error: estimate(&errs),
    })
}

/// `Q(s_t, π(s_t))` with the M critics combined as the TD target combines them.
fn estimate_q(
    pol: &Policy,
    critics: &[Vec<DenseLayer>],
    reduce: TargetReduce,
    ep: &Episode,
    t: usize,
) -> f64 {
    let mut state: Vec<f64> = ep.f[t].to_vec();
    state.extend(ep.f[t + 1]);
    state.extend(&ep.q[t]);
    let s = pol.state_dim();
    let mut x = vec![0f32; s];
    pol.input_into(&state, &mut x);
    let a = mlp_forward(&pol.layers, &x, true);
    x.extend(&a);
    let qs: Vec<f64> = critics
        .iter()
        .map(|c| mlp_forward(c, &x, false)[0] as f64)
        .collect();
    match reduce {
        TargetReduce::Mean => qs.iter().sum::<f64>() / qs.len() as f64,
        TargetReduce::Min => qs.iter().copied().fold(f64::INFINITY, f64::min),
    }
}

/// The policy's discounted return from recorded state t, tracking the recorded targets
/// `f_{t+1}, f_{t+2}, …` for `horizon` steps, with eq. (14)'s reward.
fn rollout_return(
    rig: &Rig,
    ctrl: &mut PolicyController,
    ep: &Episode,
    t: usize,
    horizon: usize,
    gamma: f64,
) -> Result<f64> {
    let mut env = ServoEnv::new(rig.clone(), EnvConfig::default(), 0)?;
    env.reset(&ep.q[t])?;
    ctrl.reset();
    let mut dq = vec![0.0; rig.arm.n()];
    let (mut g, mut disc) = (0.0, 1.0);
    for i in 0..horizon {
        env.set_target(ep.f[t + 1 + i]);
        ctrl.act(&env.state(), &mut dq);
        let st = env.step(&dq)?;
        g += disc * st.reward;
        disc *= gamma;
    }
    Ok(g)
}

impl BiasReport {
    /// One table: per setting, the final estimate, return, bias and relative bias, and the
    /// tracking error, over seeds with 95% intervals.
    pub fn markdown(&self) -> String {
        use std::fmt::Write as _;
        let e = |x: &Estimate| format!("{:.4} ± {:.4}", x.mean, x.ci95);
        let mut s = String::new();
        let c = &self.config;
        let _ = writeln!(
            s,
            "Critic estimation bias on `{}` (the literal dataset), {} seeds × {} training steps, {} recorded states, return over {} steps, trained on {}; {:.0} s.\n",
            c.arm, c.seeds, c.steps, c.states, c.horizon, self.kernels, self.seconds
        );
        let _ = writeln!(
            s,
            "| critics M | target | Q(s, π(s)) | true return | bias | relative bias | {} error |",
            c.experiment
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|");
        for st in &self.settings {
            if let Some(last) = st.curve.last() {
                let _ = writeln!(
                    s,
                    "| {} | {:?} | {} | {} | {} | {:.3} ± {:.3} | {:.3} ± {:.3} |",
                    st.critics,
                    st.reduce,
                    e(&last.estimate),
                    e(&last.true_return),
                    e(&last.bias),
                    last.relative_bias.mean,
                    last.relative_bias.ci95,
                    st.tracking_error.mean,
                    st.tracking_error.ci95
                );
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The full study's collection records walks longer than its roll-out horizon, so it has
    /// all its states to measure (with the collection default's walks it had none and failed).
    #[test]
    fn the_full_study_has_its_states_to_measure() {
        let cfg = BiasConfig::new(false);
        let rig = Rig::resolve(&cfg.arm).unwrap();
        let col = dataset::collect(&rig, &cfg.collect, |_, _| {}).unwrap();
        let starts = pick_states(&col.episodes, cfg.states, cfg.horizon).unwrap();
        assert_eq!(starts.len(), cfg.states);
    }
}
