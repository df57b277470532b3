//! `visor`: the command-line front end. Parses arguments, calls visor-core, prints.

mod args;
mod backend;
mod commands;
mod figures;
mod progress;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = args::Cli::parse();
    if !matches!(
        cli.command,
        args::Command::Serve(_) | args::Command::ServePolicy(_)
    ) {
        end_quietly_on_a_closed_pipe();
    }
    match commands::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // The context chain, each cause once: library errors already spell out their I/O
            // source ("FILE: No such file or directory"), which anyhow's `{:#}` would repeat.
            let mut msg = e.to_string();
            for cause in e.chain().skip(1) {
                let c = cause.to_string();
                if !msg.contains(&c) {
                    msg = format!("{msg}: {c}");
                }
            }
            eprintln!("error: {msg}");
            // Every failure here comes from what the user asked for (a flag, a file, a config):
            // the same code as clap's usage errors.
            ExitCode::from(2)
        }
    }
}

/// Rust ignores SIGPIPE, so `visor inspect dataset F | head` made the next `println!` fail
/// with a broken pipe, and `println!` panics on that. The commands that print restore the
/// default, so a closed pipe ends them quietly, as it ends `cat` or `grep`. The servers keep
/// ignoring it: a client that hangs up must cost one connection (an EPIPE error), never the
/// process.
fn end_quietly_on_a_closed_pipe() {
    #[cfg(unix)]
    // SAFETY: called once at start-up, before any thread is spawned; SIG_DFL is a valid
    // disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}
