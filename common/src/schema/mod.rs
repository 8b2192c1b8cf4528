//! One serde type per record the stations write and read back: the robot's and the
//! operator's events (their stdout streams and their recordings' `/robot/events`,
//! `/operator/events`), the operator's per-tick trace (recording and CSV), the tuner's window
//! traces (`/robot/shadow`) and the switch's ledger, the stop and shutdown figures. The wire
//! messages (`msg`) are recorded as they are sent.
//!
//! Every writer serialises these types and every reader (the report, the tests) deserialises
//! them: a field is named, typed and documented once. Floats that may be non-finite are
//! written as JSON `null` (serde_json's rule) and read back as NaN; fields added after
//! recordings began have defaults, so older recordings still read. A recording carries
//! [`SCHEMA_VERSION`] in its metadata ([`SCHEMA_METADATA_KEY`]; absent: 1), and so do both
//! summaries.
//!
//! Files: `gains` (K1, K2, K3), `stop` (stop and shutdown figures), `tuning` (ledger line,
//! window trace), `robot`, `operator` (events and trace row), `float` (NaN as null).

mod float;
mod gains;
pub mod operator;
pub mod robot;
mod stop;
mod tuning;

use serde::{Deserialize, Serialize};

pub use self::float::{nan_if_null, nan_if_null_vec};
pub use self::gains::{Gains, GainsParseError};
pub use self::operator::{OperatorEvent, TraceRow};
pub use self::robot::RobotEvent;
pub use self::stop::{ShutdownFigures, ShutdownOutcome, StopFigures};
pub use self::tuning::{
    Disturbance, DisturbanceKind, JudgedWindow, LedgerEntry, MOVING_SPAN_M, ShadowWindow,
    SkipReason, WindowCounts, WindowRestarted, WindowSkipped, moving,
};

/// Version of the record layout of this module. 1: the records before this module (the same
/// names; lateness was called jitter, read through aliases). 2: this module. 3: robot states
/// carry `tick`, `us_v` and `ps_pa` (0 when read from older recordings), the robot's recording
/// keeps every tick's state, `/robot/model`, and the emulated rig's truth. 4: judged windows
/// carry the command path's state at their start (`drive_pending_v`, `drive_out_v`; none and
/// 0 V when read from older recordings).
pub const SCHEMA_VERSION: u32 = 4;

/// The key of [`SCHEMA_VERSION`] in a recording's metadata record.
pub const SCHEMA_METADATA_KEY: &str = "schema_version";

/// The schema version of a record that does not say.
fn version_one() -> u32 {
    1
}

/// How a station's recording went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecordingHealth {
    /// A write failed (full disk): nothing more was recorded.
    pub failed: bool,
    /// Items dropped because the recorder's queue was full.
    pub dropped: u64,
}

/// Whether a recording written with schema `version` can be read by this build, and why not.
pub fn check_version(version: u32) -> Result<(), String> {
    if (1..=SCHEMA_VERSION).contains(&version) {
        Ok(())
    } else {
        Err(format!(
            "written with record schema version {version}; this build reads versions 1 to {SCHEMA_VERSION}"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{SafetyReason, SafetyState};

    #[test]
    fn events_are_tagged_by_their_name_and_unknown_ones_are_kept_apart() {
        let e = RobotEvent::Safety(robot::SafetyEvent {
            t_s: 1.5,
            from: SafetyState::Armed,
            to: SafetyState::Stopping,
            reason: SafetyReason::StaleCommand,
            x_m: f64::NAN,
            setpoint_m: 0.5,
            command_age_ms: Some(21.0),
            watchdog_age_ms: None,
        });
        let v = serde_json::to_value(&e).unwrap();
        assert_eq!(v["event"], "safety");
        assert_eq!(v["to"], "Stopping");
        assert!(v["x_m"].is_null());
        let back: RobotEvent = serde_json::from_value(v).unwrap();
        let RobotEvent::Safety(s) = back else {
            panic!("{back:?}")
        };
        assert!(s.x_m.is_nan() && s.command_age_ms == Some(21.0));
        let unknown: RobotEvent =
            serde_json::from_str(r#"{"event":"from_the_future","x":1}"#).unwrap();
        assert_eq!(unknown, RobotEvent::Unknown);
        let op: OperatorEvent = serde_json::from_str(
            r#"{"event":"robot_safety","t_s":2.0,"state":"Armed","reason":"None"}"#,
        )
        .unwrap();
        assert!(matches!(op, OperatorEvent::RobotSafety(_)));
    }

    #[test]
    fn a_version_one_record_reads_with_its_old_names() {
        // A robot status line as written before this module: lateness named jitter, no tuner.
        let v1 = r#"{"event":"status","t_s":3.0,"safety":"Armed","reason":"None","x_m":0.5,
            "setpoint_m":0.5,"force_n":0.0,"gains":[33.0,0.3,0.03],
            "link":{"state":"Healthy","rtt_p50_us":200.0,"rtt_p99_us":400.0,"loss_frac":0.0,
                    "received":10,"lost":0,"stale_ms":null},
            "loop":{"ticks":3000,"overruns":1,"jitter_p99_us":120,"jitter_max_us":900,
                    "state_drops":0,"tuner_drops":0}}"#;
        let RobotEvent::Status(s) = serde_json::from_str::<RobotEvent>(v1).unwrap() else {
            panic!("not a status")
        };
        assert_eq!((s.loop_.late_p99_us, s.loop_.late_max_us), (120, 900));
        assert_eq!((s.tuner, s.link.stale_ms), (None, None));
    }

    #[test]
    fn versions_beyond_this_build_are_refused_with_the_reason() {
        assert!(check_version(1).is_ok() && check_version(SCHEMA_VERSION).is_ok());
        let e = check_version(SCHEMA_VERSION + 1).unwrap_err();
        assert!(e.contains("reads versions 1 to"), "{e}");
        assert!(check_version(0).is_err());
    }
}
