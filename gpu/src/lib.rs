//! visor-gpu: visor-core's tensor `Backend` on wgpu compute shaders (WGSL), so the same
//! MN-MD3+BC code trains on a GPU, on Mesa's lavapipe, or (later) on WebGPU.
//!
//! Every kernel's `.wgsl` sits beside the Rust that names it (`kernels/`); device creation,
//! caches and submission are in `context.rs`; the trait implementation is `backend.rs`.

mod backend;
mod context;
mod error;
mod kernels;

pub use backend::{GpuBackend, GpuBuf};
pub use error::GpuError;
