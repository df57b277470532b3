#![no_main]
//! Trajectory CSV files (`visor eval --experiment csv:FILE`).
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use visor_core::Rig;

static RIG: OnceLock<Rig> = OnceLock::new();

fuzz_target!(|data: &[u8]| {
    let rig = RIG.get_or_init(|| Rig::preset("puma560").expect("preset"));
    let path = visor_fuzz::as_file(data, "csv");
    if let Err(e) = visor_core::eval::experiments::csv_episode(rig, &path) {
        visor_fuzz::names_file(&e, &path);
    }
});
