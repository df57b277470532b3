//! The sweep's unit of work and its runners.
//!
//! A [`SweepJob`] is one (grid point, training seed): self-contained (the resolved rig, the
//! point's dataset recipe and training config, the experiments), so any machine with the `visor`
//! binary can run it from the job alone (`visor sweep --job`, `visor sweep GRID --index N`) and
//! return two files: the policy and a [`JobResult`]. The local runner and a cluster driver write
//! the same files into the sweep's directory, and the report is assembled from those files
//! alone, so the tables do not depend on where the jobs ran. Training is deterministic per seed
//! and a stacked agent trains exactly as a lone run of its seed, so the local runner stacks a
//! point's seeds and still writes the policies a job-per-task cluster run writes, bit for bit.
//!
//! Results are written after their policy, each atomically, so a killed sweep leaves only whole
//! files; started again, it keeps every job whose result names the same job and whose policy
//! loads, and runs the rest.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::jobs::{Progress, TrainJob, parallel_map, train_all, train_stack};
use super::sweep::{DatasetSpec, PointResult, SweepPlan, SweepReport, check_experiments};
use crate::algo::{Policy, TrainConfig, load_policy};
use crate::control::{Ibvs, IbvsConfig, PolicyController};
use crate::dataset::{self, Dataset};
use crate::error::{Error, Result};
use crate::eval::{Experiment, estimate, evaluate_one};
use crate::fsutil::atomic_write;
use crate::rig::{Rig, RigSpec};
use crate::tensor::{Backend, Cpu, Simd};

/// One (grid point, training seed) of a sweep, with everything needed to run it.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepJob {
    /// Position in the plan's job list: `point · seeds + replicate`.
    pub index: usize,
    pub point: usize,
    /// Which of the point's seeds (0-based); the training seed is `train.seed`.
    pub replicate: usize,
    pub rig: RigSpec,
    pub dataset: DatasetSpec,
    /// The point's training config with this job's seed.
    pub train: TrainConfig,
    pub experiments: Vec<String>,
    pub noise_seeds: usize,
    pub targets_seed: u64,
}

/// One experiment's outcome for one policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cell {
    pub experiment: String,
    pub mean_error: f64,
    pub final_mae: f64,
    pub convergence_steps: f64,
}

/// What a job leaves behind besides its policy file (`jobs/job<N>.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobResult {
    pub job: SweepJob,
    /// One per experiment, in the plan's order.
    pub cells: Vec<Cell>,
    /// Wall-clock seconds the job took where it ran (dataset, training, evaluation).
    pub seconds: f64,
    /// The kernels it trained on ([`Backend::kernels`], e.g. "cpu avx2"): with the job they
    /// set its policy's bits. Empty in results written before they were recorded.
    #[serde(default)]
    pub kernels: String,
}

impl SweepJob {
    /// The policy's path inside the sweep directory.
    pub fn policy_file(&self) -> String {
        format!(
            "policies/point{}_seed{}.safetensors",
            self.point, self.train.seed
        )
    }

    /// The result's path inside the sweep directory.
    pub fn result_file(&self) -> String {
        format!("jobs/job{}.json", self.index)
    }

    /// Two jobs are the same when they serialise the same (floats compared as written).
    fn same_as(&self, other: &SweepJob) -> bool {
        serde_json::to_string(self).ok() == serde_json::to_string(other).ok()
    }

    /// Reads a job file (`visor sweep --job`), as `visor sweep GRID --list-jobs` prints them.
    pub fn load(path: &Path) -> Result<SweepJob> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let job: SweepJob = serde_json::from_str(&text)
            .map_err(|e| Error::bad_file(path, format!("not a sweep job: {e}")))?;
        job.train
            .validate()
            .map_err(|e| Error::bad_file(path, e.to_string()))?;
        job.dataset
            .env
            .validate()
            .map_err(|e| Error::bad_file(path, e.to_string()))?;
        check_experiments(&job.experiments, path)?;
        Rig::from_spec(job.rig.clone()).map_err(|e| Error::bad_file(path, e.to_string()))?;
        Ok(job)
    }
}

impl SweepPlan {
    /// Every (point, seed) job, in index order.
    pub fn jobs(&self) -> Vec<SweepJob> {
        let mut out = Vec::new();
        for (i, p) in self.points.iter().enumerate() {
            for s in 0..self.seeds {
                out.push(SweepJob {
                    index: out.len(),
                    point: i,
                    replicate: s,
                    rig: self.rig.clone(),
                    dataset: p.dataset.clone(),
                    train: TrainConfig {
                        seed: p.train.seed + s as u64,
                        ..p.train.clone()
                    },
                    experiments: self.experiments.clone(),
                    noise_seeds: self.noise_seeds,
                    targets_seed: self.targets_seed,
                });
            }
        }
        out
    }

    /// Job `index`, or an error saying how many there are.
    pub fn job(&self, index: usize) -> Result<SweepJob> {
        let n = self.points.len() * self.seeds;
        self.jobs().into_iter().nth(index).ok_or_else(|| {
            Error::config(
                "index",
                format!("job {index} does not exist: the grid has {n} jobs (0..{n})"),
            )
        })
    }
}

fn build_dataset(rig: &Rig, spec: &DatasetSpec, what: &str) -> Result<Dataset> {
    let ds = dataset::build(rig, &spec.env, &spec.collect, &spec.recombine, |_, _| {})?;
    if ds.transitions.is_empty() {
        return Err(Error::config(
            "dataset",
            format!("{what}: every episode lost the feature; no transitions"),
        ));
    }
    Ok(ds)
}

fn experiments(names: &[String]) -> Result<Vec<Experiment>> {
    names.iter().map(|e| Experiment::parse(e)).collect()
}

fn evaluate_policy(rig: &Rig, job: &SweepJob, pol: &Policy) -> Result<Vec<Cell>> {
    let mut cells = Vec::new();
    for e in experiments(&job.experiments)? {
        let ctrl = Box::new(PolicyController::new(pol.clone()));
        let r = evaluate_one(rig, &e, ctrl, job.noise_seeds, job.targets_seed)?;
        cells.push(Cell {
            experiment: e.name(),
            mean_error: r.mean_error.mean,
            final_mae: r.final_mae.mean,
            convergence_steps: r.convergence_steps.mean,
        });
    }
    Ok(cells)
}

fn write_result(out: &Path, r: &JobResult) -> Result<()> {
    let path = out.join(r.job.result_file());
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
    }
    let json =
        serde_json::to_string_pretty(r).map_err(|e| Error::bad_file(&path, e.to_string()))?;
    atomic_write(&path, json.as_bytes())
}

fn create_policy_dir(out: &Path) -> Result<()> {
    let d = out.join("policies");
    std::fs::create_dir_all(&d).map_err(|e| Error::io(&d, e))
}

/// Runs one job on `be`: builds its dataset, trains its one agent, evaluates the policy, and
/// writes `out/<policy_file>` then `out/<result_file>`. Deterministic, so rerunning it rewrites
/// the same bytes (on the same backend).
pub fn run_job<B: Backend>(be: &mut B, job: &SweepJob, out: &Path) -> Result<JobResult> {
    let t0 = std::time::Instant::now();
    let rig = Rig::from_spec(job.rig.clone())?;
    let ds = build_dataset(&rig, &job.dataset, &format!("job {}", job.index))?;
    create_policy_dir(out)?;
    let tj = TrainJob {
        dataset: 0,
        cfg: job.train.clone(),
        agents: 1,
        outs: vec![out.join(job.policy_file())],
    };
    let pol = train_stack(be, &ds, &tj, &|_| {})?.remove(0);
    let r = JobResult {
        job: job.clone(),
        cells: evaluate_policy(&rig, job, &pol)?,
        seconds: t0.elapsed().as_secs_f64(),
        kernels: be.kernels(),
    };
    write_result(out, &r)?;
    Ok(r)
}

/// The result of each job already in `out` (None where it is missing, unreadable, names another
/// job, or its policy does not load: those run again).
pub fn finished(jobs: &[SweepJob], out: &Path) -> Vec<Option<JobResult>> {
    jobs.iter()
        .map(|j| {
            let text = std::fs::read_to_string(out.join(j.result_file())).ok()?;
            let r: JobResult = serde_json::from_str(&text).ok()?;
            let whole = r.job.same_as(j) && r.cells.len() == j.experiments.len();
            (whole && load_policy(&out.join(j.policy_file())).is_ok()).then_some(r)
        })
        .collect()
}

/// Calibrated IBVS on the plan's experiments: the reference every score is relative to.
pub fn ibvs_reference(plan: &SweepPlan) -> Result<BTreeMap<String, f64>> {
    let rig = Rig::from_spec(plan.rig.clone())?;
    let mut ibvs = BTreeMap::new();
    for e in experiments(&plan.experiments)? {
        let c = Box::new(Ibvs::new(rig.clone(), IbvsConfig::default()));
        let r = evaluate_one(&rig, &e, c, plan.noise_seeds, plan.targets_seed)?;
        ibvs.insert(e.name(), r.mean_error.mean);
    }
    Ok(ibvs)
}

/// Runs the jobs that `out` does not hold yet on this machine's cores (`threads` trainings at
/// once; a point's missing seeds train stacked where the stack stays small enough to gain by it,
/// see `algo::STACK_BYTES`), then assembles the report from every job's
/// result. Returns the report and how many jobs were already done.
pub fn run_sweep(
    plan: &SweepPlan,
    out: &Path,
    threads: usize,
    simd: Simd,
    progress: &dyn Progress,
) -> Result<(SweepReport, usize)> {
    let t0 = std::time::Instant::now();
    let jobs = plan.jobs();
    let mut results = finished(&jobs, out);
    let resumed = results.iter().filter(|r| r.is_some()).count();
    let rig = Rig::from_spec(plan.rig.clone())?;
    // Missing jobs as runs of consecutive seeds of one point: one stacked training each.
    let mut runs: Vec<Vec<&SweepJob>> = Vec::new();
    for (j, r) in jobs.iter().zip(&results) {
        if r.is_some() {
            continue;
        }
        match runs.last_mut() {
            Some(run)
                if run
                    .last()
                    .is_some_and(|l| l.point == j.point && l.train.seed + 1 == j.train.seed) =>
            {
                run.push(j)
            }
            _ => runs.push(vec![j]),
        }
    }
    let mut datasets: Vec<Dataset> = Vec::new();
    let mut keys: Vec<&DatasetSpec> = Vec::new();
    let mut train_jobs = Vec::new();
    for run in &runs {
        let spec = &run[0].dataset;
        let d = match keys.iter().position(|k| *k == spec) {
            Some(d) => d,
            None => {
                datasets.push(build_dataset(
                    &rig,
                    spec,
                    &format!("point {}", run[0].point),
                )?);
                keys.push(spec);
                datasets.len() - 1
            }
        };
        train_jobs.push(TrainJob {
            dataset: d,
            cfg: run[0].train.clone(),
            agents: run.len(),
            outs: run.iter().map(|j| out.join(j.policy_file())).collect(),
        });
    }
    create_policy_dir(out)?;
    progress.stage(
        "training",
        train_jobs
            .iter()
            .map(|j| j.cfg.steps * j.agents as u64)
            .sum(),
    );
    let trained = train_all(&datasets, train_jobs, threads, simd, progress)?;
    let kernels = Cpu::kernels_of(simd);
    let todo: Vec<(&SweepJob, Policy)> = runs
        .iter()
        .zip(trained)
        .flat_map(|(run, pols)| run.iter().copied().zip(pols))
        .collect();
    progress.stage("evaluating", todo.len() as u64);
    let fresh = parallel_map(todo, threads, |(job, pol)| {
        let t = std::time::Instant::now();
        let r = JobResult {
            job: job.clone(),
            cells: evaluate_policy(&rig, job, &pol)?,
            seconds: t.elapsed().as_secs_f64(),
            kernels: kernels.clone(),
        };
        write_result(out, &r)?;
        progress.advance(1);
        Ok(r)
    })?;
    for r in fresh {
        let i = r.job.index;
        results[i] = Some(r);
    }
    let all: Vec<JobResult> = results.into_iter().flatten().collect();
    let ibvs = ibvs_reference(plan)?;
    Ok((
        assemble(plan, &all, ibvs, t0.elapsed().as_secs_f64())?,
        resumed,
    ))
}

/// The report from the jobs' results alone (from any runner); every job must be there.
pub fn assemble(
    plan: &SweepPlan,
    results: &[JobResult],
    ibvs: BTreeMap<String, f64>,
    seconds: f64,
) -> Result<SweepReport> {
    let jobs = plan.jobs();
    let mut by_index: Vec<Option<&JobResult>> = vec![None; jobs.len()];
    for r in results {
        if let Some(slot) = by_index.get_mut(r.job.index)
            && r.job.same_as(&jobs[r.job.index])
        {
            *slot = Some(r);
        }
    }
    let missing: Vec<usize> = (0..jobs.len()).filter(|&i| by_index[i].is_none()).collect();
    if !missing.is_empty() {
        return Err(Error::config(
            "sweep",
            format!(
                "{} of {} jobs have no result (jobs {:?}); run them (visor sweep GRID --index N) first",
                missing.len(),
                jobs.len(),
                missing
            ),
        ));
    }
    let mut ranked = Vec::new();
    for (i, p) in plan.points.iter().enumerate() {
        let rows: Vec<&JobResult> = (0..plan.seeds)
            .map(|s| by_index[i * plan.seeds + s].expect("checked"))
            .collect();
        let per_seed_score: Vec<f64> = rows
            .iter()
            .map(|r| {
                r.cells
                    .iter()
                    .map(|c| {
                        c.mean_error / ibvs.get(&c.experiment).copied().unwrap_or(1.0).max(1e-6)
                    })
                    .sum::<f64>()
                    / r.cells.len().max(1) as f64
            })
            .collect();
        let col = |e: &str, f: fn(&Cell) -> f64| {
            estimate(
                &rows
                    .iter()
                    .filter_map(|r| r.cells.iter().find(|c| c.experiment == e).map(f))
                    .collect::<Vec<_>>(),
            )
        };
        let table = |f: fn(&Cell) -> f64| {
            plan.experiments
                .iter()
                .map(|e| (e.clone(), col(e, f)))
                .collect()
        };
        ranked.push(PointResult {
            point: i,
            params: p.params.clone(),
            score: estimate(&per_seed_score),
            per_seed_score,
            mean_error: table(|c| c.mean_error),
            final_mae: table(|c| c.final_mae),
            convergence_steps: table(|c| c.convergence_steps),
        });
    }
    ranked.sort_by(|a, b| a.score.mean.total_cmp(&b.score.mean));
    let mut kernels = BTreeMap::new();
    for r in by_index.iter().flatten() {
        *kernels.entry(r.kernels.clone()).or_insert(0) += 1;
    }
    Ok(SweepReport {
        plan: plan.clone(),
        ranked,
        ibvs,
        kernels,
        seconds,
    })
}

/// One row of `visor sweep GRID --list-jobs`: what a cluster driver needs to dispatch a job and
/// put its two files where the local runner would.
#[derive(Clone, Debug, Serialize)]
pub struct JobListing {
    pub index: usize,
    /// Already in the sweep directory (when one was given).
    pub done: bool,
    pub policy_file: String,
    pub result_file: String,
    pub job: SweepJob,
}

/// Every job of the plan, marked done where `out` holds its result.
pub fn list_jobs(plan: &SweepPlan, out: Option<&Path>) -> Vec<JobListing> {
    let jobs = plan.jobs();
    let done: Vec<bool> = match out {
        Some(dir) => finished(&jobs, dir).iter().map(Option::is_some).collect(),
        None => vec![false; jobs.len()],
    };
    jobs.into_iter()
        .zip(done)
        .map(|(job, done)| JobListing {
            index: job.index,
            done,
            policy_file: job.policy_file(),
            result_file: job.result_file(),
            job,
        })
        .collect()
}
