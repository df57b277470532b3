//! `visor train`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use visor_core::algo::run::{RunOptions, run as run_training};
use visor_core::algo::{Algo, TrainConfig, Trainer, save_policy};
use visor_core::dataset::{self, Dataset};
use visor_core::tensor::{Backend, Cpu};

use crate::args::{AlgoArg, TrainArgs};
use crate::backend::{Chosen, choose};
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
    let cfg = config_from_args(&a)?;
    let ds = dataset::load(&a.dataset)?;
    match choose(a.backend)? {
        Chosen::Cpu => {
            let threads = crate::backend::cpu_threads(a.threads)?;
            let limit = visor_core::study::stack_limit(&cfg, &ds);
            if a.agents > limit {
                eprintln!(
                    "note: on the CPU a stack of more than {limit} such agents trains slower per \
                     agent than lone runs (their weights and moments outgrow the caches); \
                     separate runs, or `visor sweep`, give the same policies faster"
                );
            }
            train_on(&mut Cpu::with_threads(threads), &a, cfg, ds)
        }
        Chosen::Gpu(mut g) => train_on(&mut g, &a, cfg, ds),
    }
}

/// Trains on `ds`, which it consumes: the trainer takes the dataset's arrays as its own.
fn train_on<B: Backend>(
    be: &mut B,
    a: &TrainArgs,
    cfg: TrainConfig,
    ds: Dataset,
) -> anyhow::Result<()> {
    let rig = ds.meta.rig.clone();
    let bound = ds.meta.env.action_bound as f32;
    eprintln!("config: {}", serde_json::to_string(&cfg)?);
    eprintln!(
        "dataset: {} ({} transitions, arm {}), agents: {}, backend: {}",
        a.dataset.display(),
        ds.transitions.len(),
        rig.arm.name,
        a.agents,
        be.name()
    );
    let mut trainer = Trainer::from_transitions(be, cfg.clone(), a.agents, ds.transitions, bound)?;
    if let Some(ck) = &a.resume {
        trainer.load_checkpoint(be, &rig, ck).context("--resume")?;
        eprintln!("resumed at step {} from {}", trainer.step, ck.display());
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
    let pb = bar(cfg.steps, "train");
    pb.set_position(trainer.step);
    let start = Instant::now();
    let first = trainer.step;
    let last = run_training(be, &mut trainer, &rig, &opts, |st| {
        let rate = (st.step - first) as f64 / start.elapsed().as_secs_f64().max(1e-9);
        pb.set_position(st.step);
        pb.set_message(format!(
            "{rate:.0} steps/s  critic {:.4}  actor {:.4}  Q {:.3}",
            st.critic_loss, st.actor_loss, st.mean_q
        ));
    })?;
    pb.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    for k in 0..a.agents {
        let p = agent_path(&a.out, k, a.agents);
        save_policy(&trainer.policy(be, k, &rig), &p)?;
    }
    let done = trainer.step - first;
    println!(
        "trained {} agent(s) of {:?} for {} steps in {:.1} s ({:.0} steps/s per agent)",
        a.agents,
        cfg.algo,
        trainer.step,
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
