//! Reorganisation (paper §4.1.2) and recombination of recorded episodes into transitions.
//!
//! For an offset k, the transition at t is
//! `s = [f_t, f_{t+k}, q_t]`, `a = q_{t+1} − q_t`, `r = eq.14(f_{t+1}, f_{t+k}, a)`,
//! `s' = [f_{t+1}, f_{t+1+k}, q_{t+1}]`: the target leads the arm by k recorded steps, before and
//! after the move. k = 1 is the paper's literal recipe, whose distance reward is always zero
//! (the target *is* the next feature); k = 2..K relabel the same motion with targets further
//! along the episode (hindsight-style), so the critic also sees non-zero distance rewards while
//! the action stays the one-step move that was really made.
//!
//! Exact recombination (`exact_window` J > 0, `hold`) rests on what makes this task special: the
//! scene is static and the camera fixed, so the features are a function of the joint angles
//! alone. Any two recorded states t and t + j of an episode whose joint difference lies within
//! the action bound are therefore an *exact* one-step transition, in both directions, and the
//! feature reached is known: `s = [f_t, f_{t+j}, q_t]`, `a = q_{t+j} − q_t`,
//! `s' = [f_{t+j}, f_{t+j}, q_{t+j}]` (the target held), reward eq. (14) with a zero distance
//! term because the move reaches it. These give the larger moves, up to the bound, that a smooth
//! random walk rarely makes in one step, and undo its drift by going both ways. A hold
//! transition (`a = 0` at the target, `s = s' = [f_t, f_t, q_t]`) states the one fact a
//! positioning controller needs most: on the target, stand still.

use serde::{Deserialize, Serialize};

use super::collect::Episode;
use crate::env::reward;
use crate::error::{Error, Result};

/// Reorganisation settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
/// Missing fields read as the literal recipe, so a dataset written before exact recombination
/// existed is described as what it is.
#[serde(deny_unknown_fields, default = "RecombineConfig::literal")]
pub struct RecombineConfig {
    /// Largest target offset K (1 = the paper's literal recipe).
    pub offsets: usize,
    /// Exact recombination: pairs (t, t + j) for j = 2..=J whose joint difference is within the
    /// action bound become exact one-step transitions both ways (0 = off, the paper's recipe).
    pub exact_window: usize,
    /// Add one hold transition (`a = 0` on the target) per recorded step.
    pub hold: bool,
}

impl Default for RecombineConfig {
    /// K = 1 plus exact recombination: see [`RecombineConfig::exact`].
    fn default() -> Self {
        Self::exact()
    }
}

impl RecombineConfig {
    /// The paper's literal recipe (eq. 16–17): every transition's target is the next feature.
    pub fn literal() -> Self {
        RecombineConfig {
            offsets: 1,
            exact_window: 0,
            hold: false,
        }
    }

    /// The literal transitions plus exact pairs within 16 recorded steps and hold transitions.
    pub fn exact() -> Self {
        RecombineConfig {
            offsets: 1,
            exact_window: 16,
            hold: true,
        }
    }

    /// K and J within what a transition's `u16` offset records; checked before collection
    /// starts, so a bad flag costs no collecting.
    pub fn validate(&self) -> Result<()> {
        if self.exact_window > u16::MAX as usize {
            return Err(Error::config(
                "exact_window",
                format!("J must be at most 65535, got {}", self.exact_window),
            ));
        }
        if self.offsets == 0 || self.offsets > u16::MAX as usize {
            return Err(Error::config(
                "offsets",
                format!("K must be in 1..=65535, got {}", self.offsets),
            ));
        }
        Ok(())
    }
}

/// Transitions in flat row-major f32 arrays, D4RL-style.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Transitions {
    pub state_dim: usize,
    pub action_dim: usize,
    pub observations: Vec<f32>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub next_observations: Vec<f32>,
    /// Always 0 here: episodes end by time limit, never by a terminal state.
    pub terminals: Vec<u8>,
    /// Target offset k of each transition.
    pub offsets: Vec<u16>,
}

impl Transitions {
    /// Bytes one transition takes, in memory and in a `.visor` file: s and s' (f32 each), the
    /// action and the reward (f32), the terminal (u8) and the offset (u16).
    pub fn row_bytes(state_dim: usize, action_dim: usize) -> usize {
        8 * state_dim + 4 * action_dim + 7
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Row i of the observations.
    pub fn obs(&self, i: usize) -> &[f32] {
        &self.observations[i * self.state_dim..(i + 1) * self.state_dim]
    }

    pub fn next_obs(&self, i: usize) -> &[f32] {
        &self.next_observations[i * self.state_dim..(i + 1) * self.state_dim]
    }

    pub fn action(&self, i: usize) -> &[f32] {
        &self.actions[i * self.action_dim..(i + 1) * self.action_dim]
    }

    /// Only the transitions whose offset is at most `k` (used to compare k = 1 with K).
    pub fn with_max_offset(&self, k: u16) -> Transitions {
        let mut out = Transitions {
            state_dim: self.state_dim,
            action_dim: self.action_dim,
            ..Default::default()
        };
        for i in 0..self.len() {
            if self.offsets[i] <= k {
                out.observations.extend_from_slice(self.obs(i));
                out.actions.extend_from_slice(self.action(i));
                out.rewards.push(self.rewards[i]);
                out.next_observations.extend_from_slice(self.next_obs(i));
                out.terminals.push(self.terminals[i]);
                out.offsets.push(self.offsets[i]);
            }
        }
        out
    }

    /// Checks that array lengths agree with the dimensions and the count.
    pub fn check_shapes(&self) -> Result<()> {
        let n = self.len();
        let checks = [
            ("observations", self.observations.len(), n * self.state_dim),
            ("actions", self.actions.len(), n * self.action_dim),
            (
                "next_observations",
                self.next_observations.len(),
                n * self.state_dim,
            ),
            ("terminals", self.terminals.len(), n),
            ("offsets", self.offsets.len(), n),
        ];
        for (what, got, expected) in checks {
            if got != expected {
                return Err(Error::ShapeMismatch {
                    what: what.into(),
                    expected,
                    got,
                });
            }
        }
        Ok(())
    }
}

/// Builds transitions from episodes with offsets k = 1..=K, then the exact pairs and hold
/// transitions the config asks for. `bound` is the per-joint action bound (rad).
pub fn recombine(
    episodes: &[Episode],
    cfg: &RecombineConfig,
    alpha: f64,
    beta: f64,
    bound: f64,
) -> Result<Transitions> {
    let n = joints(episodes);
    recombine_counted(episodes, alpha, beta, Budget::of(cfg, bound, n, episodes))
}

/// [`recombine`] of `episodes` whose transitions `budget` has counted already (collection
/// counts them as they are recorded), with its configuration and action bound.
pub(crate) fn recombine_counted(
    episodes: &[Episode],
    alpha: f64,
    beta: f64,
    mut budget: Budget,
) -> Result<Transitions> {
    budget.cfg.validate()?;
    let n = joints(episodes);
    let s_dim = 6 + n;
    let mut out = Transitions {
        state_dim: s_dim,
        action_dim: n,
        ..Default::default()
    };
    // What collection left of the memory, not what there was when it began.
    budget.have = crate::memory::available();
    budget.check(None)?;
    let (cfg, bound) = (&budget.cfg, budget.bound);
    // Sized once from the count: no growth by doubling, whose slack would be up to half again
    // the dataset's memory at the moment it is largest.
    let count = budget.count.unwrap_or(0);
    out.observations.reserve_exact(count * s_dim);
    out.next_observations.reserve_exact(count * s_dim);
    out.actions.reserve_exact(count * n);
    out.rewards.reserve_exact(count);
    out.terminals.reserve_exact(count);
    out.offsets.reserve_exact(count);
    let push_state = |dst: &mut Vec<f32>, f: &[f64; 3], target: &[f64; 3], q: &[f64]| {
        dst.extend(f.iter().chain(target).chain(q).map(|&x| x as f32));
    };
    for ep in episodes {
        // One transition: the move from recorded step `from` to `to`, aimed at the feature of
        // step `target`, with that of `next_target` in s'; `k` is the offset recorded for it.
        walk(ep, cfg, bound, |from, to, target, next_target, k| {
            let a: Vec<f64> = ep.q[to]
                .iter()
                .zip(&ep.q[from])
                .map(|(a, b)| a - b)
                .collect();
            push_state(
                &mut out.observations,
                &ep.f[from],
                &ep.f[target],
                &ep.q[from],
            );
            out.actions.extend(a.iter().map(|&x| x as f32));
            out.rewards
                .push(reward(alpha, beta, &ep.f[to], &ep.f[target], &a) as f32);
            push_state(
                &mut out.next_observations,
                &ep.f[to],
                &ep.f[next_target],
                &ep.q[to],
            );
            out.terminals.push(0);
            out.offsets.push(k as u16);
        });
    }
    Ok(out)
}

/// The transitions a recombination of some episodes makes and the bytes they take, added up
/// episode by episode without making them: [`recombine`] refuses a dataset that will not fit
/// before reserving it, and collection ([`super::build`]) refuses one as soon as the episodes
/// kept so far already make too many, instead of after collecting them all.
pub(crate) struct Budget {
    cfg: RecombineConfig,
    bound: f64,
    row_bytes: u64,
    /// Bytes the machine has, read once when the budget is made.
    have: Option<u64>,
    episodes: usize,
    steps: usize,
    /// `None` past `usize`.
    count: Option<usize>,
}

impl Budget {
    /// A budget for episodes of `joints` joints recombined by `cfg` within the action `bound`.
    pub(crate) fn new(cfg: &RecombineConfig, bound: f64, joints: usize) -> Self {
        Budget {
            cfg: cfg.clone(),
            bound,
            row_bytes: Transitions::row_bytes(6 + joints, joints) as u64,
            have: crate::memory::available(),
            episodes: 0,
            steps: 0,
            count: Some(0),
        }
    }

    /// A budget with `episodes` added.
    pub(crate) fn of(
        cfg: &RecombineConfig,
        bound: f64,
        joints: usize,
        episodes: &[Episode],
    ) -> Self {
        let mut b = Budget::new(cfg, bound, joints);
        episodes.iter().for_each(|ep| b.add(ep));
        b
    }

    pub(crate) fn cfg(&self) -> &RecombineConfig {
        &self.cfg
    }

    pub(crate) fn add(&mut self, ep: &Episode) {
        self.episodes += 1;
        self.steps += ep.f.len();
        self.count = self
            .count
            .and_then(|c| c.checked_add(count(ep, &self.cfg, self.bound)?));
    }

    /// Refuses what has been added if it does not fit in the memory the machine has. `of` is
    /// the number of episodes asked for, while only some have been added.
    pub(crate) fn check(&self, of: Option<usize>) -> Result<()> {
        let need = self
            .count
            .and_then(|c| (c as u64).checked_mul(self.row_bytes));
        let fits = match (need, self.have) {
            (None, _) => false,
            (Some(b), Some(h)) => b <= h,
            (Some(_), None) => true,
        };
        if fits {
            return Ok(());
        }
        use crate::memory::gib;
        let (whose, make) = match of {
            Some(of) => (
                format!(
                    "{} recorded steps of the first {} kept episode{} (of {of} asked for)",
                    self.steps,
                    self.episodes,
                    if self.episodes == 1 { "" } else { "s" }
                ),
                "already make",
            ),
            None => (format!("{} recorded steps", self.steps), "make"),
        };
        Err(Error::config(
            "episodes/offsets/exact_window",
            format!(
                "{whose} recombined with K = {} and J = {} {make} {} transitions of {} bytes, \
                 {}{}: use fewer or shorter episodes, or a smaller K or J",
                self.cfg.offsets,
                self.cfg.exact_window,
                self.count
                    .map_or("more than 2^64".into(), |c| c.to_string()),
                self.row_bytes,
                need.map_or("more than 2^64 bytes".into(), gib),
                self.have.map_or(String::new(), |h| format!(
                    ", and the machine has {} available",
                    gib(h)
                )),
            ),
        ))
    }
}

/// The joint count of recorded episodes (0 when none has a step).
fn joints(episodes: &[Episode]) -> usize {
    episodes
        .iter()
        .find_map(|e| e.q.first())
        .map_or(0, Vec::len)
}

/// Every transition of one episode, in the order they are stored, as recorded-step indices
/// `(from, to, target, next_target, k)`: offsets k = 1..=K, then per step the exact pairs both
/// ways within the action bound and the hold.
fn walk(
    ep: &Episode,
    cfg: &RecombineConfig,
    bound: f64,
    mut push: impl FnMut(usize, usize, usize, usize, usize),
) {
    let len = ep.f.len();
    for k in 1..=cfg.offsets {
        // s' needs f_{t+1+k}, so t + 1 + k <= len - 1.
        for t in 0..len.saturating_sub(k + 1) {
            push(t, t + 1, t + k, t + 1 + k, k);
        }
    }
    // Exact pairs both ways, and holds: the target is the feature reached, and stays.
    for t in 0..len {
        for j in 2..=cfg.exact_window.min(len - 1 - t) {
            if within(ep, t, j, bound) {
                push(t, t + j, t + j, t + j, j);
                push(t + j, t, t, t, j);
            }
        }
        if cfg.hold {
            push(t, t, t, t, 0);
        }
    }
}

/// How many transitions [`walk`] makes of `ep`, without making them (`None` past `usize`):
/// the offsets and holds counted in closed form, so that a K far too large for the machine is
/// refused at once.
fn count(ep: &Episode, cfg: &RecombineConfig, bound: f64) -> Option<usize> {
    let len = ep.f.len();
    // Σ_{k=1..K} (len − k − 1)⁺ = Σ_{i=1..m} (len − 1 − i)⁺ with the top term len − 2.
    let top = len.saturating_sub(2);
    let ks = cfg.offsets.min(top);
    // (top + top − ks + 1) · ks / 2
    let offsets = (2 * top + 1 - ks).checked_mul(ks)? / 2;
    let mut pairs = 0usize;
    for t in 0..len {
        for j in 2..=cfg.exact_window.min(len - 1 - t) {
            if within(ep, t, j, bound) {
                pairs += 2;
            }
        }
    }
    let holds = if cfg.hold { len } else { 0 };
    offsets.checked_add(pairs)?.checked_add(holds)
}

/// Whether recorded steps t and t + j are within the action bound of each other on every joint.
fn within(ep: &Episode, t: usize, j: usize, bound: f64) -> bool {
    ep.q[t + j]
        .iter()
        .zip(&ep.q[t])
        .all(|(a, b)| (a - b).abs() <= bound)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A walk of `len` steps whose joints drift at different speeds, so that only some exact
    /// pairs fall within the bound.
    fn episode(len: usize) -> Episode {
        Episode {
            q: (0..len)
                .map(|t| {
                    let t = t as f64;
                    vec![0.01 * t, 0.02 * (0.3 * t).sin(), -0.015 * t]
                })
                .collect(),
            f: (0..len)
                .map(|t| [500.0 + t as f64, 400.0 - t as f64, 1000.0])
                .collect(),
        }
    }

    #[test]
    fn the_count_is_the_number_of_transitions_made() {
        let eps: Vec<Episode> = [0, 1, 2, 3, 4, 10, 57].map(episode).into();
        for offsets in [1, 2, 3, 9, 60, 65535] {
            for exact_window in [0, 1, 2, 7, 100] {
                for hold in [false, true] {
                    let cfg = RecombineConfig {
                        offsets,
                        exact_window,
                        hold,
                    };
                    let t = recombine(&eps, &cfg, 0.01, 0.005, 0.05).expect("recombines");
                    let counted: usize = eps.iter().map(|e| count(e, &cfg, 0.05).unwrap()).sum();
                    assert_eq!(counted, t.len(), "{cfg:?}");
                    assert_eq!(t.observations.capacity(), t.observations.len(), "{cfg:?}");
                }
            }
        }
    }

    #[test]
    fn a_recombination_too_big_for_the_machine_is_refused_before_it_is_built() {
        // 300,000 steps with K = 65535: 1.75e10 transitions, about 1.5 TiB.
        let eps = vec![episode(300_000)];
        let cfg = RecombineConfig {
            offsets: 65535,
            exact_window: 0,
            hold: false,
        };
        let need = count(&eps[0], &cfg, 0.05).unwrap() as u64 * (8 * 9 + 4 * 3 + 7);
        match crate::memory::available() {
            Some(have) if have < need => {
                let err = recombine(&eps, &cfg, 0.01, 0.005, 0.05)
                    .expect_err("refused")
                    .to_string();
                assert!(err.contains("offsets") && err.contains("GiB"), "{err}");
                assert!(err.contains("17512983585"), "names the transitions: {err}");
            }
            other => eprintln!("skipped: {other:?} bytes available, {need} needed"),
        }
    }
}
