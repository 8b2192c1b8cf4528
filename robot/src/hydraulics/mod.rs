//! The electro-hydraulic servo model (MODEL.md §1): valve, regularised orifice, leakage,
//! chamber volumes, corrected pressure equations, pressure-dependent bulk modulus, LuGre
//! friction, end stops, pressure limits, and fixed-step RK4 with configurable substeps.
//!
//! Pure: no I/O, no clock. Time enters as `dt_s`.

pub mod batch;
pub mod drive;
mod fastmath;
pub mod keys;
pub mod lugre;
pub mod model;
pub mod orifice;
pub mod params;

pub use batch::{BatchInputs, BatchModel, BatchState, LANES};
pub use drive::{CommandPath, DriveParams};
pub use keys::{PARAM_KEYS, ParamTable};
pub use model::{
    ConstantForce, Environment, FreeSpace, HydraulicModel, HydraulicState, Inputs, ModelOptions,
    Outputs,
};
pub use params::{HydraulicParams, PriorRanges};

#[cfg(test)]
mod tests;
