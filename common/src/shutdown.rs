//! Stop requests: why a station is asked to end, and how many times it was asked.
//!
//! A station ends on a stop request: SIGINT, SIGTERM, its `--duration-s` running out, the
//! operator's quit, or a thread of its own that panicked. The first request starts the
//! station's orderly end (for the robot a controlled stop of the piston, then the valve
//! centred); a second request during it cuts the orderly part short (the robot centres the
//! valve at once). [`StopRequests`] counts the requests and keeps the cause of the first; it
//! is a pair of atomics, so the 1 kHz loops read it without a lock and a signal handler
//! thread or a panicking thread can write it.
//!
//! [`StopRequests::install_signals`] starts the one thread here: it waits for SIGINT and
//! SIGTERM (signal-hook's iterator, so the handler itself only writes a pipe) and turns each
//! into a request.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, AtomicU32, Ordering};
use std::thread::JoinHandle;

/// Why a station was asked to stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopCause {
    /// SIGINT (Ctrl-C).
    Sigint,
    /// SIGTERM (a service manager, `kill`).
    Sigterm,
    /// `--duration-s` ran out.
    Duration,
    /// The operator quit (the UI's `q`).
    OperatorQuit,
    /// A thread of the station panicked.
    ThreadPanicked,
    /// A part of the station failed (the UI's terminal, for example).
    Error,
}

impl StopCause {
    fn code(self) -> u8 {
        match self {
            Self::Sigint => 1,
            Self::Sigterm => 2,
            Self::Duration => 3,
            Self::OperatorQuit => 4,
            Self::ThreadPanicked => 5,
            Self::Error => 6,
        }
    }

    fn from_code(c: u8) -> Option<Self> {
        Some(match c {
            1 => Self::Sigint,
            2 => Self::Sigterm,
            3 => Self::Duration,
            4 => Self::OperatorQuit,
            5 => Self::ThreadPanicked,
            6 => Self::Error,
            _ => return None,
        })
    }

    /// A short name for logs and events ("sigterm", "duration", ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::Sigint => "sigint",
            Self::Sigterm => "sigterm",
            Self::Duration => "duration",
            Self::OperatorQuit => "operator_quit",
            Self::ThreadPanicked => "thread_panicked",
            Self::Error => "error",
        }
    }
}

impl std::fmt::Display for StopCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Default)]
struct Inner {
    count: AtomicU32,
    first: AtomicU8,
}

/// The stop requests of one station (cheap to clone: every clone sees the same requests).
#[derive(Debug, Clone, Default)]
pub struct StopRequests(Arc<Inner>);

impl StopRequests {
    /// No request yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records a request; returns how many there are now (1 for the first).
    pub fn request(&self, cause: StopCause) -> u32 {
        // Only the first cause is kept: it is why the station ends.
        let _ = self
            .0
            .first
            .compare_exchange(0, cause.code(), Ordering::AcqRel, Ordering::Acquire);
        self.0
            .count
            .fetch_add(1, Ordering::AcqRel)
            .saturating_add(1)
    }

    /// How many requests were made.
    pub fn count(&self) -> u32 {
        self.0.count.load(Ordering::Acquire)
    }

    /// Whether at least one request was made.
    pub fn requested(&self) -> bool {
        self.count() > 0
    }

    /// The cause of the first request.
    pub fn first_cause(&self) -> Option<StopCause> {
        StopCause::from_code(self.0.first.load(Ordering::Acquire))
    }

    /// Turns every SIGINT and SIGTERM into a request, on a thread of its own that lives as
    /// long as the process. Call once per process.
    pub fn install_signals(&self) -> std::io::Result<JoinHandle<()>> {
        use signal_hook::consts::{SIGINT, SIGTERM};
        let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])?;
        let requests = self.clone();
        std::thread::Builder::new()
            .name("signals".into())
            .spawn(move || {
                for sig in signals.forever() {
                    let cause = if sig == SIGINT {
                        StopCause::Sigint
                    } else {
                        StopCause::Sigterm
                    };
                    let n = requests.request(cause);
                    if n == 1 {
                        tracing::info!(%cause, "stop requested");
                    } else {
                        tracing::warn!(%cause, requests = n, "stop requested again");
                    }
                }
            })
    }

    /// A guard for a thread of the station: if the thread unwinds from a panic, dropping the
    /// guard records a [`StopCause::ThreadPanicked`] request, so the station ends in order
    /// instead of running on without the thread.
    pub fn panic_guard(&self, thread: &'static str) -> PanicGuard {
        PanicGuard {
            requests: self.clone(),
            thread,
        }
    }
}

/// See [`StopRequests::panic_guard`].
#[derive(Debug)]
pub struct PanicGuard {
    requests: StopRequests,
    thread: &'static str,
}

impl Drop for PanicGuard {
    fn drop(&mut self) {
        if std::thread::panicking() {
            tracing::error!(
                thread = self.thread,
                "thread panicked: stopping the station"
            );
            self.requests.request(StopCause::ThreadPanicked);
        }
    }
}

/// How waiting for a thread ended.
#[derive(Debug, PartialEq, Eq)]
pub enum Joined<T> {
    /// It ended with this value.
    Done(T),
    /// It panicked.
    Panicked,
    /// It was still running at the deadline (it is left behind; the process exit ends it).
    TimedOut,
}

/// Waits for `handle`'s thread until `deadline`, checking every millisecond.
pub fn join_until<T>(handle: JoinHandle<T>, deadline: std::time::Instant) -> Joined<T> {
    loop {
        if handle.is_finished() {
            return match handle.join() {
                Ok(v) => Joined::Done(v),
                Err(_) => Joined::Panicked,
            };
        }
        let now = std::time::Instant::now();
        if now >= deadline {
            return Joined::TimedOut;
        }
        std::thread::sleep((deadline - now).min(std::time::Duration::from_millis(1)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_requests_and_keeps_the_first_cause() {
        let r = StopRequests::new();
        assert!(!r.requested());
        assert_eq!(r.first_cause(), None);
        assert_eq!(r.request(StopCause::Duration), 1);
        let clone = r.clone();
        assert_eq!(clone.request(StopCause::Sigterm), 2);
        assert_eq!(r.count(), 2);
        assert_eq!(r.first_cause(), Some(StopCause::Duration));
        assert_eq!(StopCause::Sigterm.to_string(), "sigterm");
    }

    #[test]
    fn a_panicking_thread_requests_a_stop_and_a_clean_one_does_not() {
        let r = StopRequests::new();
        let g = r.panic_guard("clean");
        std::thread::scope(|s| {
            s.spawn(move || drop(g));
        });
        assert_eq!(r.count(), 0);
        let g = r.panic_guard("worker");
        let joined = std::thread::spawn(move || {
            let _g = g;
            std::panic::panic_any("boom");
        })
        .join();
        assert!(joined.is_err());
        assert_eq!(r.count(), 1);
        assert_eq!(r.first_cause(), Some(StopCause::ThreadPanicked));
    }

    #[test]
    fn join_until_returns_the_value_or_gives_up_at_the_deadline() {
        use std::time::{Duration, Instant};
        let h = std::thread::spawn(|| 7);
        assert_eq!(
            join_until(h, Instant::now() + Duration::from_secs(60)),
            Joined::Done(7)
        );
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        // Blocked until the sender goes: still running at a deadline already passed.
        let h = std::thread::spawn(move || rx.recv().is_err());
        assert_eq!(join_until(h, Instant::now()), Joined::TimedOut);
        drop(tx);
        let h = std::thread::spawn(|| std::panic::panic_any("boom"));
        assert_eq!(
            join_until::<()>(h, Instant::now() + Duration::from_secs(60)),
            Joined::Panicked
        );
    }

    #[test]
    fn every_cause_round_trips_through_its_code() {
        for c in [
            StopCause::Sigint,
            StopCause::Sigterm,
            StopCause::Duration,
            StopCause::OperatorQuit,
            StopCause::ThreadPanicked,
            StopCause::Error,
        ] {
            assert_eq!(StopCause::from_code(c.code()), Some(c));
        }
        assert_eq!(StopCause::from_code(0), None);
    }
}
