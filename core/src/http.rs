//! The request rules of `visor serve` (the demo's static file server), as pure functions over
//! bytes so that they are fuzzed like every other reader of outside input; the binary owns the
//! sockets.
//!
//! GET and HEAD only; the request head is bounded ([`MAX_HEAD`]); the path is percent-decoded
//! and then must name a file whose canonical path (symlinks resolved) lies under the root.

use std::path::{Component, Path, PathBuf};

/// The request line and headers together, in bytes.
pub const MAX_HEAD: usize = 8 * 1024;

/// A parsed request line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Request {
    pub method: String,
    pub target: String,
}

/// Why a request gets no file: the status line to answer with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    BadRequest,
    NotFound,
    UriTooLong,
    HeadersTooLarge,
    Incomplete,
}

impl Refusal {
    pub fn status(self) -> &'static str {
        match self {
            Refusal::BadRequest | Refusal::Incomplete => "400 Bad Request",
            Refusal::NotFound => "404 Not Found",
            Refusal::UriTooLong => "414 URI Too Long",
            Refusal::HeadersTooLarge => "431 Request Header Fields Too Large",
        }
    }
}

/// Parses a request head: everything a client sent up to (and including) the blank line, or
/// what it sent before it stopped. More than [`MAX_HEAD`] bytes is refused (414 when the
/// request line alone is that long, else 431); a head without its blank line is
/// [`Refusal::Incomplete`].
pub fn parse_head(head: &[u8]) -> Result<Request, Refusal> {
    let first_end = head.iter().position(|&b| b == b'\n');
    if first_end.is_none_or(|e| e >= MAX_HEAD) && head.len() > MAX_HEAD {
        return Err(Refusal::UriTooLong);
    }
    let end = head.windows(2).position(|w| w == b"\n\n");
    let end_crlf = head.windows(4).position(|w| w == b"\r\n\r\n");
    let blank = match (end, end_crlf) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    };
    if blank.is_none_or(|b| b > MAX_HEAD) {
        return Err(if head.len() > MAX_HEAD {
            Refusal::HeadersTooLarge
        } else {
            Refusal::Incomplete
        });
    }
    let line = &head[..first_end.expect("a blank line implies a first line")];
    let line = std::str::from_utf8(line).map_err(|_| Refusal::BadRequest)?;
    let mut parts = line.trim_end_matches('\r').split(' ');
    match (parts.next(), parts.next(), parts.next(), parts.next()) {
        (Some(m), Some(t), Some(v), None)
            if v.starts_with("HTTP/")
                && !m.is_empty()
                && m.bytes().all(|b| b.is_ascii_uppercase()) =>
        {
            Ok(Request {
                method: m.to_string(),
                target: t.to_string(),
            })
        }
        _ => Err(Refusal::BadRequest),
    }
}

/// `%XX` escapes decoded; None for a malformed escape, a NUL, or bytes that are not UTF-8.
pub fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            if !hex.bytes().all(|c| c.is_ascii_hexdigit()) {
                return None;
            }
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

/// Maps a request target to a file under `root` (canonical), refusing anything that climbs out
/// of it: `..` and absolute paths after decoding, backslashes, and symlinks that lead outside.
pub fn resolve(root: &Path, target: &str) -> Result<PathBuf, Refusal> {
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

/// The Content-Type of a served file.
pub fn mime(p: &Path) -> &'static str {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heads_parse_or_are_refused_with_the_right_status() {
        let ok = parse_head(b"GET /pkg/a.wasm HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
        assert_eq!(
            (ok.method.as_str(), ok.target.as_str()),
            ("GET", "/pkg/a.wasm")
        );
        assert_eq!(parse_head(b"GET / HTTP/1.1\r\n"), Err(Refusal::Incomplete));
        assert_eq!(parse_head(b"GET /\r\n\r\n"), Err(Refusal::BadRequest));
        assert_eq!(
            parse_head(b"\x16\x03\x01 x\r\n\r\n"),
            Err(Refusal::BadRequest)
        );
        let long = format!("GET /{} HTTP/1.1\r\n\r\n", "a".repeat(MAX_HEAD));
        assert_eq!(parse_head(long.as_bytes()), Err(Refusal::UriTooLong));
        let mut many = b"GET / HTTP/1.1\r\n".to_vec();
        many.extend(b"X: y\r\n".repeat(2000));
        assert_eq!(parse_head(&many), Err(Refusal::HeadersTooLarge));
    }

    #[test]
    fn paths_stay_under_the_root() {
        let d = std::env::temp_dir().join(format!("visor-http-unit-{}", std::process::id()));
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
        for bad in ["/%zz", "/a%00b", "/..%5csecret", "secret", "/%ff", "/%+1"] {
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
