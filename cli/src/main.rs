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
