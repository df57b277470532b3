//! `visor reproduce`: the paper's Section 4 end to end on embedded defaults.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::Context;
use visor_core::Rig;
use visor_core::algo::run::{RunOptions, run as run_training};
use visor_core::algo::{Algo, Policy, TrainConfig, Trainer, save_policy};
use visor_core::dataset::{self, CollectConfig, Dataset, Format, RecombineConfig};
use visor_core::env::EnvConfig;
use visor_core::eval::{Estimate, Experiment, ExperimentResult, evaluate};
use visor_core::fsutil::atomic_write;
use visor_core::tensor::Cpu;

use super::eval::{groups, table, write_outputs};
use crate::args::ReproduceArgs;
use crate::progress::bar;

/// Settings of one reproduce run.
#[derive(Clone, Debug, serde::Serialize)]
struct Plan {
    quick: bool,
    seeds: usize,
    steps: u64,
    wpr1_seeds: usize,
    wpr1_steps: u64,
    /// K of the recombined dataset compared with the literal one.
    compare_offsets: usize,
    compare_seeds: usize,
    collect: CollectConfig,
    eval_noise_seeds: usize,
}

impl Plan {
    fn new(a: &ReproduceArgs) -> Self {
        let quick = a.quick;
        let seeds = a.seeds.unwrap_or(if quick { 2 } else { 5 });
        let steps = a.steps.unwrap_or(if quick { 12_000 } else { 100_000 });
        Plan {
            quick,
            seeds,
            steps,
            wpr1_seeds: if quick { seeds.min(2) } else { seeds.min(3) },
            wpr1_steps: if quick { steps } else { (steps * 2 / 5).max(1) },
            compare_offsets: 8,
            compare_seeds: if quick { seeds.min(2) } else { seeds.min(3) },
            collect: if quick {
                CollectConfig {
                    episodes: 8,
                    steps: 1000,
                    ..Default::default()
                }
            } else {
                CollectConfig::default()
            },
            eval_noise_seeds: if quick { 2 } else { 3 },
        }
    }
}

/// One training job: a dataset, an algorithm, a seed.
struct Job {
    dataset: usize,
    algo: Algo,
    seed: u64,
    steps: u64,
    out: PathBuf,
}

/// Trains the jobs on both cores (one trainer per thread), updating `pb` with steps done.
fn train_all(
    datasets: &[Dataset],
    jobs: Vec<Job>,
    pb: &indicatif::ProgressBar,
) -> anyhow::Result<Vec<Policy>> {
    let queue = Mutex::new(jobs.into_iter().enumerate().collect::<Vec<_>>());
    let results: Mutex<Vec<(usize, anyhow::Result<Policy>)>> = Mutex::new(Vec::new());
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, 4);
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let Some((i, job)) = queue.lock().expect("queue").pop() else {
                        break;
                    };
                    let r = (|| -> anyhow::Result<Policy> {
                        let ds = &datasets[job.dataset];
                        let cfg = TrainConfig {
                            steps: job.steps,
                            seed: job.seed,
                            ..TrainConfig::preset(job.algo)
                        };
                        let mut be = Cpu::new();
                        let mut tr = Trainer::new(
                            &mut be,
                            cfg,
                            1,
                            &ds.transitions,
                            ds.meta.env.action_bound as f32,
                        )?;
                        // The same loop as `visor train` (NaN/Inf guard at every log point).
                        let opts = RunOptions {
                            log_every: 1000,
                            ..Default::default()
                        };
                        let mut done = 0;
                        run_training(&mut be, &mut tr, &ds.meta.rig, &opts, |st| {
                            pb.inc(st.step - done);
                            done = st.step;
                        })
                        .with_context(|| format!("training {:?} seed {}", job.algo, job.seed))?;
                        let p = tr.policy(&mut be, 0, &ds.meta.rig);
                        save_policy(&p, &job.out)?;
                        Ok(p)
                    })();
                    results.lock().expect("results").push((i, r));
                }
            });
        }
    });
    let mut rs = results.into_inner().expect("results");
    rs.sort_by_key(|(i, _)| *i);
    rs.into_iter().map(|(_, r)| r).collect()
}

fn fmt(e: &Estimate) -> String {
    if e.n > 1 {
        format!("{:.3} ± {:.3}", e.mean, e.ci95)
    } else {
        format!("{:.3}", e.mean)
    }
}

fn find<'a>(
    r: &'a ExperimentResult,
    label: &str,
) -> Option<&'a visor_core::eval::ControllerResult> {
    r.controllers.iter().find(|c| c.controller == label)
}

/// Whether two 95% intervals are disjoint (a plain, conservative reading of "different").
fn separated(a: &Estimate, b: &Estimate) -> bool {
    (a.mean - b.mean).abs() > a.ci95 + b.ci95
}

pub fn run(a: ReproduceArgs) -> anyhow::Result<()> {
    let plan = Plan::new(&a);
    let out = a.out.clone();
    let pol_dir = out.join("policies");
    let data_dir = out.join("data");
    for d in [&out, &pol_dir, &data_dir] {
        std::fs::create_dir_all(d).with_context(|| format!("--out: creating {}", d.display()))?;
    }
    let t_all = Instant::now();
    let mut timings: Vec<(String, f64)> = Vec::new();

    // 1. Datasets.
    let t0 = Instant::now();
    let env = EnvConfig::default();
    let specs = [
        ("puma560", 1usize),
        ("puma560", plan.compare_offsets),
        ("wpr1", 1),
    ];
    let pb = bar(specs.len() as u64, "datasets");
    let mut datasets = Vec::new();
    for (arm, k) in specs {
        let rig = Rig::preset(arm)?;
        let ds = dataset::build(
            &rig,
            &env,
            &plan.collect,
            &RecombineConfig { offsets: k },
            |_, _| {},
        )?;
        dataset::save(
            &ds,
            &data_dir.join(format!("{arm}_k{k}.visor")),
            Format::Visor,
        )?;
        datasets.push(ds);
        pb.inc(1);
    }
    pb.finish_and_clear();
    timings.push(("datasets".into(), t0.elapsed().as_secs_f64()));

    // 2. Training.
    let t0 = Instant::now();
    let mut jobs = Vec::new();
    let mut push = |dataset: usize, algo: Algo, seeds: usize, steps: u64, tag: &str| {
        for s in 0..seeds {
            let name = format!(
                "{tag}_{}_seed{s}.safetensors",
                if algo == Algo::Mnmd3bc {
                    "mnmd3bc"
                } else {
                    "td3bc"
                }
            );
            jobs.push(Job {
                dataset,
                algo,
                seed: s as u64,
                steps,
                out: pol_dir.join(name),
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
        &format!("puma560_k{}", plan.compare_offsets),
    );
    push(2, Algo::Mnmd3bc, plan.wpr1_seeds, plan.wpr1_steps, "wpr1");
    push(2, Algo::Td3bc, plan.wpr1_seeds, plan.wpr1_steps, "wpr1");
    let total: u64 = jobs.iter().map(|j| j.steps).sum();
    let tags: Vec<(usize, Algo)> = jobs.iter().map(|j| (j.dataset, j.algo)).collect();
    let pb = bar(total, "training");
    let policies = train_all(&datasets, jobs, &pb)?;
    pb.finish_and_clear();
    timings.push((
        format!(
            "training ({} policies, {} steps in all)",
            policies.len(),
            total
        ),
        t0.elapsed().as_secs_f64(),
    ));
    let pick = |ds: usize| -> Vec<(String, Policy)> {
        tags.iter()
            .zip(&policies)
            .filter(|((d, _), _)| *d == ds)
            .map(|(_, p)| (String::new(), p.clone()))
            .collect()
    };

    // 3. Experiments.
    let t0 = Instant::now();
    let puma = Rig::preset("puma560")?;
    let wpr1 = Rig::preset("wpr1")?;
    let all = ["mnmd3bc", "td3bc", "mfac", "ibvs"]
        .map(String::from)
        .to_vec();
    let runs: Vec<(&Rig, Vec<(String, Policy)>, Vec<String>, Experiment)> = vec![
        (&puma, pick(0), all.clone(), Experiment::Spiral),
        (&puma, pick(0), all.clone(), Experiment::Circle),
        (&puma, pick(1), vec!["mnmd3bc".into()], Experiment::Spiral),
        (&puma, pick(1), vec!["mnmd3bc".into()], Experiment::Circle),
        (&wpr1, pick(2), all.clone(), Experiment::Static),
        (&wpr1, pick(2), all.clone(), Experiment::StaticRandom),
        (&wpr1, pick(2), all.clone(), Experiment::TrackingLinear),
        (&wpr1, pick(2), all.clone(), Experiment::TrackingComplex),
    ];
    let pb = bar(runs.len() as u64, "experiments");
    let mut results = Vec::new();
    for (rig, pols, ctrls, exp) in &runs {
        let mut gs = groups(ctrls, pols, rig)?;
        results.push(
            evaluate(rig, exp, &mut gs, plan.eval_noise_seeds, 0)
                .with_context(|| format!("experiment {}", exp.name()))?,
        );
        pb.inc(1);
    }
    pb.finish_and_clear();
    // The dataset comparison runs are relabelled so that they stand apart in the outputs.
    for r in results.iter_mut().skip(2).take(2) {
        r.experiment = format!("{} (K = {} dataset)", r.experiment, plan.compare_offsets);
        for c in &mut r.controllers {
            c.controller = format!("MN-MD3+BC, K = {}", plan.compare_offsets);
        }
    }
    write_outputs(&results, &out)?;
    timings.push(("experiments and figures".into(), t0.elapsed().as_secs_f64()));
    timings.push(("total".into(), t_all.elapsed().as_secs_f64()));

    let report = report(&plan, &results, &timings);
    atomic_write(&out.join("README.md"), report.as_bytes())?;
    print!("{}", table(&results));
    println!("report: {}", out.join("README.md").display());
    Ok(())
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

fn report(plan: &Plan, results: &[ExperimentResult], timings: &[(String, f64)]) -> String {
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
                    c.controller,
                    c.runs,
                    fmt(&c.mean_error),
                    fmt(&c.error_variance)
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
        let td_s = fmt(&td.mean_error);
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
            fmt(&mn.mean_error),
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
        "\n## Dataset: the paper's literal recipe (k = 1) against recombination up to K = {}\n",
        plan.compare_offsets
    );
    let _ = writeln!(
        s,
        "| experiment | MN-MD3+BC on k = 1 | MN-MD3+BC on K = {} |",
        plan.compare_offsets
    );
    let _ = writeln!(s, "|---|---|---|");
    for exp in ["spiral", "circle"] {
        let k1 = by(exp).and_then(|r| find(r, "MN-MD3+BC"));
        let kk = results
            .iter()
            .find(|r| r.experiment.starts_with(&format!("{exp} (K")));
        if let (Some(a), Some(b)) = (k1, kk.and_then(|r| r.controllers.first())) {
            let winner = if separated(&a.mean_error, &b.mean_error) {
                if a.mean_error.mean < b.mean_error.mean {
                    "k = 1 wins"
                } else {
                    "K wins"
                }
            } else {
                "no significant difference"
            };
            let _ = writeln!(
                s,
                "| {exp} | {} | {} ({winner}) |",
                fmt(&a.mean_error),
                fmt(&b.mean_error)
            );
        }
    }
    let _ = writeln!(
        s,
        "\nWith k = 1 the target of every transition is the very next feature, so the data is an exact one-step inverse model \
         (`a_t` moves `f_t` to `f*_t`) and behaviour cloning learns to hit a one-step-ahead target, which is what tracking asks. \
         Targets k > 1 steps ahead are reached only partly by the one-step action, which teaches a smaller gain and a lag.\n"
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
            let _ = write!(s, " {} |", fmt(&c.final_mae));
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
                fmt(&c.mean_error),
                fmt(&c.convergence_steps),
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
                    c.controller,
                    c.runs,
                    fmt(&c.mean_error),
                    fmt(&c.convergence_steps),
                    fmt(&c.error_variance)
                );
            }
        }
    }
    let _ = writeln!(
        s,
        "\nPaper (real WPR1, 15 runs): mean error 29.425 / 10.175 / 9.475, convergence 27.32 / 21.92 / 20.18 steps, variance 218.63 / 34.551 / 22.82 (MFAC / TD3+BC / MN-MD3+BC).\n"
    );
    let _ = writeln!(s, "## Where we differ from the paper, and why\n");
    let _ = writeln!(
        s,
        "- The rigs are simulations: the PUMA560 matches the Robotics Toolbox model the paper used, but the WPR1 is a WPR1-*like* arm \
           (the paper gives no DH table) and its camera is a model of a Kinect v2, so Tables 5–7 compare like with like only in kind.\n\
         - MFAC runs with Table 3's parameters on features in pixels and millimetres. Its step `ρ Φᵀ e / (λ + ‖Φ‖²)` then corrects only \
           about ρ / rank of the error per step (‖Φ‖² ≫ λ), so on moving targets it lags far more than in the paper, whose feature scaling \
           is not stated. Its initial pseudo-Jacobian comes from one probing move per joint (see README).\n\
         - The paper's trajectories are drawn in a documented workspace frame (centre and scale) so that they stay reachable and visible.\n\
         - α, β of the reward, λ of eq. (9) and the network sizes are not given in the paper; ours are in the configuration below.\n"
    );
    let _ = writeln!(s, "## Figures\n");
    for r in results {
        let name = crate::figures::stem(&r.experiment);
        let _ = writeln!(
            s,
            "- {}: ![error](figures/{name}_error.png) ![components](figures/{name}_components.png) ![image](figures/{name}_image.png) ![3d](figures/{name}_3d.png)",
            r.experiment
        );
    }
    let _ = writeln!(s, "\n## Configuration\n");
    let _ = writeln!(
        s,
        "```json\n{}\n```\n",
        serde_json::to_string_pretty(&serde_json::json!({
            "plan": plan,
            "mnmd3bc": TrainConfig::preset(Algo::Mnmd3bc),
            "td3bc": TrainConfig::preset(Algo::Td3bc),
            "env": EnvConfig::default(),
            "mfac": visor_core::control::MfacConfig::default(),
            "ibvs": visor_core::control::IbvsConfig::default(),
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
