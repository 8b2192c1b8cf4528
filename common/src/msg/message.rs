//! [`Message`]: everything that goes on the wire, the unit of [`crate::codec`].

use serde::{Deserialize, Serialize};

use super::checks::InvalidValue;
use super::control::{Command, RobotState};
use super::event::Event;
use super::link::LinkReport;
use super::model::ModelReport;
use super::tuning::{TunerState, TuningReport};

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

impl Message {
    /// Validates the contained message (see each type's `validate`).
    pub fn validate(&self) -> Result<(), InvalidValue> {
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
