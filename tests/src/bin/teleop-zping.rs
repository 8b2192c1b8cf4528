//! `teleop-zping`: the measuring side of the raw Zenoh ping-pong benchmark.
//!
//! Publishes pings on `bench/ping` at a fixed rate (absolute deadlines: sleep
//! until just before each, then spin) with the teleop control QoS (RealTime,
//! `Drop`, express), matches the pongs `teleop-zpong` sends back on
//! `bench/pong`, and prints one line on stdout at the end:
//!
//! `zping samples=N lost=L p50_us=… p99_us=… p999_us=… max_us=… mean_us=…`
//!
//! Before measuring it sends a probe every 10 ms until the first pong comes
//! back (both sessions connected and both subscriptions known), then
//! `--warmup` unmeasured pings, then `--count` measured ones. Logs go to
//! stderr (`RUST_LOG`).

use std::io::Write;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail, ensure};
use clap::Parser;
use teleop_tests::pingpong::{self, Endpoint, PingHeader, RttRecorder};
use tracing::{debug, info, warn};
use tracing_subscriber::EnvFilter;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// Interval between connection probes, in milliseconds.
const PROBE_PERIOD_MS: u64 = 10;
/// Highest accepted ping rate, in hertz.
const MAX_RATE_HZ: f64 = 100_000.0;

/// Measuring side of the raw Zenoh ping-pong.
#[derive(Debug, Parser)]
#[command(name = "teleop-zping", version)]
struct Cli {
    /// Zenoh locator of `teleop-zpong` to connect to, e.g. `tcp/127.0.0.1:7447`.
    #[arg(long, conflicts_with = "listen", required_unless_present = "listen")]
    connect: Option<String>,

    /// Zenoh locator to listen on instead (when `teleop-zpong --connect`s).
    #[arg(long)]
    listen: Option<String>,

    /// Ping rate, in hertz.
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,

    /// Size of each ping payload, in bytes (at least 16: sequence + send time).
    #[arg(long, default_value_t = 58)]
    payload_bytes: usize,

    /// Number of measured pings.
    #[arg(long, default_value_t = 10_000)]
    count: u64,

    /// Number of unmeasured pings sent first.
    #[arg(long, default_value_t = 1000)]
    warmup: u64,

    /// How long to wait for the first pong before giving up, in seconds.
    #[arg(long, default_value_t = 10.0)]
    connect_timeout_s: f64,

    /// How long to wait for outstanding pongs after the last ping, in milliseconds.
    #[arg(long, default_value_t = 1000)]
    drain_timeout_ms: u64,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let (total, endpoint) = checked_args(&cli)?;
    let pinger = Pinger::open(&endpoint, cli.payload_bytes)?;
    pinger.wait_first_pong(&endpoint, cli.connect_timeout_s)?;
    let (recorder, put_errors) = pinger.measure(&cli, total)?;
    report(&recorder, put_errors)?;
    pinger
        .session
        .close()
        .wait()
        .map_err(|e| anyhow!("closing session: {e}"))?;
    Ok(())
}

/// Checks the command line; the number of pings to send (warm-up and measured) and where to
/// meet `teleop-zpong`.
fn checked_args(cli: &Cli) -> anyhow::Result<(u64, Endpoint)> {
    ensure!(
        cli.rate_hz.is_finite() && cli.rate_hz > 0.0 && cli.rate_hz <= MAX_RATE_HZ,
        "--rate-hz {} must be in (0, {MAX_RATE_HZ}]",
        cli.rate_hz
    );
    ensure!(cli.count > 0, "--count must be at least 1");
    ensure!(
        cli.connect_timeout_s.is_finite() && cli.connect_timeout_s > 0.0,
        "--connect-timeout-s must be positive"
    );
    pingpong::check_payload_bytes(cli.payload_bytes)?;
    let total = cli
        .warmup
        .checked_add(cli.count)
        .context("--warmup + --count overflows")?;
    ensure!(
        total < pingpong::PROBE_SEQ_BASE,
        "--warmup + --count is too large"
    );
    let endpoint = match (cli.connect.clone(), cli.listen.clone()) {
        (Some(c), _) => Endpoint::Connect(c),
        (None, Some(l)) => Endpoint::Listen(l),
        (None, None) => bail!("one of --connect or --listen is required"),
    };
    Ok((total, endpoint))
}

/// The pinging side's session: the ping publisher, and the pongs' (sequence, RTT in ns) from
/// the subscriber's callback.
struct Pinger {
    start: Instant,
    session: zenoh::Session,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    publisher: zenoh::pubsub::Publisher<'static>,
    pong_rx: Receiver<(u64, u64)>,
    payload_bytes: usize,
}

impl Pinger {
    /// Opens the session, subscribes to the pongs and declares the ping publisher with the
    /// teleop control QoS.
    fn open(endpoint: &Endpoint, payload_bytes: usize) -> anyhow::Result<Self> {
        let start = Instant::now();
        let config = pingpong::session_config(endpoint)?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| anyhow!("opening zenoh session ({endpoint:?}): {e}"))?;
        let (pong_tx, pong_rx) = mpsc::channel::<(u64, u64)>();
        let subscriber = session
            .declare_subscriber(pingpong::PONG_KEY)
            .callback(move |sample| {
                let received_ns = pingpong::elapsed_ns(start);
                match pingpong::decode_ping(&sample.payload().to_bytes()) {
                    Ok(h) => {
                        // Fails only once main is done; late pongs are irrelevant then.
                        let _ = pong_tx.send((h.seq, received_ns.saturating_sub(h.sent_ns)));
                    }
                    Err(e) => debug!(error = %e, "ignoring malformed pong"),
                }
            })
            .wait()
            .map_err(|e| anyhow!("declaring subscriber on {}: {e}", pingpong::PONG_KEY))?;
        let publisher = session
            .declare_publisher(pingpong::PING_KEY)
            .priority(Priority::RealTime)
            .congestion_control(CongestionControl::Drop)
            .express(true)
            .wait()
            .map_err(|e| anyhow!("declaring publisher on {}: {e}", pingpong::PING_KEY))?;
        Ok(Self {
            start,
            session,
            _subscriber: subscriber,
            publisher,
            pong_rx,
            payload_bytes,
        })
    }

    /// Sends ping `seq`, stamped now.
    fn send(&self, seq: u64) -> anyhow::Result<()> {
        let header = PingHeader {
            seq,
            sent_ns: pingpong::elapsed_ns(self.start),
        };
        let payload = pingpong::encode_ping(header, self.payload_bytes)?;
        self.publisher
            .put(payload)
            .wait()
            .map_err(|e| anyhow!("put on {}: {e}", pingpong::PING_KEY))
    }

    /// Probes until the first pong: both sessions connected, both interests known.
    fn wait_first_pong(&self, endpoint: &Endpoint, timeout_s: f64) -> anyhow::Result<()> {
        let connect_deadline = Instant::now() + Duration::from_secs_f64(timeout_s);
        let mut probes: u64 = 0;
        loop {
            ensure!(
                Instant::now() < connect_deadline,
                "no pong within {timeout_s} s ({endpoint:?}); is teleop-zpong running?"
            );
            self.send(pingpong::PROBE_SEQ_BASE + probes)?;
            probes += 1;
            match self
                .pong_rx
                .recv_timeout(Duration::from_millis(PROBE_PERIOD_MS))
            {
                Ok(_) => break,
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => bail!("pong subscriber closed"),
            }
        }
        info!(
            probes,
            connected_after_ms = self.start.elapsed().as_millis(),
            "first pong received; measuring"
        );
        Ok(())
    }

    /// Sends the `total` pings at the rate (absolute deadlines) and takes their pongs, then
    /// waits up to the drain timeout for the outstanding ones; the recorder and the number of
    /// pings that could not be put.
    fn measure(&self, cli: &Cli, total: u64) -> anyhow::Result<(RttRecorder, u64)> {
        let mut recorder = RttRecorder::new(cli.warmup, cli.count)?;
        let drain = |recorder: &mut RttRecorder| {
            while let Ok((seq, rtt_ns)) = self.pong_rx.try_recv() {
                recorder.record(seq, rtt_ns);
            }
        };
        let period_ns = (1e9 / cli.rate_hz).round();
        let mut put_errors: u64 = 0;
        let t0 = Instant::now() + Duration::from_millis(1);
        for seq in 0..total {
            // Absolute deadlines (no drift); a float-to-int `as` saturates.
            let offset = Duration::from_nanos((period_ns * seq as f64) as u64);
            pingpong::sleep_until(t0 + offset);
            if let Err(e) = self.send(seq) {
                put_errors += 1;
                debug!(seq, error = %e, "ping put failed");
            }
            drain(&mut recorder);
        }
        let drain_deadline = Instant::now() + Duration::from_millis(cli.drain_timeout_ms);
        while !recorder.complete() {
            let Some(left) = drain_deadline.checked_duration_since(Instant::now()) else {
                break;
            };
            match self.pong_rx.recv_timeout(left) {
                Ok((seq, rtt_ns)) => {
                    recorder.record(seq, rtt_ns);
                }
                Err(_) => break,
            }
        }
        Ok((recorder, put_errors))
    }
}

/// Logs what went missing and prints the summary line on stdout.
fn report(recorder: &RttRecorder, put_errors: u64) -> anyhow::Result<()> {
    if put_errors > 0 {
        warn!(put_errors, "some pings could not be published");
    }
    let missing = recorder.missing(20);
    if !missing.is_empty() {
        warn!(?missing, "pongs missing (first 20 sequence numbers)");
    }
    let summary = recorder.summary();
    info!(%summary, "done");
    let mut stdout = std::io::stdout().lock();
    writeln!(stdout, "{summary}").context("writing summary")?;
    stdout.flush().context("flushing stdout")?;
    Ok(())
}
