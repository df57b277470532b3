//! Command-line arguments (clap derive).

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

#[derive(Parser, Debug)]
#[command(
    name = "visor",
    version,
    about = "Learning-based uncalibrated visual servoing (MN-MD3+BC)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Collect and reorganise an offline dataset (paper §4.1).
    Dataset(DatasetArgs),
    /// Inspect kinematics or a file.
    #[command(subcommand)]
    Inspect(InspectCommand),
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum FormatArg {
    Visor,
    Npz,
}

#[derive(Args, Debug)]
pub struct DatasetArgs {
    /// Arm preset (puma560, wpr1) or a rig file (.json/.toml).
    #[arg(long, default_value = "puma560")]
    pub arm: String,
    /// Output file.
    #[arg(long)]
    pub out: PathBuf,
    /// Episodes to collect.
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Maximum steps per episode.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Largest target offset K of the recombination (1 = the paper's literal recipe).
    #[arg(long)]
    pub offsets: Option<usize>,
    /// Random seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Record features with the camera's noise model.
    #[arg(long)]
    pub noise: bool,
    /// File format.
    #[arg(long, value_enum, default_value = "visor")]
    pub format: FormatArg,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Subcommand, Debug)]
pub enum InspectCommand {
    /// Forward kinematics and projection at a joint vector.
    Fk(FkArgs),
    /// Summary of a dataset file (.visor or .npz).
    Dataset {
        file: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Args, Debug)]
pub struct FkArgs {
    /// Arm preset or rig file.
    #[arg(long, default_value = "puma560")]
    pub arm: String,
    /// Controlled joints (rad), comma-separated.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub q: Vec<f64>,
    /// Accepted for symmetry with other commands; the output is always JSON.
    #[arg(long)]
    pub json: bool,
}
