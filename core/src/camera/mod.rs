//! The eye-to-hand depth camera.

mod pinhole;
pub mod presets;

pub use pinhole::{
    Camera, CameraSpec, Features, Intrinsics, NoiseSpec, Projection, Visibility, feature_distance,
    normal,
};
