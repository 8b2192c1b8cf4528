//! Discrete events either station publishes when they happen ([`Event`]).

use serde::{Deserialize, Serialize};

use super::checks::{InvalidValue, require};
use super::control::{SafetyReason, SafetyState};
use super::station::Station;

/// Largest accepted [`EventKind::Note`] text, in bytes (UTF-8).
pub const MAX_NOTE_BYTES: usize = 256;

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

impl Event {
    /// Checks a [`EventKind::Note`] text is at most [`MAX_NOTE_BYTES`] bytes.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        match &self.kind {
            EventKind::Note { text } => require("event.note.text", text.len() <= MAX_NOTE_BYTES),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
