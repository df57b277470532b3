//! Forward kinematics against the Robotics Toolbox, Jacobians against finite differences.

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use std::f64::consts::{FRAC_PI_4, PI};

use proptest::prelude::*;
use visor_core::Rig;
use visor_core::kinematics::{Arm, ArmSpec, presets};

fn puma() -> Arm {
    Arm::from_spec(presets::puma560()).unwrap()
}

#[test]
fn puma560_zero_pose_matches_robotics_toolbox() {
    let arm = puma();
    let p = arm.chain.tool_point(&[0.0; 6]);
    assert!(
        (p - nalgebra::Vector3::new(0.4521, -0.15005, 0.4318)).norm() < 1e-9,
        "{p}"
    );
}

#[test]
fn puma560_bent_pose_matches_robotics_toolbox() {
    let arm = puma();
    let t = arm
        .chain
        .flange(&[0.0, FRAC_PI_4, -PI, 0.0, FRAC_PI_4, 0.0]);
    let r = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]];
    for i in 0..3 {
        for j in 0..3 {
            assert!(
                (t[(i, j)] - r[i][j]).abs() < 1e-9,
                "R[{i}][{j}] = {}",
                t[(i, j)]
            );
        }
    }
    let p = [0.596303, -0.15005, -0.014354];
    for i in 0..3 {
        assert!((t[(i, 3)] - p[i]).abs() < 1e-6, "p[{i}] = {}", t[(i, 3)]);
    }
}

#[test]
fn controlled_joints_expand_around_the_home_pose() {
    let mut spec = presets::puma560();
    spec.home_deg[4] = 30.0;
    let arm = Arm::from_spec(spec).unwrap();
    let full = arm.full_q(&[0.1, 0.2, 0.3]);
    assert_eq!(full.len(), 6);
    assert_eq!(&full[..3], &[0.1, 0.2, 0.3]);
    assert!((full[4] - 30f64.to_radians()).abs() < 1e-12);
}

#[test]
fn limits_are_checked_with_a_named_joint() {
    let arm = puma();
    let err = arm.check(&[0.0, 4.0, 0.0]).unwrap_err().to_string();
    assert!(
        err.contains("joint 1") && err.contains("outside its limits"),
        "{err}"
    );
    let err = arm.check(&[0.0, 0.0]).unwrap_err().to_string();
    assert!(err.contains("expected 3 values, got 2"), "{err}");
}

#[test]
fn bad_arm_specs_are_rejected() {
    let mut s = presets::puma560();
    s.controlled = vec![0, 7];
    assert!(
        Arm::from_spec(s)
            .unwrap_err()
            .to_string()
            .contains("does not exist")
    );
    let mut s = presets::puma560();
    s.links[0].min_deg = 200.0;
    assert!(
        Arm::from_spec(s)
            .unwrap_err()
            .to_string()
            .contains("must be below")
    );
    let mut s = presets::puma560();
    s.home_deg.pop();
    assert!(Arm::from_spec(s).is_err());
}

#[test]
fn arm_spec_round_trips_through_toml_and_json() {
    let spec = presets::wpr1();
    let toml_text = toml::to_string(&spec).unwrap();
    let back: ArmSpec = toml::from_str(&toml_text).unwrap();
    assert_eq!(back, spec);
    let json = serde_json::to_string(&spec).unwrap();
    assert_eq!(serde_json::from_str::<ArmSpec>(&json).unwrap(), spec);
}

fn fd_jacobian(arm: &Arm, q: &[f64]) -> nalgebra::DMatrix<f64> {
    let h = 1e-6;
    nalgebra::DMatrix::from_fn(3, arm.n(), |r, c| {
        let mut qp = q.to_vec();
        let mut qm = q.to_vec();
        qp[c] += h;
        qm[c] -= h;
        (arm.tool_point(&qp)[r] - arm.tool_point(&qm)[r]) / (2.0 * h)
    })
}

proptest! {
    #[test]
    fn jacobian_matches_finite_differences(
        arm_i in 0usize..2,
        u in proptest::collection::vec(0.0f64..1.0, 6),
    ) {
        let rig = Rig::preset(["puma560", "wpr1"][arm_i]).unwrap();
        let arm = &rig.arm;
        let q: Vec<f64> = arm.controlled_limits().iter().zip(&u).map(|(&(lo, hi), t)| lo + t * (hi - lo)).collect();
        let j = arm.jacobian(&q);
        let fd = fd_jacobian(arm, &q);
        prop_assert!((&j - &fd).amax() < 1e-6, "analytic {} vs fd {}", j, fd);
    }
}

#[test]
fn ik_reaches_a_reachable_point() {
    let rig = Rig::preset("puma560").unwrap();
    let target = rig.arm.tool_point(&[0.3, 0.5, -0.4]);
    let (q, err) = rig
        .arm
        .ik_position(&target, &rig.arm.home_controlled(), 200);
    assert!(err < 1e-6, "residual {err}");
    assert!((rig.arm.tool_point(&q) - target).norm() < 1e-6);
}
