//! `visor inspect`.

use anyhow::Context;
use serde::Serialize;
use visor_core::Rig;
use visor_core::algo::{PolicySummary, load_policy};
use visor_core::camera::Visibility;
use visor_core::dataset;
use visor_core::eval::Experiment;
use visor_core::eval::diagnose::{PolicyOneStep, StepBin, policy_one_step};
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
        InspectCommand::Policy {
            file,
            json,
            cases,
            seed,
        } => policy(&file, json, cases, seed),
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

/// `visor inspect policy`: the file's summary and, unless `cases` is 0, its one-step test.
fn policy(file: &std::path::Path, json: bool, cases: usize, seed: u64) -> anyhow::Result<()> {
    let p = load_policy(file)?;
    let summary = PolicySummary::of(&p);
    let test = (cases > 0)
        .then(|| policy_one_step(&p, cases, seed))
        .transpose()?;
    if json {
        let doc = serde_json::json!({
            "file": file,
            "policy": summary,
            "one_step": test,
        });
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }
    print_policy(&summary);
    if let Some(t) = &test {
        print_one_step(t);
    }
    Ok(())
}

fn print_policy(s: &PolicySummary) {
    let c = &s.config;
    // The target rule as config files spell it (serde), not its Rust name.
    let target = serde_json::to_value(c.target)
        .ok()
        .and_then(|v| v.as_str().map(String::from))
        .unwrap_or_default();
    println!(
        "algorithm          {} ({} critics, target {target}), {} of {} training steps, batch {}",
        s.algorithm, s.critics, s.trained_steps, c.steps, c.batch
    );
    println!(
        "rig                {}, {} controlled joints; camera {}x{} px, fx {:.1}",
        s.arm, s.controlled_joints, s.camera.width, s.camera.height, s.camera.fx
    );
    let input = match s.encoding {
        visor_core::algo::StateEncoding::Error => "[f, clip(f* - f), q]",
        visor_core::algo::StateEncoding::Raw => "[f, f*, q] (raw)",
    };
    let clip = if s.error_clip.is_finite() {
        format!("error clip {:.2} feature units", s.error_clip)
    } else {
        "no error clip".into()
    };
    println!("input              {input}, {clip}, normalised by obs_mean / obs_std");
    println!(
        "network            {} (ReLU; output {} rad * tanh), {} parameters",
        s.widths
            .iter()
            .map(|w| w.to_string())
            .collect::<Vec<_>>()
            .join("-"),
        s.action_bound,
        s.parameters
    );
    let tensors: Vec<String> = s
        .tensors
        .iter()
        .map(|t| format!("{} {:?}", t.name, t.shape))
        .collect();
    println!("tensors            {}", tensors.join(", "));
}

fn print_one_step(t: &PolicyOneStep) {
    println!(
        "one-step test      share of the feature error one action removes (1 = all), {} cases a bin, seed {}",
        t.cases, t.seed
    );
    println!("  bin   start error   policy            IBVS (calibrated)");
    let cell = |b: &StepBin| format!("{:.3} ± {:.3}", b.removed.mean, b.removed.ci95);
    for (p, i) in t.policy.iter().zip(&t.ibvs) {
        println!(
            "  {:<5} {:>11.1}   {:<17} {}",
            p.bin,
            p.start_error,
            cell(p),
            cell(i)
        );
    }
}
