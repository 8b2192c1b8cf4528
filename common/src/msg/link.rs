//! The link's health as a station's monitor judges it, and the 10 Hz report of its figures.

use serde::{Deserialize, Serialize};

use super::checks::{InvalidValue, in_range, non_negative};
use super::station::Station;

/// Health of the link as judged by the reporting station's monitor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum LinkState {
    /// RTT, jitter, loss and staleness within thresholds.
    Healthy,
    /// Past a threshold: the robot limits speed, the operator is shown it.
    Degraded,
    /// No fresh traffic (or liveliness lost): controlled stop / force fade.
    Lost,
}

/// Link statistics of one station, published at 10 Hz by both.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinkReport {
    /// The reporting station.
    pub station: Station,
    /// Report time, reporting station's clock (ns).
    pub t_ns: u64,
    /// Link state per the station's monitor.
    pub state: LinkState,
    /// RTT median (µs), >= 0 (0 when no sample yet).
    pub rtt_p50_us: f64,
    /// RTT 99th percentile (µs), >= 0.
    pub rtt_p99_us: f64,
    /// RTT 99.9th percentile (µs), >= 0.
    pub rtt_p999_us: f64,
    /// Latest RTT (µs), >= 0.
    pub rtt_last_us: f64,
    /// RTT jitter (µs), >= 0: RFC 3550's estimator `J += (|D| − J)/16` applied to the
    /// difference `D` between successive round-trip times (not to one-way transit times,
    /// which need synchronised clocks).
    pub jitter_us: f64,
    /// Fraction of messages lost, in `[0, 1]`.
    pub loss_frac: f64,
    /// Age of the newest received message (ms), >= 0.
    pub stale_ms: f64,
    /// Messages received.
    pub received: u64,
    /// Messages lost (sequence gaps).
    pub lost: u64,
    /// Payloads refused by the codec.
    pub decode_errors: u64,
    /// Control-loop periods that overran.
    pub loop_overruns: u64,
    /// Control-loop wake-up lateness, 99th percentile (µs), >= 0.
    #[serde(alias = "loop_jitter_p99_us")]
    pub loop_late_p99_us: f64,
    /// Control-loop wake-up lateness, maximum (µs), >= 0.
    #[serde(alias = "loop_jitter_max_us")]
    pub loop_late_max_us: f64,
}

impl LinkReport {
    /// Checks every float is finite and >= 0, and `loss_frac` in `[0, 1]`.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        non_negative("link.rtt_p50_us", self.rtt_p50_us)?;
        non_negative("link.rtt_p99_us", self.rtt_p99_us)?;
        non_negative("link.rtt_p999_us", self.rtt_p999_us)?;
        non_negative("link.rtt_last_us", self.rtt_last_us)?;
        non_negative("link.jitter_us", self.jitter_us)?;
        in_range("link.loss_frac", self.loss_frac, 0.0, 1.0)?;
        non_negative("link.stale_ms", self.stale_ms)?;
        non_negative("link.loop_late_p99_us", self.loop_late_p99_us)?;
        non_negative("link.loop_late_max_us", self.loop_late_max_us)
    }
}
