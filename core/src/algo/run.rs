//! The training loop around [`Trainer`]: logging, NaN/Inf guard, periodic checkpoints, resume.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::trainer::{StepStats, Trainer};
use crate::error::{Error, Result};
use crate::rig::RigSpec;
use crate::tensor::Backend;

/// Options of a training run beyond the algorithm's config.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Read losses back every this many steps (and at the end).
    pub log_every: u64,
    /// CSV log of the losses (`step,critic_loss,actor_loss,mean_q,bc_loss`).
    pub csv: Option<PathBuf>,
    /// Write a full checkpoint every this many steps (0: never).
    pub checkpoint_every: u64,
    pub checkpoint_path: Option<PathBuf>,
}

/// What the training loop drives: one [`Trainer`] on its backend ([`Solo`]) or a
/// [`Cohort`](super::Cohort) of lone runs.
pub trait Training {
    /// Gradient steps done (by every agent).
    fn step(&self) -> u64;
    /// The configured step count.
    fn total(&self) -> u64;
    /// Trains every agent until `step` gradient steps are done.
    fn train_to(&mut self, step: u64);
    /// The losses of the last step, averaged over every agent.
    fn stats(&mut self) -> StepStats;
    /// The first error a backend reported, with the backend's name.
    fn error(&mut self) -> Option<(String, String)>;
    fn save_checkpoint(&mut self, rig: &RigSpec, path: &Path) -> Result<()>;
}

impl<T: Training + ?Sized> Training for &mut T {
    fn step(&self) -> u64 {
        (**self).step()
    }
    fn total(&self) -> u64 {
        (**self).total()
    }
    fn train_to(&mut self, step: u64) {
        (**self).train_to(step)
    }
    fn stats(&mut self) -> StepStats {
        (**self).stats()
    }
    fn error(&mut self) -> Option<(String, String)> {
        (**self).error()
    }
    fn save_checkpoint(&mut self, rig: &RigSpec, path: &Path) -> Result<()> {
        (**self).save_checkpoint(rig, path)
    }
}

/// One trainer on its backend.
pub struct Solo<'a, B: Backend> {
    pub be: &'a mut B,
    pub trainer: &'a mut Trainer<B>,
}

impl<B: Backend> Training for Solo<'_, B> {
    fn step(&self) -> u64 {
        self.trainer.step
    }

    fn total(&self) -> u64 {
        self.trainer.cfg.steps
    }

    fn train_to(&mut self, step: u64) {
        self.trainer.train_to(self.be, step);
    }

    fn stats(&mut self) -> StepStats {
        self.trainer.stats(self.be)
    }

    fn error(&mut self) -> Option<(String, String)> {
        self.be.error().map(|e| (self.be.name(), e))
    }

    fn save_checkpoint(&mut self, rig: &RigSpec, path: &Path) -> Result<()> {
        self.trainer.save_checkpoint(self.be, rig, path)
    }
}

/// Runs `trainer` up to its configured step count, calling `on_log` at every log point.
///
/// A non-finite loss stops the run with an error naming the step; checkpoints are only written
/// after a finite log point, so the last one on disk is the last good state.
pub fn run<B: Backend>(
    be: &mut B,
    trainer: &mut Trainer<B>,
    rig: &RigSpec,
    opts: &RunOptions,
    on_log: impl FnMut(&StepStats),
) -> Result<StepStats> {
    run_training(&mut Solo { be, trainer }, rig, opts, on_log)
}

/// [`run`] for any [`Training`]: trains from one log point to the next, so a cohort's runs
/// stay in step with each other at every log point and checkpoint.
pub fn run_training(
    training: &mut dyn Training,
    rig: &RigSpec,
    opts: &RunOptions,
    mut on_log: impl FnMut(&StepStats),
) -> Result<StepStats> {
    let log_every = opts.log_every.max(1);
    let mut csv = match &opts.csv {
        Some(p) => {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
            }
            let append = training.step() > 0 && p.exists();
            let f = std::fs::OpenOptions::new()
                .create(true)
                .append(append)
                .write(true)
                .truncate(!append)
                .open(p)
                .map_err(|e| Error::io(p, e))?;
            let mut w = std::io::BufWriter::new(f);
            if !append {
                writeln!(w, "step,critic_loss,actor_loss,mean_q,bc_loss")
                    .map_err(|e| Error::io(p, e))?;
            }
            Some((w, p.clone()))
        }
        None => None,
    };
    let total = training.total();
    let next_multiple = |s: u64, every: u64| (s / every + 1) * every;
    let mut last = StepStats::default();
    while training.step() < total {
        let now = training.step();
        let mut next = next_multiple(now, log_every).min(total);
        if opts.checkpoint_every > 0 {
            next = next.min(next_multiple(now, opts.checkpoint_every));
        }
        training.train_to(next);
        let s = training.step();
        let due_ckpt = opts.checkpoint_every > 0 && s.is_multiple_of(opts.checkpoint_every);
        let st = training.stats();
        if let Some((name, e)) = training.error() {
            return Err(Error::NoConvergence {
                what: format!("training on {name}"),
                reason: format!("{e} (at step {s})"),
            });
        }
        let vals = [st.critic_loss, st.actor_loss, st.mean_q, st.bc_loss];
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(Error::NoConvergence {
                what: "training".into(),
                reason: format!(
                    "non-finite loss at step {s} (critic {}, actor {}, mean Q {}); the last good checkpoint, if any, is kept",
                    st.critic_loss, st.actor_loss, st.mean_q
                ),
            });
        }
        if let Some((w, p)) = csv.as_mut() {
            writeln!(
                w,
                "{},{},{},{},{}",
                s, st.critic_loss, st.actor_loss, st.mean_q, st.bc_loss
            )
            .map_err(|e| Error::io(p.as_path(), e))?;
        }
        if due_ckpt && let Some(p) = &opts.checkpoint_path {
            if let Some((w, path)) = csv.as_mut() {
                w.flush().map_err(|e| Error::io(path.as_path(), e))?;
            }
            training.save_checkpoint(rig, p)?;
        }
        on_log(&st);
        last = st;
    }
    if let Some((mut w, p)) = csv {
        w.flush().map_err(|e| Error::io(p, e))?;
    }
    Ok(last)
}
