//! Pinhole depth camera fixed in the world (eye-to-hand).

use nalgebra::{Matrix3, Matrix4, Vector3};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::Pose;

/// Image features of the tracked point: pixel coordinates and depth in millimetres.
///
/// Depth is in millimetres so that its scale is comparable with pixels, as in the paper's
/// Table 5, which keeps the feature distance of eq. (15) from being dominated by u and v.
pub type Features = [f64; 3];

/// The feature distance of eq. (15): `‖a − b‖₂` over (u, v, depth).
///
/// # Example
/// ```
/// assert_eq!(visor_core::camera::feature_distance(&[3.0, 4.0, 0.0], &[0.0; 3]), 5.0);
/// ```
pub fn feature_distance(a: &Features, b: &Features) -> f64 {
    (0..3).map(|c| (a[c] - b[c]).powi(2)).sum::<f64>().sqrt()
}

/// Intrinsics in pixels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

/// Kinect-v2-like measurement noise: pixel noise of fixed σ and a depth σ growing with the
/// square of distance (`σ_d = a + b · z²`, z in metres, σ in mm).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseSpec {
    pub pixel_sigma: f64,
    pub depth_sigma_mm_a: f64,
    pub depth_sigma_mm_b: f64,
}

impl Default for NoiseSpec {
    /// Values in the range reported for the Kinect v2 (about 1.5 mm at 1 m, 0.5 px).
    fn default() -> Self {
        NoiseSpec {
            pixel_sigma: 0.5,
            depth_sigma_mm_a: 0.5,
            depth_sigma_mm_b: 1.0,
        }
    }
}

/// A serialisable camera description.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub intrinsics: Intrinsics,
    /// World-from-camera pose; the camera looks along its own +z, image v along its +y.
    pub pose: Pose,
    /// Visible depth range in millimetres.
    pub depth_range_mm: [f64; 2],
    /// Noise model used when noise is switched on.
    #[serde(default)]
    pub noise: NoiseSpec,
}

/// A validated camera.
#[derive(Clone, Debug)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    /// World-from-camera.
    pub pose: Matrix4<f64>,
    /// Camera-from-world rotation and translation, cached.
    r_cw: Matrix3<f64>,
    t_cw: Vector3<f64>,
    pub depth_range_mm: [f64; 2],
    pub noise: NoiseSpec,
    spec: CameraSpec,
}

/// Why a point produced no feature.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Visibility {
    Visible,
    BehindCamera,
    OutsideImage,
    OutOfDepthRange,
}

/// Projection result: the features (even when not visible, for diagnostics) and visibility.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    pub features: Features,
    pub visibility: Visibility,
}

impl Projection {
    pub fn visible(&self) -> bool {
        self.visibility == Visibility::Visible
    }
}

impl Camera {
    pub fn from_spec(spec: CameraSpec) -> Result<Self> {
        let i = &spec.intrinsics;
        if !(i.fx > 0.0 && i.fy > 0.0 && i.cx.is_finite() && i.cy.is_finite()) {
            return Err(Error::config(
                "camera.intrinsics",
                "fx and fy must be positive, cx, cy finite",
            ));
        }
        if i.width == 0 || i.height == 0 {
            return Err(Error::config(
                "camera.intrinsics",
                "width and height must be positive",
            ));
        }
        let [lo, hi] = spec.depth_range_mm;
        if !(lo >= 0.0 && hi > lo) {
            return Err(Error::config(
                "camera.depth_range_mm",
                "need 0 <= min < max",
            ));
        }
        let n = &spec.noise;
        if !(n.pixel_sigma >= 0.0 && n.depth_sigma_mm_a >= 0.0 && n.depth_sigma_mm_b >= 0.0) {
            return Err(Error::config("camera.noise", "sigmas must be non-negative"));
        }
        let pose = spec.pose.matrix()?;
        let r_wc = pose.fixed_view::<3, 3>(0, 0).into_owned();
        let t_wc = pose.fixed_view::<3, 1>(0, 3).into_owned();
        let r_cw = r_wc.transpose();
        Ok(Camera {
            intrinsics: i.clone(),
            pose,
            r_cw,
            t_cw: -(r_cw * t_wc),
            depth_range_mm: spec.depth_range_mm,
            noise: spec.noise.clone(),
            spec,
        })
    }

    pub fn spec(&self) -> &CameraSpec {
        &self.spec
    }

    /// Point in the camera frame.
    pub fn to_camera(&self, p_world: &Vector3<f64>) -> Vector3<f64> {
        self.r_cw * p_world + self.t_cw
    }

    /// Projects a world point to (u, v, depth mm) and classifies its visibility.
    ///
    /// # Example
    /// ```
    /// use visor_core::camera::presets::puma560_camera;
    /// let cam = puma560_camera();
    /// let p = cam.project(&nalgebra::Vector3::new(0.4521, -0.15005, 0.4318));
    /// assert!(p.visible() && (p.features[0] - 856.145355).abs() < 1e-3);
    /// ```
    pub fn project(&self, p_world: &Vector3<f64>) -> Projection {
        let pc = self.to_camera(p_world);
        let i = &self.intrinsics;
        let z = pc.z;
        if z <= 1e-9 {
            return Projection {
                features: [f64::NAN, f64::NAN, z * 1000.0],
                visibility: Visibility::BehindCamera,
            };
        }
        let features = [i.fx * pc.x / z + i.cx, i.fy * pc.y / z + i.cy, z * 1000.0];
        Projection {
            features,
            visibility: self.classify(&features),
        }
    }

    /// Visibility of already computed features (inside the image and the depth range).
    pub fn classify(&self, f: &Features) -> Visibility {
        let i = &self.intrinsics;
        if !(f[2] > 0.0) {
            Visibility::BehindCamera
        } else if !(f[0] >= 0.0 && f[0] < i.width as f64 && f[1] >= 0.0 && f[1] < i.height as f64) {
            Visibility::OutsideImage
        } else if f[2] < self.depth_range_mm[0] || f[2] > self.depth_range_mm[1] {
            Visibility::OutOfDepthRange
        } else {
            Visibility::Visible
        }
    }

    /// Adds seeded measurement noise to features.
    pub fn add_noise<R: rand::Rng>(&self, f: &Features, rng: &mut R) -> Features {
        let z_m = f[2] / 1000.0;
        let sd = self.noise.depth_sigma_mm_a + self.noise.depth_sigma_mm_b * z_m * z_m;
        [
            f[0] + self.noise.pixel_sigma * normal(rng),
            f[1] + self.noise.pixel_sigma * normal(rng),
            f[2] + sd * normal(rng),
        ]
    }

    /// Back-projects features to a world point (used to place experiments, never by controllers).
    pub fn unproject(&self, f: &Features) -> Vector3<f64> {
        let i = &self.intrinsics;
        let z = f[2] / 1000.0;
        let pc = Vector3::new((f[0] - i.cx) * z / i.fx, (f[1] - i.cy) * z / i.fy, z);
        let r_wc = self.r_cw.transpose();
        r_wc * (pc - self.t_cw)
    }

    /// `∂f/∂p` (3 × 3) of the features with respect to the world point: the true interaction
    /// model the calibrated IBVS baseline uses.
    pub fn feature_jacobian(&self, p_world: &Vector3<f64>) -> Matrix3<f64> {
        let pc = self.to_camera(p_world);
        let i = &self.intrinsics;
        let (x, y, z) = (pc.x, pc.y, pc.z);
        let d = Matrix3::new(
            i.fx / z,
            0.0,
            -i.fx * x / (z * z), //
            0.0,
            i.fy / z,
            -i.fy * y / (z * z), //
            0.0,
            0.0,
            1000.0,
        );
        d * self.r_cw
    }
}

/// One standard normal sample (Box–Muller), so that no distribution crate is needed.
pub fn normal<R: rand::Rng>(rng: &mut R) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
