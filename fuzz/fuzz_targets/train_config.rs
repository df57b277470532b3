#![no_main]
//! Training config files (`visor train --config`), JSON and TOML (the first byte picks which).
use libfuzzer_sys::fuzz_target;
use visor_core::algo::TrainConfig;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    let path = visor_fuzz::as_file(rest, if sel & 1 == 0 { "json" } else { "toml" });
    match TrainConfig::from_file(&path, None) {
        Ok(cfg) => {
            let _ = cfg.validate();
        }
        Err(e) => visor_fuzz::names_file(&e, &path),
    }
});
