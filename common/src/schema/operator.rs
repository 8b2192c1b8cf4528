//! The operator station's events (`/operator/events`, and stdout when headless) and its
//! per-tick trace (`/operator/trace`, and the `--trace-csv` file: one definition, two forms).
//!
//! Times named `t_s` are the operator loop's time, except in [`OperatorLinkEvent`] (the
//! station's clock).

use std::io::Write;

use serde::{Deserialize, Serialize};

use super::RecordingHealth;
use super::float::nan_if_null;
use crate::msg::{LinkState, SafetyReason, SafetyState};

/// One event of the operator station, tagged by its `"event"` field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum OperatorEvent {
    /// Every `status_period_s`.
    Status(Box<OperatorStatus>),
    /// The robot's safety state, as received, changed.
    RobotSafety(RobotSafetyEvent),
    /// The operator-side link monitor changed state.
    Link(OperatorLinkEvent),
    /// The station's figures at its end.
    Summary(Box<OperatorSummary>),
    /// An event this version does not know.
    #[serde(other)]
    Unknown,
}

/// The operator link monitor's figures in a status line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OperatorLinkFigures {
    /// Healthy, Degraded or Lost.
    pub state: LinkState,
    /// Round trip, median \[µs\].
    pub rtt_p50_us: f64,
    /// 99th percentile \[µs\].
    pub rtt_p99_us: f64,
    /// 99.9th percentile \[µs\].
    pub rtt_p999_us: f64,
    /// Lost fraction over the loss window.
    pub loss_frac: f64,
    /// Robot states received.
    pub received: u64,
    /// Robot states lost.
    pub lost: u64,
    /// Age of the newest robot state \[ms\] (None: none yet).
    pub stale_ms: Option<f64>,
}

/// The robot as the operator last saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotSeen {
    /// Its measured position \[m\].
    pub pos_m: f64,
    /// Its safety state.
    pub safety: SafetyState,
    /// Why.
    pub reason: SafetyReason,
    /// Its sensed contact force \[N\].
    pub force_n: f64,
    /// Its gains `[K1, K2, K3]`.
    pub gains: [f64; 3],
}

/// The passivity controller's state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PassivityFigures {
    /// Damping it adds [N·s/m].
    pub damping_n_s_per_m: f64,
    /// Energy the port has taken in \[J\].
    pub energy_j: f64,
}

/// The periodic status line (None: before the loop's first tick).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorStatus {
    /// Loop time of the newest tick \[s\].
    pub t_s: Option<f64>,
    /// The link.
    pub link: OperatorLinkFigures,
    /// The device axis' position from its centre \[m\].
    pub device_m: Option<f64>,
    /// The setpoint sent \[m\].
    pub setpoint_m: Option<f64>,
    /// The deadman sent (after the gate).
    pub deadman: Option<bool>,
    /// The clutch is held.
    pub clutch: Option<bool>,
    /// The device failed this tick.
    pub device_fault: Option<bool>,
    /// The robot (None: no state yet).
    pub robot: Option<RobotSeen>,
    /// The force in the hand \[N\].
    pub force_n: Option<f64>,
    /// The force rendering's status: Rendering, Clamped or Faded.
    pub force_status: Option<String>,
    /// Passivity.
    pub passivity: Option<PassivityFigures>,
}

/// The robot's safety state, as the operator received it, changed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotSafetyEvent {
    /// Operator loop time \[s\].
    pub t_s: f64,
    /// The robot's new state.
    pub state: SafetyState,
    /// Why.
    pub reason: SafetyReason,
}

/// The operator-side link monitor changed state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OperatorLinkEvent {
    /// The station's clock \[s\].
    pub t_s: f64,
    /// The new state.
    pub state: LinkState,
    /// The force in the hand then \[N\].
    pub force_n: Option<f64>,
}

/// The robot's tracking of the setpoints sent, while armed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackingFigures {
    /// Robot states compared.
    pub samples: u64,
    /// Setpoint − position, RMS \[m\] (None: no sample).
    pub rms_m: Option<f64>,
    /// Largest |setpoint − position| \[m\].
    pub max_abs_m: f64,
}

/// The operator station's figures at its end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorSummary {
    /// "operator".
    pub station: String,
    /// The record layout this was written with ([`super::SCHEMA_VERSION`]).
    #[serde(default = "super::version_one")]
    pub schema_version: u32,
    /// Commands sent.
    pub commands_sent: u64,
    /// Commands skipped after a stall of the publisher (the robot keeps only the newest).
    #[serde(default)]
    pub commands_superseded: u64,
    /// Publication errors.
    pub publish_errors: u64,
    /// Round trip without the robot's hold time, median \[µs\].
    pub rtt_p50_us: Option<f64>,
    /// 99th percentile \[µs\].
    pub rtt_p99_us: Option<f64>,
    /// 99.9th percentile \[µs\].
    pub rtt_p999_us: Option<f64>,
    /// Round trip with the robot's hold time, median \[µs\].
    pub rtt_total_p50_us: Option<u64>,
    /// 99th percentile \[µs\].
    pub rtt_total_p99_us: Option<u64>,
    /// Loop → publisher hand-off, median \[µs\].
    #[serde(default)]
    pub handoff_p50_us: Option<u64>,
    /// 99th percentile \[µs\].
    #[serde(default)]
    pub handoff_p99_us: Option<u64>,
    /// Lost fraction.
    pub loss_frac: Option<f64>,
    /// Robot states received.
    pub received: Option<u64>,
    /// Robot states lost.
    pub lost: Option<u64>,
    /// The link's state at the end.
    pub link: Option<LinkState>,
    /// Tracking while armed.
    pub tracking: TrackingFigures,
    /// The last force in the hand \[N\].
    pub force_n: Option<f64>,
    /// The largest |force in the hand| \[N\].
    pub max_force_n: f64,
    /// Ticks the passivity controller added damping.
    pub passivity_active_ticks: u64,
    /// The port's energy at the end \[J\].
    pub passivity_energy_j: Option<f64>,
    /// Wake-ups of the loop more than a period late.
    #[serde(default)]
    pub loop_overruns: u64,
    /// The loop's largest wake-up lateness \[ms\].
    #[serde(default)]
    pub loop_longest_late_ms: f64,
    /// SCHED_FIFO was granted to the loop.
    #[serde(default)]
    pub loop_realtime: bool,
    /// The recording (None: not recording).
    #[serde(default)]
    pub recording: Option<RecordingHealth>,
}

/// One tick of the operator loop, as traced. Non-finite floats are `null` in JSON, `NaN` or
/// `inf` in CSV.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceRow {
    /// Loop time \[s\].
    pub t_s: f64,
    /// The device axis' position from its centre \[m\].
    pub device_m: f64,
    /// The setpoint sent \[m\].
    pub setpoint_m: f64,
    /// The deadman sent.
    pub deadman: bool,
    /// The clutch is held.
    pub clutch: bool,
    /// The operator's enable.
    pub enabled: bool,
    /// The robot's position \[m\] (NaN: no state yet).
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub robot_pos_m: f64,
    /// The robot's sensed force \[N\] (NaN: no state yet).
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub robot_force_n: f64,
    /// The robot's safety state (None: no state yet).
    #[serde(default)]
    pub robot_safety: Option<SafetyState>,
    /// Age of the robot state used \[ms\] (∞: none).
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub state_age_ms: f64,
    /// Robot force ÷ scale, opposing penetration, before clamp, rate limit and passivity \[N\].
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub force_target_n: f64,
    /// The force commanded to the device along the mapped axis \[N\].
    pub force_hand_n: f64,
    /// The force rendering's status: Rendering, Clamped or Faded.
    #[serde(default)]
    pub force_status: String,
    /// Damping the passivity controller adds [N·s/m].
    #[serde(default)]
    pub pc_damping_n_s_per_m: f64,
    /// The port's energy \[J\].
    #[serde(default)]
    pub pc_energy_j: f64,
    /// The link was usable.
    #[serde(default)]
    pub link_ok: bool,
}

fn nan() -> f64 {
    f64::NAN
}

impl TraceRow {
    /// The CSV header, the fields' names in order.
    pub const CSV_HEADER: &'static str = "t_s,device_m,setpoint_m,deadman,clutch,enabled,robot_pos_m,robot_force_n,robot_safety,state_age_ms,force_target_n,force_hand_n,force_status,pc_damping_n_s_per_m,pc_energy_j,link_ok";

    /// Writes the row as a CSV line (booleans as 0/1, no state as NaN and an empty state).
    pub fn write_csv(&self, out: &mut impl Write) -> std::io::Result<()> {
        writeln!(
            out,
            "{:.3},{:.7},{:.7},{},{},{},{:.7},{:.4},{},{:.3},{:.5},{:.5},{},{:.3},{:.6},{}",
            self.t_s,
            self.device_m,
            self.setpoint_m,
            u8::from(self.deadman),
            u8::from(self.clutch),
            u8::from(self.enabled),
            self.robot_pos_m,
            self.robot_force_n,
            self.robot_safety
                .map_or(String::new(), |s| format!("{s:?}")),
            self.state_age_ms,
            self.force_target_n,
            self.force_hand_n,
            self.force_status,
            self.pc_damping_n_s_per_m,
            self.pc_energy_j,
            u8::from(self.link_ok),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row() -> TraceRow {
        TraceRow {
            t_s: 1.0,
            device_m: 0.01,
            setpoint_m: 0.5,
            deadman: true,
            clutch: false,
            enabled: true,
            robot_pos_m: f64::NAN,
            robot_force_n: f64::NAN,
            robot_safety: None,
            state_age_ms: f64::INFINITY,
            force_target_n: -0.0,
            force_hand_n: 0.0,
            force_status: "Faded".into(),
            pc_damping_n_s_per_m: 0.0,
            pc_energy_j: 0.0,
            link_ok: false,
        }
    }

    #[test]
    fn a_trace_row_has_one_definition_for_json_and_csv() {
        let r = row();
        let mut csv = Vec::new();
        r.write_csv(&mut csv).unwrap();
        let line = String::from_utf8(csv).unwrap();
        assert_eq!(
            line.trim_end().split(',').count(),
            TraceRow::CSV_HEADER.split(',').count()
        );
        assert!(line.contains(",NaN,NaN,,inf,"), "{line}");
        // JSON: non-finite floats are null and read back as NaN.
        let v = serde_json::to_value(&r).unwrap();
        assert!(v["robot_pos_m"].is_null() && v["state_age_ms"].is_null());
        let back: TraceRow = serde_json::from_value(v).unwrap();
        assert!(back.robot_pos_m.is_nan() && back.state_age_ms.is_nan());
        assert_eq!(back.force_status, "Faded");
        // The JSON names are the CSV's columns.
        let keys: Vec<String> = serde_json::to_value(&r)
            .unwrap()
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        for k in TraceRow::CSV_HEADER.split(',') {
            assert!(keys.iter().any(|x| x == k), "{k}");
        }
    }
}
