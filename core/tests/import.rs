//! `visor dataset import`: recorded rows give the same dataset as the simulated episodes they
//! came from, lost features and over-bound steps are dropped and reported, bad rows are refused
//! with file and line.

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use visor_core::Rig;
use visor_core::dataset::{
    self, CollectConfig, Episode, FeatureLoss, RecombineConfig, collect, recombine,
};
use visor_core::env::EnvConfig;

fn tempdir() -> PathBuf {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static N: AtomicUsize = AtomicUsize::new(0);
    let d = std::env::temp_dir().join(format!(
        "visor-import-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn episodes(rig: &Rig) -> Vec<Episode> {
    let cfg = CollectConfig {
        episodes: 3,
        steps: 120,
        seed: 5,
        ..CollectConfig::default()
    };
    let col = collect(rig, &cfg, |_, _| {}).unwrap();
    assert!(col.episodes.len() >= 2);
    col.episodes
}

/// Rows as a robot logger would write them (f64 printed to round-trip exactly).
fn csv(eps: &[Episode], header: bool) -> String {
    let n = eps[0].q[0].len();
    let mut s = String::new();
    if header {
        let qs: Vec<String> = (1..=n).map(|j| format!("q{j}")).collect();
        writeln!(s, "episode,t,{},u,v,depth", qs.join(",")).unwrap();
    }
    for (e, ep) in eps.iter().enumerate() {
        for (t, (q, f)) in ep.q.iter().zip(&ep.f).enumerate() {
            let qs: Vec<String> = q.iter().map(|v| format!("{v}")).collect();
            writeln!(
                s,
                "{e},{},{},{},{},{}",
                t as f64 * 0.033,
                qs.join(","),
                f[0],
                f[1],
                f[2]
            )
            .unwrap();
        }
    }
    s
}

fn import(
    path: &Path,
    rig: &Rig,
    loss: FeatureLoss,
) -> visor_core::Result<(dataset::Dataset, dataset::ImportReport)> {
    dataset::import(
        path,
        rig,
        &EnvConfig::default(),
        &RecombineConfig::exact(),
        loss,
    )
}

#[test]
fn imported_rows_give_the_simulated_dataset() {
    for arm in ["puma560", "wpr1"] {
        let rig = Rig::preset(arm).unwrap();
        let eps = episodes(&rig);
        let dir = tempdir();
        let file = dir.join("rec.csv");
        std::fs::write(&file, csv(&eps, true)).unwrap();
        let (ds, report) = import(&file, &rig, FeatureLoss::Discard).unwrap();
        let env = EnvConfig::default();
        let want = recombine(
            &eps,
            &RecombineConfig::exact(),
            env.alpha,
            env.beta,
            env.action_bound,
        )
        .unwrap();
        assert_eq!(ds.transitions, want, "{arm}");
        assert_eq!(
            report.rows_kept,
            eps.iter().map(|e| e.q.len()).sum::<usize>()
        );
        assert_eq!(report.episodes_kept, eps.len());
        assert_eq!(ds.meta.import.as_ref(), Some(&report));
        // Saved and read back, it is an ordinary dataset.
        let out = dir.join("rec.visor");
        dataset::save(&ds, &out, dataset::Format::Visor).unwrap();
        assert_eq!(dataset::load(&out).unwrap(), ds);
        // Without a header, and as .npz, the same.
        std::fs::write(&file, csv(&eps, false)).unwrap();
        assert_eq!(
            import(&file, &rig, FeatureLoss::Discard)
                .unwrap()
                .0
                .transitions,
            want
        );
    }
}

#[test]
fn lost_features_and_large_steps_are_dropped_and_reported() {
    let rig = Rig::preset("puma560").unwrap();
    let eps = episodes(&rig);
    let mut text = csv(&eps, true);
    // Episode 0 loses the feature at its row 10 (u, v, depth empty), episode 1 at row 20 (nan).
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let cut = |l: &str, with: &str| {
        let cells: Vec<&str> = l.split(',').collect();
        format!(
            "{},{with},{with},{with}",
            cells[..cells.len() - 3].join(",")
        )
    };
    lines[1 + 10] = cut(&lines[1 + 10], "");
    let e1_start = 1 + eps[0].q.len();
    lines[e1_start + 20] = cut(&lines[e1_start + 20], "nan");
    text = lines.join("\n");
    let dir = tempdir();
    let file = dir.join("lossy.csv");
    std::fs::write(&file, &text).unwrap();

    let (_, r) = import(&file, &rig, FeatureLoss::Discard).unwrap();
    assert_eq!(r.feature_lost_rows, 2);
    assert_eq!(r.episodes_discarded, 2);
    assert_eq!(r.rows_discarded, eps[0].q.len() + eps[1].q.len());
    assert_eq!(r.episodes_kept, eps.len() - 2);

    let (ds, r) = import(&file, &rig, FeatureLoss::Split).unwrap();
    assert_eq!(r.episodes_discarded, 0);
    assert_eq!(
        r.episodes_kept,
        eps.len() + 2,
        "each lossy episode becomes two runs"
    );
    assert_eq!(
        r.rows_kept,
        eps.iter().map(|e| e.q.len()).sum::<usize>() - 2
    );
    // No transition crosses a lost row: every recorded move is within the bound.
    let bound = EnvConfig::default().action_bound as f32;
    for i in 0..ds.transitions.len() {
        assert!(
            ds.transitions
                .action(i)
                .iter()
                .all(|a| a.abs() <= bound * 1.0001)
        );
    }

    // A jump larger than the action bound cuts the episode.
    let mut jump = eps.clone();
    for q in &mut jump[0].q[50..] {
        q[0] = (q[0] + 0.2).min(2.7);
    }
    std::fs::write(&file, csv(&jump, true)).unwrap();
    let (_, r) = import(&file, &rig, FeatureLoss::Discard).unwrap();
    assert_eq!(r.steps_over_bound, 1);
    assert_eq!(r.episodes_kept, eps.len() + 1);
}

#[test]
fn bad_rows_are_refused_with_file_and_line() {
    let rig = Rig::preset("puma560").unwrap();
    let dir = tempdir();
    let file = dir.join("bad.csv");
    let refuse = |text: &str| {
        std::fs::write(&file, text).unwrap();
        import(&file, &rig, FeatureLoss::Discard)
            .unwrap_err()
            .to_string()
    };
    let ok = "episode,t,q1,q2,q3,u,v,depth\n0,0,0.1,0.2,-0.3,500,500,1000\n0,1,0.11,0.2,-0.3,501,500,1000\n";
    std::fs::write(&file, ok).unwrap();
    assert!(import(&file, &rig, FeatureLoss::Discard).is_ok());

    let e = refuse(&ok.replace("0,1,0.11", "0,0,0.11"));
    assert!(
        e.contains("bad.csv") && e.contains("line 3") && e.contains("does not increase"),
        "{e}"
    );
    let e = refuse(&ok.replace(",1000\n0,1", ",1000,7\n0,1"));
    assert!(
        e.contains("line 2") && e.contains("9 columns") && e.contains("q1, q2, q3"),
        "{e}"
    );
    let e = refuse(&ok.replace("0,1,0.11", "0,1,3.5"));
    assert!(
        e.contains("line 3") && e.contains("q1 = 3.5") && e.contains("outside the rig's limits"),
        "{e}"
    );
    let e = refuse(&ok.replace("0,1,0.11", "0,1,abc"));
    assert!(e.contains("line 3") && e.contains("`q1` is `abc`"), "{e}");
    let e = refuse(&ok.replace("0,1,0.11", "0.5,1,0.11"));
    assert!(e.contains("line 3") && e.contains("not an integer"), "{e}");
    let e = refuse("episode,t,q1,u,v,depth\n");
    assert!(e.contains("line 1") && e.contains("header"), "{e}");
    let e = refuse("episode,t,q1,q2,q3,u,v,depth\n");
    assert!(e.contains("no data rows"), "{e}");
    let e = refuse(&format!(
        "{ok}1,0,0.1,0.2,-0.3,500,500,1000\n0,5,0.1,0.2,-0.3,500,500,1000\n"
    ));
    assert!(e.contains("line 5") && e.contains("starts again"), "{e}");
    // Every row lost: nothing to keep, and the error says how to keep the visible runs.
    let e = refuse("0,0,0.1,0.2,-0.3,,,\n0,1,0.1,0.2,-0.3,500,500,1000\n");
    assert!(
        e.contains("no episode survived") && e.contains("--feature-loss split"),
        "{e}"
    );
}

#[test]
fn npz_tables_import_like_csv() {
    let rig = Rig::preset("puma560").unwrap();
    let eps = episodes(&rig);
    let dir = tempdir();
    let csv_file = dir.join("rec.csv");
    std::fs::write(&csv_file, csv(&eps, false)).unwrap();
    // The same rows as a float64 .npz table `rows`, written by hand (no numpy here).
    let mut data = Vec::new();
    let mut count = 0;
    for line in csv(&eps, false).lines() {
        for c in line.split(',') {
            data.extend_from_slice(&c.parse::<f64>().unwrap().to_le_bytes());
        }
        count += 1;
    }
    let header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({count}, 8), }}");
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    let pad = 64 - (10 + header.len() + 1) % 64;
    let h = format!("{header}{}\n", " ".repeat(pad));
    npy.extend_from_slice(&(h.len() as u16).to_le_bytes());
    npy.extend_from_slice(h.as_bytes());
    npy.extend_from_slice(&data);
    let npz_file = dir.join("rec.npz");
    {
        use std::io::Write;
        let f = std::fs::File::create(&npz_file).unwrap();
        let mut z = zip::ZipWriter::new(f);
        z.start_file("rows.npy", zip::write::SimpleFileOptions::default())
            .unwrap();
        z.write_all(&npy).unwrap();
        z.finish().unwrap();
    }
    let a = import(&csv_file, &rig, FeatureLoss::Discard).unwrap().0;
    let b = import(&npz_file, &rig, FeatureLoss::Discard).unwrap().0;
    assert_eq!(a.transitions, b.transitions);
}
