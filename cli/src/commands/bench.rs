//! `visor bench train`: training throughput on this machine.

use std::time::{Duration, Instant};

use serde::Serialize;
use visor_core::Rig;
use visor_core::algo::{TrainConfig, Trainer};
use visor_core::dataset::{self, CollectConfig, RecombineConfig};
use visor_core::env::EnvConfig;
use visor_core::tensor::{Backend, Cpu, peak_gflops};

use crate::args::{BenchCommand, BenchTrainArgs};
use crate::backend::{Chosen, choose};

#[derive(Serialize)]
struct Row {
    backend: String,
    batch: usize,
    critics: usize,
    agents: usize,
    steps_per_s: f64,
    steps_per_s_aggregate: f64,
    mflop_per_step: f64,
    gflops: f64,
    /// The measured FMA peak of the threads this row used (CPU only), and gflops / peak.
    peak_gflops: Option<f64>,
    of_peak: Option<f64>,
}

pub fn run(c: BenchCommand) -> anyhow::Result<()> {
    match c {
        BenchCommand::Train(a) => train(a),
    }
}

fn train(a: BenchTrainArgs) -> anyhow::Result<()> {
    let rows = match choose(a.backend)? {
        Chosen::Cpu => {
            let threads = match &a.threads {
                Some(t) => t.clone(),
                None => vec![crate::backend::cpu_threads(None)?],
            };
            let mut rows = Vec::new();
            for &t in &threads {
                let t = crate::backend::cpu_threads(Some(t))?;
                let mut be = Cpu::with_threads(t);
                let peak = peak_gflops(be.simd(), t, Duration::from_millis(300));
                for mut r in train_on(&mut be, &a)? {
                    r.peak_gflops = Some(peak);
                    r.of_peak = Some(r.gflops / peak);
                    rows.push(r);
                }
            }
            rows
        }
        Chosen::Gpu(mut g) => train_on(&mut g, &a)?,
    };
    print_rows(&rows, a.json)
}

fn train_on<B: Backend>(be: &mut B, a: &BenchTrainArgs) -> anyhow::Result<Vec<Row>> {
    let rig = Rig::preset("puma560")?;
    let collect = CollectConfig {
        episodes: 4,
        steps: 500,
        ..Default::default()
    };
    let ds = dataset::build(
        &rig,
        &EnvConfig::default(),
        &collect,
        &RecombineConfig::default(),
        |_, _| {},
    )?;
    let mut rows = Vec::new();
    for &agents in &a.agents {
        for &batch in &a.batch {
            for &critics in &a.critics {
                let cfg = TrainConfig {
                    batch,
                    critics,
                    steps: u64::MAX,
                    ..TrainConfig::default()
                };
                let mut tr = Trainer::new(be, cfg, agents, &ds.transitions, 0.05)?;
                let warm = (a.steps / 10).max(1);
                for _ in 0..warm {
                    tr.step(be);
                }
                be.sync();
                let t0 = Instant::now();
                for _ in 0..a.steps {
                    tr.step(be);
                }
                be.sync();
                if let Some(e) = be.error() {
                    anyhow::bail!("benchmark agents {agents} batch {batch} critics {critics}: {e}");
                }
                let secs = t0.elapsed().as_secs_f64();
                let sps = a.steps as f64 / secs;
                let flops = tr.flops_per_step();
                rows.push(Row {
                    backend: be.name(),
                    batch,
                    critics,
                    agents,
                    steps_per_s: sps,
                    steps_per_s_aggregate: sps * agents as f64,
                    mflop_per_step: flops / 1e6,
                    gflops: flops * sps / 1e9,
                    peak_gflops: None,
                    of_peak: None,
                });
            }
        }
    }
    Ok(rows)
}

fn print_rows(rows: &[Row], json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(rows)?);
    } else {
        println!(
            "backend              agents  batch  critics  steps/s  agg steps/s  MFLOP/step  GFLOP/s  of measured peak"
        );
        for r in rows {
            let of_peak = match (r.of_peak, r.peak_gflops) {
                (Some(f), Some(p)) => format!("{:>5.1}% of {p:.0}", 100.0 * f),
                _ => "-".into(),
            };
            println!(
                "{:<19}  {:>6}  {:>5}  {:>7}  {:>7.0}  {:>11.0}  {:>10.2}  {:>7.1}  {of_peak}",
                r.backend,
                r.agents,
                r.batch,
                r.critics,
                r.steps_per_s,
                r.steps_per_s_aggregate,
                r.mflop_per_step,
                r.gflops
            );
        }
    }
    Ok(())
}
