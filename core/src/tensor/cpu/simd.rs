//! Which SIMD kernels this CPU runs: the best it has, or a lower level on request (to compare
//! paths, or to get the bits another machine would get).

/// Kernel instruction sets, in increasing order. Serialised as `--simd` spells them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Simd {
    /// Plain Rust loops and `matrixmultiply` (any target, wasm32 included).
    Scalar,
    /// AVX2 + FMA: any x86-64 since 2013, AMD Zen included.
    Avx2,
    /// AVX-512F: 16 lanes and 32 registers.
    Avx512,
}

impl Simd {
    /// The best level this CPU supports (std caches the detection).
    pub fn detect() -> Simd {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 =
                std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
            if avx2 && std::is_x86_feature_detected!("avx512f") {
                return Simd::Avx512;
            }
            if avx2 {
                return Simd::Avx2;
            }
        }
        Simd::Scalar
    }

    /// The level as `--simd` spells it.
    pub fn name(self) -> &'static str {
        match self {
            Simd::Scalar => "scalar",
            Simd::Avx2 => "avx2",
            Simd::Avx512 => "avx512",
        }
    }

    /// `self`, lowered to what this CPU supports.
    pub fn capped(self) -> Simd {
        self.min(Simd::detect())
    }
}
