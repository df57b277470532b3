//! Launchers of elementwise.wgsl.
use crate::context::Kernel;

const SRC: &str = include_str!("elementwise.wgsl");
const fn k(entry: &'static str, reads: u32, writes: u32) -> Kernel {
    Kernel {
        source: SRC,
        entry,
        reads,
        writes,
    }
}
pub const BIAS_ACT: Kernel = k("bias_act", 1, 1);
pub const ACT_BACKWARD: Kernel = k("act_backward", 1, 1);
pub const AXPBY: Kernel = k("axpby", 1, 1);
pub const COPY: Kernel = k("copy", 1, 1);
pub const FILL_CLAMP: Kernel = k("fill_clamp", 0, 1);
pub const TD_TARGET: Kernel = k("td_target", 2, 1);
pub const SCALE_BY_INV: Kernel = k("scale_by_inv", 1, 1);
pub const COPY_COLS: Kernel = k("copy_cols", 1, 1);
pub const GATHER_ROWS: Kernel = k("gather_rows", 2, 1);
pub const SQ_ERR_GRAD: Kernel = k("sq_err_grad", 2, 1);
pub const REDUCE_STACK: Kernel = k("reduce_stack", 1, 1);
pub const BIAS_GRAD: Kernel = k("bias_grad", 1, 1);
