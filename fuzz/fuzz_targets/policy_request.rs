#![no_main]
//! `visor serve-policy`'s request lines, from any client on the network: one JSON reply line,
//! an action within the bound or an error, never a panic.
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use visor_core::algo::{Policy, policy_from_bytes};
use visor_core::policy_server::{Mode, Session, handle_line};

static POLICY: OnceLock<Policy> = OnceLock::new();

fuzz_target!(|data: &[u8]| {
    let p = POLICY.get_or_init(|| {
        policy_from_bytes(
            include_bytes!("../corpus/policy/h8.safetensors"),
            std::path::Path::new("h8.safetensors"),
        )
        .unwrap()
    });
    // Both modes: the bare policy, and the per-connection controller (`--controller`).
    let mode = if data.len() % 2 == 0 {
        Mode::Policy
    } else {
        Mode::Controller
    };
    let mut session = Session::with_mode(p, mode);
    let reply = handle_line(p, data, &mut session);
    assert!(!reply.contains('\n'));
    let v: serde_json::Value = serde_json::from_str(&reply).unwrap();
    if let Some(a) = v.get("action") {
        for x in a.as_array().unwrap() {
            assert!(x.as_f64().unwrap().abs() <= p.action_bound as f64 * 1.0001);
        }
    } else {
        assert!(
            v.get("error").is_some()
                || v.get("actions").is_some()
                || v.get("arm").is_some()
                || v.get("reset").is_some()
        );
    }
});
