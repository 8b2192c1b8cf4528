//! The intelligent controller (paper sections 2, 4, 4.1): optimisers, cost and filtration,
//! the shadow simulator, and the intelligent switch. All pure and seeded; parallel batch
//! evaluation goes through [`crate::parallel::ParallelMap`], whose threaded implementation
//! lives in `crate::runtime`.

pub mod config;
pub mod core;
pub mod cost;
pub mod filtration;
pub mod improvement;
pub mod margin;
pub mod offline;
pub mod onset;
pub mod optim;
mod recorder;
pub mod sample;
pub mod search;
pub mod shadow;
pub mod switch;
pub mod window;
