//! `visor sweep`: parses, runs the library's sweep, prints and writes the ranking.

use anyhow::Context;
use visor_core::fsutil::atomic_write;
use visor_core::study::{SweepFile, run_sweep};

use crate::args::SweepArgs;
use crate::progress::StageBars;

pub fn run(a: SweepArgs) -> anyhow::Result<()> {
    let file = SweepFile::load(&a.grid)?;
    let plan = file.plan(&a.grid)?;
    if a.jobs == Some(0) {
        anyhow::bail!("--jobs must be at least 1");
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("--out: creating {}", a.out.display()))?;
    let jobs = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    eprintln!(
        "sweep: {} points × {} seeds on {}, {} trainings at once",
        plan.points.len(),
        plan.seeds,
        plan.arm,
        jobs
    );
    let bars = StageBars::default();
    let report = run_sweep(&plan, Some(&a.out), jobs, &bars)?;
    bars.finish();
    let md = report.markdown();
    let json = serde_json::to_string_pretty(&report)?;
    atomic_write(&a.out.join("sweep.md"), md.as_bytes())?;
    atomic_write(&a.out.join("sweep.json"), json.as_bytes())?;
    if a.json {
        println!("{json}");
    } else {
        print!("{md}");
        println!(
            "wrote {}/sweep.md, sweep.json and policies/",
            a.out.display()
        );
    }
    Ok(())
}
