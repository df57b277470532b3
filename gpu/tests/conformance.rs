//! The conformance suite on wgpu (lavapipe in CI). Without an adapter the tests say so and
//! pass, except under `CI=true`, where a missing adapter is a failure.

use visor_core::algo::Algo;
use visor_core::tensor::{Backend, conformance};
use visor_gpu::GpuBackend;

fn backend() -> Option<GpuBackend> {
    match GpuBackend::new() {
        Ok(b) => {
            eprintln!("GPU adapter: {}", b.adapter());
            Some(b)
        }
        Err(e) => {
            assert!(
                std::env::var("CI").map_or(true, |v| v != "true"),
                "CI=true but no GPU adapter: {e}"
            );
            eprintln!("skipping GPU conformance: {e}");
            None
        }
    }
}

#[test]
fn gpu_ops_match_the_cpu() {
    if let Some(mut be) = backend() {
        conformance::ops(&mut be).unwrap();
    }
}

#[test]
fn gpu_training_steps_stay_close_to_the_cpu() {
    if let Some(mut be) = backend() {
        conformance::training(&mut be, Algo::Mnmd3bc, 1, 10, 2e-3).unwrap();
        conformance::training(&mut be, Algo::Td3bc, 2, 10, 2e-3).unwrap();
    }
}

#[test]
fn gpu_refuses_runs_past_its_buffer_limit() {
    if let Some(mut be) = backend() {
        assert!(
            be.max_buffer_len().is_some(),
            "wgpu reports its buffer limits"
        );
        conformance::limits(&mut be).unwrap();
    }
}
