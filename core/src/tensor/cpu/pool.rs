//! A two-part work splitter: part 0 runs on the calling thread, part 1 on one persistent worker.
//!
//! A batch-8 training step is ~50 ops of 5–30 µs each, so handing work to a thread pool must cost
//! well under a microsecond: the worker spins on an atomic generation counter while jobs keep
//! coming and parks only after [`SPIN`] idle polls (about 100 µs), so an idle process does not hold
//! a core. Every op is split into exactly two parts whatever the thread count, so one thread and
//! two give the same bits (the single-threaded pool runs both parts in order).
//!
//! On a busy machine the worker is often not running when a job is posted. Three things keep the
//! split from then running slower than one thread: the caller takes part 1 back when the worker
//! has not claimed it by the time part 0 is done (an atomic claim decides who runs it); the
//! worker can park as soon as it is idle instead of spinning, so that it asks the scheduler for
//! a core only while it has work ([`Mode::Park`]); and [`Adapt`] measures the three ways of
//! running now and then and keeps the fastest, solo (the worker parked) among them, which is
//! what a worker descheduled *inside* part 1 calls for.

use std::cell::UnsafeCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::tensor::backend::SplitTimes;

/// Idle polls before the worker parks.
const SPIN: u32 = 20_000;

type Job = *const (dyn Fn(usize) + Sync);

struct Shared {
    /// Bumped by the caller to post a job.
    posted: AtomicU64,
    /// The last generation whose part 1 was taken: by the worker, or by the caller when the
    /// worker had not started it by the time the caller finished part 0. Whoever moves it from
    /// g − 1 to g runs part 1 of generation g; the other leaves it alone.
    claimed: AtomicU64,
    /// Set to the job's generation by the worker when it finishes.
    done: AtomicU64,
    /// Whether the worker is (about to be) parked and needs an unpark.
    sleeping: AtomicBool,
    /// Whether the worker parks as soon as it is idle ([`Mode::Park`]) rather than after
    /// [`SPIN`] polls. Written by the caller only when the mode changes.
    park: AtomicBool,
    quit: AtomicBool,
    /// Written by the caller before `posted` is bumped, read by the worker after it sees the bump.
    job: UnsafeCell<Option<Job>>,
    /// A panic in the worker's part, re-raised on the caller's thread.
    panicked: AtomicBool,
}

// SAFETY: `job` is written only by the single caller while the worker is idle (between `done`
// and the next `posted` bump) and read only by the worker between those two points; the
// Release/Acquire pairs on `posted` and `done` order the accesses.
unsafe impl Sync for Shared {}
// SAFETY: as above; the raw job pointer is only dereferenced under that protocol.
unsafe impl Send for Shared {}

/// See the module docs.
pub struct Pool {
    shared: Option<Arc<Shared>>,
    worker: Option<JoinHandle<()>>,
    generation: u64,
    /// Parallel runs whose part 1 the caller took back from a late worker.
    stolen: u64,
    /// What `Shared::park` was last set to.
    parking: bool,
    adapt: Adapt,
    /// With [`Pool::time_splits`] on, what the hand-offs since the last
    /// [`Pool::take_split_times`] came to.
    timing: Option<SplitTimes>,
    /// The clock both threads read while timing is on, and the worker's readings; only where
    /// there is a worker (wasm32 has no clock to read: `Instant::now` panics there).
    clock: Option<Arc<WorkerClock>>,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Pool({} threads)", self.threads())
    }
}

impl Pool {
    /// `threads` is 1 or 2 (more are clamped to 2: every op has two parts). Without the
    /// `threading` feature (wasm32) the pool is always single-threaded.
    pub fn new(threads: usize) -> Self {
        if threads < 2 || !cfg!(feature = "threading") {
            return Pool {
                shared: None,
                worker: None,
                generation: 0,
                stolen: 0,
                parking: false,
                adapt: Adapt::new(),
                timing: None,
                clock: None,
            };
        }
        let shared = Arc::new(Shared {
            posted: AtomicU64::new(0),
            claimed: AtomicU64::new(0),
            done: AtomicU64::new(0),
            sleeping: AtomicBool::new(false),
            park: AtomicBool::new(false),
            quit: AtomicBool::new(false),
            job: UnsafeCell::new(None),
            panicked: AtomicBool::new(false),
        });
        let s = shared.clone();
        let clock = Arc::new(WorkerClock::new());
        let c = clock.clone();
        let worker = std::thread::Builder::new()
            .name("visor-cpu-worker".into())
            .spawn(move || worker_loop(&s, &c))
            .ok();
        match worker {
            Some(w) => Pool {
                shared: Some(shared),
                worker: Some(w),
                generation: 0,
                stolen: 0,
                parking: false,
                adapt: Adapt::new(),
                timing: None,
                clock: Some(clock),
            },
            // No thread to be had: run both parts here.
            None => Pool {
                shared: None,
                worker: None,
                generation: 0,
                stolen: 0,
                parking: false,
                adapt: Adapt::new(),
                timing: None,
                clock: None,
            },
        }
    }

    pub fn threads(&self) -> usize {
        if self.shared.is_some() { 2 } else { 1 }
    }

    /// Runs `f(0)` and `f(1)`, on both cores when `parallel` and there is a worker, else one
    /// after the other here (small ops: a hand-off would cost more than it saves).
    pub fn run(&mut self, parallel: bool, f: &(dyn Fn(usize) + Sync)) {
        if parallel {
            self.run2(f);
        } else {
            f(0);
            f(1);
        }
    }

    /// Runs `f(0)` and `f(1)`, concurrently when there is a worker and handing part 1 over
    /// measures faster; returns when both are done.
    pub fn run2(&mut self, f: &(dyn Fn(usize) + Sync)) {
        let Some(sh) = &self.shared else {
            f(0);
            f(1);
            return;
        };
        let t0 = Instant::now();
        let mode = self.adapt.mode;
        if mode == Mode::Solo {
            f(0);
            f(1);
        } else {
            // Told only on a change (tracked here, not read back), so that a hand-off touches
            // the shared line no more than before.
            let park = mode == Mode::Park;
            if self.parking != park {
                self.parking = park;
                sh.park.store(park, Ordering::Relaxed);
            }
            self.hand_off(f);
        }
        self.adapt.record(t0, Instant::now());
    }

    /// Times each part of every hand-off from now on (off: stops). Only a pool with a worker
    /// has parts to time; the worker reads its clock only while this is on.
    pub fn time_splits(&mut self, on: bool) {
        let Some(clock) = &self.clock else { return };
        clock.on.store(on, Ordering::Relaxed);
        self.timing = on.then(SplitTimes::default);
    }

    /// What the hand-offs since the last call came to, while [`Pool::time_splits`] is on.
    pub fn take_split_times(&mut self) -> Option<SplitTimes> {
        self.timing.as_mut().map(std::mem::take)
    }

    /// See [`SplitStats`].
    pub fn stats(&self) -> SplitStats {
        SplitStats {
            runs: self.adapt.total,
            stolen: self.stolen,
            solo: self.adapt.solo_runs,
            parked: self.adapt.park_runs,
        }
    }

    fn hand_off(&mut self, f: &(dyn Fn(usize) + Sync)) {
        let Some(sh) = &self.shared else {
            unreachable!("hand_off without a worker");
        };
        self.generation += 1;
        let g = self.generation;
        // SAFETY: the worker is idle (it finished generation g − 1), so nobody reads `job` now.
        // The pointer's lifetime is erased; it stays valid because we wait for `done == g`
        // below before returning, even if `f(0)` panics (the guard waits).
        unsafe {
            let erased: Job = std::mem::transmute::<&(dyn Fn(usize) + Sync), Job>(f);
            *sh.job.get() = Some(erased);
        }
        sh.posted.store(g, Ordering::SeqCst);
        if sh.sleeping.load(Ordering::SeqCst)
            && let Some(w) = &self.worker
        {
            w.thread().unpark();
        }
        // Taking part 1 back: when the worker has not claimed it yet (descheduled on a busy
        // machine, or still waking), the caller runs it instead of waiting, so a late worker
        // costs nothing and the split never runs slower than one thread doing both parts.
        let steal = |sh: &Shared| {
            sh.claimed
                .compare_exchange(g - 1, g, Ordering::AcqRel, Ordering::Acquire)
                .is_ok()
        };
        struct Wait<'a>(&'a Shared, u64, &'a dyn Fn(&Shared) -> bool);
        impl Drop for Wait<'_> {
            fn drop(&mut self) {
                // Unwinding from part 0: take part 1 away from the worker, or wait for it, so
                // that the job outlives every use.
                if (self.2)(self.0) {
                    return;
                }
                while self.0.done.load(Ordering::Acquire) != self.1 {
                    std::hint::spin_loop();
                }
            }
        }
        let wait = Wait(sh, g, &steal);
        let clock = self.clock.as_deref().filter(|_| self.timing.is_some());
        let posted = clock.map(WorkerClock::now);
        f(0);
        let part0_end = clock.map(WorkerClock::now);
        std::mem::forget(wait);
        let stolen = steal(sh);
        if stolen {
            self.stolen += 1;
            f(1);
        } else {
            while sh.done.load(Ordering::Acquire) != g {
                std::hint::spin_loop();
            }
        }
        if let (Some(t), Some(c), Some(post), Some(end0)) =
            (&mut self.timing, clock, posted, part0_end)
        {
            // The worker wrote its readings before `done` (Release), read above (Acquire).
            let part1 = (
                c.start.load(Ordering::Relaxed),
                c.end.load(Ordering::Relaxed),
            );
            book_split(t, post, end0, (!stolen).then_some(part1));
        }
        if sh.panicked.swap(false, Ordering::AcqRel) {
            panic!("a CPU backend worker panicked (see the message above)");
        }
    }
}

fn worker_loop(sh: &Shared, clock: &WorkerClock) {
    let mut seen = 0u64;
    loop {
        let mut idle = 0u32;
        let g = loop {
            let g = sh.posted.load(Ordering::Acquire);
            if g != seen {
                break g;
            }
            if sh.quit.load(Ordering::Acquire) {
                return;
            }
            idle += 1;
            if idle < SPIN && !sh.park.load(Ordering::Relaxed) {
                std::hint::spin_loop();
            } else {
                sh.sleeping.store(true, Ordering::SeqCst);
                if sh.posted.load(Ordering::SeqCst) == seen && !sh.quit.load(Ordering::SeqCst) {
                    std::thread::park();
                }
                sh.sleeping.store(false, Ordering::SeqCst);
                idle = 0;
            }
        };
        seen = g;
        if sh
            .claimed
            .compare_exchange(g - 1, g, Ordering::AcqRel, Ordering::Acquire)
            .is_err()
        {
            // The caller ran part 1 itself (and may have returned: the job is gone).
            continue;
        }
        // SAFETY: the caller wrote `job` before bumping `posted` (Acquire above) and, since we
        // claimed part 1, keeps the closure alive until we store `done`.
        let job = unsafe { (*sh.job.get()).expect("posted without a job") };
        // SAFETY: see above.
        let f = unsafe { &*job };
        let timed = clock.on.load(Ordering::Relaxed);
        if timed {
            clock.start.store(clock.now(), Ordering::Relaxed);
        }
        if std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(1))).is_err() {
            sh.panicked.store(true, Ordering::Release);
        }
        if timed {
            clock.end.store(clock.now(), Ordering::Relaxed);
        }
        sh.done.store(g, Ordering::Release);
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        if let (Some(sh), Some(w)) = (&self.shared, self.worker.take()) {
            sh.quit.store(true, Ordering::SeqCst);
            w.thread().unpark();
            let _ = w.join();
        }
    }
}

/// The worker's readings of a clock it shares with the caller, for [`Pool::time_splits`]: apart
/// from [`Shared`], and on lines of their own, so that the hand-off's cache line is laid out and
/// moves between the cores as it does without them.
#[repr(align(128))]
struct WorkerClock {
    base: Instant,
    on: AtomicBool,
    /// Nanoseconds after `base` at which the worker began and ended its last part.
    start: AtomicU64,
    end: AtomicU64,
}

impl WorkerClock {
    fn new() -> Self {
        WorkerClock {
            base: Instant::now(),
            on: AtomicBool::new(false),
            start: AtomicU64::new(0),
            end: AtomicU64::new(0),
        }
    }

    fn now(&self) -> u64 {
        self.base.elapsed().as_nanos() as u64
    }
}

/// Books one hand-off into `t`: the caller posted at `post` and finished part 0 at `end0`; the
/// worker ran part 1 over `part1` (none when the caller took it back). Nanoseconds of one clock.
fn book_split(t: &mut SplitTimes, post: u64, end0: u64, part1: Option<(u64, u64)>) {
    let Some((start1, end1)) = part1 else { return };
    let s = |ns: u64| ns as f64 * 1e-9;
    t.runs += 1;
    t.caller_s += s(end0.saturating_sub(post));
    t.worker_s += s(end1.saturating_sub(start1));
    t.caller_waited_s += s(end1.saturating_sub(end0));
    t.worker_waited_s += s(end0.saturating_sub(end1));
    t.late_s += s(start1.saturating_sub(post));
}

/// What the split did: for benchmarks and tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct SplitStats {
    /// Runs of ops large enough to split over the two threads.
    pub runs: u64,
    /// Of those, handed to the worker but finished by the caller, the worker being late.
    pub stolen: u64,
    /// Of those, run solo (both parts here) because that measured faster.
    pub solo: u64,
    /// Of those, handed to a worker that parks whenever it is idle, because that measured
    /// faster than one that spins between jobs (a busy machine).
    pub parked: u64,
}

impl SplitStats {
    /// What the split did since `earlier` was read (of the same backend).
    pub fn since(self, earlier: SplitStats) -> SplitStats {
        SplitStats {
            runs: self.runs - earlier.runs,
            stolen: self.stolen - earlier.stolen,
            solo: self.solo - earlier.solo,
            parked: self.parked - earlier.parked,
        }
    }
}

/// Parallel runs per window of the chosen mode (about 0.1 s of batch-8 training).
const WINDOW: u32 = 8192;
/// Parallel runs per probe window (each mode is timed over this many). Shorter than a window:
/// on a busy machine the hand-off probe is the slow part, and it is what a contended run pays
/// for watching whether the machine has gone quiet.
const PROBE_WINDOW: u32 = 2048;
/// A window also ends once it has counted this much time, after at least [`MIN_RUNS`] runs: a
/// batch-256 run takes ~150 µs, so a window of [`PROBE_WINDOW`] runs would spend a third of a
/// second handing off to a worker that a busy machine keeps descheduling before the solo probe
/// could even start. Capped by time, slow ops probe and switch as often in wall time as fast
/// ones.
const PROBE_TIME: Duration = Duration::from_millis(25);
const WINDOW_TIME: Duration = Duration::from_millis(250);
/// Runs a window needs before its time cap applies, so that it spans several training steps
/// (about 13 parallel runs each) and the two probes compare the same mix of ops per run.
const MIN_RUNS: u32 = 128;
/// A longer pause between two runs is not counted.
const GAP: Duration = Duration::from_millis(1);
/// A probe window that moves the work between the cores (solo after a hand-off, or a hand-off
/// after solo) leaves its first runs uncounted, up to this many or this much time, whichever
/// comes first. The other core's half of every weight, gradient and moment is in the wrong L2
/// then and has to move over: logs of every window at batch 8 on a quiet 2-core Zen 3 had a
/// spinning hand-off after solo run its first 40–50 runs (3–4 steps) at 1.5–2× its later time
/// a run, and its window, ended early by [`Adapt::hopeless`] against solo, left five of 16
/// benchmark runs solo or parked for most of their ops: 2,500–2,800 steps/s where handing off
/// gave 4,200. A switch pays that once, not once a run, so it does not belong in a mode's rate.
const SETTLE_RUNS: u32 = 64;
const SETTLE_TIME: Duration = Duration::from_millis(4);
/// Windows spent on the chosen mode before measuring both again: from `EXPLOIT_MIN`, doubled
/// each time a probe confirms the choice, up to `EXPLOIT_MAX`. A change of mode stays one window
/// only, so a probe that noise misled (a quiet machine's hand-off timed slower than solo) costs
/// one window, not four, before the next probe corrects it. A stay also ends early after any of
/// its windows runs more than [`MARGIN`] slower a run than the other mode did in the probe (see
/// [`Adapt`]).
const EXPLOIT_MIN: u32 = 1;
const EXPLOIT_MAX: u32 = 64;
/// The hysteresis of a change of mode, and how much slower than its rival a stay may run.
const MARGIN: f64 = 0.1;

/// How the two parts of a parallel run are run (`mode as usize` indexes [`Adapt`]'s arrays).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mode {
    /// Part 1 handed to the worker, which spins between jobs (up to [`SPIN`] polls) and so
    /// takes the next one within a fraction of a microsecond: a quiet machine's fastest.
    Spin,
    /// Part 1 handed to a worker that parks as soon as it is idle and is woken for each job.
    /// A wake-up costs microseconds (late ones have their part taken back), but a worker that
    /// holds no core between jobs leaves the caller's core to the caller, and the scheduler
    /// runs a thread that has slept promptly when it wakes. Beside one busy process on a 2-core
    /// Zen 4 (`bench train --contend 1`, logs of every window), batch-256 windows ran 0.87–0.91×
    /// the time per run of solo ones this way, where spinning ones ran 1.3–1.5×; at batch 8–64
    /// the wake-ups cost more than they bring and solo wins.
    Park,
    /// Both parts here, the worker parked.
    Solo,
}

/// The order in which a probe times the modes: solo first, so that each hand-off window can
/// end as soon as it cannot win (see [`Adapt::hopeless`]). On a busy machine a spinning
/// hand-off is what a probe pays for, and a stalled worker can cost a run a whole time slice.
const PROBE_ORDER: [Mode; 3] = [Mode::Solo, Mode::Spin, Mode::Park];

/// The measured choice between handing part 1 to the worker and running both parts here.
///
/// On a quiet machine the spinning hand-off wins (two cores). On a busy one the worker may be
/// descheduled after it claimed part 1, and the caller then waits a whole time slice; meanwhile
/// a spinning worker takes CPU the caller would have had. Stealing (above) covers a worker that
/// is merely late; this covers the rest: every so often one window of parallel runs is timed in
/// each [`Mode`] (each of [`PROBE_WINDOW`] runs or [`PROBE_TIME`]), and the mode with the
/// shortest time per run runs for the next windows. Every mode computes the same two parts, so
/// the choice never changes a result. The time counted is a window's wall time from its first
/// call to its last, everything between the ops included (a spinning worker slows the caller
/// there too), less any gap over `GAP` between two calls (the caller doing something else), so
/// pauses do not bias it.
///
/// The first choice goes to the fastest mode; later ones need a [`MARGIN`] to change mode (the
/// incumbent's time counts `1 − MARGIN` of itself). With one busy process, a first probe once
/// timed handing off at 41.6 µs a run and solo at 38.0: behind the margin the hand-off stayed,
/// and its next three windows ran at 39–50 µs a run with a quarter to two fifths of the ops
/// taken back from a descheduled worker, so the whole run came out at 0.86× one thread. So the
/// windows of a stay are checked as well: one that runs more than the margin slower a run than
/// the best other mode did in the probe ends the stay and probes again.
struct Adapt {
    mode: Mode,
    runs: u32,
    /// Counted time of the window so far, and when its last call ended.
    spent: Duration,
    last_end: Option<Instant>,
    phase: Phase,
    /// Whether the window under way is still in its uncounted first runs ([`SETTLE_RUNS`]).
    settling: bool,
    exploit: u32,
    /// The previous probe's choice (none before the first).
    last: Option<Mode>,
    /// The best other mode's time per run in that probe.
    rival: Duration,
    total: u64,
    solo_runs: u64,
    park_runs: u64,
}

#[derive(Clone, Copy)]
enum Phase {
    /// The first window, handing off and not timed: a run's first ops (cold caches, first
    /// touches of fresh buffers, a parked worker waking) say nothing about the split.
    WarmUp,
    /// Timing `PROBE_ORDER[i]`, the modes before it having taken `times` a run (by mode).
    Probe { i: usize, times: [Duration; 3] },
    /// Running the choice for this many more windows.
    Exploit(u32),
}

impl Adapt {
    fn new() -> Self {
        Adapt {
            mode: Mode::Spin,
            runs: 0,
            spent: Duration::ZERO,
            last_end: None,
            phase: Phase::WarmUp,
            settling: false,
            exploit: EXPLOIT_MIN,
            last: None,
            rival: Duration::ZERO,
            total: 0,
            solo_runs: 0,
            park_runs: 0,
        }
    }

    /// Starts a probe: the first mode's window.
    fn probe(&mut self) -> Phase {
        self.mode = PROBE_ORDER[0];
        Phase::Probe {
            i: 0,
            times: [Duration::ZERO; 3],
        }
    }

    fn record(&mut self, start: Instant, end: Instant) {
        self.runs += 1;
        self.total += 1;
        self.solo_runs += (self.mode == Mode::Solo) as u64;
        self.park_runs += (self.mode == Mode::Park) as u64;
        let from = match self.last_end {
            Some(prev) if start.duration_since(prev) <= GAP => prev,
            _ => start,
        };
        self.spent += end.duration_since(from);
        self.last_end = Some(end);
        if self.settling {
            if self.runs >= SETTLE_RUNS || self.spent >= SETTLE_TIME {
                self.settling = false;
                self.runs = 0;
                self.spent = Duration::ZERO;
            }
            return;
        }
        let (len, cap) = match self.phase {
            Phase::WarmUp | Phase::Probe { .. } => (PROBE_WINDOW, PROBE_TIME),
            Phase::Exploit(_) => (WINDOW, WINDOW_TIME),
        };
        if self.runs < len && (self.runs < MIN_RUNS || self.spent < cap) && !self.hopeless() {
            return;
        }
        // The probes may end after different numbers of runs: compare time per run.
        let spent = std::mem::take(&mut self.spent) / std::mem::take(&mut self.runs);
        let before = self.mode;
        self.phase = match self.phase {
            Phase::WarmUp => self.probe(),
            Phase::Probe { i, mut times } => {
                times[self.mode as usize] = spent;
                if i + 1 < PROBE_ORDER.len() {
                    self.mode = PROBE_ORDER[i + 1];
                    Phase::Probe { i: i + 1, times }
                } else {
                    self.choose(times)
                }
            }
            Phase::Exploit(_)
                if spent.as_secs_f64() > self.rival.as_secs_f64() * (1.0 + MARGIN) =>
            {
                // The choice no longer holds: measure again, as if for the first time.
                self.last = None;
                self.probe()
            }
            Phase::Exploit(0) => self.probe(),
            Phase::Exploit(n) => Phase::Exploit(n - 1),
        };
        self.settling = matches!(self.phase, Phase::Probe { .. })
            && (before == Mode::Solo) != (self.mode == Mode::Solo);
    }

    /// The end of a probe: the fastest mode, the incumbent counting `1 − MARGIN` of its time
    /// (hysteresis: a change of mode needs a clear margin, so noise neither takes a quiet
    /// machine's second core away nor hands work to a worker that a busy machine keeps
    /// descheduling; the first choice has no incumbent to favour). A parking worker must also
    /// beat a spinning one by the margin: on a quiet machine at batch 256 the two time within
    /// a few percent in a probe, and a window log of 2,500 steps showed the parking stays they
    /// won running 19% slower a run than the spinning ones (a sixth of the run, about 3% of
    /// it), too little slower for a stay's own check to end them. Ties go to the spinning hand-off.
    fn choose(&mut self, times: [Duration; 3]) -> Phase {
        let score = |m: Mode| self.score(m, times[m as usize]);
        let mut mode = if score(Mode::Solo) < score(Mode::Spin) {
            Mode::Solo
        } else {
            Mode::Spin
        };
        let park = score(Mode::Park);
        if park < score(mode) && park * (1.0 + MARGIN) < score(Mode::Spin) {
            mode = Mode::Park;
        }
        let best = mode as usize;
        self.exploit = if Some(mode) == self.last {
            (self.exploit * 2).min(EXPLOIT_MAX)
        } else {
            EXPLOIT_MIN
        };
        self.mode = mode;
        self.last = Some(mode);
        self.rival = (0..3)
            .filter(|&k| k != best)
            .map(|k| times[k])
            .min()
            .unwrap_or(Duration::MAX);
        Phase::Exploit(self.exploit)
    }

    /// A mode's time per run as the choice weighs it: the incumbent's counts `1 − MARGIN`.
    fn score(&self, mode: Mode, per_run: Duration) -> f64 {
        let t = per_run.as_secs_f64();
        if self.last == Some(mode) {
            t * (1.0 - MARGIN)
        } else {
            t
        }
    }

    /// Whether the probe window under way can no longer win: it has not yet run [`MIN_RUNS`],
    /// and even if its remaining runs up to that took no time at all, its time per run would
    /// weigh more than a mode already timed in this probe. Ending it there bounds what a losing
    /// window costs to about the time the winner took for [`MIN_RUNS`] runs, where it used to
    /// run [`PROBE_TIME`]: on a busy machine at batch 8 that is ~3 ms of hand-off a probe
    /// instead of 25, and a worker stalled for a time slice ends the window at once.
    fn hopeless(&self) -> bool {
        let Phase::Probe { i, times } = self.phase else {
            return false;
        };
        if i == 0 || self.runs >= MIN_RUNS {
            return false;
        }
        let me = self.score(self.mode, self.spent / MIN_RUNS);
        PROBE_ORDER[..i]
            .iter()
            .any(|&m| self.score(m, times[m as usize]) < me)
    }
}

/// A raw pointer that may cross to the worker: each part writes a disjoint range through it.
#[derive(Clone, Copy)]
pub struct SendPtr(pub *mut f32);

impl SendPtr {
    /// The pointer, through a method so that closures capture the whole (Sync) wrapper.
    pub fn ptr(self) -> *mut f32 {
        self.0
    }

    /// Elements `lo..hi` of the buffer behind the pointer.
    ///
    /// # Safety
    /// `lo..hi` lies inside that buffer, and no other live slice overlaps it (each part of a
    /// split takes its own range, and the caller of `run2` waits for both).
    pub unsafe fn slice<'a>(self, lo: usize, hi: usize) -> &'a mut [f32] {
        // SAFETY: as the caller guarantees.
        unsafe { std::slice::from_raw_parts_mut(self.0.add(lo), hi - lo) }
    }
}
// SAFETY: users write disjoint element ranges from the two parts and the caller waits for both.
unsafe impl Send for SendPtr {}
// SAFETY: as above.
unsafe impl Sync for SendPtr {}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;

    /// Runs `calls` tiny jobs through `pool` and checks that each ran both parts once.
    fn each_part_runs_once(pool: &mut Pool, calls: usize) {
        let hits = [AtomicUsize::new(0), AtomicUsize::new(0)];
        for _ in 0..calls {
            pool.run2(&|part| {
                hits[part].fetch_add(1, Ordering::Relaxed);
            });
        }
        assert_eq!(hits[0].load(Ordering::Relaxed), calls);
        assert_eq!(hits[1].load(Ordering::Relaxed), calls);
    }

    #[test]
    fn both_parts_run_once_per_call() {
        for threads in [1, 2] {
            each_part_runs_once(&mut Pool::new(threads), 1000);
        }
    }

    #[test]
    fn a_late_worker_has_its_part_taken_back() {
        let mut pool = Pool::new(2);
        let hits = [AtomicUsize::new(0), AtomicUsize::new(0)];
        for _ in 0..20 {
            // The worker parks between calls; waking it takes far longer than part 0 here, so
            // the caller runs part 1 itself instead of waiting.
            std::thread::sleep(std::time::Duration::from_millis(20));
            pool.run2(&|part| {
                hits[part].fetch_add(1, Ordering::Relaxed);
            });
        }
        assert_eq!(hits[0].load(Ordering::Relaxed), 20);
        assert_eq!(
            hits[1].load(Ordering::Relaxed),
            20,
            "part 1 ran exactly once per call"
        );
        assert!(pool.stats().stolen > 0, "{:?}", pool.stats());
    }

    #[test]
    fn split_timing_books_each_part_and_the_wait_on_the_slower_one() {
        let spin_for = |us: u64| {
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_micros(us) {
                std::hint::spin_loop();
            }
        };
        let calls = 50;
        let mut pool = Pool::new(2);
        assert_eq!(pool.take_split_times(), None, "off until asked for");
        pool.time_splits(true);
        for _ in 0..calls {
            pool.run2(&|part| spin_for(if part == 0 { 300 } else { 600 }));
        }
        let t = pool.take_split_times().expect("timing is on");
        let st = pool.stats();
        // A run the caller took back, or ran solo, has no worker part to time.
        assert_eq!(t.runs + st.stolen + st.solo, calls, "{t:?} {st:?}");
        assert!(t.runs > 0, "{t:?} {st:?}");
        let n = t.runs as f64;
        assert!(
            t.caller_s >= n * 300e-6 && t.worker_s >= n * 600e-6,
            "{t:?}"
        );
        // The wait is booked on the side that finished first: on a quiet machine the caller (its
        // part is the shorter), on a busy one possibly the worker (the caller's spin descheduled
        // past the worker's part). Either way the books close on one clock: the worker's
        // lateness, part and wait span the run from the post to the later end, so they cover
        // the caller's part.
        assert!(t.caller_waited_s + t.worker_waited_s > 0.0, "{t:?}");
        assert!(
            t.late_s + t.worker_s + t.worker_waited_s + 1e-9 * n >= t.caller_s,
            "{t:?}"
        );
        // Taken: the next read starts from nothing.
        assert_eq!(pool.take_split_times(), Some(SplitTimes::default()));
        pool.time_splits(false);
        pool.run2(&|_| {});
        assert_eq!(pool.take_split_times(), None);
        // One thread: nothing is handed off, so nothing is timed.
        let mut one = Pool::new(1);
        one.time_splits(true);
        one.run2(&|_| {});
        assert_eq!(one.take_split_times(), None);
    }

    /// Feeds runs to `a` while `go(runs fed, simulated time)` holds, each taking
    /// `dt(mode, simulated time)`; returns the runs and the simulated time in each mode
    /// (indexed by `mode as usize`).
    fn feed(
        a: &mut Adapt,
        go: impl Fn(u32, Duration) -> bool,
        mut dt: impl FnMut(Mode, Duration) -> Duration,
    ) -> ([u64; 3], [Duration; 3]) {
        let start = Instant::now();
        let (mut t, mut runs) = (start, 0);
        let (mut by_mode, mut time) = ([0u64; 3], [Duration::ZERO; 3]);
        while go(runs, t - start) {
            let d = dt(a.mode, t - start);
            let k = a.mode as usize;
            by_mode[k] += 1;
            time[k] += d;
            a.record(t, t + d);
            t += d;
            runs += 1;
        }
        (by_mode, time)
    }

    /// Feeds `windows` windows whose runs take `spin`, `park` or `solo` each, by mode; returns
    /// the runs in each mode.
    fn drive(a: &mut Adapt, windows: u32, [spin, park, solo]: [Duration; 3]) -> [u64; 3] {
        let go = |runs, _| runs < windows * WINDOW;
        feed(a, go, |m, _| match m {
            Mode::Spin => spin,
            Mode::Park => park,
            Mode::Solo => solo,
        })
        .0
    }

    #[test]
    fn the_split_runs_each_mode_only_where_that_measures_faster() {
        let us = Duration::from_micros;
        let w = WINDOW as u64;
        // Quiet: the spinning hand-off is faster; the others run only in their probe windows.
        let mut a = Adapt::new();
        let [_, park, solo] = drive(&mut a, 200, [us(10), us(16), us(18)]);
        assert!(
            solo <= 8 * w && park <= 8 * w,
            "{park} parked, {solo} solo runs"
        );
        // Busy: solo is faster; it stays solo but for the hand-off probes.
        let mut a = Adapt::new();
        let [_, _, solo] = drive(&mut a, 200, [us(30), us(24), us(18)]);
        assert!(solo >= 190 * w, "{solo} solo runs");
        // The machine quiets down: back to handing off at the next probe (at most the longest
        // stay, 64 windows, away).
        let [_, _, solo] = drive(&mut a, 200, [us(10), us(16), us(18)]);
        assert!(solo <= 70 * w, "{solo} solo runs");
        // Busy, with a parking worker beating solo: it hands off to it but for the probes.
        let mut a = Adapt::new();
        let [_, park, _] = drive(&mut a, 200, [us(30), us(15), us(18)]);
        assert!(park >= 190 * w, "{park} parked runs");
        // Noise within the margin does not switch a quiet machine away from spinning.
        let mut a = Adapt::new();
        let [_, park, solo] = drive(&mut a, 200, [us(10), us(10), us(10)]);
        assert!(
            solo <= 8 * w && park <= 8 * w,
            "{park} parked, {solo} solo runs"
        );
    }

    /// A quiet machine where handing off is slow for a moment (here 40 µs a run instead of 10
    /// from 20 to 60 ms, over the first probe) misleads that probe into solo; that costs one
    /// window before the next probe hands off again.
    #[test]
    fn a_misled_probe_costs_one_window() {
        let us = Duration::from_micros;
        let mut a = Adapt::new();
        let go = |runs, _| runs < 100 * WINDOW;
        let ([_, park, solo], _) = feed(&mut a, go, |mode, now| {
            match (mode, (us(20_000)..us(60_000)).contains(&now)) {
                (Mode::Solo, _) => us(18),
                (_, true) => us(40),
                (Mode::Spin, false) => us(10),
                (Mode::Park, false) => us(16),
            }
        });
        let probes = 8 * PROBE_WINDOW as u64;
        assert!(
            solo <= 2 * WINDOW as u64 + probes && park <= probes,
            "{park} parked, {solo} solo runs"
        );
    }

    /// The first runs after the work moves between the cores (solo after a hand-off, or the
    /// reverse) are slow while each core's half of the weights moves back into its L2: here
    /// the first 48 runs take three times as long. A hand-off window that counted them, ended
    /// early against solo, would lose to solo; uncounted, the quiet machine hands off but for
    /// the probes.
    #[test]
    fn moving_the_work_between_the_cores_does_not_decide_a_probe() {
        let us = Duration::from_micros;
        let mut a = Adapt::new();
        let go = |runs, _| runs < 100 * WINDOW;
        let mut last = Mode::Spin;
        let mut since = 0u32;
        let ([spin, park, solo], _) = feed(&mut a, go, |mode, _| {
            if (mode == Mode::Solo) != (last == Mode::Solo) {
                since = 0;
            }
            last = mode;
            since += 1;
            let base = match mode {
                Mode::Spin => us(20),
                Mode::Park => us(26),
                Mode::Solo => us(30),
            };
            if since <= 48 { 3 * base } else { base }
        });
        let probes = 8 * PROBE_WINDOW as u64;
        assert!(
            solo <= probes && park <= probes,
            "{spin} spinning, {park} parked, {solo} solo runs"
        );
    }

    /// A stay on handing off that turns slow (a worker that the scheduler starts to deschedule
    /// after probes confirmed it for a second and a half) is cut short: back to solo within a
    /// window, where waiting out the stay (up to 64 windows) would have cost seconds. And the
    /// first choice has no hysteresis: 41.6 µs a run handing off against 38.0 solo goes solo.
    #[test]
    fn a_stay_that_turns_slow_is_cut_short() {
        let us = Duration::from_micros;
        let turn = Duration::from_millis(1500);
        let mut a = Adapt::new();
        let go = |_, now| now < turn + Duration::from_secs(3);
        let mut slow_hand_off = Duration::ZERO;
        let mut dt = |mode: Mode, now: Duration| {
            let d = match (mode, now >= turn) {
                (Mode::Solo, _) => us(38),
                (Mode::Spin, false) => us(30),
                (Mode::Park, false) => us(45),
                (_, true) => us(60),
            };
            if mode != Mode::Solo && now >= turn {
                slow_hand_off += d;
            }
            d
        };
        feed(&mut a, go, &mut dt);
        assert!(
            slow_hand_off < 2 * WINDOW_TIME + 4 * PROBE_TIME,
            "handed off for {slow_hand_off:?} after the worker turned slow"
        );
        let mut a = Adapt::new();
        let go = |_, now| now < Duration::from_millis(500);
        let (_, [_, _, solo_time]) = feed(&mut a, go, |mode, _| match mode {
            Mode::Solo => Duration::from_nanos(38_000),
            Mode::Spin => Duration::from_nanos(41_600),
            Mode::Park => Duration::from_nanos(45_000),
        });
        assert!(
            solo_time > Duration::from_millis(400),
            "solo for {solo_time:?} of 0.5 s"
        );
    }

    /// Slow runs (batch 256 on a busy machine: handing off 150 or 160 µs a run, solo 130 µs)
    /// settle on solo within a small part of the first second, as fast ones do: the windows are
    /// capped by time as well as by runs. (The warm-up's 25 ms and the probes' hand-off
    /// windows, each ended once it cannot win, are what is left.)
    #[test]
    fn slow_runs_probe_as_quickly_in_wall_time() {
        let us = Duration::from_micros;
        let mut a = Adapt::new();
        let go = |_, now| now < Duration::from_secs(1);
        let (_, [_, _, solo_time]) = feed(&mut a, go, |mode, _| match mode {
            Mode::Solo => us(130),
            Mode::Spin => us(150),
            Mode::Park => us(160),
        });
        assert!(
            solo_time > Duration::from_millis(900),
            "solo for {solo_time:?} of 1 s"
        );
    }

    /// On a busy machine at batch 8 (solo 20 µs a run, either hand-off 30), each probe's
    /// hand-off windows end once they cannot win, after about 1.1 × 128 solo runs' time: over
    /// a second, beyond the warm-up's 25 ms, the hand-off runs for a few milliseconds a probe
    /// where whole windows would have taken 50 ms a probe.
    #[test]
    fn a_losing_probe_window_ends_early() {
        let us = Duration::from_micros;
        let mut a = Adapt::new();
        let go = |_, now| now < Duration::from_secs(1);
        let (_, [spin, park, _]) = feed(&mut a, go, |mode, _| match mode {
            Mode::Solo => us(20),
            Mode::Spin | Mode::Park => us(30),
        });
        let after_warm_up = spin + park - PROBE_TIME;
        assert!(
            after_warm_up < Duration::from_millis(25),
            "handed off for {after_warm_up:?} after the warm-up"
        );
    }

    /// A pool held in one mode for good (no probe ends it).
    fn pinned(mode: Mode) -> Pool {
        let mut pool = Pool::new(2);
        pool.adapt.mode = mode;
        pool.adapt.phase = Phase::Exploit(u32::MAX);
        pool.adapt.rival = Duration::MAX;
        pool
    }

    /// A worker that parks whenever it is idle still runs each part once, and is woken for the
    /// next job: with part 0 taking 20 ms, the worker has long woken and claimed part 1.
    #[test]
    fn a_parking_worker_is_woken_for_each_job() {
        let mut pool = pinned(Mode::Park);
        each_part_runs_once(&mut pool, 1000);
        let caller = std::thread::current().id();
        let elsewhere = AtomicUsize::new(0);
        for _ in 0..10 {
            pool.run2(&|part| {
                if part == 0 {
                    std::thread::sleep(Duration::from_millis(20));
                } else if std::thread::current().id() != caller {
                    elsewhere.fetch_add(1, Ordering::Relaxed);
                }
            });
        }
        assert!(elsewhere.load(Ordering::Relaxed) > 0, "{:?}", pool.stats());
        assert_eq!(pool.stats().parked, 1010);
    }

    #[test]
    fn worker_wakes_after_parking() {
        let mut pool = Pool::new(2);
        let hit = AtomicUsize::new(0);
        pool.run2(&|p| {
            hit.fetch_add(p, Ordering::Relaxed);
        });
        std::thread::sleep(std::time::Duration::from_millis(300));
        pool.run2(&|p| {
            hit.fetch_add(p, Ordering::Relaxed);
        });
        assert_eq!(hit.load(Ordering::Relaxed), 2);
    }
}
