//! The conformance suite on the CPU backend itself (the reference every other backend meets).

use visor_core::algo::Algo;
use visor_core::tensor::{Cpu, conformance};

#[test]
fn cpu_passes_the_op_suite() {
    conformance::ops(&mut Cpu::new()).unwrap();
}

#[test]
fn cpu_training_matches_itself() {
    conformance::training(&mut Cpu::new(), Algo::Mnmd3bc, 2, 10, 0.0).unwrap();
}
