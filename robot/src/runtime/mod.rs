//! Runtime: the only place that starts threads.
//!
//! - [`rt`]: the 1 kHz loop (its own thread, SCHED_FIFO when permitted, absolute deadlines);
//! - [`io`]: the publisher thread (robot state, link reports, events, the JSON event stream);
//! - [`fanout`]: the one state observer, feeding the tuner and the re-identifier from the
//!   publisher's drain of the loop's samples;
//! - [`tuner`]: the tuner thread, a thin driver of the core (`tuning::core`) in wall time;
//! - [`reident`]: the re-identification thread (the shadow's posterior updated from the
//!   station's own measurements, window by window);
//! - [`intake`]: what Zenoh's receive thread does with each command (authority, monitor,
//!   latest-value slot);
//! - [`pool`]: parallel batches of shadow evaluations;
//! - [`msg`]: what the threads hand each other (the loop's sample, its counters);
//! - [`status`]: what the tuner is doing, for the loop, the publisher and the summary;
//! - [`priority`]: the background threads' scheduling;
//! - [`robot`]: assembles the station.

pub mod fanout;
pub mod intake;
pub mod io;
pub mod msg;
pub mod pool;
pub mod priority;
pub mod reident;
pub mod robot;
pub mod rt;
pub mod status;
pub mod tuner;

pub use pool::ThreadedRunner;
