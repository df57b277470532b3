#![no_main]
//! `visor serve`'s request rules (visor_core::http): a request head from the network, then its
//! path resolved against a served root that has a secret beside it and a symlink out of it.
use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use visor_core::http::{parse_head, resolve};

static ROOT: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();

fn root() -> &'static (PathBuf, PathBuf) {
    ROOT.get_or_init(|| {
        let d = visor_fuzz::as_file(b"", "unused").parent().unwrap().join("site");
        let root = d.join("root");
        std::fs::create_dir_all(root.join("pkg")).unwrap();
        std::fs::write(root.join("index.html"), "demo").unwrap();
        std::fs::write(root.join("pkg/a.wasm"), "w").unwrap();
        let secret = d.join("secret.txt");
        std::fs::write(&secret, "SECRET").unwrap();
        let _ = std::os::unix::fs::symlink(&secret, root.join("link.txt"));
        (root.canonicalize().unwrap(), secret.canonicalize().unwrap())
    })
}

fuzz_target!(|data: &[u8]| {
    let (root, secret) = root();
    if let Ok(req) = parse_head(data) {
        if let Ok(p) = resolve(root, &req.target) {
            assert!(p.starts_with(root) && p != *secret, "{} escapes", p.display());
        }
    }
});
