//! safetensors files: deployable policies and full training checkpoints.
//!
//! Tensor names follow PyTorch's `nn.Sequential(Linear, ReLU, Linear, ReLU, Linear, Tanh)`:
//! `actor.0.weight` `[out, in]`, `actor.0.bias`, `actor.2.*`, `actor.4.*`. A policy file holds
//! those plus `obs_mean` and `obs_std`. A checkpoint holds, for every agent k, the same under
//! `agents.{k}.` plus `critic.{i}.*`, `actor_target.*`, `critic_target.{i}.*`, and Adam's
//! `exp_avg` / `exp_avg_sq` as `adam.actor.0.weight.exp_avg` etc. Metadata (strings): `format`
//! = "visor", `format_version`, `kind` ("policy" | "checkpoint"), `config` and `rig` (JSON),
//! `state_dim`, `action_dim`, `action_bound`, `step`, `agents`, and for policies `error_clip`
//! (the clip of `f* − f` in feature units, `inf` for none; the encoding is `config.encoding`).

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use super::config::TrainConfig;
use super::encoding::{InputMap, StateEncoding};
use super::policy::{DenseLayer, Policy};
use super::trainer::{Normalizer, Trainer};
use crate::error::{Error, Result};
use crate::fsutil::atomic_write;
use crate::nn::{StackedLinear, StackedMlp};
use crate::rig::RigSpec;
use crate::tensor::Backend;

/// 2: the policy's input map (`config.encoding`, metadata `error_clip`). Policy files of
/// version 1 still load, as the raw `[f, f*, q]` encoding they were trained on; version 1
/// checkpoints are refused (resuming one would train on another input).
pub const FORMAT_VERSION: &str = "2";

/// A named f32 tensor on the host.
struct Named {
    name: String,
    shape: Vec<usize>,
    data: Vec<u8>,
}

fn named(name: String, shape: Vec<usize>, v: &[f32]) -> Named {
    Named {
        name,
        shape,
        data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

fn serialize(tensors: &[Named], meta: HashMap<String, String>) -> Result<Vec<u8>> {
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|t| {
            Ok((
                t.name.clone(),
                TensorView::new(Dtype::F32, t.shape.clone(), &t.data)
                    .map_err(|e| Error::config(&t.name, e.to_string()))?,
            ))
        })
        .collect::<Result<_>>()?;
    let bytes = safetensors::serialize(views, Some(meta))
        .map_err(|e| Error::config("safetensors", e.to_string()))?;
    canonical_header(bytes)
}

/// safetensors writes `__metadata__` in `HashMap` order, which differs from process to process.
/// A file's bytes must be a function of its contents (a sweep's policies are compared bit for bit
/// wherever they were trained), so the header is written again with its keys sorted: the same
/// JSON, the same length, the same data offsets.
fn canonical_header(mut bytes: Vec<u8>) -> Result<Vec<u8>> {
    let bad = |r: String| Error::config("safetensors header", r);
    let n = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
        .filter(|&n| 8 + n <= bytes.len())
        .ok_or_else(|| bad("shorter than its length field".into()))?;
    // serde_json's maps are ordered by key (no `preserve_order`), so this sorts every level.
    let header: serde_json::Value =
        serde_json::from_slice(&bytes[8..8 + n]).map_err(|e| bad(e.to_string()))?;
    let mut text = serde_json::to_vec(&header).map_err(|e| bad(e.to_string()))?;
    if text.len() > n {
        return Err(bad(format!("sorted header {} > {n} bytes", text.len())));
    }
    text.resize(n, b' ');
    bytes[8..8 + n].copy_from_slice(&text);
    Ok(bytes)
}

/// `[in, out]` member g of a stacked weight → PyTorch `[out, in]`.
fn to_torch(w: &[f32], g: usize, inp: usize, out: usize) -> Vec<f32> {
    let src = &w[g * inp * out..(g + 1) * inp * out];
    let mut t = vec![0f32; inp * out];
    for i in 0..inp {
        for o in 0..out {
            t[o * inp + i] = src[i * out + o];
        }
    }
    t
}

fn from_torch(t: &[f32], inp: usize, out: usize, dst: &mut [f32]) {
    for i in 0..inp {
        for o in 0..out {
            dst[i * out + o] = t[o * inp + i];
        }
    }
}

/// Which stacked buffers of a network a tensor holds.
#[derive(Clone, Copy)]
enum Part {
    Param,
    AdamM,
    AdamV,
}

impl Part {
    /// PyTorch's names for Adam's moments.
    fn suffix(self) -> &'static str {
        match self {
            Part::Param => "",
            Part::AdamM => ".exp_avg",
            Part::AdamV => ".exp_avg_sq",
        }
    }

    /// The (weight, bias) buffers of `layer` this part names.
    fn bufs<B: Backend>(self, layer: &StackedLinear<B>) -> (&B::Buf, &B::Buf) {
        match (self, layer.grads.as_ref()) {
            (Part::Param, _) => (&layer.w, &layer.b),
            (Part::AdamM, Some(g)) => (&g.mw, &g.mb),
            (Part::AdamV, Some(g)) => (&g.vw, &g.vb),
            _ => unreachable!("Adam state of a non-trainable network"),
        }
    }

    fn bufs_mut<B: Backend>(self, layer: &mut StackedLinear<B>) -> (&mut B::Buf, &mut B::Buf) {
        match (self, layer.grads.as_mut()) {
            (Part::Param, _) => (&mut layer.w, &mut layer.b),
            (Part::AdamM, Some(g)) => (&mut g.mw, &mut g.mb),
            (Part::AdamV, Some(g)) => (&mut g.vw, &mut g.vb),
            _ => unreachable!("Adam state of a non-trainable network"),
        }
    }
}

/// The four networks of a trainer.
#[derive(Clone, Copy)]
enum Net {
    Actor,
    ActorTarget,
    Critic,
    CriticTarget,
}

/// Every (network, stack member, name prefix, part) a checkpoint holds for a trainer of `agents`
/// agents that are agents `first..` of the run, in file order; saving and loading both walk
/// this one list.
fn layout(first: usize, agents: usize, critics: usize) -> Vec<(Net, usize, String, Part)> {
    let mut v = Vec::new();
    for k in 0..agents {
        let p = format!("agents.{}.", first + k);
        v.push((Net::Actor, k, format!("{p}actor."), Part::Param));
        v.push((
            Net::ActorTarget,
            k,
            format!("{p}actor_target."),
            Part::Param,
        ));
        v.push((Net::Actor, k, format!("{p}adam.actor."), Part::AdamM));
        v.push((Net::Actor, k, format!("{p}adam.actor."), Part::AdamV));
        for i in 0..critics {
            let g = k * critics + i;
            v.push((Net::Critic, g, format!("{p}critic.{i}."), Part::Param));
            v.push((
                Net::CriticTarget,
                g,
                format!("{p}critic_target.{i}."),
                Part::Param,
            ));
            v.push((Net::Critic, g, format!("{p}adam.critic.{i}."), Part::AdamM));
            v.push((Net::Critic, g, format!("{p}adam.critic.{i}."), Part::AdamV));
        }
    }
    v
}

impl<B: Backend> Trainer<B> {
    fn net(&self, n: Net) -> &StackedMlp<B> {
        match n {
            Net::Actor => &self.actor,
            Net::ActorTarget => &self.actor_target,
            Net::Critic => &self.critic,
            Net::CriticTarget => &self.critic_target,
        }
    }

    fn net_mut(&mut self, n: Net) -> &mut StackedMlp<B> {
        match n {
            Net::Actor => &mut self.actor,
            Net::ActorTarget => &mut self.actor_target,
            Net::Critic => &mut self.critic,
            Net::CriticTarget => &mut self.critic_target,
        }
    }
}

fn export_mlp<B: Backend>(
    be: &mut B,
    net: &StackedMlp<B>,
    g: usize,
    prefix: &str,
    part: Part,
    out: &mut Vec<Named>,
) {
    for (l, layer) in net.layers.iter().enumerate() {
        let (wb, bb) = part.bufs(layer);
        let (w, b) = (be.read(wb), be.read(bb));
        let (idx, suffix) = (2 * l, part.suffix());
        out.push(named(
            format!("{prefix}{idx}.weight{suffix}"),
            vec![layer.out, layer.inp],
            &to_torch(&w, g, layer.inp, layer.out),
        ));
        out.push(named(
            format!("{prefix}{idx}.bias{suffix}"),
            vec![layer.out],
            &b[g * layer.out..(g + 1) * layer.out],
        ));
    }
}

fn json<T: serde::Serialize>(v: &T) -> Result<String> {
    serde_json::to_string(v).map_err(|e| Error::config("metadata", e.to_string()))
}

#[allow(clippy::too_many_arguments)]
fn base_meta(
    kind: &str,
    cfg: &TrainConfig,
    rig: &RigSpec,
    s: usize,
    a: usize,
    bound: f32,
    step: u64,
    agents: usize,
) -> Result<HashMap<String, String>> {
    let mut m = HashMap::new();
    m.insert("format".into(), "visor".into());
    m.insert("format_version".into(), FORMAT_VERSION.into());
    m.insert("kind".into(), kind.into());
    m.insert("config".into(), json(cfg)?);
    m.insert("rig".into(), json(rig)?);
    m.insert("arm".into(), rig.arm.name.clone());
    m.insert("state_dim".into(), s.to_string());
    m.insert("action_dim".into(), a.to_string());
    m.insert("action_bound".into(), bound.to_string());
    m.insert("step".into(), step.to_string());
    m.insert("agents".into(), agents.to_string());
    Ok(m)
}

impl<B: Backend> Trainer<B> {
    /// The deployable policy of agent `k`.
    pub fn policy(&self, be: &mut B, k: usize, rig: &RigSpec) -> Policy {
        let layers = self
            .actor
            .layers
            .iter()
            .map(|l| {
                let w = be.read(&l.w);
                let b = be.read(&l.b);
                DenseLayer {
                    inp: l.inp,
                    out: l.out,
                    weight: to_torch(&w, k, l.inp, l.out),
                    bias: b[k * l.out..(k + 1) * l.out].to_vec(),
                }
            })
            .collect();
        let mut config = self.cfg.clone();
        config.seed = self.cfg.seed + k as u64;
        Policy {
            layers,
            input: self.data().input,
            norm: self.data().norm.clone(),
            action_bound: self.data().action_bound,
            rig: rig.clone(),
            config,
            step: self.step,
        }
    }

    /// The M critics of agent `k` on the host (PyTorch layout), for studies that evaluate
    /// `Q(s, a)` away from the minibatches: input `[normalised encoded state, action / bound]`.
    pub fn critics_of(&self, be: &mut B, k: usize) -> Vec<Vec<DenseLayer>> {
        let m = self.cfg.critics;
        let ws: Vec<(Vec<f32>, Vec<f32>, usize, usize)> = self
            .critic
            .layers
            .iter()
            .map(|l| (be.read(&l.w), be.read(&l.b), l.inp, l.out))
            .collect();
        (0..m)
            .map(|i| {
                let g = k * m + i;
                ws.iter()
                    .map(|(w, b, inp, out)| DenseLayer {
                        inp: *inp,
                        out: *out,
                        weight: to_torch(w, g, *inp, *out),
                        bias: b[g * out..(g + 1) * out].to_vec(),
                    })
                    .collect()
            })
            .collect()
    }

    /// Writes a full checkpoint (all agents, targets, Adam state) atomically.
    pub fn save_checkpoint(&self, be: &mut B, rig: &RigSpec, path: &Path) -> Result<()> {
        save_checkpoint_of(&self.cfg, self.agents, rig, path, [(be, self, 0)])
    }

    /// Restores a checkpoint written by [`save_checkpoint`](Self::save_checkpoint) into a trainer
    /// built with the same config, agent count and dataset; errors name what differs.
    pub fn load_checkpoint(&mut self, be: &mut B, rig: &RigSpec, path: &Path) -> Result<()> {
        let file = CheckpointFile::read(path)?;
        let st = file.tensors()?;
        let step = file.check(&st, &self.cfg, self.agents, self, rig)?;
        self.import_agents(be, &st, 0, path)?;
        self.step = step;
        Ok(())
    }

    /// This trainer's tensors, its agents named as agents `first..` of the run.
    fn export_agents(&self, be: &mut B, first: usize, out: &mut Vec<Named>) {
        for (net, g, prefix, part) in layout(first, self.agents, self.cfg.critics) {
            export_mlp(be, self.net(net), g, &prefix, part, out);
        }
    }

    /// Reads agents `first..first + self.agents` of a checkpoint into this trainer.
    pub(crate) fn import_agents(
        &mut self,
        be: &mut B,
        st: &SafeTensors<'_>,
        first: usize,
        path: &Path,
    ) -> Result<()> {
        // The target networks change here: a target Q taken ahead from the old ones is stale.
        self.forget_targets();
        for (net, g, prefix, part) in layout(first, self.agents, self.cfg.critics) {
            import_mlp(be, st, self.net_mut(net), g, &prefix, part, path)?;
        }
        Ok(())
    }
}

/// Writes one checkpoint of a run of `agents` agents of `cfg` held by `members`: each a trainer
/// (on its backend) of consecutive agents starting at the index given, together every agent
/// once. The run's dataset, normalisation and step are the first member's (all share them).
pub(crate) fn save_checkpoint_of<'a, B: Backend + 'a>(
    cfg: &TrainConfig,
    agents: usize,
    rig: &RigSpec,
    path: &Path,
    members: impl IntoIterator<Item = (&'a mut B, &'a Trainer<B>, usize)>,
) -> Result<()> {
    let mut t = Vec::new();
    let mut lead: Option<&Trainer<B>> = None;
    let mut kernels = None;
    for (be, tr, first) in members {
        tr.export_agents(be, first, &mut t);
        lead.get_or_insert(tr);
        kernels.get_or_insert_with(|| be.kernels());
    }
    let lead = lead.ok_or_else(|| Error::config("checkpoint", "no trainer to save"))?;
    t.push(named(
        "obs_mean".into(),
        vec![lead.state_dim],
        &lead.data().norm.mean,
    ));
    t.push(named(
        "obs_std".into(),
        vec![lead.state_dim],
        &lead.data().norm.std,
    ));
    let mut meta = base_meta(
        "checkpoint",
        cfg,
        rig,
        lead.state_dim,
        lead.action_dim,
        lead.data().action_bound,
        lead.step,
        agents,
    )?;
    meta.extend(kernels.map(|k| ("kernels".to_string(), k)));
    atomic_write(path, &serialize(&t, meta)?)
}

/// The kernels a checkpoint was trained on ([`Backend::kernels`], e.g. "cpu avx512"), or
/// `None` for a checkpoint written before they were recorded. A run resumed on other kernels
/// trains on, but its weights part from an uninterrupted run's in their last bits within a few
/// steps: the caller says so.
pub fn checkpoint_kernels(path: &Path) -> Result<Option<String>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let meta = read_meta(&bytes, path)?;
    expect_meta(&meta, "kind", "checkpoint", path)?;
    Ok(meta.get("kernels").cloned())
}

/// A checkpoint file read whole, to check against a run and restore into its trainers.
pub(crate) struct CheckpointFile {
    bytes: Vec<u8>,
    path: std::path::PathBuf,
}

impl CheckpointFile {
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Ok(CheckpointFile {
            bytes,
            path: path.to_path_buf(),
        })
    }

    pub fn tensors(&self) -> Result<SafeTensors<'_>> {
        SafeTensors::deserialize(&self.bytes).map_err(|e| {
            Error::bad_file(&self.path, format!("not a readable safetensors file: {e}"))
        })
    }

    /// Checks that this checkpoint (its tensors `st`, from [`tensors`](Self::tensors)) is of a
    /// run of `agents` agents of `cfg` (up to the step budget, which a resume may raise) on
    /// the arm of `rig` and the dataset `like` trains on (any trainer of the run); returns the
    /// step it was written at.
    pub fn check<B: Backend>(
        &self,
        st: &SafeTensors<'_>,
        cfg: &TrainConfig,
        agents: usize,
        like: &Trainer<B>,
        rig: &RigSpec,
    ) -> Result<u64> {
        let path = self.path.as_path();
        let bad = |r: String| Error::bad_file(path, r);
        let meta = read_meta(&self.bytes, path)?;
        expect_meta(&meta, "kind", "checkpoint", path)?;
        expect_meta(&meta, "format_version", FORMAT_VERSION, path)?;
        expect_meta(&meta, "arm", &rig.arm.name, path)?;
        expect_meta(&meta, "state_dim", &like.state_dim.to_string(), path)?;
        expect_meta(&meta, "action_dim", &like.action_dim.to_string(), path)?;
        expect_meta(&meta, "agents", &agents.to_string(), path)?;
        let saved: TrainConfig =
            serde_json::from_str(meta.get("config").map(String::as_str).unwrap_or(""))
                .map_err(|e| bad(format!("metadata `config`: {e}")))?;
        // The step budget may change on resume (to train further); nothing else may.
        if (TrainConfig {
            steps: cfg.steps,
            ..saved.clone()
        }) != *cfg
        {
            return Err(bad(format!(
                "was trained with a different configuration; resume with the same flags (checkpoint: {})",
                serde_json::to_string(&saved).unwrap_or_default()
            )));
        }
        let step: u64 = meta
            .get("step")
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| bad("metadata `step` missing or not a number".into()))?;
        let mean = tensor_f32(st, "obs_mean", &[like.state_dim], path)?;
        let std = tensor_f32(st, "obs_std", &[like.state_dim], path)?;
        if mean != like.data().norm.mean || std != like.data().norm.std {
            return Err(bad(
                "normalisation statistics differ: the checkpoint was trained on another dataset"
                    .into(),
            ));
        }
        Ok(step)
    }
}

fn import_mlp<B: Backend>(
    be: &mut B,
    st: &SafeTensors<'_>,
    net: &mut StackedMlp<B>,
    g: usize,
    prefix: &str,
    part: Part,
    path: &Path,
) -> Result<()> {
    for (l, layer) in net.layers.iter_mut().enumerate() {
        let (idx, suffix) = (2 * l, part.suffix());
        let (inp, out) = (layer.inp, layer.out);
        let w = tensor_f32(
            st,
            &format!("{prefix}{idx}.weight{suffix}"),
            &[out, inp],
            path,
        )?;
        let b = tensor_f32(st, &format!("{prefix}{idx}.bias{suffix}"), &[out], path)?;
        let (wbuf, bbuf) = part.bufs_mut(layer);
        let mut all_w = be.read(wbuf);
        from_torch(&w, inp, out, &mut all_w[g * inp * out..(g + 1) * inp * out]);
        be.write(wbuf, &all_w);
        let mut all_b = be.read(bbuf);
        all_b[g * out..(g + 1) * out].copy_from_slice(&b);
        be.write(bbuf, &all_b);
    }
    Ok(())
}

fn read_meta(bytes: &[u8], path: &Path) -> Result<HashMap<String, String>> {
    let (_, md) = SafeTensors::read_metadata(bytes)
        .map_err(|e| Error::bad_file(path, format!("not a readable safetensors file: {e}")))?;
    let meta = md.metadata().clone().unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some("visor") {
        return Err(Error::bad_file(
            path,
            "safetensors file without visor metadata (format = visor)",
        ));
    }
    if !matches!(
        meta.get("format_version").map(String::as_str),
        Some("1") | Some(FORMAT_VERSION)
    ) {
        return Err(Error::bad_file(
            path,
            format!(
                "unsupported format_version {:?} (this build reads 1 and {FORMAT_VERSION})",
                meta.get("format_version")
            ),
        ));
    }
    Ok(meta)
}

fn expect_meta(meta: &HashMap<String, String>, key: &str, want: &str, path: &Path) -> Result<()> {
    match meta.get(key) {
        Some(v) if v == want => Ok(()),
        Some(v) => Err(Error::bad_file(
            path,
            format!("`{key}` is {v}, expected {want}{}", kind_hint(key, v, want)),
        )),
        None => Err(Error::bad_file(path, format!("metadata lacks `{key}`"))),
    }
}

/// What to use instead when a policy and a checkpoint are mistaken for each other: both are
/// `.safetensors` files written by the same run, so the mix-up is easy.
fn kind_hint(key: &str, got: &str, want: &str) -> &'static str {
    match (key, got, want) {
        ("kind", "checkpoint", "policy") => {
            " (a training checkpoint, for `visor train --resume`; the policy is the `--out` file \
             of the same run)"
        }
        ("kind", "policy", "checkpoint") => {
            " (a policy file holds the actor alone; resume from the run's `--checkpoint` file, \
             by default the `--out` path with `.ckpt.safetensors`)"
        }
        _ => "",
    }
}

fn tensor_f32(st: &SafeTensors<'_>, name: &str, shape: &[usize], path: &Path) -> Result<Vec<f32>> {
    let t = st
        .tensor(name)
        .map_err(|_| Error::bad_file(path, format!("missing tensor `{name}`")))?;
    if t.dtype() != Dtype::F32 {
        return Err(Error::bad_file(
            path,
            format!("tensor `{name}` is {:?}, expected F32", t.dtype()),
        ));
    }
    if t.shape() != shape {
        return Err(Error::bad_file(
            path,
            format!(
                "tensor `{name}` has shape {:?}, expected {shape:?}",
                t.shape()
            ),
        ));
    }
    let v: Vec<f32> = t
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4")))
        .collect();
    if v.iter().any(|x| !x.is_finite()) {
        return Err(Error::bad_file(
            path,
            format!("tensor `{name}` holds NaN or Inf"),
        ));
    }
    Ok(v)
}

/// A policy file's tensors in the order the network uses them: name (`actor.{2l}.weight` in
/// PyTorch's `[out, in]`, `actor.{2l}.bias`, `obs_mean`, `obs_std`), shape and values. The one
/// place the file's layout is written down, for the writer and for `visor inspect policy`.
pub fn policy_tensors(p: &Policy) -> Vec<(String, Vec<usize>, &[f32])> {
    let mut t = Vec::new();
    for (l, layer) in p.layers.iter().enumerate() {
        t.push((
            format!("actor.{}.weight", 2 * l),
            vec![layer.out, layer.inp],
            &layer.weight[..],
        ));
        t.push((
            format!("actor.{}.bias", 2 * l),
            vec![layer.out],
            &layer.bias[..],
        ));
    }
    t.push(("obs_mean".into(), vec![p.state_dim()], &p.norm.mean[..]));
    t.push(("obs_std".into(), vec![p.state_dim()], &p.norm.std[..]));
    t
}

/// Serialises a policy (actor + normalisation) to safetensors bytes.
pub fn policy_to_bytes(p: &Policy) -> Result<Vec<u8>> {
    p.validate()?;
    let t: Vec<Named> = policy_tensors(p)
        .into_iter()
        .map(|(name, shape, v)| named(name, shape, v))
        .collect();
    let mut meta = base_meta(
        "policy",
        &p.config,
        &p.rig,
        p.state_dim(),
        p.action_dim(),
        p.action_bound,
        p.step,
        1,
    )?;
    meta.insert("error_clip".into(), p.input.error_clip.to_string());
    serialize(&t, meta)
}

/// Writes a policy file atomically.
pub fn save_policy(p: &Policy, path: &Path) -> Result<()> {
    atomic_write(path, &policy_to_bytes(p)?)
}

/// Parses a policy from bytes (a policy file, or agent 0's actor of a checkpoint is *not*
/// accepted: checkpoints are for resuming). `path` names the source in errors.
pub fn policy_from_bytes(bytes: &[u8], path: &Path) -> Result<Policy> {
    let bad = |r: String| Error::bad_file(path, r);
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| bad(format!("not a readable safetensors file: {e}")))?;
    let meta = read_meta(bytes, path)?;
    expect_meta(&meta, "kind", "policy", path)?;
    let num = |k: &str| -> Result<usize> {
        meta.get(k)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| bad(format!("metadata `{k}` missing or not a number")))
    };
    let (s, a) = (num("state_dim")?, num("action_dim")?);
    let bound: f32 = meta
        .get("action_bound")
        .and_then(|v| v.parse().ok())
        .filter(|b: &f32| *b > 0.0)
        .ok_or_else(|| bad("metadata `action_bound` missing or not positive".into()))?;
    let mut config: TrainConfig =
        serde_json::from_str(meta.get("config").map(String::as_str).unwrap_or(""))
            .map_err(|e| bad(format!("metadata `config`: {e}")))?;
    let input = if meta.get("format_version").map(String::as_str) == Some("1") {
        // Written before the input map existed: trained on the raw state.
        config.encoding = StateEncoding::Raw;
        InputMap::RAW
    } else {
        let error_clip: f32 = meta
            .get("error_clip")
            .and_then(|v| v.parse().ok())
            .filter(|c: &f32| *c > 0.0)
            .ok_or_else(|| bad("metadata `error_clip` missing or not positive".into()))?;
        InputMap {
            encoding: config.encoding,
            error_clip,
        }
    };
    let rig: RigSpec = serde_json::from_str(meta.get("rig").map(String::as_str).unwrap_or(""))
        .map_err(|e| bad(format!("metadata `rig`: {e}")))?;
    let step: u64 = meta.get("step").and_then(|v| v.parse().ok()).unwrap_or(0);
    let mut sizes = vec![s];
    sizes.extend(&config.hidden);
    sizes.push(a);
    let mut layers = Vec::new();
    for (l, w) in sizes.windows(2).enumerate() {
        let weight = tensor_f32(&st, &format!("actor.{}.weight", 2 * l), &[w[1], w[0]], path)?;
        let bias = tensor_f32(&st, &format!("actor.{}.bias", 2 * l), &[w[1]], path)?;
        layers.push(DenseLayer {
            inp: w[0],
            out: w[1],
            weight,
            bias,
        });
    }
    let norm = Normalizer {
        mean: tensor_f32(&st, "obs_mean", &[s], path)?,
        std: tensor_f32(&st, "obs_std", &[s], path)?,
    };
    let p = Policy {
        layers,
        input,
        norm,
        action_bound: bound,
        rig,
        config,
        step,
    };
    p.validate().map_err(|e| bad(e.to_string()))?;
    let n = crate::kinematics::Arm::from_spec(p.rig.arm.clone())
        .map_err(|e| bad(format!("metadata `rig`: {e}")))?
        .n();
    if n != a || s != 6 + n {
        return Err(bad(format!(
            "dimensions (state {s}, action {a}) do not fit arm `{}` with {n} controlled joints",
            p.rig.arm.name
        )));
    }
    Ok(p)
}

/// Reads a policy file.
pub fn load_policy(path: &Path) -> Result<Policy> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    policy_from_bytes(&bytes, path)
}
