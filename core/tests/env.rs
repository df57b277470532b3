//! Servo environment: reward formula, bounds, limits, determinism; rig workspaces.

use visor_core::env::trajectory::Path3;
use visor_core::env::{EnvConfig, ServoEnv, reward};
use visor_core::{Rig, RigSpec};

#[test]
fn reward_is_eq14() {
    let r = reward(2.0, 0.5, &[1.0, 2.0, 2.0], &[0.0; 3], &[0.1, -0.2]);
    assert!((r - (-2.0 * 3.0 - 0.5 * 0.05)).abs() < 1e-12);
}

#[test]
fn alpha_must_exceed_beta() {
    let rig = Rig::preset("puma560").unwrap();
    for (a, b) in [(0.1, 0.2), (0.1, 0.1), (0.1, 0.0), (0.1, -1.0)] {
        let cfg = EnvConfig {
            alpha: a,
            beta: b,
            ..Default::default()
        };
        let err = ServoEnv::new(rig.clone(), cfg, 0).unwrap_err().to_string();
        assert!(err.contains("alpha > beta > 0"), "{err}");
    }
}

#[test]
fn actions_are_bounded_and_limits_enforced() {
    let rig = Rig::preset("puma560").unwrap();
    let mut env = ServoEnv::new(rig.clone(), EnvConfig::default(), 0).unwrap();
    let step = env.step(&[1.0, -1.0, f64::NAN]).unwrap();
    assert_eq!(step.applied.len(), 3);
    assert!((step.applied[0] - 0.05).abs() < 1e-12 && (step.applied[1] + 0.05).abs() < 1e-12);
    assert_eq!(
        step.applied[2], 0.0,
        "a non-finite action component does not move the joint"
    );
    // Drive joint 1 into its upper limit.
    let (_, hi) = rig.arm.controlled_limits()[0];
    for _ in 0..200 {
        env.step(&[0.05, 0.0, 0.0]).unwrap();
    }
    assert!((env.q()[0] - hi).abs() < 1e-12);
    assert!(env.step(&[0.0, 0.0]).is_err());
}

#[test]
fn state_is_features_target_joints_and_reward_uses_the_target() {
    let rig = Rig::preset("puma560").unwrap();
    let mut env = ServoEnv::new(rig, EnvConfig::default(), 0).unwrap();
    env.reset(&[0.1, 0.6, -0.5]).unwrap();
    let target = [500.0, 500.0, 800.0];
    env.set_target(target);
    let step = env.step(&[0.01, 0.0, -0.01]).unwrap();
    assert_eq!(step.state.len(), 9);
    assert_eq!(&step.state[3..6], &target);
    let f: [f64; 3] = step.state[..3].try_into().unwrap();
    let expect = reward(
        env.config().alpha,
        env.config().beta,
        &f,
        &target,
        &step.applied,
    );
    assert_eq!(step.reward, expect);
}

#[test]
fn noisy_environment_is_deterministic_per_seed() {
    let rig = Rig::preset("wpr1").unwrap();
    let cfg = EnvConfig {
        noise: true,
        ..Default::default()
    };
    let run = |seed| {
        let mut env = ServoEnv::new(rig.clone(), cfg.clone(), seed).unwrap();
        (0..20)
            .map(|i| env.step(&[0.01 * (i % 3) as f64; 6]).unwrap().state)
            .collect::<Vec<_>>()
    };
    assert_eq!(run(4), run(4));
    assert_ne!(run(4), run(5));
}

#[test]
fn feature_loss_is_flagged_and_last_features_kept() {
    let rig = Rig::preset("puma560").unwrap();
    let mut env = ServoEnv::new(rig, EnvConfig::default(), 0).unwrap();
    env.reset(&[0.0, 0.6, -0.5]).unwrap();
    let mut lost = false;
    for _ in 0..80 {
        let before = env.features();
        let s = env.step(&[0.05, 0.0, 0.0]).unwrap();
        if s.lost {
            assert_eq!(env.features(), before);
            lost = true;
            break;
        }
    }
    assert!(lost, "sweeping joint 1 must take the tool out of view");
}

/// The paper's spiral and circle, in each rig's documented workspace frame, are reachable within
/// joint limits and visible at every sampled point.
#[test]
fn trajectories_are_reachable_and_visible_in_the_workspace_frame() {
    for name in ["puma560", "wpr1"] {
        let rig = Rig::preset(name).unwrap();
        for path in [Path3::Spiral, Path3::Circle] {
            for i in 0..=100 {
                let t = path.duration() * i as f64 / 100.0;
                let p = rig.workspace.to_world(&path.at(t));
                assert!(
                    rig.camera.project(&p).visible(),
                    "{name} {path:?} t={t} not visible"
                );
                let q = rig.joints_for_point(&p, 1e-5);
                assert!(q.is_some(), "{name} {path:?} t={t} unreachable");
                rig.arm.check(&q.unwrap()).unwrap();
            }
        }
    }
}

/// The WPR1 rig's camera is placed so that the paper's Table 5 start and targets are reachable.
#[test]
fn table5_features_are_reachable_on_wpr1() {
    let rig = Rig::preset("wpr1").unwrap();
    let feats = [
        [440., 254., 870.],
        [410., 235., 840.],
        [530., 213., 818.],
        [450., 250., 850.],
        [510., 220., 890.],
        [500., 200., 900.],
        [515., 232., 795.],
        [520., 180., 780.],
        [480., 270., 820.],
        [390., 300., 800.],
        [460., 300., 790.],
    ];
    for f in feats {
        let q = rig
            .joints_for_features(&f, 1e-5)
            .unwrap_or_else(|| panic!("{f:?} unreachable"));
        let seen = rig.observe(&q).features;
        for k in 0..3 {
            assert!((seen[k] - f[k]).abs() < 0.05, "{f:?} vs {seen:?}");
        }
    }
}

#[test]
fn rig_files_load_and_unknown_names_are_explained() {
    let dir = std::env::temp_dir().join(format!("visor-rig-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let spec = RigSpec::preset("wpr1").unwrap();
    let toml_path = dir.join("my_arm.toml");
    std::fs::write(&toml_path, toml::to_string(&spec).unwrap()).unwrap();
    assert_eq!(RigSpec::resolve(toml_path.to_str().unwrap()).unwrap(), spec);
    let json_path = dir.join("my_arm.json");
    std::fs::write(&json_path, serde_json::to_string(&spec).unwrap()).unwrap();
    assert_eq!(RigSpec::resolve(json_path.to_str().unwrap()).unwrap(), spec);
    std::fs::write(&json_path, "{\"arm\": 3}").unwrap();
    let err = RigSpec::resolve(json_path.to_str().unwrap())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("my_arm.json") && err.contains("invalid rig JSON"),
        "{err}"
    );
    let err = Rig::resolve("ur5").unwrap_err().to_string();
    assert!(
        err.contains("unknown arm `ur5`") && err.contains("puma560"),
        "{err}"
    );
}
