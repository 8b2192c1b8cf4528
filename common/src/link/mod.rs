//! The link between the stations: the pure monitor, the decode errors' log rate, the
//! latest-value slot, and (feature
//! `zenoh`) the Zenoh session, the only code that imports zenoh.

pub mod monitor;
pub mod ratelog;
#[cfg(feature = "zenoh")]
pub mod session;
pub mod slot;
