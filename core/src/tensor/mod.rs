//! Tensors: the `Backend` trait, its CPU implementation, a profiling wrapper for any backend and
//! the shared random generator.

mod backend;
pub mod conformance;
pub mod cpu;
pub mod profile;
pub mod rng;

pub use backend::{Act, AdamStep, Backend, MatMul, SplitTimes, StackReduce};
pub use cpu::{Cpu, CpuBuf, Simd, SplitStats, peak_gflops, stream_gbps};
pub use profile::{OpShare, OpTime, Profiled, SplitShare, StepProfile};
