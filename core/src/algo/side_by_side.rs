//! Trainers timed in turns in one process, so that two settings are compared under the same
//! noise.
//!
//! On a shared host the rate of one run moves by ±30% from run to run, and on a busy one the
//! one-thread rows of separate `visor bench train` runs moved as much as the two-thread rows did:
//! separate runs could not tell whether two threads beat one beside a busy process. Trainers
//! that take short turns, in an order that alternates each round (A B, B A, A B, ...), see the
//! same machine within milliseconds of each other; the ratio of their times in each round is a
//! paired measurement whose spread says how far the result can be trusted.
//!
//! Each entrant has its own backend, so a split's state (its probes, its chosen mode) carries
//! from one of its turns to the next exactly as it would in a run of its own. Turns only
//! interleave steps, so every trainer ends with the bits it would have alone.

use std::time::Instant;

use super::trainer::Trainer;
use crate::error::{Error, Result};
use crate::tensor::Backend;

/// One contender: a trainer and the backend it runs on.
pub struct Entrant<B: Backend> {
    pub be: B,
    pub trainer: Trainer<B>,
}

/// How the turns are cut. They start where each trainer stands: warm the trainers up first
/// (caches, a split's first probe), so that the first round is not charged for it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Turns {
    /// Rounds; each gives every entrant one turn.
    pub rounds: usize,
    /// Gradient steps in one turn.
    pub steps: u64,
}

/// What the rounds measured.
#[derive(Clone, Debug, PartialEq)]
pub struct SideBySide {
    /// Gradient steps in one turn.
    pub steps: u64,
    /// `secs[r][i]`: entrant `i`'s time for its turn of round `r`.
    pub secs: Vec<Vec<f64>>,
}

/// The spread of paired ratios, one per round.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Spread {
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

impl SideBySide {
    /// Entrant `i`'s steps/s over all its turns.
    pub fn steps_per_s(&self, i: usize) -> f64 {
        let secs: f64 = self.secs.iter().map(|r| r[i]).sum();
        (self.secs.len() as u64 * self.steps) as f64 / secs
    }

    /// Entrant `i`'s rate over entrant `base`'s, over all turns.
    pub fn ratio(&self, i: usize, base: usize) -> f64 {
        self.steps_per_s(i) / self.steps_per_s(base)
    }

    /// Entrant `i`'s rate over entrant `base`'s in each round.
    pub fn round_ratios(&self, i: usize, base: usize) -> Vec<f64> {
        self.secs.iter().map(|r| r[base] / r[i]).collect()
    }

    /// Median, least and greatest of [`SideBySide::round_ratios`].
    pub fn spread(&self, i: usize, base: usize) -> Spread {
        let mut r = self.round_ratios(i, base);
        r.sort_by(f64::total_cmp);
        let n = r.len();
        let median = if n % 2 == 1 {
            r[n / 2]
        } else {
            0.5 * (r[n / 2 - 1] + r[n / 2])
        };
        Spread {
            median,
            min: r[0],
            max: r[n - 1],
        }
    }
}

/// The order of round `r`: forwards in even rounds, backwards in odd ones, so that no entrant
/// always runs just after the same one (or always first, on a cache another has just filled).
pub fn round_order(r: usize, n: usize) -> Vec<usize> {
    if r.is_multiple_of(2) {
        (0..n).collect()
    } else {
        (0..n).rev().collect()
    }
}

/// Trains `turns.rounds` rounds of one `turns.steps`-step turn per entrant, timing every turn
/// (up to the backend's `sync`).
pub fn side_by_side<B: Backend>(entrants: &mut [Entrant<B>], turns: Turns) -> Result<SideBySide> {
    if entrants.len() < 2 {
        return Err(Error::config(
            "entrants",
            format!(
                "a side-by-side run compares two or more, got {}",
                entrants.len()
            ),
        ));
    }
    if turns.rounds == 0 || turns.steps == 0 {
        return Err(Error::config(
            "turns",
            format!(
                "needs at least one round of at least one step (got {} rounds of {} steps)",
                turns.rounds, turns.steps
            ),
        ));
    }
    let n = entrants.len();
    let mut secs = vec![vec![0.0; n]; turns.rounds];
    for (r, row) in secs.iter_mut().enumerate() {
        for i in round_order(r, n) {
            let e = &mut entrants[i];
            let to = e.trainer.step + turns.steps;
            let t0 = Instant::now();
            e.trainer.train_to(&mut e.be, to);
            e.be.sync();
            row[i] = t0.elapsed().as_secs_f64();
        }
    }
    for (i, e) in entrants.iter_mut().enumerate() {
        if let Some(err) = e.be.error() {
            return Err(Error::config("backend", format!("entrant {i}: {err}")));
        }
    }
    Ok(SideBySide {
        steps: turns.steps,
        secs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::TrainConfig;
    use crate::tensor::Cpu;
    use crate::tensor::conformance::toy_transitions;

    fn entrant(threads: usize) -> Entrant<Cpu> {
        let cfg = TrainConfig {
            batch: 8,
            critics: 3,
            hidden: vec![16, 16],
            ..TrainConfig::default()
        };
        let mut be = Cpu::with_threads(threads);
        let trainer = Trainer::new(&mut be, cfg, 1, &toy_transitions(64), 0.05).unwrap();
        Entrant { be, trainer }
    }

    #[test]
    fn rounds_alternate_their_order() {
        assert_eq!(round_order(0, 3), [0, 1, 2]);
        assert_eq!(round_order(1, 3), [2, 1, 0]);
        assert_eq!(round_order(2, 2), [0, 1]);
    }

    /// Turns interleave steps and change nothing else: a one-thread and a two-thread trainer
    /// timed side by side end with the bits of a trainer that ran alone.
    #[test]
    fn turns_train_each_entrant_as_it_would_alone() {
        let mut es = vec![entrant(1), entrant(2)];
        for e in &mut es {
            e.trainer.train_to(&mut e.be, 3);
        }
        let turns = Turns {
            rounds: 4,
            steps: 5,
        };
        let m = side_by_side(&mut es, turns).unwrap();
        assert_eq!(m.secs.len(), 4);
        assert!(m.secs.iter().flatten().all(|&s| s > 0.0), "{:?}", m.secs);
        let mut alone = entrant(1);
        alone.trainer.train_to(&mut alone.be, 23);
        let rig = crate::Rig::preset("puma560").unwrap().spec();
        let want = alone.trainer.policy(&mut alone.be, 0, &rig);
        for e in &mut es {
            assert_eq!(e.trainer.step, 23);
            assert_eq!(e.trainer.policy(&mut e.be, 0, &rig), want);
        }
    }

    #[test]
    fn ratios_are_paired_by_round() {
        let m = SideBySide {
            steps: 10,
            secs: vec![vec![1.0, 0.5], vec![2.0, 2.5], vec![1.0, 1.0]],
        };
        assert_eq!(m.round_ratios(1, 0), [2.0, 0.8, 1.0]);
        let s = m.spread(1, 0);
        assert_eq!((s.median, s.min, s.max), (1.0, 0.8, 2.0));
        assert!((m.steps_per_s(0) - 30.0 / 4.0).abs() < 1e-12);
        assert!((m.ratio(1, 0) - 4.0 / 4.0).abs() < 1e-12);
        let even = SideBySide {
            steps: 1,
            secs: vec![vec![1.0, 0.5], vec![1.0, 4.0]],
        };
        assert_eq!(even.spread(1, 0).median, (2.0 + 0.25) / 2.0);
    }

    #[test]
    fn fewer_than_two_entrants_or_empty_turns_are_refused() {
        let turns = Turns {
            rounds: 1,
            steps: 1,
        };
        let e = side_by_side(&mut [entrant(1)], turns).unwrap_err();
        assert!(e.to_string().contains("two or more, got 1"), "{e}");
        let mut es = [entrant(1), entrant(1)];
        for (rounds, steps) in [(0, 1), (1, 0)] {
            let t = Turns { rounds, steps };
            let e = side_by_side(&mut es, t).unwrap_err();
            assert!(e.to_string().contains("at least one round"), "{e}");
        }
    }
}
