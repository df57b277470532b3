//! `visor train`, `visor act`, resume and failure handling, end to end.

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use visor_core::tensor::Simd;
use visor_tests::{scratch, stderr, stdout, visor, visor_err, visor_ok};

fn dataset(dir: &Path) -> String {
    let out = dir.join("d.visor");
    visor_ok(&[
        "dataset",
        "--out",
        out.to_str().unwrap(),
        "--episodes",
        "2",
        "--steps",
        "200",
        "--offsets",
        "3",
    ]);
    out.to_str().unwrap().to_string()
}

#[test]
fn train_then_act() {
    let d = scratch("train");
    let ds = dataset(&d);
    let pol = d.join("p.safetensors");
    let o = visor_ok(&[
        "train",
        "--dataset",
        &ds,
        "--algo",
        "td3bc",
        "--steps",
        "300",
        "--batch",
        "16",
        "--out",
        pol.to_str().unwrap(),
        "--log-every",
        "100",
    ]);
    assert!(
        stderr(&o).contains("\"algo\":\"td3bc\""),
        "config printed at start: {}",
        stderr(&o)
    );
    assert!(stdout(&o).contains("300 steps"), "{}", stdout(&o));
    let csv = std::fs::read_to_string(d.join("p.losses.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");
    assert!(csv.starts_with("step,critic_loss,actor_loss,mean_q,bc_loss"));
    let o = visor_ok(&[
        "act",
        "--policy",
        pol.to_str().unwrap(),
        "--state",
        "600,600,900,610,600,900,0.1,1.0,-2.5",
    ]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let a = v["action"].as_array().unwrap();
    assert_eq!(a.len(), 3);
    assert!(a.iter().all(|x| x.as_f64().unwrap().abs() <= 0.05 + 1e-6));
    visor_err(
        &["act", "--policy", pol.to_str().unwrap(), "--state", "1,2,3"],
        &["--state", "expected 9 values, got 3"],
    );
}

#[test]
fn resumed_cli_run_ends_with_the_same_policy() {
    let d = scratch("resume");
    let ds = dataset(&d);
    let full = d.join("full.safetensors");
    let args = |out: &str| {
        vec![
            "train".to_string(),
            "--dataset".into(),
            ds.clone(),
            "--steps".into(),
            "200".into(),
            "--out".into(),
            out.into(),
            "--seed".into(),
            "5".into(),
        ]
    };
    let o = visor(
        &args(full.to_str().unwrap())
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    // "Interrupted" run: 120 steps with a checkpoint at 120 on one thread, then resumed to 200 on
    // two: the CPU backend gives the same bits on either.
    let part = d.join("part.safetensors");
    let ck = d.join("part.ckpt.safetensors");
    let mut a = args(part.to_str().unwrap());
    a[4] = "120".into();
    a.extend([
        "--checkpoint-every".into(),
        "60".into(),
        "--threads".into(),
        "1".into(),
    ]);
    let o = visor(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(ck.exists());
    let mut b = args(part.to_str().unwrap());
    b.extend([
        "--resume".into(),
        ck.to_str().unwrap().into(),
        "--threads".into(),
        "2".into(),
    ]);
    let o = visor(&b.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("resumed at step 120"), "{}", stderr(&o));
    assert!(stderr(&o).contains("cpu (2 threads)"), "{}", stderr(&o));
    // Tensors compared exactly (the metadata's key order is not fixed by safetensors).
    let a = visor_core::algo::load_policy(&full).unwrap();
    let b = visor_core::algo::load_policy(&part).unwrap();
    assert_eq!(a.step, 200);
    assert_eq!(
        a, b,
        "resumed policy equals the uninterrupted one, bit for bit"
    );
}

#[test]
fn divergence_stops_with_the_step_and_keeps_the_last_checkpoint() {
    let d = scratch("nan");
    let ds = dataset(&d);
    let cfg = d.join("bad.toml");
    std::fs::write(&cfg, "critic_lr = 1e30\nactor_lr = 1e30\n").unwrap();
    let out = d.join("p.safetensors");
    let o = visor(&[
        "train",
        "--dataset",
        &ds,
        "--config",
        cfg.to_str().unwrap(),
        "--steps",
        "400",
        "--log-every",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("non-finite loss at step"), "{err}");
    assert!(!out.exists(), "no policy written from a diverged run");
}

#[test]
fn bad_training_input_is_explained() {
    let d = scratch("badtrain");
    let ds = dataset(&d);
    let out = d.join("p.safetensors");
    visor_err(
        &["bench", "train", "--threads", "3", "--steps", "1"],
        &["--threads 3", "1 or 2"],
    );
    visor_err(
        &[
            "train",
            "--dataset",
            &ds,
            "--critics",
            "0",
            "--out",
            out.to_str().unwrap(),
        ],
        &["critics"],
    );
    visor_err(
        &[
            "train",
            "--dataset",
            &ds,
            "--agents",
            "0",
            "--out",
            out.to_str().unwrap(),
        ],
        &["--agents 0", "at least one agent"],
    );
    assert!(!out.exists(), "nothing written for --agents 0");
    visor_err(
        &[
            "train",
            "--dataset",
            "missing.visor",
            "--out",
            out.to_str().unwrap(),
        ],
        &["missing.visor"],
    );
    let junk = d.join("junk.safetensors");
    std::fs::write(&junk, b"\x08\0\0\0\0\0\0\0{}").unwrap();
    visor_err(
        &[
            "act",
            "--policy",
            junk.to_str().unwrap(),
            "--state",
            "1,2,3,4,5,6,7,8,9",
        ],
        &["junk.safetensors"],
    );
    // One trainer, and a CPU cohort of agents.
    for (agents, names) in [
        ("1", &["--resume"][..]),
        ("3", &["--resume", "junk.safetensors"]),
    ] {
        visor_err(
            &[
                "train",
                "--dataset",
                &ds,
                "--steps",
                "10",
                "--agents",
                agents,
                "--out",
                out.to_str().unwrap(),
                "--resume",
                junk.to_str().unwrap(),
            ],
            names,
        );
    }
    assert!(!d.join("p-0.safetensors").exists());
    // Networks far beyond the machine's memory: an error naming them, not an allocation abort
    // (where the OS tells what is available, as Linux does).
    if cfg!(target_os = "linux") {
        let cfg = d.join("huge.json");
        std::fs::write(&cfg, r#"{"hidden": [1000000, 1000000]}"#).unwrap();
        visor_err(
            &[
                "train",
                "--dataset",
                &ds,
                "--config",
                cfg.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
            &["hidden", "[1000000, 1000000]", "GiB", "available"],
        );
        assert!(!out.exists(), "nothing written");
    }
}

/// The README's Python recipe: a policy file loads with the `safetensors` package and gives
/// `visor act`'s action. Runs where python3 has numpy and safetensors (tests/run.sh installs
/// them; under CI=true their absence is a failure, not a skip).
#[test]
fn python_loads_the_policy() {
    if !visor_tests::python_with("numpy, safetensors") {
        return;
    }
    let d = scratch("py");
    let ds = dataset(&d);
    let pol = d.join("p.safetensors");
    visor_ok(&[
        "train",
        "--dataset",
        &ds,
        "--steps",
        "50",
        "--out",
        pol.to_str().unwrap(),
    ]);
    visor_tests::python_check("check_policy.py", &pol);
}

/// `visor train --agents K` on the CPU trains the paper's networks as K lone runs side by side
/// (a stack of them would outgrow the caches), small networks stacked, and a run of K agents
/// interrupted at a checkpoint resumes, on another thread count, to the same K policies.
#[test]
fn cpu_agents_train_side_by_side_and_resume() {
    let d = scratch("cohort");
    let ds = dataset(&d);
    let run = |name: &str, steps: &str, extra: &[&str]| {
        let out = d.join(name);
        let mut args = vec![
            "train",
            "--dataset",
            &ds,
            "--agents",
            "3",
            "--steps",
            steps,
            "--batch",
            "8",
            "--log-every",
            "10",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(extra);
        stderr(&visor_ok(&args))
    };
    let full = run("full.safetensors", "40", &["--threads", "2"]);
    assert!(
        full.contains("cpu: 3 agents as 3 lone runs on 2 thread(s)"),
        "{full}"
    );
    let ck = d.join("part.ckpt.safetensors");
    let ck_arg = ck.to_str().unwrap();
    run(
        "part.safetensors",
        "20",
        &["--threads", "1", "--checkpoint-every", "20"],
    );
    assert_eq!(checkpoint_step(&ck), 20);
    let resumed = run(
        "part.safetensors",
        "40",
        &["--threads", "2", "--resume", ck_arg],
    );
    assert!(resumed.contains("resumed at step 20"), "{resumed}");
    for k in 0..3 {
        let a = visor_core::algo::load_policy(&d.join(format!("full-{k}.safetensors"))).unwrap();
        let b = visor_core::algo::load_policy(&d.join(format!("part-{k}.safetensors"))).unwrap();
        assert_eq!((a.step, a.config.seed), (40, k as u64));
        assert_eq!(a, b, "agent {k}: the resumed run's policy, bit for bit");
    }

    let small = d.join("small.toml");
    std::fs::write(&small, "hidden = [16, 16]\n").unwrap();
    let stacked = run(
        "small.safetensors",
        "20",
        &["--threads", "1", "--config", small.to_str().unwrap()],
    );
    assert!(
        stacked.contains("cpu: 3 agents as 1 stack(s) of up to 3 on 1 thread(s)"),
        "{stacked}"
    );
}

/// `--backend gpu` trains K stacked agents on wgpu (lavapipe here); without an adapter it fails
/// with the driver hint. Under CI=true the adapter must exist.
#[test]
fn gpu_backend_trains_stacked_agents_or_explains() {
    let d = scratch("gpu");
    let ds = dataset(&d);
    let out = d.join("g.safetensors");
    let o = std::process::Command::new(visor_tests::visor_bin())
        .args([
            "train",
            "--dataset",
            &ds,
            "--backend",
            "gpu",
            "--agents",
            "2",
            "--steps",
            "30",
            "--batch",
            "8",
            "--log-every",
            "10",
        ])
        .arg("--out")
        .arg(&out)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .unwrap();
    if o.status.success() {
        assert!(stderr(&o).contains("backend: wgpu"), "{}", stderr(&o));
        for k in 0..2 {
            let p = d.join(format!("g-{k}.safetensors"));
            let pol = visor_core::algo::load_policy(&p).unwrap();
            assert_eq!(pol.step, 30);
            assert_eq!(pol.config.seed, k);
        }
        assert!(
            stdout(&o).contains("agent  seed  critic_loss  policy"),
            "{}",
            stdout(&o)
        );
    } else {
        assert!(
            std::env::var("CI").map_or(true, |v| v != "true"),
            "CI=true but GPU training failed: {}",
            stderr(&o)
        );
        assert!(
            stderr(&o).contains("install a Vulkan driver"),
            "{}",
            stderr(&o)
        );
    }
    // No adapter at all (a backend this build lacks): a clear error with the hint, exit 2.
    let o = std::process::Command::new(visor_tests::visor_bin())
        .args([
            "train",
            "--dataset",
            &ds,
            "--backend",
            "gpu",
            "--steps",
            "5",
        ])
        .arg("--out")
        .arg(&out)
        .env("WGPU_BACKEND", "dx12")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("--backend gpu: no GPU adapter found")
            && stderr(&o).contains("mesa-vulkan-drivers"),
        "{}",
        stderr(&o)
    );
}

/// The rows `visor bench train --json` printed.
fn bench_rows(o: &std::process::Output) -> Vec<serde_json::Value> {
    let rows: serde_json::Value = serde_json::from_str(&stdout(o)).unwrap();
    rows.as_array().unwrap().clone()
}

/// `visor bench train --agents K` times K > 1 both as one stack and as `visor train`'s cohort
/// of lone runs: the same work per step (FLOPs, modelled traffic), each row's aggregate rate K
/// times its per-agent rate.
#[test]
fn bench_times_cohorts_beside_stacks() {
    let o = visor_ok(&[
        "bench",
        "train",
        "--agents",
        "1,3",
        "--batch",
        "8",
        "--critics",
        "2",
        "--threads",
        "2",
        "--steps",
        "20",
        "--json",
    ]);
    let rows = bench_rows(&o);
    assert_eq!(rows.len(), 3, "{rows:?}");
    let (stack, cohort) = (&rows[1], &rows[2]);
    assert_eq!(
        (stack["agents"].as_u64(), cohort["agents"].as_u64()),
        (Some(3), Some(3))
    );
    assert!(
        cohort["backend"]
            .as_str()
            .unwrap()
            .starts_with("cpu cohort"),
        "{cohort}"
    );
    assert_eq!(cohort["cohort_stacks"], 3, "256-256 agents train alone");
    assert!(stack["cohort_stacks"].is_null());
    assert_eq!(stack["mflop_per_step"], cohort["mflop_per_step"]);
    assert_eq!(stack["mb_per_step"], cohort["mb_per_step"]);
    for r in rows {
        let (one, all) = (
            r["steps_per_s"].as_f64().unwrap(),
            r["steps_per_s_aggregate"].as_f64().unwrap(),
        );
        let k = r["agents"].as_f64().unwrap();
        assert!(one > 0.0 && (all - k * one).abs() <= 1e-9 * all, "{r}");
    }
}

/// `visor bench train --profile` times every configuration's steps again with each op timed:
/// every trainer row (not the cohort's) gets a profile whose ops and the time outside them make
/// up its step, whose products' rates are given, and whose table is printed; on two threads the
/// split ops' parts are timed too; with `--turns` it is refused.
#[test]
fn bench_profile_says_where_a_step_goes() {
    let args = [
        "bench",
        "train",
        "--agents",
        "1,2",
        "--batch",
        "8",
        "--critics",
        "2",
        "--threads",
        "1",
        "--steps",
        "20",
        "--profile",
    ];
    let rows = bench_rows(&visor_ok(&[&args[..], &["--json"]].concat()));
    assert_eq!(
        rows.len(),
        3,
        "one agent, a stack of two, a cohort of two: {rows:?}"
    );
    assert!(rows[2]["profile"].is_null(), "a cohort is not profiled");
    for r in &rows[..2] {
        let p = &r["profile"];
        assert_eq!(p["steps"], 20, "{p}");
        let ops = p["ops"].as_array().unwrap();
        let share: f64 = ops.iter().map(|o| o["share"].as_f64().unwrap()).sum();
        let outside = p["outside_share"].as_f64().unwrap();
        assert!((share + outside - 1.0).abs() < 1e-6, "{p}");
        let forward = |rows: usize| {
            let shape = format!("{} × {rows}×256×256", 2 * r["agents"].as_u64().unwrap());
            ops.iter()
                .find(|o| o["op"] == "matmul_bias_act" && o["shape"] == shape)
                .unwrap_or_else(|| panic!("the critics' hidden layer forward {shape}: {p}"))
        };
        let critics = forward(8);
        assert_eq!(
            critics["calls_per_step"], 1.5,
            "the update and every other actor step"
        );
        assert!(critics["gflops"].as_f64().unwrap() > 0.0);
        // The target critics take two steps' minibatches at once: the 20 steps timed after two
        // of warm-up (steps 2–21) run the passes of steps 3–4, …, 21–22 (step 2's ran in the
        // warm-up), one every two steps.
        assert_eq!(forward(16)["calls_per_step"], 0.5, "the target path");
        assert!(ops.iter().any(|o| o["op"] == "matmul_adam"), "{p}");
    }
    let text = stdout(&visor_ok(&args));
    assert!(
        text.contains("profile: cpu agents 1 batch 8 critics 2"),
        "{text}"
    );
    assert!(text.contains("outside the ops"), "{text}");
    assert!(text.contains("matmul_bias_act"), "{text}");
    // On two threads the split ops' parts are timed: those the worker ran (on a busy host the
    // caller may have taken them all back, so their number is not asserted). The JSON carries
    // each timed split's fields as numbers; whether the times add up is the profiled-training
    // and pool tests' job (they come from one clock's saturating differences, never negative).
    let mut two = args;
    (two[3], two[9]) = ("1", "2");
    assert_eq!((two[2], two[8]), ("--agents", "--threads"));
    let rows = bench_rows(&visor_ok(&[&two[..], &["--json"]].concat()));
    let p = &rows[0]["profile"];
    let timed = p["ops"].as_array().unwrap().iter().map(|o| &o["split"]);
    let timed: Vec<_> = timed.filter(|s| !s.is_null()).collect();
    for s in timed
        .iter()
        .chain(Some(&&p["split"]).filter(|s| !s.is_null()))
    {
        for key in [
            "caller_us",
            "worker_us",
            "caller_waited_us",
            "worker_waited_us",
        ] {
            assert!(s[key].is_f64(), "{key}: {p}");
        }
    }
    assert_eq!(timed.is_empty(), p["split"].is_null(), "{p}");
    let text = stdout(&visor_ok(&two));
    assert!(text.contains("caller | worker"), "{text}");
    visor_err(
        &[&args[..], &["--threads", "1,2", "--turns", "2"]].concat(),
        &["--profile", "--turns"],
    );
}

/// `visor bench train --simd LEVEL` times the kernels of a lower level than the CPU's best (the
/// path of a machine without AVX-512, or without x86 SIMD), says which level each row ran, and
/// refuses an unknown level.
#[test]
fn bench_times_a_chosen_simd_level() {
    for level in ["scalar", "avx2"] {
        let o = visor(&[
            "bench",
            "train",
            "--simd",
            level,
            "--batch",
            "8",
            "--critics",
            "2",
            "--threads",
            "1,2",
            "--agents",
            "1,2",
            "--steps",
            "5",
            "--json",
        ]);
        if level == "avx2" && Simd::detect() < Simd::Avx2 {
            // A CPU without AVX2 refuses it by name.
            assert!(!o.status.success(), "{}", stdout(&o));
            assert!(
                stderr(&o).contains("--simd avx2: this CPU does not have it"),
                "{}",
                stderr(&o)
            );
            continue;
        }
        assert!(o.status.success(), "{}", stderr(&o));
        let rows = bench_rows(&o);
        assert_eq!(
            rows.len(),
            6,
            "two stacks and a cohort per thread count: {rows:?}"
        );
        for r in rows {
            assert_eq!(r["simd"], level, "{r}");
            assert!(r["steps_per_s"].as_f64().unwrap() > 0.0, "{r}");
        }
    }
    visor_err(
        &["bench", "train", "--simd", "sse", "--steps", "1"],
        &["--simd", "sse", "avx512, avx2, scalar"],
    );
    visor_err(
        &[
            "bench",
            "train",
            "--backend",
            "gpu",
            "--simd",
            "scalar",
            "--steps",
            "1",
        ],
        &["--simd chooses the CPU's kernels"],
    );
}

/// `visor bench train --contend N` runs beside N busy processes of its own, reports what the
/// two-thread split did, and leaves no busy process behind.
#[test]
fn bench_contend_runs_beside_its_own_busy_processes() {
    let o = visor_ok(&[
        "bench",
        "train",
        "--contend",
        "1",
        "--batch",
        "8",
        "--critics",
        "2",
        "--threads",
        "1,2",
        "--steps",
        "30",
        "--json",
    ]);
    let rows = bench_rows(&o);
    assert_eq!(rows.len(), 2);
    assert!(rows.iter().all(|r| r["contend"] == 1));
    assert!(rows[0]["split"].is_null(), "one thread has no split");
    let split = &rows[1]["split"];
    let runs = split["runs"].as_u64().unwrap();
    assert!(runs > 0, "{split}");
    assert!(split["stolen"].as_u64().unwrap() <= runs);
    let (solo, parked) = (
        split["solo"].as_u64().unwrap(),
        split["parked"].as_u64().unwrap(),
    );
    assert!(solo + parked <= runs, "{split}");
    assert!(stderr(&o).contains("1 busy processes"), "{}", stderr(&o));
    // The busy children were killed and reaped before visor exited.
    let me = visor_tests::visor_bin().to_string_lossy().into_owned();
    let left = visor_tests::processes(|cmd| cmd.starts_with(&me) && cmd.contains("bench spin"));
    assert!(left.is_empty(), "left behind: {left:?}");
}

/// `visor bench train --turns N` times the thread counts of `--threads` in turns in one
/// process: one row per count and configuration, each with its ratio to the first count's over
/// all turns and round by round; misuse is refused by flag before anything runs.
#[test]
fn bench_turns_times_thread_counts_side_by_side() {
    let o = visor_ok(
        &"bench train --batch 8 --critics 2,3 --threads 1,2 --turns 4 --steps 42 --json"
            .split_whitespace()
            .collect::<Vec<_>>(),
    );
    let rows = bench_rows(&o);
    assert_eq!(rows.len(), 4, "two counts per configuration: {rows:?}");
    for pair in rows.chunks(2) {
        assert_eq!(pair[0]["critics"], pair[1]["critics"], "{pair:?}");
        assert_eq!(pair[0]["backend"], "cpu");
        assert_eq!(pair[1]["backend"], "cpu (2 threads)");
        assert!(pair[0]["split"].is_null() && pair[1]["split"]["runs"].as_u64() > Some(0));
        let base = &pair[0]["side_by_side"];
        assert_eq!(base["rounds"], 4);
        assert_eq!(
            base["steps_per_turn"], 10,
            "--steps / --turns, rounded down"
        );
        assert_eq!(base["vs_threads"], 1);
        assert_eq!(base["ratio"], 1.0, "the first count against itself");
        let t = &pair[1]["side_by_side"];
        let ratio = t["ratio"].as_f64().unwrap();
        let overall =
            pair[1]["steps_per_s"].as_f64().unwrap() / pair[0]["steps_per_s"].as_f64().unwrap();
        assert!((ratio - overall).abs() < 1e-9 * overall, "{t} vs {overall}");
        let q = &t["round_ratio"];
        let (lo, mid, hi) = (
            q["min"].as_f64().unwrap(),
            q["median"].as_f64().unwrap(),
            q["max"].as_f64().unwrap(),
        );
        assert!(
            0.0 < lo && lo <= mid && mid <= hi && lo <= ratio && ratio <= hi,
            "{q}"
        );
    }
    // The table prints the side-by-side summary under the rows.
    let o = visor_ok(
        &"bench train --batch 8 --critics 2 --threads 2,1 --turns 2 --steps 4"
            .split_whitespace()
            .collect::<Vec<_>>(),
    );
    assert!(
        stdout(&o).contains("2 rounds of 2 steps, the order alternating; ratios over 2 thread(s)"),
        "{}",
        stdout(&o)
    );
    let refused: [(&[&str], &[&str]); 4] = [
        (
            &["--turns", "3"],
            &["--turns 3", "--threads two or more counts"],
        ),
        (
            &["--turns", "3", "--threads", "2"],
            &["--threads two or more counts"],
        ),
        (
            &["--turns", "0", "--threads", "1,2"],
            &["--turns 0", "1 to --steps (5)"],
        ),
        (
            &["--turns", "6", "--threads", "1,2"],
            &["--turns 6", "1 to --steps (5)"],
        ),
    ];
    for (flags, want) in refused {
        let mut args = vec!["bench", "train", "--steps", "5"];
        args.extend_from_slice(flags);
        visor_err(&args, want);
    }
    visor_err(
        &"bench train --backend gpu --turns 2 --threads 1,2"
            .split_whitespace()
            .collect::<Vec<_>>(),
        &["--turns times CPU thread counts", "--backend gpu"],
    );
}

/// The `step` a checkpoint's header records; panics (failing the test) on a torn or foreign file.
fn checkpoint_step(path: &Path) -> u64 {
    let b = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    let h: serde_json::Value = serde_json::from_slice(&b[8..8 + n]).expect("a whole header");
    let meta = &h["__metadata__"];
    assert_eq!(meta["kind"], "checkpoint", "{meta}");
    let tensors_end = h
        .as_object()
        .unwrap()
        .values()
        .filter_map(|t| t["data_offsets"][1].as_u64())
        .max()
        .unwrap() as usize;
    assert_eq!(
        b.len(),
        8 + n + tensors_end,
        "the whole data section is there"
    );
    meta["step"].as_str().unwrap().parse().unwrap()
}

/// `visor train --checkpoint-every N` killed with SIGKILL at several moments (some of them while
/// a checkpoint is being written: one is written every few milliseconds here), resumed each
/// time: the final weights equal an uninterrupted run's, bit for bit; the checkpoint on disk is
/// always a whole one, never older than the last one seen; killed writers leave no temporary
/// files behind once the next write succeeds.
#[test]
fn training_killed_at_random_moments_resumes_to_the_same_bits() {
    let d = scratch("kill9");
    let ds = dataset(&d);
    let args = |out: &Path| {
        vec![
            "train".to_string(),
            "--dataset".into(),
            ds.clone(),
            "--steps".into(),
            "1500".into(),
            "--seed".into(),
            "3".into(),
            "--checkpoint-every".into(),
            "25".into(),
            "--log-every".into(),
            "25".into(),
            "--out".into(),
            out.to_str().unwrap().into(),
        ]
    };
    let full = d.join("full.safetensors");
    let o = visor(&args(&full).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));

    let part = d.join("part.safetensors");
    let ck = d.join("part.ckpt.safetensors");
    let mut last = 0;
    let mut progressed = 0;
    let mut mid_write = 0;
    // Fixed "random" moments (ms after start), short and long, so the run is reproducible.
    for delay in [180, 35, 260, 90, 410, 15, 150, 330, 70, 220] {
        let mut a = args(&part);
        if ck.exists() {
            a.extend(["--resume".into(), ck.to_str().unwrap().into()]);
        }
        let mut child = std::process::Command::new(visor_tests::visor_bin())
            .args(&a)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay));
        let _ = child.kill(); // SIGKILL
        let st = child.wait().unwrap();
        if st.success() {
            break; // it finished before the kill
        }
        let torn_tmp = std::fs::read_dir(&d).unwrap().flatten().any(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with(".part.ckpt.safetensors.tmp")
        });
        mid_write += torn_tmp as usize;
        if ck.exists() {
            let step = checkpoint_step(&ck);
            assert!(step >= last, "checkpoint went back from {last} to {step}");
            progressed += (step > last) as usize;
            last = step;
        }
    }
    assert!(
        progressed >= 3,
        "the kills should land mid-run: reached step {last}"
    );
    eprintln!("kill -9: checkpoint reached step {last}; {mid_write} kills landed mid-write");
    // The last run, to completion.
    let mut a = args(&part);
    if ck.exists() {
        a.extend(["--resume".into(), ck.to_str().unwrap().into()]);
    }
    let o = visor(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let a = visor_core::algo::load_policy(&full).unwrap();
    let b = visor_core::algo::load_policy(&part).unwrap();
    assert_eq!(a.step, 1500);
    assert_eq!(a, b, "killed and resumed equals uninterrupted, bit for bit");
    let leftovers: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|f| f.contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// `--simd` holds the kernels fixed: one level twice gives the same policy and another level
/// another draw; a checkpoint records its kernels, and a resume on others says so and goes on;
/// a level the CPU lacks, or any on the GPU, is refused by name.
#[test]
fn simd_flag_fixes_the_kernels_and_a_resume_on_others_is_named() {
    let d = scratch("simd");
    let ds = dataset(&d);
    let train = |out: &Path, simd: &str, steps: &str, extra: &[&str]| {
        let mut args = vec![
            "train",
            "--dataset",
            &ds,
            "--steps",
            steps,
            "--batch",
            "16",
            "--seed",
            "2",
            "--simd",
            simd,
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        visor_ok(&args)
    };
    let (a, b) = (d.join("a.safetensors"), d.join("b.safetensors"));
    let o = train(&a, "scalar", "60", &["--checkpoint-every", "30"]);
    assert!(stderr(&o).contains("kernels: cpu scalar"), "{}", stderr(&o));
    train(&b, "scalar", "60", &["--threads", "2"]);
    let pa = visor_core::algo::load_policy(&a).unwrap();
    assert_eq!(pa, visor_core::algo::load_policy(&b).unwrap());
    let ck = d.join("a.ckpt.safetensors");
    assert_eq!(
        visor_core::algo::checkpoint_kernels(&ck)
            .unwrap()
            .as_deref(),
        Some("cpu scalar")
    );
    let best = Simd::detect();
    if best > Simd::Scalar {
        let c = d.join("c.safetensors");
        let o = train(&c, "auto", "60", &[]);
        assert!(
            stderr(&o).contains(&format!("kernels: cpu {}", best.name())),
            "{}",
            stderr(&o)
        );
        assert_ne!(
            pa,
            visor_core::algo::load_policy(&c).unwrap(),
            "another level sums in another order"
        );
        // The scalar checkpoint resumed on the CPU's best kernels: a warning, then training.
        let r = d.join("r.safetensors");
        let o = train(&r, "auto", "90", &["--resume", ck.to_str().unwrap()]);
        let err = stderr(&o);
        assert!(
            err.contains("warning: --resume")
                && err.contains("trained on cpu scalar kernels")
                && err.contains("`--simd scalar` keeps them"),
            "{err}"
        );
        assert!(err.contains("resumed at step 60"), "{err}");
    }
    if best < Simd::Avx512 {
        visor_err(
            &[
                "train",
                "--dataset",
                &ds,
                "--simd",
                "avx512",
                "--out",
                d.join("x.safetensors").to_str().unwrap(),
            ],
            &["--simd avx512", "this CPU does not have it"],
        );
    }
    visor_err(
        &[
            "train",
            "--dataset",
            &ds,
            "--backend",
            "gpu",
            "--simd",
            "scalar",
            "--out",
            d.join("x.safetensors").to_str().unwrap(),
        ],
        &["--simd scalar", "trains on the GPU"],
    );
}
