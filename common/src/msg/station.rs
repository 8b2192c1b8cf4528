//! Which station sent a message.

use serde::{Deserialize, Serialize};

/// Which station sent a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Station {
    /// The operator station (haptic device).
    Operator,
    /// The robot controller (hydraulic axis).
    Robot,
}
