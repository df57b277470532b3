#![no_main]
//! The `.visor` dataset reader (what `visor train --dataset` reads).
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = visor_fuzz::as_file(data, "visor");
    if let Err(e) = visor_core::dataset::load(&path) {
        visor_fuzz::names_file(&e, &path);
    }
});
