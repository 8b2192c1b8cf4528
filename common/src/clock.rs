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
    fn monotonic_clock_never_decreases() {
        let c = MonotonicClock::new();
        let a = c.now_s();
        let b = c.now_s();
        assert!(b >= a);
    }
}
