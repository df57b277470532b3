//! `visor sweep`: a grid of configurations × training seeds, trained and evaluated in one run,
//! ranked with 95% intervals.
//!
//! The grid file (TOML or JSON) names the rig, the experiments, the seeds, base settings for the
//! dataset (`collect`, `recombine`, `env`) and the training config, and a `[grid]` table whose
//! keys are dotted paths into those settings (`"train.bc.lambda"`, `"dataset.recombine.exact_window"`,
//! `"train.encoding"`, any field) with the values to try. Every point of the Cartesian product is
//! a plan entry; its seeds train as stacked agents of one trainer (they share every setting but
//! the seed), points train in parallel on the cores, and each seed's policy is evaluated on every
//! experiment. The plan is data ([`SweepPlan`]) and cuts into self-contained (point, seed) jobs
//! (`sweep_run`), so another runner (a Ray cluster, a Slurm array) executes the same jobs and
//! produces the same files.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::algo::{Algo, TrainConfig};
use crate::dataset::{CollectConfig, RecombineConfig};
use crate::env::EnvConfig;
use crate::error::{Error, Result};
use crate::eval::{Estimate, Experiment};
use crate::rig::RigSpec;

/// Everything that makes a dataset: what `dataset.*` keys address.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DatasetSpec {
    pub collect: CollectConfig,
    pub recombine: RecombineConfig,
    pub env: EnvConfig,
}

/// The grid file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    /// Arm preset or rig file.
    pub arm: String,
    /// Experiments every point is evaluated on (`visor eval --experiment` names).
    pub experiments: Vec<String>,
    /// Training seeds per point (seeds `train.seed ..`).
    #[serde(default = "default_seeds")]
    pub seeds: usize,
    /// Noise seeds per policy on the noisy experiments.
    #[serde(default = "default_noise_seeds")]
    pub noise_seeds: usize,
    /// Seed of the random targets (static-random); pick one the reported tables do not use.
    #[serde(default)]
    pub targets_seed: u64,
    /// The algorithm whose preset the `train` settings overlay.
    #[serde(default = "default_algo")]
    pub algo: Algo,
    /// Base dataset settings (`collect`, `recombine`, `env`), overlaid on the defaults.
    #[serde(default)]
    pub dataset: serde_json::Map<String, Value>,
    /// Base training settings, overlaid on the algorithm's preset.
    #[serde(default)]
    pub train: serde_json::Map<String, Value>,
    /// Dotted path → values to try.
    #[serde(default)]
    pub grid: BTreeMap<String, Vec<Value>>,
}

fn default_seeds() -> usize {
    3
}
fn default_noise_seeds() -> usize {
    2
}
fn default_algo() -> Algo {
    Algo::Mnmd3bc
}

/// One point of the grid, resolved.
#[derive(Clone, Debug, Serialize)]
pub struct SweepPoint {
    /// The grid values of this point, by key.
    pub params: BTreeMap<String, Value>,
    pub dataset: DatasetSpec,
    pub train: TrainConfig,
}

/// The whole plan: what to build, train and evaluate.
#[derive(Clone, Debug, Serialize)]
pub struct SweepPlan {
    pub arm: String,
    /// The rig `arm` names, resolved once, so that a job carries it to any machine.
    pub rig: RigSpec,
    pub experiments: Vec<String>,
    pub seeds: usize,
    pub noise_seeds: usize,
    pub targets_seed: u64,
    pub points: Vec<SweepPoint>,
}

/// Per point: the score and every experiment's result, over training seeds.
#[derive(Clone, Debug, Serialize)]
pub struct PointResult {
    pub point: usize,
    pub params: BTreeMap<String, Value>,
    /// Mean over the experiments of the mean feature error divided by calibrated IBVS's on the
    /// same experiment (1 = as good as the calibrated reference), over training seeds. Relative,
    /// so that an experiment with large errors does not decide the ranking alone.
    pub score: Estimate,
    pub per_seed_score: Vec<f64>,
    /// Experiment name → mean feature error over training seeds.
    pub mean_error: BTreeMap<String, Estimate>,
    /// Experiment name → final MAE (Table 5's measure) over training seeds.
    pub final_mae: BTreeMap<String, Estimate>,
    /// Experiment name → convergence steps over training seeds.
    pub convergence_steps: BTreeMap<String, Estimate>,
}

/// The sweep's outcome, points ranked best first.
#[derive(Clone, Debug, Serialize)]
pub struct SweepReport {
    pub plan: SweepPlan,
    pub ranked: Vec<PointResult>,
    /// Calibrated IBVS on the same experiments (the model-based reference).
    pub ibvs: BTreeMap<String, f64>,
    /// How many jobs trained on each kernels ([`JobResult::kernels`](super::JobResult); "" for
    /// results written before they were recorded).
    pub kernels: BTreeMap<String, usize>,
    pub seconds: f64,
}

fn set_path(root: &mut Value, path: &[&str], v: Value, key: &str, file: &Path) -> Result<()> {
    let mut cur = root;
    for (i, seg) in path.iter().enumerate() {
        let Value::Object(map) = cur else {
            return Err(Error::bad_file(
                file,
                format!(
                    "grid key `{key}`: `{}` is not a table of settings",
                    path[..i].join(".")
                ),
            ));
        };
        if !map.contains_key(*seg) {
            let known: Vec<&str> = map.keys().map(String::as_str).collect();
            return Err(Error::bad_file(
                file,
                format!(
                    "grid key `{key}`: no setting `{seg}` (known here: {})",
                    known.join(", ")
                ),
            ));
        }
        if i + 1 == path.len() {
            map.insert((*seg).to_string(), v);
            return Ok(());
        }
        cur = map.get_mut(*seg).expect("checked");
    }
    Ok(())
}

fn overlay(
    base: &mut Value,
    over: &serde_json::Map<String, Value>,
    prefix: &str,
    file: &Path,
) -> Result<()> {
    for (k, v) in over {
        // Tables merge key by key, so `[train.bc]` may name only `lambda`… unless the
        // target is an enum tag table, which is replaced whole.
        match (v, base.get_mut(k)) {
            (Value::Object(inner), Some(sub @ Value::Object(_))) if !inner.contains_key("kind") => {
                overlay(sub, inner, &format!("{prefix}{k}."), file)?;
            }
            _ => set_path(
                base,
                &[k.as_str()],
                v.clone(),
                &format!("{prefix}{k}"),
                file,
            )?,
        }
    }
    Ok(())
}

impl SweepFile {
    /// Reads a grid file (`.toml` or `.json`).
    pub fn load(path: &Path) -> Result<Self> {
        crate::fsutil::read_settings(path, "grid")
    }

    /// Resolves every point of the grid; errors name the file and the key.
    pub fn plan(&self, path: &Path) -> Result<SweepPlan> {
        if self.seeds == 0 {
            return Err(Error::bad_file(path, "`seeds` must be at least 1"));
        }
        check_experiments(&self.experiments, path)?;
        let mut base_ds = to_json(&DatasetSpec::default(), path)?;
        overlay(&mut base_ds, &self.dataset, "dataset.", path)?;
        let mut base_tr = to_json(&TrainConfig::preset(self.algo), path)?;
        overlay(&mut base_tr, &self.train, "train.", path)?;
        for (k, vals) in &self.grid {
            if vals.is_empty() {
                return Err(Error::bad_file(
                    path,
                    format!("grid key `{k}` has no values"),
                ));
            }
        }
        // The Cartesian product, in key order, last key fastest.
        let keys: Vec<&String> = self.grid.keys().collect();
        let mut combos: Vec<Vec<usize>> = vec![vec![]];
        for k in &keys {
            let n = self.grid[*k].len();
            combos = combos
                .into_iter()
                .flat_map(|c| {
                    (0..n).map(move |i| {
                        let mut c = c.clone();
                        c.push(i);
                        c
                    })
                })
                .collect();
        }
        let mut points = Vec::new();
        for combo in combos {
            let (mut ds, mut tr) = (base_ds.clone(), base_tr.clone());
            let mut params = BTreeMap::new();
            for (k, &i) in keys.iter().zip(&combo) {
                let v = self.grid[*k][i].clone();
                let segs: Vec<&str> = k.split('.').collect();
                match segs.first() {
                    Some(&"dataset") if segs.len() > 1 => {
                        set_path(&mut ds, &segs[1..], v.clone(), k, path)?
                    }
                    Some(&"train") if segs.len() > 1 => {
                        set_path(&mut tr, &segs[1..], v.clone(), k, path)?
                    }
                    _ => {
                        return Err(Error::bad_file(
                            path,
                            format!("grid key `{k}` must start with `train.` or `dataset.`"),
                        ));
                    }
                }
                params.insert((*k).clone(), v);
            }
            let label = params
                .iter()
                .map(|(k, v)| format!("{k} = {v}"))
                .collect::<Vec<_>>()
                .join(", ");
            let what = |e: serde_json::Error| Error::bad_file(path, format!("point {label}: {e}"));
            let dataset: DatasetSpec = serde_json::from_value(ds).map_err(what)?;
            let train: TrainConfig = serde_json::from_value(tr).map_err(what)?;
            train
                .validate()
                .map_err(|e| Error::bad_file(path, format!("point {label}: {e}")))?;
            dataset
                .env
                .validate()
                .map_err(|e| Error::bad_file(path, format!("point {label}: {e}")))?;
            points.push(SweepPoint {
                params,
                dataset,
                train,
            });
        }
        let rig = RigSpec::resolve(&self.arm)
            .map_err(|e| Error::bad_file(path, format!("`arm`: {e}")))?;
        Ok(SweepPlan {
            arm: self.arm.clone(),
            rig,
            experiments: self.experiments.clone(),
            seeds: self.seeds,
            noise_seeds: self.noise_seeds.max(1),
            targets_seed: self.targets_seed,
            points,
        })
    }
}

/// The experiment names of a grid or job file: at least one, each one `visor eval` knows.
pub(crate) fn check_experiments(names: &[String], path: &Path) -> Result<()> {
    if names.is_empty() {
        return Err(Error::bad_file(path, "`experiments` is empty"));
    }
    for e in names {
        Experiment::parse(e).map_err(|err| Error::bad_file(path, err.to_string()))?;
    }
    Ok(())
}

fn to_json<T: Serialize>(v: &T, path: &Path) -> Result<Value> {
    serde_json::to_value(v).map_err(|e| Error::bad_file(path, e.to_string()))
}

fn value(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

impl SweepReport {
    /// The ranking as a Markdown table: one row per point, best first.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let exps = &self.plan.experiments;
        let keys: Vec<&String> = self
            .plan
            .points
            .first()
            .map(|p| p.params.keys().collect())
            .unwrap_or_default();
        let _ = writeln!(
            s,
            "Sweep on `{}`: {} points × {} training seeds, ranked by the score: the mean feature error relative to calibrated IBVS's, averaged over {} (mean ± 95% CI over seeds; 1 = as good as IBVS). Columns per experiment: mean feature error.\n",
            self.plan.arm,
            self.plan.points.len(),
            self.plan.seeds,
            exps.join(", "),
        );
        let _ = write!(s, "| rank | point |");
        for k in &keys {
            let _ = write!(s, " {k} |");
        }
        let _ = write!(s, " score (× IBVS) |");
        for e in exps {
            let _ = write!(s, " {e} |");
        }
        let _ = writeln!(s);
        let _ = writeln!(s, "|{}", "---|".repeat(3 + keys.len() + exps.len()));
        for (r, p) in self.ranked.iter().enumerate() {
            let _ = write!(s, "| {} | {} |", r + 1, p.point);
            for k in &keys {
                let _ = write!(s, " {} |", p.params.get(*k).map_or("–".into(), value));
            }
            let _ = write!(s, " {} |", p.score);
            for e in exps {
                let _ = write!(
                    s,
                    " {} |",
                    p.mean_error.get(e).map_or("–".into(), |x| x.to_string())
                );
            }
            let _ = writeln!(s);
        }
        let _ = write!(s, "| – | IBVS (calibrated) |{}", " |".repeat(keys.len()));
        let _ = write!(s, " 1 |");
        for e in exps {
            let _ = write!(
                s,
                " {} |",
                self.ibvs.get(e).map_or("–".into(), |v| format!("{v:.3}"))
            );
        }
        let _ = writeln!(s);
        let _ = writeln!(s, "\n{}", self.kernels_line());
        s
    }

    /// Which kernels the jobs trained on. A job's policy is the same file again only on the
    /// same kernels (README: the SIMD level is part of a run), so a mixed cluster is named.
    pub fn kernels_line(&self) -> String {
        let named = |k: &String| {
            if k.is_empty() {
                "not recorded".to_string()
            } else {
                k.clone()
            }
        };
        match self.kernels.len() {
            0 => "No jobs.".into(),
            1 => {
                let (k, n) = self.kernels.iter().next().expect("one entry");
                format!("Trained on {} (all {n} jobs).", named(k))
            }
            _ => format!(
                "Trained on mixed kernels: {}. Seeds on other kernels are other draws, as \
                 other seeds are; to rerun a job bit for bit, run it on its own kernels (`--simd`).",
                self.kernels
                    .iter()
                    .map(|(k, n)| format!("{} ({n} jobs)", named(k)))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        }
    }
}
