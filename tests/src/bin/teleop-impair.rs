//! `teleop-impair`: user-space network impairment proxy (netem stand-in).
//!
//! Listens on `--listen`, forwards to `--upstream` with the requested delay,
//! jitter, loss and blackouts, prints the actual listen address on stdout and
//! runs until Ctrl-C. Logs go to stderr (`RUST_LOG` controls the level).

use std::io::Write;
use std::net::SocketAddr;

use anyhow::Context;
use clap::Parser;
use teleop_tests::impair::{self, Blackout, Impairment, Protocol, ProxyConfig};
use tracing::info;
use tracing_subscriber::EnvFilter;

/// User-space network impairment proxy for testing the teleoperation link.
///
/// Forwards TCP (default) or UDP (`--udp`) traffic from LISTEN to UPSTREAM,
/// adding one-way delay and jitter in each direction, UDP datagram loss and
/// blackouts. The actual listen address is printed on stdout; the proxy runs
/// until Ctrl-C.
#[derive(Debug, Parser)]
#[command(name = "teleop-impair", version)]
struct Cli {
    /// Address to listen on (clients connect here; port 0 picks a free port).
    #[arg(long, default_value = "127.0.0.1:7448")]
    listen: SocketAddr,

    /// Address to forward to (the real server).
    #[arg(long, default_value = "127.0.0.1:7447")]
    upstream: SocketAddr,

    /// One-way delay added in each direction, in milliseconds (>= 0).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = parse_ms)]
    delay_ms: f64,

    /// Uniform jitter: each chunk/datagram gets delay ± up to this many
    /// milliseconds (>= 0). TCP keeps byte order; UDP datagrams may reorder.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = parse_ms)]
    jitter_ms: f64,

    /// UDP only: probability in [0, 1] that a datagram is dropped, per
    /// direction. Ignored on TCP (bytes cannot be dropped from a stream).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = parse_fraction)]
    loss: f64,

    /// Blackout AT_S:DURATION_S: starting AT_S seconds after start, nothing
    /// passes for DURATION_S seconds (TCP: held and released afterwards; UDP:
    /// dropped). Repeatable, e.g. `--blackout 5:0.5 --blackout 20:2`.
    #[arg(long = "blackout", value_name = "AT_S:DURATION_S", value_parser = parse_blackout)]
    blackouts: Vec<Blackout>,

    /// Proxy UDP (single client session) instead of TCP.
    #[arg(long)]
    udp: bool,

    /// Seed for the jitter and loss random generator (reproducible runs).
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

fn parse_ms(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if !(0.0..=impair::MAX_DELAY_MS).contains(&v) {
        return Err(format!(
            "must be between 0 and {} milliseconds",
            impair::MAX_DELAY_MS
        ));
    }
    Ok(v)
}

fn parse_fraction(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if !(0.0..=1.0).contains(&v) {
        return Err("must be a fraction between 0 and 1 (e.g. 0.05 for 5 %)".to_owned());
    }
    Ok(v)
}

fn parse_blackout(s: &str) -> Result<Blackout, String> {
    s.parse::<Blackout>().map_err(|e| e.to_string())
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();

    let cfg = ProxyConfig {
        listen: cli.listen,
        upstream: cli.upstream,
        impairment: Impairment {
            delay_ms: cli.delay_ms,
            jitter_ms: cli.jitter_ms,
            loss_frac: cli.loss,
            seed: cli.seed,
        },
        blackouts: cli.blackouts,
        protocol: if cli.udp {
            Protocol::Udp
        } else {
            Protocol::Tcp
        },
    };
    let handle = impair::start(cfg)
        .await
        .with_context(|| format!("starting proxy {} -> {}", cli.listen, cli.upstream))?;

    let mut stdout = std::io::stdout().lock();
    writeln!(stdout, "{}", handle.local_addr()).context("writing listen address")?;
    stdout.flush().context("flushing stdout")?;
    drop(stdout);

    tokio::signal::ctrl_c()
        .await
        .context("waiting for Ctrl-C")?;
    info!(stats = ?handle.stats(), "Ctrl-C received, shutting down");
    handle.shutdown().await;
    Ok(())
}
