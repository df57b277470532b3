//! One module per subcommand.

mod act;
mod bench;
mod bias;
mod dataset;
mod eval;
mod export;
mod inspect;
mod reproduce;
mod serve;
mod serve_policy;
mod sweep;
mod train;

use crate::args::{Cli, Command};

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Dataset(a) => dataset::run(a),
        Command::Inspect(c) => inspect::run(c),
        Command::Train(a) => train::run(a),
        Command::Act(a) => act::run(a),
        Command::Export(a) => export::run(a),
        Command::ServePolicy(a) => serve_policy::run(a),
        Command::Bench(c) => bench::run(c),
        Command::Eval(a) => eval::run(a),
        Command::Reproduce(a) => reproduce::run(a),
        Command::Serve(a) => serve::run(a),
        Command::Sweep(a) => sweep::run(a),
        Command::Bias(a) => bias::run(a),
    }
}
