//! URDF arms: the serial chain from a base link to a tool link, read with `urdf-rs` and turned
//! into an [`ArmSpec`] of [`JointRow`]s.
//!
//! Fixed joints fold into the next movable joint's origin (and those after the last movable joint
//! into the tool point), so the arm has one joint per variable, as a DH arm does, and everything
//! downstream (dataset, controllers, policies) is the same for both.
//!
//! `urdf-rs` reports *what* is wrong (`invalid float literal`) but not *where*; when it refuses a
//! file, a second look with `roxmltree` finds the element and line, so the error names both.

use std::collections::{HashMap, HashSet};
use std::path::Path;

use nalgebra::{Matrix4, Rotation3, Translation3, Vector3};
use serde::{Deserialize, Serialize};

use super::arm::{ArmSpec, JointKind, JointRow};
use crate::error::{Error, Result};
use crate::geometry::Pose;

/// What a rig file says about an arm given as a URDF.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UrdfArmSource {
    /// The URDF file; relative paths are relative to the rig file.
    pub urdf: String,
    /// Name of the arm (default: the URDF's robot name).
    #[serde(default)]
    pub name: Option<String>,
    /// First link of the chain (default: the URDF's root link).
    #[serde(default)]
    pub base_link: Option<String>,
    /// The link the tracked point is fixed to (default: the leaf link at the end of the longest
    /// chain of movable joints from the base link, if there is exactly one).
    #[serde(default)]
    pub tool_link: Option<String>,
    /// Tracked point in the tool link's frame (metres).
    #[serde(default)]
    pub tool: [f64; 3],
    /// Names of the joints the controller moves (default: every movable joint of the chain).
    #[serde(default)]
    pub controlled: Option<Vec<String>>,
    /// Home pose, one value per movable joint of the chain, in chain order: degrees for revolute
    /// joints, millimetres for prismatic ones (default: 0 where the limits allow it, else the
    /// middle of the limits).
    #[serde(default)]
    pub home_deg: Option<Vec<f64>>,
    /// World-from-base-link pose.
    #[serde(default)]
    pub base: Pose,
}

impl UrdfArmSource {
    /// Every default taken: the URDF at `path`.
    pub fn file(path: &Path) -> Self {
        UrdfArmSource {
            urdf: path.display().to_string(),
            name: None,
            base_link: None,
            tool_link: None,
            tool: [0.0; 3],
            controlled: None,
            home_deg: None,
            base: Pose::default(),
        }
    }

    /// Reads the URDF (relative to `dir`) and builds the arm spec.
    pub fn resolve(&self, dir: &Path) -> Result<ArmSpec> {
        let path = dir.join(&self.urdf);
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        arm_from_urdf(&text, self).map_err(|e| match e {
            Error::InvalidConfig { field, reason } => {
                Error::bad_file(&path, format!("{field}: {reason}"))
            }
            other => other,
        })
    }
}

/// Limits given to a `continuous` joint, which has none in URDF: one turn either way of zero
/// keeps the random data collection and the controllers' clamping meaningful.
pub const CONTINUOUS_LIMIT: f64 = std::f64::consts::PI;

fn urdf_pose(p: &urdf_rs::Pose) -> Matrix4<f64> {
    let [r, pi, y] = p.rpy.0;
    // URDF's rpy is fixed-axis x, y, z: R = Rz(y) · Ry(p) · Rx(r), as nalgebra's Euler angles.
    Translation3::from(Vector3::from(p.xyz.0)).to_homogeneous()
        * Rotation3::from_euler_angles(r, pi, y).to_homogeneous()
}

fn rows(m: &Matrix4<f64>) -> [[f64; 4]; 4] {
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// Builds an arm spec from URDF text. Errors name the URDF element (`joint `j``, `link `l``).
pub fn arm_from_urdf(text: &str, src: &UrdfArmSource) -> Result<ArmSpec> {
    let robot = urdf_rs::read_from_string(text).map_err(|e| {
        let why = e.to_string();
        match locate_problem(text) {
            Some((element, problem)) => Error::config(element, format!("{problem} ({why})")),
            None => Error::config("urdf", format!("not a readable URDF: {why}")),
        }
    })?;
    let links: HashSet<&str> = robot.links.iter().map(|l| l.name.as_str()).collect();
    let mut parent_joint: HashMap<&str, &urdf_rs::Joint> = HashMap::new();
    for j in &robot.joints {
        for (role, link) in [("parent", &j.parent.link), ("child", &j.child.link)] {
            if !links.contains(link.as_str()) {
                return Err(Error::config(
                    format!("joint `{}`", j.name),
                    format!("its {role} link `{link}` is not a <link> of the URDF"),
                ));
            }
        }
        if let Some(other) = parent_joint.insert(j.child.link.as_str(), j) {
            return Err(Error::config(
                format!("link `{}`", j.child.link),
                format!(
                    "is the child of two joints (`{}` and `{}`): a URDF must be a tree",
                    other.name, j.name
                ),
            ));
        }
    }
    // Walking up from any link must end at a root; a cycle never does.
    for j in &robot.joints {
        let mut link = j.child.link.as_str();
        let mut steps = 0;
        while let Some(pj) = parent_joint.get(link) {
            link = pj.parent.link.as_str();
            steps += 1;
            if steps > robot.joints.len() {
                return Err(Error::config(
                    format!("joint `{}`", j.name),
                    "is part of a loop of joints: a URDF must be a tree",
                ));
            }
        }
    }
    let roots: Vec<&str> = robot
        .links
        .iter()
        .map(|l| l.name.as_str())
        .filter(|l| !parent_joint.contains_key(l))
        .collect();
    let base_link = match &src.base_link {
        Some(b) if !links.contains(b.as_str()) => {
            return Err(Error::config(
                "base_link",
                format!("`{b}` is not a <link> of the URDF"),
            ));
        }
        Some(b) => b.clone(),
        None => match roots.as_slice() {
            [one] => one.to_string(),
            [] => return Err(Error::config("urdf", "has no <link>")),
            many => {
                return Err(Error::config(
                    "base_link",
                    format!(
                        "the URDF has several root links ({}): name one",
                        many.join(", ")
                    ),
                ));
            }
        },
    };
    let tool_link = match &src.tool_link {
        Some(t) if !links.contains(t.as_str()) => {
            return Err(Error::config(
                "tool_link",
                format!("`{t}` is not a <link> of the URDF"),
            ));
        }
        Some(t) => t.clone(),
        None => deepest_link(&robot, &parent_joint, &base_link)?,
    };
    // The path from the tool link up to the base link, then reversed.
    let mut path = Vec::new();
    let mut link = tool_link.as_str();
    while link != base_link {
        let Some(j) = parent_joint.get(link) else {
            return Err(Error::config(
                "tool_link",
                format!("`{tool_link}` does not hang below base_link `{base_link}`"),
            ));
        };
        path.push(*j);
        link = j.parent.link.as_str();
    }
    path.reverse();

    let mut joints = Vec::new();
    let mut pending = Matrix4::identity();
    for j in path {
        let origin = pending * urdf_pose(&j.origin);
        let at = || format!("joint `{}`", j.name);
        let (kind, lower, upper) = match j.joint_type {
            urdf_rs::JointType::Fixed => {
                pending = origin;
                continue;
            }
            urdf_rs::JointType::Revolute => (JointKind::Revolute, j.limit.lower, j.limit.upper),
            urdf_rs::JointType::Continuous => {
                (JointKind::Revolute, -CONTINUOUS_LIMIT, CONTINUOUS_LIMIT)
            }
            urdf_rs::JointType::Prismatic => (JointKind::Prismatic, j.limit.lower, j.limit.upper),
            ref other => {
                return Err(Error::config(
                    at(),
                    format!(
                        "type {other:?} is not supported on the arm's chain (revolute, continuous, prismatic and fixed are)"
                    ),
                ));
            }
        };
        if j.mimic.is_some() {
            return Err(Error::config(
                at(),
                "mimic joints are not supported on the arm's chain",
            ));
        }
        if !(lower.is_finite() && upper.is_finite() && lower < upper) {
            return Err(Error::config(
                at(),
                format!(
                    "needs <limit lower=.. upper=..> with lower < upper, got {lower} .. {upper}"
                ),
            ));
        }
        let axis = Vector3::from(j.axis.xyz.0);
        if !(axis.norm() > 1e-9) || axis.iter().any(|v| !v.is_finite()) {
            return Err(Error::config(at(), "<axis xyz> must be a non-zero vector"));
        }
        joints.push(JointRow {
            name: j.name.clone(),
            kind,
            origin: rows(&origin),
            axis: axis.normalize().into(),
            lower,
            upper,
        });
        pending = Matrix4::identity();
    }
    if joints.is_empty() {
        return Err(Error::config(
            "tool_link",
            format!("no movable joint between `{base_link}` and `{tool_link}`"),
        ));
    }
    let tool = crate::kinematics::transform_point(&pending, &Vector3::from(src.tool));

    let controlled = match &src.controlled {
        None => (0..joints.len()).collect(),
        Some(names) => names
            .iter()
            .map(|n| {
                joints.iter().position(|j| &j.name == n).ok_or_else(|| {
                    Error::config(
                        "controlled",
                        format!(
                            "`{n}` is not a movable joint between `{base_link}` and `{tool_link}` (those are: {})",
                            joints.iter().map(|j| j.name.as_str()).collect::<Vec<_>>().join(", ")
                        ),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()?,
    };
    let home_deg = match &src.home_deg {
        Some(h) => h.clone(),
        None => joints
            .iter()
            .map(|j| {
                let v = if j.lower <= 0.0 && 0.0 <= j.upper {
                    0.0
                } else {
                    (j.lower + j.upper) / 2.0
                };
                match j.kind {
                    JointKind::Revolute => v.to_degrees(),
                    JointKind::Prismatic => v * 1000.0,
                }
            })
            .collect(),
    };
    Ok(ArmSpec {
        name: src.name.clone().unwrap_or_else(|| robot.name.clone()),
        links: Vec::new(),
        joints,
        controlled,
        home_deg,
        tool: tool.into(),
        base: src.base.clone(),
    })
}

/// The link with the most movable joints between it and `base`; an error if two tie.
fn deepest_link(
    robot: &urdf_rs::Robot,
    parent_joint: &HashMap<&str, &urdf_rs::Joint>,
    base: &str,
) -> Result<String> {
    let mut best: Vec<(usize, &str)> = Vec::new();
    for l in &robot.links {
        let mut link = l.name.as_str();
        let mut movable = 0;
        let mut below_base = link == base;
        while let Some(j) = parent_joint.get(link) {
            if j.joint_type != urdf_rs::JointType::Fixed {
                movable += 1;
            }
            link = j.parent.link.as_str();
            if link == base {
                below_base = true;
                break;
            }
        }
        if below_base {
            best.push((movable, l.name.as_str()));
        }
    }
    let top = best.iter().map(|b| b.0).max().unwrap_or(0);
    // The leaf of the deepest chain: fixed links hanging off the last movable link (a flange, a
    // tool frame) tie with it in movable joints, and the end of that fixed run is the tool link.
    let has_child: HashSet<&str> = robot
        .joints
        .iter()
        .map(|j| j.parent.link.as_str())
        .collect();
    let ends: Vec<&str> = best
        .iter()
        .filter(|b| b.0 == top && !has_child.contains(b.1))
        .map(|b| b.1)
        .collect();
    match ends.as_slice() {
        [one] => Ok(one.to_string()),
        _ => Err(Error::config(
            "tool_link",
            format!(
                "the URDF's chain from `{base}` branches (ends: {}): name the tool link",
                ends.join(", ")
            ),
        )),
    }
}

/// Finds the first element a URDF reader would refuse: `(element, problem)`, with its line.
fn locate_problem(text: &str) -> Option<(String, String)> {
    let doc = match roxmltree::Document::parse(text) {
        Ok(d) => d,
        Err(e) => return Some(("urdf".into(), format!("not well-formed XML: {e}"))),
    };
    let line = |n: roxmltree::Node| doc.text_pos_at(n.range().start).row;
    let floats = |s: &str, k: usize| {
        let v: Vec<&str> = s.split_whitespace().collect();
        v.len() == k && v.iter().all(|x| x.parse::<f64>().is_ok())
    };
    let root = doc.root_element();
    if root.tag_name().name() != "robot" {
        return Some((
            format!("<{}> (line {})", root.tag_name().name(), line(root)),
            "the root element must be <robot>".into(),
        ));
    }
    for n in root.children().filter(|n| n.is_element()) {
        let tag = n.tag_name().name();
        let name = n.attribute("name");
        let at = format!("{tag} `{}` (line {})", name.unwrap_or("?"), line(n));
        if (tag == "link" || tag == "joint") && name.is_none() {
            return Some((at, "has no name attribute".into()));
        }
        if tag != "joint" {
            continue;
        }
        const TYPES: &[&str] = &[
            "revolute",
            "continuous",
            "prismatic",
            "fixed",
            "floating",
            "planar",
            "spherical",
        ];
        match n.attribute("type") {
            Some(t) if TYPES.contains(&t) => {}
            Some(t) => return Some((at, format!("unknown joint type `{t}`"))),
            None => return Some((at, "has no type attribute".into())),
        }
        for need in ["parent", "child"] {
            let ok = n
                .children()
                .any(|c| c.tag_name().name() == need && c.attribute("link").is_some());
            if !ok {
                return Some((at, format!("needs <{need} link=\"...\"/>")));
            }
        }
        for c in n.children().filter(|c| c.is_element()) {
            let checks: &[(&str, usize)] = match c.tag_name().name() {
                "origin" => &[("xyz", 3), ("rpy", 3)],
                "axis" => &[("xyz", 3)],
                "limit" => &[("lower", 1), ("upper", 1), ("effort", 1), ("velocity", 1)],
                _ => &[],
            };
            for &(attr, k) in checks {
                if let Some(v) = c.attribute(attr)
                    && !floats(v, k)
                {
                    return Some((
                        at,
                        format!(
                            "<{} {attr}=\"{v}\"> must be {k} number{}",
                            c.tag_name().name(),
                            if k > 1 { "s" } else { "" }
                        ),
                    ));
                }
            }
            if c.tag_name().name() == "limit" && c.attribute("velocity").is_none() {
                return Some((at, "<limit> needs a velocity attribute".into()));
            }
        }
    }
    None
}
