//! `visor bench train`: training throughput on this machine.

use std::time::{Duration, Instant};

use serde::Serialize;
use visor_core::Rig;
use visor_core::algo::run::Training;
use visor_core::algo::side_by_side::{self, Entrant, Spread, Turns};
use visor_core::algo::{Cohort, TrainConfig, Trainer};
use visor_core::dataset::{self, CollectConfig, Dataset, RecombineConfig};
use visor_core::env::EnvConfig;
use visor_core::tensor::{
    Backend, Cpu, Profiled, Simd, SplitStats, StepProfile, peak_gflops, stream_gbps,
};

use crate::args::{BackendArg, BenchCommand, BenchTrainArgs, SimdArg};
use crate::backend::{Chosen, choose};

#[derive(Serialize)]
struct Row {
    backend: String,
    /// The CPU kernels' instruction set (`--simd`; none on the GPU).
    simd: Option<&'static str>,
    /// Busy processes beside the benchmark (`--contend`).
    contend: usize,
    batch: usize,
    critics: usize,
    agents: usize,
    steps_per_s: f64,
    steps_per_s_aggregate: f64,
    mflop_per_step: f64,
    gflops: f64,
    /// The measured FMA peak of the threads this row used (CPU only), and gflops / peak.
    peak_gflops: Option<f64>,
    of_peak: Option<f64>,
    /// The traffic model of one step (`Trainer::bytes_per_step`) and what it comes to at the
    /// measured rate, against the measured triad bandwidth of the same threads (CPU only).
    mb_per_step: f64,
    model_gbps: f64,
    stream_gbps: Option<f64>,
    of_stream: Option<f64>,
    /// CPU, K > 1 agents as a cohort (`visor train`'s way): how many stacks it ran as.
    cohort_stacks: Option<usize>,
    /// CPU, 2 threads: what the split did in the timed steps (runs handed over and taken back
    /// from a late worker, runs done solo, runs handed to a worker that parks when idle: each
    /// because that measured faster).
    split: Option<SplitStats>,
    /// `--turns`: this row was timed in turns beside the other thread counts' rows.
    side_by_side: Option<SideRow>,
    /// `--profile`: where a step's time went, op by op, in a second run of as many steps.
    profile: Option<StepProfile>,
}

/// A row timed side by side (`--turns`), against the first thread count of `--threads`.
#[derive(Serialize)]
struct SideRow {
    rounds: usize,
    steps_per_turn: u64,
    /// The thread count the ratios are over.
    vs_threads: usize,
    /// This row's steps/s over that count's, over all turns.
    ratio: f64,
    /// The same in each round: the paired figure whose spread says how far `ratio` can be
    /// trusted on this host.
    round_ratio: Spread,
}

/// What one timed configuration gives: `sps` steps/s of `agents` agents whose step takes
/// `flops` and moves `bytes` under the traffic model.
struct Measured {
    backend: String,
    agents: usize,
    batch: usize,
    critics: usize,
    sps: f64,
    flops: f64,
    bytes: f64,
}

impl Measured {
    /// What `tr` gives at `sps` steps/s on the backend named `backend`.
    fn of<B: Backend>(tr: &Trainer<B>, backend: String, sps: f64) -> Measured {
        Measured {
            backend,
            agents: tr.agents,
            batch: tr.cfg.batch,
            critics: tr.cfg.critics,
            sps,
            flops: tr.flops_per_step(),
            bytes: tr.bytes_per_step(),
        }
    }
}

/// The measured FMA peak and triad bandwidth of `threads` CPU threads, for a row's fractions.
fn cpu_gauges(simd: Simd, threads: usize) -> (f64, f64) {
    let peak = peak_gflops(simd, threads, Duration::from_millis(300));
    (peak, stream_gbps(threads, Duration::from_millis(300)))
}

/// What the two-thread split has done so far (none on one thread).
fn split_of(be: &Cpu) -> Option<SplitStats> {
    (be.threads() == 2).then(|| be.split_stats())
}

impl Row {
    fn new(m: Measured, contend: usize) -> Row {
        Row {
            backend: m.backend,
            simd: None,
            contend,
            batch: m.batch,
            critics: m.critics,
            agents: m.agents,
            steps_per_s: m.sps,
            steps_per_s_aggregate: m.sps * m.agents as f64,
            mflop_per_step: m.flops / 1e6,
            gflops: m.flops * m.sps / 1e9,
            peak_gflops: None,
            of_peak: None,
            mb_per_step: m.bytes / 1e6,
            model_gbps: m.bytes * m.sps / 1e9,
            stream_gbps: None,
            of_stream: None,
            cohort_stacks: None,
            split: None,
            side_by_side: None,
            profile: None,
        }
    }

    /// The CPU figures of the threads this row used: their FMA peak and triad bandwidth.
    fn on_cpu(self, simd: Simd, peak: f64, bw: f64) -> Row {
        Row {
            simd: Some(simd.name()),
            peak_gflops: Some(peak),
            of_peak: Some(self.gflops / peak),
            stream_gbps: Some(bw),
            of_stream: Some(self.model_gbps / bw),
            ..self
        }
    }
}

/// Every (agents, batch, critics) the flags ask for, with its training config.
fn configs(a: &BenchTrainArgs) -> Vec<(usize, TrainConfig)> {
    let mut out = Vec::new();
    for &agents in &a.agents {
        for &batch in &a.batch {
            for &critics in &a.critics {
                let cfg = TrainConfig {
                    batch,
                    critics,
                    steps: u64::MAX,
                    ..TrainConfig::default()
                };
                out.push((agents, cfg));
            }
        }
    }
    out
}

pub fn run(c: BenchCommand) -> anyhow::Result<()> {
    match c {
        BenchCommand::Train(a) => train(a),
        BenchCommand::Spin => spin(),
    }
}

/// The busy process of `--contend`: a core's worth of integer work, forever.
fn spin() -> anyhow::Result<()> {
    let mut x = 1u64;
    loop {
        x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
    }
}

/// `--contend N`: N spinning copies of this binary, killed when dropped (also on an error).
struct Contenders(Vec<std::process::Child>);

impl Contenders {
    fn start(n: usize) -> anyhow::Result<Self> {
        let exe = std::env::current_exe()?;
        let mut c = Contenders(Vec::new());
        for _ in 0..n {
            c.0.push(
                std::process::Command::new(&exe)
                    .args(["bench", "spin"])
                    .stdin(std::process::Stdio::null())
                    .stdout(std::process::Stdio::null())
                    .spawn()
                    .map_err(|e| anyhow::anyhow!("--contend: starting a busy process: {e}"))?,
            );
        }
        if n > 0 {
            eprintln!("bench: {n} busy processes of its own are running beside the benchmark");
            // Let the scheduler place them before anything is timed.
            std::thread::sleep(Duration::from_millis(200));
        }
        Ok(c)
    }
}

impl Drop for Contenders {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn train(a: BenchTrainArgs) -> anyhow::Result<()> {
    let simd = crate::backend::cpu_simd(a.simd)?;
    let gpu_refused =
        || anyhow::anyhow!("--simd chooses the CPU's kernels; the benchmark runs on the GPU here");
    // Refused before a GPU is even opened where the flags alone say so.
    if a.backend == BackendArg::Gpu && a.simd != SimdArg::Auto {
        return Err(gpu_refused());
    }
    if let Some((threads, turns)) = turn_plan(&a)? {
        let _contenders = Contenders::start(a.contend)?;
        let rows = side_by_side_on(&threads, turns, simd, &a, &bench_dataset()?)?;
        return print_rows(&rows, a.json);
    }
    let chosen = choose(a.backend)?;
    if matches!(chosen, Chosen::Gpu(_)) && a.simd != SimdArg::Auto {
        return Err(gpu_refused());
    }
    let _contenders = Contenders::start(a.contend)?;
    let ds = bench_dataset()?;
    let rows = match chosen {
        Chosen::Cpu => {
            let threads = match &a.threads {
                Some(t) => t.clone(),
                None => vec![crate::backend::cpu_threads(None)?],
            };
            let mut rows = Vec::new();
            for &t in &threads {
                let t = crate::backend::cpu_threads(Some(t))?;
                let mut be = Cpu::with_threads(t).with_simd(simd);
                let (peak, bw) = cpu_gauges(be.simd(), t);
                let mut measured = train_on(&mut be, &a, &ds, split_of)?;
                if a.profile {
                    with_profiles(&mut measured, profile_on(&mut Profiled::new(be), &a, &ds)?);
                }
                measured.extend(cohorts_on(t, simd, &a, &ds)?);
                rows.extend(measured.into_iter().map(|r| r.on_cpu(simd, peak, bw)));
            }
            rows
        }
        Chosen::Gpu(mut g) => {
            let mut rows = train_on(&mut g, &a, &ds, |_| None)?;
            if a.profile {
                with_profiles(&mut rows, profile_on(&mut Profiled::new(g), &a, &ds)?);
            }
            rows
        }
    };
    print_rows(&rows, a.json)
}

/// `--turns N`: the thread counts to time side by side and the turns, checked before anything
/// is started. `--backend auto` means the CPU here: only its thread counts can take turns.
fn turn_plan(a: &BenchTrainArgs) -> anyhow::Result<Option<(Vec<usize>, Turns)>> {
    let Some(n) = a.turns else {
        return Ok(None);
    };
    if a.backend == BackendArg::Gpu {
        anyhow::bail!("--turns times CPU thread counts side by side; --backend gpu has none");
    }
    if a.profile {
        anyhow::bail!(
            "--profile times a run of its own after each configuration's; it does not take turns: drop --turns or --profile"
        );
    }
    let threads = match &a.threads {
        Some(t) if t.len() >= 2 => t
            .iter()
            .map(|&t| crate::backend::cpu_threads(Some(t)))
            .collect::<anyhow::Result<Vec<_>>>()?,
        _ => anyhow::bail!(
            "--turns {n}: give --threads two or more counts to time side by side, e.g. --threads 1,2"
        ),
    };
    if n == 0 || a.steps < n as u64 {
        anyhow::bail!(
            "--turns {n}: takes 1 to --steps ({}) rounds, each a turn of --steps/N steps",
            a.steps
        );
    }
    let turns = Turns {
        rounds: n,
        steps: a.steps / n as u64,
    };
    Ok(Some((threads, turns)))
}

/// `--turns`: for each configuration, one trainer per thread count, warmed up, then timed in
/// turns (`side_by_side`); each row's ratios are over the first count's.
fn side_by_side_on(
    threads: &[usize],
    turns: Turns,
    simd: Simd,
    a: &BenchTrainArgs,
    ds: &Dataset,
) -> anyhow::Result<Vec<Row>> {
    let gauges: Vec<(f64, f64)> = threads.iter().map(|&t| cpu_gauges(simd, t)).collect();
    let mut rows = Vec::new();
    for (agents, cfg) in configs(a) {
        let (batch, critics) = (cfg.batch, cfg.critics);
        let mut es = Vec::new();
        for &t in threads {
            let mut be = Cpu::with_threads(t).with_simd(simd);
            let mut trainer = Trainer::new(&mut be, cfg.clone(), agents, &ds.transitions, 0.05)?;
            trainer.train_to(&mut be, (a.steps / 10).max(1));
            es.push(Entrant { be, trainer });
        }
        let before: Vec<_> = es.iter().map(|e| split_of(&e.be)).collect();
        let m = side_by_side::side_by_side(&mut es, turns).map_err(|e| {
            anyhow::anyhow!("benchmark agents {agents} batch {batch} critics {critics}: {e}")
        })?;
        for (i, e) in es.iter().enumerate() {
            let measured = Measured::of(&e.trainer, e.be.name(), m.steps_per_s(i));
            let (peak, bw) = gauges[i];
            rows.push(Row {
                split: split_of(&e.be).zip(before[i]).map(|(a, b)| a.since(b)),
                side_by_side: Some(SideRow {
                    rounds: turns.rounds,
                    steps_per_turn: turns.steps,
                    vs_threads: threads[0],
                    ratio: m.ratio(i, 0),
                    round_ratio: m.spread(i, 0),
                }),
                ..Row::new(measured, a.contend).on_cpu(simd, peak, bw)
            });
        }
    }
    Ok(rows)
}

/// The benchmark's dataset: a small one, so that it builds in a moment.
fn bench_dataset() -> anyhow::Result<Dataset> {
    let rig = Rig::preset("puma560")?;
    let collect = CollectConfig::walks(4, 500);
    Ok(dataset::build(
        &rig,
        &EnvConfig::default(),
        &collect,
        &RecombineConfig::default(),
        |_, _| {},
    )?)
}

/// Every K > 1 of `--agents` as `visor train` trains it on the CPU: a cohort of lone runs on
/// `threads` cores.
fn cohorts_on(
    threads: usize,
    simd: Simd,
    a: &BenchTrainArgs,
    ds: &Dataset,
) -> anyhow::Result<Vec<Row>> {
    let mut rows = Vec::new();
    for (agents, cfg) in configs(a).into_iter().filter(|(k, _)| *k > 1) {
        let (batch, critics) = (cfg.batch, cfg.critics);
        let mut c =
            Cohort::new(cfg, agents, threads, ds.transitions.clone(), 0.05)?.with_simd(simd);
        let warm = (a.steps / 10).max(1);
        c.train_to(warm);
        let t0 = Instant::now();
        c.train_to(warm + a.steps);
        let sps = a.steps as f64 / t0.elapsed().as_secs_f64();
        let m = Measured {
            backend: format!("cpu cohort ({} thr)", c.threads()),
            agents,
            batch,
            critics,
            sps,
            flops: c.flops_per_step(),
            bytes: c.bytes_per_step(),
        };
        rows.push(Row {
            cohort_stacks: Some(c.stacks().len()),
            ..Row::new(m, a.contend)
        });
    }
    Ok(rows)
}

fn train_on<B: Backend>(
    be: &mut B,
    a: &BenchTrainArgs,
    ds: &Dataset,
    stats: impl Fn(&B) -> Option<SplitStats>,
) -> anyhow::Result<Vec<Row>> {
    each_config(
        be,
        a,
        ds,
        "benchmark",
        |be| stats(be),
        |be, tr, before, secs| {
            let split = stats(be).zip(before).map(|(a, b)| a.since(b));
            let m = Measured::of(tr, be.name(), a.steps as f64 / secs);
            Row {
                split,
                ..Row::new(m, a.contend)
            }
        },
    )
}

/// `--profile`: every configuration's steps again, through a backend that times each op (a run
/// of its own, so that the timers' cost stays out of the rates above). One profile per
/// configuration, in [`configs`] order.
fn profile_on<B: Backend>(
    be: &mut Profiled<B>,
    a: &BenchTrainArgs,
    ds: &Dataset,
) -> anyhow::Result<Vec<StepProfile>> {
    each_config(be, a, ds, "profile", Profiled::reset, |be, _, (), secs| {
        StepProfile::of(be.ops(), a.steps, Duration::from_secs_f64(secs))
    })
}

/// Every configuration of `a` trained on `be`: a tenth of `--steps` to warm up, then `--steps`
/// timed. `start` runs just before the timed steps and `done` just after, with the trainer,
/// what `start` gave and the seconds they took; `done` gives the configuration's result. `what`
/// names the run in a device error.
fn each_config<B: Backend, S, T>(
    be: &mut B,
    a: &BenchTrainArgs,
    ds: &Dataset,
    what: &str,
    mut start: impl FnMut(&mut B) -> S,
    mut done: impl FnMut(&mut B, &Trainer<B>, S, f64) -> T,
) -> anyhow::Result<Vec<T>> {
    let mut out = Vec::new();
    for (agents, cfg) in configs(a) {
        let (batch, critics) = (cfg.batch, cfg.critics);
        let mut tr = Trainer::new(be, cfg, agents, &ds.transitions, 0.05)?;
        let warm = (a.steps / 10).max(1);
        tr.train_to(be, warm);
        be.sync();
        let started = start(be);
        let t0 = Instant::now();
        tr.train_to(be, warm + a.steps);
        be.sync();
        if let Some(e) = be.error() {
            anyhow::bail!("{what} agents {agents} batch {batch} critics {critics}: {e}");
        }
        let secs = t0.elapsed().as_secs_f64();
        out.push(done(be, &tr, started, secs));
    }
    Ok(out)
}

/// Gives the trainer rows (the first, one per configuration) their profiles.
fn with_profiles(rows: &mut [Row], profiles: Vec<StepProfile>) {
    for (r, p) in rows.iter_mut().zip(profiles) {
        r.profile = Some(p);
    }
}

/// Ops under this share of a step are summed into one line of a printed profile.
const PROFILE_FLOOR: f64 = 0.005;

/// `--profile`: each profiled row's ops, the largest first.
fn print_profiles(rows: &[Row]) {
    for r in rows {
        let Some(p) = &r.profile else { continue };
        println!(
            "\nprofile: {} agents {} batch {} critics {}: {:.1} µs a step over {} steps (timed again, each op timed)",
            r.backend, r.agents, r.batch, r.critics, p.us_per_step, p.steps
        );
        println!(
            "  {:<20} {:<24} {:>10} {:>10} {:>7} {:>8} {:>8}  {:>15} {:>9}",
            "op",
            "shape",
            "calls/step",
            "µs/step",
            "share",
            "GFLOP/s",
            "ns/elem",
            "caller | worker",
            "idle"
        );
        let (mut small_us, mut small_share, mut small_ops) = (0.0, 0.0, 0);
        for o in &p.ops {
            if o.share < PROFILE_FLOOR {
                small_us += o.us_per_step;
                small_share += o.share;
                small_ops += 1;
                continue;
            }
            let gf = o.gflops.map_or("-".into(), |g| format!("{g:.1}"));
            let ns = o.ns_per_element.map_or("-".into(), |n| format!("{n:.2}"));
            let (parts, idle) = o.split.map_or(("-".into(), "-".into()), |t| {
                (
                    format!("{:.1} | {:.1}", t.caller_us, t.worker_us),
                    format!("{:.1}", t.caller_waited_us + t.worker_waited_us),
                )
            });
            println!(
                "  {:<20} {:<24} {:>10.2} {:>10.1} {:>6.1}% {gf:>8} {ns:>8}  {parts:>15} {idle:>9}",
                o.op,
                o.shape,
                o.calls_per_step,
                o.us_per_step,
                100.0 * o.share
            );
        }
        if small_ops > 0 {
            let label = format!("{small_ops} more, each < {:.1}%", 100.0 * PROFILE_FLOOR);
            println!(
                "  {label:<45} {:>10.1} {:>6.1}%",
                small_us,
                100.0 * small_share
            );
        }
        println!(
            "  {:<45} {:>10.1} {:>6.1}%",
            "outside the ops (the trainer's own code)",
            p.outside_us_per_step,
            100.0 * p.outside_share
        );
        if let Some(t) = p.split {
            println!(
                "  the split: {:.1} hand-offs a step; the caller waited {:.1} µs a step for the \
                 worker, the worker {:.1} µs for the caller; the worker started {:.1} µs late in all",
                t.runs_per_step, t.caller_waited_us, t.worker_waited_us, t.late_us
            );
        }
    }
}

fn print_rows(rows: &[Row], json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(rows)?);
    } else {
        println!(
            "backend              simd    agents  batch  critics  steps/s  agg steps/s  MFLOP/step  GFLOP/s  of measured peak  MB/step  GB/s  of measured triad  split: taken back / solo / parked"
        );
        for r in rows {
            let of_peak = match (r.of_peak, r.peak_gflops) {
                (Some(f), Some(p)) => format!("{:>5.1}% of {p:.0}", 100.0 * f),
                _ => "-".into(),
            };
            let split = match r.split {
                Some(s) if s.runs > 0 => format!(
                    "{:>5.1}% / {:>5.1}% / {:>5.1}%",
                    100.0 * s.stolen as f64 / s.runs as f64,
                    100.0 * s.solo as f64 / s.runs as f64,
                    100.0 * s.parked as f64 / s.runs as f64
                ),
                _ => "-".into(),
            };
            let of_stream = match (r.of_stream, r.stream_gbps) {
                (Some(f), Some(b)) => format!("{:>5.0}% of {b:.1}", 100.0 * f),
                _ => "-".into(),
            };
            println!(
                "{:<19}  {:<6}  {:>6}  {:>5}  {:>7}  {:>7.0}  {:>11.0}  {:>10.2}  {:>7.1}  {of_peak:<16}  {:>7.1}  {:>4.1}  {of_stream:<17}  {split}",
                r.backend,
                r.simd.unwrap_or("-"),
                r.agents,
                r.batch,
                r.critics,
                r.steps_per_s,
                r.steps_per_s_aggregate,
                r.mflop_per_step,
                r.gflops,
                r.mb_per_step,
                r.model_gbps
            );
        }
        print_side_by_side(rows);
        print_profiles(rows);
    }
    Ok(())
}

/// `--turns`: each row's ratio to the first thread count's, overall and round by round.
fn print_side_by_side(rows: &[Row]) {
    let Some(first) = rows.iter().find_map(|r| r.side_by_side.as_ref()) else {
        return;
    };
    println!();
    println!(
        "side by side in one process: {} rounds of {} steps, the order alternating; ratios over {} thread(s)",
        first.rounds, first.steps_per_turn, first.vs_threads
    );
    println!(
        "backend              agents  batch  critics  steps/s   ratio  by round: median  [least, most]"
    );
    for r in rows {
        if let Some(t) = &r.side_by_side {
            let q = t.round_ratio;
            println!(
                "{:<19}  {:>6}  {:>5}  {:>7}  {:>7.0}  {:>6.3}  {:>16.3}  [{:.3}, {:.3}]",
                r.backend,
                r.agents,
                r.batch,
                r.critics,
                r.steps_per_s,
                t.ratio,
                q.median,
                q.min,
                q.max
            );
        }
    }
}
