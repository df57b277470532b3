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
            eprintln!("error: {e:#}");
            // Every failure here comes from what the user asked for (a flag, a file, a config):
            // the same code as clap's usage errors.
            ExitCode::from(2)
        }
    }
}
