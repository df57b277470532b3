//! Serial chains of DH links or URDF joints: forward kinematics (paper eq. 2–3).

use nalgebra::{Matrix4, RealField, Rotation3, Translation3, Unit, Vector3};

use super::dh::DhLink;

/// What a URDF joint does with its variable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Motion {
    /// Rotation about the axis by `q` radians (URDF `revolute` and `continuous`).
    Revolute,
    /// Translation along the axis by `q` metres (URDF `prismatic`).
    Prismatic,
}

/// One movable joint of a URDF chain: `T_i = T_{i−1} · origin · motion(axis, q)`.
///
/// `origin` already holds the fixed joints between the previous movable joint and this one, so
/// a chain has exactly one entry per joint variable.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UrdfJoint<T: RealField> {
    pub origin: Matrix4<T>,
    /// Unit axis in the joint frame.
    pub axis: Vector3<T>,
    pub motion: Motion,
}

/// One joint of a chain, in either convention; DH links keep their closed form, so DH arms give
/// the same bits as before URDF chains existed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Joint<T: RealField> {
    Dh(DhLink<T>),
    Urdf(UrdfJoint<T>),
}

impl<T: RealField + Copy> Joint<T> {
    /// `T_i^{i−1}` for joint variable `q`.
    pub fn transform(&self, q: T) -> Matrix4<T> {
        match self {
            Joint::Dh(l) => l.transform(q),
            Joint::Urdf(j) => j.origin * j.motion_matrix(q),
        }
    }

    /// The joint's axis and a point on it in world coordinates, given the world-from-frame
    /// transform of the previous frame, and whether it slides: what the Jacobian needs.
    pub fn world_axis(&self, prev: &Matrix4<T>) -> (Vector3<T>, Vector3<T>, Motion) {
        match self {
            Joint::Dh(_) => (column(prev, 2), column(prev, 3), Motion::Revolute),
            Joint::Urdf(j) => {
                let f = prev * j.origin;
                let r = f.fixed_view::<3, 3>(0, 0);
                (r * j.axis, column(&f, 3), j.motion)
            }
        }
    }
}

impl<T: RealField + Copy> UrdfJoint<T> {
    fn motion_matrix(&self, q: T) -> Matrix4<T> {
        match self.motion {
            Motion::Revolute => {
                Rotation3::from_axis_angle(&Unit::new_unchecked(self.axis), q).to_homogeneous()
            }
            Motion::Prismatic => Translation3::from(self.axis * q).to_homogeneous(),
        }
    }
}

fn column<T: RealField + Copy>(m: &Matrix4<T>, c: usize) -> Vector3<T> {
    Vector3::new(m[(0, c)], m[(1, c)], m[(2, c)])
}

/// A serial chain with a base transform and a tool point offset.
#[derive(Clone, Debug, PartialEq)]
pub struct Chain<T: RealField> {
    pub joints: Vec<Joint<T>>,
    /// World-from-base transform (identity for the PUMA560, the mount on the body for the WPR1).
    pub base: Matrix4<T>,
    /// Tracked tool point in the flange (last joint's) frame.
    pub tool: Vector3<T>,
}

impl<T: RealField + Copy> Chain<T> {
    /// Number of joint variables.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// World-from-frame transforms of every frame `0..=n` (frame 0 is the base), eq. (2).
    pub fn frames(&self, q: &[T]) -> Vec<Matrix4<T>> {
        debug_assert_eq!(q.len(), self.joints.len());
        let mut out = Vec::with_capacity(self.joints.len() + 1);
        let mut t = self.base;
        out.push(t);
        for (joint, &qi) in self.joints.iter().zip(q) {
            t *= joint.transform(qi);
            out.push(t);
        }
        out
    }

    /// World-from-flange pose `T_n^0` (eq. 3).
    pub fn flange(&self, q: &[T]) -> Matrix4<T> {
        let mut t = self.base;
        for (joint, &qi) in self.joints.iter().zip(q) {
            t *= joint.transform(qi);
        }
        t
    }

    /// World position of the tool point.
    pub fn tool_point(&self, q: &[T]) -> Vector3<T> {
        transform_point(&self.flange(q), &self.tool)
    }
}

/// Applies a homogeneous transform to a point.
pub fn transform_point<T: RealField + Copy>(t: &Matrix4<T>, p: &Vector3<T>) -> Vector3<T> {
    let r = t.fixed_view::<3, 3>(0, 0);
    let tr = t.fixed_view::<3, 1>(0, 3);
    r * p + tr
}
