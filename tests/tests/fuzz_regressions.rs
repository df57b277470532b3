//! Every input the fuzzers (fuzz/) found a defect with, kept as a regression test: each file in
//! tests/fuzz_regressions/ goes through the reader its name starts with and must give a clean
//! error naming the file, or a value that behaves (a policy's action finite and within bound).

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

fn cases() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz_regressions");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    v
}

fn names_file(err: &impl std::fmt::Display, path: &Path) {
    let name = path.file_name().unwrap().to_string_lossy();
    assert!(err.to_string().contains(&*name), "{name}: {err}");
}

#[test]
fn inputs_the_fuzzers_found_stay_fixed() {
    let cases = cases();
    assert!(!cases.is_empty());
    for path in cases {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let bytes = std::fs::read(&path).unwrap();
        if name.starts_with("policy_") {
            match visor_core::algo::policy_from_bytes(&bytes, &path) {
                Ok(p) => {
                    for v in [0.0, 100.0, -1e6, 1e30] {
                        let s = vec![v; p.state_dim()];
                        let mut a = vec![0.0; p.action_dim()];
                        p.act_into(&s, &mut a, &mut [Vec::new(), Vec::new()]);
                        assert!(
                            a.iter()
                                .all(|x| x.is_finite() && x.abs() <= p.action_bound as f64),
                            "{name}: action {a:?} for state {v}"
                        );
                    }
                }
                Err(e) => names_file(&e, &path),
            }
        } else if name.starts_with("dataset_") {
            if let Err(e) = visor_core::dataset::load(&path) {
                names_file(&e, &path);
            }
        } else if name.starts_with("import_") {
            let rig = visor_core::Rig::preset("puma560").unwrap();
            let r = visor_core::dataset::import(
                &path,
                &rig,
                &visor_core::env::EnvConfig::default(),
                &visor_core::dataset::RecombineConfig::exact(),
                visor_core::dataset::FeatureLoss::Split,
            );
            match r {
                Ok((ds, _)) => ds.validate().unwrap(),
                Err(e) => names_file(&e, &path),
            }
        } else {
            panic!("{name}: no reader for this prefix");
        }
    }
}
