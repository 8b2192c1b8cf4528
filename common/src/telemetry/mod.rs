//! Recordings: a station's streams in an MCAP file, read back (a crash-cut file too), and CSV.
//!
//! - [`Recorder`] writes one station's topics ([`topics`]) into an MCAP file that Foxglove
//!   opens: one channel per topic, messages JSON-encoded (`message_encoding = "json"`, a
//!   minimal `jsonschema` per topic), `log_time`/`publish_time` in ns given by the caller (no
//!   clock is read here), and a [`METADATA_NAME`] metadata record (station, start time,
//!   [`FORMAT_VERSION`]).
//! - Durability: [`Recorder::poll`] closes the current chunk and flushes (+ `sync_data`) the
//!   file at most every [`RecorderOptions::flush_period_ns`] (1 s): a crash loses at most the
//!   messages since the last flush.
//! - Faults are values: the first I/O error (a full disk is `ErrorKind::StorageFull`, "No space
//!   left on device") comes back from `record`/`poll`/`finish` as [`RecordError::Io`]; from then
//!   on the recorder is failed and every call returns [`RecordError::Failed`] without touching
//!   the disk. Recording never stops the station.
//! - [`read_recording`] returns every message in log-time order; a file without footer (a
//!   crash) yields the messages of its complete chunks and `truncated = true`.
//! - [`export_csv`] writes one CSV per topic, the JSON fields flattened into columns.
//!
//! Files: `writer` (the [`Recorder`]), `reader` ([`read_recording`], [`scan_recording`]),
//! `flatten` (JSON fields → column paths), `csv` ([`export_csv`]), `recorder` (the recorder
//! thread and its non-blocking [`RecordSink`]).

use std::io;
use std::path::{Path, PathBuf};

mod csv;
mod flatten;
mod reader;
mod recorder;
#[cfg(test)]
mod tests;
mod writer;

pub use self::csv::export_csv;
pub use self::reader::{RecordedMessage, Recording, RecordingInfo, read_recording, scan_recording};
pub use self::recorder::{RecItem, RecordSink, finish_recorder, spawn_recorder};
pub use self::writer::{RecordStats, Recorder, RecorderOptions};

/// Version of this module's recording layout (topics, metadata keys, JSON encoding); written
/// into the [`METADATA_NAME`] metadata record. Bump it when a reader would misread a file.
pub const FORMAT_VERSION: u32 = 1;

/// Name of the MCAP metadata record written by [`Recorder::create`].
pub const METADATA_NAME: &str = "teleop.recording";

/// Default [`RecorderOptions::flush_period_ns`]: 1 s.
pub const DEFAULT_FLUSH_PERIOD_NS: u64 = 1_000_000_000;

/// Default [`RecorderOptions::chunk_size`]: 1 MiB of uncompressed messages.
pub const DEFAULT_CHUNK_SIZE: u64 = 1 << 20;

/// Largest record (or chunk) [`read_recording`] accepts (bytes), so that a corrupt length field
/// cannot make it allocate without bound.
pub const MAX_RECORD_BYTES: usize = 256 << 20;

/// The topics (MCAP channel names) the stations record.
pub mod topics {
    /// [`crate::msg::RobotState`] (robot: every tick's, the sent ones and those the publisher
    /// skipped when it woke late, which carry the last sent `seq`; operator: received).
    pub const ROBOT_STATE: &str = "/robot/state";
    /// [`crate::msg::Command`] (operator: sent; robot: received).
    pub const OPERATOR_CMD: &str = "/operator/cmd";
    /// The robot's [`crate::msg::LinkReport`].
    pub const ROBOT_LINK: &str = "/robot/link";
    /// The operator's [`crate::msg::LinkReport`].
    pub const OPERATOR_LINK: &str = "/operator/link";
    /// [`crate::msg::TuningReport`] (tuner and switch ledger).
    pub const ROBOT_TUNING: &str = "/robot/tuning";
    /// [`crate::msg::ModelReport`]s of the shadow's online re-identification.
    pub const ROBOT_MODEL: &str = "/robot/model";
    /// The tuner's trace of each judged window: reference, rig and shadow positions, the
    /// search's convergence (robot only; recorded, never sent).
    pub const ROBOT_SHADOW: &str = "/robot/shadow";
    /// Each judged window as the tuner's search saw it, to replay the search offline
    /// ([`crate::schema::JudgedWindow`]; robot only; recorded, never sent).
    pub const ROBOT_WINDOW: &str = "/robot/window";
    /// The robot's [`crate::msg::Event`]s (safety transitions, authority, notes).
    pub const ROBOT_EVENTS: &str = "/robot/events";
    /// The operator's [`crate::msg::Event`]s.
    pub const OPERATOR_EVENTS: &str = "/operator/events";
    /// The operator loop's per-tick trace.
    pub const OPERATOR_TRACE: &str = "/operator/trace";
}

// ---- errors ---------------------------------------------------------------------------------

/// What went wrong while recording, reading or exporting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    /// An I/O operation failed (a full disk is [`io::ErrorKind::StorageFull`]). For a
    /// [`Recorder`] this is the first error: it is failed from then on.
    #[error("{}: {kind}: {source}", path.display())]
    Io {
        /// The recording (or CSV) file.
        path: PathBuf,
        /// The I/O error's kind.
        kind: io::ErrorKind,
        /// The I/O error.
        #[source]
        source: io::Error,
    },
    /// The MCAP writer refused an operation for a reason other than I/O; the recorder is failed.
    #[error("{}: MCAP writer: {message}", path.display())]
    Mcap {
        /// The recording.
        path: PathBuf,
        /// The MCAP library's error text.
        message: String,
    },
    /// A value could not be serialized to JSON. Nothing was written; the recorder goes on.
    #[error("{}: encoding a message on {topic} as JSON: {message}", path.display())]
    Encode {
        /// The recording.
        path: PathBuf,
        /// The topic of the refused message.
        topic: String,
        /// serde_json's error text.
        message: String,
    },
    /// The recorder failed earlier (the error was returned then); nothing more is written.
    #[error("{}: recording stopped after an earlier error ({})", path.display(), kind_text(*.kind))]
    Failed {
        /// The recording.
        path: PathBuf,
        /// Kind of the first error, when it was an I/O error.
        kind: Option<io::ErrorKind>,
    },
    /// The file does not start with the MCAP magic.
    #[error("{}: not an MCAP file", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// The file is MCAP but cannot be read by this build (e.g. an unsupported compression).
    #[error("{}: cannot read this MCAP file: {message}", path.display())]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// The MCAP library's error text.
        message: String,
    },
}

fn kind_text(kind: Option<io::ErrorKind>) -> String {
    match kind {
        Some(k) => k.to_string(),
        None => "not an I/O error".to_owned(),
    }
}

impl RecordError {
    /// The I/O error kind, for [`RecordError::Io`] and for [`RecordError::Failed`] after one.
    pub fn io_kind(&self) -> Option<io::ErrorKind> {
        match self {
            RecordError::Io { kind, .. } => Some(*kind),
            RecordError::Failed { kind, .. } => *kind,
            _ => None,
        }
    }

    /// Whether this is the cheap "failed earlier" error ([`RecordError::Failed`]).
    pub fn is_failed(&self) -> bool {
        matches!(self, RecordError::Failed { .. })
    }

    fn io(path: &Path, source: io::Error) -> Self {
        RecordError::Io {
            path: path.to_owned(),
            kind: source.kind(),
            source,
        }
    }
}
