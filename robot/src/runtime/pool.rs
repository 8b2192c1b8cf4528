//! Parallel evaluation of independent jobs (shadow runs, replays) on scoped threads: the
//! threaded [`ParallelMap`].

use crate::parallel::ParallelMap;

/// Splits a batch over `threads` scoped threads (the calling thread takes one share).
/// Threads live only for the batch: nothing outlives `run`, nothing is shared but `&`.
#[derive(Debug, Clone, Copy)]
pub struct ThreadedRunner {
    threads: usize,
}

impl ThreadedRunner {
    /// A runner with `threads` workers (at least 1).
    pub fn new(threads: usize) -> Self {
        Self {
            threads: threads.max(1),
        }
    }

    /// One worker per available core.
    pub fn per_core() -> Self {
        Self::new(std::thread::available_parallelism().map_or(1, |n| n.get()))
    }

    /// The number of workers.
    pub fn threads(&self) -> usize {
        self.threads
    }
}

impl ParallelMap for ThreadedRunner {
    /// The indices spread over the workers, interleaved (i ≡ t mod threads), which balances
    /// candidates that stop early.
    fn for_each_index(&self, n: usize, f: &(dyn Fn(usize) + Sync)) {
        let threads = self.threads.min(n);
        if threads <= 1 {
            (0..n).for_each(f);
            return;
        }
        std::thread::scope(|scope| {
            let handles: Vec<_> = (1..threads)
                .map(|t| scope.spawn(move || (t..n).step_by(threads).for_each(f)))
                .collect();
            (0..n).step_by(threads).for_each(f);
            for h in handles {
                if let Err(p) = h.join() {
                    // A panicking evaluation is a bug; re-raise it on the caller's thread.
                    std::panic::resume_unwind(p);
                }
            }
        });
    }
}

/// Runs batches on `inner`, then rests so that the time spent busy is at most `busy_frac` of
/// the wall time: a batch that took `b` is followed by a sleep of `b·(1/busy_frac − 1)`.
/// Keeps a background search from taking a whole core (on a VM with a CPU quota, passing the
/// quota freezes every thread of the VM, the 1 kHz loop included).
#[derive(Debug, Clone, Copy)]
pub struct DutyLimited<R> {
    inner: R,
    rest_per_busy: f64,
}

impl<R> DutyLimited<R> {
    /// `busy_frac` in (0, 1]; other values are taken as 1 (no rest).
    pub fn new(inner: R, busy_frac: f64) -> Self {
        let rest_per_busy = if busy_frac > 0.0 && busy_frac < 1.0 {
            1.0 / busy_frac - 1.0
        } else {
            0.0
        };
        Self {
            inner,
            rest_per_busy,
        }
    }

    /// The rest after a batch that took `busy`.
    pub fn rest_after(&self, busy: std::time::Duration) -> std::time::Duration {
        busy.mul_f64(self.rest_per_busy)
    }
}

impl<R: ParallelMap> ParallelMap for DutyLimited<R> {
    fn for_each_index(&self, n: usize, f: &(dyn Fn(usize) + Sync)) {
        let start = std::time::Instant::now();
        self.inner.for_each_index(n, f);
        let rest = self.rest_after(start.elapsed());
        if !rest.is_zero() {
            std::thread::sleep(rest);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parallel::MapInto;
    use crate::tuning::filtration::Evaluation;
    use std::time::Duration;

    #[test]
    fn duty_limit_rests_in_proportion_and_passes_results_through() {
        let ms = Duration::from_millis;
        assert_eq!(
            DutyLimited::new(SerialRunnerStub, 0.5).rest_after(ms(10)),
            ms(10)
        );
        assert_eq!(
            DutyLimited::new(SerialRunnerStub, 0.25).rest_after(ms(10)),
            ms(30)
        );
        for no_rest in [1.0, 0.0, -0.5, 2.0, f64::NAN] {
            assert_eq!(
                DutyLimited::new(SerialRunnerStub, no_rest).rest_after(ms(10)),
                ms(0)
            );
        }
        let r = DutyLimited::new(ThreadedRunner::new(2), 1.0);
        let mut out = unset(5);
        r.map_into(&mut out, &|i| done((i * i) as f64));
        assert!(
            out.iter()
                .enumerate()
                .all(|(i, e)| e.ise_m2s == (i * i) as f64)
        );
    }

    /// A completed evaluation with ISE `ise_m2s`.
    fn done(ise_m2s: f64) -> Evaluation {
        Evaluation {
            ise_m2s,
            cut_short: false,
            rejection: None,
        }
    }

    /// `n` slots not yet written (ISE −1).
    fn unset(n: usize) -> Vec<Evaluation> {
        vec![done(-1.0); n]
    }

    /// Only for `rest_after`, which does not run anything.
    #[derive(Debug, Clone, Copy)]
    struct SerialRunnerStub;

    #[test]
    fn fills_every_slot_in_order() {
        for threads in 1..4 {
            let r = ThreadedRunner::new(threads);
            let mut out = unset(7);
            r.map_into(&mut out, &|i| done(i as f64));
            for (i, e) in out.iter().enumerate() {
                assert_eq!(e.ise_m2s, i as f64);
            }
        }
    }
}
