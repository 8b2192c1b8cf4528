//! User-space network impairment proxy (a small stand-in for `netem`).
//!
//! The proxy sits between two processes on loopback and forwards their traffic
//! while adding one-way delay, jitter, datagram loss and scheduled or on-demand
//! blackouts. It is used to exercise the teleoperation link (Zenoh over TCP or
//! UDP) under bad network conditions without kernel support.
//!
//! # TCP
//!
//! Every connection accepted on [`ProxyConfig::listen`] gets its own connection
//! to [`ProxyConfig::upstream`]. Each direction is pumped through a delay queue:
//! chunks are timestamped as they are read and written, in order, at their
//! release time `max(previous release, departure + delay + jitter)`, so byte
//! order is always preserved. TCP cannot lose bytes without corrupting the
//! stream, so [`Impairment::loss_frac`] is **ignored** on TCP (a warning is
//! logged). During a blackout nothing is written: bytes are held and released
//! after the blackout ends, like a link outage followed by retransmission.
//! When one side closes its write half the proxy flushes the queued bytes and
//! then closes the write half towards the other side; an error on either side
//! tears down both sockets.
//!
//! # UDP
//!
//! A single session: datagrams from the first client address seen on the
//! listen socket are sent to upstream through one socket bound to an ephemeral
//! loopback port, and the replies go back to that client. Datagrams from any
//! other address are ignored (and counted in
//! [`ProxyStats::foreign_datagrams_ignored`]). Each datagram gets its own
//! delay + jitter, so jitter **can reorder** datagrams; each is dropped with
//! probability [`Impairment::loss_frac`]. Datagrams arriving during a
//! blackout, or due for delivery during one, are dropped.
//!
//! # Timing
//!
//! Data is released at its release time (tokio's 1 ms timer wheel would add up
//! to a millisecond or more per direction, hence threads of its own). Each TCP
//! connection runs four std threads (a blocking reader and a release/writer
//! thread per direction); UDP receives on the async runtime and has one
//! release thread per direction. A release thread sleeps until
//! [`SPIN_MARGIN`] before the release time, then spins (yielding while more
//! than [`SPIN_HOT`] remains) until the exact instant and writes.
//!
//! All randomness comes from a ChaCha8 generator seeded from
//! [`Impairment::seed`] (salted per connection and direction), so runs are
//! reproducible for a given traffic pattern.
//!
//! This file holds the configuration and its checks, the handle and the state the TCP side
//! (`tcp.rs`) and the UDP side (`udp.rs`) share; the counters and the gauge of held data are
//! in `stats.rs`, precise release timing in `release.rs`.

use std::fmt;
use std::io;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::str::FromStr;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinHandle as TokioJoinHandle;
use tracing::{info, warn};

/// Largest accepted delay or jitter, in milliseconds (one hour).
pub const MAX_DELAY_MS: f64 = 3_600_000.0;
/// Largest accepted blackout start or duration, in seconds (one week).
pub const MAX_BLACKOUT_S: f64 = 604_800.0;
/// Size of the read buffer used for each TCP direction, in bytes.
const TCP_READ_CHUNK_BYTES: usize = 64 * 1024;
/// Number of chunks queued per TCP direction before the reader blocks
/// (back-pressure towards the sender).
const TCP_QUEUE_CHUNKS: usize = 1024;
/// Receive buffer for one UDP datagram, in bytes.
const UDP_BUFFER_BYTES: usize = 65_536;
/// How long before a release time the release threads stop sleeping and
/// start spinning; covers OS timer slack and wake-up latency.
pub const SPIN_MARGIN: Duration = Duration::from_micros(500);
/// While more than this remains before a release time, the spin yields the
/// CPU between checks; closer than this it busy-waits.
pub const SPIN_HOT: Duration = Duration::from_micros(50);
/// How long a UDP send may keep finding the socket buffer full before the
/// datagram is dropped.
const UDP_SEND_RETRY: Duration = Duration::from_millis(1);

/// Errors reported by the impairment proxy.
#[derive(Debug, thiserror::Error)]
pub enum ImpairError {
    /// A configuration value is out of range or malformed.
    #[error("invalid impairment configuration: {0}")]
    InvalidConfig(String),
    /// A socket could not be bound.
    #[error("failed to bind {addr}: {source}")]
    Bind {
        /// Address that could not be bound.
        addr: SocketAddr,
        /// Underlying I/O error.
        source: io::Error,
    },
    /// Any other I/O error.
    #[error("i/o error: {0}")]
    Io(#[from] io::Error),
    /// [`ProxyHandle::quiesce`]: the proxy still held data when the wait ended.
    #[error("the proxy still held {held_n} chunks or datagrams after {timeout_s} s")]
    Busy {
        /// Chunks and datagrams held when the wait ended.
        held_n: u64,
        /// How long it waited \[s\].
        timeout_s: f64,
    },
}

/// Link impairment applied to each direction independently.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Impairment {
    /// One-way delay added in each direction, in milliseconds.
    pub delay_ms: f64,
    /// Uniform jitter: each chunk/datagram gets `delay_ms + U(-jitter_ms, +jitter_ms)`
    /// (clamped at zero). On TCP the release order is preserved
    /// (release = max(previous release, arrival + delay + jitter)); on UDP
    /// datagrams may be reordered.
    pub jitter_ms: f64,
    /// UDP only: probability in `[0, 1]` that a datagram is dropped. Ignored on
    /// TCP (dropping bytes would corrupt the stream).
    pub loss_frac: f64,
    /// Seed of the random generator used for jitter and loss.
    pub seed: u64,
}

impl Impairment {
    /// Checks that all values are finite and in range.
    pub fn validate(&self) -> Result<(), ImpairError> {
        check_range("delay_ms", self.delay_ms, 0.0, MAX_DELAY_MS)?;
        check_range("jitter_ms", self.jitter_ms, 0.0, MAX_DELAY_MS)?;
        check_range("loss_frac", self.loss_frac, 0.0, 1.0)?;
        Ok(())
    }

    /// Returns a copy with every value forced into its valid range
    /// (NaN becomes zero).
    #[must_use]
    pub fn sanitized(self) -> Self {
        let clamp = |v: f64, hi: f64| if v.is_nan() { 0.0 } else { v.clamp(0.0, hi) };
        Self {
            delay_ms: clamp(self.delay_ms, MAX_DELAY_MS),
            jitter_ms: clamp(self.jitter_ms, MAX_DELAY_MS),
            loss_frac: clamp(self.loss_frac, 1.0),
            seed: self.seed,
        }
    }
}

/// A schedule entry: from `at_s` after proxy start, for `duration_s`, nothing
/// passes (TCP: bytes are held and released after the blackout, like a link
/// outage with retransmission; UDP: datagrams are dropped).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blackout {
    /// Start of the blackout, in seconds after the proxy started.
    pub at_s: f64,
    /// Length of the blackout, in seconds.
    pub duration_s: f64,
}

impl Blackout {
    /// Checks that both values are finite, non-negative and not absurdly large.
    pub fn validate(&self) -> Result<(), ImpairError> {
        check_range("blackout at_s", self.at_s, 0.0, MAX_BLACKOUT_S)?;
        check_range("blackout duration_s", self.duration_s, 0.0, MAX_BLACKOUT_S)?;
        Ok(())
    }
}

impl FromStr for Blackout {
    type Err = ImpairError;

    /// Parses `AT_S:DURATION_S`, e.g. `5:0.5` (a 500 ms blackout 5 s after start).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || {
            ImpairError::InvalidConfig(format!(
                "blackout {s:?} must be AT_S:DURATION_S, e.g. 5:0.5"
            ))
        };
        let (at, dur) = s.split_once(':').ok_or_else(bad)?;
        let at_s: f64 = at.trim().parse().map_err(|_| bad())?;
        let duration_s: f64 = dur.trim().parse().map_err(|_| bad())?;
        let blackout = Self { at_s, duration_s };
        blackout.validate()?;
        Ok(blackout)
    }
}

/// Transport protocol proxied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Protocol {
    /// TCP: one upstream connection per accepted connection.
    #[default]
    Tcp,
    /// UDP: a single client/upstream session.
    Udp,
}

/// Configuration of one proxy instance.
#[derive(Debug, Clone, PartialEq)]
pub struct ProxyConfig {
    /// Address to listen on (use port 0 for an ephemeral port).
    pub listen: SocketAddr,
    /// Address to forward to.
    pub upstream: SocketAddr,
    /// Initial impairment (change later with [`ProxyHandle::set_impairment`]).
    pub impairment: Impairment,
    /// Scheduled blackouts, relative to proxy start.
    pub blackouts: Vec<Blackout>,
    /// Protocol to proxy.
    pub protocol: Protocol,
}

/// Handle to a running proxy. Dropping it stops the proxy (without waiting);
/// use [`ProxyHandle::shutdown`] to stop it and wait for its tasks and threads to end.
pub struct ProxyHandle {
    local_addr: SocketAddr,
    shared: Arc<Shared>,
    shutdown_tx: watch::Sender<bool>,
    task: Option<TokioJoinHandle<()>>,
}

impl fmt::Debug for ProxyHandle {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ProxyHandle")
            .field("local_addr", &self.local_addr)
            .field("impairment", &self.shared.impairment())
            .finish_non_exhaustive()
    }
}

impl ProxyHandle {
    /// Address the proxy actually listens on (resolves port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Replaces the impairment; it applies to data read after this call
    /// (already-queued data keeps its release time). Out-of-range values are
    /// clamped into range with a warning; use [`ProxyHandle::try_set_impairment`]
    /// to get an error instead.
    pub fn set_impairment(&self, impairment: Impairment) {
        if let Err(e) = impairment.validate() {
            warn!(error = %e, "clamping out-of-range impairment");
        }
        self.shared.set_impairment(impairment.sanitized());
    }

    /// Like [`ProxyHandle::set_impairment`] but rejects out-of-range values.
    pub fn try_set_impairment(&self, impairment: Impairment) -> Result<(), ImpairError> {
        impairment.validate()?;
        self.shared.set_impairment(impairment);
        Ok(())
    }

    /// Current impairment.
    pub fn impairment(&self) -> Impairment {
        self.shared.impairment()
    }

    /// Starts a blackout now, lasting `duration_s` seconds. Invalid durations
    /// (negative, NaN, over [`MAX_BLACKOUT_S`]) are ignored with a warning.
    pub fn blackout_now(&self, duration_s: f64) {
        if let Err(e) = check_range("blackout duration_s", duration_s, 0.0, MAX_BLACKOUT_S) {
            warn!(error = %e, "ignoring blackout");
            return;
        }
        let start = Instant::now();
        let end = start + Duration::from_secs_f64(duration_s);
        info!(duration_s, "blackout started");
        self.shared.add_blackout(start, end);
    }

    /// Snapshot of the traffic counters. Each is bumped after its read, write, send or drop,
    /// so the other side can see data before the counters do: with no more traffic coming,
    /// [`ProxyHandle::quiesce`] gives the counters once the proxy has let go of all of it.
    pub fn stats(&self) -> ProxyStats {
        self.shared.counters.snapshot()
    }

    /// Waits until the proxy holds nothing it has received (every TCP chunk written or
    /// discarded, every UDP datagram sent or dropped) and returns the counters then, which
    /// count all of it; [`ImpairError::Busy`] if something is still held after `timeout`.
    /// Data still in a socket's receive buffer has not been received: call it once the
    /// traffic has reached the proxy (e.g. the peer has every echo, or
    /// [`DirectionStats::datagrams_received`] says so) and no more is coming.
    pub async fn quiesce(&self, timeout: Duration) -> Result<ProxyStats, ImpairError> {
        let held = &self.shared.counters.held;
        match tokio::time::timeout(timeout, held.until_idle()).await {
            Ok(()) => Ok(self.stats()),
            Err(_) => Err(ImpairError::Busy {
                held_n: held.count(),
                timeout_s: timeout.as_secs_f64(),
            }),
        }
    }

    /// Stops accepting, closes all proxied connections/sockets, waits for the proxy task and
    /// its release/reader threads to finish and returns the counters then (final: nothing
    /// is left to count them). Data still queued is discarded, not counted as forwarded.
    pub async fn shutdown(mut self) -> ProxyStats {
        // Ignoring the error is fine: it only means the task already ended.
        let _ = self.shutdown_tx.send(true);
        if let Some(task) = self.task.take()
            && let Err(e) = task.await
        {
            warn!(error = %e, "proxy task ended abnormally");
        }
        info!(addr = %self.local_addr, "proxy shut down");
        self.stats()
    }
}

impl Drop for ProxyHandle {
    fn drop(&mut self) {
        let _ = self.shutdown_tx.send(true);
    }
}

/// Starts a proxy according to `cfg` and returns once it is listening.
pub async fn start(cfg: ProxyConfig) -> Result<ProxyHandle, ImpairError> {
    cfg.impairment.validate()?;
    for b in &cfg.blackouts {
        b.validate()?;
    }
    let started_at = Instant::now();
    let windows = cfg
        .blackouts
        .iter()
        .map(|b| {
            let start = started_at + Duration::from_secs_f64(b.at_s);
            (start, start + Duration::from_secs_f64(b.duration_s))
        })
        .collect();
    let shared = Arc::new(Shared {
        impairment: Mutex::new(cfg.impairment),
        blackouts: Mutex::new(windows),
        counters: Counters::default(),
    });
    let (shutdown_tx, shutdown_rx) = watch::channel(false);
    let (local_addr, task) = match cfg.protocol {
        Protocol::Tcp => {
            if cfg.impairment.loss_frac > 0.0 {
                warn!(
                    loss_frac = cfg.impairment.loss_frac,
                    "loss is ignored on TCP (bytes cannot be dropped from a stream)"
                );
            }
            let listener =
                TcpListener::bind(cfg.listen)
                    .await
                    .map_err(|source| ImpairError::Bind {
                        addr: cfg.listen,
                        source,
                    })?;
            let local_addr = listener.local_addr()?;
            let task = tokio::spawn(run_tcp(
                listener,
                cfg.upstream,
                Arc::clone(&shared),
                shutdown_rx,
            ));
            (local_addr, task)
        }
        Protocol::Udp => start_udp(&cfg, &shared, shutdown_rx)?,
    };
    info!(
        listen = %local_addr,
        upstream = %cfg.upstream,
        protocol = ?cfg.protocol,
        impairment = ?cfg.impairment,
        blackouts = cfg.blackouts.len(),
        "impairment proxy started"
    );
    Ok(ProxyHandle {
        local_addr,
        shared,
        shutdown_tx,
        task: Some(task),
    })
}

fn check_range(name: &str, value: f64, lo: f64, hi: f64) -> Result<(), ImpairError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(ImpairError::InvalidConfig(format!(
            "{name} = {value} is outside [{lo}, {hi}]"
        )))
    }
}

/// Local address to bind the upstream UDP socket to: loopback when upstream is
/// loopback, otherwise the unspecified address of the same family.
fn local_ip_for(upstream: IpAddr) -> IpAddr {
    match upstream {
        IpAddr::V4(ip) if ip.is_loopback() => IpAddr::V4(Ipv4Addr::LOCALHOST),
        IpAddr::V4(_) => IpAddr::V4(Ipv4Addr::UNSPECIFIED),
        IpAddr::V6(ip) if ip.is_loopback() => IpAddr::V6(Ipv6Addr::LOCALHOST),
        IpAddr::V6(_) => IpAddr::V6(Ipv6Addr::UNSPECIFIED),
    }
}

/// State shared between the handle and the proxy tasks.
#[derive(Debug)]
struct Shared {
    impairment: Mutex<Impairment>,
    /// Blackout windows as `[start, end)` instants.
    blackouts: Mutex<Vec<(Instant, Instant)>>,
    counters: Counters,
}

impl Shared {
    fn impairment(&self) -> Impairment {
        *self
            .impairment
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    }

    fn set_impairment(&self, impairment: Impairment) {
        info!(?impairment, "impairment changed");
        *self
            .impairment
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = impairment;
    }

    fn add_blackout(&self, start: Instant, end: Instant) {
        let mut windows = self
            .blackouts
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        windows.retain(|&(_, e)| e > start);
        windows.push((start, end));
    }

    /// If `t` falls in a blackout, the instant the (possibly chained) blackout
    /// ends; otherwise `None`.
    fn blackout_end(&self, t: Instant) -> Option<Instant> {
        let windows = self
            .blackouts
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        let mut end = t;
        loop {
            let next = windows
                .iter()
                .filter(|&&(s, e)| s <= end && end < e)
                .map(|&(_, e)| e)
                .max();
            match next {
                Some(e) => end = e,
                None => break,
            }
        }
        (end > t).then_some(end)
    }

    /// Sleeps (precisely) until no blackout is active; `false` if `stop` was
    /// set first.
    fn wait_out_blackout(&self, stop: &StopSignal) -> bool {
        while let Some(end) = self.blackout_end(Instant::now()) {
            if !stop.sleep_until(end) {
                return false;
            }
        }
        true
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Direction {
    ClientToUpstream,
    UpstreamToClient,
}

/// Per-direction release-time scheduler (delay, jitter, loss decisions).
#[derive(Debug)]
struct Scheduler {
    rng: ChaCha8Rng,
    seed: u64,
    salt: u64,
    /// Last release time, for order-preserving (TCP) scheduling.
    last_release: Option<Instant>,
}

impl Scheduler {
    fn new(seed: u64, salt: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed ^ salt),
            seed,
            salt,
            last_release: None,
        }
    }

    /// Re-seeds the generator if the impairment's seed changed.
    fn sync_seed(&mut self, imp: &Impairment) {
        if imp.seed != self.seed {
            *self = Self {
                last_release: self.last_release,
                ..Self::new(imp.seed, self.salt)
            };
        }
    }

    /// Release time of data read at `arrival`. Data arriving during a
    /// blackout departs when it ends. With `monotone`, never earlier than the
    /// previous release.
    fn release_time(
        &mut self,
        imp: &Impairment,
        shared: &Shared,
        arrival: Instant,
        monotone: bool,
    ) -> Instant {
        self.sync_seed(imp);
        let departure = shared.blackout_end(arrival).unwrap_or(arrival);
        let jitter_ms = if imp.jitter_ms > 0.0 {
            (self.rng.random::<f64>() * 2.0 - 1.0) * imp.jitter_ms
        } else {
            0.0
        };
        let total_ms = (imp.delay_ms + jitter_ms).clamp(0.0, 2.0 * MAX_DELAY_MS);
        let mut release = departure + Duration::from_secs_f64(total_ms / 1000.0);
        if monotone {
            if let Some(prev) = self.last_release {
                release = release.max(prev);
            }
            self.last_release = Some(release);
        }
        release
    }

    /// Whether to drop a datagram given the loss probability.
    fn lose(&mut self, imp: &Impairment) -> bool {
        self.sync_seed(imp);
        imp.loss_frac > 0.0 && self.rng.random::<f64>() < imp.loss_frac
    }
}

/// Salt mixing a connection number and a direction into the seed.
fn salt(conn_id: u64, dir: Direction) -> u64 {
    let d = match dir {
        Direction::ClientToUpstream => 0x5151_5151_5151_5151,
        Direction::UpstreamToClient => 0xA3A3_A3A3_A3A3_A3A3,
    };
    conn_id.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ d
}

mod release;
mod stats;
mod tcp;
mod udp;

use release::{StopSignal, join_threads, spawn_thread, spin_until};
use stats::{Counters, DirCounters, HeldToken, add};
pub use stats::{DirectionStats, ProxyStats};
use tcp::run_tcp;
use udp::start_udp;
