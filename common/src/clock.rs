//! Time as an input.
//!
//! Pure logic (physics, control, safety, link monitoring) never reads the OS
//! clock: it is handed the time. Runtimes use [`MonotonicClock`]; tests use
//! [`ManualClock`] and advance it by hand.

use std::cell::Cell;
use std::time::{Duration, Instant};

/// A monotonic source of time, in seconds since an arbitrary origin.
pub trait Clock {
    /// Seconds since this clock's origin. Never decreases.
    fn now_s(&self) -> f64;
}

/// The OS monotonic clock, with its origin at construction.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    origin: Instant,
}

impl MonotonicClock {
    /// A clock whose origin is now.
    pub fn new() -> Self {
        Self {
            origin: Instant::now(),
        }
    }

    /// The elapsed time since the origin, as a [`Duration`].
    pub fn elapsed(&self) -> Duration {
        self.origin.elapsed()
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now_s(&self) -> f64 {
        self.origin.elapsed().as_secs_f64()
    }
}

/// A clock that moves only when told to: for deterministic tests of pure logic.
#[derive(Debug, Default)]
pub struct ManualClock {
    now_s: Cell<f64>,
}

impl ManualClock {
    /// A manual clock at `t0_s`.
    pub fn new(t0_s: f64) -> Self {
        Self {
            now_s: Cell::new(t0_s),
        }
    }

    /// Moves the clock forward by `dt_s` (negative steps are ignored: time is monotonic).
    pub fn advance(&self, dt_s: f64) {
        if dt_s > 0.0 {
            self.now_s.set(self.now_s.get() + dt_s);
        }
    }
}

impl Clock for ManualClock {
    fn now_s(&self) -> f64 {
        self.now_s.get()
    }
}

/// A wake-up more than this after its due time is a **stall** of the thread that woke [s].
/// Well above a loop's ordinary wake-up jitter (p99 ≈ 0.15 ms on the development VM), so
/// jitter never counts as a stall.
pub const STALL_MIN_S: f64 = 0.002;

/// Detects a periodic thread's own stalls (pure; times are arguments): a wake-up more than
/// `period + STALL_MIN_S` after the previous one means the thread was not running (a
/// descheduled vCPU, a virtual machine paused by its host) from one period after the previous
/// wake-up to this one.
///
/// Safety logic that judges the *link* by how long ago the peer was last heard uses this to
/// tell the link's silence from the station's own: see `CommandAge` in the robot and
/// [`LinkMonitor::own_stall`](crate::link::monitor::LinkMonitor::own_stall).
#[derive(Debug, Clone)]
pub struct StallDetector {
    period_s: f64,
    last_wake_s: Option<f64>,
    stalls: u64,
    longest_stall_s: f64,
}

impl StallDetector {
    /// A detector for a thread that wakes every `period_s` (non-finite or negative: 0).
    pub fn new(period_s: f64) -> StallDetector {
        StallDetector {
            period_s: if period_s.is_finite() && period_s > 0.0 {
                period_s
            } else {
                0.0
            },
            last_wake_s: None,
            stalls: 0,
            longest_stall_s: 0.0,
        }
    }

    /// A wake-up at `now_s`: the stall it ends, as `(from_s, to_s)`, if it is one. A
    /// non-finite `now_s` is ignored; a time before the previous wake-up is taken as the
    /// new previous wake-up (no stall).
    pub fn wake(&mut self, now_s: f64) -> Option<(f64, f64)> {
        if !now_s.is_finite() {
            return None;
        }
        let stall = match self.last_wake_s {
            Some(prev) if now_s - prev > self.period_s + STALL_MIN_S => {
                let from_s = prev + self.period_s;
                self.stalls += 1;
                self.longest_stall_s = self.longest_stall_s.max(now_s - from_s);
                Some((from_s, now_s))
            }
            _ => None,
        };
        self.last_wake_s = Some(now_s);
        stall
    }

    /// Stalls seen so far.
    pub fn stalls(&self) -> u64 {
        self.stalls
    }

    /// The longest stall so far [s].
    pub fn longest_stall_s(&self) -> f64 {
        self.longest_stall_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_clock_moves_only_forward() {
        let c = ManualClock::new(1.0);
        c.advance(0.5);
        c.advance(-3.0);
        assert!((c.now_s() - 1.5).abs() < 1e-12);
    }

    #[test]
    fn stall_detector_reports_late_wake_ups_only() {
        let mut d = StallDetector::new(1e-3);
        assert_eq!(d.wake(0.0), None);
        // 2.9 ms after the previous wake-up: within period + 2 ms.
        assert_eq!(d.wake(0.0029), None);
        // 65 ms later: a stall from one period after the previous wake-up to now.
        let (from, to) = d.wake(0.0679).unwrap();
        assert!((from - 0.0039).abs() < 1e-12 && (to - 0.0679).abs() < 1e-12);
        assert_eq!(d.wake(f64::NAN), None);
        assert_eq!(d.wake(0.0), None, "time going back is no stall");
        assert_eq!(d.wake(0.001), None);
        assert_eq!(d.stalls(), 1);
        assert!((d.longest_stall_s() - 0.064).abs() < 1e-12);
    }

    #[test]
    fn monotonic_clock_never_decreases() {
        let c = MonotonicClock::new();
        let a = c.now_s();
        let b = c.now_s();
        assert!(b >= a);
    }
}
