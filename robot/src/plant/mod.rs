//! The plant the servo loop drives: a trait shared by the real rig and its emulation.
//!
//! Like embassy's driver traits with host-side stand-ins, [`Plant`] is what the controller
//! sees; [`EmulatedRig`] implements it with the hydraulic model, "true" parameters that
//! differ from the nominal ones, sensor models and scheduled disturbances, and a hardware
//! driver would implement the same trait.

pub mod contact;
pub mod observer;
pub mod rig;
pub mod scenario;
pub mod sensors;

pub use contact::{ContactParams, ForceSensorParams, HuntCrossley};
pub use rig::{EmulatedRig, ParamOffsets, RigConfig};
pub use scenario::{Reference, Scenario, ScenarioError};
pub use sensors::SensorParams;

use crate::hydraulics::HydraulicState;

/// One reading of every sensor at a control tick, SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Piston position (displacement transducer) \[m\].
    pub x_m: f64,
    /// Piston velocity [m/s].
    pub v_mps: f64,
    /// Chamber 1 pressure \[Pa\].
    pub p1_pa: f64,
    /// Chamber 2 pressure \[Pa\].
    pub p2_pa: f64,
    /// Supply pressure \[Pa\].
    pub ps_pa: f64,
    /// Spool signal (LVDT) \[V\].
    pub us_v: f64,
    /// Contact force along the axis from the force sensor, positive in compression \[N\].
    pub force_n: f64,
    /// The force sensor is at or past its range: `force_n` is clipped.
    pub force_saturated: bool,
}

impl Measurement {
    /// Whether every reading is a finite number (a NaN is a sensor fault).
    pub fn is_finite(&self) -> bool {
        [
            self.x_m,
            self.v_mps,
            self.p1_pa,
            self.p2_pa,
            self.ps_pa,
            self.us_v,
            self.force_n,
        ]
        .iter()
        .all(|v| v.is_finite())
    }
}

/// What only an emulated plant can tell: its true state and forces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// The true model state.
    pub state: HydraulicState,
    /// True friction force \[N\].
    pub friction_n: f64,
    /// True external (contact) force \[N\], positive against extension.
    pub fext_n: f64,
    /// True supply pressure \[Pa\].
    pub ps_pa: f64,
    /// Mass carried on the slider on top of the nominal moving mass \[kg\].
    pub load_mass_kg: f64,
}

/// Why a plant cannot go on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PlantFault {
    /// The state became NaN or infinite (never expected: the model is bounded).
    #[error("plant state is not finite")]
    NonFinite,
    /// A non-finite valve command was given; the valve was centred instead.
    #[error("valve command is not finite")]
    BadCommand,
}

/// A hydraulic axis that takes a valve command and can be read.
pub trait Plant: std::fmt::Debug {
    /// Reads every sensor now.
    fn measure(&mut self) -> Measurement;

    /// Applies valve command `u_v` for the next `dt_s` (the emulation integrates; hardware
    /// writes its output and the time passes by itself). A non-finite command centres the
    /// valve and reports [`PlantFault::BadCommand`].
    fn step(&mut self, u_v: f64, dt_s: f64) -> Result<(), PlantFault>;

    /// The plant's time since start \[s\].
    fn time_s(&self) -> f64;

    /// Puts the plant in its safe state: the valve centred (0 V to the servo amplifier) and
    /// kept there, so that every later [`Plant::step`] centres the valve whatever it is
    /// given. The loop calls it whenever it ends control of the plant: after the controlled
    /// stop of a stop request, on a second request at once, and when the loop thread
    /// unwinds. A hardware plant must implement it on its own output path (and may also
    /// close its isolation valve or dump the supply there); an error means the plant could
    /// not be told, and the caller reports it.
    fn safe_state(&mut self) -> Result<(), PlantFault>;

    /// Whether [`Plant::safe_state`] has been entered.
    fn is_safe(&self) -> bool;

    /// The true state, for an emulated plant; `None` for hardware.
    fn truth(&self) -> Option<Truth>;
}
