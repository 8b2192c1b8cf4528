//! `teleop-robot`: the robot controller inside the vessel.
//!
//! - [`hydraulics`]: the electro-hydraulic servo model (pure).
//! - [`plant`]: the [`plant::Plant`] trait, the emulated rig, contact, sensors, scenarios.
//! - [`control`]: the linear controller (pure).
//! - [`sim`]: offline simulation in simulated time (`teleop-robot simulate`).
//! - [`identify`]: identification of the shadow simulator from experiments (MCMC).
//! - [`stats`]: medians and quantiles of a sample.
//! - [`tuning`]: BF-PSO, PSO, BFO, cost and filtration, shadow simulator, intelligent switch.

pub mod control;
pub mod hydraulics;
pub mod identify;
pub mod paper;
pub mod parallel;
pub mod plant;
pub mod report;
pub mod runtime;
pub mod sim;
pub mod station;
pub mod stats;
pub mod tuning;
