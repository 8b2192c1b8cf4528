//! The RTT statistics of a [`LinkMonitor`](super::LinkMonitor), from the caller's RTT
//! samples: an HDR histogram for the percentiles, the smoothed RTT (RFC 6298 style) and the
//! jitter (RFC 3550 style over successive round trips). Pure.

use hdrhistogram::Histogram;

/// Highest RTT the histogram tracks, in microseconds (60 s).
const HIST_MAX_US: u64 = 60_000_000;

/// Gain of the smoothed RTT (RFC 6298 alpha).
const SRTT_GAIN: f64 = 1.0 / 8.0;

/// Gain of the jitter estimator (RFC 3550).
const JITTER_GAIN: f64 = 1.0 / 16.0;

/// Percentiles, smoothed RTT and jitter of the valid RTT samples; the invalid ones counted.
#[derive(Debug, Clone)]
pub(super) struct RttStats {
    /// RTT histogram in us; `None` only if the (constant) bounds were rejected, which
    /// does not happen — kept as an Option so that construction cannot panic.
    hist: Option<Histogram<u64>>,
    last_us: Option<f64>,
    srtt_us: Option<f64>,
    jitter_us: f64,
    invalid: u64,
}

impl RttStats {
    /// No sample yet.
    pub(super) fn new() -> Self {
        Self {
            hist: Histogram::new_with_bounds(1, HIST_MAX_US, 3).ok(),
            last_us: None,
            srtt_us: None,
            jitter_us: 0.0,
            invalid: 0,
        }
    }

    /// One RTT sample [s]. A NaN, infinite or negative one is counted in
    /// [`invalid`](Self::invalid) and changes nothing else; one above 60 s saturates in the
    /// histogram.
    pub(super) fn record(&mut self, rtt_s: f64) {
        if !(rtt_s.is_finite() && rtt_s >= 0.0) {
            self.invalid = self.invalid.saturating_add(1);
            return;
        }
        let us = rtt_s * 1e6;
        if let Some(h) = self.hist.as_mut() {
            // `as` saturates; the histogram saturates at 60 s.
            h.saturating_record(us.round() as u64);
        }
        if let Some(prev) = self.last_us {
            let d = (us - prev).abs();
            self.jitter_us += (d - self.jitter_us) * JITTER_GAIN;
        }
        self.srtt_us = Some(match self.srtt_us {
            None => us,
            Some(s) => s + (us - s) * SRTT_GAIN,
        });
        self.last_us = Some(us);
    }

    /// The histogram's quantile `p` [us]; 0 when it holds no sample.
    pub(super) fn quantile_us(&self, p: f64) -> f64 {
        match self.hist.as_ref() {
            Some(h) if !h.is_empty() => h.value_at_quantile(p) as f64,
            _ => 0.0,
        }
    }

    /// Empties the histogram only (the smoothed RTT and the jitter go on).
    pub(super) fn reset_histogram(&mut self) {
        if let Some(h) = self.hist.as_mut() {
            h.reset();
        }
    }

    /// The last valid sample [us]; 0 before the first.
    pub(super) fn last_us(&self) -> f64 {
        self.last_us.unwrap_or(0.0)
    }

    /// The smoothed RTT [us]; 0 before the first sample.
    pub(super) fn smoothed_us(&self) -> f64 {
        self.srtt_us.unwrap_or(0.0)
    }

    /// The jitter [us].
    pub(super) fn jitter_us(&self) -> f64 {
        self.jitter_us
    }

    /// Samples ignored because they were NaN, infinite or negative.
    pub(super) fn invalid(&self) -> u64 {
        self.invalid
    }
}
