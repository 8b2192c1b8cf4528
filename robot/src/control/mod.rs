//! Control: command authority, the paper's linear controller (PID), the safe-stop
//! supervisor, the servo, one tick of the loop (`tick`), the end of control at a stop
//! request (`shutdown`), the two with the plant (`servo_loop`, the loop's one composition)
//! and the stop figures. All pure: time and inputs are arguments.

pub mod authority;
pub mod command_age;
pub mod pid;
pub mod safety;
pub mod servo;
pub mod servo_loop;
pub mod shutdown;
pub mod stop_profile;
pub mod stop_report;
pub mod tick;

pub use pid::{Gains, Pid, PidConfig, PidOutput};

/// The control period of the shadow, of the offline runs and of the tuner's windows: one
/// tick of the servo loop \[s\].
pub const TICK_S: f64 = 1e-3;
pub mod damping;
