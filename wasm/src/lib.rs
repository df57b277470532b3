//! visor-wasm: the simulation and the trained policies in the browser.
//!
//! `#[wasm_bindgen]` wrappers over visor-core only: a [`Demo`] holds one rig, a target
//! (a paper trajectory, a clicked static target, or a path drawn in the image) and one servo
//! environment per controller, so several controllers run side by side on the same target.
//! Everything the page draws comes back as flat `Float64Array`s. Errors cross as `JsError`.

use std::path::Path;

use visor_core::Rig;
use visor_core::algo::{Algo, Policy, policy_from_bytes};
use visor_core::camera::Features;
use visor_core::control::{Controller, Ibvs, IbvsConfig, Mfac, MfacConfig, PolicyController};
use visor_core::env::trajectory::Path3;
use visor_core::env::{EnvConfig, ServoEnv};
use wasm_bindgen::prelude::*;

/// Control period of the demo (s).
const DT: f64 = 0.05;
/// Feature-error history kept per controller (for the live plot).
const HISTORY: usize = 400;

fn js(e: impl std::fmt::Display) -> JsError {
    JsError::new(&e.to_string())
}

enum Target {
    Path(Path3),
    Static(Features),
    /// Drawn in the image: features visited in a loop.
    Drawn(Vec<Features>),
}

struct Slot {
    key: String,
    ctrl: Box<dyn Controller>,
    env: ServoEnv,
    errors: Vec<f64>,
    trail: Vec<f64>,
    err_sum: f64,
    err_n: usize,
}

/// The browser demo.
#[wasm_bindgen]
pub struct Demo {
    rig: Rig,
    target: Target,
    slots: Vec<Slot>,
    mn: Option<Policy>,
    td: Option<Policy>,
    noise: bool,
    step: usize,
    seed: u64,
    start_q: Vec<f64>,
}

fn start_pose(rig: &Rig) -> Vec<f64> {
    let centre = rig
        .workspace
        .to_world(&nalgebra::Vector3::new(0.3, 0.0, 0.0));
    rig.joints_for_point(&centre, 1e-4)
        .unwrap_or_else(|| rig.arm.home_controlled())
}

#[wasm_bindgen]
impl Demo {
    /// A demo on a preset arm (`puma560` or `wpr1`) following the circle.
    #[wasm_bindgen(constructor)]
    pub fn new(arm: &str) -> Result<Demo, JsError> {
        let rig = Rig::preset(arm).map_err(js)?;
        let start_q = start_pose(&rig);
        Ok(Demo {
            rig,
            target: Target::Path(Path3::Circle),
            slots: Vec::new(),
            mn: None,
            td: None,
            noise: false,
            step: 0,
            seed: 1,
            start_q,
        })
    }

    /// The arm's name.
    pub fn arm(&self) -> String {
        self.rig.arm.name.clone()
    }

    /// Loads a policy file's bytes for its algorithm's slot. A bad file, or one for another
    /// arm, is an error and leaves the previous policy in place. Returns the algorithm's key.
    pub fn load_policy(&mut self, bytes: &[u8], name: &str) -> Result<String, JsError> {
        let p = policy_from_bytes(bytes, Path::new(name)).map_err(js)?;
        if p.rig.arm.name != self.rig.arm.name || p.state_dim() != self.rig.state_dim() {
            return Err(js(format!(
                "{name}: trained for arm `{}`, this demo runs `{}`",
                p.rig.arm.name, self.rig.arm.name
            )));
        }
        let key = match p.config.algo {
            Algo::Mnmd3bc => "mnmd3bc",
            Algo::Td3bc => "td3bc",
        };
        match p.config.algo {
            Algo::Mnmd3bc => self.mn = Some(p),
            Algo::Td3bc => self.td = Some(p),
        }
        // Rebuild slots that use this policy, keep the others running.
        for i in 0..self.slots.len() {
            if self.slots[i].key == key {
                self.slots[i] = self.make_slot(key)?;
            }
        }
        Ok(key.into())
    }

    /// Selects the controllers shown, comma-separated: mnmd3bc, td3bc, mfac, ibvs.
    pub fn set_controllers(&mut self, list: &str) -> Result<(), JsError> {
        let mut slots = Vec::new();
        for key in list.split(',').map(str::trim).filter(|k| !k.is_empty()) {
            slots.push(self.make_slot(key)?);
        }
        self.slots = slots;
        Ok(())
    }

    fn make_slot(&self, key: &str) -> Result<Slot, JsError> {
        let ctrl: Box<dyn Controller> = match key {
            "mnmd3bc" => Box::new(PolicyController::new(
                self.mn
                    .clone()
                    .ok_or_else(|| js("no MN-MD3+BC policy loaded"))?,
            )),
            "td3bc" => Box::new(PolicyController::new(
                self.td
                    .clone()
                    .ok_or_else(|| js("no TD3+BC policy loaded"))?,
            )),
            "mfac" => Box::new(Mfac::new(MfacConfig::default(), self.rig.arm.n())),
            "ibvs" => Box::new(Ibvs::new(self.rig.clone(), IbvsConfig::default())),
            other => {
                return Err(js(format!(
                    "unknown controller `{other}` (mnmd3bc, td3bc, mfac, ibvs)"
                )));
            }
        };
        let cfg = EnvConfig {
            noise: self.noise,
            ..EnvConfig::default()
        };
        let mut env = ServoEnv::new(self.rig.clone(), cfg, self.seed).map_err(js)?;
        env.reset(&self.start_q).map_err(js)?;
        Ok(Slot {
            key: key.into(),
            ctrl,
            env,
            errors: Vec::new(),
            trail: Vec::new(),
            err_sum: 0.0,
            err_n: 0,
        })
    }

    /// `spiral` or `circle` (the paper's paths in the rig's workspace frame), or `static`.
    pub fn set_experiment(&mut self, name: &str) -> Result<(), JsError> {
        self.target = match name {
            "spiral" => Target::Path(Path3::Spiral),
            "circle" => Target::Path(Path3::Circle),
            "static" => Target::Static(self.rig.observe(&start_pose(&self.rig)).features),
            other => {
                return Err(js(format!(
                    "unknown experiment `{other}` (spiral, circle, static)"
                )));
            }
        };
        self.reset()
    }

    /// A static target where the user clicked in the image, at the depth of the workspace
    /// centre; refused when the arm cannot reach it.
    pub fn set_static_target(&mut self, u: f64, v: f64) -> Result<(), JsError> {
        let f = self.clicked(u, v)?;
        self.target = Target::Static(f);
        Ok(())
    }

    fn clicked(&self, u: f64, v: f64) -> Result<Features, JsError> {
        let depth = self
            .rig
            .camera
            .project(&nalgebra::Vector3::from(self.rig.workspace.centre))
            .features[2];
        let f = [u, v, depth];
        if self.rig.joints_for_features(&f, 1e-3).is_none() {
            return Err(js(format!("({u:.0}, {v:.0}) px is out of the arm's reach")));
        }
        Ok(f)
    }

    /// A path drawn in the image: flat `[u0, v0, u1, v1, ...]`, resampled to the demo's speed;
    /// unreachable points are dropped, and an error is returned if none is left.
    pub fn set_drawn_path(&mut self, uv: &[f64]) -> Result<(), JsError> {
        let mut pts = Vec::new();
        for c in uv.chunks_exact(2) {
            if let Ok(f) = self.clicked(c[0], c[1]) {
                pts.push(f);
            }
        }
        if pts.len() < 2 {
            return Err(js("the drawn path has fewer than two reachable points"));
        }
        // Resample at about 4 px per step.
        let mut out = vec![pts[0]];
        for w in pts.windows(2) {
            let d = ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt();
            let n = (d / 4.0).ceil().max(1.0) as usize;
            for k in 1..=n {
                let s = k as f64 / n as f64;
                out.push([
                    w[0][0] + s * (w[1][0] - w[0][0]),
                    w[0][1] + s * (w[1][1] - w[0][1]),
                    w[0][2],
                ]);
            }
        }
        self.target = Target::Drawn(out);
        self.reset()
    }

    /// Camera noise on or off (rebuilds the environments).
    pub fn set_noise(&mut self, on: bool) -> Result<(), JsError> {
        self.noise = on;
        self.reset()
    }

    /// Restarts every controller from the start pose.
    pub fn reset(&mut self) -> Result<(), JsError> {
        self.step = 0;
        self.seed += 1;
        let keys: Vec<String> = self.slots.iter().map(|s| s.key.clone()).collect();
        self.set_controllers(&keys.join(","))
    }

    fn target_at(&self, k: usize) -> Features {
        match &self.target {
            Target::Path(p) => {
                let t = (k as f64 * DT) % p.duration();
                self.rig
                    .camera
                    .project(&self.rig.workspace.to_world(&p.at(t)))
                    .features
            }
            Target::Static(f) => *f,
            Target::Drawn(v) => v[k % v.len()],
        }
    }

    /// Advances every controller by `n` control steps.
    pub fn step(&mut self, n: usize) -> Result<(), JsError> {
        let dim = self.rig.arm.n();
        let mut dq = vec![0.0; dim];
        for _ in 0..n {
            self.step += 1;
            let target = self.target_at(self.step);
            for s in &mut self.slots {
                s.env.set_target(target);
                let st = s.env.state();
                s.ctrl.act(&st, &mut dq);
                s.env.step(&dq).map_err(js)?;
                let p = self.rig.arm.tool_point(s.env.q());
                let f = self.rig.camera.project(&p).features;
                let e = ((f[0] - target[0]).powi(2)
                    + (f[1] - target[1]).powi(2)
                    + (f[2] - target[2]).powi(2))
                .sqrt();
                let e = if e.is_finite() { e } else { 1e4 };
                s.errors.push(e);
                if s.errors.len() > HISTORY {
                    s.errors.remove(0);
                }
                s.err_sum += e;
                s.err_n += 1;
                s.trail.extend_from_slice(p.as_slice());
                if s.trail.len() > 3 * HISTORY {
                    s.trail.drain(..3);
                }
            }
        }
        Ok(())
    }

    /// Control steps taken since the last reset.
    pub fn steps(&self) -> usize {
        self.step
    }

    /// Labels of the controllers, in slot order.
    pub fn controller_names(&self) -> Vec<String> {
        self.slots.iter().map(|s| s.ctrl.name()).collect()
    }

    /// Keys of the controllers (mnmd3bc, ...), in slot order.
    pub fn controller_keys(&self) -> Vec<String> {
        self.slots.iter().map(|s| s.key.clone()).collect()
    }

    /// World positions of the base and every joint frame, then the tool point: `(n + 2) × 3`.
    pub fn joint_points(&self, slot: usize) -> Vec<f64> {
        let Some(s) = self.slots.get(slot) else {
            return Vec::new();
        };
        let q = self.rig.arm.full_q(s.env.q());
        let mut out = Vec::new();
        for f in self.rig.arm.chain.frames(&q) {
            out.extend_from_slice(&[f[(0, 3)], f[(1, 3)], f[(2, 3)]]);
        }
        out.extend_from_slice(self.rig.arm.tool_point(s.env.q()).as_slice());
        out
    }

    /// The tool's recent world positions, flat xyz.
    pub fn trail(&self, slot: usize) -> Vec<f64> {
        self.slots
            .get(slot)
            .map(|s| s.trail.clone())
            .unwrap_or_default()
    }

    /// Current true features (u, v, depth) of a controller's tool point.
    pub fn features(&self, slot: usize) -> Vec<f64> {
        self.slots
            .get(slot)
            .map(|s| self.rig.observe(s.env.q()).features.to_vec())
            .unwrap_or_default()
    }

    /// The target features of the current step.
    pub fn target_features(&self) -> Vec<f64> {
        self.target_at(self.step).to_vec()
    }

    /// The target's world point now.
    pub fn target_point(&self) -> Vec<f64> {
        self.rig
            .camera
            .unproject(&self.target_at(self.step))
            .as_slice()
            .to_vec()
    }

    /// The whole target path as world points (flat xyz), for drawing.
    pub fn target_path(&self) -> Vec<f64> {
        let n = match &self.target {
            Target::Path(p) => (p.duration() / DT) as usize,
            Target::Static(_) => 1,
            Target::Drawn(v) => v.len(),
        };
        (0..n)
            .flat_map(|k| {
                self.rig
                    .camera
                    .unproject(&self.target_at(k))
                    .as_slice()
                    .to_vec()
            })
            .collect()
    }

    /// Recent feature errors of a controller (the live plot).
    pub fn errors(&self, slot: usize) -> Vec<f64> {
        self.slots
            .get(slot)
            .map(|s| s.errors.clone())
            .unwrap_or_default()
    }

    /// Mean feature error since the last reset.
    pub fn mean_error(&self, slot: usize) -> f64 {
        self.slots.get(slot).map_or(f64::NAN, |s| {
            if s.err_n == 0 {
                f64::NAN
            } else {
                s.err_sum / s.err_n as f64
            }
        })
    }

    /// Mean error over the last `window` steps.
    pub fn recent_error(&self, slot: usize, window: usize) -> f64 {
        self.slots.get(slot).map_or(f64::NAN, |s| {
            let n = window.min(s.errors.len()).max(1);
            s.errors[s.errors.len().saturating_sub(n)..]
                .iter()
                .sum::<f64>()
                / n as f64
        })
    }

    /// Camera: world-from-camera (16, row-major), then fx, fy, cx, cy, width, height.
    pub fn camera(&self) -> Vec<f64> {
        let c = &self.rig.camera;
        let mut v: Vec<f64> = (0..16).map(|i| c.pose[(i / 4, i % 4)]).collect();
        let k = &c.intrinsics;
        v.extend_from_slice(&[k.fx, k.fy, k.cx, k.cy, k.width as f64, k.height as f64]);
        v
    }
}

/// Training in the page: a small dataset collected here (the paper's literal recipe, k = 1) and
/// MN-MD3+BC on visor-core's CPU backend compiled to wasm, advanced a few steps per frame.
#[wasm_bindgen]
pub struct BrowserTrainer {
    rig: Rig,
    be: visor_core::tensor::Cpu,
    trainer: visor_core::algo::Trainer<visor_core::tensor::Cpu>,
    transitions: usize,
}

#[wasm_bindgen]
impl BrowserTrainer {
    /// Collects `episodes` × `episode_steps` of random motion on `arm` and sets up MN-MD3+BC
    /// (hidden 64-64, batch 32: small enough to train in seconds) for `train_steps` steps.
    #[wasm_bindgen(constructor)]
    pub fn new(
        arm: &str,
        episodes: usize,
        episode_steps: usize,
        train_steps: u32,
        seed: u32,
    ) -> Result<BrowserTrainer, JsError> {
        // u32 rather than u64 at the boundary: JS numbers, not BigInts.
        let (train_steps, seed) = (train_steps as u64, seed as u64);
        use visor_core::dataset::{self, CollectConfig, RecombineConfig};
        let rig = Rig::preset(arm).map_err(js)?;
        let collect = CollectConfig {
            episodes,
            steps: episode_steps,
            seed,
            ..Default::default()
        };
        let env = EnvConfig::default();
        let ds = dataset::build(
            &rig,
            &env,
            &collect,
            // The default recipe, as `visor dataset` builds it.
            &RecombineConfig::default(),
            |_, _| {},
        )
        .map_err(js)?;
        if ds.transitions.is_empty() {
            return Err(js("every episode lost the feature; try more episodes"));
        }
        let cfg = visor_core::algo::TrainConfig {
            steps: train_steps,
            batch: 32,
            hidden: vec![64, 64],
            seed,
            ..Default::default()
        };
        let mut be = visor_core::tensor::Cpu::new();
        let trainer = visor_core::algo::Trainer::new(
            &mut be,
            cfg,
            1,
            &ds.transitions,
            env.action_bound as f32,
        )
        .map_err(js)?;
        Ok(BrowserTrainer {
            rig,
            be,
            trainer,
            transitions: ds.transitions.len(),
        })
    }

    /// Transitions in the dataset collected here.
    pub fn transitions(&self) -> usize {
        self.transitions
    }

    /// Runs up to `n` more gradient steps; returns the steps done so far.
    pub fn train(&mut self, n: u32) -> u32 {
        let end = (self.trainer.step + n as u64).min(self.trainer.cfg.steps);
        while self.trainer.step < end {
            self.trainer.step(&mut self.be);
        }
        self.trainer.step as u32
    }

    pub fn total_steps(&self) -> u32 {
        self.trainer.cfg.steps as u32
    }

    pub fn done(&self) -> bool {
        self.trainer.step >= self.trainer.cfg.steps
    }

    /// Critic loss of the last step (eq. 7).
    pub fn critic_loss(&mut self) -> f32 {
        self.trainer.stats(&mut self.be).critic_loss
    }

    /// The trained actor as a policy file (the same safetensors a `visor train` writes).
    pub fn policy_bytes(&mut self) -> Result<Vec<u8>, JsError> {
        let p = self.trainer.policy(&mut self.be, 0, &self.rig.spec());
        visor_core::algo::policy_to_bytes(&p).map_err(js)
    }
}
