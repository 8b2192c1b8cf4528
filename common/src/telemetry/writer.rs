//! The MCAP writer: one station's topics into a file Foxglove opens.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use serde::Serialize;
use serde_json::Value;

use super::{
    DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_PERIOD_NS, FORMAT_VERSION, METADATA_NAME, RecordError,
};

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
    /// The record schema version written into the metadata (default
    /// [`crate::schema::SCHEMA_VERSION`]; `None` writes none, as recordings made before the
    /// schema had a version: for tests of the readers).
    pub schema_version: Option<u32>,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            flush_period_ns: DEFAULT_FLUSH_PERIOD_NS,
            sync: true,
            chunk_size: DEFAULT_CHUNK_SIZE,
            schema_version: Some(crate::schema::SCHEMA_VERSION),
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

/// Records one station's streams into an MCAP file (see the [module](crate::telemetry) docs).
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
        let mut fields = BTreeMap::from([
            ("station".to_owned(), station.to_owned()),
            ("start_ns".to_owned(), now_ns.to_string()),
            ("format_version".to_owned(), FORMAT_VERSION.to_string()),
            ("message_encoding".to_owned(), "json".to_owned()),
        ]);
        if let Some(v) = rec.options.schema_version {
            fields.insert(crate::schema::SCHEMA_METADATA_KEY.to_owned(), v.to_string());
        }
        let metadata = mcap::records::Metadata {
            name: METADATA_NAME.to_owned(),
            metadata: fields,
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
