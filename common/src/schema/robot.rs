//! The robot station's events: its stdout stream (JSON lines) and its `/robot/events` topic
//! carry the same [`RobotEvent`]s (the summary only on stdout).
//!
//! Times named `t_s` are the robot loop's time (tick · period) except in [`LinkEvent`], which
//! is stamped by the publisher thread on the station's clock (the recording's log time).

use serde::{Deserialize, Serialize};

use super::float::nan_if_null;
use super::{LedgerEntry, RecordingHealth, ShutdownFigures, StopFigures};
use crate::msg::{LinkState, SafetyReason, SafetyState};

/// One event of the robot station, tagged by its `"event"` field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum RobotEvent {
    /// Every `status_period_s`.
    Status(RobotStatus),
    /// A safety transition.
    Safety(SafetyEvent),
    /// A controlled stop, measured over the half second after it began.
    Stop {
        /// Its figures.
        figures: StopFigures,
    },
    /// How control ended (once, at the station's end).
    Shutdown {
        /// Its figures.
        figures: ShutdownFigures,
        /// The plant accepted its safe state.
        valve_centred: bool,
    },
    /// The robot-side link monitor changed state.
    Link(LinkEvent),
    /// Command authority was granted or refused.
    Authority(AuthorityEvent),
    /// The switch judged a window.
    Tuning {
        /// Its ledger line.
        ledger: LedgerEntry,
    },
    /// The tuner did not judge a window, and why.
    WindowSkipped(super::WindowSkipped),
    /// The tuner dropped a partial window: the gains changed inside it.
    WindowRestarted(super::WindowRestarted),
    /// An online re-identification update of the shadow (also on `/robot/model`).
    Model(crate::msg::ModelReport),
    /// The emulated rig's true parameters over the run (recorded once at the start, never
    /// sent: the shadow does not see them; the report draws them beside the re-identified
    /// ones).
    RigTruth(RigTruth),
    /// The station's figures at its end (stdout only).
    Summary(Box<RobotSummary>),
    /// An event this version does not know (from a newer station).
    #[serde(other)]
    Unknown,
}

/// The robot link monitor's figures in a status line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinkFigures {
    /// Healthy, Degraded or Lost.
    pub state: LinkState,
    /// Round trip, median \[µs\] (0 before any sample).
    pub rtt_p50_us: f64,
    /// Round trip, 99th percentile \[µs\].
    pub rtt_p99_us: f64,
    /// Lost fraction over the loss window.
    pub loss_frac: f64,
    /// Commands received.
    pub received: u64,
    /// Commands lost (sequence gaps).
    pub lost: u64,
    /// Age of the newest command \[ms\] (None: nothing heard yet).
    pub stale_ms: Option<f64>,
}

/// The 1 kHz loop's counters in a status line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoopStatus {
    /// Ticks run.
    pub ticks: u64,
    /// Wake-ups more than a period late.
    pub overruns: u64,
    /// Wake-up lateness, 99th percentile \[µs\].
    #[serde(alias = "jitter_p99_us")]
    pub late_p99_us: u64,
    /// Largest wake-up lateness \[µs\].
    #[serde(alias = "jitter_max_us")]
    pub late_max_us: u64,
    /// States dropped: the publisher's queue was full.
    pub state_drops: u64,
    /// Samples dropped: the tuner's queue was full.
    pub tuner_drops: u64,
}

/// What the tuner is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TunerActivity {
    /// A search is running.
    pub searching: bool,
    /// Searches finished.
    pub searches: u64,
    /// Searches cancelled by a stop request.
    pub cancelled: u64,
}

/// An emulated rig's true parameters, sampled in loop time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigTruth {
    /// Sample times, loop time \[s\], increasing; after the last every value stays.
    pub t_s: Vec<f64>,
    /// Per plant-file key, its true value at each sample time (the key's unit).
    pub params: std::collections::BTreeMap<String, Vec<f64>>,
    /// The scenario's disturbances the rig applies (supply changes, load changes), in time
    /// order: where the report's time-to-improvement figures count from.
    #[serde(default)]
    pub disturbances: Vec<super::Disturbance>,
}

impl RigTruth {
    /// The true value of `key` at `t_s`, linear between samples, held outside them.
    pub fn value_at(&self, key: &str, t_s: f64) -> Option<f64> {
        let v = self.params.get(key)?;
        let n = v.len().min(self.t_s.len());
        if n == 0 {
            return None;
        }
        let i = self.t_s[..n].partition_point(|&t| t <= t_s);
        if i == 0 {
            return Some(v[0]);
        }
        if i >= n {
            return Some(v[n - 1]);
        }
        let (t0, t1) = (self.t_s[i - 1], self.t_s[i]);
        let f = if t1 > t0 { (t_s - t0) / (t1 - t0) } else { 0.0 };
        Some(v[i - 1] + (v[i] - v[i - 1]) * f)
    }
}

/// What online re-identification did over a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReidentFigures {
    /// Updates of the posterior.
    pub updates: u64,
    /// Updates that swapped the shadow's parameters.
    pub swaps: u64,
    /// Windows whose replay diverged (no update).
    pub skipped: u64,
    /// Windows dropped because a newer one had finished before the thread took them.
    pub dropped: u64,
    /// Loop samples its queue had no room for (the thread did not run for seconds).
    pub queue_drops: u64,
    /// Wall time spent updating, over the run, preemption included (an upper bound of its
    /// CPU time) \[ms\].
    pub busy_ms: f64,
    /// The longest update (wall time) \[ms\].
    pub longest_ms: f64,
    /// `busy_ms` over the run's wall time: at most the share of one core it took.
    pub busy_frac: f64,
}

/// The periodic status line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotStatus {
    /// Loop time of the newest sample \[s\].
    pub t_s: f64,
    /// Safety state.
    pub safety: SafetyState,
    /// Its reason.
    pub reason: SafetyReason,
    /// Measured position \[m\].
    #[serde(deserialize_with = "nan_if_null")]
    pub x_m: f64,
    /// The safety-filtered setpoint \[m\].
    pub setpoint_m: f64,
    /// Measured contact force \[N\].
    #[serde(deserialize_with = "nan_if_null")]
    pub force_n: f64,
    /// Gains in the loop `[K1 V/m, K2 V/(m·s), K3 V·s/m]`.
    pub gains: [f64; 3],
    /// The link.
    pub link: LinkFigures,
    /// The loop.
    #[serde(rename = "loop")]
    pub loop_: LoopStatus,
    /// The tuner (None: no tuner).
    #[serde(default)]
    pub tuner: Option<TunerActivity>,
}

/// A safety transition.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SafetyEvent {
    /// Loop time of the transition's tick \[s\].
    pub t_s: f64,
    /// State before.
    pub from: SafetyState,
    /// State after.
    pub to: SafetyState,
    /// Why.
    pub reason: SafetyReason,
    /// Position then \[m\]: the true position of an emulated plant, else the measured one.
    #[serde(deserialize_with = "nan_if_null")]
    pub x_m: f64,
    /// The setpoint then \[m\].
    pub setpoint_m: f64,
    /// Wall-clock age of the newest command when the publisher handled the transition \[ms\]
    /// (None: no command yet).
    pub command_age_ms: Option<f64>,
    /// The age the watchdog judged (the loop's running time) \[ms\] (None: no command yet).
    #[serde(default)]
    pub watchdog_age_ms: Option<f64>,
}

/// The robot-side link monitor changed state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinkEvent {
    /// The station's clock \[s\] (not loop time).
    pub t_s: f64,
    /// The new state.
    pub state: LinkState,
}

/// Command authority: exactly one of the two is set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct AuthorityEvent {
    /// The session that took authority.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub granted: Option<u64>,
    /// A second session whose commands are ignored (reported once per session).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refused: Option<u64>,
}

/// The loop's figures at the end.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoopSummary {
    /// Ticks run.
    pub ticks: u64,
    /// Wake-ups more than a period late.
    pub overruns: u64,
    /// Wake-up lateness, median \[µs\].
    #[serde(alias = "jitter_p50_us")]
    pub late_p50_us: u64,
    /// 99th percentile \[µs\].
    #[serde(alias = "jitter_p99_us")]
    pub late_p99_us: u64,
    /// Largest \[µs\].
    #[serde(alias = "jitter_max_us")]
    pub late_max_us: u64,
    /// SCHED_FIFO was granted.
    pub realtime: bool,
    /// Memory was locked.
    pub memory_locked: bool,
    /// The loop's own stalls (a wake-up more than 2 ms late on the previous one).
    #[serde(default)]
    pub stalls: u64,
    /// The longest of them \[ms\].
    #[serde(default)]
    pub longest_stall_ms: f64,
    /// With the tuner on: the wake-ups while a search ran against those while none did, in
    /// the same run.
    #[serde(default)]
    pub by_search: Option<SearchLateness>,
}

/// One set of wake-ups' lateness.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatenessFigures {
    /// Wake-ups.
    pub ticks: u64,
    /// Median \[µs\].
    pub late_p50_us: u64,
    /// 99th percentile \[µs\].
    pub late_p99_us: u64,
    /// Largest \[µs\].
    pub late_max_us: u64,
    /// Later than a period.
    pub overruns: u64,
}

/// The loop's lateness split by whether a tuner search was running at the wake-up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SearchLateness {
    /// While a search ran.
    pub searching: LatenessFigures,
    /// While none did.
    pub idle: LatenessFigures,
}

/// The robot station's figures at its end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotSummary {
    /// "robot".
    pub station: String,
    /// The record layout this was written with ([`super::SCHEMA_VERSION`]).
    #[serde(default = "super::version_one")]
    pub schema_version: u32,
    /// The loop.
    #[serde(rename = "loop")]
    pub loop_: LoopSummary,
    /// States published (None: the publisher did not end in time).
    pub published: Option<u64>,
    /// Publication errors.
    pub publish_errors: Option<u64>,
    /// The publisher thread's own stalls.
    #[serde(default)]
    pub io_stalls: Option<u64>,
    /// The longest of them \[ms\].
    #[serde(default)]
    pub io_longest_stall_ms: Option<f64>,
    /// Round trip, median \[µs\].
    pub rtt_p50_us: Option<f64>,
    /// Round trip, 99th percentile \[µs\].
    pub rtt_p99_us: Option<f64>,
    /// Commands received.
    pub received: Option<u64>,
    /// Commands lost.
    pub lost: Option<u64>,
    /// Commands refused by command authority.
    pub refused: u64,
    /// Undecodable payloads.
    pub decode_errors: u64,
    /// Searches the tuner finished (None: no tuner, or it did not end in time).
    pub searches: Option<u64>,
    /// Searches cancelled by the stop request (None: no tuner).
    #[serde(default)]
    pub searches_cancelled: Option<u64>,
    /// Searches that ended at their deadline, their best so far decided (None: no tuner).
    #[serde(default)]
    pub searches_at_deadline: Option<u64>,
    /// The decided searches' candidates by the filtration's verdict, summed over the run:
    /// each rejection reason (`low_margin`: never run), `cut_short`, `not_better` and
    /// `improvements` (None: no tuner).
    #[serde(default)]
    pub filtration: Option<std::collections::BTreeMap<String, u64>>,
    /// The tuner's windows: judged, and skipped by reason (None: no tuner).
    #[serde(default)]
    pub windows: Option<super::WindowCounts>,
    /// Online re-identification of the shadow (None: off).
    #[serde(default)]
    pub reidentification: Option<ReidentFigures>,
    /// The recording (None: not recording).
    pub recording: Option<RecordingHealth>,
    /// How control ended.
    pub shutdown: ShutdownFigures,
    /// The plant accepted its safe state.
    pub valve_centred: bool,
    /// From the valve centred to the end of the teardown \[ms\].
    pub teardown_ms: f64,
    /// The Zenoh session closed within the exit bound.
    pub zenoh_closed: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rig_truth_interpolates_and_holds() {
        let t = RigTruth {
            t_s: vec![0.0, 10.0, 20.0],
            params: [("a".to_owned(), vec![1.0, 2.0, 4.0])].into(),
            disturbances: Vec::new(),
        };
        assert_eq!(t.value_at("a", -1.0), Some(1.0));
        assert_eq!(t.value_at("a", 5.0), Some(1.5));
        assert_eq!(t.value_at("a", 15.0), Some(3.0));
        assert_eq!(t.value_at("a", 99.0), Some(4.0));
        assert_eq!(t.value_at("b", 1.0), None);
    }
}
