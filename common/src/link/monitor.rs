//! Pure link monitor: message arrivals in, RTT / jitter / loss / staleness and a
//! `Healthy` / `Degraded` / `Lost` state with hysteresis out.
//!
//! Nothing here does I/O or reads a clock: every time is an argument `now_s` (seconds on
//! any monotonic time base the caller picks). No input panics: non-finite times are
//! ignored, time going backwards is tolerated, sequence numbers may wrap, repeat, reorder
//! or restart.
//!
//! # Metrics
//! * **RTT percentiles** come from an HDR histogram (1 us .. 60 s, 3 significant digits).
//!   The histogram is *cumulative* since [`LinkMonitor::new`] or the last
//!   [`LinkMonitor::reset_histogram`]; a caller that wants per-interval percentiles
//!   (e.g. per 10 Hz report) calls `reset_histogram` right after reading
//!   [`LinkMonitor::stats`]. Resetting touches only the histogram, never the state
//!   machine, the smoothed RTT, the jitter or the loss window.
//! * **Smoothed RTT** (`srtt`, RFC 6298 style, gain 1/8) is the RTT metric the state
//!   machine compares with `degraded_rtt_ms`: it follows a sustained rise within tens of
//!   samples (tens of ms at 1 kHz) yet one outlier does not degrade the link.
//! * **Jitter** is RFC 3550 style: `J += (|D| - J) / 16` with `D` the difference of two
//!   consecutive valid RTT samples, in microseconds.
//! * **Loss** is the fraction of the last `loss_window` expected sequence numbers (from
//!   the highest seen backwards) that have not arrived.
//! * **Staleness** is `now - last arrival`, less the station's own stalls since that
//!   arrival when the caller reports them ([`LinkMonitor::own_stall`]) and has allowed a
//!   discount ([`LinkMonitor::with_stall_discount_ms`]; none by default): a station whose
//!   process was not scheduled did not hear its peer because it did not run, not because
//!   the link was silent. At most the discount per silence is taken off.
//!
//! Invalid RTT samples (NaN, infinite, negative) are ignored for every metric and counted
//! in [`LinkStats::rtt_invalid`]. Valid samples above 60 s saturate in the histogram.
//!
//! # Sequence tracking
//! * `seq == highest + 1` is the normal case; a forward gap of `n` counts `n` lost.
//! * A late arrival of a sequence number still inside the window that was counted lost
//!   is **un-lost** (the loss count goes down) and counted in `reordered`.
//! * A repeat of a sequence number already received is a `duplicate`; it never counts
//!   as loss and never moves the window.
//! * A late arrival older than the start of tracking (but still within the window of the
//!   highest) counts as `reordered` and changes nothing else.
//! * **Resets**: a forward jump larger than `loss_window`, a backward jump of
//!   `loss_window` or more, or `seq == 0` after anything higher (the peer restarted; this
//!   also covers `u64` wrap-around) restart the tracking at the new sequence number
//!   with an empty window instead of counting the jump as loss. Each reset is counted
//!   in [`LinkStats::seq_resets`]. Consequence: a copy of a message delayed by more than
//!   a whole window, or a reordered seq 0, also restarts the tracking (harmless: at
//!   worst one message is counted lost once).
//!
//! # State machine
//! * **Lost** as soon as `stale_ms > lost_stale_ms` (strictly), from any state, at the
//!   next [`LinkMonitor::poll`]. The monitor starts Lost (nothing heard yet).
//! * **Lost → better**: messages must have flowed without a gap longer than
//!   `lost_stale_ms` for `recover_ms` (measured from the first arrival after the gap).
//!   The link then goes to Healthy if the metrics have also been *good* (below the
//!   hysteresis thresholds) for `recover_ms`, else to Degraded.
//! * **Healthy → Degraded** immediately when any metric is *bad*: `srtt > degraded_rtt_ms`,
//!   `jitter > degraded_jitter_ms` or `loss > degraded_loss_frac`.
//! * **Degraded → Healthy** only after every metric has stayed *good* (strictly below
//!   `threshold * (1 - hysteresis_frac)`) continuously for `recover_ms`.
//!
//! "Continuously" is judged at the `poll` calls: the caller polls every tick.
//!
//! One file, over 600 lines: the state machine and the metrics read and update the same arrival
//! bookkeeping in one `on_*` call; split apart, each half would need the other's internals.

use crate::config::{Invalid, Validate, non_negative, positive};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Largest accepted `loss_window` (messages); bounds the monitor's memory.
pub const MAX_LOSS_WINDOW: usize = 1_000_000;

/// Highest RTT the histogram tracks, in microseconds (60 s).
const HIST_MAX_US: u64 = 60_000_000;

/// Gain of the smoothed RTT (RFC 6298 alpha).
const SRTT_GAIN: f64 = 1.0 / 8.0;

/// Gain of the jitter estimator (RFC 3550).
const JITTER_GAIN: f64 = 1.0 / 16.0;

pub use crate::msg::LinkState;

/// Thresholds and time constants of the [`LinkMonitor`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MonitorConfig {
    /// Smoothed RTT above this (ms) makes the link Degraded.
    pub degraded_rtt_ms: f64,
    /// Jitter above this (ms) makes the link Degraded.
    pub degraded_jitter_ms: f64,
    /// Loss fraction (0..1) above this makes the link Degraded.
    pub degraded_loss_frac: f64,
    /// No message for longer than this (ms) makes the link Lost.
    pub lost_stale_ms: f64,
    /// Conditions must be good this long (ms) before Degraded → Healthy or Lost → better.
    pub recover_ms: f64,
    /// To leave Degraded each metric must be below `threshold * (1 - hysteresis_frac)`.
    pub hysteresis_frac: f64,
    /// Number of expected sequence numbers the loss fraction is computed over.
    pub loss_window: usize,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        Self {
            degraded_rtt_ms: 30.0,
            degraded_jitter_ms: 5.0,
            degraded_loss_frac: 0.10,
            lost_stale_ms: 100.0,
            recover_ms: 500.0,
            hysteresis_frac: 0.2,
            loss_window: 1000,
        }
    }
}

impl Validate for MonitorConfig {
    /// Checks every field; the error names the first field out of range.
    ///
    /// Times and RTT/jitter thresholds must be finite and > 0, `degraded_loss_frac` in
    /// (0, 1], `hysteresis_frac` in [0, 1), `loss_window` in 1..=[`MAX_LOSS_WINDOW`].
    fn validate(&self) -> Result<(), Invalid> {
        positive("degraded_rtt_ms", self.degraded_rtt_ms)?;
        positive("degraded_jitter_ms", self.degraded_jitter_ms)?;
        if !(self.degraded_loss_frac > 0.0 && self.degraded_loss_frac <= 1.0) {
            return Err(Invalid::new(
                "degraded_loss_frac",
                format!("must be in (0, 1], got {}", self.degraded_loss_frac),
            ));
        }
        positive("lost_stale_ms", self.lost_stale_ms)?;
        non_negative("recover_ms", self.recover_ms)?;
        if !(self.hysteresis_frac >= 0.0 && self.hysteresis_frac < 1.0) {
            return Err(Invalid::new(
                "hysteresis_frac",
                format!("must be in [0, 1), got {}", self.hysteresis_frac),
            ));
        }
        if self.loss_window == 0 || self.loss_window > MAX_LOSS_WINDOW {
            return Err(Invalid::new(
                "loss_window",
                format!("must be in 1..={MAX_LOSS_WINDOW}, got {}", self.loss_window),
            ));
        }
        Ok(())
    }
}

impl MonitorConfig {
    /// A copy where every invalid field is replaced by its default (never panics).
    fn sanitized(&self) -> Self {
        let d = Self::default();
        let mut c = *self;
        macro_rules! fix {
            ($field:ident) => {
                if let Err(e) = c.validate() {
                    if e.key == stringify!($field) {
                        c.$field = d.$field;
                    }
                }
            };
        }
        fix!(degraded_rtt_ms);
        fix!(degraded_jitter_ms);
        fix!(degraded_loss_frac);
        fix!(lost_stale_ms);
        fix!(recover_ms);
        fix!(hysteresis_frac);
        fix!(loss_window);
        c
    }
}

/// A snapshot of the link metrics, e.g. for a 10 Hz report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinkStats {
    /// State after the last [`LinkMonitor::poll`].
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

/// Sliding-window sequence tracker (ring of "received" flags indexed by `seq % window`).
#[derive(Debug, Clone)]
struct SeqTracker {
    window: u64,
    /// `got[seq % window]` for seq in the window.
    got: Vec<bool>,
    /// (first seq since the last reset, highest seq seen); None before the first message.
    range: Option<(u64, u64)>,
    /// Missing sequence numbers inside the window.
    missing: u64,
}

enum SeqEvent {
    InOrder,
    Duplicate,
    Reordered,
    Reset,
}

impl SeqTracker {
    fn new(window: usize) -> Self {
        let w = window.clamp(1, MAX_LOSS_WINDOW);
        Self {
            window: w as u64,
            got: vec![false; w],
            range: None,
            missing: 0,
        }
    }

    fn slot(&self, seq: u64) -> usize {
        // window >= 1 and <= MAX_LOSS_WINDOW, so the remainder fits in usize.
        (seq % self.window) as usize
    }

    fn restart(&mut self, seq: u64) {
        self.got.iter_mut().for_each(|g| *g = false);
        let s = self.slot(seq);
        if let Some(g) = self.got.get_mut(s) {
            *g = true;
        }
        self.range = Some((seq, seq));
        self.missing = 0;
    }

    /// Number of expected sequence numbers currently in the window.
    fn expected(&self) -> u64 {
        match self.range {
            None => 0,
            Some((base, high)) => (high - base).saturating_add(1).min(self.window),
        }
    }

    fn loss_frac(&self) -> f64 {
        let n = self.expected();
        if n == 0 {
            0.0
        } else {
            self.missing as f64 / n as f64
        }
    }

    /// Registers `seq`; returns what it was and how many messages became newly lost
    /// (`+n`) or un-lost (`-1`).
    fn on_seq(&mut self, seq: u64) -> (SeqEvent, i64) {
        let Some((base, high)) = self.range else {
            self.restart(seq);
            return (SeqEvent::Reset, 0);
        };
        if seq > high {
            let jump = seq - high;
            if jump > self.window {
                self.restart(seq);
                return (SeqEvent::Reset, 0);
            }
            let mut newly_lost = 0i64;
            for s in (high + 1)..=seq {
                let slot = self.slot(s);
                // The sequence number leaving the window through this slot is s - window.
                let leaving_tracked = s >= base.saturating_add(self.window);
                if let Some(g) = self.got.get_mut(slot) {
                    if leaving_tracked && !*g {
                        self.missing = self.missing.saturating_sub(1);
                    }
                    *g = s == seq;
                }
                if s != seq {
                    self.missing += 1;
                    newly_lost += 1;
                }
            }
            self.range = Some((base, seq));
            return (SeqEvent::InOrder, newly_lost);
        }
        if seq == high {
            return (SeqEvent::Duplicate, 0);
        }
        let back = high - seq;
        if back >= self.window || (seq == 0 && high > 0) {
            self.restart(seq);
            return (SeqEvent::Reset, 0);
        }
        if seq < base {
            return (SeqEvent::Reordered, 0);
        }
        let slot = self.slot(seq);
        match self.got.get_mut(slot) {
            Some(g) if !*g => {
                *g = true;
                self.missing = self.missing.saturating_sub(1);
                (SeqEvent::Reordered, -1)
            }
            _ => (SeqEvent::Duplicate, 0),
        }
    }
}

/// Link monitor: feed it every arrival ([`on_receive`](Self::on_receive)) and poll it
/// every tick ([`poll`](Self::poll)). See the module docs for the rules.
#[derive(Debug, Clone)]
pub struct LinkMonitor {
    cfg: MonitorConfig,
    state: LinkState,
    /// RTT histogram in us; `None` only if the (constant) bounds were rejected, which
    /// does not happen — kept as an Option so that construction cannot panic.
    hist: Option<Histogram<u64>>,
    seq: SeqTracker,
    last_receive_s: Option<f64>,
    /// Start of the current uninterrupted flow of messages.
    flowing_since_s: Option<f64>,
    /// Since when every metric has been below its hysteresis threshold (judged at polls).
    good_since_s: Option<f64>,
    rtt_last_us: Option<f64>,
    srtt_us: Option<f64>,
    jitter_us: f64,
    received: u64,
    lost: u64,
    duplicates: u64,
    reordered: u64,
    seq_resets: u64,
    rtt_invalid: u64,
    /// Most of the station's own stalls discounted from one silence [s] (0: none).
    stall_discount_max_s: f64,
    /// The station's own stalls since the last arrival [s] (uncapped).
    stall_discount_s: f64,
    own_stalls: u64,
}

impl LinkMonitor {
    /// A monitor in state Lost with no samples. Invalid config fields are replaced by
    /// their defaults (call [`MonitorConfig::validate`] first to reject them instead).
    pub fn new(cfg: MonitorConfig) -> Self {
        let cfg = cfg.sanitized();
        Self {
            cfg,
            state: LinkState::Lost,
            hist: Histogram::new_with_bounds(1, HIST_MAX_US, 3).ok(),
            seq: SeqTracker::new(cfg.loss_window),
            last_receive_s: None,
            flowing_since_s: None,
            good_since_s: None,
            rtt_last_us: None,
            srtt_us: None,
            jitter_us: 0.0,
            received: 0,
            lost: 0,
            duplicates: 0,
            reordered: 0,
            seq_resets: 0,
            rtt_invalid: 0,
            stall_discount_max_s: 0.0,
            stall_discount_s: 0.0,
            own_stalls: 0,
        }
    }

    /// Lets up to `max_ms` of the station's own stalls ([`own_stall`](Self::own_stall)) per
    /// silence not count as silence (0, negative or non-finite: none, the default).
    pub fn with_stall_discount_ms(mut self, max_ms: f64) -> Self {
        self.stall_discount_max_s = if max_ms.is_finite() && max_ms > 0.0 {
            max_ms * 1e-3
        } else {
            0.0
        };
        self
    }

    /// The station's own thread that polls this monitor did not run from `from_s` to
    /// `to_s` (a [`StallDetector`](crate::clock::StallDetector) says so at its wake-up,
    /// before it polls). The part after the last arrival is not counted in the staleness,
    /// up to the configured discount per silence in all (a longer stall is counted in full
    /// beyond it, so a long freeze still makes the link Lost). Intervals that are not
    /// finite or not forward are ignored.
    pub fn own_stall(&mut self, from_s: f64, to_s: f64) {
        if !(from_s.is_finite() && to_s.is_finite() && to_s > from_s) {
            return;
        }
        self.own_stalls = self.own_stalls.saturating_add(1);
        if let Some(t) = self.last_receive_s {
            self.stall_discount_s += (to_s - from_s.max(t)).max(0.0);
        }
    }

    /// Stalls reported through [`own_stall`](Self::own_stall).
    pub fn own_stalls(&self) -> u64 {
        self.own_stalls
    }

    /// The discount that applies to the current silence [ms].
    fn discount_ms(&self) -> f64 {
        self.stall_discount_s.min(self.stall_discount_max_s) * 1000.0
    }

    /// The (sanitized) configuration in use.
    pub fn config(&self) -> &MonitorConfig {
        &self.cfg
    }

    /// A message from the peer arrived at `now_s` with the peer's sequence number `seq`,
    /// and, if it echoed one of ours, the RTT sample `rtt_s` (computed by the caller from
    /// the echo; may be None).
    ///
    /// A non-finite `now_s` still counts the message and its RTT but does not refresh
    /// staleness. A time earlier than the last arrival is taken as the new last arrival.
    pub fn on_receive(&mut self, now_s: f64, seq: u64, rtt_s: Option<f64>) {
        self.received = self.received.saturating_add(1);
        let (event, lost_delta) = self.seq.on_seq(seq);
        match event {
            SeqEvent::InOrder => {}
            SeqEvent::Duplicate => self.duplicates = self.duplicates.saturating_add(1),
            SeqEvent::Reordered => self.reordered = self.reordered.saturating_add(1),
            SeqEvent::Reset => self.seq_resets = self.seq_resets.saturating_add(1),
        }
        if lost_delta >= 0 {
            self.lost = self.lost.saturating_add(lost_delta.unsigned_abs());
        } else {
            self.lost = self.lost.saturating_sub(lost_delta.unsigned_abs());
        }
        if let Some(r) = rtt_s {
            self.on_rtt(r);
        }
        if now_s.is_finite() {
            let gap_ms = self
                .last_receive_s
                .map(|t| (now_s - t) * 1000.0 - self.discount_ms());
            let flow_broken = match gap_ms {
                None => true,
                Some(g) => g > self.cfg.lost_stale_ms,
            };
            if flow_broken || self.flowing_since_s.is_none() {
                self.flowing_since_s = Some(now_s);
            }
            self.last_receive_s = Some(now_s);
            self.stall_discount_s = 0.0;
        }
    }

    fn on_rtt(&mut self, rtt_s: f64) {
        if !(rtt_s.is_finite() && rtt_s >= 0.0) {
            self.rtt_invalid = self.rtt_invalid.saturating_add(1);
            return;
        }
        let us = rtt_s * 1e6;
        if let Some(h) = self.hist.as_mut() {
            // `as` saturates; the histogram saturates at 60 s.
            h.saturating_record(us.round() as u64);
        }
        if let Some(prev) = self.rtt_last_us {
            let d = (us - prev).abs();
            self.jitter_us += (d - self.jitter_us) * JITTER_GAIN;
        }
        self.srtt_us = Some(match self.srtt_us {
            None => us,
            Some(s) => s + (us - s) * SRTT_GAIN,
        });
        self.rtt_last_us = Some(us);
    }

    /// Staleness at `now_s` in ms, less the station's own stalls since the last arrival
    /// (up to the discount): `INFINITY` if nothing heard or `now_s` is not finite, 0 if
    /// `now_s` is before the last arrival.
    fn stale_ms_at(&self, now_s: f64) -> f64 {
        match self.last_receive_s {
            _ if !now_s.is_finite() => f64::INFINITY,
            None => f64::INFINITY,
            Some(t) => ((now_s - t) * 1000.0 - self.discount_ms()).max(0.0),
        }
    }

    fn metrics_ms(&self) -> (f64, f64, f64) {
        (
            self.srtt_us.unwrap_or(0.0) / 1000.0,
            self.jitter_us / 1000.0,
            self.seq.loss_frac(),
        )
    }

    fn is_bad(&self) -> bool {
        let (rtt, jit, loss) = self.metrics_ms();
        rtt > self.cfg.degraded_rtt_ms
            || jit > self.cfg.degraded_jitter_ms
            || loss > self.cfg.degraded_loss_frac
    }

    fn is_good(&self) -> bool {
        let (rtt, jit, loss) = self.metrics_ms();
        let k = 1.0 - self.cfg.hysteresis_frac;
        rtt < self.cfg.degraded_rtt_ms * k
            && jit < self.cfg.degraded_jitter_ms * k
            && loss < self.cfg.degraded_loss_frac * k
    }

    fn elapsed_ms(since_s: Option<f64>, now_s: f64) -> f64 {
        since_s.map_or(0.0, |t| (now_s - t) * 1000.0)
    }

    /// Re-evaluates staleness and the state at `now_s` (call at any rate, e.g. every
    /// tick); returns the state. A non-finite `now_s` changes nothing.
    pub fn poll(&mut self, now_s: f64) -> LinkState {
        if !now_s.is_finite() {
            return self.state;
        }
        if self.stale_ms_at(now_s) > self.cfg.lost_stale_ms {
            self.state = LinkState::Lost;
            self.good_since_s = None;
            return self.state;
        }
        if self.is_good() {
            match self.good_since_s {
                // Time went backwards: restart the good period (conservative).
                Some(t) if t <= now_s => {}
                _ => self.good_since_s = Some(now_s),
            }
        } else {
            self.good_since_s = None;
        }
        if let Some(t) = self.flowing_since_s
            && t > now_s
        {
            self.flowing_since_s = Some(now_s);
        }
        let good_long = self.good_since_s.is_some()
            && Self::elapsed_ms(self.good_since_s, now_s) >= self.cfg.recover_ms;
        self.state = match self.state {
            LinkState::Lost => {
                let flowing_long = self.flowing_since_s.is_some()
                    && Self::elapsed_ms(self.flowing_since_s, now_s) >= self.cfg.recover_ms;
                if !flowing_long {
                    LinkState::Lost
                } else if good_long {
                    LinkState::Healthy
                } else {
                    LinkState::Degraded
                }
            }
            LinkState::Healthy if self.is_bad() => LinkState::Degraded,
            LinkState::Healthy => LinkState::Healthy,
            LinkState::Degraded if good_long => LinkState::Healthy,
            LinkState::Degraded => LinkState::Degraded,
        };
        self.state
    }

    /// State after the last [`poll`](Self::poll).
    pub fn state(&self) -> LinkState {
        self.state
    }

    /// A snapshot of every metric, staleness evaluated at `now_s` (the state is the one
    /// of the last poll; this does not poll).
    pub fn stats(&self, now_s: f64) -> LinkStats {
        let q = |p: f64| match self.hist.as_ref() {
            Some(h) if !h.is_empty() => h.value_at_quantile(p) as f64,
            _ => 0.0,
        };
        LinkStats {
            state: self.state,
            rtt_p50_us: q(0.5),
            rtt_p99_us: q(0.99),
            rtt_p999_us: q(0.999),
            rtt_last_us: self.rtt_last_us.unwrap_or(0.0),
            rtt_smoothed_us: self.srtt_us.unwrap_or(0.0),
            jitter_us: self.jitter_us,
            loss_frac: self.seq.loss_frac(),
            stale_ms: self.stale_ms_at(now_s),
            received: self.received,
            lost: self.lost,
            duplicates: self.duplicates,
            reordered: self.reordered,
            seq_resets: self.seq_resets,
            rtt_invalid: self.rtt_invalid,
        }
    }

    /// Clears the RTT histogram only (percentiles restart empty). Call it after each
    /// report for per-interval percentiles; never call it for cumulative ones.
    pub fn reset_histogram(&mut self) {
        if let Some(h) = self.hist.as_mut() {
            h.reset();
        }
    }

    /// Time of the last arrival with a finite time, if any.
    pub fn last_receive_s(&self) -> Option<f64> {
        self.last_receive_s
    }
}

impl LinkStats {
    /// The wire report of these statistics (non-finite figures become 0: a report always
    /// validates), with the sender's loop counters (zeros where the station has no 1 kHz loop).
    pub fn to_report(
        &self,
        station: crate::msg::Station,
        t_ns: u64,
        decode_errors: u64,
        loop_overruns: u64,
        loop_late_p99_us: f64,
        loop_late_max_us: f64,
    ) -> crate::msg::LinkReport {
        let fin = |v: f64| if v.is_finite() { v.max(0.0) } else { 0.0 };
        crate::msg::LinkReport {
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

#[cfg(test)]
mod tests {
    use super::*;

    const MS: f64 = 0.001;

    /// Feeds seq `first..first+n` at 1 kHz from `t0_s`, polling every tick, with a fixed
    /// RTT; `drop` decides which seqs are not delivered. Returns the time after the last.
    fn stream(
        m: &mut LinkMonitor,
        t0_s: f64,
        first: u64,
        n: u64,
        rtt_s: f64,
        drop: impl Fn(u64) -> bool,
    ) -> f64 {
        for i in 0..n {
            let t = t0_s + i as f64 * MS;
            let s = first + i;
            if !drop(s) {
                m.on_receive(t, s, Some(rtt_s));
            }
            m.poll(t);
        }
        t0_s + n as f64 * MS
    }

    #[test]
    fn default_config_is_valid_and_validate_names_field() {
        assert_eq!(MonitorConfig::default().validate(), Ok(()));
        let c = MonitorConfig {
            hysteresis_frac: 1.5,
            ..Default::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "hysteresis_frac");
        let c = MonitorConfig {
            loss_window: 0,
            ..Default::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "loss_window");
        let c = MonitorConfig {
            lost_stale_ms: f64::NAN,
            ..Default::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "lost_stale_ms");
        // Invalid configs are sanitized, not panicked on.
        let m = LinkMonitor::new(MonitorConfig {
            loss_window: 0,
            recover_ms: f64::NAN,
            ..Default::default()
        });
        assert_eq!(m.config().validate(), Ok(()));
    }

    #[test]
    fn starts_lost_and_steady_stream_becomes_healthy_after_recover() {
        let mut m = LinkMonitor::new(MonitorConfig::default());
        assert_eq!(m.state(), LinkState::Lost);
        assert_eq!(m.poll(0.0), LinkState::Lost);
        assert_eq!(m.last_receive_s(), None);
        let mut became_healthy = None;
        for i in 0..2000u64 {
            let t = i as f64 * MS;
            m.on_receive(t, i, Some(0.001));
            let s = m.poll(t);
            if s == LinkState::Healthy && became_healthy.is_none() {
                became_healthy = Some(i);
            }
            if i < 500 {
                assert_eq!(s, LinkState::Lost, "tick {i}");
            }
            if i >= 500 {
                assert_eq!(s, LinkState::Healthy, "tick {i}");
            }
        }
        assert_eq!(became_healthy, Some(500));
        let st = m.stats(1.999);
        assert_eq!(st.loss_frac, 0.0);
        assert_eq!(st.jitter_us, 0.0);
        assert!((st.rtt_p50_us - 1000.0).abs() <= 1.0);
        assert_eq!(st.received, 2000);
        assert_eq!(st.lost, 0);
    }

    #[test]
    fn percentiles_of_known_set() {
        let mut m = LinkMonitor::new(MonitorConfig::default());
        for us in 1..=1000u64 {
            m.on_receive(0.0, us, Some(us as f64 * 1e-6));
        }
        let st = m.stats(0.0);
        assert!((st.rtt_p50_us - 500.0).abs() <= 1.0, "{}", st.rtt_p50_us);
        assert!((st.rtt_p99_us - 990.0).abs() <= 1.0, "{}", st.rtt_p99_us);
        assert!((st.rtt_p999_us - 999.0).abs() <= 1.0, "{}", st.rtt_p999_us);
        assert_eq!(st.rtt_last_us, 1000.0);
        m.reset_histogram();
        let st = m.stats(0.0);
        assert_eq!(st.rtt_p50_us, 0.0);
        // Resetting the histogram keeps the smoothed metrics.
        assert_eq!(st.rtt_last_us, 1000.0);
        assert!(st.jitter_us > 0.0);
    }

    #[test]
    fn loss_five_percent() {
        let mut m = LinkMonitor::new(MonitorConfig::default());
        stream(&mut m, 0.0, 0, 5000, 0.001, |s| s % 20 == 7);
        let st = m.stats(5.0);
        assert!((st.loss_frac - 0.05).abs() < 0.002, "{}", st.loss_frac);
        assert_eq!(st.lost, 250);
        // 5% < 8% (hysteresis threshold): Healthy.
        assert_eq!(m.state(), LinkState::Healthy);
    }

    #[test]
    fn loss_twenty_percent_degrades_and_recovers_with_hysteresis() {
        let cfg = MonitorConfig::default();
        let mut m = LinkMonitor::new(cfg);
        // Clean start to Healthy.
        let t = stream(&mut m, 0.0, 0, 1000, 0.001, |_| false);
        assert_eq!(m.state(), LinkState::Healthy);
        // 20% loss.
        let t = stream(&mut m, t, 1000, 2000, 0.001, |s| s % 5 == 0);
        assert_eq!(m.state(), LinkState::Degraded);
        assert!((m.stats(t).loss_frac - 0.2).abs() < 0.002);
        // Clean again: loss decays 0.2 -> 0; it is "good" once < 0.08, Healthy only
        // 500 ms after that, and not before.
        let good_loss = cfg.degraded_loss_frac * (1.0 - cfg.hysteresis_frac); // ≈ 0.08
        let mut good_at = None;
        let mut healthy_at = None;
        for i in 0..3000u64 {
            let now = t + i as f64 * MS;
            m.on_receive(now, 3000 + i, Some(0.001));
            let s = m.poll(now);
            let loss = m.stats(now).loss_frac;
            if good_at.is_none() && loss < good_loss {
                good_at = Some(i);
            }
            if loss >= good_loss {
                // In the hysteresis band (and above) it stays Degraded.
                assert_eq!(s, LinkState::Degraded, "i {i} loss {loss}");
            }
            if healthy_at.is_none() && s == LinkState::Healthy {
                healthy_at = Some(i);
            }
        }
        let good_at = good_at.unwrap();
        let healthy_at = healthy_at.unwrap();
        assert!((590..=602).contains(&good_at), "{good_at}");
        // recover_ms after the metrics became good (one tick of float slack), not before.
        assert!(
            (good_at + 500..=good_at + 501).contains(&healthy_at),
            "good {good_at} healthy {healthy_at}"
        );
    }

    #[test]
    fn high_rtt_degrades() {
        let mut m = LinkMonitor::new(MonitorConfig::default());
        let t = stream(&mut m, 0.0, 0, 1000, 0.001, |_| false);
        assert_eq!(m.state(), LinkState::Healthy);
        // A single 50 ms outlier does not degrade (smoothed RTT 1 + 49/8 ≈ 7 ms,
        // jitter 49/16 ≈ 3 ms)...
        m.on_receive(t, 1000, Some(0.050));
        assert_eq!(m.poll(t), LinkState::Healthy);
        // ...but a sustained 40 ms RTT does, within a few tens of samples.
        let mut degraded_after = None;
        for i in 0..200u64 {
            let now = t + (i + 1) as f64 * MS;
            m.on_receive(now, 1001 + i, Some(0.040));
            if m.poll(now) == LinkState::Degraded {
                degraded_after = Some(i);
                break;
            }
        }
        let n = degraded_after.unwrap();
        assert!(n < 30, "{n}");
    }

    #[test]
    fn jitter_degrades() {
        let mut m = LinkMonitor::new(MonitorConfig::default());
        // RTT alternating 1 ms / 13 ms: |D| = 12 ms, jitter -> 12 ms > 5 ms; srtt ~7 ms.
        stream(&mut m, 0.0, 0, 2000, 0.001, |_| false);
        for i in 0..200u64 {
            let now = 2.0 + i as f64 * MS;
            let rtt = if i % 2 == 0 { 0.013 } else { 0.001 };
            m.on_receive(now, 2000 + i, Some(rtt));
            m.poll(now);
        }
        let st = m.stats(2.2);
        assert!(st.jitter_us > 5000.0, "{}", st.jitter_us);
        assert!(st.rtt_smoothed_us < 30_000.0);
        assert_eq!(m.state(), LinkState::Degraded);
    }

    #[test]
    fn stream_stop_is_lost_exactly_after_lost_stale_ms() {
        let mut m = LinkMonitor::new(MonitorConfig::default());
        stream(&mut m, 0.0, 0, 1000, 0.001, |_| false);
        let last = 0.999;
        assert_eq!(m.last_receive_s(), Some(last));
        assert_eq!(m.poll(last + 0.099), LinkState::Healthy);
        assert_eq!(m.poll(last + 0.101), LinkState::Lost);
        assert!((m.stats(last + 0.101).stale_ms - 101.0).abs() < 1e-6);
        // Resumes: stays Lost for recover_ms of flow, then Healthy.
        let t0 = 2.0;
        for i in 0..600u64 {
            let now = t0 + i as f64 * MS;
            m.on_receive(now, 1000 + i, Some(0.001));
            let s = m.poll(now);
            if i < 500 {
                assert_eq!(s, LinkState::Lost, "{i}");
            } else {
                assert_eq!(s, LinkState::Healthy, "{i}");
            }
        }
    }

    /// A healthy 1 kHz stream up to 0.999 s, then the polling thread stalls from 1.0 s to
    /// `to_s` (the whole process frozen: no arrival either) and reports it at its wake-up.
    fn frozen_until(discount_ms: f64, to_s: f64) -> LinkMonitor {
        let mut m = LinkMonitor::new(MonitorConfig::default()).with_stall_discount_ms(discount_ms);
        stream(&mut m, 0.0, 0, 1000, 0.001, |_| false);
        assert_eq!(m.poll(0.999), LinkState::Healthy);
        m.own_stall(1.0, to_s);
        m
    }

    #[test]
    fn the_stations_own_stall_is_not_silence_of_the_link() {
        // Frozen 150 ms: 151 ms since the last arrival, 150 of them the station's own
        // stall, capped at 100 → 51 ms of silence: still Healthy.
        let mut m = frozen_until(100.0, 1.150);
        assert_eq!(m.poll(1.150), LinkState::Healthy);
        assert!((m.stats(1.150).stale_ms - 51.0).abs() < 1e-6);
        assert_eq!(m.own_stalls(), 1);
        // The commands queued in the socket arrive; the flow was not broken.
        let t = stream(&mut m, 1.151, 1000, 10, 0.001, |_| false);
        assert_eq!(m.poll(t), LinkState::Healthy);
        // Without the discount (the default) the same freeze is a lost link.
        let mut m = frozen_until(0.0, 1.150);
        assert_eq!(m.poll(1.150), LinkState::Lost);
    }

    #[test]
    fn a_freeze_longer_than_the_discount_still_loses_the_link() {
        // 251 ms since the last arrival, 100 discounted: 151 > 100 → Lost.
        let mut m = frozen_until(100.0, 1.250);
        assert_eq!(m.poll(1.250), LinkState::Lost);
        assert!((m.stats(1.250).stale_ms - 151.0).abs() < 1e-6);
        // Exactly at the edge: 199 ms, 100 discounted = 99 ms; 1 ms later 101 → Lost (the
        // station is running again, so silence counts in full).
        let mut m = frozen_until(100.0, 1.198);
        assert_eq!(m.poll(1.198), LinkState::Healthy);
        assert_eq!(m.poll(1.200), LinkState::Lost);
    }

    #[test]
    fn silence_while_the_station_runs_is_judged_as_before() {
        let mut m = LinkMonitor::new(MonitorConfig::default()).with_stall_discount_ms(100.0);
        stream(&mut m, 0.0, 0, 1000, 0.001, |_| false);
        // A stall that ended before the last arrival discounts nothing.
        m.own_stall(0.9, 0.95);
        assert_eq!(m.poll(0.999 + 0.099), LinkState::Healthy);
        assert_eq!(m.poll(0.999 + 0.101), LinkState::Lost);
        // A stall that began before the last arrival counts from the arrival on: arrival at
        // 2.0, stall 1.99..2.05 → 50 ms discounted; silence to 2.151 is 151 − 50 = 101 → Lost.
        let mut m = LinkMonitor::new(MonitorConfig::default()).with_stall_discount_ms(100.0);
        let t = stream(&mut m, 1.4, 0, 601, 0.001, |_| false);
        assert!((t - 2.001).abs() < 1e-9);
        m.own_stall(1.99, 2.05);
        assert_eq!(m.poll(2.149), LinkState::Healthy);
        assert_eq!(m.poll(2.151), LinkState::Lost);
    }

    #[test]
    fn the_discount_belongs_to_one_silence() {
        // A discounted freeze, then arrivals: the next silence gets no credit from it.
        let mut m = frozen_until(100.0, 1.090);
        assert_eq!(m.poll(1.090), LinkState::Healthy);
        let t = stream(&mut m, 1.091, 1000, 10, 0.001, |_| false);
        let last = t - 0.001;
        assert_eq!(m.poll(last + 0.099), LinkState::Healthy);
        assert_eq!(m.poll(last + 0.101), LinkState::Lost);
        // Several stalls in one silence add up against the same cap: 4 × 40 ms = 160,
        // capped at 100; 251 ms of silence − 100 = 151 → Lost.
        let mut m = frozen_until(100.0, 1.040);
        for k in 1..4 {
            let from = 1.040 + f64::from(k) * 0.050;
            m.own_stall(from - 0.040, from);
        }
        assert_eq!(m.poll(1.190), LinkState::Healthy, "190 − 100 = 90 ms");
        assert_eq!(m.poll(1.250), LinkState::Lost);
        // Garbage intervals are ignored.
        let mut m = frozen_until(100.0, 1.0);
        m.own_stall(f64::NAN, 2.0);
        m.own_stall(1.0, f64::INFINITY);
        m.own_stall(1.05, 1.01);
        assert_eq!(m.poll(1.101), LinkState::Lost);
    }

    #[test]
    fn duplicates_and_reordering() {
        let mut m = LinkMonitor::new(MonitorConfig::default());
        let t = stream(&mut m, 0.0, 0, 100, 0.001, |_| false);
        m.on_receive(t, 99, None); // duplicate of highest
        m.on_receive(t, 50, None); // duplicate inside window
        let st = m.stats(t);
        assert_eq!(st.duplicates, 2);
        assert_eq!(st.lost, 0);
        // Gap: 100, 101 missing, 102 arrives.
        m.on_receive(t, 102, None);
        assert_eq!(m.stats(t).lost, 2);
        // Late 100 arrives: un-lost, counted reordered.
        m.on_receive(t, 100, None);
        let st = m.stats(t);
        assert_eq!(st.lost, 1);
        assert_eq!(st.reordered, 1);
        assert!((st.loss_frac - 1.0 / 103.0).abs() < 1e-12);
        // Same late one again: duplicate now.
        m.on_receive(t, 100, None);
        assert_eq!(m.stats(t).duplicates, 3);
        assert_eq!(m.stats(t).lost, 1);
    }

    #[test]
    fn loss_window_slides() {
        let cfg = MonitorConfig {
            loss_window: 10,
            ..Default::default()
        };
        let mut m = LinkMonitor::new(cfg);
        m.on_receive(0.0, 0, None);
        m.on_receive(0.0, 5, None); // 1..=4 lost
        assert!((m.stats(0.0).loss_frac - 4.0 / 6.0).abs() < 1e-12);
        for s in 6..=14 {
            m.on_receive(0.0, s, None);
        }
        // Window is 5..=14: all received.
        assert_eq!(m.stats(0.0).loss_frac, 0.0);
        assert_eq!(m.stats(0.0).lost, 4);
        // A late 3 is outside the window: reset? No: back = 11 >= 10 => restart.
        m.on_receive(0.0, 3, None);
        assert_eq!(m.stats(0.0).seq_resets, 2);
    }

    #[test]
    fn restart_and_huge_jumps_reset_tracking() {
        let mut m = LinkMonitor::new(MonitorConfig::default());
        let t = stream(&mut m, 0.0, 0, 5000, 0.001, |_| false);
        assert_eq!(m.state(), LinkState::Healthy);
        // Peer restarts at 0.
        let t = stream(&mut m, t, 0, 100, 0.001, |_| false);
        let st = m.stats(t);
        assert_eq!(st.lost, 0);
        assert_eq!(st.loss_frac, 0.0);
        assert_eq!(st.seq_resets, 2);
        assert_eq!(m.state(), LinkState::Healthy);
        // Huge forward jump.
        m.on_receive(t, 1_000_000_000, None);
        m.on_receive(t, 1_000_000_001, None);
        let st = m.stats(t);
        assert_eq!(st.lost, 0);
        assert_eq!(st.seq_resets, 3);
        // u64 wrap.
        m.on_receive(t, u64::MAX - 1, None);
        m.on_receive(t, u64::MAX, None);
        m.on_receive(t, 0, None);
        m.on_receive(t, 1, None);
        let st = m.stats(t);
        assert_eq!(st.lost, 0);
        assert_eq!(st.seq_resets, 5);
    }

    #[test]
    fn invalid_rtt_ignored_and_counted() {
        let mut m = LinkMonitor::new(MonitorConfig::default());
        m.on_receive(0.0, 0, Some(0.001));
        m.on_receive(0.001, 1, Some(f64::NAN));
        m.on_receive(0.002, 2, Some(-0.001));
        m.on_receive(0.003, 3, Some(f64::INFINITY));
        m.on_receive(0.004, 4, Some(1e9)); // valid, saturates in the histogram
        m.on_receive(0.005, 5, Some(0.0)); // valid: 0 us
        let st = m.stats(0.005);
        assert_eq!(st.rtt_invalid, 3);
        assert_eq!(st.received, 6);
        assert_eq!(st.rtt_last_us, 0.0);
        assert!(st.rtt_p999_us <= 60_100_000.0);
        assert!(st.rtt_smoothed_us.is_finite());
    }

    #[test]
    fn nan_and_backward_times_do_not_panic() {
        let mut m = LinkMonitor::new(MonitorConfig::default());
        m.on_receive(f64::NAN, 0, Some(0.001));
        assert_eq!(m.last_receive_s(), None);
        assert_eq!(m.poll(f64::NAN), LinkState::Lost);
        m.on_receive(10.0, 1, Some(0.001));
        m.on_receive(5.0, 2, Some(0.001)); // time went backwards
        assert_eq!(m.last_receive_s(), Some(5.0));
        m.poll(4.0);
        m.poll(f64::NEG_INFINITY);
        m.poll(f64::INFINITY);
        let st = m.stats(f64::NAN);
        assert_eq!(st.received, 3);
        assert_eq!(st.stale_ms, f64::INFINITY);
        let _ = m.stats(-1e300);
        // Recovers normally once time is sane.
        let t = stream(&mut m, 20.0, 3, 1000, 0.001, |_| false);
        assert_eq!(m.poll(t), LinkState::Healthy);
    }
}
