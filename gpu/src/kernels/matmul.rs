//! Launcher of matmul.wgsl.
use crate::context::Kernel;

pub const MATMUL: Kernel = Kernel {
    source: include_str!("matmul.wgsl"),
    entry: "matmul",
    reads: 2,
    writes: 1,
};
