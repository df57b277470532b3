//! The WGSL kernels, each module beside the Rust that names its entry points.

pub mod adam;
pub mod elementwise;
pub mod matmul;
pub mod reduce;
pub mod rng;

/// Workgroups for a 1-D launch of `len` invocations of 256 (wrapping into y past 65,535).
pub fn groups_1d(len: usize) -> [u32; 3] {
    let wg = len.div_ceil(256).max(1);
    let x = wg.min(65_535);
    [x as u32, wg.div_ceil(x) as u32, 1]
}
