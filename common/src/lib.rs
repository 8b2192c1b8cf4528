//! `teleop-common`: what both stations share.
//!
//! Today: configuration loading ([`config`]) and time as an input ([`clock`]).
//! The wire contract (messages, codec, key expressions) and the Zenoh link
//! join this crate with the link issue.

pub mod clock;
pub mod config;
