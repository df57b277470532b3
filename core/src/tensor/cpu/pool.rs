//! A two-part work splitter: part 0 runs on the calling thread, part 1 on one persistent worker.
//!
//! A batch-8 training step is ~50 ops of 5–30 µs each, so handing work to a thread pool must cost
//! well under a microsecond: the worker spins on an atomic generation counter while jobs keep
//! coming and parks only after [`SPIN`] idle polls (about 100 µs), so an idle process does not hold
//! a core. Every op is split into exactly two parts whatever the thread count, so one thread and
//! two give the same bits (the single-threaded pool runs both parts in order).

use std::cell::UnsafeCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;

/// Idle polls before the worker parks.
const SPIN: u32 = 20_000;

type Job = *const (dyn Fn(usize) + Sync);

struct Shared {
    /// Bumped by the caller to post a job.
    posted: AtomicU64,
    /// Set to the job's generation by the worker when it finishes.
    done: AtomicU64,
    /// Whether the worker is (about to be) parked and needs an unpark.
    sleeping: AtomicBool,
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
            };
        }
        let shared = Arc::new(Shared {
            posted: AtomicU64::new(0),
            done: AtomicU64::new(0),
            sleeping: AtomicBool::new(false),
            quit: AtomicBool::new(false),
            job: UnsafeCell::new(None),
            panicked: AtomicBool::new(false),
        });
        let s = shared.clone();
        let worker = std::thread::Builder::new()
            .name("visor-cpu-worker".into())
            .spawn(move || worker_loop(&s))
            .ok();
        match worker {
            Some(w) => Pool {
                shared: Some(shared),
                worker: Some(w),
                generation: 0,
            },
            // No thread to be had: run both parts here.
            None => Pool {
                shared: None,
                worker: None,
                generation: 0,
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

    /// Runs `f(0)` and `f(1)`, concurrently when there is a worker; returns when both are done.
    pub fn run2(&mut self, f: &(dyn Fn(usize) + Sync)) {
        let Some(sh) = &self.shared else {
            f(0);
            f(1);
            return;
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
        struct Wait<'a>(&'a Shared, u64);
        impl Drop for Wait<'_> {
            fn drop(&mut self) {
                while self.0.done.load(Ordering::Acquire) != self.1 {
                    std::hint::spin_loop();
                }
            }
        }
        let wait = Wait(sh, g);
        f(0);
        drop(wait);
        if sh.panicked.swap(false, Ordering::AcqRel) {
            panic!("a CPU backend worker panicked (see the message above)");
        }
    }
}

fn worker_loop(sh: &Shared) {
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
            if idle < SPIN {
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
        // SAFETY: the caller wrote `job` before bumping `posted` (Acquire above) and keeps the
        // closure alive until we store `done`.
        let job = unsafe { (*sh.job.get()).expect("posted without a job") };
        // SAFETY: see above.
        let f = unsafe { &*job };
        if std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(1))).is_err() {
            sh.panicked.store(true, Ordering::Release);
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

    #[test]
    fn both_parts_run_once_per_call() {
        for threads in [1, 2] {
            let mut pool = Pool::new(threads);
            let hits = [AtomicUsize::new(0), AtomicUsize::new(0)];
            for _ in 0..1000 {
                pool.run2(&|part| {
                    hits[part].fetch_add(1, Ordering::Relaxed);
                });
            }
            assert_eq!(hits[0].load(Ordering::Relaxed), 1000);
            assert_eq!(hits[1].load(Ordering::Relaxed), 1000);
        }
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
