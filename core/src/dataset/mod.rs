//! The offline dataset: collection, reorganisation/recombination, file formats.

mod collect;
mod format;
mod import;
mod npz;
mod recombine;

use std::path::Path;

use serde::{Deserialize, Serialize};

use collect::collect_with;
pub use collect::{CollectConfig, Collection, Episode, collect, random_visible_joints};
pub use format::{
    FieldInfo, MAGIC, VERSION, expected_fields, from_bytes, load as load_visor, save as save_visor,
    to_bytes,
};
pub use import::{FeatureLoss, ImportReport, import};
pub use npz::{load_npz, load_npz_table, save_npz, to_npz_bytes};
pub use recombine::{RecombineConfig, Transitions, recombine};

use crate::env::EnvConfig;
use crate::error::{Error, Result};
use crate::rig::{Rig, RigSpec};

/// Everything needed to interpret (and regenerate) a dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// visor version that wrote the file.
    pub producer: String,
    pub rig: RigSpec,
    pub env: EnvConfig,
    pub collect: CollectConfig,
    pub recombine: RecombineConfig,
    pub state_dim: usize,
    pub action_dim: usize,
    pub count: usize,
    pub episodes_kept: usize,
    pub episodes_discarded: usize,
    /// Steps recorded in kept episodes (the paper's "valid data entries").
    pub raw_steps: usize,
    /// Steps recorded in discarded episodes before they lost the feature.
    pub discarded_steps: usize,
    /// Set when the episodes were recorded elsewhere and imported (`visor dataset import`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub import: Option<ImportReport>,
}

/// A dataset in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    pub meta: DatasetMeta,
    pub transitions: Transitions,
}

/// Collects and reorganises a dataset end to end.
pub fn build(
    rig: &Rig,
    env: &EnvConfig,
    collect_cfg: &CollectConfig,
    recombine_cfg: &RecombineConfig,
    progress: impl FnMut(usize, usize),
) -> Result<Dataset> {
    env.validate()?;
    recombine_cfg.validate()?;
    // Kept episodes are counted as they come: a dataset too big for the machine is refused
    // once those kept so far are already too many, not after the whole collection.
    let mut budget = recombine::Budget::new(recombine_cfg, env.action_bound, rig.arm.n());
    let col = collect_with(rig, collect_cfg, progress, |ep| {
        budget.add(ep);
        budget.check(Some(collect_cfg.episodes))
    })?;
    from_episodes(
        rig,
        env,
        collect_cfg.clone(),
        budget,
        &col.episodes,
        (col.discarded, col.discarded_steps),
        None,
    )
}

/// Recombines kept episodes, whose transitions `counted` has counted (with the recombination
/// config), into a dataset with its metadata: what collection and an import share.
/// `discarded` is (episodes, their steps) dropped before; `import` says where recorded episodes
/// came from.
pub(crate) fn from_episodes(
    rig: &Rig,
    env: &EnvConfig,
    collect: CollectConfig,
    counted: recombine::Budget,
    episodes: &[Episode],
    discarded: (usize, usize),
    import: Option<ImportReport>,
) -> Result<Dataset> {
    let recombine_cfg = counted.cfg().clone();
    let transitions = recombine::recombine_counted(episodes, env.alpha, env.beta, counted)?;
    let meta = DatasetMeta {
        producer: format!("visor {}", env!("CARGO_PKG_VERSION")),
        rig: rig.spec(),
        env: env.clone(),
        collect,
        recombine: recombine_cfg,
        state_dim: rig.state_dim(),
        action_dim: rig.arm.n(),
        count: transitions.len(),
        episodes_kept: episodes.len(),
        episodes_discarded: discarded.0,
        raw_steps: episodes.iter().map(|e| e.q.len()).sum(),
        discarded_steps: discarded.1,
        import,
    };
    Ok(Dataset {
        meta,
        transitions: Transitions {
            state_dim: rig.state_dim(),
            action_dim: rig.arm.n(),
            ..transitions
        },
    })
}

impl Dataset {
    /// Internal consistency: dimensions agree with the rig, shapes with the count, values finite.
    pub fn validate(&self) -> Result<()> {
        let m = &self.meta;
        let rig = Rig::from_spec(m.rig.clone())?;
        if m.action_dim != rig.arm.n() || m.state_dim != rig.state_dim() {
            return Err(Error::ShapeMismatch {
                what: format!("state/action dims for arm `{}`", rig.arm.name),
                expected: rig.state_dim(),
                got: m.state_dim,
            });
        }
        let t = &self.transitions;
        if t.state_dim != m.state_dim || t.action_dim != m.action_dim || t.len() != m.count {
            return Err(Error::ShapeMismatch {
                what: "rewards (one per transition of the metadata's count)".into(),
                expected: m.count,
                got: t.len(),
            });
        }
        t.check_shapes()?;
        for (name, v) in [
            ("observations", &t.observations),
            ("actions", &t.actions),
            ("rewards", &t.rewards),
            ("next_observations", &t.next_observations),
        ] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::config(
                    name,
                    format!("non-finite value at flat index {i}"),
                ));
            }
        }
        Ok(())
    }

    /// Summary statistics, as `visor dataset` and `visor inspect dataset` print them.
    pub fn summary(&self) -> Summary {
        let t = &self.transitions;
        let m = &self.meta;
        let n = m.action_dim;
        let mut f_range = [[f32::INFINITY, f32::NEG_INFINITY]; 3];
        let mut q_range = vec![[f32::INFINITY, f32::NEG_INFINITY]; n];
        let mut a_max = 0f32;
        for i in 0..t.len() {
            let s = t.obs(i);
            for k in 0..3 {
                f_range[k] = [f_range[k][0].min(s[k]), f_range[k][1].max(s[k])];
            }
            for j in 0..n {
                q_range[j] = [q_range[j][0].min(s[6 + j]), q_range[j][1].max(s[6 + j])];
            }
            a_max = t.action(i).iter().fold(a_max, |m, a| m.max(a.abs()));
        }
        let (rmin, rmax, rsum) = t
            .rewards
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY, 0f64), |(a, b, s), &r| {
                (a.min(r), b.max(r), s + r as f64)
            });
        Summary {
            arm: m.rig.arm.name.clone(),
            transitions: t.len(),
            episodes_kept: m.episodes_kept,
            episodes_discarded: m.episodes_discarded,
            raw_steps: m.raw_steps,
            max_offset: m.recombine.offsets,
            exact_window: m.recombine.exact_window,
            hold: m.recombine.hold,
            state_dim: m.state_dim,
            action_dim: m.action_dim,
            feature_range: f_range,
            joint_range: q_range,
            max_abs_action: a_max,
            reward_min: rmin,
            reward_mean: if t.is_empty() {
                0.0
            } else {
                (rsum / t.len() as f64) as f32
            },
            reward_max: rmax,
        }
    }
}

/// Dataset summary (stable JSON field names).
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub arm: String,
    pub transitions: usize,
    pub episodes_kept: usize,
    pub episodes_discarded: usize,
    pub raw_steps: usize,
    pub max_offset: usize,
    /// Exact recombination window J (0: none) and whether hold transitions were added.
    pub exact_window: usize,
    pub hold: bool,
    pub state_dim: usize,
    pub action_dim: usize,
    /// `[min, max]` of u, v (px) and depth (mm) over the observations.
    pub feature_range: [[f32; 2]; 3],
    /// `[min, max]` of each controlled joint (rad).
    pub joint_range: Vec<[f32; 2]>,
    pub max_abs_action: f32,
    pub reward_min: f32,
    pub reward_mean: f32,
    pub reward_max: f32,
}

/// On-disk formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    Visor,
    Npz,
}

/// Writes in the given format.
pub fn save(ds: &Dataset, path: &Path, format: Format) -> Result<()> {
    match format {
        Format::Visor => save_visor(ds, path),
        Format::Npz => save_npz(ds, path),
    }
}

/// Reads either format, told apart by the file's first bytes.
pub fn load(path: &Path) -> Result<Dataset> {
    use std::io::Read;
    let mut head = [0u8; 8];
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let got = f.read(&mut head).map_err(|e| Error::io(path, e))?;
    if got >= 2 && &head[..2] == b"PK" {
        load_npz(path)
    } else {
        load_visor(path)
    }
}
