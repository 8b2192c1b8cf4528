//! `teleop-common`: the contract between the two stations and the pure logic they share.
//!
//! - [`msg`], [`codec`]: the wire types and the only encode/decode entry points (wire
//!   version, size limit, validation).
//! - [`keys`]: key expressions of a rig.
//! - [`link`]: the link monitor (pure), the latest-value slot, and the Zenoh session (the only
//!   module that imports zenoh; feature `zenoh`).
//! - [`clock`], [`config`]: time as an input; TOML configuration with checked values.
//! - [`cpu_probe`]: a probe of the CPUs' availability to real-time threads.
//! - [`force`]: the paper's force mapping into the hand (35:1, at most 7 N).
//! - [`sched`]: asking for a real-time scheduling class for the calling thread.
//! - [`schema`]: one serde type per record the stations write and read back (events, trace,
//!   window traces, ledger, stop figures), with its version.
//! - [`shutdown`]: stop requests (signals, duration, quit, a panicked thread) and their count.
//! - [`telemetry`]: recordings (MCAP files written and read back, CSV).

pub mod clock;
pub mod codec;
pub mod config;
pub mod cpu_probe;
pub mod force;
pub mod keys;
pub mod link;
pub mod msg;
pub mod sched;
pub mod schema;
pub mod shutdown;
pub mod telemetry;
