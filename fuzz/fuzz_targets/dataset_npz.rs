#![no_main]
//! The `.npz` dataset reader (zip of .npy arrays, as numpy writes them).
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = visor_fuzz::as_file(data, "npz");
    if let Err(e) = visor_core::dataset::load(&path) {
        visor_fuzz::names_file(&e, &path);
    }
});
