//! Position Jacobian of the tool point, geometric form.

use nalgebra::{DMatrix, RealField};

use super::chain::{Chain, Motion, transform_point};

impl<T: RealField + Copy> Chain<T> {
    /// `∂p/∂q` (3 × n) of the tool point: column i is `a_i × (p − o_i)` for a revolute joint with
    /// world axis `a_i` through `o_i`, and `a_i` for a prismatic one.
    ///
    /// The geometric form is exact (not a finite difference), which is what the calibrated IBVS
    /// baseline needs and what the tests compare finite differences against.
    pub fn position_jacobian(&self, q: &[T]) -> DMatrix<T> {
        let frames = self.frames(q);
        let p = transform_point(&frames[self.dof()], &self.tool);
        let mut j = DMatrix::zeros(3, self.dof());
        for (i, joint) in self.joints.iter().enumerate() {
            let (axis, o, motion) = joint.world_axis(&frames[i]);
            let col = match motion {
                Motion::Revolute => axis.cross(&(p - o)),
                Motion::Prismatic => axis,
            };
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&col);
        }
        j
    }
}
