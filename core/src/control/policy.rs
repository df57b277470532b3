//! The learned controller: a trained actor in the loop of the paper's Figure 3, with a step
//! guard for static targets.
//!
//! A learned inverse model is never right everywhere, and a positioning controller must not
//! walk away from its target. On a static target (the same `f*` as the step before) the guard
//! remembers the best pose so far: if a step leaves the error more than a small tolerance above
//! the best error, the next action returns the joints to that pose (the scene is static, so
//! returning the joints restores the features; the joints are in the state, so the return is
//! exact even where a limit clamped a move) and the scale of the policy's actions, a trust
//! region, is halved; each new best grows it back (×1.5, up to 1). So the error never creeps
//! up, and a policy that keeps stepping the wrong way is stopped by steps that shrink
//! geometrically. This uses only what an uncalibrated controller measures. Moving targets are
//! left alone: there the error moves with the target.
//!
//! More aids, from measured features only:
//! - **Extrapolation.** A target beyond the data's one-step reach reaches the network clipped to
//!   that reach (the error clip), so the policy takes the step it would take toward the nearer,
//!   intermediate target. The whole step is scaled by `‖f* − f‖ / clip`, as far as the action
//!   bound allows, keeping its direction: the way IBVS saturates a proportional law. Measured on
//!   wpr1 static-random targets of seed 7 (3 policies), mean error 12.96 → 11.77. It applies to
//!   moving targets too (an arm that far behind its target should catch up at full speed): on the
//!   tuning paths lissajous, `bench/study/wpr1_zigzag.csv` and `wpr1_loop.csv` it changed the
//!   mean error by −0.01, −0.01 and −0.13.
//! - **Integral action.** A learned inverse model is biased near the target, so the arm stalls a
//!   pixel or two short (MAE at step 50 of 0.9 px). Within `integral_radius` of the target the
//!   controller adds `integral_gain · Σ (f* − f)` to the target it hands the policy, the integral
//!   term of a PI loop (clamped to the error clip against wind-up). With both, same targets:
//!   mean error 10.53, MAE at step 50 0.09; κ ∈ {0.2, 0.3, 0.5} and radius 5 or 10 px gave
//!   10.53–10.63.
//! - **Integral action on moving targets** (`moving_integral_gain`, 0.4). Along a path the
//!   inverse model's bias varies slowly, so the same PI term removes it; what it sums is where
//!   each step landed against the target it was given (the error before a step also holds the
//!   target's next move, and summing that made tracking several times worse). It sums only
//!   within `moving_integral_radius` (8) and only after a step that used under
//!   `moving_integral_saturation` (95%) of the action bound: conditional integration, since an
//!   arm that lags at full speed lags for want of speed, not for bias, and summing that lag
//!   winds the sum up. Beyond the radius the sum decays by `moving_integral_leak` (0.9) a step
//!   instead of staying frozen, since a sum that has pushed the residual out of the radius would
//!   otherwise hold the arm off the path for good (seen once in 32 policies on tracking-complex:
//!   10 px off for 170 steps; on the tuning paths the leak, 0.5 to 1, changed the mean error by
//!   under 2%).
//! - **Noise weighting of the moving residual** (`residual_noise_scale`, 8). The error handed to
//!   the policy on a moving target is the target's own move `f*_k − f*_{k−1}`, which is exact
//!   (targets carry no camera noise), plus the residual `r_k = f*_{k−1} − f_k`, which holds all of
//!   the measurement's noise. A one-step inverse model answers the residual in full, so it
//!   passes the noise on into the next step. Within `integral_radius` the residual's
//!   proportional part is weighted by `1 / (1 + σ̂² / scale)`, where `σ̂²` is the noise variance
//!   estimated from successive residuals (half the mean square of `r_k − r_{k−1}`, smoothed
//!   over about ten steps). Without noise `σ̂²` stays near 0 and the weight near 1; with the
//!   depth camera's noise on the puma560's circle (σ̂² about 5) it is about 0.6, and the
//!   integral term still removes the bias. The same weight scales the moving integral's gain
//!   (at any distance): the sum integrates the noise too, so a gain that pays without noise
//!   (0.4) costs with it, where the weight brings it to about 0.24.
//!
//!   The gain and scale were chosen together on the tuning paths alone: lissajous on both rigs,
//!   `bench/study/*.csv`, and those CSVs at twice the speed, each with noise off and on, over
//!   the 32 policies of two `visor reproduce` runs (AVX-512 and AVX2 kernels; 3 noise draws).
//!   Against the previous gain 0.1 without weighting or leak, the mean errors were:
//!
//!   | condition | wpr1 | puma560 |
//!   |---|---|---|
//!   | without noise | 0.91 → 0.58 | 0.85 → 0.52 |
//!   | with noise | 1.91 → 1.66 | 1.88 → 1.69 |
//!   | twice the speed, without noise | 1.66 → 1.23 | 3.10 → 2.89 |
//!   | twice the speed, with noise | 2.39 → 2.15 | 3.78 → 3.87 |
//!
//!   Gain 0.3 without weighting made noisy tracking worse (wpr1 2.06, puma560 2.02). A scale of
//!   4 did a little better with noise at normal speed (1.60 and 1.66) but worse on the fast
//!   noisy puma560 path (4.03), a scale of 12 the other way round (1.71 and 1.73, 3.82).
//!
//!   The radius 8, the conditional integration and the gain 0.4 under the noise weight came
//!   later (with the nearer query below in place), on the same tuning paths and policies. The
//!   geometric mean of the eight conditions went from 1.438 (gain 0.3, radius 5, always
//!   summing) to 1.317, every condition lower:
//!
//!   | condition | wpr1 | puma560 |
//!   |---|---|---|
//!   | without noise | 0.566 → 0.463 | 0.523 → 0.451 |
//!   | with noise | 1.654 → 1.611 | 1.692 → 1.677 |
//!   | twice the speed, without noise | 1.199 → 0.991 | 2.547 → 2.417 |
//!   | twice the speed, with noise | 2.121 → 2.052 | 3.411 → 3.261 |
//!
//!   Without the conditional integration the wider radius winds up on the fast puma560 path
//!   (2.42 → 3.66; score 1.418), and with it radii 6, 10 and 12 scored 1.319, 1.323 and 1.326.
//!   A gain of 0.5 under the weight scored 1.280 but made both noisy paths at their own speed
//!   worse than before (1.666, 1.728); 0.4 without the weight, 1.339, the same way (1.746,
//!   1.822); 0.3 under it 1.380. Saturation shares of 0.8, 0.9 and 0.99 scored 1.316, 1.310
//!   and 1.321, leaks of 0.5 and 1 1.314 and 1.319.
//! - **A nearer query for a far moving target** (`moving_query_radius` 15,
//!   `moving_query_agreement` 0.8, `moving_query_max_stretch` 2). The error clip is the data's
//!   99th-percentile reach (27 px on the wpr1, 53 on the puma560), where recorded moves are
//!   sparse, and the policy's answer out there is its least reliable: on tracking-complex,
//!   where the target turns and speeds up, policies removed a quarter of a 17 px error a step
//!   while the target drew away. So a moving target further than 15 feature units is approached
//!   through the step the policy takes toward the intermediate target 15 units away in the same
//!   direction, scaled up to the whole error as far as the action bound allows (as the
//!   extrapolation beyond the clip does). A policy biased at short range can answer that nearer
//!   target the wrong way (one TD3+BC seed then ran off tracking-complex), so the step is taken
//!   only while its direction agrees with the direct answer (cosine at least 0.8), and only
//!   while, scaled up, it needs at most twice the bound: an arm further behind takes the direct
//!   answer (always taking the nearer one was 12% worse on the puma560's lissajous path at
//!   three times its speed, 30 px behind on average). Static targets are left as they were.
//!
//!   The radius was chosen on the tuning paths above (normal and twice the speed, noise off and
//!   on, the same 32 policies): the geometric mean of the eight conditions was 1.495 without the
//!   query, and 1.620, 1.469, 1.438, 1.460 and 1.481 at radii 10, 12, 15, 18 and 22. At 15 it
//!   moves the fast puma560 path most (2.89 → 2.55, and 3.87 → 3.41 with noise), the wpr1's
//!   paths by 0.2–3% (0.575 → 0.566 at their own speed, 1.232 → 1.199 at twice it, without
//!   noise), and the puma560's at its own speed not at all; on lissajous at twice its speed
//!   the mean error fell from 5.92 to 5.19 (puma560) and 2.18 to 2.07 (wpr1), though 4 of the
//!   20 puma560 policies did worse (by 2–15%) and 3 of the 12 wpr1 ones (by 1–4%). Agreements of
//!   0.5 to 0.95 measured the same on the tuning paths (0.8 is the one that kept the TD3+BC seed
//!   on tracking-complex); the stretch of 2 was chosen on lissajous at three times its speed.

use serde::{Deserialize, Serialize};

use super::Controller;
use crate::algo::{FastActor, Policy};
use crate::camera::feature_distance;

/// The static-target step guard (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuardConfig {
    pub enabled: bool,
    /// A step counts as worse when the error is more than `abs + rel · best error` above the
    /// best so far (feature units), so that measurement noise alone rarely triggers a return.
    pub abs: f64,
    pub rel: f64,
    /// The action scale never shrinks below this.
    pub min_scale: f64,
    /// Scale a clipped step up to the whole static error (see the module docs).
    pub extrapolate: bool,
    /// Integral action on static targets: gain on `Σ (f* − f)` and the error radius (feature
    /// units) within which it accumulates; 0 turns it off.
    pub integral_gain: f64,
    pub integral_radius: f64,
    /// The same integral action on a moving target (one that moves by at most the error clip a
    /// step), with its own gain (scaled by the noise weight, see `residual_noise_scale`); 0
    /// turns it off. It removes the inverse model's slowly varying bias along a path, the way a
    /// PI loop tracks.
    pub moving_integral_gain: f64,
    /// The residual radius (feature units) within which the moving-target integral sums.
    pub moving_integral_radius: f64,
    /// Conditional integration: after a step that used at least this share of the action bound
    /// the moving-target integral sums nothing (a saturated arm lags for want of speed, not for
    /// bias, and summing that lag winds the integral up); above 1 it always sums.
    pub moving_integral_saturation: f64,
    /// The share of the moving-target integral kept each step while the residual is beyond
    /// `moving_integral_radius` (where nothing is summed); 1 freezes it there, as on static
    /// targets.
    pub moving_integral_leak: f64,
    /// Noise weighting of a moving target's residual: the measurement-noise variance (feature
    /// units squared, estimated from the residual's jitter) at which the residual's proportional
    /// part and the moving-target integral gain are halved; 0 turns it off. See the module docs.
    pub residual_noise_scale: f64,
    /// A moving target further than this (feature units) is approached through the step the
    /// policy takes toward the intermediate target at this distance in the same direction,
    /// scaled up to the whole error as far as the action bound allows (with `extrapolate` on);
    /// 0 turns it off. See the module docs.
    pub moving_query_radius: f64,
    /// That step is taken only while its direction agrees with the policy's direct answer (the
    /// cosine between the two joint steps at least this); otherwise the direct answer is.
    pub moving_query_agreement: f64,
    /// The nearer step is also taken only while, scaled up to the whole error, it needs at most
    /// this many times the action bound: an arm further behind takes the direct answer.
    pub moving_query_max_stretch: f64,
}

impl Default for GuardConfig {
    fn default() -> Self {
        GuardConfig {
            enabled: true,
            abs: 0.5,
            rel: 0.02,
            min_scale: 1.0 / 64.0,
            extrapolate: true,
            integral_gain: 0.3,
            integral_radius: 5.0,
            moving_integral_gain: 0.4,
            moving_integral_radius: 8.0,
            moving_integral_saturation: 0.95,
            moving_integral_leak: 0.9,
            residual_noise_scale: 8.0,
            moving_query_radius: 15.0,
            moving_query_agreement: 0.8,
            moving_query_max_stretch: 2.0,
        }
    }
}

/// Smoothing of the noise estimate (about ten steps); 0.8 and 0.95 measured the same on the
/// tuning paths.
const JITTER_DECAY: f64 = 0.9;

/// What the guard remembers: the target, and the best error and pose reached for it.
#[derive(Clone, Debug)]
struct Best {
    target: [f64; 3],
    error: f64,
    q: Vec<f64>,
}

pub struct PolicyController {
    pub policy: Policy,
    label: String,
    guard: GuardConfig,
    best: Option<Best>,
    just_undone: bool,
    /// The guard's current scale of the policy's actions, in (0, 1].
    scale: f64,
    /// The vectorising forward pass: what keeps one control step in the browser well under
    /// 50 µs.
    actor: FastActor,
    /// Steps spent on the current target (0 on a new one: a moving target is always at 0).
    static_steps: usize,
    integral: [f64; 3],
    /// The last moving-target residual within `integral_radius`, and the running estimate of the
    /// measurement noise's variance drawn from successive residuals.
    last_residual: Option<[f64; 3]>,
    jitter: f64,
    /// The state with the integral-shifted target, and the step toward an intermediate target
    /// (both reused, so a step allocates nothing).
    shifted: Vec<f64>,
    nearer: Vec<f64>,
    /// Whether the last step used at least `moving_integral_saturation` of the action bound.
    saturated: bool,
}

impl PolicyController {
    pub fn new(policy: Policy) -> Self {
        let label = policy.config.algo.label();
        let actor = FastActor::new(&policy);
        PolicyController {
            label: label.into(),
            policy,
            guard: GuardConfig::default(),
            best: None,
            just_undone: false,
            scale: 1.0,
            actor,
            static_steps: 0,
            integral: [0.0; 3],
            last_residual: None,
            jitter: 0.0,
            shifted: Vec::new(),
            nearer: Vec::new(),
            saturated: false,
        }
    }
}

impl PolicyController {
    /// The same controller with another guard setting.
    pub fn with_guard(mut self, guard: GuardConfig) -> Self {
        self.guard = guard;
        self
    }

    /// Scales the step by `ratio`, as far as the action bound (at the guard's scale) allows.
    fn extrapolate(&self, dq: &mut [f64], ratio: f64) {
        let amax = dq.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let room = self.policy.action_bound as f64 * self.scale;
        if amax > 0.0 {
            let k = ratio.min(room / amax).max(1.0);
            dq.iter_mut().for_each(|v| *v *= k);
        }
    }

    /// A moving target `norm` away along `e`: the step toward the intermediate target at
    /// `moving_query_radius`, scaled up to the whole error, replaces the direct answer in `dq`
    /// when the two agree in direction and the scaled step is within reach (see
    /// [`GuardConfig::moving_query_max_stretch`]). The integral and the noise weighting act
    /// within `integral_radius` of the path and are left out this far from it.
    fn nearer_step(&mut self, s: &[f64], e: &[f64; 3], norm: f64, dq: &mut [f64]) {
        let radius = self.guard.moving_query_radius;
        self.shifted.clear();
        self.shifted.extend_from_slice(s);
        for c in 0..3 {
            self.shifted[3 + c] = s[c] + e[c] * radius / norm;
        }
        self.nearer.resize(dq.len(), 0.0);
        self.actor
            .act(&self.policy, &self.shifted, &mut self.nearer, self.scale);
        let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
        for (a, b) in self.nearer.iter().zip(dq.iter()) {
            ab += a * b;
            aa += a * a;
            bb += b * b;
        }
        let amax = self.nearer.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let room = self.policy.action_bound as f64 * self.scale;
        let g = &self.guard;
        let within_reach = amax * norm / radius <= g.moving_query_max_stretch * room;
        if within_reach && aa > 0.0 && bb > 0.0 && ab >= g.moving_query_agreement * (aa * bb).sqrt()
        {
            dq.copy_from_slice(&self.nearer);
            self.extrapolate(dq, norm / radius);
        }
    }

    /// The guard's decision before the policy acts: `true` when `dq` already holds the return
    /// to the best pose.
    fn guard_step(&mut self, s: &[f64], dq: &mut [f64]) -> bool {
        let n = dq.len();
        let (f, t, q) = ([s[0], s[1], s[2]], [s[3], s[4], s[5]], &s[6..6 + n]);
        let e = feature_distance(&f, &t);
        let undone = std::mem::take(&mut self.just_undone);
        match &mut self.best {
            Some(b) if b.target == t => {
                if !undone && e > b.error + self.guard.abs + self.guard.rel * b.error {
                    for j in 0..n {
                        dq[j] = b.q[j] - q[j];
                    }
                    self.scale = (self.scale * 0.5).max(self.guard.min_scale);
                    self.just_undone = true;
                    return true;
                }
                self.static_steps += 1;
                if e < b.error {
                    b.error = e;
                    b.q.copy_from_slice(q);
                    self.scale = (self.scale * 1.5).min(1.0);
                }
            }
            // A new target (every step, when it moves): start over, reusing the pose buffer so
            // that tracking allocates nothing per step.
            Some(b) => {
                self.static_steps = 0;
                self.scale = 1.0;
                b.target = t;
                b.error = e;
                b.q.copy_from_slice(q);
            }
            None => {
                self.static_steps = 0;
                self.scale = 1.0;
                self.best = Some(Best {
                    target: t,
                    error: e,
                    q: q.to_vec(),
                });
            }
        }
        false
    }
}

impl Controller for PolicyController {
    fn name(&self) -> String {
        self.label.clone()
    }
    fn reset(&mut self) {
        self.static_steps = 0;
        self.integral = [0.0; 3];
        self.last_residual = None;
        self.jitter = 0.0;
        self.best = None;
        self.just_undone = false;
        self.scale = 1.0;
        self.saturated = false;
    }
    fn act(&mut self, s: &[f64], dq: &mut [f64]) {
        // The previous step's target: the guard's record holds it until `guard_step` moves it on
        // (with the guard off no aid runs, so nothing needs it).
        let prev = self.best.as_ref().map(|b| b.target);
        let target = [s[3], s[4], s[5]];
        let moved = prev.map(|p| feature_distance(&p, &target));
        if self.guard.enabled && self.guard_step(s, dq) {
            return;
        }
        if !self.guard.enabled {
            self.actor.act(&self.policy, s, dq, self.scale);
            return;
        }
        let e = [s[3] - s[0], s[4] - s[1], s[5] - s[2]];
        let norm = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
        let clip = self.policy.input.error_clip as f64;
        let g = &self.guard;
        // Static target: its own gain from the second step on. Moving target (a step of at most
        // the clip): the moving gain. A jump or the first step: start over.
        let (gain, moving) = match moved {
            _ if self.static_steps > 0 => (g.integral_gain, false),
            Some(d) if d > 0.0 && d <= clip => (g.moving_integral_gain, true),
            _ => (0.0, false),
        };
        // What the integral sums is where the last step landed against the target it was given
        // (on a static target, the error itself): before a step on a moving target the error
        // also holds the target's next move, which is no bias to remove.
        let landed = match prev {
            Some(p) => [p[0] - s[0], p[1] - s[1], p[2] - s[2]],
            None => e,
        };
        let residual = feature_distance(&[0.0; 3], &landed);
        let near = residual < g.integral_radius;
        let summing = if moving {
            residual < g.moving_integral_radius && !self.saturated
        } else {
            near
        };
        if gain <= 0.0 {
            self.integral = [0.0; 3];
        } else if summing {
            for (i, v) in self.integral.iter_mut().zip(landed) {
                *i += v;
            }
            let shift = gain * self.integral.iter().map(|v| v * v).sum::<f64>().sqrt();
            if clip.is_finite() && shift > clip {
                self.integral.iter_mut().for_each(|v| *v *= clip / shift);
            }
        } else if moving && residual >= g.moving_integral_radius {
            // A sum that has pushed the residual out of the radius would otherwise stay frozen
            // there, holding the arm off the path for good.
            let leak = g.moving_integral_leak;
            self.integral.iter_mut().for_each(|v| *v *= leak);
        }
        // The noise weight, from the noise estimate (drawn from residuals within
        // `integral_radius`), scales the moving integral's gain; the residual's proportional
        // part is weighted by it within that radius only.
        let mut noise_weight = 1.0;
        if moving {
            if near {
                if let Some(last) = self.last_residual {
                    let d2: f64 = (0..3).map(|c| (landed[c] - last[c]).powi(2)).sum();
                    self.jitter = JITTER_DECAY * self.jitter + (1.0 - JITTER_DECAY) * d2 / 2.0;
                }
                self.last_residual = Some(landed);
            } else {
                self.last_residual = None;
            }
            if g.residual_noise_scale > 0.0 {
                noise_weight = 1.0 / (1.0 + self.jitter / g.residual_noise_scale);
            }
        } else {
            self.last_residual = None;
        }
        let weight = if moving && near { noise_weight } else { 1.0 };
        let gain = if moving { gain * noise_weight } else { gain };
        if self.integral == [0.0; 3] && weight == 1.0 {
            self.actor.act(&self.policy, s, dq, self.scale);
        } else {
            self.shifted.clear();
            self.shifted.extend_from_slice(s);
            for (c, (i, r)) in self.integral.iter().zip(landed).enumerate() {
                self.shifted[3 + c] += gain * i - (1.0 - weight) * r;
            }
            self.actor.act(&self.policy, &self.shifted, dq, self.scale);
        }
        // Moving targets too: a target further than the clip means the arm is far behind it.
        if g.extrapolate && clip.is_finite() && norm > clip {
            self.extrapolate(dq, norm / clip);
        }
        let radius = g.moving_query_radius;
        if moving && g.extrapolate && radius > 0.0 && norm > radius {
            self.nearer_step(s, &e, norm, dq);
        }
        let amax = dq.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let bound = self.policy.action_bound as f64 * self.scale;
        self.saturated = amax >= self.guard.moving_integral_saturation * bound;
    }
}
