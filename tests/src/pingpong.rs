//! Raw Zenoh ping-pong (in the spirit of Zenoh's `z_ping` / `z_pong`), shared
//! by the `teleop-zping` and `teleop-zpong` binaries.
//!
//! It measures the round trip of bare Zenoh publications with the same QoS
//! as the teleoperation control stream (RealTime priority, `Drop` congestion
//! control, express, no batching), so a benchmark can compare the full
//! teleop path with Zenoh alone at the same payload size.
//!
//! Each ping payload starts with a [`HEADER_BYTES`]-byte header: the sequence
//! number and the send time (nanoseconds on the pinger's monotonic clock since
//! it started), both little-endian `u64`; the rest is padding up to the
//! requested size. The ponger republishes every payload unchanged, so the
//! pinger computes the round trip from its own clock only.

use std::fmt;
use std::str::FromStr;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;

/// Key the pinger publishes on and the ponger subscribes to.
pub const PING_KEY: &str = "bench/ping";
/// Key the ponger republishes on and the pinger subscribes to.
pub const PONG_KEY: &str = "bench/pong";
/// Size of the payload header (sequence number + send time), in bytes.
pub const HEADER_BYTES: usize = 16;
/// Largest accepted payload, in bytes.
pub const MAX_PAYLOAD_BYTES: usize = 1 << 20;
/// Zenoh lease of both sessions, in milliseconds.
pub const LEASE_MS: u64 = 200;
/// Sequence numbers at or above this value mark connection probes (sent
/// until the first pong arrives), which are not measured.
pub const PROBE_SEQ_BASE: u64 = 1 << 63;
/// Largest round trip the histogram records exactly, in microseconds (60 s);
/// longer ones are recorded as this value.
pub const MAX_RTT_US: u64 = 60_000_000;
/// How long before a send deadline [`sleep_until`] stops sleeping and spins.
pub const SPIN_MARGIN: Duration = Duration::from_micros(200);
/// Closer than this to a deadline, [`sleep_until`] busy-waits without yielding.
const SPIN_HOT: Duration = Duration::from_micros(50);

/// Errors of the ping-pong helpers.
#[derive(Debug, thiserror::Error)]
pub enum PingPongError {
    /// A Zenoh configuration key was refused.
    #[error("zenoh configuration {key} = {value}: {reason}")]
    Config {
        /// The configuration key.
        key: String,
        /// The JSON5 value.
        value: String,
        /// Zenoh's message.
        reason: String,
    },
    /// A payload is shorter than the header.
    #[error("payload of {len_bytes} bytes is shorter than the {HEADER_BYTES}-byte header")]
    ShortPayload {
        /// Length of the payload, in bytes.
        len_bytes: usize,
    },
    /// A requested payload size is out of range.
    #[error("payload size {0} bytes is outside [{HEADER_BYTES}, {MAX_PAYLOAD_BYTES}]")]
    PayloadSize(usize),
    /// The histogram could not be created.
    #[error("histogram: {0}")]
    Histogram(String),
    /// A summary line could not be parsed.
    #[error("malformed summary line {line:?}: {reason}")]
    Parse {
        /// The offending line.
        line: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// How a session reaches its peer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// Listen on this Zenoh locator (e.g. `tcp/127.0.0.1:7447`).
    Listen(String),
    /// Connect to this Zenoh locator.
    Connect(String),
}

/// JSON string literal of `s` (quotes and backslashes escaped).
fn json_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => out.push_str(&format!("\\u{:04x}", u32::from(c))),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// The `(key, JSON5 value)` settings applied on top of Zenoh's defaults for
/// both the pinger and the ponger.
pub fn config_entries(endpoint: &Endpoint) -> Vec<(String, String)> {
    let (listen, connect) = match endpoint {
        Endpoint::Listen(l) => (format!("[{}]", json_string(l)), "[]".to_owned()),
        Endpoint::Connect(c) => ("[]".to_owned(), format!("[{}]", json_string(c))),
    };
    [
        ("mode", r#""peer""#.to_owned()),
        ("listen/endpoints", listen),
        ("connect/endpoints", connect),
        // Keep retrying in the background quickly: the peer may not be up yet.
        ("connect/timeout_ms", "-1".to_owned()),
        ("connect/exit_on_failure", "false".to_owned()),
        (
            "connect/retry",
            "{ period_init_ms: 50, period_max_ms: 200, period_increase_factor: 2 }".to_owned(),
        ),
        ("scouting/multicast/enabled", "false".to_owned()),
        ("scouting/gossip/enabled", "false".to_owned()),
        ("transport/unicast/qos/enabled", "true".to_owned()),
        (
            "transport/link/tx/queue/batching/enabled",
            "false".to_owned(),
        ),
        ("transport/link/tx/lease", LEASE_MS.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect()
}

/// Builds the Zenoh configuration of a ping-pong session: peer mode, no
/// multicast scouting or gossip, no batching, a [`LEASE_MS`] lease.
pub fn session_config(endpoint: &Endpoint) -> Result<zenoh::Config, PingPongError> {
    let mut config = zenoh::Config::default();
    for (key, value) in config_entries(endpoint) {
        config
            .insert_json5(&key, &value)
            .map_err(|e| PingPongError::Config {
                key: key.clone(),
                value: value.clone(),
                reason: e.to_string(),
            })?;
    }
    Ok(config)
}

/// Header of a ping payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PingHeader {
    /// Sequence number (at or above [`PROBE_SEQ_BASE`] for probes).
    pub seq: u64,
    /// Send time, in nanoseconds since the pinger started.
    pub sent_ns: u64,
}

/// Checks that `payload_bytes` can hold the header and is not absurd.
pub fn check_payload_bytes(payload_bytes: usize) -> Result<(), PingPongError> {
    if (HEADER_BYTES..=MAX_PAYLOAD_BYTES).contains(&payload_bytes) {
        Ok(())
    } else {
        Err(PingPongError::PayloadSize(payload_bytes))
    }
}

/// Encodes a ping of exactly `payload_bytes` bytes (padding is `0xA5`).
pub fn encode_ping(header: PingHeader, payload_bytes: usize) -> Result<Vec<u8>, PingPongError> {
    check_payload_bytes(payload_bytes)?;
    let mut payload = vec![0xA5u8; payload_bytes];
    payload[..8].copy_from_slice(&header.seq.to_le_bytes());
    payload[8..HEADER_BYTES].copy_from_slice(&header.sent_ns.to_le_bytes());
    Ok(payload)
}

/// Decodes the header of a ping (or of its pong, which is identical).
pub fn decode_ping(payload: &[u8]) -> Result<PingHeader, PingPongError> {
    let short = || PingPongError::ShortPayload {
        len_bytes: payload.len(),
    };
    let seq: [u8; 8] = payload
        .get(..8)
        .ok_or_else(short)?
        .try_into()
        .map_err(|_| short())?;
    let sent: [u8; 8] = payload
        .get(8..HEADER_BYTES)
        .ok_or_else(short)?
        .try_into()
        .map_err(|_| short())?;
    Ok(PingHeader {
        seq: u64::from_le_bytes(seq),
        sent_ns: u64::from_le_bytes(sent),
    })
}

/// Nanoseconds elapsed since `start`, saturating at `u64::MAX`.
pub fn elapsed_ns(start: Instant) -> u64 {
    u64::try_from(start.elapsed().as_nanos()).unwrap_or(u64::MAX)
}

/// Sleeps until `deadline` with sub-millisecond precision: an OS sleep until
/// [`SPIN_MARGIN`] before it, then a short spin (yielding while far).
pub fn sleep_until(deadline: Instant) {
    let now = Instant::now();
    if let Some(nap) = deadline.checked_duration_since(now)
        && nap > SPIN_MARGIN
    {
        std::thread::sleep(nap - SPIN_MARGIN);
    }
    let deadline = deadline.min(Instant::now() + SPIN_MARGIN);
    loop {
        let now = Instant::now();
        if now >= deadline {
            return;
        }
        if deadline - now > SPIN_HOT {
            std::thread::yield_now();
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Collects the round trips of measured pings (sequence numbers in
/// `[warmup, warmup + count)`), ignoring duplicates, warm-up pings and probes.
#[derive(Debug)]
pub struct RttRecorder {
    warmup: u64,
    count: u64,
    seen: Vec<bool>,
    histogram_us: Histogram<u64>,
}

impl RttRecorder {
    /// A recorder expecting `count` measured pings after `warmup` ones.
    pub fn new(warmup: u64, count: u64) -> Result<Self, PingPongError> {
        let histogram_us = Histogram::<u64>::new_with_max(MAX_RTT_US, 3)
            .map_err(|e| PingPongError::Histogram(e.to_string()))?;
        let len = usize::try_from(count).map_err(|e| PingPongError::Histogram(e.to_string()))?;
        Ok(Self {
            warmup,
            count,
            seen: vec![false; len],
            histogram_us,
        })
    }

    /// Records the pong of `seq` received after `rtt_ns`; returns whether it
    /// was a new measured sample.
    pub fn record(&mut self, seq: u64, rtt_ns: u64) -> bool {
        let Some(index) = seq
            .checked_sub(self.warmup)
            .filter(|&i| i < self.count)
            .and_then(|i| usize::try_from(i).ok())
        else {
            return false;
        };
        match self.seen.get_mut(index) {
            Some(seen) if !*seen => {
                *seen = true;
                self.histogram_us.saturating_record(rtt_ns / 1000);
                true
            }
            _ => false,
        }
    }

    /// Number of measured samples so far.
    pub fn samples(&self) -> u64 {
        self.histogram_us.len()
    }

    /// Whether every measured ping has come back.
    pub fn complete(&self) -> bool {
        self.samples() >= self.count
    }

    /// Sequence numbers of up to `limit` measured pings not (yet) answered.
    pub fn missing(&self, limit: usize) -> Vec<u64> {
        (self.warmup..)
            .zip(&self.seen)
            .filter(|&(_, seen)| !*seen)
            .map(|(seq, _)| seq)
            .take(limit)
            .collect()
    }

    /// Percentile summary of the samples recorded so far.
    pub fn summary(&self) -> Summary {
        Summary::from_histogram(&self.histogram_us, self.count)
    }
}

/// Round-trip summary printed by `teleop-zping`, one line (see [`fmt::Display`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Measured pongs received.
    pub samples: u64,
    /// Measured pings whose pong never came.
    pub lost: u64,
    /// Median round trip, in microseconds.
    pub p50_us: u64,
    /// 99th percentile, in microseconds.
    pub p99_us: u64,
    /// 99.9th percentile, in microseconds.
    pub p999_us: u64,
    /// Largest round trip, in microseconds.
    pub max_us: u64,
    /// Mean round trip, in microseconds.
    pub mean_us: f64,
}

impl Summary {
    /// Summary of a histogram of round trips in microseconds, `expected` pings
    /// having been sent.
    pub fn from_histogram(histogram_us: &Histogram<u64>, expected: u64) -> Self {
        let samples = histogram_us.len();
        if samples == 0 {
            return Self {
                samples: 0,
                lost: expected,
                p50_us: 0,
                p99_us: 0,
                p999_us: 0,
                max_us: 0,
                mean_us: 0.0,
            };
        }
        Self {
            samples,
            lost: expected.saturating_sub(samples),
            p50_us: histogram_us.value_at_quantile(0.50),
            p99_us: histogram_us.value_at_quantile(0.99),
            p999_us: histogram_us.value_at_quantile(0.999),
            max_us: histogram_us.max(),
            mean_us: histogram_us.mean(),
        }
    }
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "zping samples={} lost={} p50_us={} p99_us={} p999_us={} max_us={} mean_us={:.1}",
            self.samples,
            self.lost,
            self.p50_us,
            self.p99_us,
            self.p999_us,
            self.max_us,
            self.mean_us
        )
    }
}

impl FromStr for Summary {
    type Err = PingPongError;

    /// Parses the line written by [`fmt::Display`] (fields in any order).
    fn from_str(line: &str) -> Result<Self, Self::Err> {
        let bad = |reason: String| PingPongError::Parse {
            line: line.to_owned(),
            reason,
        };
        let mut words = line.split_whitespace();
        if words.next() != Some("zping") {
            return Err(bad("does not start with \"zping\"".to_owned()));
        }
        let mut fields = std::collections::HashMap::new();
        for word in words {
            let (k, v) = word
                .split_once('=')
                .ok_or_else(|| bad(format!("{word:?} is not key=value")))?;
            fields.insert(k, v);
        }
        let int = |k: &str| -> Result<u64, PingPongError> {
            fields
                .get(k)
                .ok_or_else(|| bad(format!("missing {k}")))?
                .parse()
                .map_err(|e| bad(format!("{k}: {e}")))
        };
        let mean_us: f64 = fields
            .get("mean_us")
            .ok_or_else(|| bad("missing mean_us".to_owned()))?
            .parse()
            .map_err(|e| bad(format!("mean_us: {e}")))?;
        Ok(Self {
            samples: int("samples")?,
            lost: int("lost")?,
            p50_us: int("p50_us")?,
            p99_us: int("p99_us")?,
            p999_us: int("p999_us")?,
            max_us: int("max_us")?,
            mean_us,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_round_trips_and_has_requested_size() {
        let h = PingHeader {
            seq: 42,
            sent_ns: 123_456_789_012,
        };
        let p = encode_ping(h, 58).unwrap();
        assert_eq!(p.len(), 58);
        assert_eq!(decode_ping(&p).unwrap(), h);
        assert_eq!(encode_ping(h, HEADER_BYTES).unwrap().len(), HEADER_BYTES);
    }

    #[test]
    fn bad_payloads_are_rejected() {
        assert!(matches!(
            decode_ping(&[0; 15]),
            Err(PingPongError::ShortPayload { len_bytes: 15 })
        ));
        assert!(encode_ping(PingHeader { seq: 0, sent_ns: 0 }, 15).is_err());
        assert!(encode_ping(PingHeader { seq: 0, sent_ns: 0 }, MAX_PAYLOAD_BYTES + 1).is_err());
    }

    #[test]
    fn config_builds_for_both_roles() {
        for ep in [
            Endpoint::Listen("tcp/127.0.0.1:7447".to_owned()),
            Endpoint::Connect("tcp/127.0.0.1:7447".to_owned()),
        ] {
            let entries = config_entries(&ep);
            let get = |k: &str| entries.iter().find(|(key, _)| key == k).unwrap().1.clone();
            assert_eq!(get("transport/link/tx/queue/batching/enabled"), "false");
            assert_eq!(get("transport/link/tx/lease"), "200");
            assert_eq!(get("scouting/multicast/enabled"), "false");
            assert_eq!(get("scouting/gossip/enabled"), "false");
            session_config(&ep).unwrap();
        }
        assert_eq!(json_string(r#"a"b\c"#), r#""a\"b\\c""#);
    }

    #[test]
    fn recorder_counts_only_measured_unique_pings() {
        let mut r = RttRecorder::new(10, 100).unwrap();
        assert!(!r.record(5, 1_000_000)); // warm-up
        assert!(!r.record(PROBE_SEQ_BASE, 1_000_000)); // probe
        assert!(!r.record(110, 1_000_000)); // past the end
        for seq in 10..110 {
            assert!(r.record(seq, (seq - 9) * 1_000_000)); // 1..=100 ms
        }
        assert!(!r.record(10, 1)); // duplicate
        assert!(r.complete());
        assert!(r.missing(10).is_empty());
        let s = r.summary();
        assert_eq!(s.samples, 100);
        assert_eq!(s.lost, 0);
        assert!((50_000..=50_100).contains(&s.p50_us), "{s}");
        assert!((99_000..=99_100).contains(&s.p99_us), "{s}");
        assert!((100_000..=100_100).contains(&s.max_us), "{s}");
        assert!((s.mean_us - 50_500.0).abs() < 100.0, "{s}");
    }

    #[test]
    fn summary_line_round_trips() {
        let mut r = RttRecorder::new(0, 4).unwrap();
        r.record(0, 80_000);
        r.record(2, 120_000);
        assert_eq!(r.missing(10), vec![1, 3]);
        let s = r.summary();
        assert_eq!(s.lost, 2);
        let line = s.to_string();
        assert!(line.starts_with("zping samples=2 lost=2 p50_us="), "{line}");
        let back: Summary = line.parse().unwrap();
        assert_eq!(back.samples, s.samples);
        assert_eq!(back.p50_us, s.p50_us);
        assert_eq!(back.max_us, s.max_us);
        assert!((back.mean_us - s.mean_us).abs() < 0.1);
        assert!("zpong x=1".parse::<Summary>().is_err());
        assert!("zping samples=1".parse::<Summary>().is_err());
        let empty = RttRecorder::new(0, 3).unwrap().summary();
        assert_eq!((empty.samples, empty.lost, empty.p50_us), (0, 3, 0));
    }

    #[test]
    fn sleep_until_never_wakes_early() {
        // Lateness is for a benchmark (a busy machine deschedules us); never early is the
        // property that must hold.
        for _ in 0..20 {
            let deadline = Instant::now() + Duration::from_millis(2);
            sleep_until(deadline);
            assert!(Instant::now() >= deadline, "woke before the deadline");
        }
    }
}
