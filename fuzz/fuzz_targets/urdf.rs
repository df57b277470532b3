#![no_main]
//! URDF text from a user (`--arm robot.urdf`, `[arm] urdf = ...`): an arm is built or the error
//! names an element; an arm that builds has finite kinematics at its home pose.
use libfuzzer_sys::fuzz_target;
use visor_core::kinematics::Arm;
use visor_core::kinematics::urdf::{UrdfArmSource, arm_from_urdf};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let src = UrdfArmSource::file(std::path::Path::new("input.urdf"));
    if let Ok(spec) = arm_from_urdf(text, &src)
        && let Ok(arm) = Arm::from_spec(spec)
    {
        let q = arm.home_controlled();
        assert!(arm.tool_point(&q).iter().all(|v| v.is_finite()));
        let _ = arm.jacobian(&q);
    }
});
