//! GPU errors: what failed, in which op, at which sizes.

/// Errors of the GPU backend.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GpuError {
    /// No adapter: no GPU driver, and no software Vulkan (lavapipe) either.
    #[error(
        "no GPU adapter found ({detail}); install a Vulkan driver (on Debian: apt-get install mesa-vulkan-drivers libvulkan1) or use --backend cpu"
    )]
    NoAdapter { detail: String },
    /// The adapter refused to create a device.
    #[error("could not open a device on {adapter}: {detail}")]
    Device { adapter: String, detail: String },
    /// A validation, out-of-memory or internal error raised while running an op.
    #[error("GPU error in `{op}` ({sizes}): {detail}")]
    Op {
        op: &'static str,
        sizes: String,
        detail: String,
    },
    /// The device was lost (driver reset, GPU removed).
    #[error("GPU device lost after `{op}`: {detail}")]
    Lost { op: &'static str, detail: String },
    /// A wait on the device took longer than its bound.
    #[error("GPU did not finish `{op}` within {seconds} s")]
    Timeout { op: &'static str, seconds: u64 },
}
