//! Helpers shared by the integration tests: they run the real `visor` binary.

use std::path::PathBuf;
use std::process::{Command, Output};

/// The `visor` binary built by the same `cargo test --workspace` run (or `$VISOR_BIN`).
pub fn visor_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("VISOR_BIN") {
        return PathBuf::from(p);
    }
    // target/<profile>/deps/<test-exe> -> target/<profile>/visor
    let exe = std::env::current_exe().expect("current exe");
    let dir = exe.parent().and_then(|d| d.parent()).expect("target dir");
    let bin = dir.join(format!("visor{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "{} not built: run `cargo test --workspace` (it builds the binary)",
        bin.display()
    );
    bin
}

/// Runs `visor ARGS` and returns its output.
pub fn visor(args: &[&str]) -> Output {
    Command::new(visor_bin())
        .args(args)
        .output()
        .expect("run visor")
}

/// A fresh scratch directory for one test.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("visor-it-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d
}

/// A tiny sweep grid file in `dir` (created): puma560, two experiments, 2 seeds, 3 short
/// episodes, `steps` training steps of a 32×32 network, and `grid` as the `[grid]` table's body.
pub fn tiny_grid(dir: &std::path::Path, steps: u64, grid: &str) -> PathBuf {
    std::fs::create_dir_all(dir).expect("grid dir");
    let g = dir.join("grid.toml");
    std::fs::write(
        &g,
        format!(
            r#"arm = "puma560"
experiments = ["lissajous", "static-random"]
seeds = 2
targets_seed = 7

[dataset.collect]
episodes = 3
steps = 300

[train]
steps = {steps}
hidden = [32, 32]

[grid]
{grid}
"#
        ),
    )
    .expect("grid file");
    g
}

/// Pids of the processes whose command line (NULs as spaces) satisfies `pred` (Linux `/proc`).
pub fn processes(pred: impl Fn(&str) -> bool) -> Vec<i32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").expect("/proc").flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        if let Ok(cmd) = std::fs::read(format!("/proc/{pid}/cmdline"))
            && pred(&String::from_utf8_lossy(&cmd).replace('\0', " "))
        {
            out.push(pid);
        }
    }
    out
}

/// stdout as a string.
pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// stderr as a string.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs `visor ARGS`, asserting that it succeeds (the failure message shows the args and stderr).
pub fn visor_ok(args: &[&str]) -> Output {
    let o = visor(args);
    assert!(o.status.success(), "visor {args:?} failed: {}", stderr(&o));
    o
}

/// Runs `visor ARGS`, asserting that it fails as bad input does (exit 2, no panic) with every
/// needle in its stderr; returns that stderr.
pub fn visor_err(args: &[&str], needles: &[&str]) -> String {
    let o = visor(args);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    for needle in needles {
        assert!(
            err.contains(needle),
            "{args:?}: expected `{needle}` in {err}"
        );
    }
    assert!(!err.contains("panicked"), "{err}");
    err
}

/// A long-running `visor` (a server) killed when dropped, with the first line it printed (where
/// servers print their address).
pub struct Running {
    pub child: std::process::Child,
    pub first_line: String,
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `visor ARGS` and waits for its first line of output.
pub fn spawn_visor(args: &[&std::ffi::OsStr]) -> Running {
    use std::io::BufRead;
    let mut child = Command::new(visor_bin())
        .args(args)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("start visor");
    let mut first_line = String::new();
    std::io::BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut first_line)
        .expect("first line");
    Running { child, first_line }
}

/// Python with the named modules, or a skip outside CI (tests/run.sh installs them).
pub fn python_with(modules: &str) -> bool {
    let ok = Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must have python3 with {modules} (tests/run.sh installs them)"
        );
        eprintln!("skipping: python3 lacks {modules}");
    }
    ok
}

/// Runs `tests/python/SCRIPT VISOR ARG`, failing the test with the script's output unless it
/// succeeds.
pub fn python_check(script: &str, arg: &std::path::Path) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("python")
        .join(script);
    let o = Command::new("python3")
        .arg(path)
        .arg(visor_bin())
        .arg(arg)
        .output()
        .expect("run python3");
    assert!(
        o.status.success(),
        "{script}: {}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}
