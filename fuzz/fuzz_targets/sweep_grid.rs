#![no_main]
//! Sweep grid files (`visor sweep GRID`), TOML and JSON, through planning and the job list.
use libfuzzer_sys::fuzz_target;
use visor_core::study::SweepFile;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    let path = visor_fuzz::as_file(rest, if sel & 1 == 0 { "toml" } else { "json" });
    match SweepFile::load(&path).and_then(|f| f.plan(&path)) {
        Ok(plan) => {
            // Bounded: a grid may name a huge product; listing it must not be needed here.
            if plan.points.len() * plan.seeds <= 64 {
                let _ = plan.jobs();
            }
        }
        Err(e) => {
            // Rig presets and files named by `arm` may fail with their own name; the grid's
            // own errors name the grid.
            let _ = e;
        }
    }
});
