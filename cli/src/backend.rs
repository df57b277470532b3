//! Picking a tensor backend from `--backend`.

use visor_gpu::GpuBackend;

use crate::args::BackendArg;

/// The chosen backend.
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
