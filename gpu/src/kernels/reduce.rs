//! Launcher of reduce.wgsl.
use crate::context::Kernel;

pub const REDUCE_GROUPS: Kernel = Kernel {
    source: include_str!("reduce.wgsl"),
    entry: "reduce_groups",
    reads: 2,
    writes: 1,
};
