//! Picking a tensor backend from `--backend`.

use visor_core::tensor::Simd;
use visor_gpu::GpuBackend;

use crate::args::{BackendArg, SimdArg};

/// The chosen backend. Made once per command and moved once, so the GPU variant's size is not
/// worth a box.
#[allow(clippy::large_enum_variant)]
pub enum Chosen {
    Cpu,
    Gpu(GpuBackend),
}

/// Resolves `--backend`; says which it picked on stderr.
pub fn choose(arg: BackendArg) -> anyhow::Result<Chosen> {
    match arg {
        BackendArg::Cpu => Ok(Chosen::Cpu),
        BackendArg::Gpu => {
            let g = GpuBackend::new().map_err(|e| anyhow::anyhow!("--backend gpu: {e}"))?;
            eprintln!("backend: wgpu on {}", g.adapter());
            Ok(Chosen::Gpu(g))
        }
        BackendArg::Auto => match GpuBackend::new() {
            Ok(g) if !g.is_software() => {
                eprintln!("backend: auto picked the GPU, wgpu on {}", g.adapter());
                Ok(Chosen::Gpu(g))
            }
            Ok(g) => {
                eprintln!(
                    "backend: auto picked the CPU (the only adapter, {}, is a software one)",
                    g.adapter()
                );
                Ok(Chosen::Cpu)
            }
            Err(e) => {
                eprintln!("backend: auto picked the CPU ({e})");
                Ok(Chosen::Cpu)
            }
        },
    }
}

/// Resolves `--threads` for the CPU backend: 1 or 2, by default 2 where there are two cores.
pub fn cpu_threads(arg: Option<usize>) -> anyhow::Result<usize> {
    match arg {
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get().min(2))),
        Some(t @ (1 | 2)) => Ok(t),
        Some(t) => anyhow::bail!(
            "--threads {t}: the CPU backend splits every op in two parts, so it takes 1 or 2"
        ),
    }
}

/// The CPU kernels `--simd` asks for on this CPU.
pub fn cpu_simd(arg: SimdArg) -> anyhow::Result<Simd> {
    simd_level(arg, Simd::detect())
}

/// The kernel level `--simd` asks for on a CPU whose best is `best`, refused where the CPU
/// does not have it (rather than quietly running a lower one).
pub fn simd_level(arg: SimdArg, best: Simd) -> anyhow::Result<Simd> {
    let want = match arg {
        SimdArg::Auto => return Ok(best),
        SimdArg::Avx512 => Simd::Avx512,
        SimdArg::Avx2 => Simd::Avx2,
        SimdArg::Scalar => Simd::Scalar,
    };
    if want > best {
        anyhow::bail!(
            "--simd {}: this CPU does not have it; its best level is {}",
            want.name(),
            best.name()
        );
    }
    Ok(want)
}

/// Refuses a named `--simd` on a run that trains on the GPU, where it would choose nothing.
pub fn refuse_simd_on_gpu(arg: SimdArg) -> anyhow::Result<()> {
    if arg != SimdArg::Auto {
        anyhow::bail!(
            "--simd {}: it chooses the CPU's kernels, and this run trains on the GPU",
            arg.name()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simd_levels_above_the_cpus_are_refused() {
        assert_eq!(simd_level(SimdArg::Auto, Simd::Avx2).unwrap(), Simd::Avx2);
        assert_eq!(
            simd_level(SimdArg::Scalar, Simd::Avx512).unwrap(),
            Simd::Scalar
        );
        assert_eq!(simd_level(SimdArg::Avx2, Simd::Avx2).unwrap(), Simd::Avx2);
        let e = simd_level(SimdArg::Avx512, Simd::Avx2)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--simd avx512") && e.contains("best level is avx2"),
            "{e}"
        );
        assert!(refuse_simd_on_gpu(SimdArg::Auto).is_ok());
        let e = refuse_simd_on_gpu(SimdArg::Avx2).unwrap_err().to_string();
        assert!(e.contains("--simd avx2") && e.contains("GPU"), "{e}");
    }
}
