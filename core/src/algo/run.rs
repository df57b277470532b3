//! The training loop around [`Trainer`]: logging, NaN/Inf guard, periodic checkpoints, resume.

use std::io::Write;
use std::path::PathBuf;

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

/// Runs `trainer` up to its configured step count, calling `on_log` at every log point.
///
/// A non-finite loss stops the run with an error naming the step; checkpoints are only written
/// after a finite log point, so the last one on disk is the last good state.
pub fn run<B: Backend>(
    be: &mut B,
    trainer: &mut Trainer<B>,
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
            let append = trainer.step > 0 && p.exists();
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
    let total = trainer.cfg.steps;
    let mut last = StepStats::default();
    while trainer.step < total {
        trainer.step(be);
        let s = trainer.step;
        let due_ckpt = opts.checkpoint_every > 0 && s % opts.checkpoint_every == 0;
        if s % log_every == 0 || s == total || due_ckpt {
            let st = trainer.stats(be);
            if let Some(e) = be.error() {
                return Err(Error::NoConvergence {
                    what: format!("training on {}", be.name()),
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
                trainer.save_checkpoint(be, rig, p)?;
            }
            on_log(&st);
            last = st;
        }
    }
    if let Some((mut w, p)) = csv {
        w.flush().map_err(|e| Error::io(p, e))?;
    }
    Ok(last)
}
