//! Wire messages between the operator station and the robot controller.
//!
//! Units are SI and part of every field name (`pos_m`, `vel_mps`, `force_n`,
//! `p1_pa`, `u_v`). Timestamps are `_ns`: `u64` monotonic nanoseconds of the
//! **sender's** clock; the two stations' clocks are never compared directly
//! (RTT comes from the echoed `echo_sent_ns`, see [`RobotState`]).
//!
//! These types are only put on the wire through [`crate::codec`], which checks
//! [`Message::validate`] on both encode and decode: a message that crosses the
//! link has finite floats and values within the sane ranges below.

use serde::{Deserialize, Serialize};

use crate::codec::DecodeError;

/// Version of the wire format (frame header and message layout). Bump it on
/// any change to these types; a peer with another version is refused with
/// [`DecodeError::Version`].
pub const WIRE_VERSION: u16 = 4;

/// Largest accepted |position| (m), for every `*_pos_m` field.
pub const MAX_ABS_POS_M: f64 = 10.0;
/// Largest accepted |velocity| (m/s), for every `*_vel_mps` field.
pub const MAX_ABS_VEL_MPS: f64 = 10.0;
/// Largest accepted |force| (N).
pub const MAX_ABS_FORCE_N: f64 = 1.0e5;
/// Largest accepted chamber pressure (Pa); pressures are absolute, `0..=MAX_PRESSURE_PA`.
pub const MAX_PRESSURE_PA: f64 = 1.0e8;
/// Largest accepted |valve command| (V).
pub const MAX_ABS_U_V: f64 = 100.0;
/// Largest accepted [`EventKind::Note`] text, in bytes (UTF-8).
pub const MAX_NOTE_BYTES: usize = 256;

/// Which station sent a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Station {
    /// The operator station (haptic device).
    Operator,
    /// The robot controller (hydraulic axis).
    Robot,
}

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

/// State of the robot's safety supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SafetyState {
    /// Not armed: the axis does not follow commands.
    Disarmed,
    /// Armed and following the operator's setpoint.
    Armed,
    /// Armed, following with a speed limit (degraded link).
    SpeedLimited,
    /// Controlled stop in progress (stop category 2: velocity ramps to zero).
    Stopping,
    /// Stopped and holding position, latched until re-armed.
    Holding,
    /// Fault: valve to centre (stop category 0), latched.
    Faulted,
}

/// Why the safety supervisor is in (or moved to) its state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SafetyReason {
    /// No particular reason (normal operation).
    None,
    /// No fresh command within `stale_ms`.
    StaleCommand,
    /// The peer's liveliness token disappeared.
    LivelinessLost,
    /// The link monitor reports [`LinkState::Lost`].
    LinkLost,
    /// The link monitor reports [`LinkState::Degraded`].
    LinkDegraded,
    /// A sensor reading was implausible.
    SensorFault,
    /// A non-finite value appeared in the control path.
    NonFinite,
    /// The axis failed to hold position.
    HoldFailure,
    /// The operator asked for a stop.
    OperatorStop,
    /// A command arrived while not armed.
    NotArmed,
    /// The station was asked to end (a signal, its run time, the operator's quit): a
    /// controlled stop, then the valve centred.
    ShutdownStop,
}

/// Result of one gain-switch decision of the online tuner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SwitchOutcome {
    /// The candidate gains were switched in.
    Switched,
    /// The current gains were kept.
    Kept,
    /// A switch was undone (the new gains did worse on the rig).
    RolledBack,
    /// The candidate was rejected before trying it (e.g. by the shadow model).
    Rejected,
}

/// Operator → robot setpoint, published at 1 kHz.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Operator session; only the session holding authority moves the robot.
    pub session_id: u64,
    /// Sequence number, increasing by one per command within a session.
    pub seq: u64,
    /// Send time, operator clock (ns). Echoed back in [`RobotState::echo_sent_ns`].
    pub sent_ns: u64,
    /// Position setpoint (m), |x| <= [`MAX_ABS_POS_M`].
    pub setpoint_pos_m: f64,
    /// Velocity setpoint (m/s), |v| <= [`MAX_ABS_VEL_MPS`].
    pub setpoint_vel_mps: f64,
    /// Deadman switch pressed.
    pub deadman: bool,
    /// The operator requests a stop.
    pub stop_request: bool,
    /// Sequence of the newest robot state the operator had received when sending (0: none):
    /// with [`Command::echo_t_ns`] and [`Command::echo_hold_ns`] the robot measures the RTT too.
    pub echo_seq: u64,
    /// [`RobotState::t_ns`] of that state, robot clock (ns).
    pub echo_t_ns: u64,
    /// Time between receiving that state and sending this command, operator clock (ns).
    pub echo_hold_ns: u64,
}

/// Robot → operator state, published at 1 kHz.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotState {
    /// Sequence number of this state.
    pub seq: u64,
    /// Sample time, robot clock (ns).
    pub t_ns: u64,
    /// The loop tick the state was sampled at (0 at the station's start): consecutive states
    /// differ by 1 unless the publisher skipped some (it sends only the newest). 0 when read
    /// from a recording older than record schema 3 (as `us_v` and `ps_pa`).
    #[serde(default)]
    pub tick: u64,
    /// `seq` of the newest command received.
    pub echo_seq: u64,
    /// `sent_ns` of that command (operator clock, ns).
    pub echo_sent_ns: u64,
    /// Time from receiving the echoed command to sending this state, robot clock (ns).
    /// RTT = operator receive time − `echo_sent_ns` − `hold_ns`.
    pub hold_ns: u64,
    /// `session_id` of the echoed command.
    pub echo_session_id: u64,
    /// Measured position (m).
    pub pos_m: f64,
    /// Measured velocity (m/s).
    pub vel_mps: f64,
    /// Position setpoint actually applied (m), after safety limiting.
    pub setpoint_pos_m: f64,
    /// Measured contact force (N).
    pub force_n: f64,
    /// The force sensor is at its range limit.
    pub force_saturated: bool,
    /// Chamber 1 pressure (Pa, absolute).
    pub p1_pa: f64,
    /// Chamber 2 pressure (Pa, absolute).
    pub p2_pa: f64,
    /// Valve command (V).
    pub u_v: f64,
    /// Spool position signal (the valve's LVDT) (V).
    #[serde(default)]
    pub us_v: f64,
    /// Supply pressure (Pa, absolute).
    #[serde(default)]
    pub ps_pa: f64,
    /// Controller gains in use `[kp, ki, kd]`, each finite and >= 0.
    pub gains: [f64; 3],
    /// Safety supervisor state.
    pub safety: SafetyState,
    /// Reason for the safety state.
    pub safety_reason: SafetyReason,
    /// Session holding command authority; 0 = none.
    pub authority_session_id: u64,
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

/// Online tuner report, one per evaluation window (robot → operator).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TuningReport {
    /// Evaluation window index.
    pub window: u64,
    /// Window end time (s, robot clock), >= 0.
    pub t_s: f64,
    /// Gains in use `[kp, ki, kd]`, each finite and >= 0.
    pub gains: [f64; 3],
    /// Candidate gains under evaluation, if any; each finite and >= 0.
    pub candidate: Option<[f64; 3]>,
    /// Integral of squared error on the rig over the window (m²·s), >= 0.
    pub real_ise_m2s: f64,
    /// Same on the shadow model with the candidate (m²·s), >= 0, if evaluated.
    pub shadow_ise_m2s: Option<f64>,
    /// Linear-model estimate of the ISE (m²·s), >= 0.
    pub linear_ise_est_m2s: f64,
    /// What the switch logic decided.
    pub outcome: SwitchOutcome,
    /// Cost evaluations so far.
    pub evaluations: u64,
    /// Candidates rejected so far.
    pub rejected: u64,
}

/// Most window fates a [`TunerState`] carries.
pub const MAX_TUNER_FATES: usize = 8;

/// What became of one window of the real loop in the live tuner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum WindowFate {
    /// Judged: the switch decided this.
    Judged(SwitchOutcome),
    /// Not judged: a search was running when it ended.
    SkippedSearching,
    /// Not judged: the gains changed inside it (a blend).
    SkippedBlend,
    /// Not judged: the servo did not track throughout.
    SkippedNotTracking,
}

/// One finished window in a [`TunerState`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowMark {
    /// Window index.
    pub window: u64,
    /// Its first tick, loop time (s), >= 0.
    pub t0_s: f64,
    /// Its end, loop time (s), >= `t0_s`.
    pub t_s: f64,
    /// What became of it.
    pub fate: WindowFate,
}

/// The live tuner's state, robot → operator a few times per second: the running search
/// and the last windows' fates (several, so that one lost message loses none).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TunerState {
    /// Loop time of the newest sample the tuner has taken (s), >= 0.
    pub t_s: f64,
    /// The loop's period (s), > 0: loop time is `RobotState::tick` times it.
    pub period_s: f64,
    /// The window being searched, if a search runs.
    pub searching: Option<u64>,
    /// Evaluations of the running (else the last) search.
    pub evaluations: u64,
    /// Its budget of evaluations.
    pub budget: u64,
    /// Its best vetted shadow ISE so far (m²·s), >= 0, if it has one.
    pub best_shadow_ise_m2s: Option<f64>,
    /// Windows finished so far.
    pub finished: u64,
    /// Of those, judged.
    pub judged: u64,
    /// The last windows' fates, oldest first, at most [`MAX_TUNER_FATES`].
    pub recent: Vec<WindowMark>,
}

impl TunerState {
    /// Checks times finite and >= 0 (each window's end at or after its start), the period
    /// > 0, the best ISE >= 0, judged <= finished and at most [`MAX_TUNER_FATES`] fates.
    pub fn validate(&self) -> Result<(), DecodeError> {
        non_negative("tuner.t_s", self.t_s)?;
        in_range("tuner.period_s", self.period_s, f64::MIN_POSITIVE, 1.0)?;
        if let Some(b) = self.best_shadow_ise_m2s {
            non_negative("tuner.best_shadow_ise_m2s", b)?;
        }
        if self.judged > self.finished {
            return Err(DecodeError::OutOfRange {
                field: "tuner.judged",
            });
        }
        if self.recent.len() > MAX_TUNER_FATES {
            return Err(DecodeError::OutOfRange {
                field: "tuner.recent",
            });
        }
        for w in &self.recent {
            non_negative("tuner.recent.t0_s", w.t0_s)?;
            in_range("tuner.recent.t_s", w.t_s, w.t0_s, f64::MAX)?;
        }
        Ok(())
    }
}

/// Most parameters a [`ModelReport`] carries.
pub const MAX_MODEL_PARAMS: usize = 8;

/// Longest parameter key in a [`ModelReport`] (bytes).
pub const MAX_MODEL_KEY_BYTES: usize = 64;

/// What one online re-identification update did to the shadow simulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ModelOutcome {
    /// The posterior moved to the window's, but the shadow keeps its parameters (they lie
    /// within the new intervals, or the new mode does not predict the window better).
    Kept,
    /// The shadow's parameters changed to the new mode.
    Swapped,
    /// The window could not be used (its replay diverged: a fault, a contact, a stop); the
    /// posterior did not move.
    Skipped,
    /// No update yet: the shadow runs the parameters it started with (sent until the first
    /// update, and throughout when re-identification is off).
    Fixed,
}

/// Where the shadow's starting parameters came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ModelSource {
    /// The rig's nominal plant file.
    Nominal,
    /// A plant file of its own (`--shadow-params`, e.g. `identify`'s `identified.toml`).
    Identified,
}

/// One re-identified parameter in a [`ModelReport`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelParam {
    /// The plant file's key (e.g. `leakage.li_m3_per_s_pa`), at most
    /// [`MAX_MODEL_KEY_BYTES`] bytes.
    pub key: String,
    /// Posterior mode after the update (SI units of the key), finite and > 0.
    pub value: f64,
    /// Lower end of its 95 % interval, finite, > 0 and <= `value`.
    pub q025: f64,
    /// Upper end of its 95 % interval, finite and >= `value`.
    pub q975: f64,
    /// The value the shadow simulator runs after the update (from the tuner's next search
    /// on), finite and > 0.
    pub shadow: f64,
}

/// The shadow simulator's model, one per online re-identification update, and the newest
/// again every status period (so that an operator who joins late sees it; `update` tells a
/// repeat from a new one) (robot → operator).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelReport {
    /// End of the window the update took (s, robot loop time), >= 0.
    pub t_s: f64,
    /// Updates of the posterior so far, this one included (a skipped window adds none).
    pub update: u64,
    /// Version of the shadow's parameters: the number of swaps so far.
    pub version: u64,
    /// What this update did.
    pub outcome: ModelOutcome,
    /// Where the shadow's starting parameters came from.
    pub source: ModelSource,
    /// Whether the station re-identifies the shadow online.
    pub reidentifying: bool,
    /// Length of the window (s), >= 0.
    pub window_s: f64,
    /// Wall time the update took on its thread (ms), >= 0.
    pub busy_ms: f64,
    /// The re-identified parameters, at most [`MAX_MODEL_PARAMS`].
    pub params: Vec<ModelParam>,
}

/// What happened, in an [`Event`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum EventKind {
    /// The safety supervisor changed state.
    SafetyTransition {
        /// Previous state.
        from: SafetyState,
        /// New state.
        to: SafetyState,
        /// Why.
        reason: SafetyReason,
    },
    /// Commands from a session without authority were ignored.
    AuthorityRefused {
        /// The refused session.
        session_id: u64,
    },
    /// A session was granted command authority.
    AuthorityGranted {
        /// The granted session.
        session_id: u64,
    },
    /// A peer's frame carried another wire version.
    PeerVersionMismatch {
        /// The version received.
        got: u16,
    },
    /// Free text, at most [`MAX_NOTE_BYTES`] bytes.
    Note {
        /// The text.
        text: String,
    },
}

/// A discrete event, published by either station when it happens.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// The reporting station.
    pub station: Station,
    /// Event time, reporting station's clock (ns).
    pub t_ns: u64,
    /// What happened.
    pub kind: EventKind,
}

/// Everything that goes on the wire; the unit of [`crate::codec`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// Operator → robot setpoint.
    Command(Command),
    /// Robot → operator state.
    State(RobotState),
    /// Link statistics.
    Link(LinkReport),
    /// Tuner report.
    Tuning(TuningReport),
    /// Online re-identification of the shadow simulator.
    Model(ModelReport),
    /// Discrete event.
    Event(Event),
    /// The live tuner's state.
    Tuner(TunerState),
}

// ---- validation -----------------------------------------------------------

fn finite(field: &'static str, x: f64) -> Result<f64, DecodeError> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(DecodeError::NonFinite { field })
    }
}

/// Finite and within `lo..=hi`.
fn in_range(field: &'static str, x: f64, lo: f64, hi: f64) -> Result<(), DecodeError> {
    let x = finite(field, x)?;
    if (lo..=hi).contains(&x) {
        Ok(())
    } else {
        Err(DecodeError::OutOfRange { field })
    }
}

fn non_negative(field: &'static str, x: f64) -> Result<(), DecodeError> {
    in_range(field, x, 0.0, f64::MAX)
}

fn gains_ok(field: &'static str, g: &[f64; 3]) -> Result<(), DecodeError> {
    g.iter().try_for_each(|&k| non_negative(field, k))
}

impl Command {
    /// Checks every float is finite and |pos| <= [`MAX_ABS_POS_M`], |vel| <= [`MAX_ABS_VEL_MPS`].
    pub fn validate(&self) -> Result<(), DecodeError> {
        in_range(
            "command.setpoint_pos_m",
            self.setpoint_pos_m,
            -MAX_ABS_POS_M,
            MAX_ABS_POS_M,
        )?;
        in_range(
            "command.setpoint_vel_mps",
            self.setpoint_vel_mps,
            -MAX_ABS_VEL_MPS,
            MAX_ABS_VEL_MPS,
        )
    }
}

impl RobotState {
    /// Checks every float is finite and within the `MAX_*` ranges of this module;
    /// gains >= 0.
    pub fn validate(&self) -> Result<(), DecodeError> {
        in_range("state.pos_m", self.pos_m, -MAX_ABS_POS_M, MAX_ABS_POS_M)?;
        in_range(
            "state.vel_mps",
            self.vel_mps,
            -MAX_ABS_VEL_MPS,
            MAX_ABS_VEL_MPS,
        )?;
        in_range(
            "state.setpoint_pos_m",
            self.setpoint_pos_m,
            -MAX_ABS_POS_M,
            MAX_ABS_POS_M,
        )?;
        in_range(
            "state.force_n",
            self.force_n,
            -MAX_ABS_FORCE_N,
            MAX_ABS_FORCE_N,
        )?;
        in_range("state.p1_pa", self.p1_pa, 0.0, MAX_PRESSURE_PA)?;
        in_range("state.p2_pa", self.p2_pa, 0.0, MAX_PRESSURE_PA)?;
        in_range("state.u_v", self.u_v, -MAX_ABS_U_V, MAX_ABS_U_V)?;
        in_range("state.us_v", self.us_v, -MAX_ABS_U_V, MAX_ABS_U_V)?;
        in_range("state.ps_pa", self.ps_pa, 0.0, MAX_PRESSURE_PA)?;
        gains_ok("state.gains", &self.gains)
    }
}

impl LinkReport {
    /// Checks every float is finite and >= 0, and `loss_frac` in `[0, 1]`.
    pub fn validate(&self) -> Result<(), DecodeError> {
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

impl TuningReport {
    /// Checks every float (including optional ones) is finite and >= 0.
    pub fn validate(&self) -> Result<(), DecodeError> {
        non_negative("tuning.t_s", self.t_s)?;
        gains_ok("tuning.gains", &self.gains)?;
        if let Some(c) = &self.candidate {
            gains_ok("tuning.candidate", c)?;
        }
        non_negative("tuning.real_ise_m2s", self.real_ise_m2s)?;
        if let Some(s) = self.shadow_ise_m2s {
            non_negative("tuning.shadow_ise_m2s", s)?;
        }
        non_negative("tuning.linear_ise_est_m2s", self.linear_ise_est_m2s)
    }
}

impl ModelReport {
    /// Checks the times are finite and >= 0, at most [`MAX_MODEL_PARAMS`] parameters, each
    /// key non-empty and at most [`MAX_MODEL_KEY_BYTES`] bytes, each value, interval end and
    /// shadow value finite and > 0 with `q025 <= value <= q975`.
    pub fn validate(&self) -> Result<(), DecodeError> {
        non_negative("model.t_s", self.t_s)?;
        non_negative("model.window_s", self.window_s)?;
        non_negative("model.busy_ms", self.busy_ms)?;
        if self.params.len() > MAX_MODEL_PARAMS {
            return Err(DecodeError::OutOfRange {
                field: "model.params",
            });
        }
        for p in &self.params {
            if p.key.is_empty() || p.key.len() > MAX_MODEL_KEY_BYTES {
                return Err(DecodeError::OutOfRange {
                    field: "model.params.key",
                });
            }
            let positive = |field, x: f64| {
                finite(field, x).and_then(|x| {
                    if x > 0.0 {
                        Ok(x)
                    } else {
                        Err(DecodeError::OutOfRange { field })
                    }
                })
            };
            let v = positive("model.params.value", p.value)?;
            let lo = positive("model.params.q025", p.q025)?;
            let hi = positive("model.params.q975", p.q975)?;
            positive("model.params.shadow", p.shadow)?;
            if !(lo <= v && v <= hi) {
                return Err(DecodeError::OutOfRange {
                    field: "model.params.interval",
                });
            }
        }
        Ok(())
    }
}

impl Event {
    /// Checks a [`EventKind::Note`] text is at most [`MAX_NOTE_BYTES`] bytes.
    pub fn validate(&self) -> Result<(), DecodeError> {
        match &self.kind {
            EventKind::Note { text } if text.len() > MAX_NOTE_BYTES => {
                Err(DecodeError::OutOfRange {
                    field: "event.note.text",
                })
            }
            _ => Ok(()),
        }
    }
}

impl Message {
    /// Validates the contained message (see each type's `validate`).
    pub fn validate(&self) -> Result<(), DecodeError> {
        match self {
            Message::Command(m) => m.validate(),
            Message::State(m) => m.validate(),
            Message::Link(m) => m.validate(),
            Message::Tuning(m) => m.validate(),
            Message::Model(m) => m.validate(),
            Message::Event(m) => m.validate(),
            Message::Tuner(m) => m.validate(),
        }
    }

    /// Short name of the variant, for logs and counters.
    pub fn name(&self) -> &'static str {
        match self {
            Message::Command(_) => "command",
            Message::State(_) => "state",
            Message::Link(_) => "link",
            Message::Tuning(_) => "tuning",
            Message::Model(_) => "model",
            Message::Event(_) => "event",
            Message::Tuner(_) => "tuner",
        }
    }
}

impl From<Command> for Message {
    fn from(m: Command) -> Self {
        Message::Command(m)
    }
}
impl From<RobotState> for Message {
    fn from(m: RobotState) -> Self {
        Message::State(m)
    }
}
impl From<LinkReport> for Message {
    fn from(m: LinkReport) -> Self {
        Message::Link(m)
    }
}
impl From<TuningReport> for Message {
    fn from(m: TuningReport) -> Self {
        Message::Tuning(m)
    }
}
impl From<ModelReport> for Message {
    fn from(m: ModelReport) -> Self {
        Message::Model(m)
    }
}
impl From<TunerState> for Message {
    fn from(m: TunerState) -> Self {
        Message::Tuner(m)
    }
}
impl From<Event> for Message {
    fn from(m: Event) -> Self {
        Message::Event(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd() -> Command {
        Command {
            session_id: 1,
            seq: 2,
            sent_ns: 3,
            setpoint_pos_m: 0.1,
            setpoint_vel_mps: -0.2,
            deadman: true,
            stop_request: false,
            echo_seq: 4,
            echo_t_ns: 5,
            echo_hold_ns: 6,
        }
    }

    #[test]
    fn command_ranges() {
        assert_eq!(cmd().validate(), Ok(()));
        let mut c = cmd();
        c.setpoint_pos_m = MAX_ABS_POS_M;
        assert_eq!(c.validate(), Ok(()));
        c.setpoint_pos_m = -10.000_001;
        assert_eq!(
            c.validate(),
            Err(DecodeError::OutOfRange {
                field: "command.setpoint_pos_m"
            })
        );
        let mut c = cmd();
        c.setpoint_vel_mps = f64::NEG_INFINITY;
        assert_eq!(
            c.validate(),
            Err(DecodeError::NonFinite {
                field: "command.setpoint_vel_mps"
            })
        );
    }

    #[test]
    fn note_length_limit() {
        let ev = |n: usize| Event {
            station: Station::Robot,
            t_ns: 0,
            kind: EventKind::Note {
                text: "é".repeat(n / 2),
            },
        };
        assert_eq!(ev(MAX_NOTE_BYTES).validate(), Ok(()));
        assert!(ev(MAX_NOTE_BYTES + 2).validate().is_err());
    }

    #[test]
    fn tuning_optional_fields_checked() {
        let mut t = TuningReport {
            window: 0,
            t_s: 0.0,
            gains: [1.0, 0.0, 0.5],
            candidate: Some([1.0, -1.0, 0.0]),
            real_ise_m2s: 0.0,
            shadow_ise_m2s: None,
            linear_ise_est_m2s: 0.0,
            outcome: SwitchOutcome::Kept,
            evaluations: 0,
            rejected: 0,
        };
        assert_eq!(
            t.validate(),
            Err(DecodeError::OutOfRange {
                field: "tuning.candidate"
            })
        );
        t.candidate = None;
        t.shadow_ise_m2s = Some(f64::NAN);
        assert_eq!(
            t.validate(),
            Err(DecodeError::NonFinite {
                field: "tuning.shadow_ise_m2s"
            })
        );
        t.shadow_ise_m2s = Some(1.0);
        assert_eq!(t.validate(), Ok(()));
    }

    #[test]
    fn model_report_checked() {
        let param = |value: f64, q025: f64, q975: f64| ModelParam {
            key: "leakage.li_m3_per_s_pa".into(),
            value,
            q025,
            q975,
            shadow: value,
        };
        let mut m = ModelReport {
            t_s: 4.0,
            update: 2,
            version: 1,
            outcome: ModelOutcome::Swapped,
            source: ModelSource::Identified,
            reidentifying: true,
            window_s: 2.0,
            busy_ms: 21.0,
            params: vec![param(1e-12, 9e-13, 1.1e-12)],
        };
        assert_eq!(m.validate(), Ok(()));
        let field = |m: &ModelReport| match m.validate() {
            Err(DecodeError::OutOfRange { field }) | Err(DecodeError::NonFinite { field }) => field,
            other => panic!("expected a refusal, got {other:?}"),
        };
        m.params[0] = param(1e-12, 1.2e-12, 1.3e-12);
        assert_eq!(field(&m), "model.params.interval");
        m.params[0] = param(0.0, 0.0, 1.0);
        assert_eq!(field(&m), "model.params.value");
        m.params[0] = param(1.0, f64::NAN, 2.0);
        assert_eq!(field(&m), "model.params.q025");
        m.params[0] = param(1.0, 0.5, 2.0);
        m.params[0].key = "k".repeat(MAX_MODEL_KEY_BYTES + 1);
        assert_eq!(field(&m), "model.params.key");
        m.params = vec![param(1.0, 0.5, 2.0); MAX_MODEL_PARAMS + 1];
        assert_eq!(field(&m), "model.params");
        m.params.truncate(MAX_MODEL_PARAMS);
        assert_eq!(m.validate(), Ok(()));
        m.busy_ms = -1.0;
        assert_eq!(field(&m), "model.busy_ms");
    }
}
