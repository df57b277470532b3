//! Target trajectories: the paper's spiral (eq. 19) and circle (eq. 20), and user paths.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// A target path in the *unit* frame of eq. (19)–(20); mapped to the world by a rig's workspace.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Path3 {
    /// x = 0.5 cos(0.5πt), y = 0.5 sin(0.5πt), z = 0.1t, t ∈ [0, 10].
    Spiral,
    /// x = 0.4 cos(0.8πt), y = 0.4 sin(0.8πt), z = 0.3, t ∈ [0, 5].
    Circle,
    /// A Lissajous figure, x = 0.4 sin(0.4πt), y = 0.35 sin(0.8πt + π/4),
    /// z = 0.5 + 0.2 sin(0.2πt), t ∈ [0, 8]: the path baselines and recipes are tuned on, so
    /// that no reported experiment is one they were chosen on.
    Lissajous,
}

impl Path3 {
    /// Duration of the path (s).
    pub fn duration(&self) -> f64 {
        match self {
            Path3::Spiral => 10.0,
            Path3::Circle => 5.0,
            Path3::Lissajous => 8.0,
        }
    }

    /// Point at time t (unit frame), centred so that the workspace centre is the path's centre.
    ///
    /// The spiral's z runs 0..1; it is shifted by −0.5 so that the workspace centre sits in the
    /// middle of its height. The circle's constant z = 0.3 is kept relative to that same centre.
    pub fn at(&self, t: f64) -> Vector3<f64> {
        use std::f64::consts::PI;
        match self {
            Path3::Spiral => Vector3::new(
                0.5 * (0.5 * PI * t).cos(),
                0.5 * (0.5 * PI * t).sin(),
                0.1 * t - 0.5,
            ),
            Path3::Circle => Vector3::new(
                0.4 * (0.8 * PI * t).cos(),
                0.4 * (0.8 * PI * t).sin(),
                0.3 - 0.5,
            ),
            Path3::Lissajous => Vector3::new(
                0.4 * (0.4 * PI * t).sin(),
                0.35 * (0.8 * PI * t + 0.25 * PI).sin(),
                0.2 * (0.2 * PI * t).sin(),
            ),
        }
    }
}
