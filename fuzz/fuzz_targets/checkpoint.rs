#![no_main]
//! Checkpoint loading into a trainer (what `visor train --resume` does).
use std::sync::Mutex;

use libfuzzer_sys::fuzz_target;
use visor_core::RigSpec;
use visor_core::algo::{TrainConfig, Trainer};
use visor_core::dataset::Transitions;
use visor_core::tensor::Cpu;

struct Setup {
    be: Cpu,
    tr: Trainer<Cpu>,
    rig: RigSpec,
}

static SETUP: Mutex<Option<Setup>> = Mutex::new(None);

fn setup() -> Setup {
    let mut t = Transitions {
        state_dim: 9,
        action_dim: 3,
        ..Default::default()
    };
    for i in 0..64 {
        let s: Vec<f32> = (0..9).map(|j| ((i * 9 + j) % 17) as f32).collect();
        t.observations.extend(&s);
        t.actions.extend([0.01, -0.01, 0.0]);
        t.rewards.push(-0.1);
        t.next_observations.extend(&s);
        t.terminals.push(0);
        t.offsets.push(1);
    }
    let cfg = TrainConfig {
        steps: 10,
        hidden: vec![8, 8],
        ..TrainConfig::default()
    };
    let mut be = Cpu::new();
    let tr = Trainer::new(&mut be, cfg, 1, &t, 0.05).expect("trainer");
    Setup {
        be,
        tr,
        rig: RigSpec::preset("puma560").expect("preset"),
    }
}

fuzz_target!(|data: &[u8]| {
    let path = visor_fuzz::as_file(data, "ckpt.safetensors");
    let mut guard = SETUP.lock().unwrap();
    let s = guard.get_or_insert_with(setup);
    if let Err(e) = s.tr.load_checkpoint(&mut s.be, &s.rig, &path) {
        visor_fuzz::names_file(&e, &path);
    }
});
