//! The recorder thread: the stations' I/O threads hand it items through a bounded queue and
//! never wait for the disk.

use std::path::Path;

use serde_json::Value;

use super::{RecordError, RecordStats, Recorder};
use crate::msg::Message;

// ---- the recorder thread --------------------------------------------------------------------

/// One item for the recorder thread.
#[derive(Debug, Clone)]
pub enum RecItem {
    /// A wire message on `topic`.
    Msg {
        /// The topic ([`topics`](super::topics)).
        topic: &'static str,
        /// Station time \[ns\].
        t_ns: u64,
        /// The message.
        msg: Message,
    },
    /// Any JSON value on `topic` (events, the operator's per-tick trace).
    Json {
        /// The topic ([`topics`](super::topics)).
        topic: &'static str,
        /// Station time \[ns\].
        t_ns: u64,
        /// The value.
        value: Value,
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
                        Message::Command(c) => rec.record(topic, t_ns, c),
                        Message::State(s) => rec.record(topic, t_ns, s),
                        Message::Link(l) => rec.record(topic, t_ns, l),
                        Message::Tuning(t) => rec.record(topic, t_ns, t),
                        Message::Model(m) => rec.record(topic, t_ns, m),
                        Message::Event(e) => rec.record(topic, t_ns, e),
                        Message::Tuner(t) => rec.record(topic, t_ns, t),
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
