//! `visor bias`: runs the library's critic-bias study, writes its table, JSON and figure.

use anyhow::Context;
use visor_core::fsutil::atomic_write;
use visor_core::study::{BiasConfig, run_bias};

use crate::args::BiasArgs;
use crate::figures::line_figure;
use crate::progress::StageBars;

pub fn run(a: BiasArgs) -> anyhow::Result<()> {
    let mut cfg = BiasConfig::new(a.quick);
    if let Some(s) = a.steps {
        if s == 0 {
            anyhow::bail!("--steps must be at least 1");
        }
        cfg.steps = s;
        cfg.eval_every = cfg.eval_every.min(s);
    }
    if let Some(n) = a.seeds {
        if n == 0 {
            anyhow::bail!("--seeds must be at least 1");
        }
        cfg.seeds = n;
    }
    let simd = crate::backend::cpu_simd(a.kernels.simd)?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("--out: creating {}", a.out.display()))?;
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let bars = StageBars::default();
    let report = run_bias(&cfg, threads, simd, &bars)?;
    bars.finish();
    let series: Vec<(String, Vec<(f64, f64)>)> = report
        .settings
        .iter()
        .map(|s| {
            (
                format!(
                    "M = {}, {}",
                    s.critics,
                    format!("{:?}", s.reduce).to_lowercase()
                ),
                s.curve
                    .iter()
                    .map(|p| (p.step as f64, p.bias.mean))
                    .collect(),
            )
        })
        .collect();
    line_figure(
        &a.out.join("bias"),
        "critic estimation bias: Q(s, π(s)) − true return",
        "training step",
        "bias (reward units)",
        &series,
    )?;
    let md = report.markdown();
    atomic_write(&a.out.join("bias.md"), md.as_bytes())?;
    atomic_write(
        &a.out.join("bias.json"),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    print!("{md}");
    println!(
        "wrote {}/bias.md, bias.json and bias.png/svg",
        a.out.display()
    );
    Ok(())
}
