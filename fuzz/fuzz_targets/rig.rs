#![no_main]
//! Rig files, JSON and TOML (the first byte picks which), then building the rig from them.
use libfuzzer_sys::fuzz_target;
use visor_core::{Rig, RigSpec};

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    let path = visor_fuzz::as_file(rest, if sel & 1 == 0 { "json" } else { "toml" });
    match RigSpec::from_file(&path) {
        Ok(spec) => {
            if let Ok(rig) = Rig::from_spec(spec) {
                let q = rig.arm.home_controlled();
                let _ = rig.arm.tool_point(&q);
            }
        }
        Err(e) => visor_fuzz::names_file(&e, &path),
    }
});
