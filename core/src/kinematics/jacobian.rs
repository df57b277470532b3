//! Position Jacobian of the tool point, geometric form.

use nalgebra::{DMatrix, RealField, Vector3};

use super::dh::{Chain, transform_point};

impl<T: RealField + Copy> Chain<T> {
    /// `∂p/∂q` (3 × n) of the tool point for revolute joints: column i is `z_{i-1} × (p − o_{i-1})`.
    ///
    /// The geometric form is exact (not a finite difference), which is what the calibrated IBVS
    /// baseline needs and what the tests compare finite differences against.
    pub fn position_jacobian(&self, q: &[T]) -> DMatrix<T> {
        let frames = self.frames(q);
        let p = transform_point(&frames[self.dof()], &self.tool);
        let mut j = DMatrix::zeros(3, self.dof());
        for i in 0..self.dof() {
            let f = &frames[i];
            let z = Vector3::new(f[(0, 2)], f[(1, 2)], f[(2, 2)]);
            let o = Vector3::new(f[(0, 3)], f[(1, 3)], f[(2, 3)]);
            let col = z.cross(&(p - o));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&col);
        }
        j
    }
}
