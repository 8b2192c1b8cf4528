//! Runtime: the only place that starts threads. Today: the parallel batch runner of the
//! shadow simulator. The 1 kHz loop and the tuner thread join with the link issue.

pub mod pool;

pub use pool::ThreadedRunner;
