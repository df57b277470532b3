#![no_main]
//! Policy files, through `policy_from_bytes`: what the wasm demo's "load your own policy" and
//! `load_policy` both call. A policy that loads must also act without panicking.
use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("input.safetensors");
    match visor_core::algo::policy_from_bytes(data, path) {
        Ok(p) => {
            let s = vec![100.0; p.state_dim()];
            let mut a = vec![0.0; p.action_dim()];
            let mut scratch = [Vec::new(), Vec::new()];
            p.act_into(&s, &mut a, &mut scratch);
            assert!(
                a.iter()
                    .all(|x| x.is_finite() && x.abs() <= p.action_bound as f64 * 1.0001)
            );
        }
        Err(e) => visor_fuzz::names_file(&e, path),
    }
});
