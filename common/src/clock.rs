//! Time as an input, and the one pacer of the periodic threads.
//!
//! Pure logic (physics, control, safety, link monitoring) never reads the OS
//! clock: it is handed the time. Runtimes use [`MonotonicClock`]; tests use
//! [`ManualClock`] and advance it by hand.
//!
//! [`Pacer`] runs a thread on absolute deadlines (tick k is due at start + k·period, so
//! timing errors never accumulate), records how late each wake-up was ([`Lateness`]) and
//! applies one policy after a stall ([`AfterStall`]): the robot's 1 kHz loop, the operator's
//! loop and the CPU probe all use it. A wake-up's delay past its deadline is its *lateness*
//! everywhere (fields, reports, UI); *jitter* is only the link's RFC 3550 figure.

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

/// A wake-up more than this after its due time is a **stall** of the thread that woke \[s\].
/// Well above a loop's ordinary wake-up lateness (a p99 of a fraction of a millisecond, see
/// docs/MEASUREMENTS.md), so ordinary lateness never counts as a stall.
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

    /// The longest stall so far \[s\].
    pub fn longest_stall_s(&self) -> f64 {
        self.longest_stall_s
    }
}

/// What a paced thread does after waking more than a period late.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AfterStall {
    /// Run the missed ticks back to back, each on its own index (the robot's loop: its plant's
    /// time is its tick count).
    CatchUp,
    /// Skip them: the tick that runs is the last one whose deadline has passed, and the
    /// skipped ones are counted (the operator's loop and the CPU probe: a missed tick is worth
    /// nothing late).
    Skip,
}

/// The index of the tick to run and the ticks skipped, for a wake-up `late_s` after the
/// deadline of tick `due` with period `period_s` (pure).
pub fn plan_tick(due: u64, late_s: f64, period_s: f64, after: AfterStall) -> (u64, u64) {
    // NaN compares false: no stall.
    let stalled = period_s > 0.0 && late_s > period_s;
    if after == AfterStall::CatchUp || !stalled {
        return (due, 0);
    }
    // `as` saturates; a wake-up that late is a stall of its own, counted once.
    let behind = (late_s / period_s).floor() as u64;
    (due.saturating_add(behind), behind)
}

/// Bounds of the lateness histogram [µs]: 1 µs to 60 s.
const LATENESS_MAX_US: u64 = 60_000_000;

/// How late a periodic thread woke (pure accounting; times are arguments).
#[derive(Debug, Clone)]
pub struct Lateness {
    /// Lateness of every wake-up [µs] (None only if the constant bounds were refused).
    hist: Option<hdrhistogram::Histogram<u64>>,
    max_us: u64,
    overruns: u64,
    skipped: u64,
}

impl Default for Lateness {
    fn default() -> Self {
        Self::new()
    }
}

impl Lateness {
    /// Nothing recorded yet.
    pub fn new() -> Self {
        Self {
            hist: hdrhistogram::Histogram::new_with_bounds(1, LATENESS_MAX_US, 3).ok(),
            max_us: 0,
            overruns: 0,
            skipped: 0,
        }
    }

    /// A wake-up `late_s` after its deadline for a thread of period `period_s`, after which
    /// `skipped` ticks were skipped. Returns whether it was an overrun (later than a period).
    /// An early or non-finite lateness counts as on time.
    pub fn record(&mut self, late_s: f64, period_s: f64, skipped: u64) -> bool {
        let late_s = if late_s.is_finite() {
            late_s.max(0.0)
        } else {
            0.0
        };
        let us = ((late_s * 1e6) as u64).min(LATENESS_MAX_US);
        if let Some(h) = self.hist.as_mut() {
            h.saturating_record(us.max(1));
        }
        self.max_us = self.max_us.max(us);
        self.skipped = self.skipped.saturating_add(skipped);
        let overrun = late_s > period_s;
        if overrun {
            self.overruns += 1;
        }
        overrun
    }

    /// Wake-ups recorded.
    pub fn wakeups(&self) -> u64 {
        self.hist.as_ref().map_or(0, hdrhistogram::Histogram::len)
    }

    /// The lateness at quantile `q` in [0, 1] \[µs\] (0 before any wake-up).
    pub fn quantile_us(&self, q: f64) -> u64 {
        self.hist
            .as_ref()
            .filter(|h| !h.is_empty())
            .map_or(0, |h| h.value_at_quantile(q))
    }

    /// The largest lateness \[µs\].
    pub fn max_us(&self) -> u64 {
        self.max_us
    }

    /// Wake-ups later than a whole period.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Ticks skipped after stalls ([`AfterStall::Skip`]).
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
}

/// One wake-up of a [`Pacer`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wake {
    /// The tick to run now.
    pub tick: u64,
    /// The deadline the thread slept for (that of the tick due, before any skip).
    pub deadline: Instant,
    /// When it woke.
    pub woke: Instant,
    /// How late it woke \[s\].
    pub late_s: f64,
    /// Later than a whole period.
    pub overrun: bool,
    /// Ticks skipped before this one ([`AfterStall::Skip`]).
    pub skipped: u64,
}

/// Wakes a thread on absolute deadlines `start + k·period` and records its lateness.
#[derive(Debug, Clone)]
pub struct Pacer {
    start: Instant,
    period: Duration,
    period_s: f64,
    next: u64,
    after: AfterStall,
    lateness: Lateness,
}

impl Pacer {
    /// Tick 0 is due now.
    pub fn new(period: Duration, after: AfterStall) -> Self {
        Self::starting_at(Instant::now(), period, after)
    }

    /// Tick 0 is due at `start`.
    pub fn starting_at(start: Instant, period: Duration, after: AfterStall) -> Self {
        Self {
            start,
            period,
            period_s: period.as_secs_f64(),
            next: 0,
            after,
            lateness: Lateness::new(),
        }
    }

    /// The deadline of tick `k`.
    pub fn deadline(&self, k: u64) -> Instant {
        self.start + self.period.mul_f64(k as f64)
    }

    /// Sleeps until the next tick's deadline (not at all if it has passed), records the
    /// lateness and returns the tick to run.
    pub fn wait(&mut self) -> Wake {
        let deadline = self.deadline(self.next);
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        let woke = Instant::now();
        let late_s = woke.saturating_duration_since(deadline).as_secs_f64();
        let (tick, skipped) = plan_tick(self.next, late_s, self.period_s, self.after);
        let overrun = self.lateness.record(late_s, self.period_s, skipped);
        self.next = tick.saturating_add(1);
        Wake {
            tick,
            deadline,
            woke,
            late_s,
            overrun,
            skipped,
        }
    }

    /// The index of the tick the next [`Pacer::wait`] is due for.
    pub fn next_tick(&self) -> u64 {
        self.next
    }

    /// The lateness so far.
    pub fn lateness(&self) -> &Lateness {
        &self.lateness
    }

    /// When tick 0 was due.
    pub fn start(&self) -> Instant {
        self.start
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
    fn a_stall_is_caught_up_or_skipped_by_the_policy() {
        // 3.4 periods late on tick 10.
        assert_eq!(plan_tick(10, 3.4e-3, 1e-3, AfterStall::CatchUp), (10, 0));
        assert_eq!(plan_tick(10, 3.4e-3, 1e-3, AfterStall::Skip), (13, 3));
        // On time, or late by less than a period: nothing skipped.
        assert_eq!(plan_tick(10, 0.9e-3, 1e-3, AfterStall::Skip), (10, 0));
        assert_eq!(plan_tick(10, f64::NAN, 1e-3, AfterStall::Skip), (10, 0));
        assert_eq!(plan_tick(10, 1.0, 0.0, AfterStall::Skip), (10, 0));
        assert_eq!(
            plan_tick(u64::MAX - 1, 1e9, 1e-3, AfterStall::Skip).0,
            u64::MAX
        );
    }

    #[test]
    fn lateness_counts_overruns_skips_and_quantiles() {
        let mut l = Lateness::new();
        assert_eq!((l.wakeups(), l.quantile_us(0.99), l.max_us()), (0, 0, 0));
        for i in 0..98 {
            assert!(!l.record(f64::from(i) * 1e-6, 1e-3, 0));
        }
        assert!(l.record(2.5e-3, 1e-3, 2));
        assert!(!l.record(-1.0, 1e-3, 0), "early is on time");
        assert_eq!(l.wakeups(), 100);
        assert_eq!((l.overruns(), l.skipped(), l.max_us()), (1, 2, 2500));
        assert!(l.quantile_us(0.5) <= 50);
        assert!((2490..=2510).contains(&l.quantile_us(1.0)));
        l.record(f64::INFINITY, 1e-3, 0);
        assert_eq!(l.max_us(), 2500, "a non-finite lateness counts as on time");
    }

    #[test]
    fn the_pacer_keeps_absolute_deadlines() {
        let start = Instant::now();
        let mut p = Pacer::starting_at(start, Duration::from_millis(1), AfterStall::CatchUp);
        assert_eq!(p.deadline(5) - start, Duration::from_millis(5));
        // Tick 0 is due at the start: no sleep needed to run it.
        let w = p.wait();
        assert_eq!((w.tick, p.next_tick()), (0, 1));
        assert!(w.woke >= w.deadline);
        // A pacer whose start is long past catches up one tick at a time, or skips.
        let past = start - Duration::from_millis(100);
        let mut c = Pacer::starting_at(past, Duration::from_millis(1), AfterStall::CatchUp);
        assert_eq!((c.wait().tick, c.wait().tick), (0, 1));
        let mut s = Pacer::starting_at(past, Duration::from_millis(1), AfterStall::Skip);
        let w = s.wait();
        assert!(w.tick >= 100 && w.skipped == w.tick && w.overrun, "{w:?}");
        assert_eq!(s.lateness().skipped(), w.skipped);
    }

    #[test]
    fn monotonic_clock_never_decreases() {
        let c = MonotonicClock::new();
        let a = c.now_s();
        let b = c.now_s();
        assert!(b >= a);
    }
}
