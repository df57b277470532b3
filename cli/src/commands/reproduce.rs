//! `visor reproduce`: parses, draws progress, runs the library's reproduce plan, writes the
//! figures and the report, prints the table.

use std::time::Instant;

use anyhow::Context;
use visor_core::fsutil::atomic_write;
use visor_core::study::{ReproducePlan, report, run_reproduce};

use super::eval::{table, write_outputs};
use crate::args::ReproduceArgs;
use crate::progress::StageBars;

pub fn run(a: ReproduceArgs) -> anyhow::Result<()> {
    // Checked before the datasets are collected, so a bad flag costs nothing and says so.
    if a.seeds == Some(0) {
        anyhow::bail!("--seeds must be at least 1");
    }
    if a.steps == Some(0) {
        anyhow::bail!("--steps must be at least 1");
    }
    let mut plan = ReproducePlan::new(a.quick, a.seeds, a.steps);
    plan.simd = crate::backend::cpu_simd(a.kernels.simd)?;
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, 4);
    let bars = StageBars::default();
    let mut r = run_reproduce(&plan, &a.out, threads, &bars)
        .with_context(|| format!("reproduce into {}", a.out.display()))?;
    bars.finish();
    let t0 = Instant::now();
    write_outputs(&r.results, &a.out)?;
    atomic_write(
        &a.out.join("mfac_tuning.json"),
        serde_json::to_string_pretty(&r.mfac)?.as_bytes(),
    )?;
    r.timings
        .push(("figures".into(), t0.elapsed().as_secs_f64()));
    let total: f64 = r
        .timings
        .iter()
        .filter(|(w, _)| w == "total before figures" || w == "figures")
        .map(|(_, s)| s)
        .sum();
    r.timings.push(("total".into(), total));
    atomic_write(&a.out.join("README.md"), report(&plan, &r).as_bytes())?;
    print!("{}", table(&r.results));
    println!("report: {}", a.out.join("README.md").display());
    Ok(())
}
