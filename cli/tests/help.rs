//! The binary starts and lists its commands. Having an integration test here also makes
//! `cargo test --workspace` build `target/<profile>/visor`, which the cross-crate tests in
//! `tests/` run.

#[test]
fn help_lists_the_commands() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_visor"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for cmd in ["dataset", "inspect"] {
        assert!(text.contains(cmd), "{cmd} missing from --help:\n{text}");
    }
}
