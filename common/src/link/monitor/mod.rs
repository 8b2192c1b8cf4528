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
//! Files: `config` ([`MonitorConfig`], its bounds), `rtt` (histogram, smoothed RTT, jitter),
//! `seq` (loss window, duplicates, reordering, resets), `machine` ([`LinkMonitor`]:
//! staleness and the state machine), `stats` ([`LinkStats`] and its wire report).

mod config;
mod machine;
mod rtt;
mod seq;
mod stats;
#[cfg(test)]
mod tests;

pub use self::config::{MAX_LOSS_WINDOW, MonitorConfig};
pub use self::machine::LinkMonitor;
pub use self::stats::LinkStats;
pub use crate::msg::LinkState;
