//! [`LinkMonitor`]: the arrivals in, the staleness (less the station's own stalls) and the
//! `Healthy` / `Degraded` / `Lost` state machine with its hysteresis out; the RTT and
//! sequence statistics it judges are kept by [`RttStats`] and [`SeqStats`]. The rules are in
//! the [module docs](super).

use super::config::MonitorConfig;
use super::rtt::RttStats;
use super::seq::SeqStats;
use super::stats::LinkStats;
use crate::msg::LinkState;

/// Link monitor: feed it every arrival ([`on_receive`](Self::on_receive)) and poll it
/// every tick ([`poll`](Self::poll)). See the module docs for the rules.
#[derive(Debug, Clone)]
pub struct LinkMonitor {
    cfg: MonitorConfig,
    state: LinkState,
    rtt: RttStats,
    seq: SeqStats,
    last_receive_s: Option<f64>,
    /// Start of the current uninterrupted flow of messages.
    flowing_since_s: Option<f64>,
    /// Since when every metric has been below its hysteresis threshold (judged at polls).
    good_since_s: Option<f64>,
    /// Most of the station's own stalls discounted from one silence [s] (0: none).
    stall_discount_max_s: f64,
    /// The station's own stalls since the last arrival [s] (uncapped).
    stall_discount_s: f64,
    own_stalls: u64,
}

impl LinkMonitor {
    /// A monitor in state Lost with no samples. Invalid config fields are replaced by
    /// their defaults (call [`MonitorConfig`]'s [`validate`](crate::config::Validate::validate)
    /// first to reject them instead).
    pub fn new(cfg: MonitorConfig) -> Self {
        let cfg = cfg.sanitized();
        Self {
            cfg,
            state: LinkState::Lost,
            rtt: RttStats::new(),
            seq: SeqStats::new(cfg.loss_window),
            last_receive_s: None,
            flowing_since_s: None,
            good_since_s: None,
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
        self.seq.on_seq(seq);
        if let Some(r) = rtt_s {
            self.rtt.record(r);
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
            self.rtt.smoothed_us() / 1000.0,
            self.rtt.jitter_us() / 1000.0,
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
        LinkStats {
            state: self.state,
            rtt_p50_us: self.rtt.quantile_us(0.5),
            rtt_p99_us: self.rtt.quantile_us(0.99),
            rtt_p999_us: self.rtt.quantile_us(0.999),
            rtt_last_us: self.rtt.last_us(),
            rtt_smoothed_us: self.rtt.smoothed_us(),
            jitter_us: self.rtt.jitter_us(),
            loss_frac: self.seq.loss_frac(),
            stale_ms: self.stale_ms_at(now_s),
            received: self.seq.received,
            lost: self.seq.lost,
            duplicates: self.seq.duplicates,
            reordered: self.seq.reordered,
            seq_resets: self.seq.seq_resets,
            rtt_invalid: self.rtt.invalid(),
        }
    }

    /// Clears the RTT histogram only (percentiles restart empty). Call it after each
    /// report for per-interval percentiles; never call it for cumulative ones.
    pub fn reset_histogram(&mut self) {
        self.rtt.reset_histogram();
    }

    /// Time of the last arrival with a finite time, if any.
    pub fn last_receive_s(&self) -> Option<f64> {
        self.last_receive_s
    }
}
