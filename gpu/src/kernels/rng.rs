//! Launchers of rng.wgsl.
use crate::context::Kernel;

pub const FILL_FLOAT: Kernel = Kernel {
    source: include_str!("rng.wgsl"),
    entry: "fill_float",
    reads: 0,
    writes: 1,
};
pub const FILL_INDEX: Kernel = Kernel {
    source: include_str!("rng.wgsl"),
    entry: "fill_index",
    reads: 0,
    writes: 1,
};
