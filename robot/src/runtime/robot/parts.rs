//! The station's inputs ([`RobotRun`]), what a run produced ([`RobotRunReport`]) and why it
//! could not run ([`StationError`]).

use teleop_common::link::session::{LinkError, SessionConfig};
use teleop_common::msg::ModelSource;
use teleop_common::shutdown::StopRequests;

use crate::hydraulics::HydraulicParams;
use crate::identify::online::OnlineError;
use crate::plant::Plant;
use crate::runtime::io;
use crate::runtime::rt::LoopReport;
use crate::station::RobotConfig;
use crate::tuning::config::TunerConfig;
use crate::tuning::optim::OptimError;

/// Why the station could not run.
#[derive(Debug, thiserror::Error)]
pub enum StationError {
    /// Zenoh.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// Bad rig name.
    #[error("rig name: {0}")]
    Keys(#[from] teleop_common::keys::KeyError),
    /// A thread could not be started.
    #[error("starting the {0} thread: {1}")]
    Thread(&'static str, std::io::Error),
    /// A thread panicked.
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
    /// The recording could not be started.
    #[error("recording: {0}")]
    Record(#[from] teleop_common::telemetry::RecordError),
    /// Online re-identification could not start (settings, or the shadow's plant file lacks
    /// the ranges it needs).
    #[error("re-identification: {0}")]
    Reident(#[from] OnlineError),
    /// The tuner's search settings were refused.
    #[error("tuner: {0}")]
    Tuner(#[from] OptimError),
}

/// What a run produced.
#[derive(Debug, Clone, Copy)]
pub struct RobotRunReport {
    /// The loop's figures, with how control ended.
    pub loop_report: LoopReport,
    /// The publisher's figures (None: it did not end in time).
    pub io: Option<io::IoReport>,
    /// Searches the tuner finished (None: it did not end in time).
    pub searches: Option<u64>,
    /// From the valve centred to the end of the teardown (threads, Zenoh, recording) \[ms\].
    pub teardown_ms: f64,
}

/// Everything the station needs.
#[derive(Debug)]
pub struct RobotRun {
    /// Station settings.
    pub config: RobotConfig,
    /// Zenoh.
    pub session: SessionConfig,
    /// Tuner search settings.
    pub search: TunerConfig,
    /// Nominal plant parameters (the shadow's model).
    pub nominal: HydraulicParams,
    /// The plant to drive.
    pub plant: Box<dyn Plant + Send>,
    /// Ask to stop after this long \[s\].
    pub duration_s: Option<f64>,
    /// The station's stop requests (signals; the loop adds its run time's end, threads their
    /// panics).
    pub requests: StopRequests,
    /// Record the station's streams and events into this MCAP file.
    pub record: Option<std::path::PathBuf>,
    /// Where `nominal` (the shadow's parameters) came from.
    pub shadow_source: ModelSource,
    /// An emulated rig's true parameters over the run, for the recording only (the shadow
    /// never sees them).
    pub rig_truth: Option<teleop_common::schema::robot::RigTruth>,
}
