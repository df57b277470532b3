//! MN-MD3+BC (and TD3+BC as its M = 2, min-target, Q1-actor setting), written once over
//! `B: Backend`, for K independent agents stacked into one pass.
//!
//! Shapes: the actor stack has G = K members, the critic stack G = K·M (member `k·M + i` is critic
//! i of agent k). All buffers are allocated in [`Trainer::new`]; [`Trainer::step`] allocates
//! nothing and reads nothing back.

use std::borrow::Cow;
use std::sync::Arc;

use super::config::{ActorQ, BcWeight, TargetReduce, TrainConfig};
use super::encoding::{InputMap, StateEncoding};
use crate::dataset::Transitions;
use crate::error::{Error, Result};
use crate::nn::StackedMlp;
use crate::tensor::{Act, AdamStep, Backend, StackReduce};

/// Stream tags, so that every kind of draw has its own random sequence.
const STREAM_INDEX: u64 = 0x1d_0000;
const STREAM_NOISE: u64 = 0x2e_0000;
const STREAM_ACTOR: u64 = 1 << 40;
const STREAM_CRITIC: u64 = 2 << 40;
const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;
const EPS: f32 = 1e-8;

/// State normalisation statistics (per state dimension).
#[derive(Clone, Debug, PartialEq)]
pub struct Normalizer {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Normalizer {
    /// Mean and std of observation rows of width `s`; std + 1e-3 as TD3+BC, so constant
    /// dimensions do not divide by zero.
    pub fn from_rows(rows: &[f32], s: usize) -> Self {
        let n = (rows.len() / s.max(1)).max(1) as f64;
        let mut mean = vec![0f64; s];
        let mut sq = vec![0f64; s];
        for row in rows.chunks_exact(s) {
            for j in 0..s {
                mean[j] += row[j] as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        for row in rows.chunks_exact(s) {
            for j in 0..s {
                let d = row[j] as f64 - mean[j];
                sq[j] += d * d;
            }
        }
        Normalizer {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std: sq.iter().map(|&v| ((v / n).sqrt() + 1e-3) as f32).collect(),
        }
    }

    /// The identity (for `normalize = false`).
    pub fn identity(s: usize) -> Self {
        Normalizer {
            mean: vec![0.0; s],
            std: vec![1.0; s],
        }
    }

    pub fn apply_in_place(&self, x: &mut [f32]) {
        for (j, v) in x.iter_mut().enumerate() {
            *v = (*v - self.mean[j]) / self.std[j];
        }
    }
}

/// Losses and Q statistics of one logged step, averaged over agents.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepStats {
    pub step: u64,
    /// eq. (7): `1/N Σ_b Σ_i (Q_i − y)²`.
    pub critic_loss: f32,
    /// eq. (9) (or TD3+BC's loss) at the last actor update.
    pub actor_loss: f32,
    /// Mean Q of the policy's actions at the last actor update.
    pub mean_q: f32,
    /// The BC term alone.
    pub bc_loss: f32,
    /// Per agent: critic loss.
    pub critic_loss_per_agent: Vec<f32>,
}

/// A logged step's sums per agent, before they are averaged into [`StepStats`].
#[derive(Clone, Debug, Default)]
pub(crate) struct StatParts {
    pub step: u64,
    /// Per agent: Σ over the minibatch of the critic loss, of the BC term, and mean |Q|.
    pub critic: Vec<f32>,
    pub bc: Vec<f32>,
    pub q_abs: Vec<f32>,
    /// Σ of the policy's Q over every agent's minibatch.
    pub q_sum: f32,
}

impl StatParts {
    /// Appends the parts of the agents that follow (a trainer of the next seeds).
    pub fn extend(&mut self, next: StatParts) {
        self.step = next.step;
        self.critic.extend(next.critic);
        self.bc.extend(next.bc);
        self.q_abs.extend(next.q_abs);
        self.q_sum += next.q_sum;
    }

    /// The averages over the agents, as the paper's losses.
    pub fn stats(&self, cfg: &TrainConfig, action_dim: usize) -> StepStats {
        let (k, bsz) = (self.critic.len() as f32, cfg.batch as f32);
        let mean_q = self.q_sum / (k * bsz);
        let ad = action_dim as f32;
        let per_agent: Vec<f32> = self.critic.iter().map(|l| l / bsz).collect();
        let q_term = self.q_abs.iter().map(|a| a.max(1e-6)).sum::<f32>() / k;
        let (actor_loss, bc_loss) = match cfg.bc {
            BcWeight::Paper { lambda } => {
                let bc_mean = self.bc.iter().sum::<f32>() / (k * bsz);
                (
                    -lambda * mean_q / q_term + (1.0 - lambda) * bc_mean,
                    bc_mean,
                )
            }
            BcWeight::Td3bc { alpha } => {
                let bc_mean = self.bc.iter().sum::<f32>() / (k * bsz * ad);
                (-alpha * mean_q / q_term + bc_mean, bc_mean)
            }
        };
        StepStats {
            step: self.step,
            critic_loss: per_agent.iter().sum::<f32>() / k,
            actor_loss,
            mean_q,
            bc_loss,
            critic_loss_per_agent: per_agent,
        }
    }
}

/// A dataset encoded, normalised and on the backend: what a [`Trainer`] samples its minibatches
/// from. Trainers of one configuration that differ only in their seeds can share one
/// ([`Trainer::sharing`]), so a [`Cohort`](super::Cohort) of K lone runs holds the data once
/// instead of K times.
pub struct TrainData<B: Backend> {
    obs: B::Buf,
    next_obs: B::Buf,
    act: B::Buf,
    rew: B::Buf,
    term: B::Buf,
    n: usize,
    pub state_dim: usize,
    pub action_dim: usize,
    pub action_bound: f32,
    /// The state encoding and error clip the deployed policy applies before `norm`.
    pub input: InputMap,
    pub norm: Normalizer,
    /// The config it was encoded for: a trainer of a config that does not
    /// [encode data like](TrainConfig::encodes_data_like) it cannot share these arrays.
    encoded_for: TrainConfig,
}

impl<B: Backend> TrainData<B> {
    /// Encodes `data` as `cfg` says, with actions scaled by `action_bound` to [−1, 1] (as
    /// TD3+BC's D4RL tasks), for trainers of `agents` agents in all: its arrays are encoded in
    /// place and handed to the backend. First it makes every check a trainer makes before it
    /// allocates (the config, the agent count, the data, and the memory for the data and all
    /// `agents` agents' buffers); a borrowed dataset is copied only once they pass, an owned one
    /// (the caller's, already in memory) is not copied at all.
    pub fn new(
        be: &mut B,
        cfg: &TrainConfig,
        agents: usize,
        data: Cow<'_, Transitions>,
        action_bound: f32,
    ) -> Result<Self> {
        cfg.validate()?;
        check_agents(agents)?;
        check_data(&data, action_bound)?;
        let (s_dim, a_dim, n) = (data.state_dim, data.action_dim, data.len());
        // The arrays handed over below are already resident when the dataset was the caller's
        // and the backend keeps host vectors as they are.
        let owned = matches!(data, Cow::Owned(_));
        let resident = if owned && be.upload_vec_moves() {
            handed_over_bytes(n, s_dim, a_dim)
        } else {
            0
        };
        check_memory(be, cfg, agents, s_dim, a_dim, n, resident)?;
        let mut data = data.into_owned();
        let input = InputMap {
            encoding: cfg.encoding,
            error_clip: match cfg.encoding {
                StateEncoding::Raw => f32::INFINITY,
                StateEncoding::Error => cfg
                    .error_clip
                    .unwrap_or_else(|| InputMap::data_reach(&data.observations, s_dim)),
            },
        };
        // Encoded in place, row by row through a copy of the row.
        let mut raw = vec![0f32; s_dim];
        let mut obs = std::mem::take(&mut data.observations);
        let mut next_obs = std::mem::take(&mut data.next_observations);
        for row in obs
            .chunks_exact_mut(s_dim)
            .chain(next_obs.chunks_exact_mut(s_dim))
        {
            raw.copy_from_slice(row);
            input.encode_unclipped(&raw, row);
        }
        let norm = if cfg.normalize {
            Normalizer::from_rows(&obs, s_dim)
        } else {
            Normalizer::identity(s_dim)
        };
        for row in obs
            .chunks_exact_mut(s_dim)
            .chain(next_obs.chunks_exact_mut(s_dim))
        {
            norm.apply_in_place(row);
        }
        let mut act = std::mem::take(&mut data.actions);
        for a in &mut act {
            *a = (*a / action_bound).clamp(-1.0, 1.0);
        }
        let term: Vec<f32> = data.terminals.iter().map(|&t| t as f32).collect();
        Ok(TrainData {
            obs: be.upload_vec(obs),
            next_obs: be.upload_vec(next_obs),
            act: be.upload_vec(act),
            rew: be.upload_vec(std::mem::take(&mut data.rewards)),
            term: be.upload_vec(term),
            n,
            state_dim: s_dim,
            action_dim: a_dim,
            action_bound,
            input,
            norm,
            encoded_for: cfg.clone(),
        })
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Bytes of the arrays on the backend.
    pub fn bytes(&self) -> u64 {
        data_bytes(self.n, self.state_dim, self.action_dim)
    }

    /// Whether a trainer of `cfg` trains on exactly these arrays.
    fn encodes_as(&self, cfg: &TrainConfig) -> bool {
        self.encoded_for.encodes_data_like(cfg)
    }
}

/// Bytes of `n` transitions on the backend: s, s', a, r and the terminal flag as f32.
fn data_bytes(n: usize, state_dim: usize, action_dim: usize) -> u64 {
    4 * (n as u64) * (2 * state_dim + action_dim + 2) as u64
}

/// Bytes of the arrays of `n` transitions that a trainer built on a dataset the caller hands
/// over keeps as its buffers on a backend that keeps host vectors (s, s', a, r: all but the
/// terminal flags, which are bytes in the dataset and f32 on the backend).
fn handed_over_bytes(n: usize, state_dim: usize, action_dim: usize) -> u64 {
    4 * (n as u64) * (2 * state_dim + action_dim + 1) as u64
}

/// The checks on a dataset and action bound every trainer makes before it allocates.
fn check_data(data: &Transitions, action_bound: f32) -> Result<()> {
    if data.is_empty() {
        return Err(Error::config("dataset", "has no transitions"));
    }
    data.check_shapes()?;
    if !(action_bound > 0.0) {
        return Err(Error::config("action_bound", "must be positive"));
    }
    Ok(())
}

/// One training run of K agents.
pub struct Trainer<B: Backend> {
    pub cfg: TrainConfig,
    pub agents: usize,
    pub state_dim: usize,
    pub action_dim: usize,
    /// Gradient steps done.
    pub step: u64,
    data: Arc<TrainData<B>>,
    pub actor: StackedMlp<B>,
    /// The target networks. At small batches a step uses a target Q taken from them at the
    /// first of the steps that share them: after writing them, call
    /// [`forget_targets`](Self::forget_targets).
    pub actor_target: StackedMlp<B>,
    pub critic: StackedMlp<B>,
    pub critic_target: StackedMlp<B>,
    idx: B::Idx,
    s: B::Buf,
    a: B::Buf,
    r: B::Buf,
    d: B::Buf,
    /// The target path's inputs for the `ahead` steps it runs at once, `[K, ahead·N, ·]`: s',
    /// and the smoothing noise (then the target action).
    s2: B::Buf,
    noise: B::Buf,
    /// One step's s' and noise before they go to their block of `s2` and `noise` (empty when
    /// `ahead` is 1: they are drawn in place).
    s2_step: B::Buf,
    noise_step: B::Buf,
    /// The reduced target Q of the `ahead` steps, `[K, ahead·N]` (empty when `ahead` is 1).
    yg: B::Buf,
    /// Steps whose target path runs as one pass (see [`target_steps`]).
    ahead: usize,
    /// The group of steps whose target Q `yg` holds, if any.
    targets_for: Option<u64>,
    x: B::Buf,
    /// The critics' input on the target path, `[s', a']` of `ahead` minibatches, and in the
    /// actor update `[s, π(s)]` of one (its first rows).
    x2: B::Buf,
    y: B::Buf,
    q_sel: B::Buf,
    q_abs: B::Buf,
    dq_base: B::Buf,
    da_all: B::Buf,
    bc_grad: B::Buf,
    critic_loss: B::Buf,
    bc_loss: B::Buf,
    q_sum: B::Buf,
    /// Per agent: the minibatch and target-noise streams of its seed.
    index_seeds: Vec<u64>,
    noise_seeds: Vec<u64>,
}

impl<B: Backend> Trainer<B> {
    /// Sets up K agents with seeds `cfg.seed + k` on a dataset whose actions are bounded by
    /// `action_bound` (networks work in actions scaled to [−1, 1], as TD3+BC's D4RL tasks).
    pub fn new(
        be: &mut B,
        cfg: TrainConfig,
        agents: usize,
        data: &Transitions,
        action_bound: f32,
    ) -> Result<Self> {
        Self::build(be, cfg, agents, Cow::Borrowed(data), action_bound)
    }

    /// [`Trainer::new`] on a dataset the caller is done with: its arrays are encoded in place
    /// and handed to the backend, so on the CPU the data are held once, not twice (a 2.96 GB
    /// dataset trained in 5.82 GB before). The same trainer, bit for bit.
    pub fn from_transitions(
        be: &mut B,
        cfg: TrainConfig,
        agents: usize,
        data: Transitions,
        action_bound: f32,
    ) -> Result<Self> {
        Self::build(be, cfg, agents, Cow::Owned(data), action_bound)
    }

    fn build(
        be: &mut B,
        cfg: TrainConfig,
        agents: usize,
        data: Cow<'_, Transitions>,
        action_bound: f32,
    ) -> Result<Self> {
        let data = Arc::new(TrainData::new(be, &cfg, agents, data, action_bound)?);
        Ok(Self::assemble(be, cfg, agents, data))
    }

    /// K agents with seeds `cfg.seed + k` on arrays another trainer of the same configuration
    /// (up to its seed and step budget) already holds: the same trainer, bit for bit, as
    /// [`Trainer::new`] on the dataset `data` was encoded from, with nothing allocated for the
    /// data.
    pub fn sharing(
        be: &mut B,
        cfg: TrainConfig,
        agents: usize,
        data: &Arc<TrainData<B>>,
    ) -> Result<Self> {
        cfg.validate()?;
        check_agents(agents)?;
        if !data.encodes_as(&cfg) {
            return Err(Error::config(
                "encoding/normalize/error_clip",
                "differ from those the shared dataset was encoded with",
            ));
        }
        let (s, a, n) = (data.state_dim, data.action_dim, data.len());
        check_memory(be, &cfg, agents, s, a, n, data.bytes())?;
        Ok(Self::assemble(be, cfg, agents, Arc::clone(data)))
    }

    /// The dataset this trainer samples from.
    pub fn data(&self) -> &Arc<TrainData<B>> {
        &self.data
    }

    /// Allocates the networks and minibatch buffers of K agents on `data` (all checks done).
    fn assemble(be: &mut B, cfg: TrainConfig, agents: usize, data: Arc<TrainData<B>>) -> Self {
        let ahead = target_steps(&cfg);
        Self::assemble_ahead(be, cfg, agents, data, ahead)
    }

    /// [`assemble`](Self::assemble) with the target path run `ahead` steps at a time (1, or
    /// the policy delay).
    fn assemble_ahead(
        be: &mut B,
        cfg: TrainConfig,
        agents: usize,
        data: Arc<TrainData<B>>,
        ahead: usize,
    ) -> Self {
        let (s_dim, a_dim) = (data.state_dim, data.action_dim);
        let (k, m, bsz) = (agents, cfg.critics, cfg.batch);
        let actor_sizes = layer_sizes(s_dim, &cfg.hidden, a_dim);
        let critic_sizes = layer_sizes(s_dim + a_dim, &cfg.hidden, 1);
        let actor_streams: Vec<_> = (0..k)
            .map(|j| (cfg.seed + j as u64, STREAM_ACTOR))
            .collect();
        let critic_streams: Vec<_> = (0..k * m)
            .map(|g| {
                (
                    cfg.seed + (g / m) as u64,
                    STREAM_CRITIC + (((g % m) as u64) << 36),
                )
            })
            .collect();
        let actor = StackedMlp::new(be, bsz, &actor_sizes, Act::Tanh, &actor_streams, true);
        let mut actor_target = StackedMlp::new(
            be,
            ahead * bsz,
            &actor_sizes,
            Act::Tanh,
            &actor_streams,
            false,
        );
        actor_target.copy_from(be, &actor);
        let critic = StackedMlp::new(be, bsz, &critic_sizes, Act::Identity, &critic_streams, true);
        let mut critic_target = StackedMlp::new(
            be,
            ahead * bsz,
            &critic_sizes,
            Act::Identity,
            &critic_streams,
            false,
        );
        critic_target.copy_from(be, &critic);

        // ∂L/∂Q_i before the 1/mean|Q| scaling: −1/(M·B) on every critic (eq. 9's mean), or −1/B
        // on the first critic alone (TD3).
        let mut dq = vec![0f32; k * m * bsz];
        for g in 0..k * m {
            let v = match cfg.actor_q {
                ActorQ::Mean => -1.0 / (m * bsz) as f32,
                ActorQ::First if g % m == 0 => -1.0 / bsz as f32,
                ActorQ::First => 0.0,
            };
            dq[g * bsz..(g + 1) * bsz].fill(v);
        }
        Trainer {
            agents,
            state_dim: s_dim,
            action_dim: a_dim,
            step: 0,
            data,
            actor,
            actor_target,
            critic,
            critic_target,
            idx: be.idx_zeros(k * bsz),
            s: be.zeros(k * bsz * s_dim),
            a: be.zeros(k * bsz * a_dim),
            r: be.zeros(k * bsz),
            d: be.zeros(k * bsz),
            s2: be.zeros(k * ahead * bsz * s_dim),
            noise: be.zeros(k * ahead * bsz * a_dim),
            s2_step: be.zeros(if ahead > 1 { k * bsz * s_dim } else { 0 }),
            noise_step: be.zeros(if ahead > 1 { k * bsz * a_dim } else { 0 }),
            yg: be.zeros(if ahead > 1 { k * ahead * bsz } else { 0 }),
            ahead,
            targets_for: None,
            x: be.zeros(k * bsz * (s_dim + a_dim)),
            x2: be.zeros(k * ahead * bsz * (s_dim + a_dim)),
            y: be.zeros(k * bsz),
            q_sel: be.zeros(k * bsz),
            q_abs: be.zeros(k),
            dq_base: be.upload_vec(dq),
            da_all: be.zeros(k * m * bsz * a_dim),
            bc_grad: be.zeros(k * bsz * a_dim),
            critic_loss: be.zeros(k),
            bc_loss: be.zeros(k),
            q_sum: be.zeros(1),
            index_seeds: (0..k as u64)
                .map(|j| (cfg.seed + j) ^ STREAM_INDEX)
                .collect(),
            noise_seeds: (0..k as u64)
                .map(|j| (cfg.seed + j) ^ STREAM_NOISE)
                .collect(),
            cfg,
        }
    }

    fn concat(
        be: &mut B,
        s: &B::Buf,
        a: &B::Buf,
        out: &mut B::Buf,
        rows: usize,
        sd: usize,
        ad: usize,
    ) {
        be.copy_cols(s, sd, 0, out, sd + ad, 0, sd, rows);
        be.copy_cols(a, ad, 0, out, sd + ad, sd, ad, rows);
    }

    /// Steps every agent until `step` gradient steps are done.
    pub fn train_to(&mut self, be: &mut B, step: u64) {
        while self.step < step {
            self.step(be);
        }
    }

    /// One gradient step of Algorithm 1 for every agent.
    pub fn step(&mut self, be: &mut B) {
        let (k, m, bsz) = (self.agents, self.cfg.critics, self.cfg.batch);
        let (sd, ad) = (self.state_dim, self.action_dim);
        let rows = k * bsz;
        let t = self.step;

        // Target: y = r + γ · reduce_i Q'_i(s', clip(π'(s') + clip(ε, −c, c), −1, 1))  (eq. 6),
        // taken for the steps up to the next target update at once.
        self.target_group(be, t);
        let gamma = self.cfg.gamma;
        if self.ahead > 1 {
            let (a, j) = (self.ahead, self.block_of(t));
            be.copy_cols(&self.yg, a * bsz, j * bsz, &mut self.y, bsz, 0, bsz, k);
        }

        // Sample a minibatch per agent (uniform with replacement, as TD3+BC), each agent from
        // its own seed's stream: agent j of a stack trains exactly as seed `seed + j` alone.
        if self.ahead > 1 {
            be.fill_indices(
                &mut self.idx,
                &self.index_seeds,
                t << 32,
                self.data.n as u32,
            );
        }
        be.gather_rows(&self.data.obs, sd, &self.idx, &mut self.s);
        be.gather_rows(&self.data.act, ad, &self.idx, &mut self.a);
        be.gather_rows(&self.data.rew, 1, &self.idx, &mut self.r);
        be.gather_rows(&self.data.term, 1, &self.idx, &mut self.d);
        be.td_target(&mut self.y, &self.r, &self.d, gamma);

        // Critics: minimise 1/N Σ_b Σ_i (Q_i(s, a) − y)²  (eq. 7).
        Self::concat(be, &self.s, &self.a, &mut self.x, rows, sd, ad);
        self.critic.forward(be, &self.x, m);
        let scale = 2.0 / bsz as f32;
        {
            let q = self.critic.h.last().expect("layers");
            let dq = self.critic.d.last_mut().expect("layers");
            be.sq_err_grad(q, &self.y, m, bsz, scale, dq, &mut self.critic_loss);
        }
        let critic_step = AdamStep {
            lr: self.cfg.critic_lr,
            beta1: BETA1,
            beta2: BETA2,
            eps: EPS,
            t: (t + 1) as u32,
        };
        // Every d-th step both target networks follow (eq. 10–11). The critics' soft update
        // rides on their Adam step: the actor update below does not change the critics, so
        // this is the update after it, one pass over the weights sooner.
        let delayed = t.is_multiple_of(self.cfg.policy_delay);
        let tau = self.cfg.tau;
        let critic_soft = delayed.then_some((&mut self.critic_target, tau));
        self.critic
            .backward_adam(be, &self.x, &critic_step, critic_soft);

        if delayed {
            self.actor_update(be);
        }
        self.step += 1;
    }

    /// Step `t`'s block in its group of [`target_steps`]: steps `(g − 1)·d + 1 ..= g·d` share
    /// the target networks that the update at the end of step `(g − 1)·d` left (`d` the policy
    /// delay), and step t is block `(t + d − 1) mod d` of group `g = ⌈t / d⌉` (where `ahead`
    /// is more than 1, and so d).
    fn block_of(&self, t: u64) -> usize {
        let d = self.cfg.policy_delay;
        ((t + d - 1) % d) as usize
    }

    /// Runs the target path (target actor, smoothing noise, target critics, reduction over the
    /// critics) of step `t`'s group unless `yg` already holds it; with `ahead` 1, of step t
    /// alone, into `y`. A group is always taken whole, its blocks before step 0 drawn as step
    /// 0's, so each step's target is the same whether the run started at its group's first
    /// step or resumed inside it.
    fn target_group(&mut self, be: &mut B, t: u64) {
        let (k, m, bsz) = (self.agents, self.cfg.critics, self.cfg.batch);
        let (sd, ad, a) = (self.state_dim, self.action_dim, self.ahead);
        let d = self.cfg.policy_delay;
        let group = if a == 1 { t } else { t.div_ceil(d) };
        if a > 1 && self.targets_for == Some(group) {
            return;
        }
        let n = self.data.n as u32;
        for j in 0..a {
            // Step (g − 1)·d + 1 + j of group g, or t itself.
            let ts = if a == 1 {
                t
            } else {
                (group * d + 1 + j as u64).saturating_sub(d)
            };
            be.fill_indices(&mut self.idx, &self.index_seeds, ts << 32, n);
            let std = self.cfg.policy_noise;
            if a == 1 {
                be.gather_rows(&self.data.next_obs, sd, &self.idx, &mut self.s2);
                be.fill_normal(&mut self.noise, &self.noise_seeds, ts << 32, std);
            } else {
                let (w_s, w_a) = (bsz * sd, bsz * ad);
                be.gather_rows(&self.data.next_obs, sd, &self.idx, &mut self.s2_step);
                be.copy_cols(
                    &self.s2_step,
                    w_s,
                    0,
                    &mut self.s2,
                    a * w_s,
                    j * w_s,
                    w_s,
                    k,
                );
                be.fill_normal(&mut self.noise_step, &self.noise_seeds, ts << 32, std);
                be.copy_cols(
                    &self.noise_step,
                    w_a,
                    0,
                    &mut self.noise,
                    a * w_a,
                    j * w_a,
                    w_a,
                    k,
                );
            }
        }
        let rows = k * a * bsz;
        be.clamp(&mut self.noise, -self.cfg.noise_clip, self.cfg.noise_clip);
        let a2 = self.actor_target.forward(be, &self.s2, 1);
        be.axpby(1.0, a2, 1.0, &mut self.noise);
        be.clamp(&mut self.noise, -1.0, 1.0);
        Self::concat(be, &self.s2, &self.noise, &mut self.x2, rows, sd, ad);
        let q2 = self.critic_target.forward(be, &self.x2, m);
        let red = match self.cfg.target {
            TargetReduce::Mean => StackReduce::Mean,
            TargetReduce::Min => StackReduce::Min,
        };
        let out = if a == 1 { &mut self.y } else { &mut self.yg };
        be.reduce_stack(q2, m, a * bsz, red, out);
        self.targets_for = (a > 1).then_some(group);
    }

    fn actor_update(&mut self, be: &mut B) {
        let (k, m, bsz) = (self.agents, self.cfg.critics, self.cfg.batch);
        let (sd, ad) = (self.state_dim, self.action_dim);
        let rows = k * bsz;
        let pi = self.actor.forward(be, &self.s, 1);
        Self::concat(be, &self.s, pi, &mut self.x2, rows, sd, ad);
        let q = self.critic.forward(be, &self.x2, m);
        // The Q the actor maximises, per agent: mean over critics, or critic 1; its mean |·|
        // (detached) normalises the Q term.
        match self.cfg.actor_q {
            ActorQ::Mean => be.reduce_stack(q, m, bsz, StackReduce::Mean, &mut self.q_sel),
            ActorQ::First => be.copy_cols(q, m * bsz, 0, &mut self.q_sel, bsz, 0, bsz, k),
        }
        be.mean_abs(&self.q_sel, k, &mut self.q_abs);
        be.sum_into(&self.q_sel, &mut self.q_sum, 0, false);
        let (q_coef, bc_coef) = match self.cfg.bc {
            BcWeight::Paper { lambda } => (lambda, (1.0 - lambda) / bsz as f32),
            BcWeight::Td3bc { alpha } => (alpha, 1.0 / (bsz * ad) as f32),
        };
        {
            let dq = self.critic.d.last_mut().expect("layers");
            be.copy(&self.dq_base, dq);
            be.scale_by_inv(dq, &self.q_abs, k, q_coef, 1e-6);
        }
        self.critic.backward(be, &self.x2, false, true);
        // ∂L/∂π = Σ_i ∂L/∂Q_i · ∂Q_i/∂a  +  BC gradient.
        be.copy_cols(
            &self.critic.dx,
            sd + ad,
            sd,
            &mut self.da_all,
            ad,
            0,
            ad,
            k * m * bsz,
        );
        let pi = self.actor.h.last().expect("layers");
        be.sq_err_grad(
            pi,
            &self.a,
            1,
            bsz * ad,
            2.0 * bc_coef,
            &mut self.bc_grad,
            &mut self.bc_loss,
        );
        let dpi = self.actor.d.last_mut().expect("layers");
        be.reduce_stack(&self.da_all, m, bsz * ad, StackReduce::Sum, dpi);
        be.axpby(1.0, &self.bc_grad, 1.0, dpi);
        let st = AdamStep {
            lr: self.cfg.actor_lr,
            beta1: BETA1,
            beta2: BETA2,
            eps: EPS,
            t: (self.step / self.cfg.policy_delay + 1) as u32,
        };
        let soft = Some((&mut self.actor_target, self.cfg.tau));
        self.actor.backward_adam(be, &self.s, &st, soft);
    }

    /// Drops the target Q taken ahead for the rest of the current group of steps, so the next
    /// step takes it again: call it after writing `actor_target` or `critic_target` (loading a
    /// checkpoint does).
    pub fn forget_targets(&mut self) {
        self.targets_for = None;
    }

    /// Reads back the losses of the last step (the only readback during training).
    pub fn stats(&mut self, be: &mut B) -> StepStats {
        self.stat_parts(be).stats(&self.cfg, self.action_dim)
    }

    /// The per-agent sums [`stats`](Self::stats) is computed from, which trainers of
    /// consecutive agents concatenate into the statistics of the whole set.
    pub(crate) fn stat_parts(&mut self, be: &mut B) -> StatParts {
        StatParts {
            step: self.step,
            critic: be.read(&self.critic_loss),
            bc: be.read(&self.bc_loss),
            q_abs: be.read(&self.q_abs),
            q_sum: be.read(&self.q_sum)[0],
        }
    }
    /// Bytes of every buffer this trainer holds on `be`, which [`train_memory`] predicts from
    /// the configuration before anything is allocated.
    pub fn buffer_bytes(&self, be: &B) -> u64 {
        // The minibatch indices are u32s, as many as its rows.
        let mut floats = (self.agents * self.cfg.batch) as u64;
        let mut add = |b: &B::Buf| floats += be.len(b) as u64;
        for net in [
            &self.actor,
            &self.actor_target,
            &self.critic,
            &self.critic_target,
        ] {
            net.h.iter().chain(&net.d).for_each(&mut add);
            add(&net.dx);
            for l in &net.layers {
                add(&l.w);
                add(&l.b);
                if let Some(g) = &l.grads {
                    [&g.gw, &g.gb, &g.mw, &g.vw, &g.mb, &g.vb]
                        .into_iter()
                        .for_each(&mut add);
                }
            }
        }
        let d = &self.data;
        [&d.obs, &d.next_obs, &d.act, &d.rew, &d.term]
            .into_iter()
            .for_each(&mut add);
        [
            &self.s,
            &self.a,
            &self.r,
            &self.d,
            &self.s2,
            &self.noise,
            &self.s2_step,
            &self.noise_step,
            &self.yg,
            &self.x,
            &self.x2,
            &self.y,
            &self.q_sel,
            &self.q_abs,
            &self.dq_base,
            &self.da_all,
            &self.bc_grad,
            &self.critic_loss,
            &self.bc_loss,
            &self.q_sum,
        ]
        .into_iter()
        .for_each(&mut add);
        4 * floats
    }

    /// Bytes of parameter-sized traffic in one step if no parameter-sized buffer stayed in cache
    /// between its uses: the memory-bound model of a stacked step (README, Benchmarks). With P_c
    /// and P_a the critics' and actor's parameters (whole stacks) and d the policy delay, every
    /// step reads the critics twice (forward, input gradient) and runs Adam over them with the
    /// weight gradient fused in (reads p, m, v; writes p, m, v): `8 P_c`; the target critics
    /// and actor are read once every `a` steps, `a` the steps whose target path runs as one
    /// pass ([`target_steps`]): `(P_c + P_a) / a`; every d-th step adds the actor update (actor
    /// forward, critics forward and input gradient, actor input gradient, fused Adam) and both
    /// soft updates fused into the Adam passes (read and write t): `(10 P_a + 4 P_c) / d`. A
    /// backend that stores the gradient and runs the soft update as its own pass (see
    /// [`Backend::matmul_adam`]: the GPU, and the CPU without AVX-512 at batches over 32) moves
    /// 2 P more per update and P more per soft update. Activations (a few KB at batch 8) are
    /// left out.
    ///
    /// [`Backend::matmul_adam`]: crate::tensor::Backend::matmul_adam
    pub fn bytes_per_step(&self) -> f64 {
        let pc = self.critic.param_count() as f64;
        let pa = self.actor.param_count() as f64;
        traffic(pc, pa, self.cfg.policy_delay as f64, self.ahead as f64)
    }

    /// FLOPs of one step (GEMMs only, counted as the code runs them). See README for the formula.
    pub fn flops_per_step(&self) -> f64 {
        let fwd_a = self.actor.forward_flops() as f64;
        let fwd_c = self.critic.forward_flops() as f64;
        // A backward with weight gradients costs 2× the forward (dW and dX per layer) minus the
        // first layer's dX, which is never computed: that layer's forward cost is subtracted.
        let first_c = {
            let l = &self.critic.layers[0];
            2.0 * (self.critic.groups * self.critic.rows * l.inp * l.out) as f64
        };
        let first_a = {
            let l = &self.actor.layers[0];
            2.0 * (self.actor.groups * self.actor.rows * l.inp * l.out) as f64
        };
        let critic_update = fwd_a + fwd_c /* target */ + fwd_c + (2.0 * fwd_c - first_c);
        // Actor: actor fwd, critic fwd, critic input-grad only (dX of every layer), actor bwd.
        let actor_update = fwd_a + fwd_c + fwd_c + (2.0 * fwd_a - first_a);
        critic_update + actor_update / self.cfg.policy_delay as f64
    }
}

/// A network's layer widths: its input, the hidden layers, its output.
fn layer_sizes(first: usize, hidden: &[usize], last: usize) -> Vec<usize> {
    let mut sizes = vec![first];
    sizes.extend(hidden);
    sizes.push(last);
    sizes
}

/// The traffic model of [`Trainer::bytes_per_step`] from the parameter counts of the critic and
/// actor stacks, the policy delay and the steps whose target path runs as one pass.
fn traffic(pc: f64, pa: f64, d: f64, ahead: f64) -> f64 {
    4.0 * (8.0 * pc + (pc + pa) / ahead + (10.0 * pa + 4.0 * pc) / d)
}

/// Rows per agent up to which a trainer runs the target path of the steps between two target
/// updates as one pass (see [`target_steps`]).
const AHEAD_ROWS: usize = 16;

/// How many steps' target paths a trainer of `cfg` runs as one pass: the policy delay d where
/// its d minibatches make at most [`AHEAD_ROWS`] rows, else 1. The target networks change only
/// every d-th step, so the d steps up to the next change share them, and a pass over d·N rows
/// reads the weights once and pays each op's fixed cost once. At batch 8 (d = 2) on two cores
/// of a Zen 3 one 3 × 16 × 256 × 256 forward took 1.75 times one 3 × 8 × 256 × 256, and whole
/// steps ran 1.02 times as fast; at batch 16 the 32-row pass gained nothing (0.99–1.01).
pub(crate) fn target_steps(cfg: &TrainConfig) -> usize {
    match usize::try_from(cfg.policy_delay) {
        Ok(d) if d > 1 && cfg.batch.checked_mul(d).is_some_and(|r| r <= AHEAD_ROWS) => d,
        _ => 1,
    }
}

/// [`Trainer::bytes_per_step`] of `agents` stacked agents of `cfg` on states of `state_dim`
/// and actions of `action_dim`, before any trainer is built: how `study::train_all` sizes its
/// stacks.
pub fn step_traffic(cfg: &TrainConfig, agents: usize, state_dim: usize, action_dim: usize) -> f64 {
    let params = |first: usize, last: usize| {
        let sizes = layer_sizes(first, &cfg.hidden, last);
        sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum::<usize>() as f64
    };
    let k = agents as f64;
    let pc = k * cfg.critics as f64 * params(state_dim + action_dim, 1);
    let pa = k * params(state_dim, action_dim);
    let ahead = target_steps(cfg) as f64;
    traffic(pc, pa, cfg.policy_delay as f64, ahead)
}

fn check_agents(agents: usize) -> Result<()> {
    if agents == 0 {
        return Err(Error::config("agents", "need at least one agent"));
    }
    Ok(())
}

/// Refuses a run whose buffers the backend cannot hold, before any is allocated; `resident`
/// bytes of them are already allocated (the dataset's arrays, held elsewhere).
fn check_memory<B: Backend>(
    be: &B,
    cfg: &TrainConfig,
    agents: usize,
    state_dim: usize,
    action_dim: usize,
    transitions: usize,
    resident: u64,
) -> Result<()> {
    const FIELD: &str = "hidden/batch/critics/agents";
    let what = format!(
        "{agents} agent(s) with {} critics, hidden layers {:?} and batch {} on {transitions} \
         transitions",
        cfg.critics, cfg.hidden, cfg.batch
    );
    let Some(need) = train_memory(cfg, agents, state_dim, action_dim, transitions) else {
        return Err(Error::config(
            FIELD,
            format!("{what} need more than 2^64 bytes"),
        ));
    };
    use crate::memory::gib;
    let more = need.bytes.saturating_sub(resident);
    if let Some(have) = be.memory_available()
        && more > have
    {
        return Err(Error::config(
            FIELD,
            format!(
                "{what} need {} more for weights, Adam moments and buffers; {} has {} available",
                gib(more),
                be.name(),
                gib(have)
            ),
        ));
    }
    if let Some(max) = be.max_buffer_len()
        && need.largest > max
    {
        return Err(Error::config(
            FIELD,
            format!(
                "{what} need a buffer of {} values; {} allows at most {max}",
                need.largest,
                be.name()
            ),
        ));
    }
    Ok(())
}

/// What [`Trainer::new`] allocates, counted from the configuration alone.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrainMemory {
    /// Bytes of every buffer the trainer holds.
    pub bytes: u64,
    /// Of `bytes`, those of the encoded dataset, which trainers built with
    /// [`Trainer::sharing`] hold once between them.
    pub data: u64,
    /// Elements of the longest single buffer.
    pub largest: u64,
}

/// [`TrainMemory`] of `agents` stacked agents of `cfg` on `transitions` transitions with states
/// of `state_dim` and actions of `action_dim`; `None` when the count overflows 64 bits.
pub fn train_memory(
    cfg: &TrainConfig,
    agents: usize,
    state_dim: usize,
    action_dim: usize,
    transitions: usize,
) -> Option<TrainMemory> {
    let u = |x: usize| x as u64;
    let (k, m, bsz, n) = (u(agents), u(cfg.critics), u(cfg.batch), u(transitions));
    let (sd, ad) = (u(state_dim), u(action_dim));
    let mut floats = 0u64;
    let mut largest = 0u64;
    let mut add = |len: Option<u64>| -> Option<()> {
        let len = len?;
        floats = floats.checked_add(len)?;
        largest = largest.max(len);
        Some(())
    };
    // A stack of `groups` networks: weights and biases (×4 with gradients and both Adam
    // moments), every layer's output and its gradient, and the input gradient.
    let ahead = u(target_steps(cfg));
    let mut stack = |sizes: &[usize], groups: u64, trainable: bool| -> Option<()> {
        // Target networks run `ahead` minibatches at once.
        let rows = if trainable {
            bsz
        } else {
            ahead.checked_mul(bsz)?
        };
        let copies = if trainable { 4 } else { 1 };
        for w in sizes.windows(2) {
            let (i, o) = (u(w[0]), u(w[1]));
            let wl = groups.checked_mul(i)?.checked_mul(o)?;
            let bl = groups.checked_mul(o)?;
            for _ in 0..copies {
                add(Some(wl))?;
                add(Some(bl))?;
            }
            let act = groups.checked_mul(rows)?.checked_mul(o);
            add(act)?;
            add(act)?;
        }
        if trainable {
            add(groups.checked_mul(bsz)?.checked_mul(u(sizes[0])))?;
        }
        Some(())
    };
    let actor = layer_sizes(state_dim, &cfg.hidden, action_dim);
    let critic = layer_sizes(state_dim + action_dim, &cfg.hidden, 1);
    let km = k.checked_mul(m)?;
    stack(&actor, k, true)?;
    stack(&actor, k, false)?;
    stack(&critic, km, true)?;
    stack(&critic, km, false)?;
    let rows = k.checked_mul(bsz)?;
    let per_row = (sd.checked_mul(4)?)
        .checked_add(ad.checked_mul(4)?)?
        .checked_add(5)?;
    // The dataset on the backend (host vectors are handed over, not copied: `upload_vec`).
    let data = n.checked_mul(sd.checked_mul(2)?.checked_add(ad)?.checked_add(2)?)?;
    add(Some(data))?;
    // The minibatch: indices, s, s', a, noise, r, d, y, Q and the two concatenations.
    add(rows.checked_mul(per_row))?;
    if ahead > 1 {
        // s' with the noise, and `x2`, hold `ahead` minibatches: a − 1 rows of S + A more than
        // counted above for each; one step's s' and noise on their way there add 1: 2a − 1 rows
        // of S + A in all. Then the reduced target Q.
        let sa = sd.checked_add(ad)?;
        add(rows.checked_mul(2 * ahead - 1)?.checked_mul(sa))?;
        add(rows.checked_mul(ahead))?;
    }
    add(km.checked_mul(bsz)?.checked_mul(ad.checked_add(1)?))?;
    add(rows.checked_mul(ad))?;
    add(k.checked_mul(3)?.checked_add(1))?;
    Some(TrainMemory {
        bytes: floats.checked_mul(4)?,
        data: data.checked_mul(4)?,
        largest,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::config::Algo;
    use crate::tensor::conformance::toy_transitions;
    use crate::tensor::{Cpu, Simd};

    fn state(tr: &mut Trainer<Cpu>, be: &mut Cpu) -> Vec<Vec<f32>> {
        let mut out = Vec::new();
        for net in [&tr.actor, &tr.actor_target, &tr.critic, &tr.critic_target] {
            for l in &net.layers {
                out.push(l.w.to_vec());
                out.push(l.b.to_vec());
                if let Some(g) = &l.grads {
                    out.extend([g.mw.to_vec(), g.vw.to_vec(), g.mb.to_vec(), g.vb.to_vec()]);
                }
            }
        }
        let st = tr.stat_parts(be);
        out.extend([st.critic, st.bc, st.q_abs, vec![st.q_sum]]);
        out
    }

    /// Taking the target path of the steps between two target updates in one pass changes no
    /// bit: every weight, moment, target and loss after each step equals the step-by-step
    /// run's, at every SIMD level and on one core and two, for stacked agents, a policy delay
    /// of 3, the most rows taken at once, and TD3+BC's min target. Widths of 64 and 40 reach
    /// the split of k and the kernels' column tails.
    #[test]
    fn targets_taken_ahead_are_the_step_by_step_targets() {
        let data = toy_transitions(200);
        let cases = [
            (Algo::Mnmd3bc, 8, 2, 1),
            (Algo::Mnmd3bc, 8, 2, 2),
            (Algo::Mnmd3bc, 5, 3, 1),
            (Algo::Mnmd3bc, 4, 4, 1),
            (Algo::Td3bc, 8, 2, 1),
        ];
        for simd in [Simd::Scalar, Simd::Avx2, Simd::Avx512] {
            for threads in [1, 2] {
                for (algo, batch, delay, agents) in cases {
                    let cfg = TrainConfig {
                        batch,
                        policy_delay: delay,
                        hidden: vec![64, 40],
                        ..TrainConfig::preset(algo)
                    };
                    assert_eq!(target_steps(&cfg), delay as usize);
                    let mut be = Cpu::with_threads(threads).with_simd(simd);
                    let build = |be: &mut Cpu, ahead| {
                        let td = TrainData::new(be, &cfg, agents, Cow::Borrowed(&data), 0.05);
                        let td = Arc::new(td.unwrap());
                        Trainer::assemble_ahead(be, cfg.clone(), agents, td, ahead)
                    };
                    let mut one = build(&mut be, 1);
                    let mut ahead = build(&mut be, delay as usize);
                    for t in 0..3 * delay + 2 {
                        one.step(&mut be);
                        ahead.step(&mut be);
                        assert!(ahead.targets_for.is_some() && one.targets_for.is_none());
                        let what = format!("{simd:?}, {threads} thread(s), {cfg:?}, step {t}");
                        assert!(
                            state(&mut one, &mut be) == state(&mut ahead, &mut be),
                            "{what}"
                        );
                    }
                }
            }
        }
        // Past the most rows, and with no delay, each step takes its own.
        let big = TrainConfig {
            batch: 9,
            ..TrainConfig::default()
        };
        assert_eq!(target_steps(&big), 1);
        let every = TrainConfig {
            policy_delay: 1,
            ..TrainConfig::default()
        };
        assert_eq!(target_steps(&every), 1);
    }
}
