//! The figures of a controlled stop (the `stop` event, measured by the robot's publisher) and
//! of the end of control at a stop request (the `shutdown` event and the summary).

use serde::{Deserialize, Serialize};

use super::float::nan_if_null;
use crate::msg::SafetyState;
use crate::shutdown::StopCause;

/// The figures of one controlled stop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StopFigures {
    /// Loop time when the stop began \[s\].
    pub t_stop_s: f64,
    /// Age of the newest command when the stop began (detection latency of a stale
    /// command) \[ms\].
    #[serde(deserialize_with = "nan_if_null")]
    pub command_age_ms: f64,
    /// From the stop's start to the first instant after which |v| stayed below the standstill
    /// threshold for the settle time \[ms\] (NaN if never within the observation).
    #[serde(deserialize_with = "nan_if_null")]
    pub standstill_ms: f64,
    /// The hold point (setpoint when Holding began) \[m\].
    #[serde(deserialize_with = "nan_if_null")]
    pub hold_m: f64,
    /// Largest excursion past the hold point in the direction of motion at the stop \[m\].
    #[serde(deserialize_with = "nan_if_null")]
    pub past_hold_m: f64,
}

/// How control ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShutdownOutcome {
    /// A controlled stop to standstill, then the valve centred.
    Controlled,
    /// A second request: the valve centred at once.
    Forced,
    /// The supervisor was Faulted (valve already centred by the category-0 stop).
    Faulted,
    /// No standstill within `max_stop_ms`: the valve centred anyway.
    NoStandstill,
}

/// The figures of the end of control.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShutdownFigures {
    /// Why the station was asked to end.
    pub cause: StopCause,
    /// Requests seen (2 or more: a forced end).
    pub requests: u32,
    /// Loop time of the first request \[s\].
    pub requested_at_s: f64,
    /// The supervisor's state when the request came.
    pub state_at_request: SafetyState,
    /// Measured position when the request came \[m\].
    #[serde(deserialize_with = "nan_if_null")]
    pub x_at_request_m: f64,
    /// Measured velocity when the request came [m/s].
    #[serde(deserialize_with = "nan_if_null")]
    pub v_at_request_mps: f64,
    /// From the request to the start of the standstill that ended control \[ms\] (None: no
    /// standstill was reached).
    pub standstill_ms: Option<f64>,
    /// From the request to the valve centred \[ms\].
    pub stop_ms: f64,
    /// Measured position when the valve was centred \[m\].
    #[serde(deserialize_with = "nan_if_null")]
    pub x_at_safe_m: f64,
    /// How control ended.
    pub outcome: ShutdownOutcome,
}
