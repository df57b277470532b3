//! Built-in cameras.

use super::pinhole::{Camera, CameraSpec, Intrinsics, NoiseSpec};
use crate::geometry::Pose;

/// The Machine Vision Toolbox default camera (f = 8 mm, 10 µm pixels, 1000 × 1000) at the pose
/// of the paper's eq. (4): translation (0, 0, 0.9) · Ry(−20°) · Rx(180°).
pub fn puma560_camera_spec() -> CameraSpec {
    let (s, c) = 20f64.to_radians().sin_cos();
    CameraSpec {
        intrinsics: Intrinsics {
            fx: 800.0,
            fy: 800.0,
            cx: 500.0,
            cy: 500.0,
            width: 1000,
            height: 1000,
        },
        pose: Pose::Matrix([
            [c, 0.0, s, 0.0],
            [0.0, -1.0, 0.0, 0.0],
            [s, 0.0, -c, 0.9],
            [0.0, 0.0, 0.0, 1.0],
        ]),
        depth_range_mm: [50.0, 5000.0],
        noise: NoiseSpec::default(),
    }
}

/// A Kinect v2 colour stream registered at 960 × 540, on the WPR1's head looking down at the
/// arm's workspace. Depth range 500–4500 mm as the sensor's.
pub fn wpr1_camera_spec() -> CameraSpec {
    CameraSpec {
        intrinsics: Intrinsics {
            fx: 540.7,
            fy: 540.7,
            cx: 479.75,
            cy: 269.75,
            width: 960,
            height: 540,
        },
        pose: Pose::LookAt {
            eye: [-0.18, 0.0, 1.43],
            target: [0.40, 0.0, 0.85],
            up: [0.0, 0.0, 1.0],
        },
        depth_range_mm: [500.0, 4500.0],
        noise: NoiseSpec::default(),
    }
}

/// The validated PUMA560 camera.
pub fn puma560_camera() -> Camera {
    Camera::from_spec(puma560_camera_spec()).expect("built-in camera is valid")
}
