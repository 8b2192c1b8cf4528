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

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt;
use std::fs::File;
use std::io::{self, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::Serialize;
use serde::de::{DeserializeSeed, MapAccess, SeqAccess, Visitor};
use serde_json::Value;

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
    /// [`crate::msg::RobotState`] (robot: sent; operator: received).
    pub const ROBOT_STATE: &str = "/robot/state";
    /// [`crate::msg::Command`] (operator: sent; robot: received).
    pub const OPERATOR_CMD: &str = "/operator/cmd";
    /// The robot's [`crate::msg::LinkReport`].
    pub const ROBOT_LINK: &str = "/robot/link";
    /// The operator's [`crate::msg::LinkReport`].
    pub const OPERATOR_LINK: &str = "/operator/link";
    /// [`crate::msg::TuningReport`] (tuner and switch ledger).
    pub const ROBOT_TUNING: &str = "/robot/tuning";
    /// The tuner's trace of each judged window: reference, rig and shadow positions, the
    /// search's convergence (robot only; recorded, never sent).
    pub const ROBOT_SHADOW: &str = "/robot/shadow";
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

// ---- the file sink --------------------------------------------------------------------------

/// The first I/O error seen by the sink (the MCAP writer may wrap errors and lose their kind).
#[derive(Debug)]
struct SinkError {
    kind: io::ErrorKind,
    os: Option<i32>,
    text: String,
}

impl SinkError {
    fn to_io(&self) -> io::Error {
        match self.os {
            Some(code) => io::Error::from_raw_os_error(code),
            None => io::Error::new(self.kind, self.text.clone()),
        }
    }
}

/// `BufWriter<File>` that remembers its first error and knows its position (the MCAP writer
/// asks for it at every chunk and metadata record; `BufWriter` would flush to answer).
struct Sink {
    inner: BufWriter<File>,
    pos: u64,
    first_error: Arc<OnceLock<SinkError>>,
}

impl Sink {
    fn note<T>(&self, r: io::Result<T>) -> io::Result<T> {
        if let Err(e) = &r {
            let _ = self.first_error.set(SinkError {
                kind: e.kind(),
                os: e.raw_os_error(),
                text: e.to_string(),
            });
        }
        r
    }
}

impl Write for Sink {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let r = self.inner.write(buf);
        if let Ok(n) = r {
            self.pos += n as u64;
        }
        self.note(r)
    }
    fn write_all(&mut self, buf: &[u8]) -> io::Result<()> {
        let r = self.inner.write_all(buf);
        if r.is_ok() {
            self.pos += buf.len() as u64;
        }
        self.note(r)
    }
    fn flush(&mut self) -> io::Result<()> {
        let r = self.inner.flush();
        self.note(r)
    }
}

impl Seek for Sink {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        if pos == SeekFrom::Current(0) {
            return Ok(self.pos);
        }
        let r = self.inner.seek(pos);
        if let Ok(p) = r {
            self.pos = p;
        }
        self.note(r)
    }
    fn stream_position(&mut self) -> io::Result<u64> {
        Ok(self.pos)
    }
}

// ---- recorder -------------------------------------------------------------------------------

/// Options of a [`Recorder`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecorderOptions {
    /// [`Recorder::poll`] closes the chunk and flushes the file at most this often (ns); a
    /// crash loses at most this much (plus the time between polls). Default 1 s.
    pub flush_period_ns: u64,
    /// After each flush, `sync_data` the file (survives an OS crash or power loss, not only a
    /// process crash). Default true. It blocks for milliseconds on a slow disk.
    pub sync: bool,
    /// Target uncompressed chunk size (bytes); a chunk is also closed at each flush. Default
    /// [`DEFAULT_CHUNK_SIZE`].
    pub chunk_size: u64,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            flush_period_ns: DEFAULT_FLUSH_PERIOD_NS,
            sync: true,
            chunk_size: DEFAULT_CHUNK_SIZE,
        }
    }
}

/// What [`Recorder::finish`] reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RecordStats {
    /// Messages written.
    pub messages: u64,
    /// Size of the finished file (bytes).
    pub bytes: u64,
    /// Topics (channels) written.
    pub topics: usize,
}

struct ChannelSlot {
    id: u16,
    next_sequence: u32,
}

/// Records one station's streams into an MCAP file (see the [module](self) docs).
///
/// Not a real-time object: `record` serializes and may write, `poll` may `sync_data` for
/// milliseconds. Keep it off the 1 kHz loop and off threads with publishing deadlines.
pub struct Recorder {
    path: PathBuf,
    options: RecorderOptions,
    writer: Option<mcap::Writer<Sink>>,
    /// Second handle on the file, for `sync_data` and the final size.
    file: File,
    sink_error: Arc<OnceLock<SinkError>>,
    channels: HashMap<String, ChannelSlot>,
    buf: Vec<u8>,
    last_flush_ns: u64,
    /// Messages written since the last flush.
    dirty: bool,
    messages: u64,
    /// `Some(kind of the first error)` once failed.
    failed: Option<Option<io::ErrorKind>>,
}

impl fmt::Debug for Recorder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path)
            .field("options", &self.options)
            .field("topics", &self.channels.len())
            .field("messages", &self.messages)
            .field("last_flush_ns", &self.last_flush_ns)
            .field("failed", &self.failed)
            .finish_non_exhaustive()
    }
}

impl Recorder {
    /// Creates (truncates) `path` and starts a recording of `station` at `now_ns` with the
    /// default options.
    ///
    /// Errors: the file cannot be created ([`RecordError::Io`]). Write errors (a full disk)
    /// surface at the latest at the first flush ([`Recorder::poll`] or [`Recorder::finish`]).
    pub fn create(path: &Path, station: &str, now_ns: u64) -> Result<Recorder, RecordError> {
        Self::create_with(path, station, now_ns, RecorderOptions::default())
    }

    /// [`Recorder::create`] with explicit options.
    pub fn create_with(
        path: &Path,
        station: &str,
        now_ns: u64,
        options: RecorderOptions,
    ) -> Result<Recorder, RecordError> {
        let file = File::create(path).map_err(|e| RecordError::io(path, e))?;
        let handle = file.try_clone().map_err(|e| RecordError::io(path, e))?;
        let sink_error = Arc::new(OnceLock::new());
        let sink = Sink {
            inner: BufWriter::with_capacity(64 << 10, file),
            pos: 0,
            first_error: Arc::clone(&sink_error),
        };
        let mut rec = Recorder {
            path: path.to_owned(),
            options,
            writer: None,
            file: handle,
            sink_error,
            channels: HashMap::new(),
            buf: Vec::with_capacity(1024),
            last_flush_ns: now_ns,
            dirty: false,
            messages: 0,
            failed: None,
        };
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(concat!("teleop-common ", env!("CARGO_PKG_VERSION")))
            .chunk_size(Some(rec.options.chunk_size))
            .create(sink);
        let mut writer = match writer {
            Ok(w) => w,
            Err(e) => return Err(rec.fail(e)),
        };
        let metadata = mcap::records::Metadata {
            name: METADATA_NAME.to_owned(),
            metadata: BTreeMap::from([
                ("station".to_owned(), station.to_owned()),
                ("start_ns".to_owned(), now_ns.to_string()),
                ("format_version".to_owned(), FORMAT_VERSION.to_string()),
                ("message_encoding".to_owned(), "json".to_owned()),
            ]),
        };
        if let Err(e) = writer.write_metadata(&metadata) {
            return Err(rec.fail(e));
        }
        rec.writer = Some(writer);
        Ok(rec)
    }

    /// The recording's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether an earlier error stopped the recording.
    pub fn is_failed(&self) -> bool {
        self.failed.is_some()
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Records `value` on `topic` at `t_ns` (log and publish time, ns). The topic's channel is
    /// created on first use, with a schema named after `T`: record one type per topic.
    ///
    /// Errors: [`RecordError::Encode`] (nothing written, the recorder goes on); an I/O or MCAP
    /// error (the recorder is failed from then on); [`RecordError::Failed`] after one.
    pub fn record<T: Serialize + ?Sized>(
        &mut self,
        topic: &str,
        t_ns: u64,
        value: &T,
    ) -> Result<(), RecordError> {
        self.record_published(topic, t_ns, t_ns, value)
    }

    /// [`Recorder::record`] with a distinct publish time (e.g. the sender's stamp, ns).
    pub fn record_published<T: Serialize + ?Sized>(
        &mut self,
        topic: &str,
        log_ns: u64,
        publish_ns: u64,
        value: &T,
    ) -> Result<(), RecordError> {
        self.alive()?;
        self.buf.clear();
        if let Err(e) = serde_json::to_writer(&mut self.buf, value) {
            return Err(RecordError::Encode {
                path: self.path.clone(),
                topic: topic.to_owned(),
                message: e.to_string(),
            });
        }
        let Some(writer) = self.writer.as_mut() else {
            return Err(self.failed_error());
        };
        if !self.channels.contains_key(topic) {
            let id = match add_channel::<T>(writer, topic, &self.buf) {
                Ok(id) => id,
                Err(e) => return Err(self.fail(e)),
            };
            let slot = ChannelSlot {
                id,
                next_sequence: 0,
            };
            self.channels.insert(topic.to_owned(), slot);
        }
        let Some(slot) = self.channels.get_mut(topic) else {
            return Err(self.failed_error()); // unreachable: inserted above
        };
        let header = mcap::records::MessageHeader {
            channel_id: slot.id,
            sequence: slot.next_sequence,
            log_time: log_ns,
            publish_time: publish_ns,
        };
        slot.next_sequence = slot.next_sequence.wrapping_add(1);
        if let Err(e) = writer.write_to_known_channel(&header, &self.buf) {
            return Err(self.fail(e));
        }
        self.messages += 1;
        self.dirty = true;
        Ok(())
    }

    /// Flushes if [`RecorderOptions::flush_period_ns`] has passed since the last flush (or
    /// since creation) and messages were written since; returns whether it flushed. Call it
    /// regularly (every loop turn of the recording thread).
    pub fn poll(&mut self, now_ns: u64) -> Result<bool, RecordError> {
        self.alive()?;
        if now_ns.saturating_sub(self.last_flush_ns) < self.options.flush_period_ns {
            return Ok(false);
        }
        if !self.dirty {
            self.last_flush_ns = now_ns;
            return Ok(false);
        }
        self.flush(now_ns)?;
        Ok(true)
    }

    /// Closes the current chunk, flushes the file and (with [`RecorderOptions::sync`])
    /// `sync_data`s it, now: everything recorded so far survives a crash.
    pub fn flush(&mut self, now_ns: u64) -> Result<(), RecordError> {
        self.alive()?;
        let Some(writer) = self.writer.as_mut() else {
            return Err(self.failed_error());
        };
        if let Err(e) = writer.flush() {
            return Err(self.fail(e));
        }
        if self.options.sync
            && let Err(e) = self.file.sync_data()
        {
            return Err(self.fail_io(e));
        }
        self.last_flush_ns = now_ns;
        self.dirty = false;
        Ok(())
    }

    /// Writes the summary and footer, flushes and syncs the file; returns what was recorded.
    pub fn finish(mut self) -> Result<RecordStats, RecordError> {
        self.close()?;
        let bytes = match self.file.metadata() {
            Ok(m) => m.len(),
            Err(e) => return Err(self.fail_io(e)),
        };
        Ok(RecordStats {
            messages: self.messages,
            bytes,
            topics: self.channels.len(),
        })
    }

    /// Summary, footer, flush, `sync_all`; the writer is gone afterwards.
    fn close(&mut self) -> Result<(), RecordError> {
        self.alive()?;
        let Some(mut writer) = self.writer.take() else {
            return Err(self.failed_error());
        };
        if let Err(e) = writer.finish() {
            discard(writer);
            return Err(self.fail(e));
        }
        let mut sink = writer.into_inner();
        if let Err(e) = sink.flush() {
            discard_sink(sink);
            return Err(self.fail_io(e));
        }
        drop(sink);
        if let Err(e) = self.file.sync_all() {
            return Err(self.fail_io(e));
        }
        Ok(())
    }

    fn alive(&self) -> Result<(), RecordError> {
        if self.failed.is_some() {
            Err(self.failed_error())
        } else {
            Ok(())
        }
    }

    fn failed_error(&self) -> RecordError {
        RecordError::Failed {
            path: self.path.clone(),
            kind: self.failed.flatten(),
        }
    }

    /// Marks the recorder failed on an MCAP writer error; returns the error to report.
    fn fail(&mut self, e: mcap::McapError) -> RecordError {
        let err = match (self.sink_error.get(), e) {
            (Some(first), _) => RecordError::io(&self.path, first.to_io()),
            (None, mcap::McapError::Io(io)) => RecordError::io(&self.path, io),
            (None, other) => RecordError::Mcap {
                path: self.path.clone(),
                message: other.to_string(),
            },
        };
        self.mark_failed(&err);
        err
    }

    fn fail_io(&mut self, e: io::Error) -> RecordError {
        let err = RecordError::io(&self.path, e);
        self.mark_failed(&err);
        err
    }

    fn mark_failed(&mut self, err: &RecordError) {
        self.failed = Some(err.io_kind());
        // The writer is in an unknown state: discard it without finishing (a failing disk
        // would fail again). The file stays readable up to its last complete chunk.
        if let Some(w) = self.writer.take() {
            discard(w);
        }
    }
}

impl Drop for Recorder {
    /// Best effort: a recorder dropped without [`Recorder::finish`] still writes its summary
    /// (an error here cannot be returned; it is logged).
    fn drop(&mut self) {
        if self.writer.is_some()
            && let Err(e) = self.close()
        {
            tracing::warn!(error = %e, "recording dropped without finish and not finished");
        }
    }
}

/// Drops an MCAP writer that failed, without letting it write anything more.
fn discard(w: mcap::Writer<Sink>) {
    // `into_inner` only peels the layers (no I/O); the writer's own drop then finds it finished.
    discard_sink(w.into_inner());
}

/// Drops the file sink without flushing its buffer (the disk failed: write nothing more).
fn discard_sink(sink: Sink) {
    let (_file, _unflushed) = sink.inner.into_parts();
}

/// Adds the schema and channel of a topic; `first` is the first message's JSON.
fn add_channel<T: ?Sized>(
    writer: &mut mcap::Writer<Sink>,
    topic: &str,
    first: &[u8],
) -> Result<u16, mcap::McapError> {
    let name = short_type_name(std::any::type_name::<T>());
    let mut schema = serde_json::Map::new();
    schema.insert("title".to_owned(), Value::String(name.to_owned()));
    match first.first() {
        Some(b'{') => {
            schema.insert("type".to_owned(), Value::String("object".to_owned()));
        }
        Some(b'[') => {
            schema.insert("type".to_owned(), Value::String("array".to_owned()));
        }
        _ => {}
    }
    let schema = Value::Object(schema).to_string();
    let schema_id = writer.add_schema(name, "jsonschema", schema.as_bytes())?;
    writer.add_channel(schema_id, topic, "json", &BTreeMap::new())
}

/// `teleop_common::msg::RobotState` → `RobotState`; generics dropped.
fn short_type_name(full: &str) -> &str {
    let base = full.split('<').next().unwrap_or(full);
    base.rsplit("::").next().unwrap_or(base)
}

// ---- reading --------------------------------------------------------------------------------

/// One recorded message.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedMessage {
    /// Its topic (MCAP channel).
    pub topic: String,
    /// Its log time (ns, the recording station's clock).
    pub t_ns: u64,
    /// The message, decoded from JSON.
    pub value: Value,
}

/// What a recording says about itself (metadata, integrity).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecordingInfo {
    /// Station name from the [`METADATA_NAME`] record.
    pub station: Option<String>,
    /// Start time (ns) from that record.
    pub start_ns: Option<u64>,
    /// [`FORMAT_VERSION`] of the writer, from that record.
    pub format_version: Option<u32>,
    /// Every metadata record, in file order: (name, key → value).
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// The file does not end with its footer and magic (a crash, or damage): the messages are
    /// those of its complete, CRC-checked chunks.
    pub truncated: bool,
    /// Why reading stopped before the footer (the MCAP reader's error), when it did.
    pub stop_reason: Option<String>,
    /// Messages returned.
    pub messages: u64,
    /// Messages skipped: not JSON-encoded, invalid JSON, or on an unknown channel.
    pub skipped: u64,
}

/// A recording read back by [`read_recording`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recording {
    /// Metadata and integrity.
    pub info: RecordingInfo,
    /// Every message, in log-time order (file order among equal times).
    pub messages: Vec<RecordedMessage>,
    /// Per topic, the flattened field names (see [`export_csv`]) in the order first seen in
    /// the JSON text: the struct's field order, which [`serde_json::Value`] does not keep.
    pub field_order: BTreeMap<String, Vec<String>>,
}

/// Reads every message of an MCAP recording, in log-time order. Every message is kept in
/// memory as a [`Value`]; for long recordings prefer [`scan_recording`].
///
/// A file cut off by a crash (no footer, possibly a partial last chunk) is read up to its last
/// complete chunk and flagged [`RecordingInfo::truncated`]; so is a file damaged in the middle
/// (reading stops at the damage). A file shorter than the MCAP magic that is a prefix of it
/// (a crash right after creation) reads as empty and truncated.
///
/// Errors: the file cannot be read ([`RecordError::Io`]), is not MCAP
/// ([`RecordError::NotMcap`]), or uses a compression this build lacks
/// ([`RecordError::Unsupported`]).
pub fn read_recording(path: &Path) -> Result<Recording, RecordError> {
    let file = File::open(path).map_err(|e| RecordError::io(path, e))?;
    read_from(path, file)
}

/// Reads a recording from any byte source (`path` names it in errors).
fn read_from(path: &Path, source: impl Read) -> Result<Recording, RecordError> {
    let mut messages = Vec::new();
    let mut order = FieldOrder::default();
    let info = scan(path, source, |topic, t_ns, data| {
        let value = serde_json::from_slice::<Value>(data).ok()?;
        order.note(topic, data);
        messages.push(RecordedMessage {
            topic: topic.to_owned(),
            t_ns,
            value,
        });
        Some(())
    })?;
    messages.sort_by_key(|m| m.t_ns);
    Ok(Recording {
        info,
        messages,
        field_order: order.topics,
    })
}

/// Like [`read_recording`] but hands each message to `on_message` in file order instead of
/// keeping them (bounded memory for long recordings); returns the metadata.
pub fn scan_recording(
    path: &Path,
    mut on_message: impl FnMut(RecordedMessage),
) -> Result<RecordingInfo, RecordError> {
    let file = File::open(path).map_err(|e| RecordError::io(path, e))?;
    scan(path, file, |topic, t_ns, data| {
        let value = serde_json::from_slice::<Value>(data).ok()?;
        on_message(RecordedMessage {
            topic: topic.to_owned(),
            t_ns,
            value,
        });
        Some(())
    })
}

struct ChannelInfo {
    topic: String,
    json: bool,
}

/// Walks the records; `on_json(topic, log_time, data)` gets each JSON message and returns
/// `None` when it could not decode it (counted as skipped).
fn scan(
    path: &Path,
    mut source: impl Read,
    mut on_json: impl FnMut(&str, u64, &[u8]) -> Option<()>,
) -> Result<RecordingInfo, RecordError> {
    let mut info = RecordingInfo::default();
    // The magic, checked here so that "not MCAP" and "cut before the first record" differ.
    let mut magic = [0u8; 8];
    let got = read_full(&mut source, &mut magic).map_err(|e| RecordError::io(path, e))?;
    if magic[..got] != mcap::MAGIC[..got] {
        return Err(RecordError::NotMcap {
            path: path.to_owned(),
        });
    }
    if got < magic.len() {
        info.truncated = true;
        info.stop_reason = Some(format!(
            "the file ends after {got} bytes, in the MCAP magic"
        ));
        return Ok(info);
    }
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(MAX_RECORD_BYTES),
    );
    let mut channels: HashMap<u16, ChannelInfo> = HashMap::new();
    let mut footer = false;
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(ev) => ev,
            Err(e) => {
                if let Some(err) = unsupported(path, &e) {
                    return Err(err);
                }
                info.stop_reason = Some(e.to_string());
                break;
            }
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                // Read what arrives, at most 1 MiB at a time: a damaged length field must not
                // make the buffer grow before the bytes exist.
                let n = read_some(&mut source, reader.insert(need.min(1 << 20)))
                    .map_err(|e| RecordError::io(path, e))?;
                reader.notify_read(n);
            }
            LinearReadEvent::Record { opcode, data } => {
                let record = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => {
                        info.stop_reason = Some(format!("record {opcode:#04x}: {e}"));
                        break;
                    }
                };
                match record {
                    mcap::records::Record::Channel(c) => {
                        channels.insert(
                            c.id,
                            ChannelInfo {
                                topic: c.topic,
                                json: c.message_encoding == "json",
                            },
                        );
                    }
                    mcap::records::Record::Message { header, data } => {
                        match channels.get(&header.channel_id) {
                            Some(ch) if ch.json => {
                                if on_json(&ch.topic, header.log_time, &data).is_some() {
                                    info.messages += 1;
                                } else {
                                    info.skipped += 1;
                                }
                            }
                            _ => info.skipped += 1,
                        }
                    }
                    mcap::records::Record::Metadata(m) => {
                        if m.name == METADATA_NAME {
                            info.station = m.metadata.get("station").cloned();
                            info.start_ns = m.metadata.get("start_ns").and_then(|s| s.parse().ok());
                            info.format_version = m
                                .metadata
                                .get("format_version")
                                .and_then(|s| s.parse().ok());
                        }
                        info.metadata.push((m.name, m.metadata));
                    }
                    mcap::records::Record::Footer(_) => footer = true,
                    _ => {}
                }
            }
        }
    }
    // Cut anywhere, even in the end magic after the footer: the file does not end properly.
    if !footer || info.stop_reason.is_some() {
        info.truncated = true;
    }
    Ok(info)
}

/// An error that is not a cut-off file but a file this build cannot read: a chunk compressed
/// with zstd or lz4 (MCAP's compressions; this build reads only uncompressed chunks). Another
/// name is damage, read as truncation.
fn unsupported(path: &Path, e: &mcap::McapError) -> Option<RecordError> {
    match e {
        mcap::McapError::UnsupportedCompression(name) if name == "zstd" || name == "lz4" => {
            Some(RecordError::Unsupported {
                path: path.to_owned(),
                message: e.to_string(),
            })
        }
        _ => None,
    }
}

/// Reads until `buf` is full or EOF; returns the bytes read.
fn read_full(source: &mut impl Read, buf: &mut [u8]) -> io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match source.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// One `read`, retried on `Interrupted`.
fn read_some(source: &mut impl Read, buf: &mut [u8]) -> io::Result<usize> {
    loop {
        match source.read(buf) {
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            r => return r,
        }
    }
}

// ---- flattening -----------------------------------------------------------------------------

/// Column name of a non-object top-level value.
const ROOT: &str = "value";

fn key_path(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_owned()
    } else {
        format!("{prefix}.{key}")
    }
}

fn index_path(prefix: &str, i: usize) -> String {
    let p = if prefix.is_empty() { ROOT } else { prefix };
    format!("{p}[{i}]")
}

fn leaf_path(prefix: &str) -> &str {
    if prefix.is_empty() { ROOT } else { prefix }
}

/// Flattens `v` into `(column, cell)` pairs: objects with `.`, arrays with `[i]`; `null` is an
/// empty cell, an empty object or array its JSON text, numbers as JSON prints them, strings
/// unquoted (CSV quoting comes later).
fn flatten(v: &Value, prefix: &str, out: &mut Vec<(String, String)>) {
    match v {
        Value::Object(map) if !map.is_empty() => {
            for (k, x) in map {
                flatten(x, &key_path(prefix, k), out);
            }
        }
        Value::Array(items) if !items.is_empty() => {
            for (i, x) in items.iter().enumerate() {
                flatten(x, &index_path(prefix, i), out);
            }
        }
        Value::Null => out.push((leaf_path(prefix).to_owned(), String::new())),
        Value::String(s) => out.push((leaf_path(prefix).to_owned(), s.clone())),
        other => out.push((leaf_path(prefix).to_owned(), other.to_string())),
    }
}

/// Per topic, flattened field names in first-seen document order.
#[derive(Default)]
struct FieldOrder {
    topics: BTreeMap<String, Vec<String>>,
    seen: HashMap<String, HashSet<String>>,
}

impl FieldOrder {
    fn note(&mut self, topic: &str, json: &[u8]) {
        let mut paths = Vec::new();
        let mut de = serde_json::Deserializer::from_slice(json);
        if (PathSeed {
            prefix: String::new(),
            out: &mut paths,
        })
        .deserialize(&mut de)
        .is_err()
        {
            return;
        }
        let seen = self.seen.entry(topic.to_owned()).or_default();
        let order = self.topics.entry(topic.to_owned()).or_default();
        for p in paths {
            if seen.insert(p.clone()) {
                order.push(p);
            }
        }
    }
}

/// Collects the flattened paths of a JSON document in document order (same rules as
/// [`flatten`]).
struct PathSeed<'a> {
    prefix: String,
    out: &'a mut Vec<String>,
}

impl<'de> DeserializeSeed<'de> for PathSeed<'_> {
    type Value = ();
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl PathSeed<'_> {
    fn leaf<E>(self) -> Result<(), E> {
        self.out.push(leaf_path(&self.prefix).to_owned());
        Ok(())
    }
}

impl<'de> Visitor<'de> for PathSeed<'_> {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("any JSON value")
    }
    fn visit_bool<E: serde::de::Error>(self, _: bool) -> Result<(), E> {
        self.leaf()
    }
    fn visit_i64<E: serde::de::Error>(self, _: i64) -> Result<(), E> {
        self.leaf()
    }
    fn visit_u64<E: serde::de::Error>(self, _: u64) -> Result<(), E> {
        self.leaf()
    }
    fn visit_f64<E: serde::de::Error>(self, _: f64) -> Result<(), E> {
        self.leaf()
    }
    fn visit_str<E: serde::de::Error>(self, _: &str) -> Result<(), E> {
        self.leaf()
    }
    fn visit_unit<E: serde::de::Error>(self) -> Result<(), E> {
        self.leaf()
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let mut i = 0;
        while seq
            .next_element_seed(PathSeed {
                prefix: index_path(&self.prefix, i),
                out: &mut *self.out,
            })?
            .is_some()
        {
            i += 1;
        }
        if i == 0 {
            self.out.push(leaf_path(&self.prefix).to_owned());
        }
        Ok(())
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut n = 0;
        while let Some(k) = map.next_key::<String>()? {
            map.next_value_seed(PathSeed {
                prefix: key_path(&self.prefix, &k),
                out: &mut *self.out,
            })?;
            n += 1;
        }
        if n == 0 {
            self.out.push(leaf_path(&self.prefix).to_owned());
        }
        Ok(())
    }
}

// ---- CSV ------------------------------------------------------------------------------------

/// Writes one CSV per topic into `out_dir` (created if missing), returning the files in order
/// of the topics' first messages.
///
/// A file is named after its topic (`/robot/state` → `robot_state.csv`). Its header is `t_s`
/// (log time in seconds, exact decimal) followed by the union of the topic's flattened fields
/// (nested objects joined with `.`, array items as `[i]`: `gains[0]`), in first-seen order
/// ([`Recording::field_order`] when known: the struct's order); a field named `t_s` itself
/// (e.g. [`crate::msg::TuningReport::t_s`]) is headed `msg.t_s`. A message without a field has
/// an empty cell, and so has a `null`. Numbers are written as JSON prints them, strings as
/// text; a cell with `,`, `"`, CR or LF is quoted per RFC 4180. Lines end with LF.
pub fn export_csv(rec: &Recording, out_dir: &Path) -> Result<Vec<PathBuf>, RecordError> {
    std::fs::create_dir_all(out_dir).map_err(|e| RecordError::io(out_dir, e))?;
    // Topics in order of first message, each with its messages.
    let mut order: Vec<&str> = Vec::new();
    let mut by_topic: HashMap<&str, Vec<&RecordedMessage>> = HashMap::new();
    for m in &rec.messages {
        by_topic
            .entry(m.topic.as_str())
            .or_insert_with(|| {
                order.push(m.topic.as_str());
                Vec::new()
            })
            .push(m);
    }
    let mut names = HashSet::new();
    let mut files = Vec::new();
    let mut cells = Vec::new();
    for topic in order {
        let msgs = by_topic.get(topic).map(Vec::as_slice).unwrap_or_default();
        // Columns: the known order first, then any field it lacks, as first seen.
        let mut columns: Vec<String> = rec.field_order.get(topic).cloned().unwrap_or_default();
        let mut index: HashMap<String, usize> = columns
            .iter()
            .enumerate()
            .map(|(i, c)| (c.clone(), i))
            .collect();
        for m in msgs {
            cells.clear();
            flatten(&m.value, "", &mut cells);
            for (k, _) in cells.drain(..) {
                if !index.contains_key(&k) {
                    index.insert(k.clone(), columns.len());
                    columns.push(k);
                }
            }
        }
        let path = out_dir.join(csv_name(topic, &mut names));
        let io_err = |e| RecordError::io(&path, e);
        let mut w = BufWriter::new(File::create(&path).map_err(io_err)?);
        let mut line = String::from(TIME_COLUMN);
        for c in &columns {
            line.push(',');
            // A field of the message named like the time column is headed `msg.t_s`.
            if c == TIME_COLUMN {
                line.push_str("msg.");
            }
            push_cell(&mut line, c);
        }
        line.push('\n');
        w.write_all(line.as_bytes()).map_err(io_err)?;
        let mut row: Vec<Option<String>> = vec![None; columns.len()];
        for m in msgs {
            cells.clear();
            flatten(&m.value, "", &mut cells);
            row.iter_mut().for_each(|c| *c = None);
            for (k, v) in cells.drain(..) {
                if let Some(&i) = index.get(&k) {
                    row[i] = Some(v);
                }
            }
            line.clear();
            line.push_str(&format!(
                "{}.{:09}",
                m.t_ns / 1_000_000_000,
                m.t_ns % 1_000_000_000
            ));
            for c in &row {
                line.push(',');
                if let Some(v) = c {
                    push_cell(&mut line, v);
                }
            }
            line.push('\n');
            w.write_all(line.as_bytes()).map_err(io_err)?;
        }
        w.flush().map_err(io_err)?;
        files.push(path);
    }
    Ok(files)
}

/// Header of the log-time column of every CSV.
const TIME_COLUMN: &str = "t_s";

/// `/robot/state` → `robot_state.csv`, unique within `taken`.
fn csv_name(topic: &str, taken: &mut HashSet<String>) -> String {
    let base: String = topic
        .trim_start_matches('/')
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let base = if base.is_empty() {
        "topic".to_owned()
    } else {
        base
    };
    let mut name = format!("{base}.csv");
    let mut n = 2;
    while !taken.insert(name.clone()) {
        name = format!("{base}_{n}.csv");
        n += 1;
    }
    name
}

/// Appends `s` as a CSV field, quoted per RFC 4180 when it holds `,`, `"`, CR or LF.
fn push_cell(line: &mut String, s: &str) {
    if s.contains([',', '"', '\r', '\n']) {
        line.push('"');
        line.push_str(&s.replace('"', "\"\""));
        line.push('"');
    } else {
        line.push_str(s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{
        Command, Event, EventKind, LinkReport, LinkState, RobotState, SafetyReason, SafetyState,
        Station, SwitchOutcome, TuningReport,
    };
    use std::sync::atomic::{AtomicU64, Ordering};

    const MS: u64 = 1_000_000;
    const S: u64 = 1_000_000_000;

    /// A fresh path under the temp dir (unique per process and call); removed by `Tmp::drop`.
    struct Tmp(PathBuf);

    impl Tmp {
        fn new(tag: &str) -> Tmp {
            static N: AtomicU64 = AtomicU64::new(0);
            let n = N.fetch_add(1, Ordering::Relaxed);
            Tmp(std::env::temp_dir()
                .join(format!("teleop-telemetry-{}-{n}-{tag}", std::process::id())))
        }
    }

    impl Drop for Tmp {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn state(i: u64) -> RobotState {
        let x = i as f64;
        RobotState {
            seq: i,
            t_ns: i * MS,
            echo_seq: i.saturating_sub(1),
            echo_sent_ns: 7 * i,
            hold_ns: 1234,
            echo_session_id: 42,
            pos_m: 0.001 * x,
            vel_mps: -0.5 + 1e-4 * x,
            setpoint_pos_m: 0.1,
            force_n: if i.is_multiple_of(7) { 0.0 } else { 12.5 * x },
            force_saturated: i.is_multiple_of(100),
            p1_pa: 1.93e6 + x,
            p2_pa: 3.66e6,
            u_v: 0.25,
            gains: [60.0 + x, 0.5, 1e-3],
            safety: if i.is_multiple_of(2) {
                SafetyState::Armed
            } else {
                SafetyState::Holding
            },
            safety_reason: SafetyReason::None,
            authority_session_id: 42,
        }
    }

    fn cmd(i: u64) -> Command {
        Command {
            session_id: 42,
            seq: i,
            sent_ns: i * MS + 3,
            setpoint_pos_m: 0.0001 * i as f64,
            setpoint_vel_mps: 0.0,
            deadman: !i.is_multiple_of(3),
            stop_request: false,
            echo_seq: i,
            echo_t_ns: i * MS,
            echo_hold_ns: 10,
        }
    }

    fn event(i: u64) -> Event {
        Event {
            station: Station::Robot,
            t_ns: i * MS,
            kind: if (i / 250).is_multiple_of(2) {
                EventKind::SafetyTransition {
                    from: SafetyState::Armed,
                    to: SafetyState::Stopping,
                    reason: SafetyReason::LinkLost,
                }
            } else {
                EventKind::Note {
                    text: format!("note \"{i}\", with a comma\nand a newline"),
                }
            },
        }
    }

    fn link(i: u64) -> LinkReport {
        LinkReport {
            station: Station::Robot,
            t_ns: i * MS,
            state: LinkState::Healthy,
            rtt_p50_us: 120.0,
            rtt_p99_us: 300.5,
            rtt_p999_us: 800.0,
            rtt_last_us: 110.0,
            jitter_us: 5.0,
            loss_frac: 0.0,
            stale_ms: 1.0,
            received: i,
            lost: 0,
            decode_errors: 0,
            loop_overruns: 0,
            loop_jitter_p99_us: 3.0,
            loop_jitter_max_us: 9.0,
        }
    }

    /// What the simulated robot station records at tick `i` (1 kHz).
    fn tick(rec: &mut Recorder, i: u64) -> Result<(), RecordError> {
        let t = i * MS;
        rec.record(topics::ROBOT_STATE, t, &state(i))?;
        rec.record(topics::OPERATOR_CMD, t, &cmd(i))?;
        if i.is_multiple_of(100) {
            rec.record(topics::ROBOT_LINK, t, &link(i))?;
        }
        if i.is_multiple_of(250) {
            rec.record(topics::ROBOT_EVENTS, t, &event(i))?;
        }
        Ok(())
    }

    fn of<T: serde::de::DeserializeOwned>(m: &RecordedMessage) -> T {
        serde_json::from_value(m.value.clone()).expect("decodes")
    }

    #[test]
    fn round_trip_of_several_topics() {
        let tmp = Tmp::new("rt.mcap");
        let mut rec = Recorder::create(&tmp.0, "robot", 5).expect("create");
        let n = 1500;
        for i in 0..n {
            tick(&mut rec, i).expect("record");
            rec.poll(i * MS).expect("poll");
        }
        let tuning = TuningReport {
            window: 3,
            t_s: 1.5,
            gains: [60.0, 0.5, 0.001],
            candidate: None,
            real_ise_m2s: 1e-9,
            shadow_ise_m2s: Some(2e-9),
            linear_ise_est_m2s: 0.0,
            outcome: SwitchOutcome::Kept,
            evaluations: 90,
            rejected: 1,
        };
        rec.record(topics::ROBOT_TUNING, n * MS, &tuning)
            .expect("record");
        let stats = rec.finish().expect("finish");
        let expected = 2 * n + n.div_ceil(100) + n.div_ceil(250) + 1;
        assert_eq!(stats.messages, expected);
        assert_eq!(stats.topics, 5);
        assert_eq!(stats.bytes, std::fs::metadata(&tmp.0).expect("size").len());

        let r = read_recording(&tmp.0).expect("read");
        assert!(!r.info.truncated);
        assert_eq!(r.info.stop_reason, None);
        assert_eq!(r.info.skipped, 0);
        assert_eq!(r.info.station.as_deref(), Some("robot"));
        assert_eq!(r.info.start_ns, Some(5));
        assert_eq!(r.info.format_version, Some(FORMAT_VERSION));
        assert_eq!(r.messages.len() as u64, expected);
        assert_eq!(r.info.messages, expected);
        assert!(r.messages.windows(2).all(|w| w[0].t_ns <= w[1].t_ns));
        let mut states = 0;
        let mut cmds = 0;
        let mut events = 0;
        let mut links = 0;
        for m in &r.messages {
            let i = m.t_ns / MS;
            match m.topic.as_str() {
                topics::ROBOT_STATE => {
                    assert_eq!(of::<RobotState>(m), state(i));
                    states += 1;
                }
                topics::OPERATOR_CMD => {
                    assert_eq!(of::<Command>(m), cmd(i));
                    cmds += 1;
                }
                topics::ROBOT_LINK => {
                    assert_eq!(of::<LinkReport>(m), link(i));
                    links += 1;
                }
                topics::ROBOT_EVENTS => {
                    assert_eq!(of::<Event>(m), event(i));
                    events += 1;
                }
                topics::ROBOT_TUNING => assert_eq!(of::<TuningReport>(m), tuning),
                other => panic!("unexpected topic {other}"),
            }
        }
        assert_eq!((states, cmds, links, events), (n, n, 15, 6));
        // The struct's field order is kept for CSV columns.
        let order = &r.field_order[topics::ROBOT_STATE];
        assert_eq!(&order[..3], ["seq", "t_ns", "echo_seq"]);
        assert!(order.contains(&"gains[2]".to_owned()));
    }

    /// A station moves its recorder into a thread of its own.
    #[test]
    fn recorder_is_send() {
        fn send<T: Send>() {}
        send::<Recorder>();
        send::<RecordError>();
    }

    #[test]
    fn poll_flushes_at_most_every_period() {
        let tmp = Tmp::new("poll.mcap");
        let mut rec = Recorder::create(&tmp.0, "robot", 0).expect("create");
        rec.record(topics::ROBOT_STATE, 0, &state(0))
            .expect("record");
        assert!(!rec.poll(999 * MS).expect("poll"));
        assert!(rec.poll(S).expect("poll"));
        assert!(!rec.poll(S + 1).expect("poll"));
        // Nothing new: no flush even when the period has passed.
        assert!(!rec.poll(3 * S).expect("poll"));
        rec.record(topics::ROBOT_STATE, 3 * S, &state(1))
            .expect("record");
        assert!(!rec.poll(3 * S + 999 * MS).expect("poll"));
        assert!(rec.poll(4 * S).expect("poll"));
        rec.finish().expect("finish");
    }

    /// Records `n` ticks at 1 kHz, polling every tick, then dies without finishing (no finish,
    /// no drop: buffered bytes are lost); returns (ticks read back, tick of the last flush).
    fn crash_after(n: u64) -> (u64, u64) {
        let tmp = Tmp::new("crash.mcap");
        let mut rec = Recorder::create(&tmp.0, "robot", 0).expect("create");
        let mut last_flush_tick = None;
        for i in 0..n {
            tick(&mut rec, i).expect("record");
            if rec.poll(i * MS).expect("poll") {
                last_flush_tick = Some(i);
            }
        }
        let last_flush_tick = last_flush_tick.expect("flushed");
        std::mem::forget(rec); // the crash
        let r = read_recording(&tmp.0).expect("read");
        assert!(r.info.truncated);
        assert_eq!(r.info.station.as_deref(), Some("robot"));
        let states: Vec<&RecordedMessage> = r
            .messages
            .iter()
            .filter(|m| m.topic == topics::ROBOT_STATE)
            .collect();
        for (i, m) in states.iter().enumerate() {
            assert_eq!(of::<RobotState>(m), state(i as u64));
        }
        let cmds = r
            .messages
            .iter()
            .filter(|m| m.topic == topics::OPERATOR_CMD);
        assert_eq!(cmds.count(), states.len());
        (states.len() as u64, last_flush_tick)
    }

    /// A crash loses exactly what came after the last flush: less than one flush period.
    #[test]
    fn crash_loses_at_most_the_last_flush_period() {
        for n in [1001, 3700, 4000] {
            let (kept, last_flush) = crash_after(n);
            let lost = n - kept;
            eprintln!(
                "crash after {n} ticks (last flush at tick {last_flush}): {kept} kept, {lost} lost \
                 = {:.3} s",
                lost as f64 / 1000.0
            );
            assert_eq!(
                kept,
                last_flush + 1,
                "everything up to the last flush, nothing after"
            );
            assert!(lost < 1000, "lost {lost} ms");
        }
    }

    /// The same records written to memory-like bytes, cut at every offset.
    #[test]
    fn cut_at_any_offset_reads_a_prefix() {
        let tmp = Tmp::new("cut.mcap");
        let opts = RecorderOptions {
            flush_period_ns: 4 * MS,
            sync: false,
            ..RecorderOptions::default()
        };
        let mut rec = Recorder::create_with(&tmp.0, "operator", 0, opts).expect("create");
        let n = 40;
        for i in 0..n {
            tick(&mut rec, i).expect("record");
            rec.poll(i * MS).expect("poll");
        }
        rec.finish().expect("finish");
        let bytes = std::fs::read(&tmp.0).expect("read");
        let full = read_from(&tmp.0, bytes.as_slice()).expect("full");
        assert!(!full.info.truncated);
        let total = full.messages.len();
        let mut last = 0;
        let mut distinct = HashSet::new();
        for cut in 0..bytes.len() {
            let r = read_from(&tmp.0, &bytes[..cut]).expect("a cut file reads");
            assert!(r.info.truncated, "cut at {cut}");
            assert!(r.info.stop_reason.is_some(), "cut at {cut}");
            let k = r.messages.len();
            assert_eq!(r.messages[..], full.messages[..k], "cut at {cut}");
            assert!(k >= last, "cut at {cut}: {k} < {last}");
            last = k;
            distinct.insert(k);
        }
        // Several chunks were cut through, and the end of the data has everything.
        assert!(distinct.len() > 5, "{distinct:?}");
        assert_eq!(last, total);
        // The same through a real file.
        let cut_file = Tmp::new("cut2.mcap");
        std::fs::write(&cut_file.0, &bytes[..bytes.len() / 2]).expect("write");
        let r = read_recording(&cut_file.0).expect("read");
        assert!(r.info.truncated);
        assert!(!r.messages.is_empty() && r.messages.len() < total);
    }

    #[test]
    fn damaged_bytes_never_panic() {
        let tmp = Tmp::new("dmg.mcap");
        let mut rec = Recorder::create(&tmp.0, "robot", 0).expect("create");
        for i in 0..300 {
            tick(&mut rec, i).expect("record");
            rec.poll(i * 10 * MS).expect("poll");
        }
        rec.finish().expect("finish");
        let bytes = std::fs::read(&tmp.0).expect("read");
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for _ in 0..2000 {
            let mut b = bytes.clone();
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let at = 8 + (x as usize) % (b.len() - 8);
            b[at] ^= 1u8 << (x >> 61);
            // Damage is reported as truncation (or, in the summary, not at all): no panic.
            let _ = read_from(&tmp.0, b.as_slice()).expect("reads");
        }
    }

    #[test]
    fn not_mcap_is_an_error_and_an_empty_cut_is_not() {
        let tmp = Tmp::new("junk.mcap");
        std::fs::write(&tmp.0, b"hello, world: not an mcap file").expect("write");
        assert!(matches!(
            read_recording(&tmp.0),
            Err(RecordError::NotMcap { .. })
        ));
        std::fs::write(&tmp.0, &mcap::MAGIC[..3]).expect("write");
        let r = read_recording(&tmp.0).expect("read");
        assert!(r.info.truncated && r.messages.is_empty());
        let missing = Tmp::new("missing.mcap");
        match read_recording(&missing.0) {
            Err(RecordError::Io { kind, path, .. }) => {
                assert_eq!(kind, io::ErrorKind::NotFound);
                assert_eq!(path, missing.0);
            }
            other => panic!("{other:?}"),
        }
    }

    /// A zstd chunk (as Foxglove's tools write by default) is refused, not read as a cut file.
    #[test]
    fn compressed_chunks_are_unsupported_not_truncated() {
        fn record(out: &mut Vec<u8>, op: u8, body: &[u8]) {
            out.push(op);
            out.extend_from_slice(&(body.len() as u64).to_le_bytes());
            out.extend_from_slice(body);
        }
        fn string(out: &mut Vec<u8>, s: &str) {
            out.extend_from_slice(&(s.len() as u32).to_le_bytes());
            out.extend_from_slice(s.as_bytes());
        }
        let mut header = Vec::new();
        string(&mut header, "");
        string(&mut header, "hand-made");
        let mut chunk = Vec::new();
        chunk.extend_from_slice(&0u64.to_le_bytes()); // message start time
        chunk.extend_from_slice(&0u64.to_le_bytes()); // message end time
        chunk.extend_from_slice(&100u64.to_le_bytes()); // uncompressed size
        chunk.extend_from_slice(&0u32.to_le_bytes()); // uncompressed crc (none)
        string(&mut chunk, "zstd");
        chunk.extend_from_slice(&4u64.to_le_bytes()); // compressed size
        chunk.extend_from_slice(&[0x28, 0xb5, 0x2f, 0xfd]);
        let mut bytes = mcap::MAGIC.to_vec();
        record(&mut bytes, 0x01, &header);
        record(&mut bytes, 0x06, &chunk);
        let path = Path::new("zstd.mcap");
        match read_from(path, bytes.as_slice()) {
            Err(e @ RecordError::Unsupported { .. }) => assert!(e.to_string().contains("zstd")),
            other => panic!("{other:?}"),
        }
        // Without the chunk, the same bytes are a cut file.
        let cut = read_from(path, &bytes[..bytes.len() - chunk.len() - 9]).expect("reads");
        assert!(cut.info.truncated && cut.messages.is_empty());
        assert!(cut.info.stop_reason.is_some());
    }

    #[test]
    fn empty_recording_finishes_and_reads_back() {
        let tmp = Tmp::new("empty.mcap");
        let rec = Recorder::create(&tmp.0, "operator", 77).expect("create");
        let stats = rec.finish().expect("finish");
        assert_eq!((stats.messages, stats.topics), (0, 0));
        assert!(stats.bytes > 0);
        let r = read_recording(&tmp.0).expect("read");
        assert!(!r.info.truncated);
        assert!(r.messages.is_empty());
        assert_eq!(r.info.station.as_deref(), Some("operator"));
        assert_eq!(r.info.start_ns, Some(77));
        let dir = Tmp::new("empty-csv");
        assert!(export_csv(&r, &dir.0).expect("csv").is_empty());
    }

    #[test]
    fn dropped_recorder_still_finishes_the_file() {
        let tmp = Tmp::new("drop.mcap");
        {
            let mut rec = Recorder::create(&tmp.0, "robot", 0).expect("create");
            tick(&mut rec, 0).expect("record");
        }
        let r = read_recording(&tmp.0).expect("read");
        assert!(!r.info.truncated);
        assert_eq!(r.messages.len(), 4);
    }

    #[test]
    fn encode_error_does_not_fail_the_recorder() {
        let tmp = Tmp::new("enc.mcap");
        let mut rec = Recorder::create(&tmp.0, "robot", 0).expect("create");
        let bad: HashMap<(u8, u8), u8> = HashMap::from([((1, 2), 3)]);
        let err = rec.record("/bad", 0, &bad).expect_err("non-string keys");
        assert!(
            matches!(err, RecordError::Encode { ref topic, .. } if topic == "/bad"),
            "{err}"
        );
        assert!(!rec.is_failed());
        rec.record(topics::ROBOT_STATE, 1, &state(1))
            .expect("record");
        let stats = rec.finish().expect("finish");
        assert_eq!((stats.messages, stats.topics), (1, 1));
    }

    /// `/dev/full` accepts the open and fails every write with ENOSPC.
    #[cfg(target_os = "linux")]
    #[test]
    fn full_disk_is_reported_once_then_failed() {
        let full = Path::new("/dev/full");
        if !full.exists() {
            eprintln!("no /dev/full: skipped");
            return;
        }
        let check_enospc = |e: &RecordError| {
            assert_eq!(e.io_kind(), Some(io::ErrorKind::StorageFull), "{e}");
            assert!(e.to_string().contains("No space left on device"), "{e}");
            assert!(e.to_string().contains("/dev/full"), "{e}");
        };
        // Through poll (or record, whichever writes first).
        let mut rec = Recorder::create(full, "robot", 0).expect("open succeeds");
        let mut first = None;
        for i in 0..2000 {
            if let Err(e) = tick(&mut rec, i).and_then(|()| rec.poll(i * MS).map(drop)) {
                first = Some((i, e));
                break;
            }
        }
        let (i, e) = first.expect("the full disk is reported");
        eprintln!("full disk reported at tick {i}: {e}");
        assert!(i <= 1000, "reported at tick {i}, after the first flush");
        assert!(matches!(e, RecordError::Io { .. }), "{e}");
        check_enospc(&e);
        assert!(rec.is_failed());
        let again = rec
            .record(topics::ROBOT_STATE, 0, &state(0))
            .expect_err("failed");
        assert!(again.is_failed(), "{again}");
        assert_eq!(again.io_kind(), Some(io::ErrorKind::StorageFull));
        assert!(rec.poll(10 * S).expect_err("failed").is_failed());
        assert!(rec.flush(10 * S).expect_err("failed").is_failed());
        assert!(rec.finish().expect_err("failed").is_failed());

        // Through finish, with nothing recorded.
        let rec = Recorder::create(full, "robot", 0).expect("open succeeds");
        let e = rec.finish().expect_err("the full disk is reported");
        check_enospc(&e);
    }

    #[test]
    fn csv_flattens_nested_values_cell_by_cell() {
        let msg = |topic: &str, t_ns: u64, value: Value| RecordedMessage {
            topic: topic.to_owned(),
            t_ns,
            value,
        };
        let rec = Recording {
            info: RecordingInfo::default(),
            messages: vec![
                msg(
                    "/robot/state",
                    1_500_000_000,
                    serde_json::json!({"b": 1, "a": {"x": 2.5, "y": [1, 2]}, "s": "plain"}),
                ),
                msg(
                    "/robot/events",
                    2_000_000_001,
                    serde_json::json!("just text"),
                ),
                msg(
                    "/robot/state",
                    3_000_000_000,
                    serde_json::json!({"a": {"y": [3]}, "n": null, "s": "a,\"b\"\nc", "z": true,
                                       "e": [], "o": {}}),
                ),
            ],
            // As read_recording would give it: document order for the first message.
            field_order: BTreeMap::from([(
                "/robot/state".to_owned(),
                vec!["b".to_owned(), "a.x".to_owned(), "a.y[0]".to_owned()],
            )]),
        };
        let dir = Tmp::new("csv");
        let files = export_csv(&rec, &dir.0).expect("csv");
        assert_eq!(
            files,
            vec![
                dir.0.join("robot_state.csv"),
                dir.0.join("robot_events.csv")
            ]
        );
        let text = std::fs::read_to_string(&files[0]).expect("read");
        let lines: Vec<&str> = text.split_inclusive('\n').collect();
        assert_eq!(lines.len(), 4, "{text}");
        // Known order first, then the rest as first seen (Value's map order).
        assert_eq!(lines[0], "t_s,b,a.x,a.y[0],a.y[1],s,e,n,o,z\n");
        assert_eq!(lines[1], "1.500000000,1,2.5,1,2,plain,,,,\n");
        assert_eq!(lines[2], "3.000000000,,,3,,\"a,\"\"b\"\"\n");
        assert_eq!(lines[3], "c\",[],,{},true\n");
        let text = std::fs::read_to_string(&files[1]).expect("read");
        assert_eq!(text, "t_s,value\n2.000000001,just text\n");
    }

    #[test]
    fn csv_of_a_recording_uses_struct_order() {
        let tmp = Tmp::new("csv.mcap");
        let mut rec = Recorder::create(&tmp.0, "robot", 0).expect("create");
        for i in 0..3 {
            tick(&mut rec, i * 250).expect("record");
        }
        let tuning = TuningReport {
            window: 0,
            t_s: 0.5,
            gains: [1.0, 2.0, 3.0],
            candidate: None,
            real_ise_m2s: 0.25,
            shadow_ise_m2s: None,
            linear_ise_est_m2s: 0.0,
            outcome: SwitchOutcome::Kept,
            evaluations: 0,
            rejected: 0,
        };
        rec.record(topics::ROBOT_TUNING, 600 * MS, &tuning)
            .expect("record");
        let with_candidate = TuningReport {
            candidate: Some([4.0, 5.0, 6.0]),
            shadow_ise_m2s: Some(0.125),
            outcome: SwitchOutcome::Switched,
            ..tuning
        };
        rec.record(topics::ROBOT_TUNING, 700 * MS, &with_candidate)
            .expect("record");
        rec.finish().expect("finish");
        let r = read_recording(&tmp.0).expect("read");
        let dir = Tmp::new("csv-out");
        let files = export_csv(&r, &dir.0).expect("csv");
        let names: Vec<String> = files
            .iter()
            .map(|f| f.file_name().expect("name").to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "robot_state.csv",
                "operator_cmd.csv",
                "robot_link.csv",
                "robot_events.csv",
                "robot_tuning.csv"
            ]
        );
        let state_csv = std::fs::read_to_string(dir.0.join("robot_state.csv")).expect("read");
        let header = state_csv.lines().next().expect("header");
        assert!(
            header.starts_with("t_s,seq,t_ns,echo_seq,echo_sent_ns,hold_ns,echo_session_id,pos_m,"),
            "{header}"
        );
        assert!(header.contains(",gains[0],gains[1],gains[2],safety,safety_reason,"));
        assert_eq!(state_csv.lines().count(), 4);
        let row1: Vec<&str> = state_csv.lines().nth(2).expect("row").split(',').collect();
        assert_eq!(row1[0], "0.250000000");
        assert_eq!(row1[1], "250");
        let tuning_csv = std::fs::read_to_string(dir.0.join("robot_tuning.csv")).expect("read");
        let lines: Vec<&str> = tuning_csv.lines().collect();
        assert_eq!(
            lines[0],
            "t_s,window,msg.t_s,gains[0],gains[1],gains[2],candidate,real_ise_m2s,shadow_ise_m2s,\
             linear_ise_est_m2s,outcome,evaluations,rejected,candidate[0],candidate[1],candidate[2]"
        );
        assert_eq!(
            lines[1],
            "0.600000000,0,0.5,1.0,2.0,3.0,,0.25,,0.0,Kept,0,0,,,"
        );
        assert_eq!(
            lines[2],
            "0.700000000,0,0.5,1.0,2.0,3.0,,0.25,0.125,0.0,Switched,0,0,4.0,5.0,6.0"
        );
        let events_csv = std::fs::read_to_string(dir.0.join("robot_events.csv")).expect("read");
        assert!(
            events_csv.starts_with(
                "t_s,station,t_ns,kind.SafetyTransition.from,kind.SafetyTransition.to,\
                 kind.SafetyTransition.reason,kind.Note.text\n"
            ),
            "{events_csv}"
        );
    }
}

// ---- the recorder thread --------------------------------------------------------------------

/// One item for the recorder thread.
#[derive(Debug, Clone)]
pub enum RecItem {
    /// A wire message on `topic`.
    Msg {
        /// The topic ([`topics`]).
        topic: &'static str,
        /// Station time [ns].
        t_ns: u64,
        /// The message.
        msg: crate::msg::Message,
    },
    /// Any JSON value on `topic` (events, the operator's per-tick trace).
    Json {
        /// The topic ([`topics`]).
        topic: &'static str,
        /// Station time [ns].
        t_ns: u64,
        /// The value.
        value: serde_json::Value,
    },
}

/// The stations' side of the recorder thread: never blocks. A full queue drops the item
/// and counts it; after a write error (full disk) nothing more is queued.
#[derive(Debug, Clone)]
pub struct RecordSink {
    tx: std::sync::mpsc::SyncSender<RecItem>,
    dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
    failed: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl RecordSink {
    /// Queues `item` (dropped and counted when the queue is full or the recorder failed).
    pub fn send(&self, item: RecItem) {
        use std::sync::atomic::Ordering;
        if self.failed.load(Ordering::Acquire) || self.tx.try_send(item).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Items dropped so far (queue full, or after a failure).
    pub fn dropped(&self) -> u64 {
        self.dropped.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Whether the recorder has failed (e.g. the disk is full).
    pub fn failed(&self) -> bool {
        self.failed.load(std::sync::atomic::Ordering::Acquire)
    }
}

/// Starts the recorder thread writing `path` for `station`; `now_ns` is the station clock.
/// The thread flushes (and syncs) at least every second, so a crash loses at most about the
/// last second; the first write error is logged (error level) and sets [`RecordSink::failed`],
/// the station keeps running. Join the handle after dropping every sink to finish the file.
pub fn spawn_recorder(
    path: &Path,
    station: &str,
    now_ns: impl Fn() -> u64 + Send + 'static,
) -> Result<
    (
        RecordSink,
        std::thread::JoinHandle<Result<RecordStats, RecordError>>,
    ),
    RecordError,
> {
    use std::sync::atomic::Ordering;
    let mut rec = Recorder::create(path, station, now_ns())?;
    // 1 kHz streams plus events: a few seconds of slack before dropping.
    let (tx, rx) = std::sync::mpsc::sync_channel::<RecItem>(16_384);
    let dropped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let failed = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sink = RecordSink {
        tx,
        dropped,
        failed: std::sync::Arc::clone(&failed),
    };
    let shown = path.display().to_string();
    let handle = std::thread::Builder::new()
        .name("recorder".into())
        .spawn(move || {
            let report = |e: &RecordError| {
                if !failed.swap(true, Ordering::AcqRel) {
                    tracing::error!(path = %shown, "recording failed, nothing more is recorded: {e}");
                }
            };
            loop {
                let item = rx.recv_timeout(std::time::Duration::from_millis(100));
                let r = match item {
                    Ok(RecItem::Msg { topic, t_ns, msg }) => match &msg {
                        crate::msg::Message::Command(c) => rec.record(topic, t_ns, c),
                        crate::msg::Message::State(s) => rec.record(topic, t_ns, s),
                        crate::msg::Message::Link(l) => rec.record(topic, t_ns, l),
                        crate::msg::Message::Tuning(t) => rec.record(topic, t_ns, t),
                        crate::msg::Message::Event(e) => rec.record(topic, t_ns, e),
                    },
                    Ok(RecItem::Json { topic, t_ns, value }) => rec.record(topic, t_ns, &value),
                    Err(std::sync::mpsc::RecvTimeoutError::Timeout) => Ok(()),
                    Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
                };
                // An encode error is one message lost; an I/O error fails the recorder.
                if let Err(e) = r.and_then(|()| rec.poll(now_ns()).map(|_| ())) {
                    if matches!(e, RecordError::Encode { .. }) {
                        tracing::warn!("recording: a message could not be encoded: {e}");
                    } else {
                        report(&e);
                    }
                }
            }
            let r = rec.finish();
            if let Err(e) = &r {
                report(e);
            }
            r
        })
        .map_err(|e| RecordError::Io {
            path: path.to_path_buf(),
            kind: e.kind(),
            source: e,
        })?;
    Ok((sink, handle))
}

/// Ends a recording started by [`spawn_recorder`]: drops the station's last sink (the thread
/// then drains its queue and finishes the file), waits for the thread until `deadline` and
/// logs the outcome; returns whether the file was finished. Every other clone of the sink
/// must already be dropped, or the thread waits for it (and the deadline passes). A file not
/// finished in time is read like a crash-cut one: up to its last complete chunk.
pub fn finish_recorder(
    sink: RecordSink,
    handle: std::thread::JoinHandle<Result<RecordStats, RecordError>>,
    deadline: std::time::Instant,
) -> bool {
    use crate::shutdown::{Joined, join_until};
    let dropped = sink.dropped();
    drop(sink);
    match join_until(handle, deadline) {
        Joined::Done(Ok(stats)) => {
            tracing::info!(
                messages = stats.messages,
                bytes = stats.bytes,
                dropped,
                "recording finished"
            );
            true
        }
        Joined::Done(Err(e)) => {
            tracing::error!(dropped, "recording: {e}");
            false
        }
        Joined::Panicked => {
            tracing::error!("the recorder thread panicked");
            false
        }
        Joined::TimedOut => {
            tracing::error!(
                "the recording did not finish in time: the file ends at its last complete chunk"
            );
            false
        }
    }
}
