//! Runtime: the only place that starts threads.
//!
//! - [`rt`]: the 1 kHz loop (its own thread, SCHED_FIFO when permitted, absolute deadlines);
//! - [`io`]: the publisher thread (robot state, link reports, events, the JSON event stream);
//! - [`tuner`]: the tuner thread (BF-PSO on the shadow, the intelligent switch);
//! - [`reident`]: the re-identification thread (the shadow's posterior updated from the
//!   station's own measurements, window by window);
//! - [`intake`]: what Zenoh's receive thread does with each command (authority, monitor,
//!   latest-value slot);
//! - [`pool`]: parallel batches of shadow evaluations;
//! - [`robot`]: assembles the station.

pub mod intake;
pub mod io;
pub mod pool;
pub mod reident;
pub mod robot;
pub mod rt;
pub mod tuner;

pub use pool::ThreadedRunner;
