//! `visor sweep` cut into jobs: `--index`, `--job`, `--list-jobs`, resuming, the Slurm script,
//! and a real Ray cluster on the loopback with a worker killed mid-task, checked bit for bit
//! against the local run.

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use visor_tests::{
    processes, python_with, scratch, stderr, stdout, tiny_grid, visor_bin, visor_err, visor_ok,
};

/// 2 points × 2 seeds; `steps` training steps each.
fn grid(d: &Path, steps: u64) -> PathBuf {
    tiny_grid(d, steps, "\"train.bc.lambda\" = [0.0, 0.714]")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn policies(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir.join("policies"))
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

/// The report's parts that do not depend on where and when the jobs ran.
fn tables(dir: &Path) -> (String, serde_json::Value, serde_json::Value) {
    let md = std::fs::read_to_string(dir.join("sweep.md")).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("sweep.json")).unwrap()).unwrap();
    (md, v["ranked"].clone(), v["ibvs"].clone())
}

#[test]
fn index_jobs_add_up_to_the_local_sweep_and_a_resumed_sweep_skips_finished_jobs() {
    let d = scratch("sweep-jobs");
    let g = grid(&d, 200);
    let local = d.join("local");
    visor_ok(&["sweep", s(&g), "--out", s(&local)]);

    // Every job alone, in any order, two threads: the same policy bytes and the same tables.
    let split = d.join("split");
    for i in [3, 0, 2, 1] {
        let o = visor_ok(&[
            "sweep",
            s(&g),
            "--out",
            s(&split),
            "--index",
            &i.to_string(),
            "--threads",
            "2",
        ]);
        assert!(stdout(&o).contains(&format!("job {i} ")), "{}", stdout(&o));
    }
    assert!(
        !split.join("sweep.md").exists(),
        "a job writes only its own files"
    );
    let o = visor_ok(&["sweep", s(&g), "--out", s(&split)]);
    assert!(
        stderr(&o).contains("4 of 4 jobs were already"),
        "{}",
        stderr(&o)
    );
    assert_eq!(policies(&local), policies(&split));
    assert_eq!(tables(&local), tables(&split));
    let md = tables(&local).0;
    let kernels = format!("cpu {}", visor_core::tensor::Simd::detect().name());
    assert!(
        md.contains(&format!("Trained on {kernels} (all 4 jobs).")),
        "sweep.md names the jobs' kernels: {md}"
    );

    // The job listing a cluster driver reads, and `--job` running one entry of it.
    let o = visor_ok(&["sweep", s(&g), "--list-jobs", "--out", s(&split)]);
    let list: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let list = list.as_array().unwrap();
    assert_eq!(list.len(), 4);
    assert!(list.iter().all(|j| j["done"] == true));
    assert_eq!(list[3]["policy_file"], "policies/point1_seed1.safetensors");
    let spec = d.join("job3.json");
    std::fs::write(&spec, list[3]["job"].to_string()).unwrap();
    let one = d.join("one");
    visor_ok(&["sweep", "--job", s(&spec), "--out", s(&one)]);
    assert_eq!(
        std::fs::read(one.join("policies/point1_seed1.safetensors")).unwrap(),
        std::fs::read(local.join("policies/point1_seed1.safetensors")).unwrap()
    );

    // A lost result, a torn result and a stale one (another job's) run again; the rest do not.
    std::fs::remove_file(split.join("jobs/job1.json")).unwrap();
    std::fs::copy(split.join("jobs/job3.json"), split.join("jobs/job2.json")).unwrap();
    std::fs::write(split.join("jobs/job3.json"), "{\"job\": ").unwrap();
    let before = std::fs::metadata(split.join("jobs/job0.json"))
        .unwrap()
        .modified()
        .unwrap();
    let o = visor_ok(&["sweep", s(&g), "--out", s(&split)]);
    assert!(
        stderr(&o).contains("1 of 4 jobs were already"),
        "{}",
        stderr(&o)
    );
    let after = std::fs::metadata(split.join("jobs/job0.json"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after, "a finished job is not run again");
    assert_eq!(tables(&local), tables(&split));
    // A changed grid invalidates every result: nothing stale is reported.
    let g2 = grid(&d.join("g2"), 150);
    let o = visor_ok(&["sweep", s(&g2), "--list-jobs", "--out", s(&split)]);
    let list: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!(list.as_array().unwrap().iter().all(|j| j["done"] == false));

    // Bad input names the flag or the file.
    visor_err(
        &["sweep", s(&g), "--out", s(&split), "--index", "4"],
        &["--index", "job 4", "4 jobs"],
    );
    let bad = d.join("bad-job.json");
    std::fs::write(&bad, "{\"index\": 0}").unwrap();
    visor_err(
        &["sweep", "--job", s(&bad), "--out", s(&one)],
        &["bad-job.json", "not a sweep job"],
    );
    visor_err(
        &[
            "sweep",
            s(&g),
            "--out",
            s(&split),
            "--index",
            "0",
            "--threads",
            "3",
        ],
        &["--threads 3"],
    );
}

#[test]
fn slurm_script_runs_each_array_task_as_one_job() {
    let d = scratch("sweep-slurm");
    let g = grid(&d, 200);
    let out = d.join("out");
    visor_ok(&["sweep", s(&g), "--out", s(&out), "--emit", "slurm"]);
    let script = std::fs::read_to_string(out.join("sweep.slurm")).unwrap();
    assert!(script.contains("#SBATCH --array=0-3"), "{script}");
    assert!(
        script.contains("--index \"$SLURM_ARRAY_TASK_ID\""),
        "{script}"
    );
    assert!(
        out.join("slurm").is_dir(),
        "the log folder exists before the array starts"
    );
    assert!(
        !script.contains("--simd"),
        "auto is each node's own: {script}"
    );
    let pinned = d.join("pinned");
    visor_ok(&[
        "sweep",
        s(&g),
        "--out",
        s(&pinned),
        "--emit",
        "slurm",
        "--simd",
        "scalar",
    ]);
    let pinned = std::fs::read_to_string(pinned.join("sweep.slurm")).unwrap();
    assert!(
        pinned.contains("--threads 1 --simd scalar\n"),
        "a named level is handed to every task: {pinned}"
    );
    // What an array task runs, with the variable set as Slurm sets it: one job's files.
    let o = Command::new("bash")
        .arg(out.join("sweep.slurm"))
        .env("SLURM_ARRAY_TASK_ID", "2")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.join("jobs/job2.json").exists());
    assert!(out.join("policies/point1_seed0.safetensors").exists());
    assert!(!out.join("jobs/job1.json").exists());
}

/// Waits for `child` up to `limit`, killing it after that.
fn wait(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            return st;
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            panic!("timed out after {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A Ray head on 127.0.0.1 for one test, stopped when dropped (even when the test fails).
struct RayHead {
    env: Vec<(String, String)>,
    temp: PathBuf,
}

impl RayHead {
    fn ray(&self, args: &[&str]) -> Command {
        // `python3 -m ray.scripts.scripts` is the `ray` command without relying on PATH.
        let mut c = Command::new("python3");
        c.args(["-m", "ray.scripts.scripts"]).args(args);
        for (k, v) in &self.env {
            c.env(k, v);
        }
        c
    }

    fn start(port: u16) -> RayHead {
        let temp = PathBuf::from(format!("/tmp/vray{}", std::process::id()));
        let mut bytes = [0u8; 32];
        std::io::Read::read_exact(
            &mut std::fs::File::open("/dev/urandom").unwrap(),
            &mut bytes,
        )
        .unwrap();
        let token: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        let head = RayHead {
            env: vec![
                // Nothing leaves the loopback: no usage reports, and Ray's local mode, in which
                // its node address is 127.0.0.1 rather than the first interface's.
                ("RAY_USAGE_STATS_ENABLED".into(), "0".into()),
                ("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER".into(), "0".into()),
                // Ray 2.5x clusters require token authentication.
                ("RAY_AUTH_TOKEN".into(), token),
                ("RAY_ADDRESS".into(), format!("127.0.0.1:{port}")),
            ],
            temp,
        };
        let mut c = head.ray(&[
            "start",
            "--head",
            "--node-ip-address=127.0.0.1",
            &format!("--port={port}"),
            "--include-dashboard=false",
            "--disable-usage-stats",
            "--num-cpus=2",
            "--object-store-memory=100000000",
            &format!("--temp-dir={}", head.temp.display()),
        ]);
        let mut child = c
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let st = wait(&mut child, Duration::from_secs(120));
        assert!(st.success(), "ray start failed");
        head
    }
}

impl Drop for RayHead {
    /// Stops this head's processes only (`ray stop` would stop every Ray cluster on the
    /// machine): those whose command line names its temp dir. Workers exit with their raylet.
    fn drop(&mut self) {
        let needle = self.temp.display().to_string();
        // The head's processes and all their descendants (agents and workers carry a title,
        // not the temp dir), collected before any of them is signalled.
        let mut ours = processes(|cmd| cmd.contains(&needle));
        let mut i = 0;
        while i < ours.len() {
            let parent = ours[i];
            for pid in processes(|_| true) {
                if parent_of(pid) == Some(parent) && !ours.contains(&pid) {
                    ours.push(pid);
                }
            }
            i += 1;
        }
        let alive = |ours: &[i32]| -> Vec<i32> {
            ours.iter()
                .copied()
                .filter(|p| Path::new(&format!("/proc/{p}")).exists())
                .collect()
        };
        for pid in &ours {
            let _ = Command::new("kill").arg(pid.to_string()).status();
        }
        let t0 = Instant::now();
        while !alive(&ours).is_empty() && t0.elapsed() < Duration::from_secs(3) {
            std::thread::sleep(Duration::from_millis(100));
        }
        for pid in alive(&ours) {
            let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
        }
        let _ = std::fs::remove_dir_all(&self.temp);
    }
}

fn parent_of(pid: i32) -> Option<i32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // `pid (comm) state ppid …`: comm may hold spaces, so split after its closing parenthesis.
    stat.rsplit_once(')')?
        .1
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Pids of Ray worker processes running our task (Ray titles them `ray::run_job`).
fn task_workers() -> Vec<i32> {
    processes(|cmd| cmd.starts_with("ray::run_job"))
}

#[test]
fn a_ray_sweep_with_a_killed_worker_matches_the_local_sweep_bit_for_bit() {
    if !python_with("ray") {
        return;
    }
    let d = scratch("sweep-ray");
    // Long enough for a task to be caught running (a debug build trains ~1,000 steps/s).
    let g = grid(&d, 2500);
    let local = d.join("local");
    visor_ok(&["sweep", s(&g), "--out", s(&local)]);

    let port = free_port();
    let head = RayHead::start(port);
    let out = d.join("ray");
    let mut sweep = Command::new(visor_bin());
    sweep
        .args(["sweep", s(&g), "--out", s(&out), "--on", "ray"])
        .args(["--address", &format!("127.0.0.1:{port}")])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for (k, v) in &head.env {
        sweep.env(k, v);
    }
    let mut child = sweep.spawn().unwrap();
    // Kill one worker while its task runs: Ray retries the task.
    let t0 = Instant::now();
    let mut killed = None;
    while killed.is_none() && t0.elapsed() < Duration::from_secs(120) {
        if let Some(&pid) = task_workers().first() {
            std::thread::sleep(Duration::from_millis(300));
            if Command::new("kill")
                .args(["-9", &pid.to_string()])
                .status()
                .unwrap()
                .success()
            {
                killed = Some(pid);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let st = wait(&mut child, Duration::from_secs(300));
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(st.success(), "ray sweep failed: {err}");
    assert!(killed.is_some(), "no task was caught running: {err}");
    assert!(err.contains("4 to run"), "{err}");
    for i in 0..4 {
        assert!(err.contains(&format!("job {i} done:")), "job {i}: {err}");
    }
    assert_eq!(
        policies(&local),
        policies(&out),
        "policies differ from the local run"
    );
    assert_eq!(
        tables(&local),
        tables(&out),
        "tables differ from the local run"
    );

    // Started again, the driver finds every job in place and runs none.
    let o = {
        let mut c = Command::new(visor_bin());
        c.args(["sweep", s(&g), "--out", s(&out), "--on", "ray"]);
        for (k, v) in &head.env {
            c.env(k, v);
        }
        c.output().unwrap()
    };
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("4 already in"), "{}", stderr(&o));
    drop(head);
}

/// A job runs on the GPU backend as well (lavapipe here; what a Ray task with `--backend gpu`
/// runs). Under CI=true the adapter must exist.
#[test]
fn a_job_runs_on_the_gpu_backend() {
    let d = scratch("sweep-gpu");
    let g = grid(&d, 30);
    let out = d.join("out");
    let o = Command::new(visor_bin())
        .args([
            "sweep",
            s(&g),
            "--out",
            s(&out),
            "--index",
            "1",
            "--backend",
            "gpu",
        ])
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .unwrap();
    if !o.status.success() {
        assert!(
            std::env::var("CI").map_or(true, |v| v != "true"),
            "CI=true but the GPU job failed: {}",
            stderr(&o)
        );
        eprintln!("skipping: no GPU adapter ({})", stderr(&o));
        return;
    }
    assert!(stderr(&o).contains("backend: wgpu"), "{}", stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("jobs/job1.json")).unwrap())
            .unwrap();
    assert_eq!(r["job"]["train"]["seed"], 1);
    assert_eq!(r["cells"].as_array().unwrap().len(), 2);
    let pol =
        visor_core::algo::load_policy(&out.join("policies/point0_seed1.safetensors")).unwrap();
    assert_eq!(pol.step, 30);
}

/// A local sweep killed with SIGKILL once some jobs are done, started again: it keeps the
/// finished jobs, runs the rest, and ends with the uninterrupted sweep's files.
#[test]
fn a_killed_local_sweep_resumes_without_losing_or_redoing_jobs() {
    let d = scratch("sweep-kill");
    // One training at a time: the first point's two seeds (stacked) finish well before the
    // second point's (2,500 steps against 20,000), so the kill lands between them.
    let g = tiny_grid(&d, 2500, "\"train.steps\" = [2500, 20000]");
    let whole = d.join("whole");
    visor_ok(&["sweep", s(&g), "--out", s(&whole), "--jobs", "1"]);
    let out = d.join("out");
    let mut child = Command::new(visor_bin())
        .args(["sweep", s(&g), "--out", s(&out), "--jobs", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !out.join("jobs/job1.json").exists() && t0.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().unwrap();
    let st = child.wait().unwrap();
    assert!(!st.success(), "killed before the end");
    assert!(!out.join("sweep.md").exists());
    let kept = std::fs::metadata(out.join("jobs/job1.json"))
        .unwrap()
        .modified()
        .unwrap();
    let o = visor_ok(&["sweep", s(&g), "--out", s(&out)]);
    let err = stderr(&o);
    assert!(
        err.contains("2 of 4 jobs were already") || err.contains("3 of 4 jobs were already"),
        "{err}"
    );
    assert_eq!(
        std::fs::metadata(out.join("jobs/job1.json"))
            .unwrap()
            .modified()
            .unwrap(),
        kept,
        "a finished job is not run again"
    );
    assert_eq!(policies(&whole), policies(&out));
    assert_eq!(tables(&whole), tables(&out));
}
