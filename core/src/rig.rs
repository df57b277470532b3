//! A rig: one arm, one fixed camera, and the workspace frame its experiments are drawn in.
//!
//! A rig is what `--arm NAME|FILE` names on the command line: a preset (`puma560`, `wpr1`) or a
//! JSON/TOML file holding a [`RigSpec`], so users can bring their own arm and camera.

use std::path::Path;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, CameraSpec, Features, Projection, presets as cam_presets};
use crate::error::{Error, Result};
use crate::kinematics::{Arm, ArmSpec, presets as arm_presets};

/// Where the paper's unit-scale trajectories (eq. 19–20) are drawn: `p_world = centre + scale · p`.
///
/// Taken literally in the PUMA560's base frame the spiral (radius 0.5 m, 1 m high) leaves both the
/// arm's reach and the camera's image, so every rig names a frame in which it does neither.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Workspace {
    pub centre: [f64; 3],
    pub scale: f64,
}

impl Workspace {
    pub fn to_world(&self, p: &Vector3<f64>) -> Vector3<f64> {
        Vector3::from(self.centre) + p * self.scale
    }
}

/// The serialisable description of a rig.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigSpec {
    pub arm: ArmSpec,
    pub camera: CameraSpec,
    pub workspace: Workspace,
}

/// A validated rig.
#[derive(Clone, Debug)]
pub struct Rig {
    pub arm: Arm,
    pub camera: Camera,
    pub workspace: Workspace,
}

/// Names of the built-in rigs.
pub const PRESETS: &[&str] = &["puma560", "wpr1"];

impl RigSpec {
    /// A built-in rig by name.
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "puma560" => Ok(RigSpec {
                arm: arm_presets::puma560(),
                camera: cam_presets::puma560_camera_spec(),
                workspace: Workspace {
                    centre: [0.5, -0.1, -0.025],
                    scale: 0.3,
                },
            }),
            "wpr1" => Ok(RigSpec {
                arm: arm_presets::wpr1(),
                camera: cam_presets::wpr1_camera_spec(),
                workspace: Workspace {
                    centre: [0.40, 0.0, 0.85],
                    scale: 0.2,
                },
            }),
            _ => Err(Error::UnknownPreset {
                kind: "arm",
                name: name.into(),
                known: PRESETS.join(", "),
            }),
        }
    }

    /// Reads a rig from a `.json` or `.toml` file.
    pub fn from_file(path: &Path) -> Result<Self> {
        crate::fsutil::read_settings(path, "rig")
    }

    /// A preset name, or else a path to a rig file.
    pub fn resolve(name_or_path: &str) -> Result<Self> {
        if PRESETS.contains(&name_or_path) {
            return Self::preset(name_or_path);
        }
        let path = Path::new(name_or_path);
        if path.exists() {
            return Self::from_file(path);
        }
        Err(Error::UnknownPreset {
            kind: "arm",
            name: name_or_path.into(),
            known: format!(
                "{}; or a path to a rig .json/.toml file",
                PRESETS.join(", ")
            ),
        })
    }
}

impl Rig {
    pub fn from_spec(spec: RigSpec) -> Result<Self> {
        let arm = Arm::from_spec(spec.arm)?;
        let camera = Camera::from_spec(spec.camera)?;
        if !(spec.workspace.scale > 0.0) || spec.workspace.centre.iter().any(|c| !c.is_finite()) {
            return Err(Error::config(
                "workspace",
                "scale must be positive and centre finite",
            ));
        }
        Ok(Rig {
            arm,
            camera,
            workspace: spec.workspace,
        })
    }

    pub fn preset(name: &str) -> Result<Self> {
        Self::from_spec(RigSpec::preset(name)?)
    }

    pub fn resolve(name_or_path: &str) -> Result<Self> {
        Self::from_spec(RigSpec::resolve(name_or_path)?)
    }

    pub fn spec(&self) -> RigSpec {
        RigSpec {
            arm: self.arm.spec().clone(),
            camera: self.camera.spec().clone(),
            workspace: self.workspace.clone(),
        }
    }

    /// Noise-free projection of the tool point at controlled joints `qc`.
    pub fn observe(&self, qc: &[f64]) -> Projection {
        self.camera.project(&self.arm.tool_point(qc))
    }

    /// State dimension `3 + 3 + n`.
    pub fn state_dim(&self) -> usize {
        6 + self.arm.n()
    }

    /// Joints that put the tool point at the world point seen as features `f`, searched from
    /// several starts; `None` if no start reaches within `tol` metres inside the limits.
    pub fn joints_for_features(&self, f: &Features, tol: f64) -> Option<Vec<f64>> {
        let p = self.camera.unproject(f);
        self.joints_for_point(&p, tol)
    }

    /// Joints reaching a world point, from the home pose and a fixed set of spread starts.
    pub fn joints_for_point(&self, p: &Vector3<f64>, tol: f64) -> Option<Vec<f64>> {
        let home = self.arm.home_controlled();
        let lims = self.arm.controlled_limits();
        let mut starts = vec![home.clone()];
        for k in 1..8 {
            let t = k as f64 / 8.0;
            starts.push(
                home.iter()
                    .zip(&lims)
                    .enumerate()
                    .map(|(j, (&h, &(lo, hi)))| {
                        let w = if (j + k) % 2 == 0 { t } else { 1.0 - t };
                        (h + (lo + w * (hi - lo))) / 2.0
                    })
                    .collect(),
            );
        }
        starts
            .into_iter()
            .map(|s| self.arm.ik_position(p, &s, 200))
            .filter(|(q, err)| *err < tol && self.observe(q).visible())
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(q, _)| q)
    }
}
