//! The paper's experiments (§4.2–4.3) as episodes: a start pose and a target for every step.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::Serialize;

use crate::camera::Features;
use crate::env::trajectory::Path3;
use crate::error::{Error, Result};
use crate::rig::Rig;

/// Which experiment.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Experiment {
    /// eq. (19), puma560 in the paper.
    Spiral,
    /// eq. (20).
    Circle,
    /// A Lissajous path used only for tuning (never in the reported tables).
    Lissajous,
    /// Table 5: start at (440, 254, 870), ten fixed targets, result read at step 50 (wpr1; other
    /// rigs get ten seeded random reachable targets).
    Static,
    /// Table 6: many random reachable static targets, from Table 5's start on the wpr1, else
    /// from the home pose if it puts the tool among the targets, else from the workspace centre.
    StaticRandom,
    /// Figure 8: a near-linear path at about 0.05 m/s, depth-camera noise on.
    TrackingLinear,
    /// Figure 9: curves, straight lines and sharp V turns at about 0.05 m/s, noise on.
    TrackingComplex,
    /// A user trajectory: CSV rows `time,x,y,z` (s, m, world frame).
    Csv(PathBuf),
}

pub const NAMES: &str =
    "spiral, circle, lissajous, static, static-random, tracking-linear, tracking-complex, csv:FILE";

impl Experiment {
    /// Parses `spiral`, `circle`, `static`, `static-random`, `tracking-linear`,
    /// `tracking-complex` or `csv:FILE`.
    pub fn parse(s: &str) -> Result<Self> {
        Ok(match s {
            "spiral" => Experiment::Spiral,
            "circle" => Experiment::Circle,
            "lissajous" => Experiment::Lissajous,
            "static" => Experiment::Static,
            "static-random" => Experiment::StaticRandom,
            "tracking-linear" => Experiment::TrackingLinear,
            "tracking-complex" => Experiment::TrackingComplex,
            _ => match s.strip_prefix("csv:") {
                Some(p) if !p.is_empty() => Experiment::Csv(PathBuf::from(p)),
                _ => {
                    return Err(Error::config(
                        "experiment",
                        format!("unknown experiment `{s}` (known: {NAMES})"),
                    ));
                }
            },
        })
    }

    pub fn name(&self) -> String {
        match self {
            Experiment::Spiral => "spiral".into(),
            Experiment::Circle => "circle".into(),
            Experiment::Lissajous => "lissajous".into(),
            Experiment::Static => "static".into(),
            Experiment::StaticRandom => "static-random".into(),
            Experiment::TrackingLinear => "tracking-linear".into(),
            Experiment::TrackingComplex => "tracking-complex".into(),
            Experiment::Csv(p) => format!("csv:{}", p.display()),
        }
    }

    /// Whether the depth camera's noise is on (the paper's WPR1 experiments are on real hardware).
    pub fn noisy(&self) -> bool {
        matches!(
            self,
            Experiment::TrackingLinear | Experiment::TrackingComplex
        )
    }

    /// Whether the targets are fixed points (positioning) rather than a moving path.
    pub fn is_static(&self) -> bool {
        matches!(self, Experiment::Static | Experiment::StaticRandom)
    }

    /// Error below which a run counts as converged (feature units: px and mm).
    pub fn threshold(&self) -> f64 {
        if self.is_static() { 5.0 } else { 10.0 }
    }
}

/// One episode: start joints and the target features for steps 1..=N.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    pub label: String,
    pub start_q: Vec<f64>,
    pub targets: Vec<Features>,
    /// World points of the targets (for the 3-D figures).
    pub target_points: Vec<Vector3<f64>>,
}

/// Control period of the simulated tracking experiments (s).
pub const DT_SIM: f64 = 0.05;
/// Control period of the WPR1 tracking experiments (s).
pub const DT_WPR1: f64 = 0.1;
/// Target speed of the dynamic tracking experiments (m/s).
pub const TRACK_SPEED: f64 = 0.05;
/// Steps of a static positioning run (the paper reads the result at step 50).
pub const STATIC_STEPS: usize = 50;

/// Table 5: the start features and the ten targets.
pub const TABLE5_START: Features = [440.0, 254.0, 870.0];
pub const TABLE5_TARGETS: [Features; 10] = [
    [410.0, 235.0, 840.0],
    [530.0, 213.0, 818.0],
    [450.0, 250.0, 850.0],
    [510.0, 220.0, 890.0],
    [500.0, 200.0, 900.0],
    [515.0, 232.0, 795.0],
    [520.0, 180.0, 780.0],
    [480.0, 270.0, 820.0],
    [390.0, 300.0, 800.0],
    [460.0, 300.0, 790.0],
];

/// Where tracking runs start: this offset (m) from the path's first point, so every controller
/// has to converge onto the path first, as in the paper's figures.
pub const START_OFFSET: [f64; 3] = [0.03, 0.03, 0.03];

/// A tracking run's start pose is not taken within this much (rad, 3°, about one step of the
/// action bound) of a joint limit while another pose reaches the same point with more room.
const START_MARGIN: f64 = 3.0 * std::f64::consts::PI / 180.0;

/// The start pose for the point `p`: [`Rig::joints_for_point`]'s pose, unless it has a joint
/// within [`START_MARGIN`] of a limit; then the pose found with the most room. Any pose within
/// tolerance reaches `p`, so the least error picks among them arbitrarily, and one pressed
/// against a limit can leave no controller a way onto the path: a 0.1 m circle through
/// (0.6, −0.1, −0.025) m on the puma560 started at q2 = −44.1° (limit −45°) and every
/// controller stayed 100 px off it. No built-in experiment's start is that close (the nearest,
/// wpr1 tracking-complex, has 4.2°), so their starts are unchanged.
fn start_joints(rig: &Rig, p: &Vector3<f64>) -> Option<Vec<f64>> {
    let found = rig.joint_solutions(p, 1e-4);
    let best = found
        .iter()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(q, _)| q.clone())?;
    if rig.limit_margin(&best) >= START_MARGIN {
        return Some(best);
    }
    found
        .into_iter()
        .map(|(q, _)| q)
        .max_by(|a, b| rig.limit_margin(a).total_cmp(&rig.limit_margin(b)))
}

fn reach(rig: &Rig, p: &Vector3<f64>, what: &str) -> Result<Vec<f64>> {
    rig.joints_for_point(p, 1e-4).ok_or_else(|| Error::NoConvergence {
        what: what.into(),
        reason: format!("point ({:.3}, {:.3}, {:.3}) m is not reachable inside the joint limits and visible", p.x, p.y, p.z),
    })
}

fn project_all(rig: &Rig, pts: &[Vector3<f64>], what: &str) -> Result<Vec<Features>> {
    pts.iter()
        .enumerate()
        .map(|(i, p)| {
            let pr = rig.camera.project(p);
            if pr.visible() {
                Ok(pr.features)
            } else {
                Err(Error::config(
                    what,
                    format!(
                        "target {i} at ({:.3}, {:.3}, {:.3}) m is not visible to the camera",
                        p.x, p.y, p.z
                    ),
                ))
            }
        })
        .collect()
}

fn tracking_episode(rig: &Rig, label: &str, pts: Vec<Vector3<f64>>) -> Result<Episode> {
    // Visibility first: a projection per point, where reach takes inverse kinematics.
    let targets = project_all(rig, &pts, label)?;
    let first = pts[0];
    let start_pt = first + Vector3::from(START_OFFSET);
    let start_q = match start_joints(rig, &start_pt) {
        Some(q) => q,
        None => reach(rig, &first, label)?,
    };
    // Consecutive points of a path lie close together, so the joints found for one start the
    // search for the next (a few iterations; the first from the start pose, 3 cm away); the
    // spread starts of `joints_for_point` (eight searches of up to 200 iterations) run only
    // where that fails. A 5,000-point CSV path was checked in 8 s before, most of `visor
    // eval`'s time on it.
    let mut last = Some(start_q.clone());
    for (i, p) in pts.iter().enumerate() {
        let warm = last
            .as_ref()
            .map(|q| rig.arm.ik_position(p, q, 200))
            .filter(|(q, err)| *err < 1e-3 && rig.observe(q).visible())
            .map(|(q, _)| q);
        last = warm.or_else(|| rig.joints_for_point(p, 1e-3));
        if last.is_none() {
            return Err(Error::config(
                label,
                format!(
                    "target {i} at ({:.3}, {:.3}, {:.3}) m is out of the arm's reach",
                    p.x, p.y, p.z
                ),
            ));
        }
    }
    Ok(Episode {
        label: label.into(),
        start_q,
        targets,
        target_points: pts,
    })
}

/// Points along a polyline (unit workspace frame) at constant speed.
fn polyline(rig: &Rig, way: &[[f64; 3]], speed: f64, dt: f64) -> Vec<Vector3<f64>> {
    let w: Vec<Vector3<f64>> = way
        .iter()
        .map(|p| rig.workspace.to_world(&Vector3::from(*p)))
        .collect();
    let step = speed * dt;
    let mut out = Vec::new();
    let mut carried = step;
    for seg in w.windows(2) {
        let len = (seg[1] - seg[0]).norm();
        let mut s = carried;
        while s <= len {
            out.push(seg[0] + (seg[1] - seg[0]) * (s / len));
            s += step;
        }
        carried = s - len;
    }
    out
}

/// A smooth near-linear path: a line with a gentle bow (unit frame).
fn near_linear() -> Vec<[f64; 3]> {
    (0..=20)
        .map(|i| {
            let s = i as f64 / 20.0;
            [
                -0.7 + 1.4 * s,
                -0.45 + 0.9 * s + 0.12 * (std::f64::consts::PI * s).sin(),
                -0.25 + 0.5 * s,
            ]
        })
        .collect()
}

/// Curves, straight lines and sharp V turns (unit frame).
fn complex() -> Vec<[f64; 3]> {
    let mut w: Vec<[f64; 3]> = (0..=12)
        .map(|i| {
            let a = std::f64::consts::PI * (1.0 - i as f64 / 12.0);
            [-0.35 + 0.35 * a.cos(), 0.1 + 0.45 * a.sin(), 0.1]
        })
        .collect();
    w.extend([
        [0.0, -0.5, 0.0],
        [0.25, 0.45, -0.1],
        [0.5, -0.5, -0.1],
        [0.7, 0.3, 0.1],
        [0.2, 0.3, 0.25],
    ]);
    w
}

/// Builds the episodes of an experiment on a rig; `seed` picks the random targets.
pub fn episodes(rig: &Rig, exp: &Experiment, seed: u64) -> Result<Vec<Episode>> {
    match exp {
        Experiment::Spiral | Experiment::Circle | Experiment::Lissajous => {
            let path = match exp {
                Experiment::Spiral => Path3::Spiral,
                Experiment::Circle => Path3::Circle,
                _ => Path3::Lissajous,
            };
            let n = (path.duration() / DT_SIM).round() as usize;
            let pts: Vec<_> = (1..=n)
                .map(|k| rig.workspace.to_world(&path.at(k as f64 * DT_SIM)))
                .collect();
            // Start from the offset of the path's point at t = 0, not of step 1's target.
            let mut ep = tracking_episode(rig, &exp.name(), pts)?;
            let p0 = rig.workspace.to_world(&path.at(0.0)) + Vector3::from(START_OFFSET);
            if let Some(q) = start_joints(rig, &p0) {
                ep.start_q = q;
            }
            Ok(vec![ep])
        }
        Experiment::TrackingLinear | Experiment::TrackingComplex => {
            let way = if *exp == Experiment::TrackingLinear {
                near_linear()
            } else {
                complex()
            };
            Ok(vec![tracking_episode(
                rig,
                &exp.name(),
                polyline(rig, &way, TRACK_SPEED, DT_WPR1),
            )?])
        }
        Experiment::Static => {
            let (start, targets): (Features, Vec<Features>) = if rig.arm.name == "wpr1" {
                (TABLE5_START, TABLE5_TARGETS.to_vec())
            } else {
                (centre_start(rig, "static")?, random_targets(rig, 10, seed)?)
            };
            static_episodes(rig, start, &targets)
        }
        Experiment::StaticRandom => {
            let targets = random_targets(rig, 30, seed)?;
            let start = if rig.arm.name == "wpr1" {
                TABLE5_START
            } else {
                let home = rig.arm.home_controlled();
                if (rig.arm.tool_point(&home) - centre(rig)).norm() < TARGET_RADIUS {
                    rig.observe(&home).features
                } else {
                    centre_start(rig, "static-random")?
                }
            };
            let start = if rig.joints_for_features(&start, 1e-4).is_some() {
                start
            } else {
                targets[0]
            };
            static_episodes(rig, start, &targets)
        }
        Experiment::Csv(path) => Ok(vec![csv_episode(rig, path)?]),
    }
}

/// The features at the workspace centre: where a static run starts on a rig whose home pose
/// does not already put the tool among the targets. A home pose need not be a working pose: the
/// puma560's (all zeros, as a URDF's zero pose often is) holds the tool 0.46 m above its
/// workspace, and from there even calibrated IBVS runs into a joint limit short of most targets.
fn centre_start(rig: &Rig, what: &str) -> Result<Features> {
    let q = rig
        .joints_for_point(&centre(rig), 1e-4)
        .ok_or_else(|| Error::config(what, "the workspace centre is not reachable"))?;
    Ok(rig.observe(&q).features)
}

/// The workspace centre in the world frame: the middle of the random static targets.
fn centre(rig: &Rig) -> Vector3<f64> {
    Vector3::from(rig.workspace.centre)
}

fn static_episodes(rig: &Rig, start: Features, targets: &[Features]) -> Result<Vec<Episode>> {
    let start_q = rig.joints_for_features(&start, 1e-4).ok_or_else(|| {
        Error::config(
            "static",
            format!(
                "start features {start:?} are not reachable on arm `{}`",
                rig.arm.name
            ),
        )
    })?;
    targets
        .iter()
        .enumerate()
        .map(|(i, t)| {
            if rig.joints_for_features(t, 1e-3).is_none() {
                return Err(Error::config(
                    "static",
                    format!("target {i} {t:?} is not reachable"),
                ));
            }
            Ok(Episode {
                label: format!("target {}", i + 1),
                start_q: start_q.clone(),
                targets: vec![*t; STATIC_STEPS],
                target_points: vec![rig.camera.unproject(t); STATIC_STEPS],
            })
        })
        .collect()
}

/// How far from the workspace centre (m) random static targets lie.
pub const TARGET_RADIUS: f64 = 0.15;

/// Random static targets: features of random joint vectors within limits, kept when visible
/// away from the image border, within [`TARGET_RADIUS`] of the workspace centre (where the arm
/// works).
pub fn random_targets(rig: &Rig, count: usize, seed: u64) -> Result<Vec<Features>> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ 0x0057_471c);
    let lims = rig.arm.controlled_limits();
    let centre = centre(rig);
    let (w, h) = (
        rig.camera.intrinsics.width as f64,
        rig.camera.intrinsics.height as f64,
    );
    let mut out = Vec::new();
    for _ in 0..2_000_000 {
        if out.len() == count {
            return Ok(out);
        }
        let q: Vec<f64> = lims
            .iter()
            .map(|&(lo, hi)| rng.random_range(lo..hi))
            .collect();
        let p = rig.arm.tool_point(&q);
        let pr = rig.camera.project(&p);
        let [u, v, _] = pr.features;
        if pr.visible()
            && (p - centre).norm() < TARGET_RADIUS
            && u > 0.1 * w
            && u < 0.9 * w
            && v > 0.1 * h
            && v < 0.9 * h
        {
            out.push(pr.features);
        }
    }
    Err(Error::config(
        "static-random",
        "could not find enough reachable, visible targets near the workspace centre",
    ))
}

/// Reads a `time,x,y,z` CSV (a header line is allowed) and samples one target per row.
pub fn csv_episode(rig: &Rig, path: &Path) -> Result<Episode> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let bad = |line: usize, r: String| Error::bad_file(path, format!("line {line}: {r}"));
    let mut pts = Vec::new();
    let mut last_t = f64::NEG_INFINITY;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if pts.is_empty() && fields.first().is_some_and(|f| f.parse::<f64>().is_err()) {
            continue; // header
        }
        if fields.len() != 4 {
            return Err(bad(
                i + 1,
                format!("expected 4 columns time,x,y,z, got {}", fields.len()),
            ));
        }
        let v: Vec<f64> = fields
            .iter()
            .map(|f| f.parse::<f64>().ok().filter(|x| x.is_finite()))
            .collect::<Option<_>>()
            .ok_or_else(|| bad(i + 1, format!("non-numeric value in `{line}`")))?;
        if v[0] <= last_t {
            return Err(bad(i + 1, format!("time {} does not increase", v[0])));
        }
        last_t = v[0];
        pts.push(Vector3::new(v[1], v[2], v[3]));
    }
    if pts.len() < 2 {
        return Err(Error::bad_file(path, "needs at least 2 rows of time,x,y,z"));
    }
    tracking_episode(rig, &format!("csv:{}", path.display()), pts)
        .map_err(|e| Error::bad_file(path, e.to_string()))
}
