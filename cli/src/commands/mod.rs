//! One module per subcommand.

mod dataset;
mod inspect;

use crate::args::{Cli, Command};

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Dataset(a) => dataset::run(a),
        Command::Inspect(c) => inspect::run(c),
    }
}
