//! Precise release timing: the release threads sleep until [`SPIN_MARGIN`] before a release
//! time, then spin to it; a stop signal wakes every sleeper at once.

use std::io;
use std::sync::{Condvar, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Instant;

use tracing::warn;

use super::{SPIN_HOT, SPIN_MARGIN};

/// Busy-waits until `deadline`, never longer than [`SPIN_MARGIN`] (callers
/// sleep first). Yields the CPU while more than [`SPIN_HOT`] remains so that a
/// spinning release thread does not starve other threads on a small machine.
pub(super) fn spin_until(deadline: Instant) {
    let deadline = deadline.min(Instant::now() + SPIN_MARGIN);
    loop {
        let now = Instant::now();
        if now >= deadline {
            return;
        }
        if deadline - now > SPIN_HOT {
            std::thread::yield_now();
        } else {
            std::hint::spin_loop();
        }
    }
}

/// A stop flag that release threads can sleep on.
#[derive(Debug, Default)]
pub(super) struct StopSignal {
    stopped: Mutex<bool>,
    wake: Condvar,
}

impl StopSignal {
    /// Sets the flag and wakes every sleeper.
    pub(super) fn stop(&self) {
        *self.stopped.lock().unwrap_or_else(PoisonError::into_inner) = true;
        self.wake.notify_all();
    }

    pub(super) fn is_stopped(&self) -> bool {
        *self.stopped.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Sleeps until `deadline` with sub-millisecond precision: an OS sleep
    /// until [`SPIN_MARGIN`] before it, then a short spin. Returns `false`
    /// (early) if the flag is set first.
    pub(super) fn sleep_until(&self, deadline: Instant) -> bool {
        let mut stopped = self.stopped.lock().unwrap_or_else(PoisonError::into_inner);
        loop {
            if *stopped {
                return false;
            }
            let now = Instant::now();
            if now + SPIN_MARGIN >= deadline {
                break;
            }
            let nap = deadline - now - SPIN_MARGIN;
            stopped = match self.wake.wait_timeout(stopped, nap) {
                Ok((guard, _)) => guard,
                Err(poisoned) => poisoned.into_inner().0,
            };
        }
        drop(stopped);
        spin_until(deadline);
        true
    }
}

/// Joins proxy threads without blocking the async runtime.
pub(super) async fn join_threads(threads: Vec<JoinHandle<()>>) {
    if threads.is_empty() {
        return;
    }
    let joined = tokio::task::spawn_blocking(move || {
        threads.into_iter().filter_map(|t| t.join().err()).count()
    })
    .await;
    match joined {
        Ok(0) => {}
        Ok(panicked) => warn!(panicked, "proxy threads panicked"),
        Err(e) => warn!(error = %e, "joining proxy threads failed"),
    }
}

/// Spawns a named proxy thread.
pub(super) fn spawn_thread(
    name: String,
    f: impl FnOnce() + Send + 'static,
) -> io::Result<JoinHandle<()>> {
    std::thread::Builder::new().name(name).spawn(f)
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::time::Duration;

    use super::*;

    #[test]
    fn sleep_until_never_wakes_early() {
        // How late it wakes is a matter for a benchmark (a busy machine deschedules us);
        // what must hold everywhere is that it never releases before the deadline.
        let stop = StopSignal::default();
        for _ in 0..20 {
            let deadline = Instant::now() + Duration::from_millis(3);
            assert!(stop.sleep_until(deadline));
            assert!(Instant::now() >= deadline, "woke before the deadline");
        }
    }

    #[test]
    fn sleep_until_returns_early_when_stopped() {
        let stop = Arc::new(StopSignal::default());
        let s = Arc::clone(&stop);
        let t0 = Instant::now();
        let sleeper =
            std::thread::spawn(move || s.sleep_until(Instant::now() + Duration::from_secs(60)));
        stop.stop();
        assert!(!sleeper.join().unwrap());
        assert!(t0.elapsed() < Duration::from_secs(10));
    }

    #[test]
    fn spin_until_is_bounded() {
        let t0 = Instant::now();
        spin_until(t0 + Duration::from_secs(3600));
        assert!(t0.elapsed() < Duration::from_millis(100));
    }
}
