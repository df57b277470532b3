//! `visor eval` and `visor reproduce --quick`, end to end on tiny settings.

use visor_tests::{scratch, stderr, stdout, visor, visor_err, visor_ok};

#[test]
fn eval_writes_results_json_csv_and_figures() {
    let d = scratch("eval");
    let ds = d.join("d.visor");
    visor_ok(&[
        "dataset",
        "--out",
        ds.to_str().unwrap(),
        "--episodes",
        "2",
        "--steps",
        "300",
    ]);
    let mut pols = Vec::new();
    for (algo, seed) in [("mnmd3bc", "0"), ("mnmd3bc", "1"), ("td3bc", "0")] {
        let p = d.join(format!("{algo}{seed}.safetensors"));
        visor_ok(&[
            "train",
            "--dataset",
            ds.to_str().unwrap(),
            "--algo",
            algo,
            "--seed",
            seed,
            "--steps",
            "200",
            "--out",
            p.to_str().unwrap(),
        ]);
        pols.push(p.to_str().unwrap().to_string());
    }
    let out = d.join("ev");
    let mut args = vec!["eval"];
    for p in &pols {
        args.extend(["--policy", p]);
    }
    args.extend([
        "--controllers",
        "mnmd3bc,td3bc,mfac,ibvs,zero",
        "--experiment",
        "circle,static",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let o = visor(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 2);
    let circle = &v[0];
    assert_eq!(circle["experiment"], "circle");
    let names: Vec<&str> = circle["controllers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["controller"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["MN-MD3+BC", "TD3+BC", "MFAC", "IBVS (calibrated)", "zero"]
    );
    assert_eq!(
        circle["controllers"][0]["runs"], 2,
        "two MN-MD3+BC policies = two runs"
    );
    for key in ["mean_error", "error_variance", "convergence_steps"] {
        assert!(circle["controllers"][0][key]["ci95"].is_number(), "{key}");
    }
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(on_disk, v);
    assert!(
        std::fs::read_to_string(out.join("results.csv"))
            .unwrap()
            .lines()
            .count()
            == 11
    );
    for f in [
        "circle_error.svg",
        "circle_error.png",
        "circle_3d.png",
        "circle_image.svg",
        "static_components.png",
    ] {
        assert!(
            out.join("figures").join(f).metadata().unwrap().len() > 1000,
            "{f}"
        );
    }
    // Bad input.
    visor_err(
        &[
            "eval",
            "--experiment",
            "helix",
            "--controllers",
            "mfac",
            "--out",
            out.to_str().unwrap(),
        ],
        &["unknown experiment `helix`"],
    );
    visor_err(
        &[
            "eval",
            "--experiment",
            "circle",
            "--controllers",
            "mnmd3bc",
            "--out",
            out.to_str().unwrap(),
        ],
        &["no --policy file"],
    );
    visor_err(
        &[
            "eval",
            "--policy",
            &pols[0],
            "--arm",
            "wpr1",
            "--experiment",
            "circle",
            "--out",
            out.to_str().unwrap(),
        ],
        &["trained for arm `puma560`"],
    );
    let bad_csv = d.join("bad.csv");
    std::fs::write(&bad_csv, "0,1,2\n").unwrap();
    let e = format!("csv:{}", bad_csv.display());
    visor_err(
        &[
            "eval",
            "--experiment",
            &e,
            "--controllers",
            "mfac",
            "--out",
            out.to_str().unwrap(),
        ],
        &["bad.csv", "expected 4 columns"],
    );
}

#[test]
fn reproduce_quick_runs_end_to_end() {
    let d = scratch("repro");
    let out = d.join("report");
    visor_ok(&[
        "reproduce",
        "--quick",
        "--steps",
        "300",
        "--seeds",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    let md = std::fs::read_to_string(out.join("README.md")).unwrap();
    for needle in [
        "## Table 4",
        "## Table 5",
        "## Table 6",
        "## Table 7",
        "10.443",
        "k = 1",
        "## Configuration",
        "## Timings",
        "figures/spiral_error.png",
    ] {
        assert!(md.contains(needle), "report lacks `{needle}`");
    }
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 8);
    assert!(out.join("figures/tracking-complex_3d.png").exists());
    assert!(
        out.join("policies/puma560_mnmd3bc_seed1.safetensors")
            .exists()
    );
    assert!(out.join("data/wpr1_k1.visor").exists());
}
