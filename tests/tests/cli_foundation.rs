//! `visor dataset` and `visor inspect` end to end, including bad input.

use visor_tests::{scratch, stderr, stdout, visor, visor_err, visor_ok};

#[test]
fn inspect_fk_prints_stable_json() {
    let o = visor_ok(&["inspect", "fk", "--arm", "puma560", "--q", "0,0,0"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["arm"], "puma560");
    assert_eq!(v["visible"], true);
    assert!((v["features"][0].as_f64().unwrap() - 856.145355).abs() < 1e-4);
    assert!((v["pose"][0][3].as_f64().unwrap() - 0.4521).abs() < 1e-9);
    assert_eq!(v["q_full"].as_array().unwrap().len(), 6);
    visor_ok(&[
        "inspect",
        "fk",
        "--arm",
        "wpr1",
        "--q",
        "0.1,-0.5,0.3,0,0.2,0",
        "--json",
    ]);
}

#[test]
fn dataset_then_inspect() {
    let d = scratch("ds");
    let out = d.join("p.visor");
    let o = visor_ok(&[
        "dataset",
        "--arm",
        "puma560",
        "--out",
        out.to_str().unwrap(),
        "--episodes",
        "3",
        "--steps",
        "100",
        "--offsets",
        "2",
        "--seed",
        "1",
    ]);
    assert!(stdout(&o).contains("episodes"), "{}", stdout(&o));
    let o = visor_ok(&["inspect", "dataset", out.to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["arm"], "puma560");
    assert_eq!(v["max_offset"], 2);
    assert!(v["transitions"].as_u64().unwrap() > 0);
    let npz = d.join("w.npz");
    visor_ok(&[
        "dataset",
        "--arm",
        "wpr1",
        "--out",
        npz.to_str().unwrap(),
        "--episodes",
        "2",
        "--steps",
        "60",
        "--format",
        "npz",
    ]);
    let o = visor(&["inspect", "dataset", npz.to_str().unwrap()]);
    assert!(
        o.status.success() && stdout(&o).contains("wpr1"),
        "{}",
        stderr(&o)
    );
}

/// `visor inspect policy` on a bundled policy: what it names matches the file itself (the
/// safetensors header's tensor names and shapes, read here independently), and its one-step
/// test is the report's (the same cases: a learned step removes a good share of a near error,
/// as calibrated IBVS's does).
#[test]
fn inspect_policy_names_what_the_file_holds() {
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../web/policies/wpr1_mnmd3bc.safetensors");
    let path = file.to_str().unwrap();
    let o = visor_ok(&["inspect", "policy", path, "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let p = &v["policy"];
    assert_eq!(p["algorithm"], "MN-MD3+BC");
    assert_eq!(p["critics"], 3);
    assert_eq!(p["arm"], "wpr1");
    assert_eq!(p["encoding"], "error");
    assert_eq!(p["widths"], serde_json::json!([12, 256, 256, 6]));
    // The header, as any safetensors reader sees it: 8 bytes of length, then JSON.
    let bytes = std::fs::read(&file).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let tensors = p["tensors"].as_array().unwrap();
    assert_eq!(tensors.len(), header.as_object().unwrap().len() - 1);
    let mut actor_elements = 0;
    for t in tensors {
        let name = t["name"].as_str().unwrap();
        assert_eq!(t["shape"], header[name]["shape"], "{name}");
        if name.starts_with("actor.") {
            actor_elements += t["shape"]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| d.as_u64().unwrap())
                .product::<u64>();
        }
    }
    assert_eq!(p["parameters"], actor_elements);
    let clip: f64 = header["__metadata__"]["error_clip"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!((p["error_clip"].as_f64().unwrap() - clip).abs() < 1e-4);
    assert_eq!(p["obs_std"].as_array().unwrap().len(), 12);
    let t = &v["one_step"];
    assert_eq!(
        (t["cases"].as_u64(), t["seed"].as_u64()),
        (Some(200), Some(11))
    );
    let near = |who: &str| t[who][0]["removed"]["mean"].as_f64().unwrap();
    assert_eq!(t["policy"][0]["bin"], "near");
    assert!(near("policy") > 0.4 && near("ibvs") > 0.7, "{t}");
    // The text form says the same; `--cases 0` skips the test.
    let text = stdout(&visor_ok(&["inspect", "policy", path]));
    for needle in [
        "MN-MD3+BC",
        "target mean",
        "wpr1",
        "actor.0.weight [256, 12]",
        "near",
    ] {
        assert!(text.contains(needle), "{needle}: {text}");
    }
    let o = visor_ok(&["inspect", "policy", path, "--json", "--cases", "0"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!(v["one_step"].is_null());
}

#[test]
fn bad_input_gives_one_clear_line_and_exit_2() {
    let d = scratch("bad");
    visor_err(
        &["inspect", "fk", "--arm", "ur5", "--q", "0,0,0"],
        &["unknown arm `ur5`"],
    );
    visor_err(
        &["inspect", "fk", "--q", "0,0"],
        &["expected 3 values, got 2"],
    );
    visor_err(&["inspect", "fk", "--q", "0,9,0"], &["joint 1"]);
    visor_err(&["inspect", "fk", "--q", "a,b,c"], &["invalid value"]);
    let missing = d.join("nope.visor");
    visor_err(
        &["inspect", "dataset", missing.to_str().unwrap()],
        &["nope.visor"],
    );
    visor_err(
        &["inspect", "policy", missing.to_str().unwrap()],
        &["nope.visor"],
    );
    let junk = d.join("junk.visor");
    std::fs::write(&junk, b"VISORDS\0\x01\0\0\0\xff\xff\0\0{}").unwrap();
    visor_err(
        &["inspect", "dataset", junk.to_str().unwrap()],
        &["truncated"],
    );
    visor_err(
        &["inspect", "policy", junk.to_str().unwrap()],
        &["junk.visor", "not a readable safetensors file"],
    );
    let out = d.join("x.visor");
    visor_err(
        &["dataset", "--out", out.to_str().unwrap(), "--steps", "1"],
        &["at least 2 steps"],
    );
    assert!(!out.exists(), "nothing written on error");
}

#[test]
fn a_failed_run_keeps_the_file_already_saved() {
    let d = scratch("keep");
    let out = d.join("keep.visor");
    visor_ok(&[
        "dataset",
        "--out",
        out.to_str().unwrap(),
        "--episodes",
        "2",
        "--steps",
        "50",
    ]);
    let before = std::fs::read(&out).unwrap();
    visor_err(
        &["dataset", "--out", out.to_str().unwrap(), "--episodes", "0"],
        &["at least 1 episode"],
    );
    assert_eq!(std::fs::read(&out).unwrap(), before);
}

/// Regression: the README's quick start writes into folders that do not exist yet.
#[test]
fn outputs_go_into_new_folders() {
    let d = scratch("newdirs");
    let ds = d.join("data/nested/p.visor");
    visor_ok(&[
        "dataset",
        "--out",
        ds.to_str().unwrap(),
        "--episodes",
        "2",
        "--steps",
        "100",
    ]);
    let pol = d.join("policies/mn0.safetensors");
    visor_ok(&[
        "train",
        "--dataset",
        ds.to_str().unwrap(),
        "--steps",
        "20",
        "--out",
        pol.to_str().unwrap(),
    ]);
    assert!(pol.exists() && d.join("policies/mn0.losses.csv").exists());
}

/// README's `.npz` recipe both ways with numpy (`tests/python/check_npz.py`): a visor file reads
/// as D4RL arrays, and the same data saved from Python as float64, compressed, with bool
/// terminals or without `offsets` read back as the same dataset. Runs where python3 has numpy
/// (tests/run.sh installs it; under CI=true its absence is a failure, not a skip).
#[test]
fn python_made_npz_files_load() {
    if !visor_tests::python_with("numpy") {
        return;
    }
    visor_tests::python_check("check_npz.py", &scratch("pynpz"));
}

/// `visor … | head`: output into a pipe whose reader has gone ends the command quietly (by
/// SIGPIPE, as `cat` or `grep`), where `println!` used to panic with a backtrace.
#[cfg(unix)]
#[test]
fn a_closed_output_pipe_ends_quietly() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::{Command, Stdio};
    let mut child = Command::new(visor_tests::visor_bin())
        .args(["inspect", "fk", "--arm", "puma560", "--q", "0,0,0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The reader goes before visor has started: its first write finds no reader.
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        // 13: SIGPIPE on Linux and the BSDs.
        o.status.success() || o.status.signal() == Some(13),
        "{:?}: {err}",
        o.status
    );
}
