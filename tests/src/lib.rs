//! `teleop-tests`: end-to-end tests that start the binaries (see `tests/`).

pub mod harness;
pub mod impair;
pub mod pingpong;
