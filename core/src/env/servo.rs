//! The visual-servo environment: state `[f, f*, q]` (eq. 12), action `Δq` (eq. 13), reward
//! eq. (14)–(15).

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use crate::camera::{Features, feature_distance};
use crate::error::{Error, Result};
use crate::rig::Rig;

/// Environment settings. Defaults: the paper's action bound (±0.05 rad per joint, §4.1.1) and a
/// reward with α > β > 0 (the paper requires the ordering but gives no values; α = 0.01 per pixel
/// keeps rewards near unit scale for the critics).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Per-joint bound on |Δq| (rad).
    pub action_bound: f64,
    /// Weight of the feature distance in eq. (14).
    pub alpha: f64,
    /// Weight of the squared action norm in eq. (14).
    pub beta: f64,
    /// Add the camera's measurement noise to observed features.
    pub noise: bool,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            action_bound: 0.05,
            alpha: 0.01,
            beta: 0.005,
            noise: false,
        }
    }
}

impl EnvConfig {
    /// Checks α > β > 0 (eq. 14) and a positive action bound.
    pub fn validate(&self) -> Result<()> {
        if !(self.beta > 0.0 && self.alpha > self.beta && self.alpha.is_finite()) {
            return Err(Error::config(
                "reward",
                format!(
                    "need alpha > beta > 0 (eq. 14), got alpha = {}, beta = {}",
                    self.alpha, self.beta
                ),
            ));
        }
        if !(self.action_bound > 0.0 && self.action_bound.is_finite()) {
            return Err(Error::config(
                "action_bound",
                format!("must be positive, got {}", self.action_bound),
            ));
        }
        Ok(())
    }
}

/// Reward of eq. (14): `−α‖f_{t+1} − f*_t‖₂ − β‖Δq_t‖₂²`.
///
/// # Example
/// ```
/// let r = visor_core::env::reward(1.0, 0.5, &[3.0, 4.0, 0.0], &[0.0, 0.0, 0.0], &[1.0, 1.0]);
/// assert_eq!(r, -5.0 - 1.0);
/// ```
pub fn reward(alpha: f64, beta: f64, f_next: &Features, f_target: &Features, dq: &[f64]) -> f64 {
    let dist = feature_distance(f_next, f_target);
    let act = dq.iter().map(|d| d * d).sum::<f64>();
    -alpha * dist - beta * act
}

/// What one environment step returns.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// `[f_{t+1}, f*_t, q_{t+1}]`: the next state with the target the action was taken for.
    pub state: Vec<f64>,
    pub reward: f64,
    /// The tool point left the camera's view: `features` holds the last seen values.
    pub lost: bool,
    /// The joint change actually applied (after the bound and the joint limits).
    pub applied: Vec<f64>,
}

/// A closed-loop servo environment over a rig.
#[derive(Clone, Debug)]
pub struct ServoEnv {
    rig: Rig,
    cfg: EnvConfig,
    q: Vec<f64>,
    features: Features,
    target: Features,
    rng: Xoshiro256PlusPlus,
}

impl ServoEnv {
    /// A new environment at the arm's home pose; deterministic for a given `seed`.
    pub fn new(rig: Rig, cfg: EnvConfig, seed: u64) -> Result<Self> {
        cfg.validate()?;
        let q = rig.arm.home_controlled();
        let mut env = ServoEnv {
            rig,
            cfg,
            q: q.clone(),
            features: [0.0; 3],
            target: [0.0; 3],
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
        };
        env.reset(&q)?;
        Ok(env)
    }

    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// Puts the arm at `q` (controlled joints, within limits); returns whether the tool is seen.
    pub fn reset(&mut self, q: &[f64]) -> Result<bool> {
        self.rig.arm.check(q)?;
        self.q = q.to_vec();
        let (f, seen) = self.measure();
        self.features = f;
        self.target = f;
        Ok(seen)
    }

    /// Sets `f*`, the target features for the next step.
    pub fn set_target(&mut self, target: Features) {
        self.target = target;
    }

    pub fn q(&self) -> &[f64] {
        &self.q
    }

    pub fn features(&self) -> Features {
        self.features
    }

    pub fn target(&self) -> Features {
        self.target
    }

    /// `s_t = [f_t, f*_t, q_t]` (eq. 12).
    pub fn state(&self) -> Vec<f64> {
        let mut s = Vec::with_capacity(6 + self.q.len());
        s.extend_from_slice(&self.features);
        s.extend_from_slice(&self.target);
        s.extend_from_slice(&self.q);
        s
    }

    /// Applies `Δq` (clamped to the bound, then to the joint limits) and observes.
    pub fn step(&mut self, dq: &[f64]) -> Result<Step> {
        if dq.len() != self.q.len() {
            return Err(Error::ShapeMismatch {
                what: "action Δq".into(),
                expected: self.q.len(),
                got: dq.len(),
            });
        }
        let b = self.cfg.action_bound;
        let before = self.q.clone();
        for (q, d) in self.q.iter_mut().zip(dq) {
            let d = if d.is_finite() { d.clamp(-b, b) } else { 0.0 };
            *q += d;
        }
        self.rig.arm.clamp(&mut self.q);
        let applied: Vec<f64> = self.q.iter().zip(&before).map(|(a, b)| a - b).collect();
        let (f, seen) = self.measure();
        if seen {
            self.features = f;
        }
        let r = reward(
            self.cfg.alpha,
            self.cfg.beta,
            &self.features,
            &self.target,
            &applied,
        );
        Ok(Step {
            state: self.state(),
            reward: r,
            lost: !seen,
            applied,
        })
    }

    /// Features of the tool point now (noisy if configured) and whether they are visible.
    fn measure(&mut self) -> (Features, bool) {
        let p = self.rig.observe(&self.q);
        if !p.visible() {
            return (p.features, false);
        }
        let f = if self.cfg.noise {
            self.rig.camera.add_noise(&p.features, &mut self.rng)
        } else {
            p.features
        };
        (f, true)
    }
}
