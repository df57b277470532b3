//! `visor reproduce`: the paper's Section 4 end to end on embedded defaults, as a plan, its
//! jobs (datasets, training on both cores, every controller on every experiment) and the report.
//! The binary parses flags, draws progress, writes figures and prints.

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use super::jobs::{Progress, TrainJob, train_all};
use crate::Rig;
use crate::algo::{Algo, Policy, StateEncoding, TrainConfig};
use crate::control::{Controller, Ibvs, IbvsConfig, PolicyController};
use crate::dataset::{self, CollectConfig, Dataset, Format, RecombineConfig};
use crate::env::EnvConfig;
use crate::error::Result;
use crate::eval::diagnose::{ONE_STEP_CASES, ONE_STEP_SEED, StepBin, one_step};
use crate::eval::{
    ControllerResult, Estimate, Experiment, ExperimentResult, MfacTuning, controller_groups,
    evaluate, tune_mfac_cached,
};
use crate::tensor::Simd;

/// Settings of one reproduce run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ReproducePlan {
    pub quick: bool,
    pub seeds: usize,
    pub steps: u64,
    pub wpr1_seeds: usize,
    /// Training seeds of the paper's literal recipe (k = 1 data, raw `[f, f*, q]` input),
    /// reported beside the default recipe.
    pub compare_seeds: usize,
    /// Collection of the default recipe's datasets.
    pub collect: CollectConfig,
    /// Collection of the literal recipe's dataset: the paper's 16 episodes of 2,000 steps.
    pub collect_literal: CollectConfig,
    pub eval_noise_seeds: usize,
    /// The CPU kernels every policy trains on (see [`Simd`]): the CPU's best by default. A
    /// run's bits depend on them: a lower level sums every product in the order a machine with
    /// only that level does.
    pub simd: Simd,
}

impl ReproducePlan {
    /// The full run (5 seeds of 1e5 steps) or the quick one; `seeds`/`steps` override.
    pub fn new(quick: bool, seeds: Option<usize>, steps: Option<u64>) -> Self {
        let seeds = seeds.unwrap_or(if quick { 2 } else { 5 });
        let steps = steps.unwrap_or(if quick { 12_000 } else { 100_000 });
        ReproducePlan {
            quick,
            seeds,
            steps,
            wpr1_seeds: if quick { seeds.min(2) } else { seeds.min(3) },
            compare_seeds: if quick { seeds.min(2) } else { seeds.min(3) },
            collect: if quick {
                CollectConfig::walks(64, 125)
            } else {
                CollectConfig::default()
            },
            collect_literal: if quick {
                CollectConfig::walks(4, 2000)
            } else {
                CollectConfig::paper()
            },
            eval_noise_seeds: if quick { 2 } else { 3 },
            simd: Simd::detect(),
        }
    }
}

/// What a reproduce run produced, for the report and the figures.
pub struct Reproduction {
    pub results: Vec<ExperimentResult>,
    /// The tuned MFAC's grid search, per rig.
    pub mfac: Vec<MfacTuning>,
    /// The one-step inverse-model test of the seed-0 policies and IBVS, per rig:
    /// `(arm, controller, bins)`.
    pub one_step: Vec<(String, String, Vec<StepBin>)>,
    pub timings: Vec<(String, f64)>,
}

/// File-name stem of an experiment's figures: letters, digits and `-` kept, all else `_`, so
/// that the names work in Markdown links and shells.
pub fn figure_stem(experiment: &str) -> String {
    experiment
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Runs the plan: datasets into `out/data/`, policies into `out/policies/`, then every
/// controller on every experiment. Writes no report and no figures (the caller does).
pub fn run_reproduce(
    plan: &ReproducePlan,
    out: &Path,
    threads: usize,
    progress: &dyn Progress,
) -> Result<Reproduction> {
    let pol_dir = out.join("policies");
    let data_dir = out.join("data");
    for d in [out, pol_dir.as_path(), data_dir.as_path()] {
        std::fs::create_dir_all(d).map_err(|e| crate::Error::io(d, e))?;
    }
    let t_all = Instant::now();
    let mut timings: Vec<(String, f64)> = Vec::new();

    // 1. Datasets: the default recipe on both rigs, and the paper's literal one on the puma560.
    let t0 = Instant::now();
    let env = EnvConfig::default();
    // The literal recipe is the paper's whole input too: its dataset trains on the raw state.
    let specs = [
        (
            "puma560",
            "exact",
            &plan.collect,
            RecombineConfig::exact(),
            StateEncoding::Error,
        ),
        (
            "puma560",
            "literal",
            &plan.collect_literal,
            RecombineConfig::literal(),
            StateEncoding::Raw,
        ),
        (
            "wpr1",
            "exact",
            &plan.collect,
            RecombineConfig::exact(),
            StateEncoding::Error,
        ),
    ];
    progress.stage("datasets", specs.len() as u64);
    let mut datasets: Vec<Dataset> = Vec::new();
    for (arm, tag, collect, recipe, _) in &specs {
        let rig = Rig::preset(arm)?;
        let ds = dataset::build(&rig, &env, collect, recipe, |_, _| {})?;
        dataset::save(
            &ds,
            &data_dir.join(format!("{arm}_{tag}.visor")),
            Format::Visor,
        )?;
        datasets.push(ds);
        progress.advance(1);
    }
    timings.push(("datasets".into(), t0.elapsed().as_secs_f64()));

    // 2. Training: one job per (dataset, algorithm, seed), on both cores.
    let t0 = Instant::now();
    let mut jobs = Vec::new();
    let mut push = |dataset: usize, algo: Algo, seeds: usize, steps: u64, tag: &str| {
        let encoding = specs[dataset].4;
        for s in 0..seeds {
            let name = format!(
                "{tag}_{}_seed{s}.safetensors",
                if algo == Algo::Mnmd3bc {
                    "mnmd3bc"
                } else {
                    "td3bc"
                }
            );
            jobs.push(TrainJob {
                dataset,
                cfg: TrainConfig {
                    steps,
                    seed: s as u64,
                    encoding,
                    ..TrainConfig::preset(algo)
                },
                agents: 1,
                outs: vec![pol_dir.join(name)],
            });
        }
    };
    push(0, Algo::Mnmd3bc, plan.seeds, plan.steps, "puma560");
    push(0, Algo::Td3bc, plan.seeds, plan.steps, "puma560");
    push(
        1,
        Algo::Mnmd3bc,
        plan.compare_seeds,
        plan.steps,
        "puma560_literal",
    );
    push(2, Algo::Mnmd3bc, plan.wpr1_seeds, plan.steps, "wpr1");
    push(2, Algo::Td3bc, plan.wpr1_seeds, plan.steps, "wpr1");
    let total: u64 = jobs.iter().map(|j| j.cfg.steps * j.agents as u64).sum();
    let n_jobs = jobs.len();
    let tags: Vec<usize> = jobs.iter().map(|j| j.dataset).collect();
    progress.stage("training", total);
    let policies: Vec<Policy> = train_all(&datasets, jobs, threads, plan.simd, progress)?
        .into_iter()
        .flatten()
        .collect();
    timings.push((
        format!("training ({n_jobs} policies, {total} steps in all)"),
        t0.elapsed().as_secs_f64(),
    ));
    let pick = |ds: usize| -> Vec<Policy> {
        tags.iter()
            .zip(&policies)
            .filter(|(d, _)| **d == ds)
            .map(|(_, p)| p.clone())
            .collect()
    };

    // 3. Experiments.
    let t0 = Instant::now();
    let puma = Rig::preset("puma560")?;
    let wpr1 = Rig::preset("wpr1")?;
    let all = ["mnmd3bc", "td3bc", "mfac", "mfac-tuned", "ibvs"]
        .map(String::from)
        .to_vec();
    let runs: Vec<(&Rig, Vec<Policy>, Vec<String>, Experiment)> = vec![
        (&puma, pick(0), all.clone(), Experiment::Spiral),
        (&puma, pick(0), all.clone(), Experiment::Circle),
        (&puma, pick(1), vec!["mnmd3bc".into()], Experiment::Spiral),
        (&puma, pick(1), vec!["mnmd3bc".into()], Experiment::Circle),
        (&wpr1, pick(2), all.clone(), Experiment::Static),
        (&wpr1, pick(2), all.clone(), Experiment::StaticRandom),
        (&wpr1, pick(2), all.clone(), Experiment::TrackingLinear),
        (&wpr1, pick(2), all.clone(), Experiment::TrackingComplex),
    ];
    progress.stage("experiments", runs.len() as u64 + 2);
    let mut results = Vec::new();
    for (rig, pols, ctrls, exp) in &runs {
        let mut gs = controller_groups(ctrls, pols, rig)?;
        results.push(evaluate(rig, exp, &mut gs, plan.eval_noise_seeds, 0)?);
        progress.advance(1);
    }
    // The literal-recipe runs are relabelled so that they stand apart in the outputs.
    for r in results.iter_mut().skip(2).take(2) {
        r.experiment = format!("{} (literal recipe)", r.experiment);
        for c in &mut r.controllers {
            c.controller = "MN-MD3+BC, literal recipe".into();
        }
    }
    // 4. Diagnostics: the tuned MFAC's search, and the one-step test of the seed-0 policies
    // (the first of each algorithm and recipe) beside IBVS's.
    let mfac = vec![tune_mfac_cached(&puma)?, tune_mfac_cached(&wpr1)?];
    let mut one = Vec::new();
    for (rig, recipes) in [
        (&puma, vec![("default", 0), ("literal recipe", 1)]),
        (&wpr1, vec![("default", 2)]),
    ] {
        let arm = rig.arm.name.clone();
        for (tag, ds) in recipes {
            for algo in [Algo::Mnmd3bc, Algo::Td3bc] {
                if let Some(p) = pick(ds).into_iter().find(|p| p.config.algo == algo) {
                    let mut c = PolicyController::new(p);
                    let label = format!("{}, {tag}", c.name());
                    one.push((
                        arm.clone(),
                        label,
                        one_step(rig, &mut c, ONE_STEP_CASES, ONE_STEP_SEED)?,
                    ));
                }
            }
        }
        let mut ibvs = Ibvs::new(rig.clone(), IbvsConfig::default());
        one.push((
            arm,
            ibvs.name(),
            one_step(rig, &mut ibvs, ONE_STEP_CASES, ONE_STEP_SEED)?,
        ));
        progress.advance(1);
    }
    timings.push((
        "experiments and diagnostics".into(),
        t0.elapsed().as_secs_f64(),
    ));
    timings.push(("total before figures".into(), t_all.elapsed().as_secs_f64()));
    Ok(Reproduction {
        results,
        mfac,
        one_step: one,
        timings,
    })
}

fn find<'a>(r: &'a ExperimentResult, label: &str) -> Option<&'a ControllerResult> {
    r.controllers.iter().find(|c| c.controller == label)
}

/// Whether two 95% intervals are disjoint (a plain, conservative reading of "different").
fn separated(a: &Estimate, b: &Estimate) -> bool {
    (a.mean - b.mean).abs() > a.ci95 + b.ci95
}

/// The paper's numbers, for the tables.
const PAPER_T4: [(&str, &str, f64, f64); 6] = [
    ("spiral", "MFAC", 10.443, 1.348),
    ("spiral", "TD3+BC", 6.353, 1.157),
    ("spiral", "MN-MD3+BC", 4.871, 0.315),
    ("circle", "MFAC", 8.447, 0.882),
    ("circle", "TD3+BC", 3.203, 0.276),
    ("circle", "MN-MD3+BC", 3.107, 0.247),
];

/// The report (`report/README.md`): our Tables 4–7 beside the paper's, the recipe comparison,
/// the tuned MFAC's search, the diagnostics, figures, configuration and timings.
pub fn report(plan: &ReproducePlan, r: &Reproduction) -> String {
    let (results, timings) = (&r.results[..], &r.timings[..]);
    let mut s = String::new();
    let by = |name: &str| results.iter().find(|r| r.experiment == name);
    let _ = writeln!(
        s,
        "# visor reproduce{}\n",
        if plan.quick { " --quick" } else { "" }
    );
    let _ = writeln!(
        s,
        "Our counterparts of the paper's Tables 4–7, on visor's simulated PUMA560 and WPR1-like rigs. \
         Every figure is the mean over independent runs with its 95% confidence interval (Student's t): \
         runs are training seeds for the learned controllers, times noise seeds where the camera noise is on. \
         MFAC and IBVS are deterministic on the noise-free experiments (one run, no interval).\n"
    );
    if plan.quick {
        let _ = writeln!(
            s,
            "**Quick mode:** tiny datasets and {} training steps. The numbers only show that the pipeline runs; they are not the paper's comparison.\n",
            plan.steps
        );
    }
    let _ = writeln!(s, "## Table 4: tracking on the PUMA560 (simulation)\n");
    let _ = writeln!(
        s,
        "| experiment | controller | runs | mean error (ours) | variance (ours) | mean error (paper) | variance (paper) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for exp in ["spiral", "circle"] {
        if let Some(r) = by(exp) {
            for c in &r.controllers {
                let paper = PAPER_T4
                    .iter()
                    .find(|(e, n, _, _)| *e == exp && *n == c.controller);
                let (pm, pv) = paper.map_or(("–".to_string(), "–".to_string()), |p| {
                    (format!("{:.3}", p.2), format!("{:.3}", p.3))
                });
                let _ = writeln!(
                    s,
                    "| {exp} | {} | {} | {} | {} | {pm} | {pv} |",
                    c.controller, c.runs, c.mean_error, c.error_variance
                );
            }
        }
    }
    let _ = writeln!(s);
    // Findings on Table 4.
    for exp in ["spiral", "circle"] {
        let Some(r) = by(exp) else { continue };
        let (Some(mn), Some(td), Some(mf), Some(ib)) = (
            find(r, "MN-MD3+BC"),
            find(r, "TD3+BC"),
            find(r, "MFAC"),
            find(r, "IBVS (calibrated)"),
        ) else {
            continue;
        };
        let vs_mfac = if mn.mean_error.mean < mf.mean_error.mean {
            "below"
        } else {
            "**not** below"
        };
        let td_s = td.mean_error;
        let vs_td = if !separated(&mn.mean_error, &td.mean_error) {
            format!("not distinguishable from TD3+BC's ({td_s}) at 95%: the intervals overlap")
        } else if mn.mean_error.mean < td.mean_error.mean {
            format!("lower than TD3+BC's ({td_s}), the 95% intervals apart")
        } else {
            format!("**higher** than TD3+BC's ({td_s}), the 95% intervals apart")
        };
        let _ = writeln!(
            s,
            "- **{exp}**: MN-MD3+BC's mean error {} is {vs_mfac} MFAC's ({:.3}) and {vs_td}. The calibrated IBVS reference reaches {:.3}: {}.",
            mn.mean_error,
            mf.mean_error.mean,
            ib.mean_error.mean,
            if ib.mean_error.mean < mn.mean_error.mean {
                "the learned controllers do not match a controller that knows the true model"
            } else {
                "the learned controller matches or beats it"
            }
        );
    }
    let _ = writeln!(
        s,
        "\n## Recipe: the paper's literal recipe against visor's default\n"
    );
    let _ = writeln!(
        s,
        "| experiment | MN-MD3+BC, default recipe | MN-MD3+BC, literal recipe |"
    );
    let _ = writeln!(s, "|---|---|---|");
    for exp in ["spiral", "circle"] {
        let dflt = by(exp).and_then(|r| find(r, "MN-MD3+BC"));
        let lit = results
            .iter()
            .find(|r| r.experiment == format!("{exp} (literal recipe)"));
        if let (Some(a), Some(b)) = (dflt, lit.and_then(|r| r.controllers.first())) {
            let winner = if separated(&a.mean_error, &b.mean_error) {
                if a.mean_error.mean < b.mean_error.mean {
                    "the default wins"
                } else {
                    "the literal recipe wins"
                }
            } else {
                "no significant difference"
            };
            let _ = writeln!(
                s,
                "| {exp} | {} | {} ({winner}) |",
                a.mean_error, b.mean_error
            );
        }
    }
    let _ = writeln!(
        s,
        "\n- **Literal** (`visor dataset --recombine literal --episodes 16 --steps 2000`, training config `encoding = \"raw\"`): the paper's \
           collection (16 random walks of 2,000 steps) and eq. (16)–(17) dataset, every target the very next recorded feature, and the \
           network fed `[f, f*, q]` as eq. (12) states it.\n\
         - **Default**: the same budget of about 30,000 recorded steps, spread over 256 walks of 125 steps from as many random starts \
           (more of the joint space: the collection study in `bench/study/`), plus their exact recombinations (any two states of an episode whose joint \
           difference is within the action bound are an exact one-step transition, both ways, since the scene is static; plus \
           hold transitions, a = 0 on the target), and the network fed `[f, f* − f, q]` with `f* − f` shortened to the data's \
           99th-percentile reach. The state the controller receives is still `[f, f*, q]`; the mapping is part of the policy.\n"
    );
    let _ = writeln!(
        s,
        "## Table 5: static positioning on the WPR1 (features at step 50)\n"
    );
    if let Some(r) = by("static") {
        let _ = write!(s, "| # | target |");
        for c in &r.controllers {
            let _ = write!(s, " {} |", c.controller);
        }
        let _ = writeln!(s);
        let _ = writeln!(s, "|---|---|{}", "---|".repeat(r.controllers.len()));
        for (i, t) in r.targets.iter().enumerate() {
            let _ = write!(s, "| {} | ({:.0}, {:.0}, {:.0}) |", i + 1, t[0], t[1], t[2]);
            for c in &r.controllers {
                let f = c.final_features.get(i).copied().unwrap_or([f64::NAN; 3]);
                let _ = write!(s, " ({:.0}, {:.0}, {:.0}) |", f[0], f[1], f[2]);
            }
            let _ = writeln!(s);
        }
        let _ = write!(s, "| MAE (ours) | |");
        for c in &r.controllers {
            let _ = write!(s, " {} |", c.final_mae);
        }
        let _ = writeln!(
            s,
            "\n\nPaper (real WPR1): MAE 2.625 (MFAC), 2.597 (TD3+BC), 2.566 (MN-MD3+BC). Columns show the first run; MAE is over all runs.\n"
        );
    }
    let _ = writeln!(
        s,
        "## Table 6: positioning on random reachable targets (WPR1)\n"
    );
    let _ = writeln!(
        s,
        "| controller | mean feature error | mean convergence steps | paper error | paper steps |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    let t6 = [
        ("MFAC", 12.622, 30.56),
        ("TD3+BC", 8.967, 12.84),
        ("MN-MD3+BC", 6.473, 9.23),
    ];
    if let Some(r) = by("static-random") {
        for c in &r.controllers {
            let p = t6.iter().find(|(n, _, _)| *n == c.controller);
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} |",
                c.controller,
                c.mean_error,
                c.convergence_steps,
                p.map_or("–".into(), |p| format!("{:.3}", p.1)),
                p.map_or("–".into(), |p| format!("{:.2}", p.2))
            );
        }
    }
    let _ = writeln!(
        s,
        "\nConvergence: the first step after which the error stays below {} (px, mm); a run that never converges counts as steps + 1.\n",
        5.0
    );
    let _ = writeln!(
        s,
        "## Table 7: dynamic tracking with depth-camera noise (WPR1)\n"
    );
    let _ = writeln!(
        s,
        "| path | controller | runs | mean feature error | convergence steps | variance |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for exp in ["tracking-linear", "tracking-complex"] {
        if let Some(r) = by(exp) {
            for c in &r.controllers {
                let _ = writeln!(
                    s,
                    "| {exp} | {} | {} | {} | {} | {} |",
                    c.controller, c.runs, c.mean_error, c.convergence_steps, c.error_variance
                );
            }
        }
    }
    let _ = writeln!(
        s,
        "\nPaper (real WPR1, 15 runs): mean error 29.425 / 10.175 / 9.475, convergence 27.32 / 21.92 / 20.18 steps, variance 218.63 / 34.551 / 22.82 (MFAC / TD3+BC / MN-MD3+BC).\n"
    );
    let _ = writeln!(s, "## Where the error comes from\n");
    let _ = writeln!(
        s,
        "Mean feature error in the convergence phase and in the steady state (from the convergence step on, or the second half of a run that never converges), and the steady state's per-component error |u − u*|, |v − v*|, |d − d*|.\n"
    );
    let _ = writeln!(
        s,
        "| experiment | controller | convergence phase | steady state | steady u | steady v | steady depth |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for r in results {
        for c in &r.controllers {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {:.2} | {:.2} | {:.2} |",
                r.experiment,
                c.controller,
                c.transient_error,
                c.steady_error,
                c.steady_component[0].mean,
                c.steady_component[1].mean,
                c.steady_component[2].mean
            );
        }
    }
    let _ = writeln!(
        s,
        "\n**The controller as a one-step inverse model.** From 200 random visible poses per bin, a target is put where a random joint change would take the tool (near: within one step of the ±0.05 rad bound; mid: 1–3 steps; far: 3–8 steps); one action is taken and the share of the feature error it removes is measured (1 = all of it; the seed-0 policy of each kind). On far targets no controller can remove it all in one step: calibrated IBVS is the reference.\n"
    );
    let _ = writeln!(s, "| arm | controller | near | mid | far |");
    let _ = writeln!(s, "|---|---|---|---|---|");
    for (arm, label, bins) in &r.one_step {
        let _ = write!(s, "| {arm} | {label} |");
        for b in bins {
            let _ = write!(
                s,
                " {:.3} ± {:.3} (from {:.1}) |",
                b.removed.mean, b.removed.ci95, b.start_error
            );
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(s, "\n## MFAC (tuned): how it was chosen\n");
    let _ = writeln!(
        s,
        "Table 3's MFAC is kept as it is. \"MFAC (tuned)\" divides the features by {} (units of 100 px and 100 mm) and takes the control law, ρ, λ and μ from a grid search ({} × {} × {} × {} points) on runs no table uses: the lissajous tuning path with camera noise, and ten static targets of their own seed. The score is each error relative to calibrated IBVS's on the same runs, summed. The law is Table 3's compact form `ρ Φᵀ e / (λ + ‖Φ‖²)` or the exact minimiser of the same one-step criterion, `ρ Φᵀ (ΦΦᵀ + λI)⁻¹ e` (same estimator and parameters; the compact form's weakly observed directions lag whatever ρ). Both learn Φ from the joint increments actually made, shorten a step beyond the action bound as a whole, and probe in n steps (see `core/src/eval/tune.rs`). Best five per rig, and the best compact one (all in `mfac_tuning.json`):\n",
        crate::eval::TUNED_FEATURE_SCALE,
        crate::eval::LAW_GRID.len(),
        crate::eval::RHO_GRID.len(),
        crate::eval::LAMBDA_GRID.len(),
        crate::eval::MU_GRID.len()
    );
    let _ = writeln!(
        s,
        "| arm | law | ρ | λ | μ | lissajous error | static error | score |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for t in &r.mfac {
        let compact = t
            .trials
            .iter()
            .find(|tr| tr.law == crate::control::MfacLaw::Compact);
        for tr in t.trials.iter().take(5).chain(compact) {
            let _ = writeln!(
                s,
                "| {} | {:?} | {} | {} | {} | {:.2} | {:.2} | {:.2} |",
                t.arm, tr.law, tr.rho, tr.lambda, tr.mu, tr.path_error, tr.static_error, tr.score
            );
        }
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "## Where we differ from the paper, and why\n");
    let _ = writeln!(
        s,
        "- The rigs are simulations: the PUMA560 matches the Robotics Toolbox model the paper used, but the WPR1 is a WPR1-*like* arm \
           (the paper gives no DH table) and its camera is a model of a Kinect v2, so Tables 5–7 compare like with like only in kind.\n\
         - MFAC runs with Table 3's parameters on features in pixels and millimetres. Its step `ρ Φᵀ e / (λ + ‖Φ‖²)` then corrects only \
           about ρ / rank of the error per step (‖Φ‖² ≫ λ), so on moving targets it lags far more than in the paper, whose feature scaling \
           is not stated. Its initial pseudo-Jacobian comes from one probing move per joint (see README). \"MFAC (tuned)\" is our fair \
           version (above): scaled features, and the exact minimiser of MFAC's own criterion where that measures better; it still lags on \
           moving targets, since its one-step law has no feed-forward of the target's motion.\n\
         - The learned controllers' defaults go beyond the paper's literal recipe (the recipe section above says how, and shows both).\n\
         - The paper's trajectories are drawn in a documented workspace frame (centre and scale) so that they stay reachable and visible.\n\
         - α, β of the reward, λ of eq. (9) and the network sizes are not given in the paper; ours are in the configuration below.\n"
    );
    let _ = writeln!(s, "## Figures\n");
    for r in results {
        let name = figure_stem(&r.experiment);
        let _ = writeln!(
            s,
            "- {}: ![error](figures/{name}_error.png) ![components](figures/{name}_components.png) ![image](figures/{name}_image.png) ![3d](figures/{name}_3d.png)",
            r.experiment
        );
    }
    let _ = writeln!(s, "\n## Configuration\n");
    let _ = writeln!(
        s,
        "Every policy trained on the CPU backend's {level} kernels (`--simd {level}`). A run's bits depend on them: another level sums the products in another order, and its policies are other draws, as other seeds' are.\n",
        // What the backends ran: `with_simd` lowers a level this CPU lacks.
        level = plan.simd.capped().name(),
    );
    let _ = writeln!(
        s,
        "```json\n{}\n```\n",
        serde_json::to_string_pretty(&serde_json::json!({
            "plan": plan,
            "mnmd3bc": TrainConfig::preset(Algo::Mnmd3bc),
            "td3bc": TrainConfig::preset(Algo::Td3bc),
            "env": EnvConfig::default(),
            "mfac": crate::control::MfacConfig::default(),
            "ibvs": crate::control::IbvsConfig::default(),
        }))
        .unwrap_or_default()
    );
    let _ = writeln!(
        s,
        "Policies are in `policies/`, datasets in `data/`, every number in `results.json` and `results.csv`.\n"
    );
    let _ = writeln!(s, "## Timings (this machine)\n");
    for (what, secs) in timings {
        let _ = writeln!(s, "- {what}: {secs:.1} s");
    }
    s
}
