//! Identification of the shadow simulator from the rig's own data (paper §3.1–3.2): the
//! experiments, their data files, the posterior of the model's parameters given them, and
//! its sampling.
//!
//! Pure and seeded: no threads of its own (batches of replays go to a [`crate::parallel::ParallelMap`]
//! the caller provides), no clock, no I/O but the data files' text.
//!
//! - [`experiment`]: the three identification experiments and the held-out one, run on any
//!   [`crate::plant::Plant`].
//! - [`data`]: the CSV they write and its checks (file, line and column named).
//! - [`recording`]: a robot station's recording as experiments (runs of consecutive ticks).
//! - [`replay`]: the model replayed open loop over an experiment; residuals and RMS errors.
//! - [`posterior`]: prior, likelihood with σ integrated out, channel weights from the
//!   residuals' autocorrelation.
//! - [`fit`]: the MAP by Levenberg–Marquardt and the Laplace covariance there.
//! - [`run`]: one identification: fits, channel weights, sampling, diagnostics, verdicts.
//! - [`predictive`]: posterior-predictive bands and prediction errors.
//! - [`online`]: re-identification window by window with forgetting, and the shadow's swap
//!   rule.
//! - [`window`]: the station's last measurements with the state observer's estimates, cut
//!   into segments for re-identification.
//! - [`output`]: the posterior table, correlations, the identified plant file, the summary.
//! - [`mcmc`]: the samplers (DRAM, the affine-invariant ensemble), a bounded Nelder–Mead and
//!   a finite-difference Laplace approximation for any density, and the diagnostics (split
//!   R-hat, bulk and tail ESS, autocorrelation time, summaries, SBC); generic, tested on
//!   posteriors known in closed form.

pub mod data;
pub mod experiment;
pub mod fit;
pub mod mcmc;
pub mod online;
pub mod output;
pub mod posterior;
pub mod predictive;
pub mod recording;
pub mod replay;
pub mod run;
pub mod window;

pub use data::{DataError, DataRules, ExperimentData};
pub use posterior::Posterior;

/// One replay's sums of squared residuals per channel, `None` when the model diverged.
pub type Replayed = Option<[f64; replay::N_CHANNELS]>;

/// A whole residual series (for Jacobians), `None` when the model diverged.
pub type Series = Option<Vec<f64>>;

/// The replays of one batch of parameter vectors over one experiment (up to
/// [`crate::hydraulics::LANES`] of them).
pub type Lanes = Vec<Replayed>;

/// Why identification cannot proceed.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// No data files were given.
    #[error("no experiment data given")]
    NoData,
    /// The plant file's `[ranges]` is empty.
    #[error("the plant file's [ranges] lists no parameter to identify")]
    NothingToIdentify,
    /// A `[ranges]` key is not a plant parameter.
    #[error("ranges: `{0}` is not a parameter of the plant file")]
    UnknownKey(String),
    /// The starting value lies outside its own prior range.
    #[error("ranges: `{key}` = {value} lies outside its range [{lo}, {hi}]")]
    OutsideRange {
        /// The key.
        key: String,
        /// Its value in the plant file.
        value: f64,
        /// Range low.
        lo: f64,
        /// Range high.
        hi: f64,
    },
    /// A data file was refused.
    #[error(transparent)]
    Data(#[from] DataError),
}
