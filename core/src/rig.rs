//! A rig: one arm, one fixed camera, and the workspace frame its experiments are drawn in.
//!
//! A rig is what `--arm NAME|FILE` names on the command line: a preset (`puma560`, `wpr1`), a
//! JSON/TOML file holding a [`RigSpec`] (whose arm may be a URDF: see [`UrdfRigFile`]), or a
//! `.urdf` file, so users can bring their own arm and camera.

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

    /// Reads a rig from a `.json` or `.toml` file, or an arm from a `.urdf` file (camera and
    /// workspace then placed by [`auto_view`]).
    pub fn from_file(path: &Path) -> Result<Self> {
        #[cfg(feature = "urdf")]
        {
            let dir = path.parent().unwrap_or(Path::new("."));
            if path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("urdf"))
            {
                let src = crate::kinematics::urdf::UrdfArmSource::file(
                    path.file_name().map_or(path, Path::new),
                );
                return auto_view(src.resolve(dir)?)
                    .map_err(|e| Error::bad_file(path, e.to_string()));
            }
            if names_urdf(path) {
                let file: UrdfRigFile = crate::fsutil::read_settings(path, "rig")?;
                return file.resolve(dir);
            }
        }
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
                "{}; or a path to a rig .json/.toml file or a .urdf",
                PRESETS.join(", ")
            ),
        })
    }
}

/// A rig file whose arm is a URDF (`[arm] urdf = "robot.urdf"`, with the chain's links, tool
/// point, controlled joints and home pose); camera and workspace may be left to [`auto_view`].
#[cfg(feature = "urdf")]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UrdfRigFile {
    pub arm: crate::kinematics::urdf::UrdfArmSource,
    #[serde(default)]
    pub camera: Option<CameraSpec>,
    #[serde(default)]
    pub workspace: Option<Workspace>,
}

#[cfg(feature = "urdf")]
impl UrdfRigFile {
    /// Reads the URDF (relative to `dir`) and fills what the file leaves out.
    pub fn resolve(&self, dir: &Path) -> Result<RigSpec> {
        let arm = self.arm.resolve(dir)?;
        match (&self.camera, &self.workspace) {
            (Some(c), Some(w)) => Ok(RigSpec {
                arm,
                camera: c.clone(),
                workspace: w.clone(),
            }),
            (c, w) => {
                let auto = auto_view(arm)?;
                Ok(RigSpec {
                    camera: c.clone().unwrap_or(auto.camera),
                    workspace: w.clone().unwrap_or(auto.workspace),
                    arm: auto.arm,
                })
            }
        }
    }
}

/// Whether a rig file's `arm` names a URDF (`arm.urdf`), read without parsing the rest, so
/// that the full parse reports its errors against the right layout.
#[cfg(feature = "urdf")]
fn names_urdf(path: &Path) -> bool {
    let Ok(text) = std::fs::read_to_string(path) else {
        return false; // the full read reports it
    };
    let is_toml = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("toml"));
    let arm_has_urdf = if is_toml {
        toml::from_str::<toml::Table>(&text).ok().and_then(|t| {
            t.get("arm")
                .and_then(|a| a.as_table())
                .map(|a| a.contains_key("urdf"))
        })
    } else {
        serde_json::from_str::<serde_json::Value>(&text)
            .ok()
            .and_then(|v| v.get("arm").map(|a| a.get("urdf").is_some()))
    };
    arm_has_urdf.unwrap_or(false)
}

/// A camera and workspace for an arm that comes without them (`--arm robot.urdf`): the workspace
/// is centred on the tool point at home and scaled to 0.3 × the arm's reach (the presets use
/// 0.3 and 0.32), and a 640 × 480 depth camera (fx = fy = 525 px, a RealSense/Kinect-like
/// intrinsics) looks at it from about 1.3 reaches away, beyond the tool and above it, up = +z.
pub fn auto_view(arm: ArmSpec) -> Result<RigSpec> {
    let built = Arm::from_spec(arm.clone())?;
    let home = built.home_controlled();
    let p0 = built.tool_point(&home);
    let base = built.chain.base;
    let b = Vector3::new(base[(0, 3)], base[(1, 3)], base[(2, 3)]);
    let reach: f64 = arm
        .joints
        .iter()
        .map(|j| Vector3::new(j.origin[0][3], j.origin[1][3], j.origin[2][3]).norm())
        .chain(arm.links.iter().map(|l| l.a.hypot(l.d)))
        .sum::<f64>()
        + Vector3::from(arm.tool).norm();
    let reach = reach.max(0.1);
    let mut out = Vector3::new(p0.x - b.x, p0.y - b.y, 0.0);
    if out.norm() < 1e-3 * reach {
        out = Vector3::x();
    }
    let eye = p0 + out.normalize() * (1.2 * reach) + Vector3::new(0.0, 0.0, 0.4 * reach);
    Ok(RigSpec {
        arm,
        camera: CameraSpec {
            intrinsics: crate::camera::Intrinsics {
                fx: 525.0,
                fy: 525.0,
                cx: 319.5,
                cy: 239.5,
                width: 640,
                height: 480,
            },
            pose: crate::geometry::Pose::LookAt {
                eye: eye.into(),
                target: p0.into(),
                up: [0.0, 0.0, 1.0],
            },
            depth_range_mm: [100.0, 10_000.0],
            noise: Default::default(),
        },
        workspace: Workspace {
            centre: p0.into(),
            scale: 0.3 * reach,
        },
    })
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

    /// Every pose, with its error (m), that inverse kinematics from the home pose and a fixed set
    /// of spread starts finds for a world point within `tol` metres, inside the limits and with
    /// the point in view, in the order of the starts (several starts may find the same pose).
    pub fn joint_solutions(&self, p: &Vector3<f64>, tol: f64) -> Vec<(Vec<f64>, f64)> {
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
            .collect()
    }

    /// Joints reaching a world point, from the home pose and a fixed set of spread starts: of
    /// [`Rig::joint_solutions`], the one of least error.
    pub fn joints_for_point(&self, p: &Vector3<f64>, tol: f64) -> Option<Vec<f64>> {
        self.joint_solutions(p, tol)
            .into_iter()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(q, _)| q)
    }

    /// Room left to the nearest joint limit, rad (negative outside them).
    pub fn limit_margin(&self, q: &[f64]) -> f64 {
        q.iter()
            .zip(self.arm.controlled_limits())
            .map(|(v, (lo, hi))| (v - lo).min(hi - v))
            .fold(f64::INFINITY, f64::min)
    }
}
