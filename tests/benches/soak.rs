//! Soak (issue 6, item 6; prints figures): both stations on loopback at 1 kHz for a long run
//! (default 10 minutes) with the live tuner: robot loop overruns and jitter, RTT percentiles,
//! unplanned stops (safety transitions to Stopping while the operator is still running, except
//! its farewell OperatorStop as it ends: target 0) and the resident memory of both processes at
//! the start and the end (target: flat), sampled every minute from /proc.
//!
//! `cargo bench -p teleop-tests --bench soak [-- --seconds S]`

#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)] // a bench fails loudly

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn bin(name: &str) -> PathBuf {
    let target =
        std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| root().join("target"), PathBuf::from);
    target.join("release").join(name)
}

struct Reaper(Child);
impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Resident set size of `pid` [KiB], from /proc/PID/status.
fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

/// CPU time the host took from this virtual machine (the `steal` column of /proc/stat, all
/// CPUs) [s]; `None` where the kernel does not report it.
fn steal_s() -> Option<f64> {
    let ticks_per_s = nix::unistd::sysconf(nix::unistd::SysconfVar::CLK_TCK).ok()??;
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let cpu = stat.lines().find(|l| l.starts_with("cpu "))?;
    let steal: f64 = cpu.split_whitespace().nth(8)?.parse().ok()?;
    Some(steal / ticks_per_s as f64)
}

/// Host steal [ms] in the second before `t` (from samples taken every ~200 ms).
fn steal_before_ms(samples: &[(Instant, Option<f64>)], t: Instant) -> Option<f64> {
    let after = samples.iter().find(|(ts, _)| *ts >= t)?.1?;
    let before = samples
        .iter()
        .rev()
        .find(|(ts, _)| *ts + Duration::from_secs(1) <= t)?
        .1?;
    Some((after - before) * 1e3)
}

/// Reads JSON lines from `out` on a thread; each line with the instant it arrived.
fn lines(out: impl std::io::Read + Send + 'static) -> mpsc::Receiver<(Instant, serde_json::Value)> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) {
                let _ = tx.send((Instant::now(), v));
            }
        }
    });
    rx
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds: f64 = args
        .iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(600.0);
    let mut build = Command::new(env!("CARGO"));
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
            "--bins",
        ])
        .current_dir(root())
        .status()
        .expect("cargo build");
    assert!(status.success(), "build failed");

    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut robot = Reaper(
        Command::new(bin("teleop-robot"))
            .current_dir(root())
            .args([
                "run",
                "--zenoh",
                "deploy/zenoh/loopback-robot.json5",
                "--listen",
            ])
            .arg(format!("tcp/127.0.0.1:{port}"))
            .args([
                "--rig-name",
                "soak",
                "--scenario",
                "pressure-drop",
                "--duration-s",
            ])
            .arg(format!("{}", seconds + 6.0))
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("robot"),
    );
    let robot_lines = lines(robot.0.stdout.take().unwrap());
    let mut op = Reaper(
        Command::new(bin("teleop-operator"))
            .current_dir(root())
            .args([
                "run",
                "--zenoh",
                "deploy/zenoh/loopback-operator.json5",
                "--connect",
            ])
            .arg(format!("tcp/127.0.0.1:{port}"))
            .args([
                "--rig-name",
                "soak",
                "--headless",
                "--intent",
                "sine",
                "--duration-s",
            ])
            .arg(format!("{seconds}"))
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("operator"),
    );
    let op_lines = lines(op.0.stdout.take().unwrap());
    let (rpid, opid) = (robot.0.id(), op.0.id());
    let t0 = Instant::now();
    let mut rss: Vec<(f64, Option<u64>, Option<u64>)> = Vec::new();
    let mut next_sample_s = 10.0;
    let mut steal: Vec<(Instant, Option<f64>)> = vec![(t0, steal_s())];
    let op_end = loop {
        if let Some(st) = op.0.try_wait().unwrap() {
            assert!(st.success(), "operator exited with {st}");
            break Instant::now();
        }
        steal.push((Instant::now(), steal_s()));
        let t = t0.elapsed().as_secs_f64();
        if t >= next_sample_s && t < seconds - 1.0 {
            rss.push((t, rss_kib(rpid), rss_kib(opid)));
            next_sample_s = if next_sample_s < 60.0 {
                60.0
            } else {
                next_sample_s + 60.0
            };
            // Always one sample just before the end.
            next_sample_s = next_sample_s.min(seconds - 2.0).max(t + 1.0);
        }
        assert!(t < seconds + 60.0, "operator did not finish");
        std::thread::sleep(Duration::from_millis(200));
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    while robot.0.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "robot did not finish");
        std::thread::sleep(Duration::from_millis(100));
    }
    let robot_all: Vec<(Instant, serde_json::Value)> = robot_lines.try_iter().collect();
    let op_all: Vec<(Instant, serde_json::Value)> = op_lines.try_iter().collect();
    let summary = |v: &[(Instant, serde_json::Value)]| {
        v.iter()
            .rev()
            .find(|(_, l)| l["event"] == "summary")
            .map(|(_, l)| l.clone())
            .expect("summary line")
    };
    let (rs, os) = (summary(&robot_all), summary(&op_all));
    let armed = robot_all
        .iter()
        .find(|(_, l)| l["event"] == "safety" && l["to"] == "Armed")
        .map(|(t, _)| *t);
    let unplanned: Vec<String> = robot_all
        .iter()
        .filter(|(t, l)| {
            // The operator's last command releases the deadman as it ends: that OperatorStop,
            // within a second of the operator's exit, is planned.
            let farewell =
                l["reason"] == "OperatorStop" && op_end.saturating_duration_since(*t) < Duration::from_secs(1);
            l["event"] == "safety"
                && l["to"] == "Stopping"
                && *t < op_end
                && armed.is_some_and(|a| *t > a)
                && !farewell
        })
        .map(|(t, l)| {
            format!(
                "t={} s reason={} command age {} ms (I/O clock), {} ms (watchdog, loop running time); \
                 host steal in the second before: {} ms",
                l["t_s"],
                l["reason"],
                l["command_age_ms"],
                l["watchdog_age_ms"],
                steal_before_ms(&steal, *t).map_or("unknown".into(), |v| format!("{v:.0}"))
            )
        })
        .collect();
    // The robot's link-state changes while armed (Degraded puts it under its speed limit,
    // Lost stops it): what the stalls did to the monitor. Each with its time since the start
    // and before the operator's exit was seen (the bench polls it every 200 ms; the link goes
    // Lost after the operator's last command, its farewell).
    let link_changes: Vec<String> = robot_all
        .iter()
        .filter(|(t, l)| l["event"] == "link" && *t < op_end && armed.is_some_and(|a| *t > a))
        .map(|(t, l)| {
            format!(
                "{} at {:.3} s ({:.3} s before the operator's exit was seen)",
                l["state"].as_str().unwrap_or("?"),
                t.duration_since(t0).as_secs_f64(),
                op_end.duration_since(*t).as_secs_f64()
            )
        })
        .collect();
    let lp = &rs["loop"];
    println!("soak: {seconds} s on loopback, tuner on, pressure-drop scenario, sine intent");
    println!(
        "robot loop: {} ticks, overruns {}, jitter p50 {} us p99 {} us max {} us, stalls {} (longest {} ms), SCHED_FIFO {}; publisher stalls {} (longest {} ms); tuner searches {}",
        lp["ticks"],
        lp["overruns"],
        lp["jitter_p50_us"],
        lp["jitter_p99_us"],
        lp["jitter_max_us"],
        lp["stalls"],
        lp["longest_stall_ms"],
        lp["realtime"],
        rs["io_stalls"],
        rs["io_longest_stall_ms"],
        rs["searches"]
    );
    let run_steal = match (
        steal.first().and_then(|x| x.1),
        steal.last().and_then(|x| x.1),
    ) {
        (Some(a), Some(b)) => format!("{:.2} s of CPU time over the run", b - a),
        _ => "not reported by this kernel".into(),
    };
    println!("host steal (CPU time the hypervisor took from this VM, all vCPUs): {run_steal}");
    println!(
        "robot link changes while armed: {} {link_changes:?}",
        link_changes.len()
    );
    println!(
        "RTT (operator, network): p50 {} us, p99 {} us, p99.9 {} us; loss {} ({} lost of {})",
        os["rtt_p50_us"],
        os["rtt_p99_us"],
        os["rtt_p999_us"],
        os["loss_frac"],
        os["lost"],
        os["received"]
    );
    println!(
        "operator: commands sent {}, superseded {} (the publisher fell behind), publish errors {}; loop overruns {}, longest late {} ms",
        os["commands_sent"],
        os["commands_superseded"],
        os["publish_errors"],
        os["loop_overruns"],
        os["loop_longest_late_ms"]
    );
    println!("unplanned stops: {} {:?}", unplanned.len(), unplanned);
    for (t, r, o) in &rss {
        println!("rss at {t:>5.0} s: robot {:?} KiB, operator {:?} KiB", r, o);
    }
    if let (Some(first), Some(last)) = (rss.first(), rss.last()) {
        let growth = |a: Option<u64>, b: Option<u64>| match (a, b) {
            (Some(a), Some(b)) => format!(
                "{:+} KiB ({:+.1} %)",
                b as i64 - a as i64,
                (b as f64 / a as f64 - 1.0) * 100.0
            ),
            _ => "n/a".into(),
        };
        println!(
            "rss growth {:.0} s → {:.0} s: robot {}, operator {}",
            first.0,
            last.0,
            growth(first.1, last.1),
            growth(first.2, last.2)
        );
    }
}
