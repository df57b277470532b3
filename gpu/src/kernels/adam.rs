//! Launcher of adam.wgsl.
use crate::context::Kernel;

pub const ADAM: Kernel = Kernel {
    source: include_str!("adam.wgsl"),
    entry: "adam",
    reads: 1,
    writes: 3,
};
