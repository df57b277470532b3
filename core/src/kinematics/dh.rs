//! Standard Denavit–Hartenberg links and serial chains (paper eq. 1–3).

use nalgebra::{Matrix4, RealField, Vector3};

/// One revolute link in standard DH convention.
///
/// `theta_offset` is added to the joint variable, as the Robotics Toolbox's `offset`, so that a
/// preset can put its zero pose where the manufacturer does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DhLink<T> {
    pub d: T,
    pub a: T,
    pub alpha: T,
    pub theta_offset: T,
}

impl<T: RealField + Copy> DhLink<T> {
    /// The homogeneous transform `T_i^{i-1}` of eq. (1) for joint angle `theta`.
    ///
    /// # Example
    /// ```
    /// use visor_core::kinematics::DhLink;
    /// let link = DhLink { d: 0.0, a: 1.0, alpha: 0.0, theta_offset: 0.0 };
    /// let t = link.transform(std::f64::consts::FRAC_PI_2);
    /// assert!((t[(1, 3)] - 1.0).abs() < 1e-12); // a rotated onto y
    /// ```
    pub fn transform(&self, theta: T) -> Matrix4<T> {
        let th = theta + self.theta_offset;
        let (st, ct) = (th.sin(), th.cos());
        let (sa, ca) = (self.alpha.sin(), self.alpha.cos());
        let z = T::zero();
        let o = T::one();
        Matrix4::new(
            ct,
            -st * ca,
            st * sa,
            self.a * ct, //
            st,
            ct * ca,
            -ct * sa,
            self.a * st, //
            z,
            sa,
            ca,
            self.d, //
            z,
            z,
            z,
            o,
        )
    }
}

/// A serial chain of revolute DH links with a base transform and a tool point offset.
#[derive(Clone, Debug, PartialEq)]
pub struct Chain<T: RealField> {
    pub links: Vec<DhLink<T>>,
    /// World-from-base transform (identity for the PUMA560, the mount on the body for the WPR1).
    pub base: Matrix4<T>,
    /// Tracked tool point in the flange (last link) frame.
    pub tool: Vector3<T>,
}

impl<T: RealField + Copy> Chain<T> {
    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.links.len()
    }

    /// World-from-frame transforms of every frame `0..=n` (frame 0 is the base), eq. (2).
    pub fn frames(&self, q: &[T]) -> Vec<Matrix4<T>> {
        debug_assert_eq!(q.len(), self.links.len());
        let mut out = Vec::with_capacity(self.links.len() + 1);
        let mut t = self.base;
        out.push(t);
        for (link, &qi) in self.links.iter().zip(q) {
            t *= link.transform(qi);
            out.push(t);
        }
        out
    }

    /// World-from-flange pose `T_n^0` (eq. 3).
    pub fn flange(&self, q: &[T]) -> Matrix4<T> {
        let mut t = self.base;
        for (link, &qi) in self.links.iter().zip(q) {
            t *= link.transform(qi);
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
