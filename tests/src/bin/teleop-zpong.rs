//! `teleop-zpong`: the echo side of the raw Zenoh ping-pong benchmark.
//!
//! Subscribes to `bench/ping` and republishes every payload unchanged on
//! `bench/pong` with the teleop control QoS (RealTime, `Drop`, express). Prints
//! `zpong ready` on stdout once the session is open and the subscriber
//! declared, then runs until Ctrl-C. Logs go to stderr (`RUST_LOG`).

use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, anyhow};
use clap::Parser;
use teleop_tests::pingpong::{self, Endpoint};
use tracing::{debug, info};
use tracing_subscriber::EnvFilter;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// Echo side of the raw Zenoh ping-pong: republishes `bench/ping` on `bench/pong`.
#[derive(Debug, Parser)]
#[command(name = "teleop-zpong", version)]
struct Cli {
    /// Zenoh locator to listen on, e.g. `tcp/127.0.0.1:7447`.
    #[arg(long, conflicts_with = "connect", required_unless_present = "connect")]
    listen: Option<String>,

    /// Zenoh locator to connect to instead of listening.
    #[arg(long)]
    connect: Option<String>,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();

    let endpoint = match (cli.listen, cli.connect) {
        (Some(l), _) => Endpoint::Listen(l),
        (None, Some(c)) => Endpoint::Connect(c),
        (None, None) => return Err(anyhow!("one of --listen or --connect is required")),
    };
    let config = pingpong::session_config(&endpoint)?;
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow!("opening zenoh session ({endpoint:?}): {e}"))?;
    let publisher = session
        .declare_publisher(pingpong::PONG_KEY)
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Drop)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("declaring publisher on {}: {e}", pingpong::PONG_KEY))?;
    let echoed = Arc::new(AtomicU64::new(0));
    let counter = Arc::clone(&echoed);
    let _subscriber = session
        .declare_subscriber(pingpong::PING_KEY)
        .callback(move |sample| {
            // Cloning a ZBytes shares the buffer: the payload goes back unchanged.
            if let Err(e) = publisher.put(sample.payload().clone()).wait() {
                debug!(error = %e, "pong put failed");
            }
            counter.fetch_add(1, Ordering::Relaxed);
        })
        .wait()
        .map_err(|e| anyhow!("declaring subscriber on {}: {e}", pingpong::PING_KEY))?;
    info!(?endpoint, zid = %session.zid(), "zpong ready");

    let mut stdout = std::io::stdout().lock();
    writeln!(stdout, "zpong ready").context("writing to stdout")?;
    stdout.flush().context("flushing stdout")?;
    drop(stdout);

    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("building signal runtime")?;
    rt.block_on(tokio::signal::ctrl_c())
        .context("waiting for Ctrl-C")?;
    info!(
        echoed = echoed.load(Ordering::Relaxed),
        "Ctrl-C received, exiting"
    );
    session
        .close()
        .wait()
        .map_err(|e| anyhow!("closing session: {e}"))?;
    Ok(())
}
