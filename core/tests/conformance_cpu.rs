//! The conformance suite on the CPU backend's fast paths (AVX2 / AVX-512 kernels as far as this
//! CPU goes, one and two threads) against the reference CPU backend (plain loops).

use visor_core::algo::Algo;
use visor_core::tensor::{Cpu, Simd, conformance};

fn fast_backends() -> Vec<Cpu> {
    [Simd::Avx2, Simd::Avx512]
        .into_iter()
        .flat_map(|s| {
            [
                Cpu::with_threads(1).with_simd(s),
                Cpu::with_threads(2).with_simd(s),
            ]
        })
        .collect()
}

#[test]
fn cpu_fast_paths_pass_the_op_suite() {
    for mut be in fast_backends() {
        conformance::ops(&mut be).unwrap_or_else(|e| panic!("{:?}: {e}", be.simd()));
    }
}

/// Within 1e-4 of the largest weight after 10 steps: the SIMD kernels sum in another order and
/// Adam's square root and division differ by a few ulp, nothing more.
#[test]
fn cpu_fast_paths_train_like_the_reference() {
    for mut be in fast_backends() {
        for (algo, agents) in [(Algo::Mnmd3bc, 2), (Algo::Td3bc, 1)] {
            conformance::training(&mut be, algo, agents, 10, 1e-4)
                .unwrap_or_else(|e| panic!("{:?} {algo:?}: {e}", be.simd()));
        }
    }
}

#[test]
fn cpu_refuses_runs_past_its_memory() {
    let mut be = Cpu::new();
    conformance::limits(&mut be).unwrap();
}
