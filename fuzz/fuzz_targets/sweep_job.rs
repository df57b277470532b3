#![no_main]
//! Sweep job files (`visor sweep --job FILE`: what a cluster task runs).
use libfuzzer_sys::fuzz_target;
use visor_core::study::SweepJob;

fuzz_target!(|data: &[u8]| {
    let path = visor_fuzz::as_file(data, "json");
    if let Err(e) = SweepJob::load(&path) {
        visor_fuzz::names_file(&e, &path);
    }
});
