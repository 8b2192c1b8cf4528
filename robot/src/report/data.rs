//! The report's data: the two stations' recordings read into the series the plots draw, on
//! one time axis. Pure: no drawing (see [`super::plot`]), no text (see [`super::summary`]), no clock.
//!
//! Time axis: the robot station's clock [s since the robot started]. Robot messages are
//! logged on it; the loop's own time (`t_s` of tuning reports, window traces, safety events)
//! is shifted by the offset the status events show (log time − loop time); the operator's
//! clock is aligned through the robot states it received: each is logged at its arrival, so
//! operator time − robot `t_ns` = clock offset + one-way delay, taken as half the round trip.

use std::path::{Path, PathBuf};

use teleop_common::msg::{LinkReport, RobotState, SafetyState, SwitchOutcome};
use teleop_common::schema::robot::SafetyEvent;
use teleop_common::schema::{
    LedgerEntry, OperatorEvent, RobotEvent, SCHEMA_VERSION, ShadowWindow, StopFigures, TraceRow,
    check_version,
};
use teleop_common::telemetry::{self, RecordError, RecordedMessage, topics};

use crate::stats;

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReportError {
    /// A recording could not be read.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// The recordings given do not make one run of one robot and at most one operator.
    #[error("{0}")]
    Input(String),
    /// Writing a plot or the summary failed.
    #[error("{}: {message}", path.display())]
    Output {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// One robot state (robot clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatePoint {
    /// \[s\]
    pub t_s: f64,
    /// Measured position \[m\].
    pub pos_m: f64,
    /// Setpoint applied by the loop \[m\].
    pub setpoint_m: f64,
    /// Measured velocity [m/s].
    pub vel_mps: f64,
    /// Measured contact force \[N\].
    pub force_n: f64,
    /// Gains in use `[k1, k2, k3]`.
    pub gains: [f64; 3],
    /// Safety state.
    pub safety: SafetyState,
}

/// One tick of the operator loop (report axis).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandPoint {
    /// \[s\]
    pub t_s: f64,
    /// Device position on the mapped axis, from the device centre \[m\].
    pub device_m: f64,
    /// Setpoint sent \[m\].
    pub setpoint_m: f64,
    /// Force commanded to the device \[N\].
    pub hand_n: f64,
    /// Force the renderer aimed at (sensed ÷ scale, clamped) \[N\].
    pub target_n: Option<f64>,
    /// The robot's sensed force as last received \[N\].
    pub robot_force_n: Option<f64>,
}

/// One link report (report axis).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkPoint {
    /// \[s\]
    pub t_s: f64,
    /// The report.
    pub report: LinkReport,
}

/// What one recording said about itself.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SourceInfo {
    /// The file.
    pub path: PathBuf,
    /// Messages read.
    pub messages: u64,
    /// Messages skipped by the reader (not JSON, unknown channel).
    pub skipped: u64,
    /// Messages the report could not interpret (wrong shape for their topic).
    pub unreadable: u64,
    /// Cut off (no footer): a crash or a kill.
    pub truncated: bool,
    /// Last log time \[s\] (station clock).
    pub last_s: f64,
}

/// Everything the plots and the summary use.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReportData {
    /// The robot's recording.
    pub robot: Option<SourceInfo>,
    /// The operator's recording.
    pub operator: Option<SourceInfo>,
    /// Robot states (robot recording; else the states the operator received).
    pub states: Vec<StatePoint>,
    /// Judged windows (`t0_s` on the report axis).
    pub windows: Vec<ShadowWindow>,
    /// Tuning reports, at their [`teleop_common::msg::TuningReport::t_s`] on the report axis.
    pub tuning: Vec<(f64, teleop_common::msg::TuningReport)>,
    /// Switch decisions (`t_s` on the report axis).
    pub decisions: Vec<LedgerEntry>,
    /// Windows the tuner did not judge (`t0_s` and `t_s` on the report axis).
    pub skipped: Vec<teleop_common::schema::WindowSkipped>,
    /// Partial windows the tuner dropped because the gains changed inside them.
    pub restarted: u64,
    /// Online re-identification reports, at their
    /// [`teleop_common::msg::ModelReport::t_s`] on the report axis.
    pub models: Vec<(f64, teleop_common::msg::ModelReport)>,
    /// An emulated rig's true parameters (loop time, as recorded).
    pub rig_truth: Option<teleop_common::schema::robot::RigTruth>,
    /// Safety transitions (`t_s` on the report axis).
    pub safety: Vec<SafetyEvent>,
    /// Controlled stops (`t_stop_s` on the report axis).
    pub stops: Vec<StopFigures>,
    /// Other events worth listing: (time \[s\], station, text).
    pub events: Vec<(f64, &'static str, String)>,
    /// Robot link reports.
    pub robot_link: Vec<LinkPoint>,
    /// Operator link reports.
    pub operator_link: Vec<LinkPoint>,
    /// Operator ticks.
    pub hand: Vec<HandPoint>,
    /// Round trips of the robot states the operator received \[µs\] (arrival − command sent
    /// − the robot's hold time), in arrival order.
    pub rtt_us: Vec<f64>,
    /// Robot clock − loop time \[s\].
    pub loop_offset_s: f64,
    /// Operator clock − robot clock \[s\], when an operator recording was aligned.
    pub operator_offset_s: Option<f64>,
    /// What the reader should know about the inputs.
    pub notes: Vec<String>,
}

/// Which station wrote a recording, from its metadata.
fn station_of(path: &Path) -> Result<String, ReportError> {
    let mut station = None;
    let info = telemetry::scan_recording(path, |_| {})?;
    if let Some(s) = info.station {
        station = Some(s);
    }
    station.ok_or_else(|| {
        ReportError::Input(format!(
            "{}: no station name in its metadata (not a teleop recording?)",
            path.display()
        ))
    })
}

/// The upper median of `v` ([`stats::upper_median_of_sorted`], `v` sorted in place); `None`
/// if empty.
fn upper_median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    stats::sort(v);
    Some(stats::upper_median_of_sorted(v))
}

/// Robot-side series in loop time, shifted once the offset is known.
#[derive(Default)]
struct RobotBuilder {
    loop_offsets: Vec<f64>,
    windows: Vec<ShadowWindow>,
    tuning: Vec<teleop_common::msg::TuningReport>,
    models: Vec<teleop_common::msg::ModelReport>,
    rig_truth: Option<teleop_common::schema::robot::RigTruth>,
    decisions: Vec<LedgerEntry>,
    skipped: Vec<teleop_common::schema::WindowSkipped>,
    restarted: u64,
    safety: Vec<SafetyEvent>,
    stops: Vec<StopFigures>,
    events: Vec<(f64, String)>,
}

impl ReportData {
    /// Reads one or two recordings: the robot's and/or the operator's (told apart by their
    /// metadata). At most one of each.
    pub fn read(paths: &[PathBuf]) -> Result<ReportData, ReportError> {
        if paths.is_empty() || paths.len() > 2 {
            return Err(ReportError::Input(format!(
                "give one or two recordings (the robot's and/or the operator's), got {}",
                paths.len()
            )));
        }
        let mut robot = None;
        let mut operator = None;
        for p in paths {
            let station = station_of(p)?;
            let slot = match station.as_str() {
                "robot" => &mut robot,
                "operator" => &mut operator,
                other => {
                    return Err(ReportError::Input(format!(
                        "{}: recorded by station {other:?}, expected \"robot\" or \"operator\"",
                        p.display()
                    )));
                }
            };
            if slot.is_some() {
                return Err(ReportError::Input(format!(
                    "two recordings of the {station} station; give at most one of each"
                )));
            }
            *slot = Some(p.clone());
        }
        let mut d = ReportData::default();
        if let Some(p) = &robot {
            d.read_robot(p)?;
        }
        if let Some(p) = &operator {
            d.read_operator(p, robot.is_none())?;
        }
        Ok(d)
    }

    fn read_robot(&mut self, path: &Path) -> Result<(), ReportError> {
        let mut b = RobotBuilder::default();
        let mut unreadable = 0u64;
        let mut last_s = 0.0f64;
        let states = &mut self.states;
        let links = &mut self.robot_link;
        let info = telemetry::scan_recording(path, |m: RecordedMessage| {
            let t_s = m.t_ns as f64 * 1e-9;
            last_s = last_s.max(t_s);
            let ok = match m.topic.as_str() {
                topics::ROBOT_STATE => serde_json::from_value::<RobotState>(m.value)
                    .map(|st| states.push(state_point(t_s, &st)))
                    .is_ok(),
                topics::ROBOT_LINK => serde_json::from_value::<LinkReport>(m.value)
                    .map(|report| links.push(LinkPoint { t_s, report }))
                    .is_ok(),
                topics::ROBOT_TUNING => serde_json::from_value(m.value)
                    .map(|tr| b.tuning.push(tr))
                    .is_ok(),
                topics::ROBOT_MODEL => serde_json::from_value(m.value)
                    .map(|mr| b.models.push(mr))
                    .is_ok(),
                topics::ROBOT_SHADOW => serde_json::from_value::<ShadowWindow>(m.value)
                    .map(|w| b.windows.push(w))
                    .is_ok(),
                topics::ROBOT_EVENTS => serde_json::from_value::<RobotEvent>(m.value)
                    .map(|e| robot_event(&mut b, t_s, e))
                    .is_ok(),
                _ => true,
            };
            if !ok {
                unreadable += 1;
            }
        })?;
        self.check_schema("robot", path, &info)?;
        let offset = upper_median(&mut b.loop_offsets).unwrap_or_else(|| {
            self.notes.push(
                "robot recording: no status event to align loop time with the clock; loop time used as is".into(),
            );
            0.0
        });
        self.loop_offset_s = offset;
        self.windows = shifted(b.windows, offset, |w| &mut w.t0_s);
        self.tuning = b.tuning.into_iter().map(|t| (t.t_s + offset, t)).collect();
        self.models = b.models.into_iter().map(|m| (m.t_s + offset, m)).collect();
        self.rig_truth = b.rig_truth;
        self.decisions = shifted(b.decisions, offset, |x| &mut x.t_s);
        self.restarted = b.restarted;
        self.skipped = b
            .skipped
            .into_iter()
            .map(|mut w| {
                w.t0_s += offset;
                w.t_s += offset;
                w
            })
            .collect();
        self.safety = shifted(b.safety, offset, |x| &mut x.t_s);
        self.stops = shifted(b.stops, offset, |x| &mut x.t_stop_s);
        self.events
            .extend(b.events.into_iter().map(|(t, e)| (t, "robot", e)));
        self.robot = Some(self.source("robot", path, &info, unreadable, last_s));
        Ok(())
    }

    fn read_operator(
        &mut self,
        path: &Path,
        states_from_operator: bool,
    ) -> Result<(), ReportError> {
        let mut unreadable = 0u64;
        let mut last_s = 0.0f64;
        let mut hand = Vec::new();
        let mut links = Vec::new();
        let mut events = Vec::new();
        let mut received: Vec<(f64, RobotState)> = Vec::new();
        let info = telemetry::scan_recording(path, |m: RecordedMessage| {
            let t_s = m.t_ns as f64 * 1e-9;
            last_s = last_s.max(t_s);
            let ok = match m.topic.as_str() {
                topics::OPERATOR_TRACE => serde_json::from_value::<TraceRow>(m.value)
                    .map(|row| hand.push(hand_point(t_s, &row)))
                    .is_ok(),
                topics::ROBOT_STATE => serde_json::from_value::<RobotState>(m.value)
                    .map(|st| received.push((t_s, st)))
                    .is_ok(),
                topics::OPERATOR_LINK => serde_json::from_value::<LinkReport>(m.value)
                    .map(|report| links.push(LinkPoint { t_s, report }))
                    .is_ok(),
                topics::OPERATOR_EVENTS => serde_json::from_value::<OperatorEvent>(m.value)
                    .map(|e| {
                        if let Some(text) = operator_event(&e) {
                            events.push((t_s, text));
                        }
                    })
                    .is_ok(),
                _ => true,
            };
            if !ok {
                unreadable += 1;
            }
        })?;
        self.check_schema("operator", path, &info)?;
        // Round trips: arrival − command sent − hold, both sent and arrival on this clock.
        let mut rtts = Vec::with_capacity(received.len());
        for (rx_s, st) in &received {
            let total_s = rx_s - st.echo_sent_ns as f64 * 1e-9;
            if st.echo_seq != 0 && total_s >= 0.0 {
                rtts.push(((total_s - st.hold_ns as f64 * 1e-9) * 1e6).max(0.0));
            }
        }
        // Operator clock − robot clock: arrival − robot send time − one way (half the RTT).
        let mut diffs: Vec<f64> = received
            .iter()
            .map(|(rx_s, st)| rx_s - st.t_ns as f64 * 1e-9)
            .collect();
        let one_way_s = upper_median(&mut rtts.clone()).unwrap_or(0.0) * 1e-6 / 2.0;
        let offset = match upper_median(&mut diffs) {
            Some(d) => Some(d - one_way_s),
            None => {
                self.notes.push(
                    "operator recording: no robot state received, so its clock is not aligned with the robot's (operator time shown as is)".into(),
                );
                None
            }
        };
        let shift = offset.unwrap_or(0.0);
        self.operator_offset_s = offset;
        self.rtt_us = rtts;
        self.hand = shifted(hand, -shift, |h| &mut h.t_s);
        self.operator_link = shifted(links, -shift, |l| &mut l.t_s);
        self.events
            .extend(events.into_iter().map(|(t, e)| (t - shift, "operator", e)));
        self.events.sort_by(|a, b| a.0.total_cmp(&b.0));
        if states_from_operator {
            self.notes.push(
                "no robot recording: positions and forces are the robot states the operator received".into(),
            );
            self.states = received
                .iter()
                .map(|(_, st)| state_point(st.t_ns as f64 * 1e-9, st))
                .collect();
        }
        self.operator = Some(self.source("operator", path, &info, unreadable, last_s));
        Ok(())
    }
}

impl ReportData {
    /// Refuses a recording written with a record schema this build does not know; notes one
    /// written before the schema had a version.
    fn check_schema(
        &mut self,
        station: &str,
        path: &Path,
        info: &telemetry::RecordingInfo,
    ) -> Result<(), ReportError> {
        match info.schema_version {
            Some(v) => check_version(v).map_err(|why| {
                ReportError::Input(format!(
                    "{}: cannot read this {station} recording: it was {why}",
                    path.display()
                ))
            }),
            None => {
                self.notes.push(format!(
                    "{} was recorded before the record schema had a version (read as version 1 of {SCHEMA_VERSION})",
                    path.display()
                ));
                Ok(())
            }
        }
    }

    /// What a recording said about itself; notes a cut-off file.
    fn source(
        &mut self,
        station: &str,
        path: &Path,
        info: &telemetry::RecordingInfo,
        unreadable: u64,
        last_s: f64,
    ) -> SourceInfo {
        if info.truncated {
            self.notes.push(format!(
                "{} was cut off (the {station} station did not finish it): read up to its last complete chunk",
                path.display()
            ));
        }
        SourceInfo {
            path: path.to_owned(),
            messages: info.messages,
            skipped: info.skipped,
            unreadable,
            truncated: info.truncated,
            last_s,
        }
    }
}

/// `items` with the time `at` picks moved by `offset_s` onto the report's axis.
fn shifted<T>(mut items: Vec<T>, offset_s: f64, at: impl Fn(&mut T) -> &mut f64) -> Vec<T> {
    for x in &mut items {
        *at(x) += offset_s;
    }
    items
}

fn state_point(t_s: f64, st: &RobotState) -> StatePoint {
    StatePoint {
        t_s,
        pos_m: st.pos_m,
        setpoint_m: st.setpoint_pos_m,
        vel_mps: st.vel_mps,
        force_n: st.force_n,
        gains: st.gains,
        safety: st.safety,
    }
}

/// A trace row, at its log time (the operator clock when the tick sent its command).
fn hand_point(t_s: f64, row: &TraceRow) -> HandPoint {
    let finite = |v: f64| v.is_finite().then_some(v);
    HandPoint {
        t_s,
        device_m: row.device_m,
        setpoint_m: row.setpoint_m,
        hand_n: row.force_hand_n,
        target_n: finite(row.force_target_n),
        robot_force_n: finite(row.robot_force_n),
    }
}

/// One robot event.
fn robot_event(b: &mut RobotBuilder, log_s: f64, e: RobotEvent) {
    match e {
        RobotEvent::Status(st) => b.loop_offsets.push(log_s - st.t_s),
        RobotEvent::Safety(x) => b.safety.push(x),
        RobotEvent::Stop { figures } => b.stops.push(figures),
        RobotEvent::Tuning { ledger } => b.decisions.push(ledger),
        RobotEvent::WindowSkipped(w) => b.skipped.push(w),
        RobotEvent::WindowRestarted(_) => b.restarted += 1,
        RobotEvent::Authority(a) => {
            let text = match (a.granted, a.refused) {
                (Some(g), _) => format!("command authority granted to session {g}"),
                (_, Some(r)) => format!("commands of a second operator session {r} ignored"),
                (None, None) => return,
            };
            b.events.push((log_s, text));
        }
        RobotEvent::Link(l) => b
            .events
            .push((log_s, format!("robot-side link {:?}", l.state))),
        RobotEvent::Shutdown {
            figures,
            valve_centred,
        } => b.events.push((
            log_s,
            format!(
                "end of control ({}, {:?}): valve {} {:.0} ms after the request",
                figures.cause,
                figures.outcome,
                if valve_centred {
                    "centred"
                } else {
                    "NOT centred"
                },
                figures.stop_ms
            ),
        )),
        RobotEvent::RigTruth(t) => b.rig_truth = Some(t),
        // Read from `/robot/model`, where every report is recorded.
        RobotEvent::Model(_) | RobotEvent::Summary(_) | RobotEvent::Unknown => {}
    }
}

fn operator_event(e: &OperatorEvent) -> Option<String> {
    match e {
        OperatorEvent::Link(l) => Some(format!("operator-side link {:?}", l.state)),
        OperatorEvent::RobotSafety(r) => Some(format!(
            "operator sees robot {:?} ({:?})",
            r.state, r.reason
        )),
        OperatorEvent::Status(_) | OperatorEvent::Summary(_) | OperatorEvent::Unknown => None,
    }
}

/// Exact percentile (nearest rank, [`stats::nearest_rank_of_sorted`]) of an ascending slice;
/// `None` if empty.
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    (!sorted.is_empty()).then(|| stats::nearest_rank_of_sorted(sorted, q))
}

/// Tracking while armed: (samples, RMS \[m\], max |e| \[m\]) of setpoint − position.
pub fn armed_tracking(states: &[StatePoint]) -> (usize, f64, f64) {
    let (mut n, mut sq, mut max) = (0usize, 0.0, 0.0f64);
    for p in states.iter().filter(|p| p.safety == SafetyState::Armed) {
        let e = p.setpoint_m - p.pos_m;
        n += 1;
        sq += e * e;
        max = max.max(e.abs());
    }
    let rms = if n > 0 {
        (sq / n as f64).sqrt()
    } else {
        f64::NAN
    };
    (n, rms, max)
}

/// Outcome of a tuning report as the plots colour it.
pub fn is_change(o: SwitchOutcome) -> bool {
    matches!(o, SwitchOutcome::Switched | SwitchOutcome::RolledBack)
}

/// The run's time to improvement (see [`crate::tuning::improvement`]), from the recorded
/// robot states: ISE per window in bins of the tuner's window length aligned at each
/// disturbance, counted while armed.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRecoveries {
    /// The window length \[s\]: the tuner's, as its windows in the recording show (2 s when
    /// the recording has none).
    pub window_s: f64,
    /// Per disturbance, in time order.
    pub recoveries: Vec<crate::tuning::improvement::Recovery>,
}

/// When a move counts as a start of motion: the tuner's windows restart there too.
pub use crate::tuning::onset::{STILL_M, STILL_S};

/// The run's disturbances on the report axis: each start of motion after the setpoint stood
/// still ([`STILL_S`], [`STILL_M`]) and the emulated rig's supply and load changes.
pub fn disturbances(d: &ReportData) -> Vec<teleop_common::schema::Disturbance> {
    use crate::tuning::improvement;
    use teleop_common::schema::{Disturbance, DisturbanceKind};
    let setpoints: Vec<(f64, f64)> = d.states.iter().map(|p| (p.t_s, p.setpoint_m)).collect();
    let mut out: Vec<Disturbance> = improvement::motion_starts(&setpoints, STILL_S, STILL_M)
        .into_iter()
        .map(|at_s| Disturbance {
            at_s,
            kind: DisturbanceKind::MotionStart,
            label: "start of motion".into(),
        })
        .collect();
    if let Some(truth) = &d.rig_truth {
        out.extend(truth.disturbances.iter().map(|x| Disturbance {
            at_s: x.at_s + d.loop_offset_s,
            ..x.clone()
        }));
    }
    out.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    out
}

/// The run's time to improvement; `None` without armed states or disturbances.
pub fn recoveries(d: &ReportData) -> Option<RunRecoveries> {
    use crate::tuning::improvement;
    let disturbances = disturbances(d);
    let armed: Vec<(f64, f64)> = d
        .states
        .iter()
        .filter(|p| p.safety == SafetyState::Armed)
        .map(|p| (p.t_s, p.setpoint_m - p.pos_m))
        .collect();
    if disturbances.is_empty() || armed.len() < 2 {
        return None;
    }
    let mut lengths: Vec<f64> = d
        .skipped
        .iter()
        .map(|w| w.t_s - w.t0_s)
        .chain(d.windows.iter().map(|w| w.ref_m.len() as f64 * w.dt_s))
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    let window_s = upper_median(&mut lengths).map_or(2.0, |v| (v * 1e3).round() / 1e3);
    let end_s = armed.last().map_or(0.0, |p| p.0);
    // A sample counts for at most 10 ms (the recorded states are every tick): a gap
    // (disarmed, a stop) adds nothing, and a window it leaves mostly empty is left out. One
    // settled value per segment: the operator's reference is not known to repeat.
    let windows = improvement::binned_ise(&armed, &disturbances, window_s, 0.01);
    Some(RunRecoveries {
        window_s,
        recoveries: improvement::recoveries(&windows, &disturbances, end_s, 1),
    })
}
