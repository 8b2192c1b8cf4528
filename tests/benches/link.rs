//! Link figures (prints them): RTT percentiles of the full teleop path at 1 kHz against a raw
//! Zenoh ping-pong with the same payload size and QoS, in the same run, as ratios; and the
//! robot loop's wake-up lateness with the tuner running, and that lateness split by whether
//! a search was running at each wake-up (one run, both figures).
//!
//! `cargo bench -p teleop-tests --bench link [-- --seconds S] [--no-tuner]` (default 60 s of
//! teleop, live tuner on).
//! Loopback only; both legs use TCP on 127.0.0.1 with the loopback Zenoh configurations.
//!
//! Where the clocks are read: the raw ping stamps, then puts, and reads the clock in its
//! reply's callback. The teleop path does the same at both stations: the operator stamps a
//! command's send time in its publisher thread just before the put (the loop → publisher
//! hand-off before it is printed separately), the robot stamps a command's arrival in its
//! subscriber callback and its state's send time just before the put, and the operator reads
//! the clock in the state's callback; the network RTT is the total minus the robot's hold
//! (arrival → state sent), which the state carries.

#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)] // a bench fails loudly

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use teleop_tests::harness::{operator_summary, robot_summary};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn bin(name: &str) -> PathBuf {
    let target =
        std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| root().join("target"), PathBuf::from);
    target.join("release").join(name)
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Reaper(Child);
impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The last line of `out` that `parse` takes for the station's summary.
fn summary_line<T>(
    out: impl std::io::Read,
    deadline: Instant,
    parse: impl Fn(&serde_json::Value) -> Option<T>,
) -> Option<T> {
    let mut last = None;
    for line in BufReader::new(out).lines().map_while(Result::ok) {
        if Instant::now() > deadline {
            break;
        }
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line)
            && let Some(s) = parse(&v)
        {
            last = Some(s);
        }
    }
    last
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds: f64 = args
        .iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let no_tuner = args.iter().any(|a| a == "--no-tuner");
    let mut build = Command::new(env!("CARGO"));
    // Cargo's per-crate variables would make build scripts (ring's) rerun: see the harness.
    for (k, _) in std::env::vars_os() {
        if let Some(k) = k.to_str()
            && teleop_tests::harness::is_per_crate_cargo_var(k)
        {
            build.env_remove(k);
        }
    }
    let status = build
        .args([
            "build",
            "--release",
            "-p",
            "teleop-robot",
            "-p",
            "teleop-operator",
            "-p",
            "teleop-tests",
            "--bins",
        ])
        .current_dir(root())
        .status()
        .expect("cargo build");
    assert!(status.success(), "build failed");
    let payload = teleop_common_sizes();

    // 1. Raw Zenoh ping-pong, same QoS (RealTime, Drop, express), Command-sized payload.
    let port = free_port();
    let _pong = Reaper(
        Command::new(bin("teleop-zpong"))
            .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
            .env("RUST_LOG", "error")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("zpong"),
    );
    let count = (seconds * 1000.0 / 3.0).max(5000.0) as u64;
    let out = Command::new(bin("teleop-zping"))
        .args([
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--payload-bytes",
            &payload.to_string(),
            "--count",
            &count.to_string(),
            "--warmup",
            "1000",
        ])
        .env("RUST_LOG", "error")
        .output()
        .expect("zping");
    let line = String::from_utf8_lossy(&out.stdout)
        .lines()
        .find(|l| l.starts_with("zping"))
        .unwrap_or_default()
        .to_owned();
    let field = |k: &str| -> f64 {
        line.split_whitespace()
            .find_map(|kv| kv.strip_prefix(&format!("{k}=")))
            .and_then(|v| v.parse().ok())
            .unwrap_or(f64::NAN)
    };
    let (raw50, raw99, raw999) = (field("p50_us"), field("p99_us"), field("p999_us"));
    println!("raw zenoh ping-pong ({payload} B, 1 kHz, {count} samples): {line}");

    // 2. The full teleop path: operator -> robot loop -> operator, tuner running.
    let port = free_port();
    let mut robot = Reaper(
        Command::new(bin("teleop-robot"))
            .current_dir(root())
            .args([
                "run",
                "--zenoh",
                "deploy/zenoh/loopback-robot.json5",
                "--listen",
                &format!("tcp/127.0.0.1:{port}"),
            ])
            .args([
                "--rig-name",
                "bench",
                "--duration-s",
                &format!("{}", seconds + 4.0),
            ])
            .args(if no_tuner {
                &["--no-tuner"][..]
            } else {
                &[][..]
            })
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("robot"),
    );
    let op = Command::new(bin("teleop-operator"))
        .current_dir(root())
        .args([
            "run",
            "--zenoh",
            "deploy/zenoh/loopback-operator.json5",
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
        ])
        .args([
            "--rig-name",
            "bench",
            "--headless",
            "--intent",
            "sine",
            "--duration-s",
            &format!("{seconds}"),
        ])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("operator");
    let deadline = Instant::now() + Duration::from_secs_f64(seconds + 60.0);
    let mut op = Reaper(op);
    let op_sum = summary_line(op.0.stdout.take().unwrap(), deadline, operator_summary)
        .expect("operator summary");
    let robot_sum = summary_line(robot.0.stdout.take().unwrap(), deadline, robot_summary)
        .expect("robot summary");
    let f = |v: Option<f64>| v.unwrap_or(f64::NAN);
    let (t50, t99, t999) = (
        f(op_sum.rtt_p50_us),
        f(op_sum.rtt_p99_us),
        f(op_sum.rtt_p999_us),
    );
    println!(
        "teleop path ({seconds} s, network RTT = total - robot hold, both stamped at the hand-off to Zenoh): p50 {t50:.0} us, p99 {t99:.0} us, p99.9 {t999:.0} us; total incl. hold p50 {:?} us, p99 {:?} us; operator loop -> publisher hand-off (outside the RTT) p50 {:?} us, p99 {:?} us",
        op_sum.rtt_total_p50_us,
        op_sum.rtt_total_p99_us,
        op_sum.handoff_p50_us,
        op_sum.handoff_p99_us
    );
    println!(
        "ratio teleop/raw: p50 {:.2}, p99 {:.2}, p99.9 {:.2}",
        t50 / raw50,
        t99 / raw99,
        t999 / raw999
    );
    let lp = &robot_sum.loop_;
    // None: no tuner, or it did not end within the robot's exit bound.
    let searches = robot_sum.searches.map_or_else(
        || "no tuner count".to_owned(),
        |n| format!("{n} tuner searches"),
    );
    println!(
        "robot loop over {} ticks ({searches}): lateness p50 {} us, p99 {} us, max {} us, overruns {}, SCHED_FIFO {}",
        lp.ticks, lp.late_p50_us, lp.late_p99_us, lp.late_max_us, lp.overruns, lp.realtime
    );
    // The same run split by whether a search was running at each wake-up.
    if let Some(b) = &lp.by_search {
        let line = |name: &str, l: &teleop_common::schema::robot::LatenessFigures| {
            println!(
                "  {name}: {} ticks, lateness p50 {} us, p99 {} us, max {} us, overruns {}",
                l.ticks, l.late_p50_us, l.late_p99_us, l.late_max_us, l.overruns
            );
        };
        line("while a search ran", &b.searching);
        line("while none ran", &b.idle);
        if b.idle.late_p99_us > 0 {
            println!(
                "  ratio p99 searching / idle: {:.2}",
                b.searching.late_p99_us as f64 / b.idle.late_p99_us as f64
            );
        }
    }
}

/// The encoded size of a Command (the 1 kHz payload operator → robot).
fn teleop_common_sizes() -> usize {
    use teleop_common::msg::{Command, Message};
    let c = Command {
        session_id: u64::MAX / 3,
        seq: 1_000_000,
        sent_ns: 12_345_678_901,
        setpoint_pos_m: 0.5,
        setpoint_vel_mps: 0.1,
        deadman: true,
        stop_request: false,
        echo_seq: 999_999,
        echo_t_ns: 12_345_000_000,
        echo_hold_ns: 300_000,
    };
    teleop_common::codec::encode(&Message::Command(c))
        .map(|b| b.len())
        .expect("encodable")
}
