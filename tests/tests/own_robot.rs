//! From a robot's URDF to a controller driving it: URDF rigs on the command line, recorded data,
//! ONNX export checked by onnx/onnxruntime, `visor serve-policy` under good and bad clients, the
//! Python client, and closed-loop control of a KUKA iiwa in PyBullet.

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use std::ffi::OsStr;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use visor_tests::{
    Running, python_with, scratch, spawn_visor, stderr, stdout, visor_bin, visor_err, visor_ok,
};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn iiwa_rig() -> String {
    root()
        .join("examples/kuka_iiwa/rig.toml")
        .display()
        .to_string()
}

/// A small puma560 policy (hidden 32 × 32, 300 steps) with the given encoding.
fn tiny_policy(d: &Path, encoding: &str) -> PathBuf {
    let data = d.join("d.visor");
    if !data.exists() {
        visor_ok(&[
            "dataset",
            "--episodes",
            "3",
            "--steps",
            "300",
            "--out",
            data.to_str().unwrap(),
        ]);
    }
    let cfg = d.join(format!("{encoding}.toml"));
    std::fs::write(
        &cfg,
        format!("hidden = [32, 32]\nencoding = \"{encoding}\"\n"),
    )
    .unwrap();
    let p = d.join(format!("{encoding}.safetensors"));
    visor_ok(&[
        "train",
        "--dataset",
        data.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--steps",
        "300",
        "--out",
        p.to_str().unwrap(),
    ]);
    p
}

#[test]
fn urdf_rigs_work_on_the_command_line() {
    let d = scratch("urdf-cli");
    let rig = iiwa_rig();
    let spec: serde_json::Value =
        serde_json::from_str(&stdout(&visor_ok(&["inspect", "rig", "--arm", &rig]))).unwrap();
    assert_eq!(spec["arm"]["name"], "kuka_iiwa");
    assert_eq!(spec["arm"]["joints"].as_array().unwrap().len(), 7);
    assert_eq!(spec["arm"]["controlled"], serde_json::json!([0, 1, 3]));
    let fk: serde_json::Value =
        serde_json::from_str(&stdout(&visor_ok(&["inspect", "fk", "--arm", &rig]))).unwrap();
    assert_eq!(fk["visible"], true);
    // The dataset recipe runs on it as on a preset.
    let data = d.join("iiwa.visor");
    let out = stdout(&visor_ok(&[
        "dataset",
        "--arm",
        &rig,
        "--episodes",
        "2",
        "--steps",
        "200",
        "--out",
        data.to_str().unwrap(),
    ]));
    assert!(
        out.contains("kuka_iiwa") && out.contains("state / action dim 9 / 3"),
        "{out}"
    );
    // A bare URDF gets a camera of its own.
    let urdf = root().join("examples/kuka_iiwa/model.urdf");
    visor_ok(&["inspect", "fk", "--arm", urdf.to_str().unwrap()]);
    // A broken URDF behind --arm: non-zero exit naming the file, the joint and the line.
    let bad = d.join("bad.urdf");
    let text = std::fs::read_to_string(&urdf)
        .unwrap()
        .replace("lower=\"-2.96705972839\"", "lower=\"-2.9x\"");
    std::fs::write(&bad, text).unwrap();
    visor_err(
        &[
            "dataset",
            "--arm",
            bad.to_str().unwrap(),
            "--out",
            "x.visor",
        ],
        &["bad.urdf", "joint `lbr_iiwa_joint_1`", "lower=\"-2.9x\""],
    );
}

#[test]
fn dataset_import_on_the_command_line() {
    let d = scratch("import-cli");
    let csv = d.join("rec.csv");
    let mut text = String::from("episode,t,q1,q2,q3,u,v,depth\n");
    // Two short recorded episodes on the puma560 (features from `visor inspect fk`).
    for e in 0..2 {
        for t in 0..20 {
            let q = [
                0.1 * e as f64 + 0.01 * t as f64,
                0.3 - 0.005 * t as f64,
                -0.4,
            ];
            let qs = format!("{},{},{}", q[0], q[1], q[2]);
            let fk: serde_json::Value =
                serde_json::from_str(&stdout(&visor_ok(&["inspect", "fk", "--q", &qs]))).unwrap();
            let f = &fk["features"];
            let lost = e == 1 && t == 7;
            if lost {
                text += &format!("{e},{t},{qs},,,\n");
            } else {
                text += &format!("{e},{t},{qs},{},{},{}\n", f[0], f[1], f[2]);
            }
        }
    }
    std::fs::write(&csv, &text).unwrap();
    let out = d.join("rec.visor");
    let import_args = |out: &Path, extra: &[&'static str]| -> Vec<String> {
        let mut v: Vec<String> = [
            "dataset",
            "import",
            csv.to_str().unwrap(),
            "--rig",
            "puma560",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.push(out.display().to_string());
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let run = |out: &Path, extra: &[&'static str]| {
        let a = import_args(out, extra);
        visor_ok(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let o = run(&out, &["--json"]);
    let r: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(r["import"]["rows"], 40);
    assert_eq!(r["import"]["episodes_discarded"], 1);
    assert_eq!(r["import"]["feature_lost_rows"], 1);
    assert_eq!(r["summary"]["episodes_kept"], 1);
    let s = stdout(&run(&out, &["--feature-loss", "split"]));
    assert!(
        s.contains("kept               39 rows in 3 episodes"),
        "{s}"
    );
    // The imported dataset trains like any other.
    visor_ok(&[
        "train",
        "--dataset",
        out.to_str().unwrap(),
        "--steps",
        "20",
        "--out",
        d.join("p.safetensors").to_str().unwrap(),
    ]);
    // A row out of order: non-zero exit, file and line named, nothing written.
    std::fs::write(&csv, text.replace("\n0,5,", "\n0,3,")).unwrap();
    let fresh = d.join("never.visor");
    let a = import_args(&fresh, &[]);
    visor_err(
        &a.iter().map(String::as_str).collect::<Vec<_>>(),
        &["rec.csv", "line 7", "does not increase"],
    );
    assert!(!fresh.exists());
}

#[test]
fn onnx_export_runs_in_onnxruntime_like_visor_act() {
    let d = scratch("onnx");
    let raw = tiny_policy(&d, "raw");
    let error = tiny_policy(&d, "error");
    if !python_with("onnx, onnxruntime, numpy") {
        return;
    }
    for p in [raw, error] {
        let onnx = p.with_extension("onnx");
        visor_ok(&[
            "export",
            "--onnx",
            p.to_str().unwrap(),
            "--out",
            onnx.to_str().unwrap(),
        ]);
        let o = Command::new("python3")
            .arg(root().join("tests/python/check_onnx.py"))
            .arg(visor_bin())
            .arg(&p)
            .arg(&onnx)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
        let r: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
        assert!(r["max_abs_diff"].as_f64().unwrap() <= 1e-6, "{r}");
        assert_eq!(r["metadata"]["arm"], "puma560");
        assert_eq!(
            r["metadata"]["state_layout"],
            "u, v, depth, u*, v*, depth*, q1, q2, q3"
        );
    }
    // A file that is not a policy: a clear error, no output.
    let not = d.join("d.visor");
    visor_err(
        &[
            "export",
            "--onnx",
            not.to_str().unwrap(),
            "--out",
            d.join("x.onnx").to_str().unwrap(),
        ],
        &["--onnx", "d.visor"],
    );
    assert!(!d.join("x.onnx").exists());
}

/// `visor serve-policy` on a free port (killed when dropped) and that port.
struct Server(#[allow(dead_code)] Running, u16);

fn serve_policy(policy: &Path, extra: &[&str]) -> Server {
    let mut args: Vec<&OsStr> = vec![
        "serve-policy".as_ref(),
        policy.as_os_str(),
        "--port".as_ref(),
        "0".as_ref(),
    ];
    args.extend(extra.iter().map(OsStr::new));
    let run = spawn_visor(&args);
    let line = run.first_line.clone();
    let port = line.trim().rsplit(':').next().unwrap().parse().unwrap();
    assert!(
        line.contains("127.0.0.1:"),
        "binds loopback by default: {line}"
    );
    Server(run, port)
}

struct Conn {
    w: TcpStream,
    r: BufReader<TcpStream>,
}

impl Conn {
    fn new(port: u16) -> Self {
        let w = TcpStream::connect(("127.0.0.1", port)).unwrap();
        w.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let r = BufReader::new(w.try_clone().unwrap());
        Conn { w, r }
    }

    fn send(&mut self, line: &[u8]) -> serde_json::Value {
        self.w.write_all(line).unwrap();
        self.w.write_all(b"\n").unwrap();
        let mut reply = String::new();
        self.r.read_line(&mut reply).unwrap();
        serde_json::from_str(&reply).unwrap_or_else(|e| panic!("{e}: {reply}"))
    }
}

#[test]
fn serve_policy_answers_control_loops_and_survives_bad_requests() {
    let d = scratch("serve-policy");
    let p = tiny_policy(&d, "error");
    let srv = serve_policy(&p, &["--max-clients", "20"]);
    let mut c = Conn::new(srv.1);
    let info = c.send(br#"{"op": "info"}"#);
    assert_eq!(info["state_dim"], 9);
    assert_eq!(info["arm"], "puma560");
    let state = "500.5,480.25,900,510,470,905,0.1,0.2,-0.3";
    let want: serde_json::Value = serde_json::from_str(&stdout(&visor_ok(&[
        "act",
        "--policy",
        p.to_str().unwrap(),
        "--state",
        state,
    ])))
    .unwrap();
    let got = c.send(format!(r#"{{"id": 7, "state": [{state}]}}"#).as_bytes());
    assert_eq!(
        got["action"], want["action"],
        "the server and visor act agree exactly"
    );
    assert_eq!(got["id"], 7);
    let batch = c.send(format!(r#"{{"states": [[{state}], [{state}]]}}"#).as_bytes());
    assert_eq!(batch["actions"][1], want["action"]);

    // Bad requests: an error line each, and the connection keeps serving.
    let long = format!(r#"{{"state": [{}]}}"#, "1,".repeat(40_000));
    for (bad, needle) in [
        (b"garbage".to_vec(), "not a valid request"),
        (
            br#"{"state": [1, 2, 3]}"#.to_vec(),
            "state has 3 values, this policy takes 9",
        ),
        (
            br#"{"state": [NaN, 0, 0, 0, 0, 0, 0, 0, 0]}"#.to_vec(),
            "not a valid request",
        ),
        (
            br#"{"state": [1e999, 0, 0, 0, 0, 0, 0, 0, 0]}"#.to_vec(),
            "not a valid request",
        ),
        (br#"{"op": "reboot"}"#.to_vec(), "unknown op"),
        (br#"{"id": "x"}"#.to_vec(), "needs `state`"),
        (br#"{"states": [[1, 2]]}"#.to_vec(), "states[0]"),
        (long.into_bytes(), "over 65536 bytes"),
        (vec![0xff, 0xfe, b'{'], "not a valid request"),
    ] {
        let r = c.send(&bad);
        let e = r["error"]
            .as_str()
            .unwrap_or_else(|| panic!("no error for {r}"));
        assert!(e.contains(needle), "{e}");
    }
    let again = c.send(format!(r#"{{"state": [{state}]}}"#).as_bytes());
    assert_eq!(again["action"], want["action"]);

    // Sixteen control loops at once, each getting its own answers in order.
    let port = srv.1;
    let threads: Vec<_> = (0..16)
        .map(|k| {
            let want = want["action"].clone();
            std::thread::spawn(move || {
                let mut c = Conn::new(port);
                for i in 0..50 {
                    let r = c.send(
                        format!(r#"{{"id": {}, "state": [{state}]}}"#, k * 1000 + i).as_bytes(),
                    );
                    assert_eq!(r["id"], k * 1000 + i);
                    assert_eq!(r["action"], want);
                }
            })
        })
        .collect();
    for t in threads {
        t.join().unwrap();
    }
    // A client that vanishes mid-line does not take the server with it.
    {
        let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
        s.write_all(br#"{"state": [1,"#).unwrap();
    }
    let mut c2 = Conn::new(port);
    assert_eq!(c2.send(br#"{"op": "info"}"#)["state_dim"], 9);

    // Beyond --max-clients: an error line, then closed.
    let srv2 = serve_policy(&p, &["--max-clients", "1"]);
    let mut first = Conn::new(srv2.1);
    assert_eq!(first.send(br#"{"op": "info"}"#)["state_dim"], 9);
    let mut second = TcpStream::connect(("127.0.0.1", srv2.1)).unwrap();
    second
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut buf = String::new();
    second.read_to_string(&mut buf).unwrap();
    assert!(buf.contains("server busy"), "{buf}");

    // The bare policy keeps no state: `reset` is refused. A controller server answers it, and its
    // steps are within the action bound.
    let r = Conn::new(port).send(br#"{"op": "reset"}"#);
    assert!(r["error"].as_str().unwrap().contains("--controller"), "{r}");
    let ctl = serve_policy(&p, &["--controller"]);
    let mut c = Conn::new(ctl.1);
    assert_eq!(c.send(br#"{"op": "info"}"#)["mode"], "controller");
    assert_eq!(c.send(br#"{"op": "reset"}"#)["reset"], true);
    for _ in 0..5 {
        let r = c.send(format!(r#"{{"state": [{state}]}}"#).as_bytes());
        for a in r["action"].as_array().unwrap() {
            assert!(a.as_f64().unwrap().abs() <= 0.05 + 1e-12, "{r}");
        }
    }

    // Bad flags and files: clear errors.
    visor_err(
        &[
            "serve-policy",
            d.join("missing.safetensors").to_str().unwrap(),
        ],
        &["missing.safetensors"],
    );
}

#[test]
fn the_python_client_drives_the_server() {
    let d = scratch("py-client");
    let p = tiny_policy(&d, "error");
    if !python_with("json") {
        return;
    }
    let srv = serve_policy(&p, &[]);
    let script = format!(
        r#"
import sys
sys.path.insert(0, {client:?})
from visor_client import PolicyClient, PolicyError
with PolicyClient("127.0.0.1", {port}) as pi:
    info = pi.info()
    assert info["action_dim"] == 3, info
    a = pi.act([500.5, 480.25, 900, 510, 470, 905, 0.1, 0.2, -0.3])
    assert len(a) == 3 and all(abs(x) <= info["action_bound"] for x in a), a
    b = pi.act_batch([[500.5, 480.25, 900, 510, 470, 905, 0.1, 0.2, -0.3]] * 3)
    assert b == [a] * 3
    try:
        pi.act([1, 2])
        raise SystemExit("no error for a short state")
    except PolicyError as e:
        assert "this policy takes 9" in str(e), e
    assert pi.act([500.5, 480.25, 900, 510, 470, 905, 0.1, 0.2, -0.3]) == a
print("ok")
"#,
        client = root().join("clients/python").display().to_string(),
        port = srv.1
    );
    let o = Command::new("python3")
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
}

/// The whole path on someone else's arm and simulator: visor builds the iiwa from PyBullet's
/// URDF, trains on data from its own simulator and on data recorded in PyBullet (through
/// `visor dataset import`), and drives PyBullet's iiwa through `visor serve-policy --controller`;
/// PyBullet's forward kinematics agrees with visor's, and the closed loop tracks in PyBullet as
/// the same controller does in visor's simulator. (The bare policy, served without
/// `--controller`, is not the controller `visor eval` runs, so its PyBullet error said nothing
/// against visor's.)
#[test]
fn mn_md3_bc_drives_a_kuka_iiwa_in_pybullet() {
    if !python_with("pybullet, numpy") {
        return;
    }
    let d = scratch("pybullet");
    let o = Command::new("python3")
        .arg(root().join("examples/pybullet/iiwa_servo.py"))
        .args(["--out", d.to_str().unwrap()])
        .arg("--visor")
        .arg(visor_bin())
        .args([
            "--steps",
            "20000",
            "--fk-poses",
            "50",
            "--experiments",
            "circle,static-random",
            "--controller",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("report.json")).unwrap()).unwrap();
    let imp = &r["imports"]["pybullet"];
    assert_eq!(imp["rows"], 256 * 126);
    assert!(imp["rows_kept"].as_u64().unwrap() > 30_000, "{imp}");
    assert_eq!(r["rows"].as_array().unwrap().len(), 4);
    let fk = r["fk_max_error_m"].as_f64().unwrap();
    assert!(
        fk <= 1e-6,
        "visor's URDF FK differs from PyBullet's by {fk} m"
    );
    for row in r["rows"].as_array().unwrap() {
        let exp = format!("{} data, {}", row["data"], row["experiment"]);
        let pyb = row["pybullet"]["mean_error"].as_f64().unwrap();
        let own = row["visor"]["mean_error"].as_f64().unwrap();
        let ibvs = row["visor_ibvs"]["mean_error"].as_f64().unwrap();
        assert_eq!(
            row["pybullet_diverged"], 0,
            "{exp}: a run ended further than it started"
        );
        // The physics engine's position control lags a little; the closed loop must stay close
        // to what visor's kinematic simulator predicts for the same controller (measured within
        // 3%: circle 1.04 against 1.07, static-random 4.33 against 4.22), and within 3×
        // calibrated IBVS.
        assert!(
            pyb <= 1.2 * own + 0.3,
            "{exp}: PyBullet {pyb} vs visor {own}"
        );
        assert!(pyb <= 3.0 * ibvs, "{exp}: PyBullet {pyb} vs IBVS {ibvs}");
    }
}
