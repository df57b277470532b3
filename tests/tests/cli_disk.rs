//! A full disk: writing a dataset, a policy, a checkpoint or a report onto a filesystem with no
//! room left fails with a message naming the file, exits non-zero, and leaves the previous file
//! at that path intact. A real full filesystem: a small tmpfs mounted for the test (as root).

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use visor_tests::{scratch, stderr, visor, visor_ok};

/// A 2 MiB tmpfs at `dir`, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path) -> Option<Tmpfs> {
        std::fs::create_dir_all(dir).unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"])
            .arg(dir)
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Tmpfs(dir.to_path_buf()))
    }

    /// Fills the filesystem up to its last few KiB.
    fn fill(&self) {
        let mut f = std::fs::File::create(self.0.join("filler")).unwrap();
        let block = vec![7u8; 4096];
        while std::io::Write::write_all(&mut f, &block).is_ok() {}
        // Leave one page: a writer gets past its first bytes and fails mid-file.
        let len = f.metadata().unwrap().len();
        f.set_len(len.saturating_sub(4096)).unwrap();
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Runs visor and asserts a clean failure that names `file`.
fn fails_naming(args: &[&str], file: &Path) {
    let o = visor(args);
    let err = stderr(&o);
    assert!(!o.status.success(), "{args:?} succeeded on a full disk");
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        err.contains(s(file)),
        "{args:?}: the error names {}: {err}",
        file.display()
    );
    assert!(
        err.contains("No space left") || err.contains("space"),
        "{args:?}: says why: {err}"
    );
}

#[test]
fn a_full_disk_fails_cleanly_and_keeps_the_previous_files() {
    let d = scratch("disk");
    let mnt = d.join("mnt");
    let Some(fs) = Tmpfs::mount(&mnt) else {
        assert!(
            std::env::var_os("CI").is_none() || !is_root(),
            "CI as root must be able to mount a tmpfs"
        );
        eprintln!("skipping: cannot mount a tmpfs here (not root?)");
        return;
    };
    // Small files first, while there is room: a dataset, a policy and its checkpoint.
    let ds = mnt.join("d.visor");
    visor_ok(&[
        "dataset",
        "--out",
        s(&ds),
        "--episodes",
        "1",
        "--steps",
        "100",
    ]);
    let cfg = d.join("small.toml");
    std::fs::write(&cfg, "hidden = [64, 64]\n").unwrap();
    let pol = mnt.join("p.safetensors");
    let ck = mnt.join("p.ckpt.safetensors");
    let train = |steps: &str| {
        vec![
            "train".to_string(),
            "--dataset".into(),
            s(&ds).into(),
            "--config".into(),
            s(&cfg).into(),
            "--steps".into(),
            steps.into(),
            "--checkpoint-every".into(),
            "20".into(),
            "--out".into(),
            s(&pol).into(),
        ]
    };
    let a = train("40");
    visor_ok(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let before: Vec<(PathBuf, Vec<u8>)> = [&ds, &pol, &ck]
        .iter()
        .map(|p| (p.to_path_buf(), std::fs::read(p).unwrap()))
        .collect();

    fs.fill();
    // The dataset, much larger than the room left.
    fails_naming(
        &[
            "dataset",
            "--out",
            s(&ds),
            "--episodes",
            "4",
            "--steps",
            "300",
        ],
        &ds,
    );
    // Training: the first checkpoint write fails (it comes before the policy).
    let a = train("60");
    fails_naming(&a.iter().map(String::as_str).collect::<Vec<_>>(), &ck);
    // Training without checkpoints: the policy write fails.
    let a: Vec<String> = train("60")
        .into_iter()
        .filter(|x| x != "--checkpoint-every" && x != "20")
        .collect();
    fails_naming(&a.iter().map(String::as_str).collect::<Vec<_>>(), &pol);
    // A report directory on the full disk.
    let rep = mnt.join("report");
    let o = visor(&[
        "eval",
        "--controllers",
        "ibvs,zero",
        "--experiment",
        "circle",
        "--out",
        s(&rep),
    ]);
    let err = stderr(&o);
    assert!(
        !o.status.success(),
        "eval wrote its report onto a full disk?"
    );
    assert!(!err.contains("panicked") && err.contains(s(&rep)), "{err}");

    for (p, bytes) in &before {
        assert_eq!(&std::fs::read(p).unwrap(), bytes, "{} changed", p.display());
    }
    let tmp: Vec<_> = std::fs::read_dir(&mnt)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|f| f.contains(".tmp"))
        .collect();
    assert!(
        tmp.is_empty(),
        "failed writes leave no temporary files: {tmp:?}"
    );
    drop(fs);
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}
