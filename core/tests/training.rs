//! MN-MD3+BC / TD3+BC training: learning on a toy problem, determinism, options, checkpoints.

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use visor_core::algo::{
    Algo, BcWeight, Normalizer, TargetReduce, TrainConfig, Trainer, load_policy, policy_from_bytes,
    save_policy, step_traffic, train_memory,
};
use visor_core::dataset::{self, CollectConfig, RecombineConfig, Transitions};
use visor_core::env::EnvConfig;
use visor_core::study::{TrainJob, stacks, train_all, train_stack};
use visor_core::tensor::{Backend, Cpu, CpuBuf, Profiled, Simd, StepProfile, rng};
use visor_core::{Rig, RigSpec};

/// States of the puma560 layout; the data's action is a fixed linear function of the state, and
/// the reward prefers exactly that action, so Q-learning and BC agree.
fn toy(n: usize) -> Transitions {
    toy_arm(n, 9, 3)
}

/// `n` transitions of a `state_dim`-state, `action_dim`-joint arm (9 and 3 for the puma560's
/// first three joints, 12 and 6 for a 6-DOF arm such as the wpr1).
fn toy_arm(n: usize, state_dim: usize, action_dim: usize) -> Transitions {
    let mut t = Transitions {
        state_dim,
        action_dim,
        ..Default::default()
    };
    let key = rng::pcg(77);
    for i in 0..n {
        let s: Vec<f32> = (0..state_dim)
            .map(|j| rng::unit(rng::words(key, (i * state_dim + j) as u32).0) * 2.0 - 1.0)
            .collect();
        let a: Vec<f32> = (0..action_dim).map(|j| 0.04 * s[j]).collect();
        t.observations.extend(&s);
        t.actions.extend(&a);
        t.rewards.push(-0.1);
        t.next_observations.extend(&s);
        t.terminals.push(0);
        t.offsets.push(1);
    }
    t
}

fn small_cfg(algo: Algo, steps: u64) -> TrainConfig {
    TrainConfig {
        steps,
        batch: 32,
        hidden: vec![32, 32],
        ..TrainConfig::preset(algo)
    }
}

fn weights<B: Backend<Buf = CpuBuf>>(tr: &Trainer<B>) -> Vec<Vec<f32>> {
    let mut out = Vec::new();
    for net in [&tr.actor, &tr.actor_target, &tr.critic, &tr.critic_target] {
        for l in &net.layers {
            out.push(l.w.to_vec());
            out.push(l.b.to_vec());
        }
    }
    out
}

#[test]
fn critic_loss_falls_and_the_actor_reproduces_the_data() {
    let data = toy(2000);
    for algo in [Algo::Mnmd3bc, Algo::Td3bc] {
        let mut be = Cpu::new();
        let mut cfg = small_cfg(algo, 3000);
        cfg.bc = match algo {
            Algo::Mnmd3bc => BcWeight::Paper { lambda: 0.1 },
            Algo::Td3bc => BcWeight::Td3bc { alpha: 0.25 },
        };
        let mut tr = Trainer::new(&mut be, cfg, 1, &data, 0.05).unwrap();
        tr.step(&mut be);
        let first = tr.stats(&mut be);
        for _ in 1..3000 {
            tr.step(&mut be);
        }
        let last = tr.stats(&mut be);
        assert!(
            last.critic_loss < 0.2 * first.critic_loss,
            "{algo:?}: {} -> {}",
            first.critic_loss,
            last.critic_loss
        );
        let pol = tr.policy(&mut be, 0, &RigSpec::preset("puma560").unwrap());
        let mut err = 0.0;
        for i in 0..200 {
            let s: Vec<f64> = data.obs(i).iter().map(|&v| v as f64).collect();
            let a = pol.act(&s).unwrap();
            err += a
                .iter()
                .zip(data.action(i))
                .map(|(x, &y)| (x - y as f64).abs())
                .sum::<f64>()
                / 3.0;
        }
        err /= 200.0;
        // Actions span ±0.04; a policy that ignored the state would be off by 0.02 on average.
        assert!(err < 0.004, "{algo:?}: mean |π(s) − a| = {err}");
    }
}

#[test]
fn training_is_deterministic_and_seeds_differ() {
    let data = toy(500);
    let run = |seed| {
        let mut be = Cpu::new();
        let mut tr = Trainer::new(
            &mut be,
            TrainConfig {
                seed,
                ..small_cfg(Algo::Mnmd3bc, 50)
            },
            1,
            &data,
            0.05,
        )
        .unwrap();
        for _ in 0..50 {
            tr.step(&mut be);
        }
        weights(&tr)
    };
    assert_eq!(run(3), run(3));
    assert_ne!(run(3), run(4));
}

/// A trainer built from a dataset it owns (`visor train`: the arrays encoded in place and
/// handed to the backend, held once) trains exactly as one built from a borrowed dataset, and
/// its buffers are the same.
#[test]
fn a_trainer_on_an_owned_dataset_trains_the_same_bits() {
    let data = toy(500);
    let cfg = TrainConfig {
        steps: 30,
        ..small_cfg(Algo::Mnmd3bc, 30)
    };
    let mut be = Cpu::new();
    let mut borrowed = Trainer::new(&mut be, cfg.clone(), 2, &data, 0.05).unwrap();
    let mut owned = Trainer::from_transitions(&mut be, cfg, 2, data.clone(), 0.05).unwrap();
    assert_eq!(borrowed.buffer_bytes(&be), owned.buffer_bytes(&be));
    for _ in 0..30 {
        borrowed.step(&mut be);
        owned.step(&mut be);
    }
    assert_eq!(weights(&borrowed), weights(&owned));
    assert_eq!(borrowed.stats(&mut be), owned.stats(&mut be));
    // The in-place encoding against one written out here: each observation row encoded into a
    // fresh row, then the normaliser of those rows.
    let rig = Rig::preset("puma560").unwrap().spec();
    let policy = owned.policy(&mut be, 0, &rig);
    let s = data.state_dim;
    let mut encoded = vec![0f32; data.observations.len()];
    for (src, dst) in data
        .observations
        .chunks_exact(s)
        .zip(encoded.chunks_exact_mut(s))
    {
        policy.input.encode_unclipped(src, dst);
    }
    assert_eq!(policy.norm, Normalizer::from_rows(&encoded, s));
}

/// The two-thread CPU backend splits every op into the same two parts the one-thread backend runs
/// in turn, so a training run is bit-identical on one core or two, at every SIMD level; at the
/// paper's sizes (batch 8, 256-256, 3 critics) so that the products really run split.
#[test]
fn two_threads_give_the_same_bits_as_one() {
    let data = toy(500);
    let run = |threads, simd| {
        let mut be = Cpu::with_threads(threads).with_simd(simd);
        let cfg = TrainConfig {
            steps: 20,
            ..TrainConfig::preset(Algo::Mnmd3bc)
        };
        let mut tr = Trainer::new(&mut be, cfg, 1, &data, 0.05).unwrap();
        for _ in 0..20 {
            tr.step(&mut be);
        }
        weights(&tr)
    };
    for simd in [Simd::Scalar, Simd::Avx2, Simd::Avx512] {
        let one = run(1, simd);
        assert!(one.iter().flatten().all(|v| v.is_finite()));
        assert!(one == run(2, simd), "{simd:?}: 1 and 2 threads differ");
    }
}

#[test]
fn mean_and_min_targets_follow_the_config() {
    let data = toy(500);
    let run = |target| {
        let mut be = Cpu::new();
        let cfg = TrainConfig {
            target,
            ..small_cfg(Algo::Mnmd3bc, 20)
        };
        let mut tr = Trainer::new(&mut be, cfg, 1, &data, 0.05).unwrap();
        for _ in 0..20 {
            tr.step(&mut be);
        }
        tr.stats(&mut be).critic_loss
    };
    // Same seed and batches: only the target reduction differs, so the runs must diverge.
    assert_ne!(run(TargetReduce::Mean), run(TargetReduce::Min));
    assert_eq!(
        TrainConfig::preset(Algo::Mnmd3bc).target,
        TargetReduce::Mean
    );
    assert_eq!(TrainConfig::preset(Algo::Td3bc).target, TargetReduce::Min);
    assert_eq!(TrainConfig::preset(Algo::Mnmd3bc).critics, 3);
    assert_eq!(TrainConfig::preset(Algo::Td3bc).critics, 2);
}

/// K stacked agents: agent k starts from, and trains to, the weights a lone run with seed
/// `seed + k` has, bit for bit, so a sweep may stack its seeds or run each alone (on another
/// machine) and get the same policies. Every agent is compared, actor and critics, at every
/// SIMD level, including stacks whose flat buffers (the output layers' biases: K·M and K·A
/// values) are longer than one 16-lane block while a lone run's are not, and a 6-DOF arm with
/// 3 critics, where the cut between the two parts of the critics' input gradient (18 columns
/// each) falls at an odd column of the second critic in a lone run and between critics in a
/// stack of two.
#[test]
fn stacked_agents_train_like_lone_runs() {
    let rig = RigSpec::preset("puma560").unwrap();
    let cases = [
        (Algo::Td3bc, 1, 2, 3, 3),
        (Algo::Mnmd3bc, 1, 3, 3, 3),
        (Algo::Mnmd3bc, 2, 3, 3, 3),
        (Algo::Mnmd3bc, 1, 10, 3, 3),
        (Algo::Mnmd3bc, 2, 3, 6, 3),
        (Algo::Mnmd3bc, 1, 3, 2, 6),
    ];
    for simd in [Simd::Scalar, Simd::Avx2, Simd::Avx512] {
        for (algo, threads, critics, k, joints) in cases {
            let data = toy_arm(300, 2 * 3 + joints, joints);
            let cfg = TrainConfig {
                critics,
                ..small_cfg(algo, 40)
            };
            let mut be = Cpu::with_threads(threads).with_simd(simd);
            let mut stacked = Trainer::new(&mut be, cfg.clone(), k, &data, 0.05).unwrap();
            let mut lone: Vec<_> = (0..k)
                .map(|a| {
                    let seed = TrainConfig {
                        seed: cfg.seed + a as u64,
                        ..cfg.clone()
                    };
                    Trainer::new(&mut be, seed, 1, &data, 0.05).unwrap()
                })
                .collect();
            for step in [0, 40] {
                while stacked.step < step {
                    stacked.step(&mut be);
                }
                for (a, l) in lone.iter_mut().enumerate() {
                    while l.step < step {
                        l.step(&mut be);
                    }
                    let what = format!(
                        "{simd:?}, {algo:?}, {joints} joints, M = {critics}, K = {k}, {threads} \
                         threads, agent {a}, step {step}"
                    );
                    assert_eq!(
                        stacked.policy(&mut be, a, &rig).layers,
                        l.policy(&mut be, 0, &rig).layers,
                        "{what}: actor"
                    );
                    assert_eq!(
                        stacked.critics_of(&mut be, a),
                        l.critics_of(&mut be, 0),
                        "{what}: critics"
                    );
                }
            }
        }
    }
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("visor-train-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn resume_is_bit_identical_to_an_uninterrupted_run() {
    let data = toy(500);
    let rig = RigSpec::preset("puma560").unwrap();
    // Batch 8 takes the target path of two steps at once: resuming at step 24 starts inside
    // the pair of steps 23 and 24, at 25 with a pair.
    for (agents, batch, at) in [(1, 32, 25), (2, 32, 25), (1, 8, 24), (2, 8, 24), (1, 8, 25)] {
        let cfg = TrainConfig {
            batch,
            ..small_cfg(Algo::Mnmd3bc, 60)
        };
        let mut be = Cpu::new();
        let mut full = Trainer::new(&mut be, cfg.clone(), agents, &data, 0.05).unwrap();
        for _ in 0..60 {
            full.step(&mut be);
        }
        let mut first = Trainer::new(&mut be, cfg.clone(), agents, &data, 0.05).unwrap();
        for _ in 0..at {
            first.step(&mut be);
        }
        let ck = tmp(&format!("ck{agents}-{batch}-{at}.safetensors"));
        first.save_checkpoint(&mut be, &rig, &ck).unwrap();
        let mut resumed = Trainer::new(&mut be, cfg.clone(), agents, &data, 0.05).unwrap();
        resumed.load_checkpoint(&mut be, &rig, &ck).unwrap();
        assert_eq!(resumed.step, at);
        assert_eq!(weights(&resumed), weights(&first));
        for _ in at..60 {
            resumed.step(&mut be);
        }
        let what = format!("agents = {agents}, batch {batch}, resumed at {at}");
        assert_eq!(weights(&resumed), weights(&full), "{what}");
        // A trainer that loads a checkpoint at the step it is at takes the target path again
        // from the loaded targets, not from its own (here halved in the checkpoint's first
        // target-critic layer).
        let w: Vec<f32> = first.critic_target.layers[0]
            .w
            .iter()
            .map(|v| v * 0.5)
            .collect();
        be.write(&mut first.critic_target.layers[0].w, &w);
        let ck2 = tmp(&format!("ck{agents}-{batch}-{at}-halved.safetensors"));
        first.save_checkpoint(&mut be, &rig, &ck2).unwrap();
        let run_from = |be: &mut Cpu, before: u64| {
            let mut tr = Trainer::new(be, cfg.clone(), agents, &data, 0.05).unwrap();
            for _ in 0..before {
                tr.step(be);
            }
            tr.load_checkpoint(be, &rig, &ck2).unwrap();
            for _ in at..60 {
                tr.step(be);
            }
            weights(&tr)
        };
        let fresh = run_from(&mut be, 0);
        assert_ne!(fresh, weights(&full), "{what}");
        assert_eq!(
            run_from(&mut be, at),
            fresh,
            "{what}, loaded over a run at that step"
        );
    }
}

#[test]
fn policy_round_trip_and_bad_files() {
    let data = toy(300);
    let rig = RigSpec::preset("puma560").unwrap();
    let mut be = Cpu::new();
    let mut tr = Trainer::new(&mut be, small_cfg(Algo::Mnmd3bc, 5), 1, &data, 0.05).unwrap();
    for _ in 0..5 {
        tr.step(&mut be);
    }
    let pol = tr.policy(&mut be, 0, &rig);
    let p = tmp("pol.safetensors");
    save_policy(&pol, &p).unwrap();
    let back = load_policy(&p).unwrap();
    assert_eq!(back, pol);
    let s = [500.0, 500.0, 900.0, 510.0, 505.0, 890.0, 0.1, 1.0, -2.0];
    assert_eq!(back.act(&s).unwrap(), pol.act(&s).unwrap());
    assert!(pol.act(&s).unwrap().iter().all(|a| a.abs() <= 0.05 + 1e-6));
    assert!(
        pol.act(&s[..8])
            .unwrap_err()
            .to_string()
            .contains("expected 9 values, got 8")
    );

    let bytes = std::fs::read(&p).unwrap();
    let err = |b: &[u8]| {
        policy_from_bytes(b, std::path::Path::new("x.safetensors"))
            .unwrap_err()
            .to_string()
    };
    assert!(err(&bytes[..bytes.len() / 2]).contains("x.safetensors"));
    assert!(err(b"garbage").contains("not a readable safetensors"));
    // A checkpoint is not a policy.
    let ck = tmp("ck.safetensors");
    tr.save_checkpoint(&mut be, &rig, &ck).unwrap();
    let e = err(&std::fs::read(&ck).unwrap());
    assert!(
        e.contains("`kind` is checkpoint, expected policy") && e.contains("visor train --resume"),
        "{e}"
    );
    // Nor is a policy a checkpoint: resuming from one says which file to use.
    let e = tr
        .load_checkpoint(&mut be, &rig, &p)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`kind` is policy, expected checkpoint") && e.contains(".ckpt.safetensors"),
        "{e}"
    );
    // A checkpoint for another arm or another config is refused on resume.
    let wpr1 = RigSpec::preset("wpr1").unwrap();
    let e = tr
        .load_checkpoint(&mut be, &wpr1, &ck)
        .unwrap_err()
        .to_string();
    assert!(e.contains("`arm` is puma560, expected wpr1"), "{e}");
    let mut other = Trainer::new(
        &mut be,
        TrainConfig {
            critics: 4,
            ..small_cfg(Algo::Mnmd3bc, 5)
        },
        1,
        &data,
        0.05,
    )
    .unwrap();
    let e = other
        .load_checkpoint(&mut be, &rig, &ck)
        .unwrap_err()
        .to_string();
    assert!(e.contains("different configuration"), "{e}");
    // Flipped bytes in the data region: either rejected or (if only a value changed) still a
    // valid file; truncation always fails.
    let ckb = std::fs::read(&ck).unwrap();
    std::fs::write(&ck, &ckb[..ckb.len() - 10]).unwrap();
    assert!(tr.load_checkpoint(&mut be, &rig, &ck).is_err());
    let _ = Rig::preset("puma560").unwrap();
}

#[test]
fn bad_configs_are_rejected() {
    let data = toy(50);
    let mut be = Cpu::new();
    for cfg in [
        TrainConfig {
            critics: 0,
            ..TrainConfig::default()
        },
        TrainConfig {
            batch: 0,
            ..TrainConfig::default()
        },
        TrainConfig {
            gamma: 1.5,
            ..TrainConfig::default()
        },
        TrainConfig {
            bc: BcWeight::Paper { lambda: 2.0 },
            ..TrainConfig::default()
        },
        TrainConfig {
            hidden: vec![],
            ..TrainConfig::default()
        },
    ] {
        assert!(Trainer::new(&mut be, cfg, 1, &data, 0.05).is_err());
    }
    let f = tmp("cfg.toml");
    std::fs::write(&f, "critics = 5\nsteps = 10\n").unwrap();
    let c = TrainConfig::from_file(&f, Some(Algo::Td3bc)).unwrap();
    assert_eq!((c.critics, c.steps, c.target), (5, 10, TargetReduce::Min));
    std::fs::write(&f, "critcs = 5\n").unwrap();
    assert!(
        TrainConfig::from_file(&f, None)
            .unwrap_err()
            .to_string()
            .contains("unknown setting `critcs`")
    );
}

/// The controller's transposed fast path gives the reference policy's action (up to float
/// summation order).
#[test]
fn policy_controller_matches_the_reference_forward() {
    use visor_core::control::{Controller, PolicyController};
    let data = toy(300);
    let mut be = Cpu::new();
    let mut tr = Trainer::new(&mut be, small_cfg(Algo::Mnmd3bc, 20), 1, &data, 0.05).unwrap();
    for _ in 0..20 {
        tr.step(&mut be);
    }
    let pol = tr.policy(&mut be, 0, &RigSpec::preset("puma560").unwrap());
    let mut c = PolicyController::new(pol.clone());
    for i in 0..50 {
        let s: Vec<f64> = data.obs(i).iter().map(|&v| v as f64).collect();
        let want = pol.act(&s).unwrap();
        let mut got = vec![0.0; 3];
        // Each state on its own: a first step, before any aid has a history to act on.
        c.reset();
        c.act(&s, &mut got);
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
    }
}

/// The policy maps `[f, f*, q]` to `[f, f* − f, q]` with the error clip before normalising, the
/// way its file says (format version 2); a version-1 file (written before the input map
/// existed) still loads, as the raw encoding it was trained on; other versions are refused.
#[test]
fn state_encoding_is_stored_with_the_policy_and_old_files_load_raw() {
    use std::collections::HashMap;
    use visor_core::algo::{InputMap, StateEncoding};
    let data = toy(300);
    let rig = RigSpec::preset("puma560").unwrap();
    let mut be = Cpu::new();
    let cfg = TrainConfig {
        error_clip: Some(0.5),
        ..small_cfg(Algo::Mnmd3bc, 10)
    };
    let mut tr = Trainer::new(&mut be, cfg, 1, &data, 0.05).unwrap();
    for _ in 0..10 {
        tr.step(&mut be);
    }
    let pol = tr.policy(&mut be, 0, &rig);
    assert_eq!(
        pol.input,
        InputMap {
            encoding: StateEncoding::Error,
            error_clip: 0.5
        }
    );
    // The act is the MLP of the normalised, encoded, clipped state.
    let s = [0.2f64, -0.1, 0.3, 0.9, 0.9, -0.6, 0.1, 0.4, -0.2];
    let mut x = [0f32; 9];
    pol.input.encode(&s, &mut x);
    let e = ((x[3] * x[3] + x[4] * x[4] + x[5] * x[5]) as f64).sqrt();
    assert!((e - 0.5).abs() < 1e-6, "clipped to 0.5, got {e}");
    let mut far = s;
    far[3] += 5.0; // further along the same clipped direction is a different error...
    assert_ne!(pol.act(&far).unwrap(), pol.act(&s).unwrap());
    // ...but scaling the error beyond the clip changes nothing.
    let scaled: Vec<f64> = (0..9)
        .map(|j| {
            if (3..6).contains(&j) {
                s[j - 3] + 3.0 * (s[j] - s[j - 3])
            } else {
                s[j]
            }
        })
        .collect();
    let (a, b) = (pol.act(&scaled).unwrap(), pol.act(&s).unwrap());
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-6, "{x} vs {y}");
    }
    let p = tmp("enc.safetensors");
    save_policy(&pol, &p).unwrap();
    assert_eq!(load_policy(&p).unwrap(), pol);

    // Rewrite the file's metadata as version 1 (no error_clip) and as an unknown version 9.
    let bytes = std::fs::read(&p).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, md) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = md.metadata().clone().unwrap();
    let rewrite = |version: &str| -> Vec<u8> {
        let mut m: HashMap<String, String> = meta.clone();
        m.insert("format_version".into(), version.into());
        m.remove("error_clip");
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> =
            st.tensors().into_iter().collect();
        safetensors::serialize(views, Some(m)).unwrap()
    };
    let v1 = policy_from_bytes(&rewrite("1"), std::path::Path::new("v1.safetensors")).unwrap();
    assert_eq!(v1.input, InputMap::RAW);
    assert_eq!(v1.config.encoding, StateEncoding::Raw);
    let mut raw = [0f32; 9];
    v1.input.encode(&s, &mut raw);
    assert_eq!(raw[3], 0.9, "a version-1 policy sees the target itself");
    let e = policy_from_bytes(&rewrite("9"), std::path::Path::new("v9.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("v9.safetensors") && e.contains("format_version"),
        "{e}"
    );
    // A version-2 file must say its clip.
    let e = policy_from_bytes(&rewrite("2"), std::path::Path::new("v2.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("error_clip"), "{e}");
}

/// The benchmark's traffic model counts each stack's parameters as the README's formula says:
/// for the puma560 layout at 256-256 with M = 3 and d = 2, batch 8, 10.3 MB a step per agent
/// (the target networks read once for the two steps that share them), K times that for K
/// stacked agents; 10.8 MB at batch 32, where each step takes its own target path.
#[test]
fn the_traffic_model_counts_parameters_per_use() {
    let data = toy(100);
    let mut be = Cpu::new();
    let cfg = TrainConfig::preset(Algo::Mnmd3bc);
    let one = Trainer::new(&mut be, cfg.clone(), 1, &data, 0.05).unwrap();
    // Critic (12 → 256 → 256 → 1) × 3 and actor (9 → 256 → 256 → 3), weights and biases.
    let pc = 3.0 * (12.0 * 256.0 + 256.0 + 256.0 * 256.0 + 256.0 + 256.0 + 1.0);
    let pa = 9.0 * 256.0 + 256.0 + 256.0 * 256.0 + 256.0 + 256.0 * 3.0 + 3.0;
    assert_eq!(one.critic.param_count() as f64, pc);
    assert_eq!(one.actor.param_count() as f64, pa);
    let want = 4.0 * (8.0 * pc + (pc + pa) / 2.0 + (10.0 * pa + 4.0 * pc) / 2.0);
    assert_eq!(one.bytes_per_step(), want);
    assert!((want / 1e6 - 10.26).abs() < 0.01, "{want}");
    assert_eq!(step_traffic(&cfg, 1, 9, 3), want);
    let four = Trainer::new(&mut be, cfg.clone(), 4, &data, 0.05).unwrap();
    assert_eq!(four.bytes_per_step(), 4.0 * want);
    assert_eq!(step_traffic(&cfg, 4, 9, 3), 4.0 * want);
    let b32 = TrainConfig {
        batch: 32,
        ..cfg.clone()
    };
    let each = Trainer::new(&mut be, b32.clone(), 1, &data, 0.05).unwrap();
    let want = 4.0 * (9.0 * pc + pa + (10.0 * pa + 4.0 * pc) / 2.0);
    assert_eq!(each.bytes_per_step(), want);
    assert!((want / 1e6 - 10.82).abs() < 0.01, "{want}");
    assert_eq!(step_traffic(&b32, 1, 9, 3), want);
}

/// The memory model counts exactly what `Trainer::new` allocates, and a run whose networks do not fit
/// the machine is an error that names them, returned before anything is allocated (the process
/// would otherwise abort, or be killed by the OOM killer).
#[test]
fn networks_too_big_for_the_machine_are_refused_before_they_are_allocated() {
    let data = toy(100);
    let mut be = Cpu::new();
    let cfg = TrainConfig::preset(Algo::Mnmd3bc);
    for (agents, batch, algo) in [
        (1, 8, Algo::Mnmd3bc),
        (2, 256, Algo::Mnmd3bc),
        (3, 5, Algo::Td3bc),
    ] {
        let c = TrainConfig {
            batch,
            ..TrainConfig::preset(algo)
        };
        let tr = Trainer::new(&mut be, c.clone(), agents, &data, 0.05).unwrap();
        let est = train_memory(&c, agents, 9, 3, 100).unwrap();
        assert_eq!(
            est.bytes,
            tr.buffer_bytes(&be),
            "{agents} agents, batch {batch}"
        );
        assert_eq!(est.data, tr.data().bytes(), "the dataset's share");
    }
    let est = train_memory(&cfg, 2, 9, 3, 100).unwrap();
    assert_eq!(est.largest, 2 * 3 * 256 * 256, "the critics' hidden layer");

    let overflow = TrainConfig {
        hidden: vec![usize::MAX],
        ..cfg.clone()
    };
    assert_eq!(train_memory(&overflow, 1, 9, 3, 100), None);
    let err = Trainer::new(&mut be, overflow, 1, &data, 0.05)
        .err()
        .unwrap();
    assert!(err.to_string().contains("more than 2^64 bytes"), "{err}");

    let huge = TrainConfig {
        hidden: vec![1 << 20, 1 << 20],
        ..cfg
    };
    let need = train_memory(&huge, 1, 9, 3, 100).unwrap().bytes;
    match be.memory_available() {
        Some(have) if have < need => {
            let err = Trainer::new(&mut be, huge, 1, &data, 0.05)
                .err()
                .unwrap()
                .to_string();
            for want in ["hidden", "[1048576, 1048576]", "GiB", "available"] {
                assert!(err.contains(want), "{want} in {err}");
            }
        }
        other => eprintln!("skipped the refusal: {other:?} bytes available, {need} needed"),
    }
}

/// A study's progress as counted agent-steps and the notes it was given.
#[derive(Default)]
struct Counted {
    units: std::sync::atomic::AtomicU64,
    notes: std::sync::Mutex<Vec<String>>,
}

impl visor_core::study::Progress for Counted {
    fn stage(&self, _: &str, _: u64) {}
    fn advance(&self, units: u64) {
        self.units
            .fetch_add(units, std::sync::atomic::Ordering::Relaxed);
    }
    fn note(&self, line: &str) {
        self.notes.lock().unwrap().push(line.to_string());
    }
}

/// `train_all` trains a job whose stack would outgrow the caches as smaller stacks (the
/// paper's 256-256 networks: one agent each, consecutive seeds, outputs with them), keeps small
/// networks stacked, and returns the policies the uncut stack trains.
#[test]
fn big_stacks_are_cut_and_train_the_same_policies() {
    let rig = Rig::preset("puma560").unwrap();
    let ds = dataset::build(
        &rig,
        &EnvConfig::default(),
        &CollectConfig::walks(2, 40),
        &RecombineConfig::default(),
        |_, _| {},
    )
    .unwrap();
    let job = |hidden: usize| TrainJob {
        dataset: 0,
        cfg: TrainConfig {
            steps: 6,
            batch: 8,
            seed: 40,
            hidden: vec![hidden, hidden],
            ..TrainConfig::preset(Algo::Mnmd3bc)
        },
        agents: 3,
        outs: (0..3)
            .map(|k| tmp(&format!("stack{k}.safetensors")))
            .collect(),
    };
    let big = job(256);
    let cut = stacks(&big, &ds);
    assert_eq!(cut.len(), 3, "10.8 MB an agent: one agent a stack");
    for (k, s) in cut.iter().enumerate() {
        assert_eq!((s.agents, s.cfg.seed), (1, 40 + k as u64));
        assert_eq!(s.outs, vec![big.outs[k].clone()]);
    }
    let small = stacks(&job(16), &ds);
    assert_eq!(
        (small.len(), small[0].agents),
        (1, 3),
        "small networks stay stacked"
    );

    let uncut = train_stack(&mut Cpu::new(), &ds, &big, &|_| {}).unwrap();
    let done = Counted::default();
    let all = train_all(
        std::slice::from_ref(&ds),
        vec![big.clone()],
        2,
        Simd::detect(),
        &done,
    )
    .unwrap();
    assert_eq!(all.len(), 1);
    let layers =
        |ps: &[visor_core::algo::Policy]| ps.iter().map(|p| p.layers.clone()).collect::<Vec<_>>();
    assert_eq!(
        layers(&all[0]),
        layers(&uncut),
        "cut stacks train the uncut stack's policies"
    );
    assert_eq!(
        done.units.into_inner(),
        3 * 6,
        "progress counts agent-steps"
    );
    assert_eq!(
        done.notes.into_inner().unwrap(),
        Vec::<String>::new(),
        "the memory fits two at once"
    );
    for (k, path) in big.outs.iter().enumerate() {
        assert_eq!(load_policy(path).unwrap().layers, uncut[k].layers);
    }
}

/// A sweep's points on one dataset that encode it alike share one copy in `train_all` (the
/// first point's), and each trains what it trains alone; a point that normalises otherwise,
/// or trains on another dataset, gets its own copy.
#[test]
fn jobs_that_encode_a_dataset_alike_share_it_and_train_as_alone() {
    use visor_core::algo::BcWeight;
    use visor_core::study::data_copies;
    let rig = Rig::preset("puma560").unwrap();
    let build = |episodes| {
        dataset::build(
            &rig,
            &EnvConfig::default(),
            &CollectConfig::walks(episodes, 40),
            &RecombineConfig::default(),
            |_, _| {},
        )
        .unwrap()
    };
    let datasets = [build(2), build(3)];
    let job = |dataset: usize, lambda: f32, normalize: bool| TrainJob {
        dataset,
        cfg: TrainConfig {
            steps: 6,
            batch: 8,
            seed: 7,
            hidden: vec![32, 32],
            normalize,
            bc: BcWeight::Paper { lambda },
            ..TrainConfig::preset(Algo::Mnmd3bc)
        },
        agents: 2,
        outs: Vec::new(),
    };
    let jobs = vec![
        job(0, 0.7, true),
        job(0, 0.5, false),
        job(1, 0.7, true),
        job(0, 0.9, true),
        job(0, 0.3, false),
    ];
    assert_eq!(data_copies(&jobs), vec![0, 1, 2, 0, 1]);
    let all = train_all(
        &datasets,
        jobs.clone(),
        2,
        Simd::detect(),
        &Counted::default(),
    )
    .unwrap();
    for (i, j) in jobs.iter().enumerate() {
        let alone = train_stack(&mut Cpu::new(), &datasets[j.dataset], j, &|_| {}).unwrap();
        let layers = |ps: &[visor_core::algo::Policy]| {
            ps.iter().map(|p| p.layers.clone()).collect::<Vec<_>>()
        };
        assert_eq!(layers(&all[i]), layers(&alone), "job {i}");
        assert_eq!(
            all[i][0].config.bc, j.cfg.bc,
            "job {i} keeps its own config"
        );
    }
}

/// `visor train --agents K` on the CPU trains a cohort: stacks of consecutive seeds side by
/// side on the cores, sharing one copy of the data. It must train exactly what one stack of all
/// K agents trains (every agent's actor, the checkpoint file byte for byte, the per-agent
/// losses), and either must resume the other's checkpoint.
#[test]
fn a_cohort_trains_checkpoints_and_resumes_like_one_stack() {
    use visor_core::algo::Cohort;
    use visor_core::algo::run::{RunOptions, Solo, Training, run_training};
    let data = toy(400);
    let rig = RigSpec::preset("puma560").unwrap();
    let small = small_cfg(Algo::Mnmd3bc, 30);
    // The paper's networks train as lone runs: three of them on two cores take turns.
    let paper = TrainConfig {
        hidden: vec![256, 256],
        ..small.clone()
    };
    let lone = vec![(0, 1), (1, 1), (2, 1)];
    for (agents, cfg, want) in [
        (3, small.clone(), vec![(0, 2), (2, 1)]),
        (5, small, vec![(0, 3), (3, 2)]),
        (3, paper, lone),
    ] {
        let opts = |name: &str| RunOptions {
            log_every: 10,
            csv: None,
            checkpoint_every: 20,
            checkpoint_path: Some(tmp(&format!(
                "{name}{agents}-{}.ckpt.safetensors",
                cfg.hidden[0]
            ))),
        };
        let mut be = Cpu::with_threads(2);
        let mut stacked = Trainer::new(&mut be, cfg.clone(), agents, &data, 0.05).unwrap();
        let mut solo = Solo {
            be: &mut be,
            trainer: &mut stacked,
        };
        let last_stacked = run_training(&mut solo, &rig, &opts("stack"), |_| {}).unwrap();

        let mut cohort = Cohort::new(cfg.clone(), agents, 2, data.clone(), 0.05).unwrap();
        assert_eq!(cohort.stacks(), want, "K = {agents}");
        assert_eq!(
            std::sync::Arc::strong_count(cohort.data()),
            want.len() + 1,
            "every stack samples from the one copy of the data"
        );
        let last = run_training(&mut cohort, &rig, &opts("cohort"), |_| {}).unwrap();
        assert_eq!(cohort.step(), 30);
        for k in 0..agents {
            let p = cohort.policy(k, &rig);
            assert_eq!(
                p.layers,
                stacked.policy(&mut be, k, &rig).layers,
                "agent {k}"
            );
            assert_eq!(p.config.seed, cfg.seed + k as u64);
        }
        assert_eq!(
            last.critic_loss_per_agent,
            last_stacked.critic_loss_per_agent
        );
        assert_eq!(last.critic_loss, last_stacked.critic_loss);
        assert_eq!(last.bc_loss, last_stacked.bc_loss);
        // Mean Q is summed per stack, then over the stacks: equal to rounding.
        assert!((last.mean_q - last_stacked.mean_q).abs() <= 1e-5 * last_stacked.mean_q.abs());
        let (ck_stack, ck_cohort) = (
            tmp(&format!("stack{agents}-{}.ckpt.safetensors", cfg.hidden[0])),
            tmp(&format!(
                "cohort{agents}-{}.ckpt.safetensors",
                cfg.hidden[0]
            )),
        );
        assert_eq!(
            std::fs::read(&ck_stack).unwrap(),
            std::fs::read(&ck_cohort).unwrap(),
            "the checkpoint at step 20 is the same file"
        );

        // A cohort resumes a stack's checkpoint and ends where the uninterrupted run did.
        let mut resumed = Cohort::new(cfg.clone(), agents, 2, data.clone(), 0.05).unwrap();
        resumed.load_checkpoint(&rig, &ck_stack).unwrap();
        assert_eq!(resumed.step(), 20);
        resumed.train_to(30);
        for k in 0..agents {
            assert_eq!(
                resumed.policy(k, &rig).layers,
                stacked.policy(&mut be, k, &rig).layers,
                "resumed agent {k}"
            );
        }
        // One of another agent count is refused by name.
        let mut other = Cohort::new(cfg.clone(), agents + 1, 2, data.clone(), 0.05).unwrap();
        let e = other
            .load_checkpoint(&rig, &ck_cohort)
            .unwrap_err()
            .to_string();
        assert!(e.contains("agents"), "{e}");
    }
}

/// Trainers share a dataset only where they would have encoded it alike.
#[test]
fn sharing_data_needs_the_same_encoding() {
    let data = toy(100);
    let cfg = small_cfg(Algo::Mnmd3bc, 10);
    let mut be = Cpu::new();
    let first = Trainer::new(&mut be, cfg.clone(), 1, &data, 0.05).unwrap();
    let shared = first.data().clone();
    let seed = TrainConfig {
        seed: 9,
        ..cfg.clone()
    };
    let mut second = Trainer::sharing(&mut be, seed.clone(), 1, &shared).unwrap();
    let mut alone = Trainer::new(&mut be, seed, 1, &data, 0.05).unwrap();
    for _ in 0..10 {
        second.step(&mut be);
        alone.step(&mut be);
    }
    assert_eq!(weights(&second), weights(&alone));
    let raw = TrainConfig {
        normalize: !cfg.normalize,
        ..cfg
    };
    let e = Trainer::sharing(&mut be, raw, 1, &shared)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("normalize"), "{e}");
}

/// A profiled backend passes every op through as it is: it trains the same bits as the backend
/// it wraps, on one thread and two, and the products it times add up to the FLOPs the trainer's
/// model counts (`flops_per_step`, which `visor bench train` reports GFLOP/s from).
#[test]
fn a_profiled_backend_trains_the_same_bits_and_times_every_product() {
    let data = toy(500);
    for (algo, batch, threads) in [
        (Algo::Mnmd3bc, 8, 1),
        (Algo::Td3bc, 8, 2),
        (Algo::Mnmd3bc, 64, 2),
    ] {
        let cfg = TrainConfig {
            batch,
            ..small_cfg(algo, 20)
        };
        let mut plain_be = Cpu::with_threads(threads);
        let mut plain = Trainer::new(&mut plain_be, cfg.clone(), 1, &data, 0.05).unwrap();
        let mut be = Profiled::new(Cpu::with_threads(threads));
        let mut tr = Trainer::new(&mut be, cfg, 1, &data, 0.05).unwrap();
        plain.train_to(&mut plain_be, 20);
        be.reset();
        let t0 = std::time::Instant::now();
        tr.train_to(&mut be, 20);
        let wall = t0.elapsed();
        let what = format!("{algo:?} batch {batch} threads {threads}");
        assert_eq!(weights(&tr), weights(&plain), "{what}");
        let ops = be.ops();
        let flops: u64 = ops.iter().map(|o| o.flops).sum();
        // At batch 8 the target path runs for the two steps that share the target networks
        // at once: groups {0} (drawn twice), {1, 2}, …, {19, 20} in 20 steps, so two blocks
        // more than the steps (the model counts one a step).
        let ahead = tr.actor_target.rows / batch;
        let groups = if ahead == 1 { 20 } else { 11 };
        let extra = (groups * ahead - 20) as f64 / ahead as f64;
        let target_pass =
            (tr.actor_target.forward_flops() + tr.critic_target.forward_flops()) as f64;
        let model = tr.flops_per_step() * 20.0 + extra * target_pass;
        assert!(
            (flops as f64 - model).abs() <= 1e-9 * model,
            "{what}: {flops} against {model}"
        );
        let draws: u64 = ops
            .iter()
            .filter(|o| o.op == "fill_indices")
            .map(|o| o.calls)
            .sum();
        let blocks = if ahead == 1 { 0 } else { groups * ahead };
        assert_eq!(
            draws,
            20 + blocks as u64,
            "{what}: one minibatch a step, and each target block's"
        );
        // Every weight-gradient product feeds Adam in place, the soft update on every other step.
        assert!(
            ops.iter()
                .any(|o| o.op == "matmul_adam" && o.shape.ends_with("+soft")),
            "{what}"
        );
        assert!(
            ops.iter()
                .any(|o| o.op == "matmul_adam" && !o.shape.ends_with("+soft")),
            "{what}"
        );
        let p = StepProfile::of(ops, 20, wall);
        let inside: f64 = p.ops.iter().map(|o| o.share).sum();
        assert!(
            inside <= 1.0 + 1e-9 && inside > 0.0,
            "{what}: ops take {inside} of the steps"
        );
        assert!((inside + p.outside_share - 1.0).abs() < 1e-6, "{what}");
        assert!(
            p.ops
                .windows(2)
                .all(|w| w[0].us_per_step >= w[1].us_per_step),
            "{what}"
        );
        assert!(
            p.ops
                .iter()
                .filter(|o| o.op.starts_with("matmul"))
                .all(|o| o.gflops.is_some())
        );
        // The hand-offs' parts are timed where there is a second core: a split op's at most
        // once a call, each part (and the caller's wait after its own) inside the op's time.
        // (How many are timed depends on the host: a run the caller took back from a late
        // worker, or ran solo, has no worker part; the pool's own test times them for sure.)
        if threads == 1 {
            assert!(
                p.split.is_none() && p.ops.iter().all(|o| o.split.is_none()),
                "{what}"
            );
            continue;
        }
        let timed: Vec<_> = p.ops.iter().filter_map(|o| Some((o, o.split?))).collect();
        for (o, t) in &timed {
            assert!(t.runs_per_step <= o.calls_per_step + 1e-9, "{what}: {o:?}");
            let slack = 1.0 + 1e-9;
            assert!(
                t.caller_us + t.caller_waited_us <= o.us_per_step * slack
                    && t.worker_us <= o.us_per_step * slack,
                "{what}: {o:?}"
            );
        }
        let runs: f64 = timed.iter().map(|(_, t)| t.runs_per_step).sum();
        let total = p.split.map_or(0.0, |t| t.runs_per_step);
        assert!(
            (runs - total).abs() < 1e-9,
            "{what}: the step's total is its ops'"
        );
    }
}
