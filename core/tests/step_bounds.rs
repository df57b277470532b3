//! Properties of the step a controller commands: whatever the state (random, far targets,
//! targets behind the camera or out of the image, NaN from a lost feature), whatever a policy's
//! weights, no controller wrapped in `Bounded` commands a step outside the action bound or the
//! joint limits; and a policy file holding NaN or Inf is refused at load.

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use visor_core::Rig;
use visor_core::algo::{load_policy, policy_to_bytes};
use visor_core::control::{
    Bounded, Controller, Ibvs, IbvsConfig, Mfac, MfacConfig, PolicyController, StepLimits, Zero,
};
use visor_core::tensor::rng;

fn bundled(arm: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../web/policies")
        .join(format!("{arm}_mnmd3bc.safetensors"))
}

/// A uniform draw in [lo, hi) from stream position `i` of `key`.
fn uni(key: u32, i: &mut u32, lo: f64, hi: f64) -> f64 {
    *i += 1;
    lo + (hi - lo) * rng::unit(rng::words(key, *i).0) as f64
}

/// Adversarial states for `rig`: kind k of 6 (random; far target; behind the camera; out of the
/// image; NaN features; joints outside their limits).
fn state(rig: &Rig, key: u32, i: &mut u32, kind: usize) -> Vec<f64> {
    let lim = rig.arm.controlled_limits();
    let mut s: Vec<f64> = (0..6).map(|_| uni(key, i, 0.0, 1000.0)).collect();
    s.extend(lim.iter().map(|&(lo, hi)| uni(key, i, lo, hi)));
    match kind {
        1 => s[3..6].iter_mut().for_each(|v| *v *= 1e6),
        2 => s[5] = -uni(key, i, 1.0, 5000.0),
        3 => {
            s[3] = -uni(key, i, 1e3, 1e5);
            s[4] = uni(key, i, 1e3, 1e5);
        }
        4 => {
            s[0] = f64::NAN;
            s[2] = f64::INFINITY;
        }
        5 => s[6..].iter_mut().zip(&lim).for_each(|(q, &(lo, hi))| {
            *q = if uni(key, i, 0.0, 1.0) < 0.5 {
                lo - 0.3
            } else {
                hi + 0.3
            }
        }),
        _ => {}
    }
    s
}

fn controllers(rig: &Rig, bound: f64, key: u32) -> Vec<Box<dyn Controller>> {
    let limits = StepLimits::new(bound, rig.arm.controlled_limits());
    let n = rig.arm.n();
    let mut out: Vec<Box<dyn Controller>> = vec![
        Box::new(Bounded::new(
            Mfac::new(MfacConfig::default(), n),
            limits.clone(),
        )),
        Box::new(Bounded::new(
            Ibvs::new(rig.clone(), IbvsConfig::default()),
            limits.clone(),
        )),
        Box::new(Bounded::new(Zero, limits.clone())),
    ];
    // The bundled policy, and the same network with random weights ten to a thousand times
    // its scale (saturated, far outside anything training produces).
    let base = load_policy(&bundled(&rig.arm.spec().name)).unwrap();
    out.push(Box::new(Bounded::new(
        PolicyController::new(base.clone()),
        limits.clone(),
    )));
    let mut i = 0;
    for scale in [10.0, 1000.0] {
        let mut p = base.clone();
        for l in &mut p.layers {
            for w in l.weight.iter_mut().chain(l.bias.iter_mut()) {
                *w = uni(key, &mut i, -scale, scale) as f32;
            }
        }
        out.push(Box::new(Bounded::new(
            PolicyController::new(p),
            limits.clone(),
        )));
    }
    out
}

#[test]
fn no_controller_steps_outside_the_bound_or_the_joint_limits() {
    for arm in ["puma560", "wpr1"] {
        let rig = Rig::preset(arm).unwrap();
        let bound = 0.05;
        let lim = rig.arm.controlled_limits();
        let key = rng::pcg(arm.len() as u32 * 7919);
        let mut i = 0;
        for (c, mut ctrl) in controllers(&rig, bound, key).into_iter().enumerate() {
            let mut dq = vec![0.0; rig.arm.n()];
            for t in 0..600 {
                let kind = t % 6;
                let s = state(&rig, key, &mut i, kind);
                ctrl.act(&s, &mut dq);
                for (j, (&d, &(lo, hi))) in dq.iter().zip(&lim).enumerate() {
                    let q = s[6 + j];
                    assert!(d.is_finite(), "{arm} controller {c} kind {kind}: step {d}");
                    assert!(
                        d.abs() <= bound,
                        "{arm} controller {c} kind {kind}: |{d}| > {bound}"
                    );
                    if (lo..=hi).contains(&q) {
                        assert!(
                            (lo - 1e-12..=hi + 1e-12).contains(&(q + d)),
                            "{arm} controller {c} kind {kind}: {q} + {d} outside [{lo}, {hi}]"
                        );
                    } else {
                        // Outside its limits a joint may only move back toward them.
                        assert!(
                            (q < lo && d >= 0.0) || (q > hi && d <= 0.0),
                            "{arm} controller {c}: joint at {q} outside [{lo}, {hi}] stepped {d}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn a_policy_file_with_nan_or_inf_weights_is_refused() {
    let d = std::env::temp_dir().join(format!("visor-nan-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let base = load_policy(&bundled("puma560")).unwrap();
    for (bad, what) in [
        (f32::NAN, "nan"),
        (f32::INFINITY, "inf"),
        (f32::NEG_INFINITY, "-inf"),
    ] {
        // Written as a file the way another program would (our writer refuses such weights).
        let bytes = policy_to_bytes(&base).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let h: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
        let at = h["actor.2.weight"]["data_offsets"][0].as_u64().unwrap() as usize + 8 + n + 4 * 5;
        let mut bytes = bytes;
        bytes[at..at + 4].copy_from_slice(&bad.to_le_bytes());
        let path = d.join(format!("{what}.safetensors"));
        std::fs::write(&path, &bytes).unwrap();
        let err = load_policy(&path).unwrap_err().to_string();
        assert!(err.contains(&format!("{what}.safetensors")), "{err}");
        assert!(
            err.contains("NaN or Inf") && err.contains("actor.2.weight"),
            "{err}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// The vectorising forward pass (controllers, `visor serve-policy`) gives `Policy::act_into`'s
/// bits (`visor act`, the ONNX test's reference), on the bundled policies and random states.
#[test]
fn the_fast_actor_gives_act_intos_bits() {
    for arm in ["puma560", "wpr1"] {
        let rig = Rig::preset(arm).unwrap();
        let p = load_policy(&bundled(arm)).unwrap();
        let mut fast = visor_core::algo::FastActor::new(&p);
        let key = rng::pcg(31 + arm.len() as u32);
        let mut i = 0;
        for k in 0..200 {
            let s = state(&rig, key, &mut i, k % 2);
            let (mut a, mut b) = (vec![0.0; p.action_dim()], vec![0.0; p.action_dim()]);
            p.act_into(&s, &mut a, &mut [Vec::new(), Vec::new()]);
            fast.act(&p, &s, &mut b, 1.0);
            assert_eq!(a, b, "{arm}, state {s:?}");
        }
    }
}
