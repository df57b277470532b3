//! `visor serve`: a small static file server for the browser demo, on loopback unless `--host`
//! says otherwise.
//!
//! It serves files from one directory to a browser on the same machine, and nothing else: GET
//! and HEAD only; the request head is bounded ([`MAX_HEAD`]) and must arrive within
//! [`READ_TIMEOUT`]; the path is percent-decoded and then must name a file whose canonical path
//! (symlinks resolved) lies under the root; at most [`MAX_CONNECTIONS`] requests are served at
//! once, and the rest are told 503 at once rather than queued.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use anyhow::{Context, bail};

use crate::args::ServeArgs;

/// The request line and headers together, in bytes.
const MAX_HEAD: usize = 8 * 1024;
/// How long a client may take to send its request head (and to take the response).
const READ_TIMEOUT: Duration = Duration::from_secs(5);
/// Requests served at once.
const MAX_CONNECTIONS: usize = 64;

fn mime(p: &Path) -> &'static str {
    match p.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "wasm" => "application/wasm",
        "json" => "application/json",
        "png" => "image/png",
        "svg" => "image/svg+xml",
        "txt" | "md" => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

/// `%XX` escapes decoded; None for a malformed escape, a NUL, or bytes that are not UTF-8.
fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    let s = String::from_utf8(out).ok()?;
    (!s.contains('\0')).then_some(s)
}

/// Why a request gets no file.
#[derive(Debug, PartialEq)]
enum Refusal {
    BadRequest,
    NotFound,
}

/// Maps a request target to a file under `root` (canonical), refusing anything that climbs out
/// of it: `..` and absolute paths before decoding and after, backslashes, and symlinks that
/// lead outside.
fn resolve(root: &Path, target: &str) -> Result<PathBuf, Refusal> {
    let raw = target.split(['?', '#']).next().unwrap_or("/");
    if !raw.starts_with('/') {
        return Err(Refusal::BadRequest);
    }
    let path = percent_decode(raw).ok_or(Refusal::BadRequest)?;
    if path.contains('\\') {
        return Err(Refusal::BadRequest);
    }
    let rel = Path::new(path.trim_start_matches('/'));
    if rel.components().any(|c| !matches!(c, Component::Normal(_))) {
        return Err(Refusal::NotFound);
    }
    let mut p = root.join(rel);
    if p.is_dir() {
        p = p.join("index.html");
    }
    let real = p.canonicalize().map_err(|_| Refusal::NotFound)?;
    if !real.starts_with(root) || !real.is_file() {
        return Err(Refusal::NotFound);
    }
    Ok(real)
}

/// Reads the request head (up to the blank line); the request line's method and target, or the
/// status to answer with.
fn read_head(s: &TcpStream) -> Result<(String, String), &'static str> {
    let mut reader = BufReader::new(s.take(MAX_HEAD as u64 + 1));
    let mut line = Vec::new();
    let mut total = 0;
    let mut first: Option<String> = None;
    loop {
        line.clear();
        let n = reader
            .read_until(b'\n', &mut line)
            .map_err(|_| "408 Request Timeout")?;
        total += n;
        if total > MAX_HEAD {
            return Err(if first.is_none() {
                "414 URI Too Long"
            } else {
                "431 Request Header Fields Too Large"
            });
        }
        if n == 0 || !line.ends_with(b"\n") {
            // The client closed (or timed out) before the head ended.
            return Err("400 Bad Request");
        }
        if first.is_none() {
            let text = std::str::from_utf8(&line).map_err(|_| "400 Bad Request")?;
            first = Some(text.trim_end().to_string());
        } else if line == b"\r\n" || line == b"\n" {
            break;
        }
    }
    let first = first.unwrap_or_default();
    let mut parts = first.split(' ');
    match (parts.next(), parts.next(), parts.next(), parts.next()) {
        (Some(m), Some(t), Some(v), None) if v.starts_with("HTTP/") && !m.is_empty() => {
            Ok((m.to_string(), t.to_string()))
        }
        _ => Err("400 Bad Request"),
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
    let (method, target) = match read_head(&s) {
        Ok(h) => h,
        Err(status) => {
            reply(&mut s, status, "text/plain", status.as_bytes(), false);
            return;
        }
    };
    let head = method == "HEAD";
    if method != "GET" && !head {
        reply(
            &mut s,
            "405 Method Not Allowed",
            "text/plain",
            b"only GET and HEAD",
            false,
        );
        return;
    }
    match resolve(root, &target) {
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
        Err(Refusal::BadRequest) => {
            reply(&mut s, "400 Bad Request", "text/plain", b"bad path", head)
        }
        Err(Refusal::NotFound) => reply(&mut s, "404 Not Found", "text/plain", b"not found", head),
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
        let (root, busy) = (root.clone(), busy.clone());
        let spawned = std::thread::Builder::new().spawn({
            let busy = busy.clone();
            move || {
                respond(stream, &root);
                busy.fetch_sub(1, Ordering::AcqRel);
            }
        });
        if spawned.is_err() {
            busy.fetch_sub(1, Ordering::AcqRel);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_stay_under_the_root() {
        let d = std::env::temp_dir().join(format!("visor-serve-unit-{}", std::process::id()));
        let root = d.join("root");
        std::fs::create_dir_all(root.join("pkg")).unwrap();
        std::fs::write(root.join("index.html"), "hi").unwrap();
        std::fs::write(root.join("pkg/a.wasm"), "w").unwrap();
        std::fs::write(d.join("secret"), "s").unwrap();
        let root = root.canonicalize().unwrap();
        assert!(resolve(&root, "/").unwrap().ends_with("index.html"));
        assert!(
            resolve(&root, "/pkg/a.wasm?v=1")
                .unwrap()
                .ends_with("a.wasm")
        );
        assert!(resolve(&root, "/pkg/%61.wasm").unwrap().ends_with("a.wasm"));
        for bad in [
            "/../secret",
            "/%2e%2e/secret",
            "/pkg/%2E%2E/%2e%2e/secret",
            "//etc/passwd",
        ] {
            assert_eq!(resolve(&root, bad), Err(Refusal::NotFound), "{bad}");
        }
        for bad in ["/%zz", "/a%00b", "/..%5csecret", "secret", "/%ff"] {
            assert_eq!(resolve(&root, bad), Err(Refusal::BadRequest), "{bad}");
        }
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(d.join("secret"), root.join("link")).unwrap();
            assert_eq!(resolve(&root, "/link"), Err(Refusal::NotFound));
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}
