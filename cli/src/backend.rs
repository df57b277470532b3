//! Picking a tensor backend from `--backend`.

use visor_gpu::GpuBackend;

use crate::args::BackendArg;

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
