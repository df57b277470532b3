//! An arm: a DH or URDF chain plus joint limits, the controlled subset of joints and a home pose.
//!
//! Everything the controllers and the dataset see is in *controlled* joint coordinates
//! (`q_c`, length `n`); the remaining joints are held at the home pose, as the paper holds the
//! PUMA560's wrist still and controls joints 1–3 only.

use nalgebra::{DMatrix, DVector, Matrix4, Vector3};
use serde::{Deserialize, Serialize};

use super::chain::{Chain, Joint, Motion, UrdfJoint};
use super::dh::DhLink;
use crate::error::{Error, Result};
use crate::geometry::Pose;

/// One DH row as written in a config file (angles in degrees, lengths in metres).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DhRow {
    pub d: f64,
    pub a: f64,
    pub alpha_deg: f64,
    #[serde(default)]
    pub offset_deg: f64,
    pub min_deg: f64,
    pub max_deg: f64,
}

/// How a URDF joint moves, as written in a resolved arm spec.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JointKind {
    Revolute,
    Prismatic,
}

/// One movable joint of a URDF chain, resolved from the URDF (see `kinematics::urdf`): the
/// parent-from-joint transform with every fixed joint before it folded in, the axis, the limits.
///
/// An arm spec built from a URDF holds these rows, not the URDF's path, so datasets, checkpoints
/// and policies stay self-contained: the robot they were made for is in the file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointRow {
    /// The URDF joint's name.
    pub name: String,
    pub kind: JointKind,
    /// Row-major homogeneous parent-from-joint transform (metres).
    pub origin: [[f64; 4]; 4],
    /// Joint axis in the joint frame (normalised on load).
    pub axis: [f64; 3],
    /// Lower and upper limit: radians (revolute) or metres (prismatic), as in URDF.
    pub lower: f64,
    pub upper: f64,
}

/// A serialisable arm description: what a user writes to bring their own arm.
///
/// The chain is either `links` (standard DH rows) or `joints` (URDF joints, written by
/// `kinematics::urdf`), never both.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmSpec {
    pub name: String,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub links: Vec<DhRow>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub joints: Vec<JointRow>,
    /// Indices (0-based) of the joints the controller moves; the others stay at `home_deg`.
    pub controlled: Vec<usize>,
    /// Full joint vector of the home pose; fixed joints are held here. Degrees for revolute
    /// joints, millimetres for prismatic ones.
    pub home_deg: Vec<f64>,
    /// Tool point in the flange frame (metres).
    #[serde(default)]
    pub tool: [f64; 3],
    /// World-from-base pose.
    #[serde(default)]
    pub base: Pose,
}

/// A validated arm.
#[derive(Clone, Debug)]
pub struct Arm {
    pub name: String,
    pub chain: Chain<f64>,
    /// Limits of every joint, radians.
    pub limits: Vec<(f64, f64)>,
    pub controlled: Vec<usize>,
    /// Full home pose, radians.
    pub home: Vec<f64>,
    spec: ArmSpec,
}

impl Arm {
    /// Validates a spec: non-empty chain, ordered limits, home within limits, distinct controlled
    /// indices in range.
    pub fn from_spec(spec: ArmSpec) -> Result<Self> {
        if !spec.links.is_empty() && !spec.joints.is_empty() {
            return Err(Error::config(
                "arm",
                "give either `links` (DH) or `joints` (URDF), not both",
            ));
        }
        let (joints, limits) = if spec.joints.is_empty() {
            dh_joints(&spec.links)?
        } else {
            urdf_joints(&spec.joints)?
        };
        let n = joints.len();
        if n == 0 {
            return Err(Error::config("links", "an arm needs at least one link"));
        }
        if spec.home_deg.len() != n {
            return Err(Error::ShapeMismatch {
                what: "home_deg".into(),
                expected: n,
                got: spec.home_deg.len(),
            });
        }
        if spec.controlled.is_empty() {
            return Err(Error::config(
                "controlled",
                "at least one joint must be controlled",
            ));
        }
        let mut seen = vec![false; n];
        for &c in &spec.controlled {
            if c >= n {
                return Err(Error::config(
                    "controlled",
                    format!("joint index {c} does not exist (the arm has {n} joints, 0-based)"),
                ));
            }
            if std::mem::replace(&mut seen[c], true) {
                return Err(Error::config(
                    "controlled",
                    format!("joint {c} listed twice"),
                ));
            }
        }
        let home: Vec<f64> = spec
            .home_deg
            .iter()
            .zip(&joints)
            .map(|(&h, j)| match j {
                Joint::Urdf(UrdfJoint {
                    motion: Motion::Prismatic,
                    ..
                }) => h / 1000.0,
                _ => h.to_radians(),
            })
            .collect();
        for (j, (&h, &(lo, hi))) in home.iter().zip(&limits).enumerate() {
            if !(h >= lo && h <= hi) {
                return Err(Error::OutOfLimit {
                    joint: j,
                    value: h,
                    min: lo,
                    max: hi,
                });
            }
        }
        if spec.tool.iter().any(|v| !v.is_finite()) {
            return Err(Error::config("tool", "values must be finite"));
        }
        let chain = Chain {
            joints,
            base: spec.base.matrix()?,
            tool: Vector3::from(spec.tool),
        };
        Ok(Arm {
            name: spec.name.clone(),
            chain,
            limits,
            controlled: spec.controlled.clone(),
            home,
            spec,
        })
    }

    /// The spec this arm was built from (written into dataset and checkpoint metadata).
    pub fn spec(&self) -> &ArmSpec {
        &self.spec
    }

    /// Number of controlled joints `n`.
    pub fn n(&self) -> usize {
        self.controlled.len()
    }

    /// Limits of the controlled joints.
    pub fn controlled_limits(&self) -> Vec<(f64, f64)> {
        self.controlled.iter().map(|&j| self.limits[j]).collect()
    }

    /// Controlled joints of the home pose.
    pub fn home_controlled(&self) -> Vec<f64> {
        self.controlled.iter().map(|&j| self.home[j]).collect()
    }

    /// Expands controlled joints to the full joint vector (fixed joints at home).
    pub fn full_q(&self, qc: &[f64]) -> Vec<f64> {
        let mut q = self.home.clone();
        for (&j, &v) in self.controlled.iter().zip(qc) {
            q[j] = v;
        }
        q
    }

    /// Checks the length and the limits of a controlled joint vector.
    pub fn check(&self, qc: &[f64]) -> Result<()> {
        if qc.len() != self.n() {
            return Err(Error::ShapeMismatch {
                what: format!("joint vector of arm `{}`", self.name),
                expected: self.n(),
                got: qc.len(),
            });
        }
        for (&j, &v) in self.controlled.iter().zip(qc) {
            let (lo, hi) = self.limits[j];
            if !v.is_finite() || v < lo || v > hi {
                return Err(Error::OutOfLimit {
                    joint: j,
                    value: v,
                    min: lo,
                    max: hi,
                });
            }
        }
        Ok(())
    }

    /// Clamps controlled joints into their limits, in place.
    pub fn clamp(&self, qc: &mut [f64]) {
        for (&j, v) in self.controlled.iter().zip(qc.iter_mut()) {
            let (lo, hi) = self.limits[j];
            *v = v.clamp(lo, hi);
        }
    }

    /// World-from-flange pose for controlled joints.
    pub fn flange_pose(&self, qc: &[f64]) -> Matrix4<f64> {
        self.chain.flange(&self.full_q(qc))
    }

    /// World position of the tool point for controlled joints.
    pub fn tool_point(&self, qc: &[f64]) -> Vector3<f64> {
        self.chain.tool_point(&self.full_q(qc))
    }

    /// `∂p/∂q_c` (3 × n): the geometric Jacobian restricted to the controlled joints.
    pub fn jacobian(&self, qc: &[f64]) -> DMatrix<f64> {
        let full = self.chain.position_jacobian(&self.full_q(qc));
        DMatrix::from_fn(3, self.n(), |r, c| full[(r, self.controlled[c])])
    }

    /// Position inverse kinematics by damped least squares from `q0`, clamped to the limits.
    ///
    /// Returns the joints and the residual distance (m). Used to place experiments' start poses
    /// and to check that targets are reachable; never by the uncalibrated controllers.
    pub fn ik_position(&self, target: &Vector3<f64>, q0: &[f64], iters: usize) -> (Vec<f64>, f64) {
        let mut q = q0.to_vec();
        self.clamp(&mut q);
        let damping = 1e-3;
        let mut err = f64::INFINITY;
        for _ in 0..iters {
            let e = target - self.tool_point(&q);
            err = e.norm();
            if err < 1e-7 {
                break;
            }
            let j = self.jacobian(&q);
            let jjt = &j * j.transpose() + DMatrix::identity(3, 3) * damping;
            let Some(inv) = jjt.try_inverse() else { break };
            let dq: DVector<f64> = j.transpose() * inv * DVector::from_column_slice(e.as_slice());
            let scale = (0.2 / dq.amax()).min(1.0);
            for (qi, d) in q.iter_mut().zip(dq.iter()) {
                *qi += d * scale;
            }
            self.clamp(&mut q);
        }
        let err_final = (target - self.tool_point(&q)).norm();
        (q, err_final.min(err))
    }
}

type Joints = (Vec<Joint<f64>>, Vec<(f64, f64)>);

/// DH rows to joints and limits (radians).
fn dh_joints(rows: &[DhRow]) -> Result<Joints> {
    let mut joints = Vec::with_capacity(rows.len());
    let mut limits = Vec::with_capacity(rows.len());
    for (i, row) in rows.iter().enumerate() {
        let vals = [
            row.d,
            row.a,
            row.alpha_deg,
            row.offset_deg,
            row.min_deg,
            row.max_deg,
        ];
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(Error::config(
                format!("links[{i}]"),
                "values must be finite",
            ));
        }
        if row.min_deg >= row.max_deg {
            return Err(Error::config(
                format!("links[{i}]"),
                format!(
                    "min_deg {} must be below max_deg {}",
                    row.min_deg, row.max_deg
                ),
            ));
        }
        limits.push((row.min_deg.to_radians(), row.max_deg.to_radians()));
        joints.push(Joint::Dh(DhLink {
            d: row.d,
            a: row.a,
            alpha: row.alpha_deg.to_radians(),
            theta_offset: row.offset_deg.to_radians(),
        }));
    }
    Ok((joints, limits))
}

/// URDF joint rows to joints and limits, checking that every transform is rigid.
fn urdf_joints(rows: &[JointRow]) -> Result<Joints> {
    let mut joints = Vec::with_capacity(rows.len());
    let mut limits = Vec::with_capacity(rows.len());
    for (i, row) in rows.iter().enumerate() {
        let at = || format!("joints[{i}] (`{}`)", row.name);
        let origin = crate::geometry::Pose::Matrix(row.origin)
            .matrix()
            .map_err(|e| Error::config(at(), format!("origin: {e}")))?;
        let axis = Vector3::from(row.axis);
        if !axis.iter().all(|v| v.is_finite()) || axis.norm() < 1e-9 {
            return Err(Error::config(at(), "axis must be finite and non-zero"));
        }
        if !(row.lower.is_finite() && row.upper.is_finite() && row.lower < row.upper) {
            return Err(Error::config(
                at(),
                format!(
                    "limits must be finite with lower < upper, got {} .. {}",
                    row.lower, row.upper
                ),
            ));
        }
        limits.push((row.lower, row.upper));
        joints.push(Joint::Urdf(UrdfJoint {
            origin,
            axis: axis.normalize(),
            motion: match row.kind {
                JointKind::Revolute => Motion::Revolute,
                JointKind::Prismatic => Motion::Prismatic,
            },
        }));
    }
    Ok((joints, limits))
}
