//! Wire messages between the operator station and the robot controller.
//!
//! Units are SI and part of every field name (`pos_m`, `vel_mps`, `force_n`,
//! `p1_pa`, `u_v`). Timestamps are `_ns`: `u64` monotonic nanoseconds of the
//! **sender's** clock; the two stations' clocks are never compared directly
//! (RTT comes from the echoed `echo_sent_ns`, see [`RobotState`]).
//!
//! These types are only put on the wire through [`crate::codec`], which checks
//! [`Message::validate`] on both encode and decode: a message that crosses the
//! link has finite floats and values within the sane ranges below. A value that
//! fails is an [`InvalidValue`] naming the field.
//!
//! One file per family: `control` (command, robot state, safety state, ranges), `link`
//! (link state, link report), `tuning` (tuner report and live state), `model`
//! (re-identification report), `event`, `station`, `message` (the [`Message`] enum) and
//! `checks` (the value checks and [`InvalidValue`]). Every type is re-exported here.

mod checks;
mod control;
mod event;
mod link;
mod message;
mod model;
mod station;
mod tuning;

pub use checks::InvalidValue;
pub use control::{
    Command, MAX_ABS_FORCE_N, MAX_ABS_POS_M, MAX_ABS_U_V, MAX_ABS_VEL_MPS, MAX_PRESSURE_PA,
    RobotState, SafetyReason, SafetyState,
};
pub use event::{Event, EventKind, MAX_NOTE_BYTES};
pub use link::{LinkReport, LinkState};
pub use message::Message;
pub use model::{
    MAX_MODEL_KEY_BYTES, MAX_MODEL_PARAMS, ModelOutcome, ModelParam, ModelReport, ModelSource,
};
pub use station::Station;
pub use tuning::{
    MAX_TUNER_FATES, SwitchOutcome, TunerState, TuningReport, WindowFate, WindowMark,
};

/// Version of the wire format (frame header and message layout). Bump it on
/// any change to these types; a peer with another version is refused with
/// [`DecodeError::Version`](crate::codec::DecodeError::Version).
pub const WIRE_VERSION: u16 = 4;
