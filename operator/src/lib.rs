//! `teleop-operator`: the operator station outside the vessel.
//!
//! - [`device`]: the haptic device layer: the [`device::HapticDevice`] trait, the simulated
//!   PHANTOM Premium 1.5 with a model of the operator's hand, OpenHaptics libHD (loaded at
//!   run time);
//! - [`mapping`]: device axis → slider stroke (scale, offset, clutch, deadman, stroke and
//!   velocity limits), mm in, metres out (pure);
//! - [`force`]: force rendering: robot force ÷ 35, clamp to the device limit, rate limit, fade
//!   on stale state or lost link (pure);
//! - [`passivity`]: time-domain passivity observer and controller on the device port (pure);
//! - [`script`]: scripted motions (the simulated hand's intents, and setpoint scripts);
//! - [`station`]: the station's configuration file;
//! - [`tick`]: one tick of the operator loop, pure (device sample → mapping → force →
//!   passivity → deadman gate → command);
//! - [`ui`]: the terminal UI (formatting, pure drawing, the terminal);
//! - [`runtime`]: the 1 kHz operator loop and its publisher (the only code that starts threads).

pub mod device;
pub mod force;
pub mod mapping;
pub mod passivity;
pub mod runtime;
pub mod script;
pub mod station;
pub mod tick;
pub mod ui;
