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
    /// Train MN-MD3+BC or TD3+BC offline on a dataset.
    Train(TrainArgs),
    /// Run a policy on one state and print the action as JSON.
    Act(ActArgs),
    /// Export a policy for other runtimes: ONNX (normalisation, MLP and action bound in one graph).
    Export(ExportArgs),
    /// Serve a policy to a control loop: state -> action over TCP, line-delimited JSON.
    ServePolicy(ServePolicyArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Evaluate controllers on the paper's experiments: tables, results.json, CSV and figures.
    Eval(EvalArgs),
    /// Serve the browser demo (web/) on 127.0.0.1.
    Serve(ServeArgs),
    /// The whole paper on embedded defaults: datasets, training over seeds, every experiment,
    /// and a report with our tables beside the paper's.
    Reproduce(ReproduceArgs),
    /// Train and evaluate a grid of configurations over seeds; rank them with 95% intervals.
    Sweep(SweepArgs),
    /// The paper's critic claim measured: estimation bias of M critics (mean or min target)
    /// against the policy's true return, over training.
    Bias(BiasArgs),
}

#[derive(Args, Debug)]
pub struct BiasArgs {
    /// Output directory: bias.md, bias.json, bias.svg/png.
    #[arg(long, default_value = "report/bias")]
    pub out: PathBuf,
    /// A smoke-test size (seconds) instead of the study (minutes).
    #[arg(long)]
    pub quick: bool,
    /// Training steps per setting (default 40,000; quick 600).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Training seeds per setting (default 3; quick 2).
    #[arg(long)]
    pub seeds: Option<usize>,
    #[command(flatten)]
    pub kernels: KernelArgs,
}

#[derive(Args, Debug)]
pub struct SweepArgs {
    /// Grid file (TOML or JSON): arm, experiments, seeds, base `dataset`/`train` settings and a
    /// `[grid]` of dotted keys (e.g. "train.bc.lambda") with the values to try.
    #[arg(required_unless_present = "job")]
    pub grid: Option<PathBuf>,
    /// Sweep directory: sweep.md, sweep.json, policies/, jobs/. Jobs already there are skipped.
    #[arg(long, required_unless_present = "list_jobs")]
    pub out: Option<PathBuf>,
    /// Trainings run at once on this machine (default: one per core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Print the JSON report instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Where the jobs run: this machine's cores, or an existing Ray cluster (one task per
    /// (point, seed) job, through cluster/ray_sweep.py; needs python3 with `ray`).
    #[arg(long, value_enum, default_value = "local")]
    pub on: SweepOn,
    /// Ray cluster address HOST:PORT (default: RAY_ADDRESS, else the cluster `ray start` left).
    #[arg(long)]
    pub address: Option<String>,
    /// Ray: upload this binary to the nodes with the job's runtime environment (otherwise every
    /// node runs this binary's path).
    #[arg(long)]
    pub ship: bool,
    /// Python interpreter with `ray` installed, for `--on ray`.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Run exactly job N of the grid (point N / seeds, seed N % seeds) and write only its files:
    /// for job arrays (SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX). Deterministic; safe to rerun.
    #[arg(long, conflicts_with_all = ["job", "list_jobs", "emit"])]
    pub index: Option<usize>,
    /// Run the one job in this file (an entry of --list-jobs; what cluster tasks run).
    #[arg(long, conflicts_with_all = ["list_jobs", "emit"])]
    pub job: Option<PathBuf>,
    /// Print every job of the grid as JSON, marked done where --out already holds it.
    #[arg(long)]
    pub list_jobs: bool,
    /// Write a job-array script for a batch scheduler into --out (`sweep.slurm`).
    #[arg(long, value_enum)]
    pub emit: Option<EmitArg>,
    /// CPU threads of each job's backend (1 or 2) with --index, --job and --on ray (there, also
    /// the CPUs each task asks of Ray).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Tensor backend of each job with --index, --job and --on ray (gpu: each Ray task asks
    /// for a GPU). The local runner trains on the CPU.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: BackendArg,
    /// CPU kernels of every job: the best each machine has (auto), or a lower level that every
    /// node must have (checked where the job runs). A job's policy is the same file again only
    /// on the same kernels, so a named level makes a mixed cluster's jobs rerunnable anywhere;
    /// sweep.md says which kernels the jobs trained on.
    #[arg(long, value_enum, default_value = "auto")]
    pub simd: SimdArg,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SweepOn {
    Local,
    Ray,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum EmitArg {
    /// A Slurm job array: one array task per job, `visor sweep --index $SLURM_ARRAY_TASK_ID`.
    Slurm,
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Policy files (repeat for several training seeds); grouped by their algorithm.
    #[arg(long = "policy")]
    pub policies: Vec<PathBuf>,
    /// Controllers to compare: mnmd3bc, td3bc, mfac (Table 3), mfac-tuned (scaled features,
    /// ρ and λ grid-searched on the lissajous tuning path), ibvs, zero.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "mnmd3bc,td3bc,mfac,mfac-tuned,ibvs"
    )]
    pub controllers: Vec<String>,
    /// Experiments: spiral, circle, static, static-random, tracking-linear, tracking-complex,
    /// csv:FILE (comma-separated or repeated).
    #[arg(long = "experiment", value_delimiter = ',', required = true)]
    pub experiments: Vec<String>,
    /// Arm preset or rig file (default: the policies' rig; puma560 without policies).
    #[arg(long)]
    pub arm: Option<String>,
    /// Noise seeds per policy for the noisy experiments.
    #[arg(long, default_value_t = 3)]
    pub seeds: usize,
    /// The depth camera's noise: as each experiment has it (on for tracking-linear and
    /// tracking-complex, off elsewhere), or on or off for every experiment.
    #[arg(long, value_enum, default_value_t = NoiseArg::Experiment)]
    pub noise: NoiseArg,
    /// Seed of the random targets (static-random, and static on rigs without Table 5): pick
    /// another than the default 0 to evaluate on targets the reported tables do not use.
    #[arg(long, default_value_t = 0)]
    pub targets_seed: u64,
    /// Output directory (results.json, results.csv, figures/).
    #[arg(long)]
    pub out: PathBuf,
    /// Print the results as JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `visor eval --noise`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum NoiseArg {
    Experiment,
    On,
    Off,
}

#[derive(Args, Debug)]
pub struct ReproduceArgs {
    /// Tiny settings (about a minute) instead of the full run (about ten minutes).
    #[arg(long)]
    pub quick: bool,
    /// Report directory.
    #[arg(long, default_value = "report")]
    pub out: PathBuf,
    /// Training seeds per algorithm (default: 5 full, 2 quick).
    #[arg(long)]
    pub seeds: Option<usize>,
    /// Gradient steps per policy (default: 1e5 full, 12,000 quick).
    #[arg(long)]
    pub steps: Option<u64>,
    #[command(flatten)]
    pub kernels: KernelArgs,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum AlgoArg {
    Mnmd3bc,
    Td3bc,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum BackendArg {
    Cpu,
    Gpu,
    /// A hardware GPU when one exists (software adapters such as lavapipe are slower than the
    /// CPU backend and are not picked), else the CPU.
    Auto,
}

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Tensor backend.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: BackendArg,
    /// Dataset file (.visor or .npz) from `visor dataset`.
    #[arg(long)]
    pub dataset: PathBuf,
    #[arg(long, value_enum)]
    pub algo: Option<AlgoArg>,
    /// Number of critics M.
    #[arg(long)]
    pub critics: Option<usize>,
    /// Gradient steps.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Minibatch size.
    #[arg(long)]
    pub batch: Option<usize>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Training config file (JSON or TOML); flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Independent agents (seeds seed..seed+K-1): stacked into one pass on the GPU, lone runs
    /// side by side on the CPU's cores (the same policies either way).
    #[arg(long, default_value_t = 1)]
    pub agents: usize,
    /// Output policy file (with K > 1 agents: NAME-k.safetensors for each k).
    #[arg(long)]
    pub out: PathBuf,
    /// Write a full checkpoint every N steps to --checkpoint.
    #[arg(long, default_value_t = 0)]
    pub checkpoint_every: u64,
    /// Checkpoint file (default: the --out path with `.ckpt.safetensors`).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Resume from a full checkpoint; the run ends with the weights an uninterrupted run would.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// CSV log of the losses (default: the --out path with `.losses.csv`).
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Read losses back every N steps.
    #[arg(long, default_value_t = 1000)]
    pub log_every: u64,
    /// CPU backend threads: 1 or 2 (default: 2 where there are two cores). The same bits either
    /// way.
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub kernels: KernelArgs,
}

#[derive(Args, Debug)]
pub struct ActArgs {
    /// Policy file from `visor train`.
    #[arg(long)]
    pub policy: PathBuf,
    /// State u,v,d,u*,v*,d*,q1,...,qn.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub state: Vec<f64>,
}

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Training throughput: steps/s and GFLOP/s per configuration.
    Train(BenchTrainArgs),
    /// One busy process for `bench train --contend`: spins until killed.
    #[command(hide = true)]
    Spin,
}

#[derive(Args, Debug)]
pub struct BenchTrainArgs {
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: BackendArg,
    #[arg(long, value_delimiter = ',', default_value = "8,256")]
    pub batch: Vec<usize>,
    #[arg(long, value_delimiter = ',', default_value = "2,3")]
    pub critics: Vec<usize>,
    #[arg(long, value_delimiter = ',', default_value = "1")]
    pub agents: Vec<usize>,
    /// Timed steps per configuration (after 10% warm-up).
    #[arg(long, default_value_t = 2000)]
    pub steps: u64,
    /// CPU backend threads, one row each (default: 2 where there are two cores).
    #[arg(long, value_delimiter = ',')]
    pub threads: Option<Vec<usize>>,
    /// Run with N busy processes of the benchmark's own on the machine (each spins on one
    /// core), so that a busy machine is measured the same way everywhere.
    #[arg(long, default_value_t = 0)]
    pub contend: usize,
    /// Time the thread counts of `--threads` side by side in one process instead: N rounds,
    /// each giving every count one turn of `--steps`/N steps in an order that alternates, and
    /// each count's rate over the first count's, round by round (the way to compare thread
    /// counts on a noisy or busy host). Trainer rows only: no `--agents` cohort rows.
    #[arg(long, value_name = "N")]
    pub turns: Option<usize>,
    /// CPU kernels: the best this CPU has (auto), or a lower level, to time the path that a
    /// machine without AVX-512 (avx2) or without x86 SIMD (scalar) runs.
    #[arg(long, value_enum, default_value = "auto")]
    pub simd: SimdArg,
    /// Then run every configuration's steps again with each backend op timed, and print where
    /// a step's time goes: op by op and shape by shape, with each product's GFLOP/s (the GPU
    /// waits for every op, so its times are latencies). Trainer rows only; not with --turns.
    #[arg(long)]
    pub profile: bool,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `--simd` for the commands that train on the CPU.
#[derive(Args, Debug)]
pub struct KernelArgs {
    /// CPU kernels: the best this CPU has (auto), or a lower level. A run's bits depend on
    /// them (README: "The SIMD level is part of a run"): avx2 or scalar sums every product in
    /// the order a machine with only that level does.
    #[arg(long, value_enum, default_value = "auto")]
    pub simd: SimdArg,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum SimdArg {
    Auto,
    Avx512,
    Avx2,
    Scalar,
}

impl SimdArg {
    /// The value as `--simd` spells it, to hand on to another visor process.
    pub fn name(self) -> &'static str {
        match self {
            SimdArg::Auto => "auto",
            SimdArg::Avx512 => "avx512",
            SimdArg::Avx2 => "avx2",
            SimdArg::Scalar => "scalar",
        }
    }
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum RecombineArg {
    Exact,
    Literal,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum FormatArg {
    Visor,
    Npz,
}

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct DatasetArgs {
    #[command(subcommand)]
    pub command: Option<DatasetCommand>,
    /// Arm preset (puma560, wpr1), a rig file (.json/.toml) or a .urdf.
    #[arg(long, default_value = "puma560")]
    pub arm: String,
    /// Output file (required).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Episodes to collect.
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Maximum steps per episode.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Largest target offset K of the recombination (1 = the paper's literal recipe).
    #[arg(long)]
    pub offsets: Option<usize>,
    /// Reorganisation recipe: `exact` (default: the literal transitions plus exact pairs within
    /// the action bound and hold transitions) or `literal` (the paper's eq. 16-17 alone).
    #[arg(long, value_enum, default_value = "exact")]
    pub recombine: RecombineArg,
    /// Exact recombination window J (recorded steps; with --recombine exact).
    #[arg(long)]
    pub exact_window: Option<usize>,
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

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The policy file (.safetensors from `visor train`) to export as ONNX.
    #[arg(long)]
    pub onnx: PathBuf,
    /// Output .onnx file.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct ServePolicyArgs {
    /// The policy file (.safetensors from `visor train`).
    pub policy: PathBuf,
    /// TCP port (0: any free one; the address is printed on the first line).
    #[arg(long, default_value_t = 7878)]
    pub port: u16,
    /// Address to bind; anything but loopback exposes the policy to the network.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// Most clients served at once; further ones get an error line and are closed.
    #[arg(long, default_value_t = 64)]
    pub max_clients: usize,
    /// Serve visor's learned controller, one per connection (the step guard and static-target
    /// aids, which remember the episode, and the step limits), as `visor eval` runs it; without
    /// it, the bare stateless policy, as `visor act`.
    #[arg(long)]
    pub controller: bool,
}

#[derive(Subcommand, Debug)]
pub enum DatasetCommand {
    /// Turn episodes recorded on a robot (rows of `episode, t, q1..qn, u, v, depth`, CSV or
    /// .npz) into a dataset, recombined as simulated ones are.
    Import(ImportArgs),
}

#[derive(Args, Debug)]
pub struct ImportArgs {
    /// The recording: a .csv (header optional; u, v, depth empty or `nan` where the feature was
    /// lost) or an .npz holding a 2-D float array `rows` with the same columns.
    pub file: PathBuf,
    /// The rig the data were recorded on: preset, rig file or .urdf (q are its controlled
    /// joints, in rad, or m for prismatic joints).
    #[arg(long, visible_alias = "arm")]
    pub rig: String,
    /// Output dataset file.
    #[arg(long)]
    pub out: PathBuf,
    /// An episode that lost the feature: `discard` it whole (as collection does) or `split` it
    /// into its visible runs.
    #[arg(long, value_enum, default_value = "discard")]
    pub feature_loss: FeatureLossArg,
    /// Reorganisation recipe, as for `visor dataset`.
    #[arg(long, value_enum, default_value = "exact")]
    pub recombine: RecombineArg,
    /// Largest target offset K of the recombination.
    #[arg(long)]
    pub offsets: Option<usize>,
    /// Exact recombination window J (recorded steps; with --recombine exact).
    #[arg(long)]
    pub exact_window: Option<usize>,
    /// Per-joint action bound (rad): recorded steps beyond it cut the episode.
    #[arg(long)]
    pub action_bound: Option<f64>,
    /// File format.
    #[arg(long, value_enum, default_value = "visor")]
    pub format: FormatArg,
    /// Print the summary and the import report as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum FeatureLossArg {
    Discard,
    Split,
}

#[derive(Subcommand, Debug)]
pub enum InspectCommand {
    /// Forward kinematics and projection at a joint vector.
    Fk(FkArgs),
    /// The resolved rig as JSON: a preset, a rig file or a URDF with the camera and workspace
    /// it gets (save it and edit it to place your own camera).
    Rig {
        /// Arm preset, rig file or .urdf.
        #[arg(long, default_value = "puma560")]
        arm: String,
    },
    /// An experiment's episodes as JSON (start joints, per-step target features and points, the
    /// convergence threshold): to run the same targets on a real robot or another simulator.
    Episodes {
        /// Arm preset, rig file or .urdf.
        #[arg(long, default_value = "puma560")]
        arm: String,
        /// Experiment (as for `visor eval`).
        #[arg(long)]
        experiment: String,
        /// Seed of the random targets.
        #[arg(long, default_value_t = 0)]
        targets_seed: u64,
    },
    /// What a policy file holds (algorithm, rig, input map, tensors for loading it elsewhere)
    /// and how it does as a one-step inverse model on its rig beside calibrated IBVS.
    Policy {
        /// A policy file (.safetensors) written by `visor train` or `visor reproduce`.
        file: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Cases per distance bin of the one-step test (0 skips it).
        #[arg(long, default_value_t = visor_core::eval::diagnose::ONE_STEP_CASES)]
        cases: usize,
        /// Seed of the one-step test's cases (the default gives `visor reproduce`'s report
        /// figures).
        #[arg(long, default_value_t = visor_core::eval::diagnose::ONE_STEP_SEED)]
        seed: u64,
    },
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
    /// Arm preset, rig file or .urdf.
    #[arg(long, default_value = "puma560")]
    pub arm: String,
    /// Controlled joints (rad), comma-separated (default: the home pose).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub q: Vec<f64>,
    /// Accepted for symmetry with other commands; the output is always JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Port (0: any free one; the address is printed).
    #[arg(long, default_value_t = 8080)]
    pub port: u16,
    /// Address to listen on: loopback by default; another address makes the demo reachable
    /// from other machines.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// Directory to serve (the built demo).
    #[arg(long, default_value = "web")]
    pub dir: PathBuf,
}
