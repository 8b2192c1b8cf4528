//! The Zenoh session of a station: the only module that imports zenoh.
//!
//! - control publishers: `Priority::RealTime`, `CongestionControl::Drop`, express (no
//!   batching): a stale setpoint is worth nothing, so newest wins and nothing waits;
//! - report publishers (link reports, tuning, events): `Priority::DataHigh`, also `Drop`, so
//!   no `Block` traffic ever shares a pipeline with the control stream;
//! - subscribers are callbacks that decode and hand the message on at once (the caller puts
//!   it in a latest-value slot): no FIFO that can lag or block Zenoh's receive thread;
//! - liveliness tokens for both stations, and a watcher that flips an atomic flag;
//! - everything is resolved synchronously (`Wait`): Zenoh runs on its own runtime and the
//!   stations' threads never live on an async runtime.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use crate::codec::{self, DecodeError};
use crate::msg::Message;

/// Why the link could not be set up or used.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The Zenoh configuration file could not be loaded or an override is invalid.
    #[error("zenoh configuration: {0}")]
    Config(String),
    /// Opening the session failed (e.g. nothing listens at a `connect` endpoint).
    #[error("opening the zenoh session: {0}")]
    Open(String),
    /// Declaring a publisher, subscriber or token failed.
    #[error("declaring {what} on {key}: {reason}")]
    Declare {
        /// Publisher, subscriber, token...
        what: &'static str,
        /// The key expression.
        key: String,
        /// Zenoh's message.
        reason: String,
    },
    /// Encoding refused the message.
    #[error("encoding: {0}")]
    Encode(String),
    /// Zenoh refused the publication.
    #[error("publishing on {key}: {reason}")]
    Put {
        /// The key expression.
        key: String,
        /// Zenoh's message.
        reason: String,
    },
}

/// Where the session's configuration comes from, and the per-run overrides.
#[derive(Debug, Clone, Default)]
pub struct SessionConfig {
    /// A Zenoh JSON5 configuration file (see `deploy/zenoh/`); Zenoh's defaults when absent.
    pub file: Option<std::path::PathBuf>,
    /// Endpoints to listen on, replacing the file's (e.g. `tcp/127.0.0.1:7447`).
    pub listen: Vec<String>,
    /// Endpoints to connect to, replacing the file's.
    pub connect: Vec<String>,
    /// Further `key = json5 value` overrides, applied last (e.g. `transport/link/tx/lease`, `200`).
    pub overrides: Vec<(String, String)>,
}

impl SessionConfig {
    fn build(&self) -> Result<zenoh::Config, LinkError> {
        let mut c = match &self.file {
            Some(p) => load_file(p)?,
            None => zenoh::Config::default(),
        };
        let list = |v: &[String]| serde_json_list(v);
        if !self.listen.is_empty() {
            c.insert_json5("listen/endpoints", &list(&self.listen))
                .map_err(|e| {
                    LinkError::Config(format!("listen endpoints {:?}: {e}", self.listen))
                })?;
        }
        if !self.connect.is_empty() {
            c.insert_json5("connect/endpoints", &list(&self.connect))
                .map_err(|e| {
                    LinkError::Config(format!("connect endpoints {:?}: {e}", self.connect))
                })?;
        }
        for (k, v) in &self.overrides {
            c.insert_json5(k, v)
                .map_err(|e| LinkError::Config(format!("{k} = {v}: {e}")))?;
        }
        Ok(c)
    }
}

fn load_file(p: &Path) -> Result<zenoh::Config, LinkError> {
    zenoh::Config::from_file(p).map_err(|e| LinkError::Config(format!("{}: {e}", p.display())))
}

/// `["a","b"]` with JSON string escaping.
fn serde_json_list(v: &[String]) -> String {
    let items: Vec<String> = v
        .iter()
        .map(|s| format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\"")))
        .collect();
    format!("[{}]", items.join(","))
}

/// A station's open Zenoh session.
#[derive(Debug, Clone)]
pub struct LinkSession {
    session: zenoh::Session,
}

/// A subscription; dropping it undeclares it.
#[derive(Debug)]
pub struct Subscription {
    _inner: zenoh::pubsub::Subscriber<()>,
}

/// A liveliness token; dropping it withdraws it (peers see the station go).
#[derive(Debug)]
pub struct AliveToken {
    _inner: zenoh::liveliness::LivelinessToken,
}

/// What a received payload became.
pub type Decoded = Result<Message, DecodeError>;

impl LinkSession {
    /// Opens a session (blocks until Zenoh has applied its `connect` policy).
    pub fn open(cfg: &SessionConfig) -> Result<Self, LinkError> {
        let config = cfg.build()?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| LinkError::Open(e.to_string()))?;
        Ok(Self { session })
    }

    /// This session's Zenoh id, for logs.
    pub fn id(&self) -> String {
        self.session.zid().to_string()
    }

    /// A publisher for 1 kHz control traffic: RealTime priority, Drop, express.
    pub fn control_publisher(&self, key: &str) -> Result<Publisher, LinkError> {
        self.publisher(key, Priority::RealTime)
    }

    /// A publisher for reports and events: DataHigh priority, Drop (never Block).
    pub fn report_publisher(&self, key: &str) -> Result<Publisher, LinkError> {
        self.publisher(key, Priority::DataHigh)
    }

    fn publisher(&self, key: &str, priority: Priority) -> Result<Publisher, LinkError> {
        let inner = self
            .session
            .declare_publisher(key.to_owned())
            .priority(priority)
            .congestion_control(CongestionControl::Drop)
            .express(true)
            .wait()
            .map_err(|e| LinkError::Declare {
                what: "publisher",
                key: key.to_owned(),
                reason: e.to_string(),
            })?;
        Ok(Publisher {
            inner,
            key: key.to_owned(),
            buf: Vec::with_capacity(codec::MAX_PAYLOAD_BYTES),
        })
    }

    /// Subscribes to `key`; `on_message` runs on Zenoh's receive thread for every payload,
    /// decoded (or the decode error). It must be short and must not block.
    pub fn subscribe(
        &self,
        key: &str,
        on_message: impl Fn(Decoded) + Send + Sync + 'static,
    ) -> Result<Subscription, LinkError> {
        let inner = self
            .session
            .declare_subscriber(key.to_owned())
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                on_message(codec::decode(&bytes));
            })
            .wait()
            .map_err(|e| LinkError::Declare {
                what: "subscriber",
                key: key.to_owned(),
                reason: e.to_string(),
            })?;
        Ok(Subscription { _inner: inner })
    }

    /// Declares this station alive on `key`.
    pub fn declare_alive(&self, key: &str) -> Result<AliveToken, LinkError> {
        let inner = self
            .session
            .liveliness()
            .declare_token(key.to_owned())
            .wait()
            .map_err(|e| LinkError::Declare {
                what: "liveliness token",
                key: key.to_owned(),
                reason: e.to_string(),
            })?;
        Ok(AliveToken { _inner: inner })
    }

    /// Watches the peer's liveliness token on `key`: `alive` is set while it is present
    /// (history included, so a peer that was already up is seen at once).
    pub fn watch_alive(
        &self,
        key: &str,
        alive: Arc<AtomicBool>,
    ) -> Result<Subscription, LinkError> {
        let inner = self
            .session
            .liveliness()
            .declare_subscriber(key.to_owned())
            .history(true)
            .callback(move |sample| {
                alive.store(sample.kind() == SampleKind::Put, Ordering::Release);
            })
            .wait()
            .map_err(|e| LinkError::Declare {
                what: "liveliness subscriber",
                key: key.to_owned(),
                reason: e.to_string(),
            })?;
        Ok(Subscription { _inner: inner })
    }

    /// Closes the session (peers see the tokens go at once rather than at lease expiry).
    pub fn close(&self) -> Result<(), LinkError> {
        self.session
            .close()
            .wait()
            .map_err(|e| LinkError::Open(e.to_string()))
    }

    /// Closes the session, waiting at most `timeout`: the close runs on a thread of its own,
    /// and if it has not finished by then the caller goes on without it (the process exit
    /// ends the rest). Returns whether it finished in time.
    pub fn close_within(&self, timeout: std::time::Duration) -> Result<bool, LinkError> {
        let session = self.session.clone();
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        std::thread::Builder::new()
            .name("zenoh-close".into())
            .spawn(move || {
                let r = session
                    .close()
                    .wait()
                    .map_err(|e| LinkError::Open(e.to_string()));
                let _ = tx.send(r);
            })
            .map_err(|e| LinkError::Open(format!("starting the close thread: {e}")))?;
        match rx.recv_timeout(timeout) {
            Ok(r) => r.map(|()| true),
            Err(_) => Ok(false),
        }
    }
}

/// A declared publisher with a reusable encode buffer.
#[derive(Debug)]
pub struct Publisher {
    inner: zenoh::pubsub::Publisher<'static>,
    key: String,
    buf: Vec<u8>,
}

impl Publisher {
    /// Encodes and publishes `msg` (never blocks: congestion drops it).
    pub fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        codec::encode_into(msg, &mut self.buf).map_err(|e| LinkError::Encode(e.to_string()))?;
        self.inner
            .put(self.buf.as_slice().to_vec())
            .wait()
            .map_err(|e| LinkError::Put {
                key: self.key.clone(),
                reason: e.to_string(),
            })
    }

    /// Publishes raw bytes (benchmarks of the bare transport).
    pub fn send_raw(&self, bytes: &[u8]) -> Result<(), LinkError> {
        self.inner
            .put(bytes.to_vec())
            .wait()
            .map_err(|e| LinkError::Put {
                key: self.key.clone(),
                reason: e.to_string(),
            })
    }

    /// The key expression.
    pub fn key(&self) -> &str {
        &self.key
    }
}

/// Subscribes to raw bytes (benchmarks of the bare transport).
pub fn subscribe_raw(
    s: &LinkSession,
    key: &str,
    on_bytes: impl Fn(&[u8]) + Send + Sync + 'static,
) -> Result<Subscription, LinkError> {
    let inner = s
        .session
        .declare_subscriber(key.to_owned())
        .callback(move |sample| on_bytes(&sample.payload().to_bytes()))
        .wait()
        .map_err(|e| LinkError::Declare {
            what: "subscriber",
            key: key.to_owned(),
            reason: e.to_string(),
        })?;
    Ok(Subscription { _inner: inner })
}
