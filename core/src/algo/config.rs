//! Training hyperparameters. Defaults are the paper's Table 3 where it gives a value, TD3+BC's
//! (Fujimoto & Gu 2021) where it does not.

use serde::{Deserialize, Serialize};

use super::encoding::StateEncoding;
use crate::error::{Error, Result};

/// Which algorithm a config describes; sets the defaults of the options below.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    Mnmd3bc,
    Td3bc,
}

impl Algo {
    /// The name tables, figures and the controller's label use.
    pub fn label(self) -> &'static str {
        match self {
            Algo::Mnmd3bc => "MN-MD3+BC",
            Algo::Td3bc => "TD3+BC",
        }
    }
}

/// How the M target critics combine into the TD target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetReduce {
    /// eq. (5)–(6): the mean of the M target critics.
    Mean,
    /// TD3's clipped double-Q: the minimum.
    Min,
}

/// Which critics the actor loss maximises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActorQ {
    /// eq. (9): the mean of all M critics.
    Mean,
    /// TD3: the first critic alone.
    First,
}

/// How the Q term and the behaviour-cloning term are weighted in the actor loss.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "kind")]
pub enum BcWeight {
    /// eq. (9): `−λ · Q̃ + (1 − λ) · L_bc` with λ ∈ [0, 1], L_bc of eq. (8) (squared norm summed
    /// over action dims, averaged over the batch). The Q term is divided by the (detached) batch
    /// mean |Q| so that λ means the same whatever the reward scale; the paper leaves the scale
    /// implicit. λ = 5/7 gives the same Q : BC ratio as TD3+BC's α = 2.5.
    Paper { lambda: f32 },
    /// TD3+BC: `−(α / mean|Q|) · Q + mean((π(s) − a)²)` (MSE over batch and action dims).
    Td3bc { alpha: f32 },
}

/// Training configuration (serde; readable from a JSON/TOML file, printed at start).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub algo: Algo,
    /// Number of critics M (Table 3: 3 for MN-MD3+BC, 2 for TD3+BC).
    pub critics: usize,
    /// Gradient steps (Table 3: 1e5).
    pub steps: u64,
    /// Minibatch size (Table 3: 8).
    pub batch: usize,
    /// Discount γ (Table 3: 0.99).
    pub gamma: f32,
    /// Target update rate τ (Table 3: 0.005).
    pub tau: f32,
    /// Target policy noise σ, in normalised action units (Table 3: 0.2).
    pub policy_noise: f32,
    /// Target policy noise clip (Table 3: 0.5).
    pub noise_clip: f32,
    /// Actor and target update period d (Algorithm 1: 2).
    pub policy_delay: u64,
    pub actor_lr: f32,
    pub critic_lr: f32,
    /// Hidden layer sizes of actor and critics (the paper gives none; TD3+BC's 256-256).
    pub hidden: Vec<usize>,
    pub target: TargetReduce,
    pub actor_q: ActorQ,
    pub bc: BcWeight,
    /// Normalise states by the dataset's mean and std (TD3+BC), stored with the policy.
    pub normalize: bool,
    /// The networks' input: `error` = `[f, f* − f, q]` (default), `raw` = the paper's literal
    /// `[f, f*, q]` (see `encoding.rs` for why).
    pub encoding: StateEncoding,
    /// Largest `‖f* − f‖` the deployed policy is handed (feature units); left out, the largest in
    /// the training data. Stored with the policy.
    pub error_clip: Option<f32>,
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self::preset(Algo::Mnmd3bc)
    }
}

impl TrainConfig {
    /// The defaults of an algorithm.
    pub fn preset(algo: Algo) -> Self {
        let (critics, target, actor_q, bc) = match algo {
            Algo::Mnmd3bc => (
                3,
                TargetReduce::Mean,
                ActorQ::Mean,
                BcWeight::Paper { lambda: 5.0 / 7.0 },
            ),
            Algo::Td3bc => (
                2,
                TargetReduce::Min,
                ActorQ::First,
                BcWeight::Td3bc { alpha: 2.5 },
            ),
        };
        TrainConfig {
            algo,
            critics,
            steps: 100_000,
            batch: 8,
            gamma: 0.99,
            tau: 0.005,
            policy_noise: 0.2,
            noise_clip: 0.5,
            policy_delay: 2,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            hidden: vec![256, 256],
            target,
            actor_q,
            bc,
            normalize: true,
            encoding: StateEncoding::Error,
            error_clip: None,
            seed: 0,
        }
    }

    /// Whether trainers of `self` and of `other` encode a dataset into the same arrays (the
    /// same state encoding, normalisation and error clip), and so can share one copy of it.
    pub fn encodes_data_like(&self, other: &TrainConfig) -> bool {
        self.encoding == other.encoding
            && self.normalize == other.normalize
            && self.error_clip == other.error_clip
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |f: &str, r: String| Err(Error::config(f, r));
        if self.critics == 0 {
            return bad("critics", "need at least one critic".into());
        }
        if self.batch == 0 || self.steps == 0 || self.policy_delay == 0 {
            return bad("batch/steps/policy_delay", "must be positive".into());
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.tau) {
            return bad(
                "gamma/tau",
                format!("must lie in [0, 1], got {} and {}", self.gamma, self.tau),
            );
        }
        if !(self.policy_noise >= 0.0 && self.noise_clip >= 0.0) {
            return bad("policy_noise/noise_clip", "must be non-negative".into());
        }
        if !(self.actor_lr > 0.0 && self.critic_lr > 0.0) {
            return bad("actor_lr/critic_lr", "must be positive".into());
        }
        if let Some(c) = self.error_clip
            && !(c > 0.0)
        {
            return bad("error_clip", format!("must be positive, got {c}"));
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad("hidden", "need at least one non-empty hidden layer".into());
        }
        match self.bc {
            BcWeight::Paper { lambda } if !(0.0..=1.0).contains(&lambda) => bad(
                "bc.lambda",
                format!("λ must lie in [0, 1] (eq. 9), got {lambda}"),
            ),
            BcWeight::Td3bc { alpha } if !(alpha >= 0.0) => {
                bad("bc.alpha", format!("must be >= 0, got {alpha}"))
            }
            _ => Ok(()),
        }
    }
}

impl TrainConfig {
    /// The preset of `algo` overlaid with the keys of a JSON or TOML file: a file need name only
    /// what it changes. The file may set `algo` itself, which then picks the preset.
    pub fn from_file(path: &std::path::Path, algo: Option<Algo>) -> Result<Self> {
        let value: serde_json::Value = crate::fsutil::read_settings(path, "training config")?;
        let serde_json::Value::Object(over) = value else {
            return Err(Error::bad_file(
                path,
                "a training config must be a table/object of settings",
            ));
        };
        let file_algo = match over.get("algo") {
            Some(v) => Some(
                serde_json::from_value::<Algo>(v.clone())
                    .map_err(|e| Error::bad_file(path, format!("`algo`: {e}")))?,
            ),
            None => None,
        };
        let base = Self::preset(algo.or(file_algo).unwrap_or(Algo::Mnmd3bc));
        let serde_json::Value::Object(mut merged) =
            serde_json::to_value(&base).map_err(|e| Error::bad_file(path, e.to_string()))?
        else {
            unreachable!("a struct serialises to an object")
        };
        for (k, v) in over {
            if !merged.contains_key(&k) {
                return Err(Error::bad_file(path, format!("unknown setting `{k}`")));
            }
            merged.insert(k, v);
        }
        let mut cfg: TrainConfig = serde_json::from_value(serde_json::Value::Object(merged))
            .map_err(|e| Error::bad_file(path, format!("{e}")))?;
        if let Some(a) = algo {
            cfg.algo = a;
        }
        cfg.validate()
            .map_err(|e| Error::bad_file(path, e.to_string()))?;
        Ok(cfg)
    }
}
