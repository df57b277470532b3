//! URDF arms: the PUMA560 written as URDF gives the DH preset's kinematics, a third-party URDF
//! (KUKA LBR iiwa) gives hand-derived poses, and bad URDFs are refused naming the element.

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use proptest::prelude::*;
use visor_core::kinematics::urdf::{UrdfArmSource, arm_from_urdf};
use visor_core::kinematics::{Arm, presets};
use visor_core::{Rig, RigSpec};

fn examples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples")
}

fn urdf_arm(file: &str, src: UrdfArmSource) -> Arm {
    let text = std::fs::read_to_string(examples().join(file)).unwrap();
    Arm::from_spec(arm_from_urdf(&text, &src).unwrap()).unwrap()
}

fn source() -> UrdfArmSource {
    UrdfArmSource::file(Path::new("unused.urdf"))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn puma560_urdf_matches_the_dh_preset(q in prop::collection::vec(-3.0f64..3.0, 6)) {
        let dh = Arm::from_spec(presets::puma560()).unwrap();
        let urdf = urdf_arm("puma560/puma560.urdf", source());
        prop_assert_eq!(urdf.chain.dof(), 6);
        let (a, b) = (dh.chain.tool_point(&q), urdf.chain.tool_point(&q));
        prop_assert!((a - b).amax() < 1e-12, "FK {a} vs {b}");
        let (fa, fb) = (dh.chain.flange(&q), urdf.chain.flange(&q));
        prop_assert!((fa - fb).amax() < 1e-12, "flange pose {fa} vs {fb}");
        let (ja, jb) = (dh.chain.position_jacobian(&q), urdf.chain.position_jacobian(&q));
        prop_assert!((ja - jb).amax() < 1e-12, "Jacobian differs");
    }

    #[test]
    fn urdf_jacobian_matches_finite_differences(q in prop::collection::vec(-2.0f64..2.0, 7)) {
        let arm = urdf_arm("kuka_iiwa/model.urdf", UrdfArmSource { tool: [0.0, 0.0, 0.05], ..source() });
        let j = arm.chain.position_jacobian(&q);
        for c in 0..7 {
            let h = 1e-6;
            let (mut qp, mut qm) = (q.clone(), q.clone());
            qp[c] += h;
            qm[c] -= h;
            let fd = (arm.chain.tool_point(&qp) - arm.chain.tool_point(&qm)) / (2.0 * h);
            for r in 0..3 {
                prop_assert!((fd[r] - j[(r, c)]).abs() < 1e-7, "column {c} row {r}");
            }
        }
    }
}

#[test]
fn puma560_urdf_limits_and_names_come_from_the_file() {
    let text = std::fs::read_to_string(examples().join("puma560/puma560.urdf")).unwrap();
    let spec = arm_from_urdf(&text, &source()).unwrap();
    assert_eq!(spec.name, "puma560_urdf");
    assert_eq!(spec.joints.len(), 6);
    assert_eq!(spec.joints[1].name, "joint2");
    assert!((spec.joints[1].lower - (-45f64).to_radians()).abs() < 1e-15);
    assert!((spec.joints[1].upper - 225f64.to_radians()).abs() < 1e-15);
    assert_eq!(spec.controlled, (0..6).collect::<Vec<_>>());
    assert_eq!(spec.home_deg, vec![0.0; 6]);
}

/// The iiwa's poses derived by hand from the URDF's joint origins: straight up at zero (the
/// origins' z offsets sum to 1.261 m), and with joint 2 at +90° everything above the shoulder
/// (0.36 m) tips over about world +y onto +x.
#[test]
fn kuka_iiwa_urdf_gives_hand_derived_poses() {
    let arm = urdf_arm("kuka_iiwa/model.urdf", source());
    assert_eq!(arm.n(), 7);
    let p = arm.chain.tool_point(&[0.0; 7]);
    assert!((p - Vector3::new(0.0, 0.0, 1.261)).norm() < 1e-9, "{p}");
    let mut q = [0.0; 7];
    q[1] = std::f64::consts::FRAC_PI_2;
    let p = arm.chain.tool_point(&q);
    assert!((p - Vector3::new(0.901, 0.0, 0.36)).norm() < 1e-9, "{p}");
    // Joint 4 at +90° with the rest at zero: the elbow at 0.36 + 0.42 = 0.78 m, the forearm
    // (0.4 m to the wrist, plus 0.081 m to the flange) turned horizontal.
    let mut q = [0.0; 7];
    q[3] = std::f64::consts::FRAC_PI_2;
    let p = arm.chain.tool_point(&q);
    assert!(
        (p.z - 0.78).abs() < 1e-9 && (p.xy().norm() - 0.481).abs() < 1e-9,
        "{p}"
    );
    // Limits are the URDF's.
    assert!((arm.limits[0].1 - 2.96705972839).abs() < 1e-12);
    assert!((arm.limits[6].0 + 3.05432619099).abs() < 1e-12);
}

#[test]
fn a_rig_file_names_a_urdf_and_its_chain() {
    let dir = tempdir();
    std::fs::copy(
        examples().join("kuka_iiwa/model.urdf"),
        dir.join("iiwa.urdf"),
    )
    .unwrap();
    let rig = r#"
[arm]
urdf = "iiwa.urdf"
base_link = "lbr_iiwa_link_0"
tool_link = "lbr_iiwa_link_7"
tool = [0.0, 0.0, 0.045]
controlled = ["lbr_iiwa_joint_1", "lbr_iiwa_joint_2", "lbr_iiwa_joint_4"]
home_deg = [0.0, 30.0, 0.0, -60.0, 0.0, 30.0, 0.0]
"#;
    std::fs::write(dir.join("rig.toml"), rig).unwrap();
    let spec = RigSpec::from_file(&dir.join("rig.toml")).unwrap();
    assert_eq!(spec.arm.controlled, vec![0, 1, 3]);
    let rig = Rig::from_spec(spec.clone()).unwrap();
    assert_eq!(rig.arm.n(), 3);
    assert_eq!(rig.state_dim(), 9);
    // The camera placed for it sees the tool point at home.
    assert!(rig.observe(&rig.arm.home_controlled()).visible());
    // The resolved spec is self-contained: it round-trips through JSON without the URDF.
    let json = serde_json::to_string(&spec).unwrap();
    let back: RigSpec = serde_json::from_str(&json).unwrap();
    assert_eq!(back, spec);
    // `--arm file.urdf` alone works too.
    let bare = Rig::resolve(dir.join("iiwa.urdf").to_str().unwrap()).unwrap();
    assert_eq!(bare.arm.n(), 7);
    assert!(bare.observe(&bare.arm.home_controlled()).visible());
}

#[test]
fn prismatic_and_continuous_joints() {
    let text = r#"<robot name="slide">
      <link name="base"/><link name="carriage"/><link name="arm"/><link name="tip"/>
      <joint name="rail" type="prismatic">
        <parent link="base"/><child link="carriage"/>
        <origin xyz="0 0 0.5"/><axis xyz="2 0 0"/>
        <limit lower="-0.3" upper="0.3" effort="1" velocity="1"/>
      </joint>
      <joint name="spin" type="continuous">
        <parent link="carriage"/><child link="arm"/><axis xyz="0 0 1"/>
      </joint>
      <joint name="tipj" type="fixed">
        <parent link="arm"/><child link="tip"/><origin xyz="0.2 0 0"/>
      </joint>
    </robot>"#;
    let spec = arm_from_urdf(text, &source()).unwrap();
    let arm = Arm::from_spec(spec).unwrap();
    assert_eq!(arm.limits[1], (-std::f64::consts::PI, std::f64::consts::PI));
    let p = arm.chain.tool_point(&[0.1, std::f64::consts::FRAC_PI_2]);
    assert!((p - Vector3::new(0.1, 0.2, 0.5)).norm() < 1e-12, "{p}");
    let j = arm
        .chain
        .position_jacobian(&[0.1, std::f64::consts::FRAC_PI_2]);
    // The rail slides along x (its axis, normalised); the spin moves the tip along −x.
    assert!((j[(0, 0)] - 1.0).abs() < 1e-12 && j[(1, 0)].abs() < 1e-12);
    assert!((j[(0, 1)] + 0.2).abs() < 1e-12 && j[(1, 1)].abs() < 1e-12);
    // Home of a prismatic joint is in millimetres.
    let mut spec = arm_from_urdf(text, &source()).unwrap();
    spec.home_deg = vec![250.0, 0.0];
    let arm = Arm::from_spec(spec).unwrap();
    assert!((arm.home[0] - 0.25).abs() < 1e-15);
}

fn refused(text: &str, src: &UrdfArmSource) -> String {
    arm_from_urdf(text, src).unwrap_err().to_string()
}

const TWO: &str = r#"<robot name="r"><link name="a"/><link name="b"/>
  <joint name="j" type="revolute"><parent link="a"/><child link="b"/>
  <limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#;

#[test]
fn bad_urdfs_are_refused_naming_the_element() {
    let s = source();
    assert!(arm_from_urdf(TWO, &s).is_ok());
    let e = refused(&TWO.replace("type=\"revolute\"", "type=\"ball\""), &s);
    assert!(
        e.contains("joint `j`") && e.contains("unknown joint type `ball`"),
        "{e}"
    );
    let e = refused(&TWO.replace("lower=\"-1\"", "lower=\"-1x\""), &s);
    assert!(
        e.contains("joint `j` (line 2)") && e.contains("lower=\"-1x\""),
        "{e}"
    );
    let e = refused(
        &TWO.replace("<child link=\"b\"/>", "<child link=\"c\"/>"),
        &s,
    );
    assert!(
        e.contains("joint `j`") && e.contains("`c` is not a <link>"),
        "{e}"
    );
    let e = refused(&TWO.replace("<child link=\"b\"/>", ""), &s);
    assert!(e.contains("joint `j`") && e.contains("<child"), "{e}");
    let e = refused(&TWO.replace("type=\"revolute\"", "type=\"floating\""), &s);
    assert!(
        e.contains("joint `j`") && e.contains("not supported"),
        "{e}"
    );
    let e = refused(&TWO.replace("lower=\"-1\"", "lower=\"2\""), &s);
    assert!(
        e.contains("joint `j`") && e.contains("lower < upper"),
        "{e}"
    );
    let e = refused("<robot name=\"r\"><link name=\"a\"></robot>", &s);
    assert!(e.contains("not well-formed"), "{e}");
    // A loop: b's parent is a, a's parent is b.
    let looped = TWO.replace(
        "</robot>",
        r#"<joint name="k" type="fixed"><parent link="b"/><child link="a"/></joint></robot>"#,
    );
    let e = refused(&looped, &s);
    assert!(e.contains("loop"), "{e}");
    // Two parents of one link.
    let twice = TWO.replace(
        "</robot>",
        r#"<link name="c"/><joint name="k" type="fixed"><parent link="c"/><child link="b"/></joint></robot>"#,
    );
    let e = refused(&twice, &s);
    assert!(
        e.contains("link `b`") && e.contains("child of two joints"),
        "{e}"
    );
    // Links and joints the rig names must exist.
    let e = refused(
        TWO,
        &UrdfArmSource {
            tool_link: Some("hand".into()),
            ..source()
        },
    );
    assert!(e.contains("tool_link") && e.contains("`hand`"), "{e}");
    let e = refused(
        TWO,
        &UrdfArmSource {
            controlled: Some(vec!["elbow".into()]),
            ..source()
        },
    );
    assert!(e.contains("`elbow`") && e.contains("those are: j"), "{e}");
}

#[test]
fn a_bad_urdf_behind_a_rig_file_names_the_file() {
    let dir = tempdir();
    std::fs::write(
        dir.join("bad.urdf"),
        TWO.replace("upper=\"1\"", "upper=\"one\""),
    )
    .unwrap();
    std::fs::write(dir.join("rig.json"), r#"{"arm": {"urdf": "bad.urdf"}}"#).unwrap();
    let e = RigSpec::from_file(&dir.join("rig.json"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("bad.urdf") && e.contains("joint `j`"), "{e}");
    let e = RigSpec::from_file(&dir.join("bad.urdf"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("bad.urdf") && e.contains("upper=\"one\""), "{e}");
    std::fs::write(
        dir.join("rig2.json"),
        r#"{"arm": {"urdf": "missing.urdf"}}"#,
    )
    .unwrap();
    let e = RigSpec::from_file(&dir.join("rig2.json"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.urdf"), "{e}");
}

fn tempdir() -> PathBuf {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static N: AtomicUsize = AtomicUsize::new(0);
    let d = std::env::temp_dir().join(format!(
        "visor-urdf-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}
