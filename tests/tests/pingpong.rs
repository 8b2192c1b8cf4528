//! Tests of the raw Zenoh ping-pong binaries (`teleop-zping`, `teleop-zpong`),
//! directly on loopback and through the impairment proxy. Every child process
//! is killed on all paths and waited for with a deadline.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader, Read};
use std::net::SocketAddr;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::{Mutex, PoisonError};
use std::time::Duration;

use teleop_tests::impair::{self, Impairment, Protocol, ProxyConfig};
use teleop_tests::pingpong::Summary;
use wait_timeout::ChildExt;

/// Upper bound for a child to become ready or to exit after being killed.
const STEP_TIMEOUT: Duration = Duration::from_secs(15);
/// Upper bound for a whole `teleop-zping` run.
const RUN_TIMEOUT: Duration = Duration::from_secs(60);

/// Serialises the tests: they measure latency, which parallel runs would disturb.
static MEASURING: Mutex<()> = Mutex::new(());

/// A child process that is killed and reaped (with a deadline) when dropped.
struct ChildGuard {
    name: &'static str,
    child: Child,
}

impl ChildGuard {
    fn spawn(name: &'static str, program: &str, args: &[&str]) -> Self {
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {name}: {e}"));
        Self { name, child }
    }

    fn stdout(&mut self) -> ChildStdout {
        self.child.stdout.take().unwrap()
    }

    /// Waits for a normal exit within `limit`; `None` on timeout.
    fn wait_exit(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        self.child.wait_timeout(limit).unwrap()
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Ok(Some(_)) = self.child.try_wait() {
            return;
        }
        let _ = self.child.kill();
        match self.child.wait_timeout(STEP_TIMEOUT) {
            Ok(Some(_)) => {}
            other => eprintln!("{} not reaped after kill: {other:?}", self.name),
        }
    }
}

/// A port that was free a moment ago (bind port 0, read it, release it).
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// Reads the first line of `stdout` on a helper thread, within `limit`.
fn first_line(stdout: ChildStdout, limit: Duration) -> Option<String> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    rx.recv_timeout(limit).ok()
}

/// Starts `teleop-zpong --listen tcp/127.0.0.1:PORT` and waits until ready.
fn start_zpong(port: u16) -> ChildGuard {
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut pong = ChildGuard::spawn(
        "teleop-zpong",
        env!("CARGO_BIN_EXE_teleop-zpong"),
        &["--listen", &endpoint],
    );
    let line = first_line(pong.stdout(), STEP_TIMEOUT).expect("teleop-zpong did not get ready");
    assert_eq!(
        line.trim(),
        "zpong ready",
        "unexpected zpong output {line:?}"
    );
    pong
}

/// Runs `teleop-zping` against `connect` and returns its parsed summary.
fn run_zping(connect: &str, count: u64, warmup: u64) -> Summary {
    let endpoint = format!("tcp/{connect}");
    let (count, warmup) = (count.to_string(), warmup.to_string());
    let mut ping = ChildGuard::spawn(
        "teleop-zping",
        env!("CARGO_BIN_EXE_teleop-zping"),
        &[
            "--connect",
            &endpoint,
            "--rate-hz",
            "1000",
            "--payload-bytes",
            "58",
            "--count",
            &count,
            "--warmup",
            &warmup,
        ],
    );
    let mut stdout = ping.stdout();
    // Collect stdout concurrently so a full pipe can never stall the child.
    let reader = std::thread::spawn(move || {
        let mut out = String::new();
        let _ = stdout.read_to_string(&mut out);
        out
    });
    let status = ping
        .wait_exit(RUN_TIMEOUT)
        .expect("teleop-zping did not finish in time");
    let out = reader.join().unwrap();
    assert!(
        status.success(),
        "teleop-zping failed: {status}; stdout {out:?}"
    );
    let line = out
        .lines()
        .rev()
        .find(|l| l.starts_with("zping "))
        .unwrap_or_else(|| panic!("no summary line in {out:?}"));
    println!("{line}");
    line.parse().unwrap()
}

#[test]
fn zping_zpong_direct_loopback() {
    let _serial = MEASURING.lock().unwrap_or_else(PoisonError::into_inner);
    let port = free_port();
    let _pong = start_zpong(port);
    let s = run_zping(&format!("127.0.0.1:{port}"), 500, 100);
    println!(
        "direct: p50 {:.3} ms p99 {:.3} ms",
        s.p50_us as f64 / 1e3,
        s.p99_us as f64 / 1e3
    );
    assert!(s.samples >= 450, "only {} of 500 pongs", s.samples);
    assert!(s.p50_us < 10_000, "p50 {} us", s.p50_us);
}

#[test]
fn zping_zpong_through_proxy_with_10ms_delay() {
    let _serial = MEASURING.lock().unwrap_or_else(PoisonError::into_inner);
    let port = free_port();
    let _pong = start_zpong(port);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let upstream: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    let config = ProxyConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        upstream,
        impairment: Impairment {
            delay_ms: 10.0,
            ..Impairment::default()
        },
        blackouts: vec![],
        protocol: Protocol::Tcp,
    };
    let proxy = rt
        .block_on(async { tokio::time::timeout(STEP_TIMEOUT, impair::start(config)).await })
        .unwrap()
        .unwrap();
    let s = run_zping(&proxy.local_addr().to_string(), 500, 100);
    println!(
        "through proxy (10 ms one way): p50 {:.3} ms p99 {:.3} ms",
        s.p50_us as f64 / 1e3,
        s.p99_us as f64 / 1e3
    );
    rt.block_on(async { tokio::time::timeout(STEP_TIMEOUT, proxy.shutdown()).await })
        .unwrap();
    assert!(s.samples >= 450, "only {} of 500 pongs", s.samples);
    // The delay is applied once each way: at least 2 × 10 ms, and well short of a delay
    // applied twice (40 ms); the rest is the host's own latency, not asserted.
    assert!(
        (20_000..=30_000).contains(&s.p50_us),
        "p50 {} us not in [20, 30] ms",
        s.p50_us
    );
}
