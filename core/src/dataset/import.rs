//! Recorded robot data into a dataset: rows of `episode, t, q1..qn, u, v, depth` (CSV or `.npz`),
//! recombined exactly as simulated episodes are.
//!
//! On a real robot the camera loses the marker now and then. Collection discards an episode that
//! loses the feature; an import does the same by default (`FeatureLoss::Discard`), or splits the
//! episode at each lost row (`FeatureLoss::Split`), since every visible run of a recording is
//! still a valid stretch of random motion. Steps larger than the action bound cannot be one
//! action of the policy, so the episode is cut there too. What was dropped and why is reported.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::Dataset;
use super::collect::{CollectConfig, Episode};
use super::recombine::RecombineConfig;
use crate::camera::Features;
use crate::env::EnvConfig;
use crate::error::{Error, Result};
use crate::rig::Rig;

/// What to do with an episode in which the feature was lost (empty or NaN u, v, depth).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FeatureLoss {
    /// Drop the whole episode, as collection does.
    #[default]
    Discard,
    /// Keep every visible run of two rows or more as an episode of its own.
    Split,
}

/// What an import kept and dropped (stored in the dataset's metadata and printed).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ImportReport {
    /// The file the rows came from.
    pub file: String,
    pub rows: usize,
    pub episodes_in_file: usize,
    /// Episodes (or, with `split`, runs) kept, and their rows.
    pub episodes_kept: usize,
    pub rows_kept: usize,
    /// Rows whose features were lost.
    pub feature_lost_rows: usize,
    /// Episodes discarded because they lost the feature (`discard`).
    pub episodes_discarded: usize,
    /// Rows of those episodes.
    pub rows_discarded: usize,
    /// Steps where some joint moved more than the action bound: the episode is cut there.
    pub steps_over_bound: usize,
    /// Runs of a single row (no transition can be made from them).
    pub single_rows: usize,
    pub feature_loss: FeatureLoss,
}

/// One parsed row, with the line it came from (1-based, for errors).
struct Row {
    line: usize,
    episode: i64,
    t: f64,
    q: Vec<f64>,
    f: Option<Features>,
}

fn layout(n: usize) -> String {
    let qs: Vec<String> = (1..=n).map(|j| format!("q{j}")).collect();
    format!("episode, t, {}, u, v, depth", qs.join(", "))
}

/// Reads CSV rows (`episode, t, q1..qn, u, v, depth`; a header line is optional; u, v, depth
/// empty or `nan` where the feature was lost).
fn parse_csv(text: &str, n: usize, path: &Path) -> Result<Vec<Row>> {
    let width = 2 + n + 3;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let at = i + 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if rows.is_empty() && cells[0].parse::<f64>().is_err() {
            // The header: it must name the layout the rig implies.
            if cells.len() != width {
                return Err(Error::bad_file(
                    path,
                    format!(
                        "line {at}: the header has {} columns, the rig's layout has {width} ({})",
                        cells.len(),
                        layout(n)
                    ),
                ));
            }
            continue;
        }
        if cells.len() != width {
            return Err(Error::bad_file(
                path,
                format!(
                    "line {at}: {} columns where the rig's layout has {width} ({})",
                    cells.len(),
                    layout(n)
                ),
            ));
        }
        let num = |c: usize, name: &str| -> Result<f64> {
            cells[c].parse::<f64>().map_err(|_| {
                Error::bad_file(
                    path,
                    format!("line {at}: column `{name}` is `{}`, not a number", cells[c]),
                )
            })
        };
        let ep = num(0, "episode")?;
        let t = num(1, "t")?;
        let mut q = Vec::with_capacity(n);
        for j in 0..n {
            q.push(num(2 + j, &format!("q{}", j + 1))?);
        }
        let mut f = [0.0; 3];
        let mut lost = false;
        for (c, name) in ["u", "v", "depth"].iter().enumerate() {
            let cell = cells[2 + n + c];
            if cell.is_empty() || cell.eq_ignore_ascii_case("nan") {
                lost = true;
            } else {
                f[c] = num(2 + n + c, name)?;
                lost |= !f[c].is_finite();
                check_feature(f[c], name, at, path)?;
            }
        }
        rows.push(Row {
            line: at,
            episode: episode_id(ep, at, path)?,
            t,
            q,
            f: (!lost).then_some(f),
        });
    }
    Ok(rows)
}

/// Pixels and millimetres far beyond any camera are a logging fault, not a feature (and would
/// overflow the dataset's f32 rewards).
const MAX_FEATURE: f64 = 1e9;

fn check_feature(v: f64, name: &str, at: usize, path: &Path) -> Result<()> {
    if v.is_finite() && v.abs() > MAX_FEATURE {
        return Err(Error::bad_file(
            path,
            format!(
                "line {at}: {name} = {v} is not a plausible feature (|{name}| > {MAX_FEATURE:e})"
            ),
        ));
    }
    Ok(())
}

fn episode_id(v: f64, at: usize, path: &Path) -> Result<i64> {
    if v.fract() != 0.0 || !v.is_finite() || v.abs() > 1e15 {
        return Err(Error::bad_file(
            path,
            format!("line {at}: episode `{v}` is not an integer"),
        ));
    }
    Ok(v as i64)
}

/// The `.npz` table `rows` (N × (2 + n + 3), float32 or float64; NaN features where lost).
/// "Line" in errors is the row index + 1.
fn parse_npz(path: &Path, n: usize) -> Result<Vec<Row>> {
    let (data, cols) = super::npz::load_npz_table(path, "rows")?;
    let width = 2 + n + 3;
    if cols != width {
        return Err(Error::bad_file(
            path,
            format!(
                "`rows` has {cols} columns where the rig's layout has {width} ({})",
                layout(n)
            ),
        ));
    }
    let mut rows = Vec::with_capacity(data.len() / width.max(1));
    for (i, r) in data.chunks_exact(width).enumerate() {
        let at = i + 1;
        let f = [r[2 + n], r[3 + n], r[4 + n]];
        for (v, name) in f.iter().zip(["u", "v", "depth"]) {
            check_feature(*v, name, at, path)?;
        }
        rows.push(Row {
            line: at,
            episode: episode_id(r[0], at, path)?,
            t: r[1],
            q: r[2..2 + n].to_vec(),
            f: f.iter().all(|v| v.is_finite()).then_some(f),
        });
    }
    Ok(rows)
}

/// Imports recorded rows for `rig`: validates them (time increasing within an episode, joints
/// finite and inside the rig's limits, features finite), cuts and drops as [`FeatureLoss`] and
/// the action bound say, and recombines the episodes.
pub fn import(
    path: &Path,
    rig: &Rig,
    env: &EnvConfig,
    recombine_cfg: &RecombineConfig,
    feature_loss: FeatureLoss,
) -> Result<(Dataset, ImportReport)> {
    env.validate()?;
    let n = rig.arm.n();
    let is_npz = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("npz"));
    let rows = if is_npz {
        parse_npz(path, n)?
    } else {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        parse_csv(&text, n, path)?
    };
    if rows.is_empty() {
        return Err(Error::bad_file(path, "holds no data rows"));
    }
    let lims = rig.arm.controlled_limits();
    let what = if is_npz { "row" } else { "line" };
    // Episodes already ended: one that starts again is split across the file.
    let mut finished = std::collections::HashSet::new();
    for (k, r) in rows.iter().enumerate() {
        if !r.t.is_finite() {
            return Err(Error::bad_file(
                path,
                format!("{what} {}: t is not finite", r.line),
            ));
        }
        if k > 0 && rows[k - 1].episode == r.episode && !(r.t > rows[k - 1].t) {
            return Err(Error::bad_file(
                path,
                format!(
                    "{what} {}: t = {} does not increase (the previous row of episode {} has t = {})",
                    r.line,
                    r.t,
                    r.episode,
                    rows[k - 1].t
                ),
            ));
        }
        if k > 0 && rows[k - 1].episode != r.episode {
            finished.insert(rows[k - 1].episode);
            if finished.contains(&r.episode) {
                return Err(Error::bad_file(
                    path,
                    format!(
                        "{what} {}: episode {} starts again after other episodes (rows of one episode must be together)",
                        r.line, r.episode
                    ),
                ));
            }
        }
        for (j, (&v, &(lo, hi))) in r.q.iter().zip(&lims).enumerate() {
            if !(v >= lo && v <= hi) {
                return Err(Error::bad_file(
                    path,
                    format!(
                        "{what} {}: q{} = {v} is outside the rig's limits [{lo:.6}, {hi:.6}] rad (joint `{}`)",
                        r.line,
                        j + 1,
                        joint_name(rig, j)
                    ),
                ));
            }
        }
    }

    let mut report = ImportReport {
        file: path.display().to_string(),
        rows: rows.len(),
        feature_loss,
        ..Default::default()
    };
    let bound = env.action_bound;
    let mut episodes: Vec<Episode> = Vec::new();
    let mut start = 0;
    while start < rows.len() {
        let id = rows[start].episode;
        let end = start + rows[start..].iter().take_while(|r| r.episode == id).count();
        let ep = &rows[start..end];
        report.episodes_in_file += 1;
        let lost = ep.iter().filter(|r| r.f.is_none()).count();
        report.feature_lost_rows += lost;
        if lost > 0 && feature_loss == FeatureLoss::Discard {
            report.episodes_discarded += 1;
            report.rows_discarded += ep.len();
        } else {
            // Runs of visible rows, cut where a step exceeds the action bound.
            let mut run = Episode::default();
            let mut close = |run: &mut Episode, report: &mut ImportReport| {
                let run = std::mem::take(run);
                match run.q.len() {
                    0 => {}
                    1 => report.single_rows += 1,
                    len => {
                        report.episodes_kept += 1;
                        report.rows_kept += len;
                        episodes.push(run);
                    }
                }
            };
            for r in ep {
                let Some(f) = r.f else {
                    close(&mut run, &mut report);
                    continue;
                };
                if let Some(prev) = run.q.last()
                    && prev.iter().zip(&r.q).any(|(a, b)| (a - b).abs() > bound)
                {
                    report.steps_over_bound += 1;
                    close(&mut run, &mut report);
                }
                run.q.push(r.q.clone());
                run.f.push(f);
            }
            close(&mut run, &mut report);
        }
        start = end;
    }
    if episodes.is_empty() {
        return Err(Error::bad_file(
            path,
            format!(
                "no episode survived: {} of {} rows lost the feature, {} steps exceeded the action bound of {bound} rad{}",
                report.feature_lost_rows,
                report.rows,
                report.steps_over_bound,
                if feature_loss == FeatureLoss::Discard && report.feature_lost_rows > 0 {
                    " (--feature-loss split keeps the visible runs)"
                } else {
                    ""
                }
            ),
        ));
    }
    // Not collected: the episode count and the longest episode, the rest at defaults.
    let collect = CollectConfig::walks(
        report.episodes_in_file,
        episodes.iter().map(|e| e.q.len() - 1).max().unwrap_or(0),
    );
    let discarded = (report.episodes_discarded, report.rows_discarded);
    let counted =
        super::recombine::Budget::of(recombine_cfg, env.action_bound, rig.arm.n(), &episodes);
    let ds = super::from_episodes(
        rig,
        env,
        collect,
        counted,
        &episodes,
        discarded,
        Some(report.clone()),
    )?;
    ds.validate()
        .map_err(|e| Error::bad_file(path, format!("the imported dataset is invalid: {e}")))?;
    Ok((ds, report))
}

fn joint_name(rig: &Rig, j: usize) -> String {
    let full = rig.arm.controlled[j];
    rig.arm
        .spec()
        .joints
        .get(full)
        .map_or_else(|| format!("{}", full + 1), |r| r.name.clone())
}
