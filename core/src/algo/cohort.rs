//! K agents on the CPU as lone runs side by side: the CPU's way to train many agents at once.
//!
//! Stacking K agents into one trainer saves per-op overhead and nothing else: every agent has
//! its own weights and moments, and past the caches a stack streams all of them on every op.
//! With the paper's 256-256 networks a stack of 16 agents at batch 8 made 0.43× one agent's
//! steps/s in aggregate on a two-core Zen 4 EPYC, where 16 lone runs, one per core at a time,
//! made 1.35× (README, "Stacked agents and memory traffic"). A [`Cohort`] therefore cuts the K
//! agents into stacks of consecutive seeds no larger than [`stack_limit`] (lone runs for the
//! paper's networks), gives each its own one-thread backend, and trains them on the cores from
//! one log point to the next. All of them sample from one copy of the encoded dataset
//! ([`Trainer::sharing`]), so K runs need no more memory for the data than one.
//!
//! A stacked agent trains bit for bit as a lone run of its seed, and one thread gives the
//! same bits as two, so a cohort's policies are those of one stacked trainer of all K agents
//! on any backend and thread count; its checkpoints are the same file and resume either way.

use std::borrow::Cow;
use std::collections::VecDeque;
use std::path::Path;
use std::sync::{Arc, Mutex};

use super::checkpoint::{CheckpointFile, save_checkpoint_of};
use super::config::TrainConfig;
use super::policy::Policy;
use super::run::Training;
use super::trainer::{StatParts, StepStats, TrainData, Trainer, step_traffic};
use crate::dataset::Transitions;
use crate::error::Result;
use crate::rig::RigSpec;
use crate::tensor::{Backend, Cpu, Simd};

/// A stack of agents trains as one only while its modelled traffic per step
/// ([`step_traffic`]) stays within this many bytes; a [`Cohort`] (and `study::train_all`) cuts
/// more agents into stacks that do (one agent at least). Agent-steps/s of a stack against one
/// agent, batch 8, M = 3, one core of a Zen 4 EPYC (1 MB L2, 32 MB L3; modelled traffic of the
/// stack in brackets, as the model counted before each pair of steps shared one target pass,
/// which takes 5% off at 256-256):
///
/// | hidden | 2 agents | 4 | 8 | 16 |
/// |---|---|---|---|---|
/// | 32-32 | 1.10 (0.5 MB) | 1.10 (0.9) | 1.12 (1.9) | 1.13 (3.7) |
/// | 64-64 | 1.03 (1.6) | 1.01 (3.2) | 0.99 (6.3) | 1.00 (12.6) |
/// | 128-128 | 1.00 (5.7) | 0.99 (11.4) | 0.83 (22.8) | 0.65 (45.6) |
/// | 256-256 (the paper's) | 0.95 (21.6) | 0.68 (43.3) | 0.53 (86.5) | 0.40 (173) |
pub const STACK_BYTES: f64 = 12e6;

/// The most agents of `cfg` (states of `state_dim`, actions of `action_dim`) that one CPU stack
/// holds within [`STACK_BYTES`] (at least one).
pub fn stack_limit(cfg: &TrainConfig, state_dim: usize, action_dim: usize) -> usize {
    let one = step_traffic(cfg, 1, state_dim, action_dim);
    ((STACK_BYTES / one).floor() as usize).max(1)
}

/// The stacks a cohort of `agents` agents trains as on `threads` cores: consecutive runs of
/// agents, each at most `limit` long and short enough that every core gets one where there
/// are agents enough. Returns each stack's first agent and its size.
pub fn cohort_stacks(agents: usize, limit: usize, threads: usize) -> Vec<(usize, usize)> {
    let size = limit.max(1).min(agents.div_ceil(threads.max(1)).max(1));
    (0..agents)
        .step_by(size)
        .map(|first| (first, size.min(agents - first)))
        .collect()
}

/// How many turns a stack's way to the next log point is cut into. Whole segments let the
/// cores run out unevenly: three lone runs on two cores left one idle for a third of every
/// segment. With turns, the cores finish within one turn of each other. A stack changing
/// cores costs next to nothing: its state is in the shared L3 either way at 256-256, and a
/// small stack refills its core's L2 in microseconds against milliseconds of work a turn.
const PIECES: u64 = 8;

/// One stack of the cohort on its own backend.
struct Member {
    be: Cpu,
    tr: Trainer<Cpu>,
    /// Index of its first agent in the cohort.
    first: usize,
}

impl Member {
    fn train_to(&mut self, step: u64) {
        self.tr.train_to(&mut self.be, step);
    }
}

/// K agents of one configuration (seeds `cfg.seed + k`) trained as stacks side by side on the
/// CPU's cores, in step at every log point.
pub struct Cohort {
    pub cfg: TrainConfig,
    pub agents: usize,
    threads: usize,
    members: Vec<Member>,
    data: Arc<TrainData<Cpu>>,
}

impl Cohort {
    /// Sets up `agents` agents of `cfg` on `data` (taken over: encoded in place and held once)
    /// with actions bounded by `action_bound`, to train on `threads` cores in stacks of at
    /// most [`stack_limit`] agents. Refuses, before allocating anything, what [`Trainer::new`]
    /// would refuse for one stack of all of them ([`TrainData::new`]).
    pub fn new(
        cfg: TrainConfig,
        agents: usize,
        threads: usize,
        data: Transitions,
        action_bound: f32,
    ) -> Result<Self> {
        let (s, a) = (data.state_dim, data.action_dim);
        let mut be = Cpu::new();
        let data = Arc::new(TrainData::new(
            &mut be,
            &cfg,
            agents,
            Cow::Owned(data),
            action_bound,
        )?);
        let threads = threads.max(1);
        let mut members = Vec::new();
        let mut spare = Some(be);
        for (first, size) in cohort_stacks(agents, stack_limit(&cfg, s, a), threads) {
            let mut be = spare.take().unwrap_or_default();
            let seed = TrainConfig {
                seed: cfg.seed + first as u64,
                ..cfg.clone()
            };
            let tr = Trainer::sharing(&mut be, seed, size, &data)?;
            members.push(Member { be, tr, first });
        }
        Ok(Cohort {
            cfg,
            agents,
            threads,
            members,
            data,
        })
    }

    /// Runs every stack on the kernels of `simd` (lowered to what the CPU has) instead of the
    /// best ones, as [`Cpu::with_simd`] does for one backend: to time another machine's path.
    pub fn with_simd(mut self, simd: Simd) -> Self {
        for m in &mut self.members {
            m.be = std::mem::take(&mut m.be).with_simd(simd);
        }
        self
    }

    /// The kernels its stacks train on ([`Backend::kernels`]; every stack the same).
    pub fn kernels(&self) -> String {
        self.members[0].be.kernels()
    }

    /// The stacks it trains as: each one's first agent and size.
    pub fn stacks(&self) -> Vec<(usize, usize)> {
        self.members
            .iter()
            .map(|m| (m.first, m.tr.agents))
            .collect()
    }

    /// Cores it trains on at once.
    pub fn threads(&self) -> usize {
        self.threads.min(self.members.len())
    }

    /// FLOPs of one step of every agent (`Trainer::flops_per_step` over the stacks).
    pub fn flops_per_step(&self) -> f64 {
        self.members.iter().map(|m| m.tr.flops_per_step()).sum()
    }

    /// The traffic model of one step of every agent (`Trainer::bytes_per_step` over the
    /// stacks).
    pub fn bytes_per_step(&self) -> f64 {
        self.members.iter().map(|m| m.tr.bytes_per_step()).sum()
    }

    /// The dataset every stack samples from.
    pub fn data(&self) -> &Arc<TrainData<Cpu>> {
        &self.data
    }

    /// The deployable policy of agent `k` (`k < agents`).
    pub fn policy(&mut self, k: usize, rig: &RigSpec) -> Policy {
        let m = self
            .members
            .iter_mut()
            .rev()
            .find(|m| m.first <= k)
            .expect("agent index within the cohort");
        // Its config is the cohort's with the seed of agent `k`.
        m.tr.policy(&mut m.be, k - m.first, rig)
    }

    /// Restores a checkpoint of all K agents (written by a cohort or by one stacked trainer
    /// of the same run, on any backend); errors name what differs.
    pub fn load_checkpoint(&mut self, rig: &RigSpec, path: &Path) -> Result<()> {
        let file = CheckpointFile::read(path)?;
        let st = file.tensors()?;
        let step = file.check(&st, &self.cfg, self.agents, &self.members[0].tr, rig)?;
        for m in &mut self.members {
            m.tr.import_agents(&mut m.be, &st, m.first, path)?;
            m.tr.step = step;
        }
        Ok(())
    }
}

impl Training for Cohort {
    fn step(&self) -> u64 {
        self.members[0].tr.step
    }

    fn total(&self) -> u64 {
        self.cfg.steps
    }

    /// The cores take turns on the stacks, a [`PIECES`]th of the way to `step` at a time, so
    /// that they finish together even when the stacks do not divide evenly between them.
    fn train_to(&mut self, step: u64) {
        let workers = self.threads();
        if workers == 1 {
            self.members.iter_mut().for_each(|m| m.train_to(step));
            return;
        }
        let piece = step.saturating_sub(self.step()).div_ceil(PIECES).max(1);
        let queue = Mutex::new(self.members.iter_mut().collect::<VecDeque<_>>());
        std::thread::scope(|s| {
            for _ in 0..workers {
                s.spawn(|| {
                    loop {
                        let Some(m) = queue.lock().expect("queue").pop_front() else {
                            break;
                        };
                        m.train_to(step.min(m.tr.step + piece));
                        if m.tr.step < step {
                            queue.lock().expect("queue").push_back(m);
                        }
                    }
                });
            }
        });
    }

    fn stats(&mut self) -> StepStats {
        let mut parts = StatParts::default();
        for m in &mut self.members {
            parts.extend(m.tr.stat_parts(&mut m.be));
        }
        parts.stats(&self.cfg, self.data.action_dim)
    }

    fn error(&mut self) -> Option<(String, String)> {
        None
    }

    fn save_checkpoint(&mut self, rig: &RigSpec, path: &Path) -> Result<()> {
        let members = self.members.iter_mut().map(|m| (&mut m.be, &m.tr, m.first));
        save_checkpoint_of(&self.cfg, self.agents, rig, path, members)
    }
}

#[cfg(test)]
mod tests {
    use super::cohort_stacks;

    #[test]
    fn stacks_cover_every_agent_once_and_give_every_core_work() {
        // The paper's networks: lone runs.
        assert_eq!(cohort_stacks(3, 1, 2), vec![(0, 1), (1, 1), (2, 1)]);
        // Small networks stack, but not onto one core while the other idles.
        assert_eq!(cohort_stacks(4, 16, 2), vec![(0, 2), (2, 2)]);
        assert_eq!(cohort_stacks(5, 16, 2), vec![(0, 3), (3, 2)]);
        assert_eq!(
            cohort_stacks(16, 4, 2),
            vec![(0, 4), (4, 4), (8, 4), (12, 4)]
        );
        assert_eq!(cohort_stacks(1, 4, 2), vec![(0, 1)]);
        assert_eq!(cohort_stacks(2, 4, 1), vec![(0, 2)]);
    }
}
