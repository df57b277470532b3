//! The positioning property every learned controller must have, whatever its recipe: on a
//! static, reachable target the error at the end of a run is never above the error at its start.
//! Checked on the bundled browser policies (the seed-0 policies of `visor reproduce`, trained
//! on the default recipe), on both rigs, over random starts and random targets spread over the
//! workspace the experiments use, far ones included.
//!
//! Regression: the policies before the error encoding moved *away* from far targets (the seed-0
//! puma560 policy ended `static-random` at an error of 1,616).

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use visor_core::Rig;
use visor_core::algo::load_policy;
use visor_core::camera::feature_distance as dist;
use visor_core::control::PolicyController;
use visor_core::env::EnvConfig;
use visor_core::eval::experiments::random_targets;
use visor_core::eval::{Episode, run_episode};

fn policy_file(arm: &str, algo: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../web/policies")
        .join(format!("{arm}_{algo}.safetensors"))
}

type Case = (Vec<f64>, [f64; 3], [f64; 3]);

fn static_episode(rig: &Rig, c: &Case) -> Episode {
    Episode {
        label: "static".into(),
        start_q: c.0.clone(),
        targets: vec![c.2; 60],
        target_points: vec![rig.camera.unproject(&c.2); 60],
    }
}

/// `runs` reachable (start joints, start features, target features) cases: both ends drawn
/// like `static-random`'s targets (visible away from the image border, within 0.15 m of the
/// workspace centre, where the arm works), the start placed by the rig's IK, and kept when
/// the target is reachable from there by servoing, i.e. calibrated IBVS ends within 5 px/mm
/// of it (in the joint limits some pairs are not: the arm would have to change posture).
fn cases(rig: &Rig, runs: usize, seed: u64) -> Vec<Case> {
    use visor_core::control::{Ibvs, IbvsConfig};
    let mut ibvs = Ibvs::new(rig.clone(), IbvsConfig::default());
    let starts = random_targets(rig, 2 * runs, seed).unwrap();
    let goals = random_targets(rig, 2 * runs, seed + 1000).unwrap();
    starts
        .iter()
        .zip(&goals)
        .filter_map(|(s, g)| Some((rig.joints_for_features(s, 1e-4)?, *s, *g)))
        .filter(|c| {
            let tr = run_episode(
                rig,
                &EnvConfig::default(),
                &mut ibvs,
                &static_episode(rig, c),
                0,
            )
            .unwrap();
            dist(tr.features.last().unwrap(), &c.2) < 5.0
        })
        .take(runs)
        .collect()
}

fn check(arm: &str, algo: &str, runs: usize, seed: u64) {
    let rig = Rig::preset(arm).unwrap();
    let pol = load_policy(&policy_file(arm, algo)).unwrap();
    let mut ctrl = PolicyController::new(pol);
    let mut worst = (0.0f64, String::new());
    let cs = cases(&rig, runs, seed);
    assert_eq!(cs.len(), runs, "not enough reachable cases");
    for (i, c) in cs.iter().enumerate() {
        let (start, goal) = (c.1, c.2);
        let ep = static_episode(&rig, c);
        let tr = run_episode(&rig, &EnvConfig::default(), &mut ctrl, &ep, 0).unwrap();
        let e0 = dist(&start, &goal);
        let e1 = dist(tr.features.last().unwrap(), &goal);
        let ratio = e1 / e0.max(1e-9);
        if ratio > worst.0 {
            worst = (
                ratio,
                format!("run {i}: start {start:?}, target {goal:?}: error {e0:.1} -> {e1:.1}"),
            );
        }
    }
    assert!(
        worst.0 <= 1.0,
        "{arm} {algo}: the error grew over a static run; worst {}",
        worst.1
    );
}

#[test]
fn puma560_policies_never_end_further_than_they_started() {
    check("puma560", "mnmd3bc", 40, 1);
    check("puma560", "td3bc", 40, 2);
}

#[test]
fn wpr1_policies_never_end_further_than_they_started() {
    check("wpr1", "mnmd3bc", 40, 3);
    check("wpr1", "td3bc", 40, 4);
}
