//! `visor export`.

use anyhow::Context;
use visor_core::algo::load_policy;

use crate::args::ExportArgs;

pub fn run(a: ExportArgs) -> anyhow::Result<()> {
    let p = load_policy(&a.onnx).context("--onnx")?;
    visor_core::onnx::save(&p, &a.out)?;
    println!(
        "wrote {} (ONNX opset 17: state float64 [batch, {}] -> action float32 [batch, {}], arm {})",
        a.out.display(),
        p.state_dim(),
        p.action_dim(),
        p.rig.arm.name
    );
    Ok(())
}
