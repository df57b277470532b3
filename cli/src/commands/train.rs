//! `visor train`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::ValueEnum;
use visor_core::algo::run::{RunOptions, Solo, Training, run_training};
use visor_core::algo::{Algo, Cohort, TrainConfig, Trainer, checkpoint_kernels, save_policy};
use visor_core::dataset::{self, Dataset};
use visor_core::rig::RigSpec;
use visor_core::tensor::{Backend, Cpu, Simd};

use crate::args::{AlgoArg, BackendArg, SimdArg, TrainArgs};
use crate::backend::{Chosen, choose, refuse_simd_on_gpu};
use crate::progress::bar;

fn with_suffix(p: &Path, suffix: &str) -> PathBuf {
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let stem = stem
        .strip_suffix(".safetensors")
        .unwrap_or(&stem)
        .to_string();
    p.with_file_name(format!("{stem}{suffix}"))
}

/// The policy path of agent k.
pub fn agent_path(out: &Path, k: usize, agents: usize) -> PathBuf {
    if agents == 1 {
        out.to_path_buf()
    } else {
        with_suffix(out, &format!("-{k}.safetensors"))
    }
}

pub fn config_from_args(a: &TrainArgs) -> anyhow::Result<TrainConfig> {
    let algo = a.algo.map(|x| match x {
        AlgoArg::Mnmd3bc => Algo::Mnmd3bc,
        AlgoArg::Td3bc => Algo::Td3bc,
    });
    let mut cfg = match &a.config {
        Some(p) => TrainConfig::from_file(p, algo).context("--config")?,
        None => TrainConfig::preset(algo.unwrap_or(Algo::Mnmd3bc)),
    };
    if let Some(m) = a.critics {
        cfg.critics = m;
    }
    if let Some(s) = a.steps {
        cfg.steps = s;
    }
    if let Some(b) = a.batch {
        cfg.batch = b;
    }
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    cfg.validate().context("training configuration")?;
    Ok(cfg)
}

pub fn run(a: TrainArgs) -> anyhow::Result<()> {
    if a.agents == 0 {
        anyhow::bail!("--agents 0: need at least one agent");
    }
    let cfg = config_from_args(&a)?;
    if a.backend == BackendArg::Gpu {
        refuse_simd_on_gpu(a.kernels.simd)?;
    }
    let simd = crate::backend::cpu_simd(a.kernels.simd)?;
    let ds = dataset::load(&a.dataset)?;
    match choose(a.backend)? {
        Chosen::Cpu => {
            let threads = crate::backend::cpu_threads(a.threads)?;
            if a.agents > 1 {
                train_cohort(&a, cfg, ds, threads, simd)
            } else {
                train_solo(Cpu::with_threads(threads).with_simd(simd), &a, cfg, ds)
            }
        }
        Chosen::Gpu(g) => {
            refuse_simd_on_gpu(a.kernels.simd)?;
            train_solo(g, &a, cfg, ds)
        }
    }
}

/// All `--agents` in one trainer on `be`, which takes the dataset's arrays as its own.
fn train_solo<B: Backend>(
    mut be: B,
    a: &TrainArgs,
    cfg: TrainConfig,
    ds: Dataset,
) -> anyhow::Result<()> {
    let bound = ds.meta.env.action_bound as f32;
    let trainer = Trainer::from_transitions(&mut be, cfg.clone(), a.agents, ds.transitions, bound)?;
    train_on(&mut Run::Solo(be, Box::new(trainer)), a, &cfg, &ds.meta.rig)
}

/// K agents on the CPU: lone runs (or small stacks) side by side on the cores, sharing the
/// dataset, which beats one stack of all K (see `algo::Cohort`).
fn train_cohort(
    a: &TrainArgs,
    cfg: TrainConfig,
    ds: Dataset,
    threads: usize,
    simd: Simd,
) -> anyhow::Result<()> {
    let bound = ds.meta.env.action_bound as f32;
    let cohort =
        Cohort::new(cfg.clone(), a.agents, threads, ds.transitions, bound)?.with_simd(simd);
    let stacks = cohort.stacks();
    let largest = stacks.iter().map(|s| s.1).max().unwrap_or(1);
    let how = if largest == 1 {
        format!("{} lone runs", stacks.len())
    } else {
        format!("{} stack(s) of up to {largest}", stacks.len())
    };
    eprintln!(
        "cpu: {} agents as {how} on {} thread(s), sharing one copy of the dataset",
        a.agents,
        cohort.threads()
    );
    let mut run: Run<Cpu> = Run::Cohort(cohort);
    train_on(&mut run, a, &cfg, &ds.meta.rig)
}

/// What `visor train` drives: one trainer on its backend, or a CPU cohort.
enum Run<B: Backend> {
    Solo(B, Box<Trainer<B>>),
    Cohort(Cohort),
}

impl<B: Backend> Run<B> {
    fn session(&mut self) -> Box<dyn Training + '_> {
        match self {
            Run::Solo(be, trainer) => Box::new(Solo { be, trainer }),
            Run::Cohort(c) => Box::new(c),
        }
    }

    /// Transitions the run samples from.
    fn transitions(&self) -> usize {
        match self {
            Run::Solo(_, trainer) => trainer.data().len(),
            Run::Cohort(c) => c.data().len(),
        }
    }

    fn backend_name(&self) -> String {
        match self {
            Run::Solo(be, _) => be.name(),
            Run::Cohort(c) => format!("cpu ({} thread(s), one per run)", c.threads()),
        }
    }

    fn kernels(&self) -> String {
        match self {
            Run::Solo(be, _) => be.kernels(),
            Run::Cohort(c) => c.kernels(),
        }
    }

    fn resume(&mut self, rig: &RigSpec, ck: &Path) -> visor_core::Result<()> {
        match self {
            Run::Solo(be, trainer) => trainer.load_checkpoint(be, rig, ck),
            Run::Cohort(c) => c.load_checkpoint(rig, ck),
        }
    }

    fn policy(&mut self, k: usize, rig: &RigSpec) -> visor_core::algo::Policy {
        match self {
            Run::Solo(be, trainer) => trainer.policy(be, k, rig),
            Run::Cohort(c) => c.policy(k, rig),
        }
    }
}

/// What to say when a checkpoint trained on the kernels `then` resumes on `now`, on a CPU
/// whose best level is `best`: nothing where they are the same (or the checkpoint predates the
/// record), else that the run goes on but will not end with an uninterrupted run's weights, and
/// how to keep them where this machine can.
fn resume_warning(then: Option<&str>, now: &str, best: Simd) -> Option<String> {
    let then = then.filter(|t| *t != now)?;
    let level = then
        .strip_prefix("cpu ")
        .and_then(|l| SimdArg::from_str(l, false).ok())
        .filter(|_| now.starts_with("cpu "));
    let hint = match level {
        Some(l) if crate::backend::simd_level(l, best).is_ok() => {
            format!(" (`--simd {}` keeps them)", l.name())
        }
        Some(l) => format!(" (only a CPU with {} keeps them)", l.name()),
        None => String::new(),
    };
    Some(format!(
        "the checkpoint trained on {then} kernels and this run trains on {now}: it goes on, \
         but its weights will part from an uninterrupted run's in their last bits within a few \
         steps{hint}"
    ))
}

/// Trains `run` (built on the dataset at `a.dataset`) and writes every agent's policy.
fn train_on<B: Backend>(
    run: &mut Run<B>,
    a: &TrainArgs,
    cfg: &TrainConfig,
    rig: &RigSpec,
) -> anyhow::Result<()> {
    eprintln!("config: {}", serde_json::to_string(cfg)?);
    eprintln!(
        "dataset: {} ({} transitions, arm {}), agents: {}, backend: {}, kernels: {}",
        a.dataset.display(),
        run.transitions(),
        rig.arm.name,
        a.agents,
        run.backend_name(),
        run.kernels()
    );
    if let Some(ck) = &a.resume {
        let then = checkpoint_kernels(ck).context("--resume")?;
        if let Some(w) = resume_warning(then.as_deref(), &run.kernels(), Simd::detect()) {
            eprintln!("warning: --resume {}: {w}", ck.display());
        }
        run.resume(rig, ck).context("--resume")?;
    }
    let ckpt = a
        .checkpoint
        .clone()
        .unwrap_or_else(|| with_suffix(&a.out, ".ckpt.safetensors"));
    let opts = RunOptions {
        log_every: a.log_every,
        csv: Some(
            a.log
                .clone()
                .unwrap_or_else(|| with_suffix(&a.out, ".losses.csv")),
        ),
        checkpoint_every: a.checkpoint_every,
        checkpoint_path: Some(ckpt),
    };
    let mut session = run.session();
    let first = session.step();
    if let Some(ck) = &a.resume {
        eprintln!("resumed at step {first} from {}", ck.display());
    }
    let pb = bar(cfg.steps, "train");
    pb.set_position(first);
    let start = Instant::now();
    let last = run_training(&mut *session, rig, &opts, |st| {
        let rate = (st.step - first) as f64 / start.elapsed().as_secs_f64().max(1e-9);
        pb.set_position(st.step);
        pb.set_message(format!(
            "{rate:.0} steps/s  critic {:.4}  actor {:.4}  Q {:.3}",
            st.critic_loss, st.actor_loss, st.mean_q
        ));
    })?;
    pb.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let step = session.step();
    drop(session);
    for k in 0..a.agents {
        let p = agent_path(&a.out, k, a.agents);
        save_policy(&run.policy(k, rig), &p)?;
    }
    let done = step - first;
    println!(
        "trained {} agent(s) of {:?} for {} steps in {:.1} s ({:.0} steps/s per agent)",
        a.agents,
        cfg.algo,
        step,
        secs,
        done as f64 / secs.max(1e-9)
    );
    println!(
        "final: critic loss {:.5}, actor loss {:.5}, mean Q {:.4}, BC {:.5}",
        last.critic_loss, last.actor_loss, last.mean_q, last.bc_loss
    );
    if a.agents > 1 {
        println!("agent  seed  critic_loss  policy");
        for (k, l) in last.critic_loss_per_agent.iter().enumerate() {
            println!(
                "{k:>5}  {:>4}  {l:>11.5}  {}",
                cfg.seed + k as u64,
                agent_path(&a.out, k, a.agents).display()
            );
        }
    } else {
        println!("wrote {}", a.out.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::resume_warning;
    use visor_core::tensor::Simd;

    #[test]
    fn a_resume_on_other_kernels_is_named() {
        let best = Simd::Avx512;
        assert_eq!(resume_warning(Some("cpu avx2"), "cpu avx2", best), None);
        assert_eq!(resume_warning(None, "cpu avx2", best), None);
        let w = resume_warning(Some("cpu avx512"), "cpu avx2", best).unwrap();
        assert!(
            w.contains("cpu avx512") && w.contains("cpu avx2") && w.contains("`--simd avx512`"),
            "{w}"
        );
        // Where this CPU lacks the checkpoint's level, no flag is offered that it would refuse.
        let w = resume_warning(Some("cpu avx512"), "cpu avx2", Simd::Avx2).unwrap();
        assert!(
            !w.contains("--simd") && w.contains("only a CPU with avx512"),
            "{w}"
        );
        let w = resume_warning(Some("cpu avx2"), "wgpu: lavapipe", best).unwrap();
        assert!(!w.contains("--simd") && !w.contains("only"), "{w}");
    }
}
