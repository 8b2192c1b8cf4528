//! Assembles the robot station: Zenoh session, command intake, liveliness, publishers, the
//! loop, the publisher thread, the tuner and re-identification threads; runs until told to
//! stop, then tears down within the exit bound and writes the summary.
//!
//! In steps: [`run`] opens the recording (`recording`) and the link (`link`), starts the
//! background threads (`background`: tuner, re-identification, the fan-out that feeds
//! them), then the publisher and the loop; once the loop has ended control (valve centred) the
//! teardown (`teardown`) joins what is left by the exit deadline and writes the summary.

mod background;
mod link;
mod parts;
mod recording;
mod run;
mod teardown;

pub use parts::{RobotRun, RobotRunReport, StationError};
pub use run::run;
