//! `visor serve` under hostile input, from this (second) process: paths that climb out of the
//! root, oversized and malformed requests, idle connections and a burst, and it keeps serving.

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use std::io::{Read, Write};
use std::net::{TcpStream, UdpSocket};
use std::path::Path;
use std::time::Duration;

use visor_tests::{Running, scratch, spawn_visor};

struct Server {
    run: Running,
    port: u16,
}

fn start(root: &Path) -> Server {
    let run = spawn_visor(&[
        "serve".as_ref(),
        "--port".as_ref(),
        "0".as_ref(),
        "--dir".as_ref(),
        root.as_os_str(),
    ]);
    let line = run.first_line.clone();
    // "serving ROOT on http://127.0.0.1:PORT/ (Ctrl-C to stop)"
    let addr = line
        .split("http://")
        .nth(1)
        .and_then(|r| r.split('/').next())
        .unwrap_or_else(|| panic!("no address in {line:?}"));
    assert!(addr.starts_with("127.0.0.1:"), "bound to loopback: {line}");
    let port = addr.rsplit(':').next().unwrap().parse().unwrap();
    Server { run, port }
}

/// Sends `req` raw and returns (status code, headers, body).
fn raw(port: u16, req: &[u8]) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let _ = s.write_all(req);
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out).into_owned();
    let (head, _) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let code = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no status in {head:?}"));
    let body_at = out
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map_or(out.len(), |i| i + 4);
    (code, head.to_string(), out[body_at..].to_vec())
}

fn get(port: u16, target: &str) -> (u16, String, Vec<u8>) {
    raw(
        port,
        format!("GET {target} HTTP/1.1\r\nHost: x\r\n\r\n").as_bytes(),
    )
}

fn site(d: &Path) -> std::path::PathBuf {
    let root = d.join("root");
    std::fs::create_dir_all(root.join("pkg")).unwrap();
    std::fs::write(root.join("index.html"), "<!doctype html>demo").unwrap();
    std::fs::write(root.join("pkg/visor_wasm_bg.wasm"), b"\0asm\x01\0\0\0").unwrap();
    std::fs::write(root.join("pkg/visor_wasm.js"), "export {}").unwrap();
    std::fs::write(d.join("secret.txt"), "SECRET").unwrap();
    #[cfg(unix)]
    std::os::unix::fs::symlink(d.join("secret.txt"), root.join("link.txt")).unwrap();
    root
}

#[test]
fn serve_keeps_to_its_root_and_survives_hostile_requests() {
    let d = scratch("serve");
    let root = site(&d);
    let srv = start(&root);
    let p = srv.port;

    let (c, h, b) = get(p, "/");
    assert_eq!(c, 200);
    assert!(h.contains("Content-Type: text/html"), "{h}");
    assert_eq!(b, b"<!doctype html>demo");
    let (c, h, _) = get(p, "/pkg/visor_wasm_bg.wasm");
    assert_eq!(c, 200);
    assert!(h.contains("Content-Type: application/wasm"), "{h}");
    let (_, h, _) = get(p, "/pkg/visor_wasm.js");
    assert!(h.contains("Content-Type: text/javascript"), "{h}");
    let (c, h, b) = raw(p, b"HEAD / HTTP/1.1\r\n\r\n");
    assert_eq!(c, 200);
    assert!(h.contains("Content-Length: 19") && b.is_empty(), "{h}");

    // Nothing outside the root, however it is spelled.
    for t in [
        "/../secret.txt",
        "/%2e%2e/secret.txt",
        "/pkg/%2E%2E/%2e%2e/secret.txt",
        "/pkg/..%2f..%2fsecret.txt",
        "//etc/passwd",
        "/link.txt",
        "/..%5csecret.txt",
        "/%00",
        "http://127.0.0.1/../secret.txt",
    ] {
        let (c, _, b) = get(p, t);
        assert!((400..500).contains(&c), "{t}: {c}");
        assert!(!String::from_utf8_lossy(&b).contains("SECRET"), "{t}");
    }
    // Oversized and malformed requests get an error status, not a hang or a crash.
    let long = format!("GET /{} HTTP/1.1\r\n\r\n", "a".repeat(100_000));
    assert_eq!(raw(p, long.as_bytes()).0, 414);
    let mut many = b"GET / HTTP/1.1\r\n".to_vec();
    for i in 0..2000 {
        many.extend(format!("X-H{i}: {}\r\n", "v".repeat(20)).as_bytes());
    }
    many.extend(b"\r\n");
    assert_eq!(raw(p, &many).0, 431);
    assert_eq!(raw(p, b"\x16\x03\x01\x02\x00garbage\r\n\r\n").0, 400);
    assert_eq!(raw(p, b"GET /\r\n\r\n").0, 400);
    assert_eq!(
        raw(p, b"POST / HTTP/1.1\r\nContent-Length: 3\r\n\r\nabc").0,
        405
    );
    // A head cut short: 400 when the client closes, 408 when it just stops sending.
    let mut s = TcpStream::connect(("127.0.0.1", p)).unwrap();
    s.write_all(b"GET / HTTP/1.1\r\n").unwrap();
    s.shutdown(std::net::Shutdown::Write).unwrap();
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    assert!(out.starts_with("HTTP/1.1 400"), "{out}");
    let t0 = std::time::Instant::now();
    assert_eq!(raw(p, b"GET / HTTP/1.1\r\n").0, 408);
    assert!(
        t0.elapsed() < Duration::from_secs(8),
        "the read timeout is 5 s"
    );

    // Idle connections hold no more than their slots, and a burst of clients is answered
    // (200, or 503 beyond the limit), after which the server still serves.
    let idle: Vec<TcpStream> = (0..20)
        .map(|_| TcpStream::connect(("127.0.0.1", p)).unwrap())
        .collect();
    let burst: Vec<_> = (0..150)
        .map(|i| {
            std::thread::spawn(move || {
                if i % 5 == 0 {
                    raw(p, b"\xff\xfe nonsense\r\n\r\n").0
                } else {
                    get(p, "/").0
                }
            })
        })
        .collect();
    for (i, h) in burst.into_iter().enumerate() {
        let c = h.join().unwrap();
        if i % 5 == 0 {
            assert!(c == 400 || c == 503, "malformed {i}: {c}");
        } else {
            assert!(c == 200 || c == 503, "request {i}: {c}");
        }
    }
    drop(idle);
    assert_eq!(get(p, "/").0, 200, "still serving after the burst");
    assert!(srv_alive(&srv));

    // Loopback only: the machine's other address refuses the port.
    if let Some(ip) = outward_ip() {
        assert!(
            TcpStream::connect_timeout(&(ip, p).into(), Duration::from_secs(2)).is_err(),
            "reachable on {ip}"
        );
    }
}

fn srv_alive(s: &Server) -> bool {
    Path::new(&format!("/proc/{}", s.run.child.id())).exists()
}

/// This machine's address on its default route, if it has one besides loopback (a UDP
/// `connect` picks it without sending anything).
fn outward_ip() -> Option<std::net::IpAddr> {
    let u = UdpSocket::bind("0.0.0.0:0").ok()?;
    u.connect("192.0.2.1:9").ok()?;
    let ip = u.local_addr().ok()?.ip();
    (!ip.is_loopback() && !ip.is_unspecified()).then_some(ip)
}
