//! Reading a recording back, a crash-cut file too.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{self, Read};
use std::path::Path;

use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde_json::Value;

use super::flatten::FieldOrder;
use super::{MAX_RECORD_BYTES, METADATA_NAME, RecordError};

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
    /// [`FORMAT_VERSION`](super::FORMAT_VERSION) of the writer, from that record.
    pub format_version: Option<u32>,
    /// The record schema's version ([`crate::schema::SCHEMA_VERSION`]) of the writer, from
    /// that record (None: written before the schema had a version, i.e. version 1).
    pub schema_version: Option<u32>,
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
    /// Per topic, the flattened field names (see [`export_csv`](super::export_csv)) in the
    /// order first seen in the JSON text: the struct's field order, which
    /// [`serde_json::Value`] does not keep.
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
pub(super) fn read_from(path: &Path, source: impl Read) -> Result<Recording, RecordError> {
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
                            info.schema_version = m
                                .metadata
                                .get(crate::schema::SCHEMA_METADATA_KEY)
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
