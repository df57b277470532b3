//! `visor sweep`: parses, runs the library's sweep (here, one job, or on a Ray cluster), prints
//! and writes the ranking.

use std::path::{Path, PathBuf};

use anyhow::Context;
use visor_core::fsutil::atomic_write;
use visor_core::study::{
    SweepFile, SweepJob, SweepPlan, assemble, finished, ibvs_reference, list_jobs, run_job,
    run_sweep,
};
use visor_core::tensor::Cpu;

use crate::args::{BackendArg, EmitArg, SimdArg, SweepArgs, SweepOn};
use crate::backend::{Chosen, choose, cpu_simd, cpu_threads, refuse_simd_on_gpu};
use crate::progress::StageBars;

/// The Ray driver, embedded so that the installed binary needs no checkout to use it.
const RAY_DRIVER: &str = include_str!("../../../cluster/ray_sweep.py");

pub fn run(a: SweepArgs) -> anyhow::Result<()> {
    if a.jobs == Some(0) {
        anyhow::bail!("--jobs must be at least 1");
    }
    if let Some(path) = &a.job {
        let job = SweepJob::load(path)?;
        return one_job(&a, &job);
    }
    let grid = a.grid.as_deref().expect("clap: grid unless --job");
    let plan = SweepFile::load(grid)?.plan(grid)?;
    if a.list_jobs {
        let listing = list_jobs(&plan, a.out.as_deref());
        println!("{}", serde_json::to_string_pretty(&listing)?);
        return Ok(());
    }
    if let Some(EmitArg::Slurm) = a.emit {
        return emit_slurm(&a, grid, &plan);
    }
    let out = a.out.as_deref().expect("clap: --out");
    std::fs::create_dir_all(out).with_context(|| format!("--out: creating {}", out.display()))?;
    if let Some(i) = a.index {
        let job = plan.job(i).context("--index")?;
        return one_job(&a, &job);
    }
    match a.on {
        SweepOn::Local => local(&a, &plan, out),
        SweepOn::Ray => ray(&a, grid, &plan, out),
    }
}

fn one_job(a: &SweepArgs, job: &SweepJob) -> anyhow::Result<()> {
    let out = a.out.as_deref().expect("clap: --out");
    if a.backend == BackendArg::Gpu {
        refuse_simd_on_gpu(a.simd)?;
    }
    let simd = cpu_simd(a.simd)?;
    let r = match choose(a.backend)? {
        Chosen::Cpu => {
            let mut be = Cpu::with_threads(cpu_threads(a.threads)?).with_simd(simd);
            run_job(&mut be, job, out)?
        }
        Chosen::Gpu(mut g) => {
            refuse_simd_on_gpu(a.simd)?;
            run_job(&mut g, job, out)?
        }
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "job {} (point {}, seed {}) in {:.1} s: wrote {} and {}",
            job.index,
            job.point,
            job.train.seed,
            r.seconds,
            out.join(job.result_file()).display(),
            out.join(job.policy_file()).display()
        );
    }
    Ok(())
}

fn local(a: &SweepArgs, plan: &SweepPlan, out: &Path) -> anyhow::Result<()> {
    let threads = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    eprintln!(
        "sweep: {} points × {} seeds on {}, up to {} trainings at once",
        plan.points.len(),
        plan.seeds,
        plan.arm,
        threads
    );
    let simd = cpu_simd(a.simd)?;
    let bars = StageBars::default();
    let (report, resumed) = run_sweep(plan, out, threads, simd, &bars)?;
    bars.finish();
    if resumed > 0 {
        eprintln!(
            "sweep: {resumed} of {} jobs were already in {}",
            plan.points.len() * plan.seeds,
            out.display()
        );
    }
    write_report(a, &report, out)
}

fn write_report(
    a: &SweepArgs,
    report: &visor_core::study::SweepReport,
    out: &Path,
) -> anyhow::Result<()> {
    let md = report.markdown();
    let json = serde_json::to_string_pretty(report)?;
    atomic_write(&out.join("sweep.md"), md.as_bytes())?;
    atomic_write(&out.join("sweep.json"), json.as_bytes())?;
    if a.json {
        println!("{json}");
    } else {
        print!("{md}");
        println!(
            "wrote {}/sweep.md, sweep.json, jobs/ and policies/ ({:.1} s)",
            out.display(),
            report.seconds
        );
    }
    Ok(())
}

/// Hands the jobs to the Ray driver (python), then assembles the report from the files it wrote.
fn ray(a: &SweepArgs, grid: &Path, plan: &SweepPlan, out: &Path) -> anyhow::Result<()> {
    let t0 = std::time::Instant::now();
    let threads = cpu_threads(a.threads.or(Some(1)))?;
    if a.backend == BackendArg::Gpu {
        refuse_simd_on_gpu(a.simd)?;
    }
    let exe = std::env::current_exe().context("locating the visor binary")?;
    let script = std::env::temp_dir().join(format!("visor-ray-sweep-{}.py", std::process::id()));
    std::fs::write(&script, RAY_DRIVER)
        .with_context(|| format!("writing the Ray driver to {}", script.display()))?;
    let mut cmd = std::process::Command::new(&a.python);
    cmd.arg(&script)
        .arg(grid)
        .arg("--out")
        .arg(out)
        .arg("--visor")
        .arg(&exe)
        .args(["--threads", &threads.to_string()])
        .args(["--backend", backend_name(a)?])
        .args(["--simd", a.simd.name()])
        .arg("--no-assemble");
    if let Some(addr) = &a.address {
        cmd.args(["--address", addr]);
    }
    if a.ship {
        cmd.arg("--ship");
    }
    let status = cmd.status();
    let _ = std::fs::remove_file(&script);
    let status = status.with_context(|| format!("--python: running {}", a.python))?;
    if !status.success() {
        anyhow::bail!(
            "--on ray: the Ray driver failed ({status}); jobs that finished are kept in {}, so \
             running the same command again runs only the rest",
            out.display()
        );
    }
    let jobs = plan.jobs();
    let results: Vec<_> = finished(&jobs, out).into_iter().flatten().collect();
    let report = assemble(
        plan,
        &results,
        ibvs_reference(plan)?,
        t0.elapsed().as_secs_f64(),
    )?;
    write_report(a, &report, out)
}

fn backend_name(a: &SweepArgs) -> anyhow::Result<&'static str> {
    match a.backend {
        crate::args::BackendArg::Cpu => Ok("cpu"),
        crate::args::BackendArg::Gpu => Ok("gpu"),
        crate::args::BackendArg::Auto => {
            anyhow::bail!("--backend auto: name cpu or gpu for cluster jobs (nodes differ)")
        }
    }
}

fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

/// A Slurm job array over the grid's jobs: one array task per job, then an assembling step.
fn emit_slurm(a: &SweepArgs, grid: &Path, plan: &SweepPlan) -> anyhow::Result<()> {
    let n = plan.points.len() * plan.seeds;
    let threads = cpu_threads(a.threads.or(Some(1)))?;
    let exe = absolute(&std::env::current_exe().context("locating the visor binary")?);
    let grid = absolute(grid);
    let out = absolute(a.out.as_deref().expect("clap: --out"));
    let dir = out.display().to_string();
    let script = format!(
        "#!/bin/bash\n\
         # visor sweep as a Slurm job array: {points} points x {seeds} seeds = {n} jobs of {grid}.\n\
         # Each array task runs one job and writes only its own two files into {dir}\n\
         # (a filesystem every node sees). Submit, then assemble when the array is done:\n\
         #   id=$(sbatch --parsable sweep.slurm)\n\
         #   sbatch --dependency=afterok:$id --wrap '{exe} sweep {grid} --out {dir}'\n\
         # A failed or cancelled task is rerun by resubmitting with --array=<its index>.\n\
         #SBATCH --job-name=visor-sweep\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --cpus-per-task={threads}\n\
         #SBATCH --output={dir}/slurm/%A_%a.log\n\
         set -euo pipefail\n\
         mkdir -p {dir}/slurm\n\
         exec {exe} sweep {grid} --out {dir} --index \"$SLURM_ARRAY_TASK_ID\" --threads {threads}{simd}\n",
        points = plan.points.len(),
        seeds = plan.seeds,
        grid = grid.display(),
        exe = exe.display(),
        last = n.saturating_sub(1),
        // Handed on as asked: the nodes' CPUs, not this one's, are checked against it.
        simd = match a.simd {
            SimdArg::Auto => String::new(),
            s => format!(" --simd {}", s.name()),
        },
    );
    std::fs::create_dir_all(out.join("slurm"))
        .with_context(|| format!("--out: creating {}", out.display()))?;
    let path = out.join("sweep.slurm");
    atomic_write(&path, script.as_bytes())?;
    println!("wrote {} ({n} array tasks)", path.display());
    Ok(())
}
