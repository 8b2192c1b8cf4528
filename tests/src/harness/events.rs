//! The stations' stdout lines as the typed records of `teleop_common::schema`: one look-up
//! per event the tests wait for, so no test reads a JSON pointer.

use serde_json::Value;
use teleop_common::msg::{LinkState, SafetyState};
use teleop_common::schema::operator::{OperatorStatus, OperatorSummary, RobotSafetyEvent};
use teleop_common::schema::robot::{RobotStatus, RobotSummary, SafetyEvent};
use teleop_common::schema::{OperatorEvent, RobotEvent, ShutdownFigures, StopFigures};

/// A robot station's line as its typed event (None: not one; see `teleop_common::schema`).
pub fn robot_event(v: &Value) -> Option<RobotEvent> {
    serde_json::from_value(v.clone()).ok()
}

/// An operator station's line as its typed event.
pub fn operator_event(v: &Value) -> Option<OperatorEvent> {
    serde_json::from_value(v.clone()).ok()
}

/// The robot's re-identification report on this line, if it is one.
pub fn model_report(v: &Value) -> Option<teleop_common::msg::ModelReport> {
    match robot_event(v)? {
        RobotEvent::Model(m) => Some(m),
        _ => None,
    }
}

/// The robot's safety transition on this line, if it is one.
pub fn safety(v: &Value) -> Option<SafetyEvent> {
    match robot_event(v)? {
        RobotEvent::Safety(s) => Some(s),
        _ => None,
    }
}

/// Is this a robot safety transition into `to`?
pub fn is_safety_to(v: &Value, to: SafetyState) -> bool {
    safety(v).is_some_and(|s| s.to == to)
}

/// Is this either station's link event into `state`?
pub fn is_link(v: &Value, state: LinkState) -> bool {
    match (robot_event(v), operator_event(v)) {
        (Some(RobotEvent::Link(l)), _) => l.state == state,
        (_, Some(OperatorEvent::Link(l))) => l.state == state,
        _ => false,
    }
}

/// Is this a link event (either station, any state)?
pub fn is_any_link(v: &Value) -> bool {
    matches!(robot_event(v), Some(RobotEvent::Link(_)))
        || matches!(operator_event(v), Some(OperatorEvent::Link(_)))
}

/// The robot's status on this line, if it is one.
pub fn robot_status(v: &Value) -> Option<RobotStatus> {
    match robot_event(v)? {
        RobotEvent::Status(s) => Some(s),
        _ => None,
    }
}

/// The operator's status on this line, if it is one.
pub fn operator_status(v: &Value) -> Option<OperatorStatus> {
    match operator_event(v)? {
        OperatorEvent::Status(s) => Some(*s),
        _ => None,
    }
}

/// The robot's summary on this line, if it is one.
pub fn robot_summary(v: &Value) -> Option<RobotSummary> {
    match robot_event(v)? {
        RobotEvent::Summary(s) => Some(*s),
        _ => None,
    }
}

/// The operator's summary on this line, if it is one.
pub fn operator_summary(v: &Value) -> Option<OperatorSummary> {
    match operator_event(v)? {
        OperatorEvent::Summary(s) => Some(*s),
        _ => None,
    }
}

/// The figures of a robot `stop` event on this line, if it is one.
pub fn stop_figures(v: &Value) -> Option<StopFigures> {
    match robot_event(v)? {
        RobotEvent::Stop { figures } => Some(figures),
        _ => None,
    }
}

/// The `shutdown` event on this line: its figures and whether the valve was centred.
pub fn shutdown(v: &Value) -> Option<(ShutdownFigures, bool)> {
    match robot_event(v)? {
        RobotEvent::Shutdown {
            figures,
            valve_centred,
        } => Some((figures, valve_centred)),
        _ => None,
    }
}

/// The operator's view of the robot's safety on this line, if it is one.
pub fn robot_safety(v: &Value) -> Option<RobotSafetyEvent> {
    match operator_event(v)? {
        OperatorEvent::RobotSafety(r) => Some(r),
        _ => None,
    }
}
