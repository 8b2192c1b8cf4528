//! `teleop-operator`: the operator station outside the vessel.
//!
//! - [`script`]: scripted setpoint sources (until the haptic device layer lands, and for tests);
//! - [`force`]: force rendering: robot force ÷ 35, clamp to the device limit, rate limit, fade
//!   on stale state or lost link (pure);
//! - [`station`]: the station's configuration file;
//! - [`runtime`]: the 1 kHz operator loop and its publisher (the only code that starts threads).

pub mod force;
pub mod runtime;
pub mod script;
pub mod station;
