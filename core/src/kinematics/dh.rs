//! Standard Denavit–Hartenberg links (paper eq. 1).

use nalgebra::{Matrix4, RealField};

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
