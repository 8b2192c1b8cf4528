//! Control: the paper's linear controller (PID), the safe-stop supervisor and the stop
//! figures. All pure: time and inputs are arguments.

pub mod command_age;
pub mod pid;
pub mod safety;
pub mod servo;
pub mod stop_profile;
pub mod stop_report;

pub use pid::{Gains, Pid, PidConfig, PidOutput};
pub mod damping;
