//! Control: the paper's linear controller (PID). The servo loop and the safe stop join
//! with the runtime issue.

pub mod pid;

pub use pid::{Gains, Pid, PidConfig, PidOutput};
pub mod safety;
