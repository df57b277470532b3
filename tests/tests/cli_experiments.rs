//! `visor eval` and `visor reproduce --quick`, end to end on tiny settings.

use visor_tests::{scratch, stderr, stdout, tiny_grid, visor, visor_err, visor_ok};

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

/// `--noise on` scores a noise-free experiment with the camera noise (and its noise seeds), `off`
/// a noisy one without, and the label says which; the default keeps each experiment's own.
#[test]
fn eval_noise_turns_the_camera_noise_on_and_off() {
    let d = scratch("eval-noise");
    let run = |exp: &str, noise: Option<&str>| {
        let out = d.join(format!("{exp}-{}", noise.unwrap_or("default")));
        let mut args = vec![
            "eval",
            "--controllers",
            "ibvs",
            "--experiment",
            exp,
            "--seeds",
            "2",
            "--out",
            out.to_str().unwrap(),
            "--json",
        ];
        if let Some(n) = noise {
            args.extend(["--noise", n]);
        }
        let o = visor(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
        v[0].clone()
    };
    let plain = run("circle", None);
    let noisy = run("circle", Some("on"));
    assert_eq!(plain["experiment"], "circle");
    assert_eq!(plain["noise"], false);
    assert_eq!(plain["controllers"][0]["runs"], 1);
    assert_eq!(noisy["experiment"], "circle (noise on)");
    assert_eq!(noisy["noise"], true);
    assert_eq!(noisy["controllers"][0]["runs"], 2, "one run per noise seed");
    let err = |v: &serde_json::Value| v["controllers"][0]["mean_error"]["mean"].as_f64().unwrap();
    assert!(
        err(&noisy) > err(&plain),
        "noise on {} against off {}",
        err(&noisy),
        err(&plain)
    );
    let quiet = run("tracking-linear", Some("off"));
    assert_eq!(quiet["experiment"], "tracking-linear (noise off)");
    assert_eq!(quiet["noise"], false);
    assert_eq!(quiet["controllers"][0]["runs"], 1);
    assert_eq!(run("tracking-linear", Some("experiment"))["noise"], true);
    visor_err(
        &[
            "eval",
            "--experiment",
            "circle",
            "--noise",
            "loud",
            "--out",
            d.join("x").to_str().unwrap(),
        ],
        &["--noise", "loud"],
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
        "literal recipe",
        "MFAC (tuned)",
        "one-step inverse model",
        "## Configuration",
        "## Timings",
        "figures/spiral_error.png",
    ] {
        assert!(md.contains(needle), "report lacks `{needle}`");
    }
    let best = visor_core::tensor::Simd::detect().name();
    assert!(
        md.contains(&format!("CPU backend's {best} kernels (`--simd {best}`)"))
            && md.contains(&format!("\"simd\": \"{best}\"")),
        "the report names the kernels its policies trained on"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 8);
    assert!(out.join("figures/tracking-complex_3d.png").exists());
    assert!(
        out.join("policies/puma560_mnmd3bc_seed1.safetensors")
            .exists()
    );
    assert!(out.join("data/wpr1_exact.visor").exists());
    assert!(out.join("data/puma560_literal.visor").exists());
    assert!(out.join("mfac_tuning.json").exists());
    // The literal recipe's label holds a comma: quoted, so the row keeps its 15 columns.
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let literal: Vec<&str> = csv
        .lines()
        .filter(|l| l.contains("literal recipe"))
        .collect();
    assert_eq!(literal.len(), 2, "{csv}");
    for line in literal {
        assert!(line.contains(",\"MN-MD3+BC, literal recipe\","), "{line}");
        let unquoted: String = line.split('"').step_by(2).collect();
        assert_eq!(unquoted.matches(',').count(), 14, "{line}");
    }

    // Zero seeds or steps are refused before anything is collected, naming the flag.
    let bad = d.join("bad");
    for (flag, needle) in [
        ("--seeds", "--seeds must be at least 1"),
        ("--steps", "--steps must be at least 1"),
    ] {
        visor_err(
            &[
                "reproduce",
                "--quick",
                flag,
                "0",
                "--out",
                bad.to_str().unwrap(),
            ],
            &[needle],
        );
    }
    if visor_core::tensor::Simd::detect() < visor_core::tensor::Simd::Avx512 {
        visor_err(
            &[
                "reproduce",
                "--quick",
                "--simd",
                "avx512",
                "--out",
                bad.to_str().unwrap(),
            ],
            &["--simd avx512", "this CPU does not have it"],
        );
    }
    assert!(!bad.exists(), "nothing written");
}

/// `visor sweep` trains every point of a grid over its seeds (stacked), evaluates each seed's
/// policy and ranks the points; a bad key names the file and the key and writes nothing.
#[test]
fn sweep_ranks_a_tiny_grid_and_rejects_bad_keys() {
    let d = scratch("sweep");
    let grid = tiny_grid(
        &d,
        300,
        "\"train.bc.lambda\" = [0.0, 0.714]\n\"dataset.recombine.exact_window\" = [0, 4]",
    );
    let out = d.join("out");
    let o = visor_ok(&[
        "sweep",
        grid.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let md = stdout(&o);
    assert!(
        md.contains("| rank |") && md.contains("IBVS (calibrated)"),
        "{md}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    let ranked = v["ranked"].as_array().unwrap();
    assert_eq!(ranked.len(), 4);
    let scores: Vec<f64> = ranked
        .iter()
        .map(|p| p["score"]["mean"].as_f64().unwrap())
        .collect();
    assert!(
        scores.windows(2).all(|w| w[0] <= w[1]),
        "ranked best first: {scores:?}"
    );
    assert_eq!(ranked[0]["per_seed_score"].as_array().unwrap().len(), 2);
    assert!(out.join("policies/point3_seed1.safetensors").exists());
    assert!(out.join("sweep.md").exists());

    let bad = d.join("bad.toml");
    std::fs::write(
        &bad,
        "arm = \"puma560\"\nexperiments = [\"circle\"]\n[grid]\n\"train.bc.lamda\" = [0.1]\n",
    )
    .unwrap();
    let out2 = d.join("out2");
    visor_err(
        &[
            "sweep",
            bad.to_str().unwrap(),
            "--out",
            out2.to_str().unwrap(),
        ],
        &["bad.toml", "train.bc.lamda", "lamda"],
    );
    assert!(!out2.join("sweep.json").exists());
    std::fs::write(
        &bad,
        "arm = \"puma560\"\nexperiments = [\"circle\"]\n[grid]\n\"train.bc.lambda\" = [1.5]\n",
    )
    .unwrap();
    visor_err(
        &[
            "sweep",
            bad.to_str().unwrap(),
            "--out",
            out2.to_str().unwrap(),
        ],
        &[
            "bad.toml",
            "point train.bc.lambda = 1.5",
            "λ must lie in [0, 1]",
        ],
    );
}

/// `visor bias` measures each setting's critic estimate against the Monte-Carlo return.
#[test]
fn bias_study_writes_table_json_and_figure() {
    let d = scratch("bias");
    let out = d.join("b");
    let o = visor_ok(&[
        "bias",
        "--quick",
        "--steps",
        "200",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        stdout(&o).contains("| critics M | target |"),
        "{}",
        stdout(&o)
    );
    let kernels = format!(
        "trained on cpu {};",
        visor_core::tensor::Simd::detect().name()
    );
    assert!(stdout(&o).contains(&kernels), "{}", stdout(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bias.json")).unwrap()).unwrap();
    let settings = v["settings"].as_array().unwrap();
    assert_eq!(settings.len(), 4, "quick: M in {{1, 3}} x {{mean, min}}");
    for s in settings {
        let p = &s["curve"][0];
        let (q, g, b) = (
            p["estimate"]["mean"].as_f64().unwrap(),
            p["true_return"]["mean"].as_f64().unwrap(),
            p["bias"]["mean"].as_f64().unwrap(),
        );
        assert!(
            (q - g - b).abs() < 1e-6 * (1.0 + b.abs()),
            "bias = estimate - return"
        );
        assert!(
            g < 0.0,
            "eq. 14 rewards are never positive, so is the return"
        );
    }
    assert!(out.join("bias.png").exists() && out.join("bias.svg").exists());
}
