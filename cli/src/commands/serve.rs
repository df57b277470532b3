//! `visor serve`: a small static file server for the browser demo, on loopback only.

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Component, Path, PathBuf};

use anyhow::{Context, bail};

use crate::args::ServeArgs;

fn mime(p: &Path) -> &'static str {
    match p.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "wasm" => "application/wasm",
        "json" => "application/json",
        "png" => "image/png",
        "svg" => "image/svg+xml",
        _ => "application/octet-stream",
    }
}

/// Maps a request path to a file under `root`, refusing anything that climbs out of it.
fn resolve(root: &Path, url: &str) -> Option<PathBuf> {
    let path = url.split(['?', '#']).next().unwrap_or("/");
    let rel = Path::new(path.trim_start_matches('/'));
    if rel.components().any(|c| !matches!(c, Component::Normal(_))) {
        return None;
    }
    let mut p = root.join(rel);
    if p.is_dir() {
        p = p.join("index.html");
    }
    p.is_file().then_some(p)
}

fn respond(mut s: TcpStream, root: &Path) -> std::io::Result<()> {
    let mut line = String::new();
    let mut reader = BufReader::new(s.try_clone()?);
    reader.read_line(&mut line)?;
    // Drain the headers.
    let mut h = String::new();
    while reader.read_line(&mut h)? > 2 {
        h.clear();
    }
    let mut parts = line.split_whitespace();
    let (method, url) = (parts.next().unwrap_or(""), parts.next().unwrap_or("/"));
    let (status, ctype, body) = if method != "GET" && method != "HEAD" {
        ("405 Method Not Allowed", "text/plain", b"only GET".to_vec())
    } else {
        match resolve(root, url) {
            Some(p) => match std::fs::read(&p) {
                Ok(b) => ("200 OK", mime(&p), b),
                Err(_) => (
                    "500 Internal Server Error",
                    "text/plain",
                    b"read error".to_vec(),
                ),
            },
            None => ("404 Not Found", "text/plain", b"not found".to_vec()),
        }
    };
    write!(
        s,
        "HTTP/1.1 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    if method != "HEAD" {
        s.write_all(&body)?;
    }
    s.flush()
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
    let listener =
        TcpListener::bind(("127.0.0.1", a.port)).with_context(|| format!("--port {}", a.port))?;
    let root = a
        .dir
        .canonicalize()
        .with_context(|| format!("--dir {}", a.dir.display()))?;
    println!(
        "serving {} on http://127.0.0.1:{}/ (Ctrl-C to stop)",
        root.display(),
        listener.local_addr()?.port()
    );
    for stream in listener.incoming() {
        let Ok(stream) = stream else { continue };
        let root = root.clone();
        std::thread::spawn(move || {
            let _ = respond(stream, &root);
        });
    }
    Ok(())
}
