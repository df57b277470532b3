//! Data collection (paper §4.1.1): random initial joints, a smooth random walk in joint space,
//! `(q, f)` recorded every step, episodes that lose the feature discarded.

use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::camera::{Features, normal};
use crate::error::{Error, Result};
use crate::rig::Rig;

/// Collection settings. The defaults keep the paper's budget (about 32,000 recorded steps,
/// |Δq| < 0.05) but spread it over 256 episodes of at most 125 steps instead of the paper's 16 of
/// 2,000 ([`CollectConfig::paper`]): every episode starts from a random pose, so more, shorter
/// walks cover far more of the joint space, and a policy's input includes the joints. Measured by
/// the collection study (`bench/study/collect_*.toml`, 3 seeds a point, on paths and targets no
/// reported table uses): 16 × 2,000 scored 2.43 × IBVS on the wpr1 and 1.10 × on the puma560,
/// 256 × 125 1.12 × and 0.85 ×; one 16-episode dataset of another seed left the wpr1's
/// Lissajous path at 61 px, where 64 episodes of the same seed gave 2.2.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CollectConfig {
    pub episodes: usize,
    pub steps: usize,
    /// Strict bound on each joint's step, rad (the paper's (−0.05, 0.05)).
    pub max_step: f64,
    /// Per-step standard deviation of the change in joint velocity (rad/step²): how fast the
    /// "varying joint velocity rates" vary.
    pub accel_sigma: f64,
    /// Velocity persistence in (0, 1): the walk is an Ornstein–Uhlenbeck process on the joint
    /// velocity, so motion is smooth and its rate keeps changing.
    pub persistence: f64,
    /// Pull of each joint back toward the episode's start pose (1/step²). The paper does not say
    /// how its random motion stays in the camera's view; a weak spring keeps the walk a bounded
    /// excursion around a random start, so most episodes survive the paper's 2,000 steps as the
    /// paper's do (about 15 of 16), while 16 random starts spread the data over the workspace.
    pub spring: f64,
    /// Fraction of the image width/height kept clear around the start features, so an episode
    /// does not begin on the edge of the view.
    pub start_margin: f64,
    /// Measure features with the camera's noise model.
    pub noise: bool,
    pub seed: u64,
}

impl Default for CollectConfig {
    fn default() -> Self {
        CollectConfig {
            episodes: 256,
            steps: 125,
            max_step: 0.05,
            accel_sigma: 0.006,
            persistence: 0.9,
            spring: 0.02,
            start_margin: 0.15,
            noise: false,
            seed: 0,
        }
    }
}

impl CollectConfig {
    /// `episodes` walks of at most `steps` steps, the rest of the defaults.
    pub fn walks(episodes: usize, steps: usize) -> Self {
        CollectConfig {
            episodes,
            steps,
            ..Default::default()
        }
    }

    /// The paper's collection: 16 episodes of at most 2,000 steps (§4.1.1).
    pub fn paper() -> Self {
        Self::walks(16, 2000)
    }

    pub fn validate(&self) -> Result<()> {
        if self.episodes == 0 || self.steps < 2 {
            return Err(Error::config(
                "episodes/steps",
                "need at least 1 episode of at least 2 steps",
            ));
        }
        if !(self.max_step > 0.0 && self.max_step.is_finite()) {
            return Err(Error::config("max_step", "must be positive"));
        }
        if !(self.persistence > 0.0 && self.persistence < 1.0 && self.accel_sigma > 0.0) {
            return Err(Error::config(
                "persistence/accel_sigma",
                "need 0 < persistence < 1 and accel_sigma > 0",
            ));
        }
        if !(self.spring >= 0.0 && self.spring < 1.0 && (0.0..0.5).contains(&self.start_margin)) {
            return Err(Error::config(
                "spring/start_margin",
                "need 0 <= spring < 1 and 0 <= start_margin < 0.5",
            ));
        }
        Ok(())
    }
}

/// One recorded episode: `q[t]` and `f[t]` for `t = 0..=T`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Episode {
    pub q: Vec<Vec<f64>>,
    pub f: Vec<Features>,
}

/// What collection produced: kept episodes and how many were discarded.
#[derive(Clone, Debug)]
pub struct Collection {
    pub episodes: Vec<Episode>,
    pub discarded: usize,
    /// Steps recorded in discarded episodes before they lost the feature.
    pub discarded_steps: usize,
}

/// Runs the collection; `progress` is called after each episode with (done, total).
pub fn collect(
    rig: &Rig,
    cfg: &CollectConfig,
    progress: impl FnMut(usize, usize),
) -> Result<Collection> {
    collect_with(rig, cfg, progress, |_| Ok(()))
}

/// [`collect`], handing each kept episode to `kept` as it is recorded: an error there (the
/// dataset will not fit, see `recombine::Budget`) ends the collection with that error.
pub(crate) fn collect_with(
    rig: &Rig,
    cfg: &CollectConfig,
    mut progress: impl FnMut(usize, usize),
    mut kept: impl FnMut(&Episode) -> Result<()>,
) -> Result<Collection> {
    cfg.validate()?;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(cfg.seed);
    let mut out = Collection {
        episodes: Vec::new(),
        discarded: 0,
        discarded_steps: 0,
    };
    for e in 0..cfg.episodes {
        match run_episode(rig, cfg, &mut rng)? {
            Ok(ep) => {
                kept(&ep)?;
                out.episodes.push(ep);
            }
            Err(steps) => {
                out.discarded += 1;
                out.discarded_steps += steps;
            }
        }
        progress(e + 1, cfg.episodes);
    }
    Ok(out)
}

/// Uniform joints within limits at which the tool is visible at least `margin` (a fraction of
/// the image size) inside the image border (rejection sampling).
pub fn random_visible_joints(
    rig: &Rig,
    margin: f64,
    rng: &mut Xoshiro256PlusPlus,
) -> Result<Vec<f64>> {
    let lims = rig.arm.controlled_limits();
    let (w, h) = (
        rig.camera.intrinsics.width as f64,
        rig.camera.intrinsics.height as f64,
    );
    for _ in 0..1_000_000 {
        let q: Vec<f64> = lims
            .iter()
            .map(|&(lo, hi)| rng.random_range(lo..hi))
            .collect();
        let p = rig.observe(&q);
        let [u, v, _] = p.features;
        if p.visible()
            && u >= margin * w
            && u <= (1.0 - margin) * w
            && v >= margin * h
            && v <= (1.0 - margin) * h
        {
            return Ok(q);
        }
    }
    Err(Error::NoConvergence {
        what: "random initial joints".into(),
        reason:
            "no joint vector within limits puts the tool point in the camera's view (check the rig)"
                .into(),
    })
}

/// `Ok(episode)` if it ran the full length, `Err(steps)` if it lost the feature after `steps`.
fn run_episode(
    rig: &Rig,
    cfg: &CollectConfig,
    rng: &mut Xoshiro256PlusPlus,
) -> Result<Result<Episode, usize>> {
    let n = rig.arm.n();
    let lims = rig.arm.controlled_limits();
    let q0 = random_visible_joints(rig, cfg.start_margin, rng)?;
    let mut q = q0.clone();
    let mut v = vec![0.0; n];
    // Strictly inside the open interval (−max_step, max_step).
    let vmax = cfg.max_step * (1.0 - 1e-6);
    let measure = |q: &[f64], rng: &mut Xoshiro256PlusPlus| {
        let p = rig.observe(q);
        p.visible().then(|| {
            if cfg.noise {
                rig.camera.add_noise(&p.features, rng)
            } else {
                p.features
            }
        })
    };
    let Some(f0) = measure(&q, rng) else {
        return Ok(Err(0));
    };
    let mut ep = Episode {
        q: vec![q.clone()],
        f: vec![f0],
    };
    for t in 0..cfg.steps {
        for j in 0..n {
            let pull = -cfg.spring * (q[j] - q0[j]);
            v[j] =
                (cfg.persistence * v[j] + pull + cfg.accel_sigma * normal(rng)).clamp(-vmax, vmax);
            let next = q[j] + v[j];
            let (lo, hi) = lims[j];
            if next < lo || next > hi {
                // Bounce off the limit: the recorded motion never leaves the joint range.
                v[j] = -v[j];
            }
            q[j] = (q[j] + v[j]).clamp(lo, hi);
        }
        match measure(&q, rng) {
            Some(f) => {
                ep.q.push(q.clone());
                ep.f.push(f);
            }
            None => return Ok(Err(t + 1)),
        }
    }
    Ok(Ok(ep))
}
