//! `visor inspect`.

use anyhow::Context;
use serde::Serialize;
use visor_core::Rig;
use visor_core::camera::Visibility;
use visor_core::dataset;
use visor_core::eval::Experiment;
use visor_core::eval::experiments::episodes;

use crate::args::{FkArgs, InspectCommand};

pub fn run(c: InspectCommand) -> anyhow::Result<()> {
    match c {
        InspectCommand::Fk(a) => fk(a),
        InspectCommand::Episodes {
            arm,
            experiment,
            targets_seed,
        } => {
            let rig = Rig::resolve(&arm).context("--arm")?;
            let exp = Experiment::parse(&experiment).context("--experiment")?;
            let eps = episodes(&rig, &exp, targets_seed)?;
            let out: Vec<_> = eps
                .iter()
                .map(|e| {
                    serde_json::json!({
                        "label": e.label,
                        "start_q": e.start_q,
                        "start_q_full": rig.arm.full_q(&e.start_q),
                        "targets": e.targets,
                        "target_points": e.target_points.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
                    })
                })
                .collect();
            let doc = serde_json::json!({
                "experiment": exp.name(),
                "arm": rig.arm.name,
                "controlled": rig.arm.controlled,
                "convergence_threshold": exp.threshold(),
                "noise": exp.noisy(),
                "episodes": out,
            });
            println!("{}", serde_json::to_string(&doc)?);
            Ok(())
        }
        InspectCommand::Rig { arm } => {
            let rig = Rig::resolve(&arm)?;
            println!("{}", serde_json::to_string_pretty(&rig.spec())?);
            Ok(())
        }
        InspectCommand::Dataset { file, json } => {
            let ds = dataset::load(&file)?;
            let s = ds.summary();
            if json {
                println!("{}", serde_json::to_string_pretty(&s)?);
            } else {
                super::dataset::print_summary(&s);
            }
            Ok(())
        }
    }
}

/// The stable JSON of `visor inspect fk`.
#[derive(Serialize)]
struct FkOut {
    arm: String,
    /// Controlled joints as given (rad).
    q: Vec<f64>,
    /// Full joint vector, fixed joints included (rad).
    q_full: Vec<f64>,
    /// World-from-flange pose, row-major 4 × 4.
    pose: [[f64; 4]; 4],
    /// World position of the tracked tool point (m).
    tool_point: [f64; 3],
    /// (u px, v px, depth mm); null entries where not defined (behind the camera).
    features: [Option<f64>; 3],
    visible: bool,
    visibility: Visibility,
}

fn fk(mut a: FkArgs) -> anyhow::Result<()> {
    let rig = Rig::resolve(&a.arm)?;
    if a.q.is_empty() {
        a.q = rig.arm.home_controlled();
    }
    rig.arm
        .check(&a.q)
        .map_err(|e| anyhow::anyhow!("--q: {e}"))?;
    let pose = rig.arm.flange_pose(&a.q);
    let p = rig.arm.tool_point(&a.q);
    let proj = rig.camera.project(&p);
    let out = FkOut {
        arm: rig.arm.name.clone(),
        q: a.q.clone(),
        q_full: rig.arm.full_q(&a.q),
        pose: std::array::from_fn(|r| std::array::from_fn(|c| pose[(r, c)])),
        tool_point: [p.x, p.y, p.z],
        features: proj.features.map(|v| v.is_finite().then_some(v)),
        visible: proj.visible(),
        visibility: proj.visibility,
    };
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
