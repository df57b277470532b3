//! Pinhole projection values and visibility edge cases.

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use nalgebra::Vector3;
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use visor_core::camera::{Camera, CameraSpec, Intrinsics, NoiseSpec, Visibility, presets};
use visor_core::geometry::Pose;

fn identity_camera() -> Camera {
    Camera::from_spec(CameraSpec {
        intrinsics: Intrinsics {
            fx: 800.0,
            fy: 800.0,
            cx: 500.0,
            cy: 500.0,
            width: 1000,
            height: 1000,
        },
        pose: Pose::default(),
        depth_range_mm: [100.0, 5000.0],
        noise: NoiseSpec::default(),
    })
    .unwrap()
}

#[test]
fn identity_pose_projection() {
    let p = identity_camera().project(&Vector3::new(0.1, 0.2, 3.0));
    assert!(p.visible());
    assert!((p.features[0] - 526.666667).abs() < 1e-5);
    assert!((p.features[1] - 553.333333).abs() < 1e-5);
    assert!((p.features[2] - 3000.0).abs() < 1e-9);
}

#[test]
fn puma560_camera_sees_the_zero_pose_tool_point() {
    let cam = presets::puma560_camera();
    let p = cam.project(&Vector3::new(0.4521, -0.15005, 0.4318));
    assert!(p.visible());
    assert!(
        (p.features[0] - 856.145355).abs() < 1e-5,
        "{:?}",
        p.features
    );
    assert!(
        (p.features[1] - 701.886542).abs() < 1e-5,
        "{:?}",
        p.features
    );
    assert!((p.features[2] - 594.591).abs() < 1e-3, "{:?}", p.features);
}

#[test]
fn eq4_pose_equals_the_papers_matrix() {
    let m = presets::puma560_camera().pose;
    let paper = [
        [0.9397, 0.0, 0.3420, 0.0],
        [0.0, -1.0, 0.0, 0.0],
        [0.3420, 0.0, -0.9397, 0.9],
    ];
    for r in 0..3 {
        for c in 0..4 {
            assert!((m[(r, c)] - paper[r][c]).abs() < 1e-4);
        }
    }
}

#[test]
fn visibility_edges() {
    let cam = identity_camera();
    assert_eq!(
        cam.project(&Vector3::new(0.0, 0.0, -1.0)).visibility,
        Visibility::BehindCamera
    );
    assert_eq!(
        cam.project(&Vector3::new(0.0, 0.0, 0.0)).visibility,
        Visibility::BehindCamera
    );
    // u = 800 · x / z + 500 reaches the width 1000 at x / z = 0.625; the right edge is excluded.
    assert_eq!(
        cam.project(&Vector3::new(0.625, 0.0, 1.0)).visibility,
        Visibility::OutsideImage
    );
    assert_eq!(
        cam.project(&Vector3::new(0.6249, 0.0, 1.0)).visibility,
        Visibility::Visible
    );
    // u = 0 exactly is inside.
    assert_eq!(
        cam.project(&Vector3::new(-0.625, 0.0, 1.0)).visibility,
        Visibility::Visible
    );
    assert_eq!(
        cam.project(&Vector3::new(0.0, 0.0, 0.05)).visibility,
        Visibility::OutOfDepthRange
    );
    assert_eq!(
        cam.project(&Vector3::new(0.0, 0.0, 6.0)).visibility,
        Visibility::OutOfDepthRange
    );
}

#[test]
fn unproject_inverts_project() {
    let cam = presets::puma560_camera();
    let p = Vector3::new(0.3, -0.1, 0.2);
    let f = cam.project(&p).features;
    assert!((cam.unproject(&f) - p).norm() < 1e-12);
}

#[test]
fn feature_jacobian_matches_finite_differences() {
    let cam = presets::puma560_camera();
    let p = Vector3::new(0.35, -0.12, 0.15);
    let j = cam.feature_jacobian(&p);
    let h = 1e-6;
    for c in 0..3 {
        let mut dp = Vector3::zeros();
        dp[c] = h;
        let fp = cam.project(&(p + dp)).features;
        let fm = cam.project(&(p - dp)).features;
        for r in 0..3 {
            let fd = (fp[r] - fm[r]) / (2.0 * h);
            assert!(
                (fd - j[(r, c)]).abs() < 1e-3 * fd.abs().max(1.0),
                "({r},{c}) {fd} vs {}",
                j[(r, c)]
            );
        }
    }
}

#[test]
fn noise_is_seeded_and_grows_with_depth() {
    let cam = identity_camera();
    let sample_sd = |z: f64| {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let f = [500.0, 500.0, z];
        let xs: Vec<f64> = (0..4000)
            .map(|_| cam.add_noise(&f, &mut rng)[2] - z)
            .collect();
        (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt()
    };
    let (near, far) = (sample_sd(1000.0), sample_sd(4000.0));
    assert!(
        far > 4.0 * near,
        "depth noise should grow with distance: {near} vs {far}"
    );
    let mut a = Xoshiro256PlusPlus::seed_from_u64(9);
    let mut b = Xoshiro256PlusPlus::seed_from_u64(9);
    assert_eq!(
        cam.add_noise(&[1.0, 2.0, 900.0], &mut a),
        cam.add_noise(&[1.0, 2.0, 900.0], &mut b)
    );
}

#[test]
fn look_at_pose_points_z_at_the_target() {
    let cam = Camera::from_spec(presets::wpr1_camera_spec()).unwrap();
    let Pose::LookAt { target, .. } = presets::wpr1_camera_spec().pose else {
        panic!("look_at preset")
    };
    let f = cam.project(&Vector3::from(target)).features;
    assert!((f[0] - cam.intrinsics.cx).abs() < 1e-9 && (f[1] - cam.intrinsics.cy).abs() < 1e-9);
}
