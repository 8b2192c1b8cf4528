//! `teleop-robot`: the robot controller inside the vessel.
//!
//! - [`hydraulics`]: the electro-hydraulic servo model (pure).
//! - [`plant`]: the [`plant::Plant`] trait, the emulated rig, contact, sensors, scenarios.
//! - [`control`]: the linear controller (pure).
//! - [`sim`]: offline simulation in simulated time (`teleop-robot simulate`).

pub mod control;
pub mod hydraulics;
pub mod plant;
pub mod sim;
