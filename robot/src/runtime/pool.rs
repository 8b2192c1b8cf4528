//! Parallel evaluation of independent shadow runs on scoped threads.

use crate::tuning::shadow::{BatchRunner, Evaluation};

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

impl BatchRunner for ThreadedRunner {
    fn run(&self, out: &mut [Evaluation], f: &(dyn Fn(usize) -> Evaluation + Sync)) {
        let n = out.len();
        if self.threads == 1 || n < 2 {
            for (i, o) in out.iter_mut().enumerate() {
                *o = f(i);
            }
            return;
        }
        // Interleaved assignment (i ≡ t mod threads) balances candidates that stop early.
        let threads = self.threads.min(n);
        let mut shares: Vec<Vec<(usize, Evaluation)>> = Vec::with_capacity(threads);
        std::thread::scope(|scope| {
            let handles: Vec<_> = (1..threads)
                .map(|t| {
                    scope.spawn(move || {
                        (t..n)
                            .step_by(threads)
                            .map(|i| (i, f(i)))
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            shares.push((0..n).step_by(threads).map(|i| (i, f(i))).collect());
            for h in handles {
                match h.join() {
                    Ok(v) => shares.push(v),
                    // A panicking evaluation is a bug; re-raise it on the caller's thread.
                    Err(p) => std::panic::resume_unwind(p),
                }
            }
        });
        for (i, e) in shares.into_iter().flatten() {
            out[i] = e;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fills_every_slot_in_order() {
        for threads in 1..4 {
            let r = ThreadedRunner::new(threads);
            let mut out = vec![
                Evaluation {
                    ise_m2s: -1.0,
                    cut_short: false,
                    rejection: None
                };
                7
            ];
            r.run(&mut out, &|i| Evaluation {
                ise_m2s: i as f64,
                cut_short: false,
                rejection: None,
            });
            for (i, e) in out.iter().enumerate() {
                assert_eq!(e.ise_m2s, i as f64);
            }
        }
    }
}
