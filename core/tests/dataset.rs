//! Dataset invariants, file round-trips, and rejection of damaged files.

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use visor_core::Rig;
use visor_core::dataset::{self, CollectConfig, Dataset, Format, RecombineConfig};
use visor_core::env::{EnvConfig, reward};

fn small(arm: &str, offsets: usize) -> Dataset {
    let rig = Rig::preset(arm).unwrap();
    let collect = CollectConfig {
        episodes: 4,
        steps: 150,
        seed: 7,
        ..Default::default()
    };
    dataset::build(
        &rig,
        &EnvConfig::default(),
        &collect,
        &RecombineConfig {
            offsets,
            ..RecombineConfig::literal()
        },
        |_, _| {},
    )
    .unwrap()
}

#[test]
fn invariants_hold() {
    for arm in ["puma560", "wpr1"] {
        let ds = small(arm, 4);
        let rig = Rig::from_spec(ds.meta.rig.clone()).unwrap();
        let env = &ds.meta.env;
        let t = &ds.transitions;
        assert!(!t.is_empty());
        let n = rig.arm.n();
        for i in 0..t.len() {
            let (s, s2, a) = (t.obs(i), t.next_obs(i), t.action(i));
            assert!(
                a.iter().all(|x| x.abs() < 0.05),
                "action within the open bound"
            );
            let q: Vec<f64> = s[6..].iter().map(|&x| x as f64).collect();
            let q2: Vec<f64> = s2[6..].iter().map(|&x| x as f64).collect();
            for (j, (&v, &(lo, hi))) in q.iter().zip(&rig.arm.controlled_limits()).enumerate() {
                assert!(
                    v >= lo as f32 as f64 - 1e-6 && v <= hi as f32 as f64 + 1e-6,
                    "q{j} = {v}"
                );
            }
            for j in 0..n {
                assert!(
                    (q2[j] - q[j] - a[j] as f64).abs() < 1e-5,
                    "a_t = q_(t+1) - q_t"
                );
            }
            let f2: [f64; 3] = std::array::from_fn(|k| s2[k] as f64);
            let target: [f64; 3] = std::array::from_fn(|k| s[3 + k] as f64);
            let a64: Vec<f64> = a.iter().map(|&x| x as f64).collect();
            let r = reward(env.alpha, env.beta, &f2, &target, &a64);
            assert!(
                (r - t.rewards[i] as f64).abs() < 1e-3 * r.abs().max(1.0),
                "reward {i}: {r} vs {}",
                t.rewards[i]
            );
            if t.offsets[i] == 1 {
                assert_eq!(&s[3..6], &s2[..3], "k = 1: the target is the next features");
            }
            assert!(s.iter().chain(s2).all(|x| x.is_finite()));
        }
        assert!(t.offsets.contains(&4));
    }
}

#[test]
fn literal_recipe_has_zero_distance_reward_and_offsets_add_signal() {
    let ds = small("puma560", 1);
    let beta_bound = ds.meta.env.beta * 3.0 * 0.05 * 0.05;
    assert!(
        ds.transitions
            .rewards
            .iter()
            .all(|&r| (r as f64) >= -beta_bound - 1e-6)
    );
    let ds8 = small("puma560", 8);
    assert!(ds8.transitions.len() > 7 * ds.transitions.len());
    assert!(
        ds8.transitions
            .rewards
            .iter()
            .any(|&r| (r as f64) < -10.0 * beta_bound)
    );
    assert_eq!(ds8.transitions.with_max_offset(1), ds.transitions);
}

#[test]
fn collection_is_deterministic() {
    assert_eq!(small("wpr1", 2), small("wpr1", 2));
}

#[test]
fn default_collection_keeps_about_the_papers_thirty_thousand_steps() {
    let rig = Rig::preset("puma560").unwrap();
    // The default spends the paper's budget on 256 short walks; the paper's own is 16 long ones.
    for (cfg, episodes) in [
        (CollectConfig::default(), 256),
        (CollectConfig::paper(), 16),
    ] {
        let col = dataset::collect(&rig, &cfg, |_, _| {}).unwrap();
        let steps: usize = col.episodes.iter().map(|e| e.q.len()).sum();
        assert_eq!(col.episodes.len() + col.discarded, episodes);
        assert!(
            (24_000..=episodes * (cfg.steps + 1)).contains(&steps),
            "{episodes} episodes kept {steps} steps"
        );
    }
}

#[test]
fn a_dataset_too_big_for_the_machine_is_refused_while_collecting() {
    // Every kept 100,000-step episode recombined with K = 65535 makes about 5e9 transitions
    // (450 GB): the first one kept is already too many, so collection stops there instead of
    // recording all 1,000 (100 million steps) first.
    let rig = Rig::preset("puma560").unwrap();
    let collect = CollectConfig {
        episodes: 1000,
        steps: 100_000,
        ..Default::default()
    };
    let recombine = RecombineConfig {
        offsets: 65535,
        ..RecombineConfig::literal()
    };
    let mut progress = 0;
    let r = dataset::build(
        &rig,
        &EnvConfig::default(),
        &collect,
        &recombine,
        |done, _| progress = done,
    );
    match visor_core::memory::available() {
        Some(have) if have < 400_000_000_000 => {
            let err = r.expect_err("refused").to_string();
            assert!(
                err.contains("kept episode (of 1000 asked for)") && err.contains("GiB"),
                "{err}"
            );
            assert!(progress < 1000, "stopped after {progress} episodes");
        }
        other => eprintln!("skipped: {other:?} bytes available"),
    }
    // A bad K is refused before anything is collected.
    let mut collected = 0;
    let err = dataset::build(
        &rig,
        &EnvConfig::default(),
        &collect,
        &RecombineConfig {
            offsets: 0,
            ..RecombineConfig::literal()
        },
        |done, _| collected = done,
    )
    .expect_err("K = 0 refused")
    .to_string();
    assert!(err.contains("offsets") && err.contains("got 0"), "{err}");
    assert_eq!(collected, 0);
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("visor-ds-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn visor_and_npz_round_trip() {
    let ds = small("wpr1", 3);
    for (name, fmt) in [("a.visor", Format::Visor), ("a.npz", Format::Npz)] {
        let p = tmp(name);
        dataset::save(&ds, &p, fmt).unwrap();
        assert_eq!(dataset::load(&p).unwrap(), ds, "{name}");
    }
}

fn expect_bad(path: &Path, bytes: &[u8], needle: &str) {
    std::fs::write(path, bytes).unwrap();
    let err = dataset::load(path).unwrap_err().to_string();
    assert!(
        err.contains(path.file_name().unwrap().to_str().unwrap()),
        "error names the file: {err}"
    );
    assert!(err.contains(needle), "expected `{needle}` in: {err}");
}

#[test]
fn damaged_files_are_rejected_with_a_reason() {
    let ds = small("puma560", 2);
    let bytes = dataset::to_bytes(&ds).unwrap();
    let p = tmp("bad.visor");
    expect_bad(&p, &bytes[..bytes.len() / 2], "truncated");
    expect_bad(&p, &bytes[..10], "truncated");
    let mut flipped = bytes.clone();
    let mid = bytes.len() - 100;
    flipped[mid] ^= 0x40;
    expect_bad(&p, &flipped, "checksum mismatch");
    let mut magic = bytes.clone();
    magic[0] = b'X';
    expect_bad(&p, &magic, "bad magic");
    let mut version = bytes.clone();
    version[8] = 9;
    expect_bad(&p, &version, "version 9");
    let mut padded = bytes.clone();
    padded.extend_from_slice(&[0; 8]);
    expect_bad(&p, &padded, "payload");
    expect_bad(&tmp("bad.npz"), b"PK\x03\x04garbage", "not a readable .npz");
    let err = dataset::load(&tmp("missing.visor"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("missing.visor"), "{err}");
}

/// An `.npy` array (format 1.0) of `dtype` and `shape` around `data`, as numpy writes one.
fn npy(dtype: &str, shape: &str, data: &[u8]) -> Vec<u8> {
    let header = format!("{{'descr': '{dtype}', 'fortran_order': False, 'shape': {shape}, }}");
    let pad = 64 - (10 + header.len() + 1) % 64;
    let h = format!("{header}{}\n", " ".repeat(pad));
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    out.extend_from_slice(data);
    out
}

/// The data of an `.npy` array, after its header.
fn npy_data(npy: &[u8]) -> &[u8] {
    &npy[10 + u16::from_le_bytes([npy[8], npy[9]]) as usize..]
}

/// The `.npz` archive `bytes` with each entry's `.npy` bytes passed through `edit` (`None`
/// leaves the entry out), stored as np.savez does.
fn rewrite_npz(bytes: &[u8], edit: impl Fn(&str, Vec<u8>) -> Option<Vec<u8>>) -> Vec<u8> {
    rewrite_npz_as(bytes, zip::CompressionMethod::Stored, edit)
}

/// [`rewrite_npz`] with each entry compressed by `method` (`Deflated`: np.savez_compressed).
fn rewrite_npz_as(
    bytes: &[u8],
    method: zip::CompressionMethod,
    edit: impl Fn(&str, Vec<u8>) -> Option<Vec<u8>>,
) -> Vec<u8> {
    use std::io::{Cursor, Read, Write};
    let mut zin = zip::ZipArchive::new(Cursor::new(bytes)).unwrap();
    let mut out = zip::ZipWriter::new(Cursor::new(Vec::new()));
    for i in 0..zin.len() {
        let mut e = zin.by_index(i).unwrap();
        let name = e.name().unwrap().to_string();
        let mut data = Vec::new();
        e.read_to_end(&mut data).unwrap();
        if let Some(data) = edit(&name, data) {
            let opts = zip::write::SimpleFileOptions::default().compression_method(method);
            out.start_file(name.as_str(), opts).unwrap();
            out.write_all(&data).unwrap();
        }
    }
    out.finish().unwrap().into_inner()
}

#[test]
fn npz_arrays_of_doubles_load_and_damaged_ones_are_named() {
    let ds = small("puma560", 2);
    let bytes = dataset::to_npz_bytes(&ds).unwrap();
    let n = ds.transitions.len();
    let s = ds.transitions.state_dim;
    // numpy's default dtype is float64: observations and rewards saved as doubles load as the
    // same f32 values.
    let doubles =
        |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|&x| f64::from(x).to_le_bytes()).collect() };
    let as_f64 = rewrite_npz(&bytes, |name, data| {
        Some(match name {
            "observations.npy" => npy(
                "<f8",
                &format!("({n}, {s})"),
                &doubles(&ds.transitions.observations),
            ),
            "rewards.npy" => npy("<f8", &format!("({n},)"), &doubles(&ds.transitions.rewards)),
            _ => data,
        })
    });
    let p = tmp("doubles.npz");
    std::fs::write(&p, &as_f64).unwrap();
    assert_eq!(dataset::load(&p).unwrap(), ds);

    // np.savez_compressed: every entry deflated.
    let deflated = rewrite_npz_as(&as_f64, zip::CompressionMethod::Deflated, |_, data| {
        Some(data)
    });
    assert!(deflated.len() < as_f64.len() / 2, "compressed");
    std::fs::write(&p, &deflated).unwrap();
    assert_eq!(dataset::load(&p).unwrap(), ds);

    // Without `offsets` (a D4RL file) every transition reads as k = 1.
    let d4rl = rewrite_npz(&bytes, |name, data| (name != "offsets.npy").then_some(data));
    std::fs::write(&p, &d4rl).unwrap();
    let loaded = dataset::load(&p).unwrap();
    assert!(loaded.transitions.offsets.iter().all(|&k| k == 1));
    assert_eq!(loaded.transitions.observations, ds.transitions.observations);

    // A shape that does not match the data, a wrong dtype: each named by array.
    let short = rewrite_npz(&bytes, |name, data| {
        Some(match name {
            "rewards.npy" => npy("<f4", &format!("({},)", n + 1), npy_data(&data)),
            _ => data,
        })
    });
    expect_bad(&tmp("short.npz"), &short, "`rewards`: data is");
    let ints = rewrite_npz(&bytes, |name, data| {
        Some(match name {
            "actions.npy" => npy("<i4", "(1,)", &[0; 4]),
            _ => data,
        })
    });
    expect_bad(&tmp("ints.npz"), &ints, "`actions`: dtype <i4");
    let offsets = rewrite_npz(&bytes, |name, data| {
        Some(match name {
            "offsets.npy" => npy("<f4", &format!("({n},)"), &vec![0; 4 * n]),
            _ => data,
        })
    });
    expect_bad(&tmp("offsets.npz"), &offsets, "`offsets`: expected uint16");
    // One flipped bit inside an array's data fails the entry's CRC, named by array.
    let name = bytes
        .windows(16)
        .position(|w| w == b"observations.npy")
        .unwrap();
    let start = name
        + bytes[name..]
            .windows(6)
            .position(|w| w == b"\x93NUMPY")
            .unwrap();
    let data_at = bytes.len() - npy_data(&bytes[start..]).len();
    let mut flipped = bytes.clone();
    flipped[data_at + 40] ^= 0x08;
    expect_bad(
        &tmp("flipped.npz"),
        &flipped,
        "`observations`: checksum mismatch",
    );
}
