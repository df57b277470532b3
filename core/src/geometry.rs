//! Rigid poses as they appear in config files.

use nalgebra::{Matrix4, Rotation3, Translation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A world-from-frame pose, written in whichever way is natural for the user.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Pose {
    /// A full homogeneous matrix, row-major (the bottom row must be 0 0 0 1).
    Matrix([[f64; 4]; 4]),
    /// Translation plus roll, pitch, yaw in degrees; the composition is given in [`Pose::matrix`].
    TranslationRpy { xyz: [f64; 3], rpy_deg: [f64; 3] },
    /// A camera-style pose: the frame's +z points from `eye` to `target`, +y as close to `-up`
    /// as possible (image v grows downward), +x completes a right-handed frame.
    LookAt {
        eye: [f64; 3],
        target: [f64; 3],
        up: [f64; 3],
    },
}

impl Default for Pose {
    fn default() -> Self {
        Pose::TranslationRpy {
            xyz: [0.0; 3],
            rpy_deg: [0.0; 3],
        }
    }
}

impl Pose {
    /// The homogeneous world-from-frame matrix.
    ///
    /// `TranslationRpy` is `trans(xyz) · Rz(yaw) · Ry(pitch) · Rx(roll)` with
    /// `rpy_deg = [roll, pitch, yaw]`, the usual robotics convention.
    pub fn matrix(&self) -> Result<Matrix4<f64>> {
        match self {
            Pose::Matrix(rows) => {
                let m = Matrix4::from_fn(|r, c| rows[r][c]);
                let bottom_ok = (m[(3, 0)].abs() + m[(3, 1)].abs() + m[(3, 2)].abs()) < 1e-9
                    && (m[(3, 3)] - 1.0).abs() < 1e-9;
                let r = m.fixed_view::<3, 3>(0, 0).into_owned();
                let ortho = (r.transpose() * r - nalgebra::Matrix3::identity()).amax() < 1e-3
                    && (r.determinant() - 1.0).abs() < 1e-3;
                if !bottom_ok || !ortho || m.iter().any(|v| !v.is_finite()) {
                    return Err(Error::config(
                        "pose.matrix",
                        "not a rigid transform (rotation must be orthonormal, bottom row 0 0 0 1)",
                    ));
                }
                Ok(m)
            }
            Pose::TranslationRpy { xyz, rpy_deg } => {
                let rot = Rotation3::from_euler_angles(
                    rpy_deg[0].to_radians(),
                    rpy_deg[1].to_radians(),
                    rpy_deg[2].to_radians(),
                );
                Ok(Translation3::from(Vector3::from(*xyz)).to_homogeneous() * rot.to_homogeneous())
            }
            Pose::LookAt { eye, target, up } => {
                let eye = Vector3::from(*eye);
                let z = Vector3::from(*target) - eye;
                let up = Vector3::from(*up);
                if z.norm() < 1e-9 || z.cross(&up).norm() < 1e-9 * z.norm() * up.norm().max(1.0) {
                    return Err(Error::config(
                        "pose.look_at",
                        "eye and target must differ and `up` must not be parallel to the view",
                    ));
                }
                let z = z.normalize();
                let x = (-up).cross(&z).normalize();
                let y = z.cross(&x);
                let mut m = Matrix4::identity();
                for r in 0..3 {
                    m[(r, 0)] = x[r];
                    m[(r, 1)] = y[r];
                    m[(r, 2)] = z[r];
                    m[(r, 3)] = eye[r];
                }
                Ok(m)
            }
        }
    }
}
