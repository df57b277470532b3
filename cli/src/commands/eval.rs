//! `visor eval`.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, bail};
use visor_core::Rig;
use visor_core::algo::load_policy;
use visor_core::eval::{Experiment, ExperimentResult, controller_groups, evaluate_with_noise};
use visor_core::fsutil::atomic_write;

use crate::args::{EvalArgs, NoiseArg};
use crate::figures::experiment_figures;

/// A Table-4-like text table.
pub fn table(results: &[ExperimentResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<18} {:<20} {:>5} {:>18} {:>20} {:>16} {:>8}",
        "experiment",
        "controller",
        "runs",
        "mean error ±95%",
        "variance ±95%",
        "conv. steps",
        "MAE@end"
    );
    for r in results {
        for c in &r.controllers {
            let _ = writeln!(
                s,
                "{:<18} {:<20} {:>5} {:>9.3} ± {:<6.3} {:>10.3} ± {:<7.3} {:>7.1} ± {:<6.1} {:>8.3}",
                r.experiment,
                c.controller,
                c.runs,
                c.mean_error.mean,
                c.mean_error.ci95,
                c.error_variance.mean,
                c.error_variance.ci95,
                c.convergence_steps.mean,
                c.convergence_steps.ci95,
                c.final_mae.mean
            );
        }
    }
    s
}

/// results.json, results.csv and the figures.
pub fn write_outputs(results: &[ExperimentResult], out: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("--out {}", out.display()))?;
    atomic_write(
        &out.join("results.json"),
        serde_json::to_string_pretty(results)?.as_bytes(),
    )?;
    let csv = visor_core::eval::results_csv(results);
    atomic_write(&out.join("results.csv"), csv.as_bytes())?;
    for r in results {
        experiment_figures(r, &out.join("figures"))?;
    }
    Ok(())
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    let mut policies = Vec::new();
    for p in &a.policies {
        policies.push(load_policy(p).context("--policy")?);
    }
    let rig = match (&a.arm, policies.first()) {
        (Some(arm), _) => Rig::resolve(arm).context("--arm")?,
        (None, Some(p)) => Rig::from_spec(p.rig.clone())?,
        (None, None) => Rig::preset("puma560")?,
    };
    for (path, p) in a.policies.iter().zip(&policies) {
        let path = path.display();
        if p.rig.arm.name != rig.arm.name || p.state_dim() != rig.state_dim() {
            bail!(
                "--policy {path}: trained for arm `{}`, but the experiments run on `{}`",
                p.rig.arm.name,
                rig.arm.name
            );
        }
    }
    let exps: Vec<Experiment> = a
        .experiments
        .iter()
        .map(|e| Experiment::parse(e))
        .collect::<Result<_, _>>()
        .context("--experiment")?;
    let mut results = Vec::new();
    for e in &exps {
        let mut gs = controller_groups(&a.controllers, &policies, &rig).context("--controllers")?;
        let noise = match a.noise {
            NoiseArg::Experiment => e.noisy(),
            NoiseArg::On => true,
            NoiseArg::Off => false,
        };
        results.push(
            evaluate_with_noise(&rig, e, &mut gs, a.seeds, a.targets_seed, noise)
                .with_context(|| format!("experiment {}", e.name()))?,
        );
    }
    write_outputs(&results, &a.out)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    } else {
        print!("{}", table(&results));
        println!(
            "wrote {}/results.json, results.csv and figures/",
            a.out.display()
        );
    }
    Ok(())
}
