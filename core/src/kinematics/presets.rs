//! Built-in arms.

use super::arm::{ArmSpec, DhRow};
use crate::geometry::Pose;

fn row(d: f64, a: f64, alpha_deg: f64, min_deg: f64, max_deg: f64) -> DhRow {
    DhRow {
        d,
        a,
        alpha_deg,
        offset_deg: 0.0,
        min_deg,
        max_deg,
    }
}

/// The PUMA560 of the Robotics Toolbox (paper Table 2) with d1 = 0.
///
/// Limits are the Toolbox's (the paper's ±255° for joint 6 is a typo for ±266°). Joints 1–3 are
/// controlled; the wrist is held at zero, so the tracked point is the flange origin.
pub fn puma560() -> ArmSpec {
    ArmSpec {
        name: "puma560".into(),
        links: vec![
            row(0.0, 0.0, 90.0, -160.0, 160.0),
            row(0.0, 0.4318, 0.0, -45.0, 225.0),
            row(0.15005, 0.0203, -90.0, -225.0, 45.0),
            row(0.4318, 0.0, 90.0, -110.0, 170.0),
            row(0.0, 0.0, -90.0, -100.0, 100.0),
            row(0.0, 0.0, 0.0, -266.0, 266.0),
        ],
        joints: Vec::new(),
        controlled: vec![0, 1, 2],
        home_deg: vec![0.0; 6],
        tool: [0.0; 3],
        base: Pose::default(),
    }
}

/// A WPR1-like 6-DOF service arm with the paper's Table 1 limits, all six joints controlled.
///
/// The paper gives no DH table. This one is a compact anthropomorphic arm of the size that sits
/// in the middle of the WPR1's body: shoulder yaw and pitch, a 0.28 m upper arm, an elbow, a
/// 0.25 m forearm with a roll joint, a wrist pitch and a flange roll, and a 0.10 m tool (the
/// gripper's centre, where the red marker sits). The base is 0.75 m above the floor, on the
/// body's front face. A tool offset along the flange axis makes the wrist joints move the tracked
/// point, so all six joints matter, as on the real arm.
pub fn wpr1() -> ArmSpec {
    ArmSpec {
        name: "wpr1".into(),
        links: vec![
            row(0.12, 0.0, 90.0, -180.0, 180.0),
            row(0.0, 0.28, 0.0, -90.0, 90.0),
            row(0.0, 0.0, 90.0, -180.0, 180.0),
            row(0.25, 0.0, -90.0, -120.0, 120.0),
            row(0.0, 0.0, 90.0, -180.0, 180.0),
            row(0.0, 0.0, 0.0, -120.0, 120.0),
        ],
        joints: Vec::new(),
        controlled: vec![0, 1, 2, 3, 4, 5],
        home_deg: vec![0.0, 30.0, 60.0, 0.0, 30.0, 0.0],
        tool: [0.0, 0.0, 0.10],
        base: Pose::TranslationRpy {
            xyz: [0.0, 0.0, 0.75],
            rpy_deg: [0.0, 0.0, 0.0],
        },
    }
}
