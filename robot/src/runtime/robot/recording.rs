//! The station's recording (MCAP), when it records.

use std::thread::JoinHandle;

use teleop_common::clock::MonotonicClock;
use teleop_common::schema::RobotEvent;

use super::parts::{RobotRun, StationError};

/// The recorder's sink and thread, if the station records.
pub(super) type Recording = Option<(
    teleop_common::telemetry::RecordSink,
    JoinHandle<
        Result<teleop_common::telemetry::RecordStats, teleop_common::telemetry::RecordError>,
    >,
)>;

/// The recorder, if the station records; the emulated rig's truth goes into it first.
pub(super) fn start_recording(
    r: &RobotRun,
    clock: MonotonicClock,
) -> Result<Recording, StationError> {
    let Some(p) = &r.record else {
        return Ok(None);
    };
    let (sink, handle) = teleop_common::telemetry::spawn_recorder(p, "robot", move || {
        clock.elapsed().as_nanos() as u64
    })?;
    tracing::info!(path = %p.display(), "recording");
    if let Some(truth) = r.rig_truth.as_ref() {
        // Into the recording only: the event stream on stdout stays one short line per event.
        match serde_json::to_value(RobotEvent::RigTruth(truth.clone())) {
            Ok(value) => sink.send(teleop_common::telemetry::RecItem::Json {
                topic: teleop_common::telemetry::topics::ROBOT_EVENTS,
                t_ns: clock.elapsed().as_nanos() as u64,
                value,
            }),
            Err(e) => tracing::warn!("the rig's truth not recorded: {e}"),
        }
    }
    Ok(Some((sink, handle)))
}
