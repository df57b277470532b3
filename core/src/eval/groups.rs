//! Controllers by name, as `visor eval --controllers`, `reproduce` and `sweep` name them.

use super::runner::ControllerGroup;
use super::tune::tune_mfac_cached;
use crate::algo::{Algo, Policy};
use crate::control::{Controller, Ibvs, IbvsConfig, Mfac, MfacConfig, PolicyController, Zero};
use crate::error::{Error, Result};
use crate::rig::Rig;

/// Every name [`controller_groups`] knows.
pub const CONTROLLERS: &str = "mnmd3bc, td3bc, mfac, mfac-tuned, ibvs, zero";

/// One group per name: `mnmd3bc` / `td3bc` (one instance per policy of that algorithm), `mfac`
/// (Table 3), `mfac-tuned` (scaled features, ρ/λ/μ searched on this rig's tuning runs), `ibvs`
/// (calibrated), `zero`.
pub fn controller_groups(
    names: &[String],
    policies: &[Policy],
    rig: &Rig,
) -> Result<Vec<ControllerGroup>> {
    let mut out = Vec::new();
    for name in names {
        let g = match name.as_str() {
            "mnmd3bc" | "td3bc" => {
                let algo = if name == "mnmd3bc" {
                    Algo::Mnmd3bc
                } else {
                    Algo::Td3bc
                };
                let insts: Vec<Box<dyn Controller>> = policies
                    .iter()
                    .filter(|p| p.config.algo == algo)
                    .map(|p| Box::new(PolicyController::new(p.clone())) as Box<dyn Controller>)
                    .collect();
                if insts.is_empty() {
                    return Err(Error::config(
                        name.clone(),
                        format!("no --policy file was trained with --algo {name}"),
                    ));
                }
                ControllerGroup {
                    label: insts[0].name(),
                    instances: insts,
                }
            }
            "mfac" => ControllerGroup {
                label: "MFAC".into(),
                instances: vec![Box::new(Mfac::new(MfacConfig::default(), rig.arm.n()))],
            },
            "mfac-tuned" => {
                // Its tuning runs circle the rig's workspace; on a rig whose workspace sits at the
                // edge of reach (a bare URDF's auto view of a stretched-out home pose) they cannot
                // be built, and the error should say what to change.
                let t = tune_mfac_cached(rig).map_err(|e| {
                    Error::config(
                        "mfac-tuned",
                        format!(
                            "its tuning runs (the lissajous path and ten static targets around the \
                             workspace) do not fit arm `{}`: {e}; place the workspace where the \
                             arm moves freely around it (a rig file's [workspace] centre and \
                             scale) or leave mfac-tuned out of the controllers",
                            rig.arm.name
                        ),
                    )
                })?;
                ControllerGroup {
                    label: "MFAC (tuned)".into(),
                    instances: vec![Box::new(Mfac::labelled(
                        t.best,
                        rig.arm.n(),
                        "MFAC (tuned)",
                    ))],
                }
            }
            "ibvs" => ControllerGroup {
                label: "IBVS (calibrated)".into(),
                instances: vec![Box::new(Ibvs::new(rig.clone(), IbvsConfig::default()))],
            },
            "zero" => ControllerGroup {
                label: "zero".into(),
                instances: vec![Box::new(Zero)],
            },
            other => {
                return Err(Error::config(
                    other.to_string(),
                    format!("unknown controller (known: {CONTROLLERS})"),
                ));
            }
        };
        out.push(g);
    }
    Ok(out)
}
