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
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use teleop_common::schema::operator::OperatorSummary;
use teleop_common::schema::robot::{LatenessFigures, RobotSummary};
use teleop_tests::harness::{free_port, operator_summary, robot_summary};

mod support;

use support::{Reaper, bin, build_release_bins, root, seconds_arg};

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
    let seconds = seconds_arg(60.0);
    let no_tuner = std::env::args().any(|a| a == "--no-tuner");
    build_release_bins(&["teleop-robot", "teleop-operator", "teleop-tests"]);
    let payload = teleop_common_sizes();
    let raw = raw_ping_pong(payload, seconds);
    let (op_sum, robot_sum) = teleop_path(seconds, no_tuner);
    print_teleop_path(seconds, &op_sum, &raw);
    print_robot_loop(&robot_sum);
}

/// The raw ping-pong's RTT percentiles [us] (NaN where its line lacks one).
struct RawFigures {
    p50_us: f64,
    p99_us: f64,
    p999_us: f64,
}

/// The first figure: raw Zenoh ping-pong, same QoS (RealTime, Drop, express), Command-sized
/// payload; prints its line.
fn raw_ping_pong(payload: usize, seconds: f64) -> RawFigures {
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
    let raw = RawFigures {
        p50_us: field("p50_us"),
        p99_us: field("p99_us"),
        p999_us: field("p999_us"),
    };
    println!("raw zenoh ping-pong ({payload} B, 1 kHz, {count} samples): {line}");
    raw
}

/// The second: the full teleop path, operator -> robot loop -> operator, tuner running
/// (unless `no_tuner`); the stations' summaries.
fn teleop_path(seconds: f64, no_tuner: bool) -> (OperatorSummary, RobotSummary) {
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
    (op_sum, robot_sum)
}

/// The teleop path's RTT and its ratios to the raw ping-pong's.
fn print_teleop_path(seconds: f64, op_sum: &OperatorSummary, raw: &RawFigures) {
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
        t50 / raw.p50_us,
        t99 / raw.p99_us,
        t999 / raw.p999_us
    );
}

/// The robot loop's wake-up lateness, and the same run split by whether a search was running
/// at each wake-up.
fn print_robot_loop(robot_sum: &RobotSummary) {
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
    if let Some(b) = &lp.by_search {
        let line = |name: &str, l: &LatenessFigures| {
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
