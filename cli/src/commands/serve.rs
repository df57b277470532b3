//! `visor serve`: a small static file server for the browser demo, on loopback unless `--host`
//! says otherwise.
//!
//! It serves files from one directory to a browser on the same machine, and nothing else. The
//! request rules (GET and HEAD, a bounded head, paths kept under the root) are
//! `visor_core::http`, where they are fuzzed; here the head must arrive within [`READ_TIMEOUT`],
//! and at most [`MAX_CONNECTIONS`] requests are served at once (the rest are told 503 at once
//! rather than queued).

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use anyhow::{Context, bail};
use visor_core::http::{MAX_HEAD, Refusal, mime, parse_head, resolve};

use crate::args::ServeArgs;

/// How long a client may take to send its request head (and to take the response).
const READ_TIMEOUT: Duration = Duration::from_secs(5);
/// Requests served at once.
const MAX_CONNECTIONS: usize = 64;

/// Reads the request head: up to the blank line, the client closing, the timeout, or one byte
/// past [`MAX_HEAD`]. Whether the read timed out is returned beside the bytes.
fn read_head(s: &mut TcpStream) -> (Vec<u8>, bool) {
    let mut head = Vec::new();
    let mut buf = [0u8; 1024];
    loop {
        match s.read(&mut buf) {
            Ok(0) => return (head, false),
            Ok(n) => {
                head.extend_from_slice(&buf[..n]);
                let tail = head.len().saturating_sub(n + 3);
                if head[tail..].windows(4).any(|w| w == b"\r\n\r\n")
                    || head[tail..].windows(2).any(|w| w == b"\n\n")
                    || head.len() > MAX_HEAD
                {
                    return (head, false);
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(_) => return (head, true),
        }
    }
}

fn reply(s: &mut TcpStream, status: &str, ctype: &str, body: &[u8], head: bool) {
    let _ = write!(
        s,
        "HTTP/1.1 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\nConnection: close\r\n\r\n",
        body.len()
    );
    if !head {
        let _ = s.write_all(body);
    }
    let _ = s.flush();
}

fn respond(mut s: TcpStream, root: &Path) {
    let _ = s.set_read_timeout(Some(READ_TIMEOUT));
    let _ = s.set_write_timeout(Some(READ_TIMEOUT));
    let (head, timed_out) = read_head(&mut s);
    let req = match parse_head(&head) {
        Ok(r) => r,
        Err(Refusal::Incomplete) if timed_out => {
            reply(
                &mut s,
                "408 Request Timeout",
                "text/plain",
                b"408 Request Timeout",
                false,
            );
            return;
        }
        Err(r) => {
            reply(
                &mut s,
                r.status(),
                "text/plain",
                r.status().as_bytes(),
                false,
            );
            return;
        }
    };
    let head = req.method == "HEAD";
    if req.method != "GET" && !head {
        reply(
            &mut s,
            "405 Method Not Allowed",
            "text/plain",
            b"only GET and HEAD",
            false,
        );
        return;
    }
    match resolve(root, &req.target) {
        Ok(p) => match std::fs::read(&p) {
            Ok(b) => reply(&mut s, "200 OK", mime(&p), &b, head),
            Err(_) => reply(
                &mut s,
                "500 Internal Server Error",
                "text/plain",
                b"read error",
                head,
            ),
        },
        Err(r) => reply(
            &mut s,
            r.status(),
            "text/plain",
            r.status().as_bytes(),
            head,
        ),
    }
}

pub fn run(a: ServeArgs) -> anyhow::Result<()> {
    if !a.dir.join("index.html").is_file() {
        bail!(
            "--dir {}: no index.html (run from the repository root, and build the demo with `bash web/build.sh`)",
            a.dir.display()
        );
    }
    if !a.dir.join("pkg").is_dir() {
        bail!(
            "--dir {}: no pkg/ with the wasm build; run `bash web/build.sh` first",
            a.dir.display()
        );
    }
    let listener = TcpListener::bind((a.host.as_str(), a.port))
        .with_context(|| format!("--host {} --port {}", a.host, a.port))?;
    let root = a
        .dir
        .canonicalize()
        .with_context(|| format!("--dir {}", a.dir.display()))?;
    let addr = listener.local_addr()?;
    println!(
        "serving {} on http://{addr}/ (Ctrl-C to stop)",
        root.display()
    );
    if !addr.ip().is_loopback() {
        eprintln!(
            "warning: --host {}: the demo is reachable from other machines",
            a.host
        );
    }
    let root = Arc::new(root);
    let busy = Arc::new(AtomicUsize::new(0));
    for stream in listener.incoming() {
        let Ok(mut stream) = stream else { continue };
        if busy.fetch_add(1, Ordering::AcqRel) >= MAX_CONNECTIONS {
            busy.fetch_sub(1, Ordering::AcqRel);
            let _ = stream.set_write_timeout(Some(Duration::from_millis(200)));
            reply(
                &mut stream,
                "503 Service Unavailable",
                "text/plain",
                b"busy",
                false,
            );
            continue;
        }
        let (root, done) = (root.clone(), busy.clone());
        let spawned = std::thread::Builder::new().spawn(move || {
            respond(stream, &root);
            done.fetch_sub(1, Ordering::AcqRel);
        });
        if spawned.is_err() {
            busy.fetch_sub(1, Ordering::AcqRel);
        }
    }
    Ok(())
}
