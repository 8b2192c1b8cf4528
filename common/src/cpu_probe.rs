//! A probe of the CPUs' availability to real-time threads, after `cyclictest`: one thread per
//! CPU, pinned to it at the lowest SCHED_FIFO priority (below the stations' loops, above every
//! normal thread: Zenoh's, the tuner's, the bench's), wakes every millisecond on a fixed grid of
//! deadlines and records how late it woke.
//!
//! Why the soak runs it: a station's stop for a stale command says that no command reached the
//! robot's loop for 20 ms, not why. On a CPU whose only higher-priority threads are the
//! stations' loops (a few microseconds per tick), a wake-up of this probe late by many
//! milliseconds means that CPU did not run the guest's real-time threads at all for that long:
//! on a virtual machine, the hypervisor stalled the virtual CPU (whether or not the guest's
//! kernel counts it as steal time; a nested hypervisor's is not counted), or the kernel ran a
//! non-preemptible section that long. Either way the host, not the stations, lost the time, and
//! the soak prints the probe's figure next to each unplanned stop.
//!
//! The accounting ([`CpuLateness`], [`unavailable_union_s`], [`verdict`]) is pure (it takes
//! times, it reads no clock) and is unit-tested with made-up times; [`CpuProbe`] is the thin
//! driver with the threads. `teleop-robot check-host` runs the probe alone to qualify a host;
//! the soak bench runs it beside both stations.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::clock::{AfterStall, Pacer};

/// Wake-ups later than this are kept one by one with their time (for the stops' attribution);
/// all are counted in the histogram \[s\].
pub const KEEP_LATE_S: f64 = 0.002;

/// Highest lateness the histogram records [µs] (larger values are clamped to it): 60 s.
const HIST_MAX_US: u64 = 60_000_000;

/// One CPU's wake-up lateness.
#[derive(Debug, Clone)]
pub struct CpuLateness {
    /// The CPU's number.
    pub cpu: usize,
    hist: hdrhistogram::Histogram<u64>,
    /// (deadline, lateness) of every wake-up later than [`KEEP_LATE_S`] [s].
    late: Vec<(f64, f64)>,
}

impl CpuLateness {
    /// An empty record for `cpu`.
    pub fn new(cpu: usize) -> Self {
        Self {
            cpu,
            // 3 significant digits up to 60 s: fixed bounds, so creation cannot fail.
            #[allow(clippy::expect_used)]
            hist: hdrhistogram::Histogram::new_with_bounds(1, HIST_MAX_US, 3)
                .expect("valid histogram bounds"),
            late: Vec::new(),
        }
    }

    /// A wake-up due at `deadline_s` that happened at `woke_s` (an early one counts as on
    /// time; times that are not finite are ignored).
    pub fn record(&mut self, deadline_s: f64, woke_s: f64) {
        if !(deadline_s.is_finite() && woke_s.is_finite()) {
            return;
        }
        let late_s = (woke_s - deadline_s).max(0.0);
        let late_us = ((late_s * 1e6).round() as u64).clamp(1, HIST_MAX_US);
        self.hist.saturating_record(late_us);
        if late_s > KEEP_LATE_S {
            self.late.push((deadline_s, late_s));
        }
    }

    /// Wake-ups recorded.
    pub fn wakeups(&self) -> u64 {
        self.hist.len()
    }

    /// The lateness at quantile `q` in [0, 1] \[µs\] (0 with no wake-up).
    pub fn quantile_us(&self, q: f64) -> u64 {
        if self.hist.is_empty() {
            0
        } else {
            self.hist.value_at_quantile(q.clamp(0.0, 1.0))
        }
    }

    /// The largest lateness \[s\] (0 with no wake-up later than [`KEEP_LATE_S`]).
    pub fn max_late_s(&self) -> f64 {
        self.late.iter().map(|&(_, l)| l).fold(0.0, f64::max)
    }

    /// Wake-ups later than `late_s` (counted among the kept ones: `late_s` ≥ [`KEEP_LATE_S`]).
    pub fn count_later_than(&self, late_s: f64) -> usize {
        self.late.iter().filter(|&&(_, l)| l > late_s).count()
    }

    /// The largest lateness whose interval (from its deadline to the wake-up) overlaps
    /// [`from_s`, `to_s`] \[s\]: how long this CPU was unavailable around that window (0 if it
    /// never was for more than [`KEEP_LATE_S`]).
    pub fn worst_overlapping(&self, from_s: f64, to_s: f64) -> f64 {
        self.late
            .iter()
            .filter(|&&(d, l)| d <= to_s && d + l >= from_s)
            .map(|&(_, l)| l)
            .fold(0.0, f64::max)
    }
}

/// How much of [`from_s`, `to_s`] at least one of `cpus` was unavailable for more than
/// [`KEEP_LATE_S`] (the union of their late intervals, clipped to the window) \[s\]. A command on
/// its way from the operator's loop to the robot's passes through threads on any of the CPUs,
/// and a thread that was running on a stalled CPU waits out the stall there: stalls of
/// different CPUs one after the other add up on its way, overlapping ones do not.
pub fn unavailable_union_s(cpus: &[&CpuLateness], from_s: f64, to_s: f64) -> f64 {
    let mut spans: Vec<(f64, f64)> = cpus
        .iter()
        .flat_map(|c| c.late.iter())
        .map(|&(d, l)| (d.max(from_s), (d + l).min(to_s)))
        .filter(|&(a, b)| b > a)
        .collect();
    spans.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut total = 0.0;
    let mut open: Option<(f64, f64)> = None;
    for (a, b) in spans {
        open = match open {
            Some((oa, ob)) if a <= ob => Some((oa, ob.max(b))),
            Some((oa, ob)) => {
                total += ob - oa;
                Some((a, b))
            }
            None => Some((a, b)),
        };
    }
    total + open.map_or(0.0, |(a, b)| b - a)
}

/// Whether a host kept its CPUs available to real-time threads during a probe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    /// No CPU was unavailable for longer than the limit.
    pub fit: bool,
    /// The longest any CPU was unavailable \[s\] (0 if never more than [`KEEP_LATE_S`]).
    pub worst_s: f64,
    /// Wake-ups later than the limit, all CPUs.
    pub over_limit: usize,
}

/// Judges probe records against `limit_s` (for the robot: its `stale_ms`, since a stall that
/// long on the commands' path stops it).
pub fn verdict(cpus: &[&CpuLateness], limit_s: f64) -> Verdict {
    let over_limit = cpus.iter().map(|c| c.count_later_than(limit_s)).sum();
    Verdict {
        fit: over_limit == 0,
        worst_s: cpus.iter().map(|c| c.max_late_s()).fold(0.0, f64::max),
        over_limit,
    }
}

/// What one probe thread measured, and whether it got what it asked for.
#[derive(Debug, Clone)]
pub struct ProbeResult {
    /// The lateness record.
    pub lateness: CpuLateness,
    /// Whether the thread was pinned to its CPU.
    pub pinned: bool,
    /// Whether SCHED_FIFO was granted (without it the figure includes normal scheduling).
    pub realtime: bool,
}

/// The probe's threads, running until [`CpuProbe::stop`].
#[derive(Debug)]
pub struct CpuProbe {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<ProbeResult>>,
}

/// The CPUs this process may run on.
fn allowed_cpus() -> Vec<usize> {
    use nix::sched::{CpuSet, sched_getaffinity};
    use nix::unistd::Pid;
    match sched_getaffinity(Pid::from_raw(0)) {
        Ok(set) => (0..CpuSet::count())
            .filter(|&c| set.is_set(c).unwrap_or(false))
            .collect(),
        Err(_) => (0..std::thread::available_parallelism().map_or(1, |n| n.get())).collect(),
    }
}

fn pin_to(cpu: usize) -> bool {
    use nix::sched::{CpuSet, sched_setaffinity};
    use nix::unistd::Pid;
    let mut set = CpuSet::new();
    set.set(cpu).is_ok() && sched_setaffinity(Pid::from_raw(0), &set).is_ok()
}

impl CpuProbe {
    /// Starts one probe thread per CPU this process may use, waking every `period`; times are
    /// seconds since `t0`.
    pub fn start(t0: Instant, period: Duration) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::new();
        for cpu in allowed_cpus() {
            let stop = Arc::clone(&stop);
            threads.push(
                std::thread::Builder::new()
                    .name(format!("cpu-probe-{cpu}"))
                    .spawn(move || {
                        let pinned = pin_to(cpu);
                        let realtime = crate::sched::make_realtime(1);
                        let mut lateness = CpuLateness::new(cpu);
                        // After a stall, one late wake-up tells its length; the missed
                        // deadlines are skipped, not counted again.
                        let mut pacer =
                            Pacer::starting_at(Instant::now() + period, period, AfterStall::Skip);
                        while !stop.load(Ordering::Relaxed) {
                            let w = pacer.wait();
                            lateness.record(
                                w.deadline.duration_since(t0).as_secs_f64(),
                                w.woke.duration_since(t0).as_secs_f64(),
                            );
                        }
                        ProbeResult {
                            lateness,
                            pinned,
                            realtime,
                        }
                    })?,
            );
        }
        Ok(Self { stop, threads })
    }

    /// Stops the threads and returns their records (a thread that panicked is left out).
    pub fn stop(self) -> Vec<ProbeResult> {
        self.stop.store(true, Ordering::Relaxed);
        self.threads
            .into_iter()
            .filter_map(|h| h.join().ok())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn on_time_wake_ups_are_counted_but_not_kept() {
        let mut c = CpuLateness::new(0);
        for i in 0..1000 {
            let d = i as f64 * 1e-3;
            c.record(d, d + 50e-6);
        }
        assert_eq!(c.wakeups(), 1000);
        assert_eq!(c.max_late_s(), 0.0);
        assert_eq!(c.count_later_than(KEEP_LATE_S), 0);
        let p50 = c.quantile_us(0.5);
        assert!((49..=51).contains(&p50), "p50 {p50} us");
        assert_eq!(c.worst_overlapping(0.0, 1.0), 0.0);
    }

    #[test]
    fn a_stall_is_kept_with_its_time_and_found_by_overlap() {
        let mut c = CpuLateness::new(1);
        c.record(1.000, 1.0001);
        // Unavailable from 1.001 to 1.079: 78 ms late.
        c.record(1.001, 1.079);
        c.record(1.080, 1.0801);
        // A 3 ms one later on.
        c.record(5.000, 5.003);
        assert_eq!(c.wakeups(), 4);
        assert!((c.max_late_s() - 0.078).abs() < 1e-9);
        assert_eq!(c.count_later_than(0.020), 1);
        assert_eq!(c.count_later_than(KEEP_LATE_S), 2);
        // A window that starts inside the stall finds it; so does one that ends inside it.
        assert!((c.worst_overlapping(1.05, 1.2) - 0.078).abs() < 1e-9);
        assert!((c.worst_overlapping(0.9, 1.002) - 0.078).abs() < 1e-9);
        // Windows that miss it find only what they overlap.
        assert_eq!(c.worst_overlapping(1.08, 4.9), 0.0);
        assert!((c.worst_overlapping(4.9, 6.0) - 0.003).abs() < 1e-9);
        let p100 = c.quantile_us(1.0);
        assert!((77_900..=78_100).contains(&p100), "max {p100} us");
    }

    #[test]
    fn the_union_adds_stalls_one_after_the_other_and_merges_overlapping_ones() {
        let mut a = CpuLateness::new(0);
        let mut b = CpuLateness::new(1);
        // cpu0 unavailable 1.000..1.019, cpu1 1.030..1.036: one after the other, 25 ms.
        a.record(1.000, 1.019);
        b.record(1.030, 1.036);
        assert!((unavailable_union_s(&[&a, &b], 0.9, 1.1) - 0.025).abs() < 1e-9);
        // cpu1 also 1.010..1.025, overlapping cpu0's: the union is 1.000..1.025 + 6 ms.
        b.record(1.010, 1.025);
        assert!((unavailable_union_s(&[&a, &b], 0.9, 1.1) - 0.031).abs() < 1e-9);
        // Clipped to the window.
        assert!((unavailable_union_s(&[&a, &b], 1.005, 1.033) - 0.023).abs() < 1e-9);
        assert_eq!(unavailable_union_s(&[&a, &b], 2.0, 3.0), 0.0);
        assert_eq!(unavailable_union_s(&[], 0.0, 3.0), 0.0);
    }

    #[test]
    fn a_host_is_fit_only_if_no_cpu_was_unavailable_past_the_limit() {
        let mut a = CpuLateness::new(0);
        let mut b = CpuLateness::new(1);
        a.record(1.0, 1.004);
        b.record(1.0, 1.019);
        let v = verdict(&[&a, &b], 0.020);
        assert!(v.fit);
        assert_eq!(v.over_limit, 0);
        assert!((v.worst_s - 0.019).abs() < 1e-9);
        b.record(2.0, 2.021);
        a.record(3.0, 3.063);
        let v = verdict(&[&a, &b], 0.020);
        assert!(!v.fit);
        assert_eq!(v.over_limit, 2);
        assert!((v.worst_s - 0.063).abs() < 1e-9);
        assert!(verdict(&[], 0.020).fit);
    }

    #[test]
    fn early_and_garbage_wake_ups_do_not_count_as_late() {
        let mut c = CpuLateness::new(0);
        c.record(1.0, 0.9);
        c.record(f64::NAN, 1.0);
        c.record(1.0, f64::INFINITY);
        assert_eq!(c.wakeups(), 1);
        assert_eq!(c.max_late_s(), 0.0);
        assert_eq!(c.quantile_us(1.0), 1);
        assert_eq!(CpuLateness::new(3).quantile_us(0.99), 0);
    }

    #[test]
    fn the_probe_runs_one_thread_per_allowed_cpu_and_stops() {
        let t0 = Instant::now();
        let probe = CpuProbe::start(t0, Duration::from_millis(1)).expect("spawn");
        // Stopped at once (no sleep as synchronisation): what is checked is that every thread
        // started, pinned itself and returned its record.
        let results = probe.stop();
        assert_eq!(results.len(), allowed_cpus().len());
        let mut cpus: Vec<usize> = results.iter().map(|r| r.lateness.cpu).collect();
        cpus.sort_unstable();
        assert_eq!(cpus, allowed_cpus());
        assert!(results.iter().all(|r| r.pinned), "pinning failed");
    }
}
