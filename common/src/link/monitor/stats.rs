//! [`LinkStats`]: a snapshot of a [`LinkMonitor`](super::LinkMonitor)'s figures, and the wire
//! report made of it.

use serde::{Deserialize, Serialize};

use crate::msg::{LinkReport, LinkState, Station};

/// A snapshot of the link metrics, e.g. for a 10 Hz report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinkStats {
    /// State after the last [`LinkMonitor::poll`](super::LinkMonitor::poll).
    pub state: LinkState,
    /// Median RTT (us) of the histogram; 0 when it holds no sample.
    pub rtt_p50_us: f64,
    /// 99th percentile RTT (us); 0 when empty.
    pub rtt_p99_us: f64,
    /// 99.9th percentile RTT (us); 0 when empty.
    pub rtt_p999_us: f64,
    /// Last valid RTT sample (us); 0 before the first.
    pub rtt_last_us: f64,
    /// Smoothed RTT (us) the state machine uses; 0 before the first sample.
    pub rtt_smoothed_us: f64,
    /// RTT jitter (us): RFC 3550's estimator over successive round-trip times.
    pub jitter_us: f64,
    /// Fraction of the loss window not received (0..1).
    pub loss_frac: f64,
    /// Time since the last arrival (ms); `INFINITY` if nothing was ever heard or `now_s`
    /// is not finite; 0 if `now_s` is earlier than the last arrival.
    pub stale_ms: f64,
    /// Messages seen, duplicates and reordered ones included.
    pub received: u64,
    /// Messages currently counted lost (late arrivals inside the window are subtracted).
    pub lost: u64,
    /// Repeats of a sequence number already received.
    pub duplicates: u64,
    /// Late arrivals (sequence number below the highest seen, not a duplicate).
    pub reordered: u64,
    /// Times the sequence tracking restarted (peer restart, huge jump).
    pub seq_resets: u64,
    /// RTT samples ignored because they were NaN, infinite or negative.
    pub rtt_invalid: u64,
}

impl LinkStats {
    /// The wire report of these statistics (non-finite figures become 0: a report always
    /// validates), with the sender's loop counters (zeros where the station has no 1 kHz loop).
    pub fn to_report(
        &self,
        station: Station,
        t_ns: u64,
        decode_errors: u64,
        loop_overruns: u64,
        loop_late_p99_us: f64,
        loop_late_max_us: f64,
    ) -> LinkReport {
        let fin = |v: f64| if v.is_finite() { v.max(0.0) } else { 0.0 };
        LinkReport {
            station,
            t_ns,
            state: self.state,
            rtt_p50_us: fin(self.rtt_p50_us),
            rtt_p99_us: fin(self.rtt_p99_us),
            rtt_p999_us: fin(self.rtt_p999_us),
            rtt_last_us: fin(self.rtt_last_us),
            jitter_us: fin(self.jitter_us),
            loss_frac: fin(self.loss_frac).min(1.0),
            stale_ms: fin(self.stale_ms),
            received: self.received,
            lost: self.lost,
            decode_errors,
            loop_overruns,
            loop_late_p99_us: fin(loop_late_p99_us),
            loop_late_max_us: fin(loop_late_max_us),
        }
    }
}
