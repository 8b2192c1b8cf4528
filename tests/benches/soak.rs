//! Soak (prints figures): both stations on loopback at 1 kHz for a long run
//! (default 10 minutes) with the live tuner: robot loop overruns and lateness, RTT percentiles,
//! unplanned stops (safety transitions to Stopping while the operator is still running, except
//! its farewell OperatorStop as it ends: target 0) and the resident memory of both processes at
//! the start and the end (target: flat), sampled every minute from /proc. Beside each
//! unplanned stop it prints the host's steal time and how long a CPU could not run a
//! real-time thread (a pinned SCHED_FIFO-1 probe per CPU, `teleop_common::cpu_probe`;
//! `teleop-robot check-host` runs it alone).
//!
//! `cargo bench -p teleop-tests --bench soak [-- --seconds S]`

#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)] // a bench fails loudly

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use teleop_common::cpu_probe::{CpuLateness, CpuProbe, ProbeResult, unavailable_union_s};
use teleop_common::schema::operator::OperatorSummary;
use teleop_common::schema::robot::{RobotSummary, SafetyEvent};
use teleop_tests::harness::{
    RobotEvent, SafetyReason, SafetyState, free_port, is_safety_to, operator_summary, robot_event,
    robot_summary, safety,
};

mod support;

use support::{Reaper, bin, build_release_bins, root, seconds_arg};

/// The robot's default `stale_ms`: CPUs unavailable for longer than this just before a stop
/// for a stale command can explain it.
const STALE_S: f64 = 0.020;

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
    let seconds = seconds_arg(600.0);
    build_release_bins(&["teleop-robot", "teleop-operator"]);
    let port = free_port();
    let mut robot = spawn_robot(port, seconds);
    let robot_lines = lines(robot.0.stdout.take().unwrap());
    let mut op = spawn_operator(port, seconds);
    let op_lines = lines(op.0.stdout.take().unwrap());
    let t0 = Instant::now();
    // One SCHED_FIFO-1 thread per CPU, waking every 1 ms: how long each CPU could not run a
    // real-time thread (see teleop_common::cpu_probe), to set beside the stops.
    let probe = CpuProbe::start(t0, Duration::from_millis(1)).expect("cpu probe");
    let watched = watch_until_operator_exits(&mut op, robot.0.id(), seconds, t0);
    let deadline = Instant::now() + Duration::from_secs(30);
    while robot.0.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "robot did not finish");
        std::thread::sleep(Duration::from_millis(100));
    }
    let soak = Soak {
        seconds,
        t0,
        probed: probe.stop(),
        robot_all: robot_lines.try_iter().collect(),
        op_all: op_lines.try_iter().collect(),
        watched,
    };
    soak.report();
}

/// Starts the robot station listening on `port`, for the soak and 6 s more.
fn spawn_robot(port: u16, seconds: f64) -> Reaper {
    Reaper(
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
    )
}

/// Starts the operator station connecting to `port`, for the soak.
fn spawn_operator(port: u16, seconds: f64) -> Reaper {
    Reaper(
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
    )
}

/// What the bench saw while the operator ran.
struct Watched {
    /// When the operator's exit was seen.
    op_end: Instant,
    /// (time since the start [s], robot RSS, operator RSS [KiB]) every minute (at 10 s, then
    /// 60 s, 120 s ..., and one just before the end).
    rss: Vec<(f64, Option<u64>, Option<u64>)>,
    /// The host's steal time, every ~200 ms.
    steal: Vec<(Instant, Option<f64>)>,
}

/// Samples the host's steal time every 200 ms and both stations' RSS every minute until the
/// operator exits (asserting it succeeds within the soak and a minute).
fn watch_until_operator_exits(op: &mut Reaper, rpid: u32, seconds: f64, t0: Instant) -> Watched {
    let opid = op.0.id();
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
    Watched { op_end, rss, steal }
}

/// Everything the soak measured, for its report.
struct Soak {
    seconds: f64,
    t0: Instant,
    probed: Vec<ProbeResult>,
    robot_all: Vec<(Instant, serde_json::Value)>,
    op_all: Vec<(Instant, serde_json::Value)>,
    watched: Watched,
}

impl Soak {
    /// Prints every figure.
    fn report(&self) {
        let rs = self
            .robot_all
            .iter()
            .rev()
            .find_map(|(_, l)| robot_summary(l))
            .expect("robot summary line");
        let os = self
            .op_all
            .iter()
            .rev()
            .find_map(|(_, l)| operator_summary(l))
            .expect("operator summary line");
        let armed = self
            .robot_all
            .iter()
            .find(|(_, l)| is_safety_to(l, SafetyState::Armed))
            .map(|(t, _)| *t);
        let unplanned = self.unplanned_stops(armed);
        let link_changes = self.link_changes(armed);
        println!(
            "soak: {} s on loopback, tuner on, pressure-drop scenario, sine intent",
            self.seconds
        );
        self.print_robot_loop(&rs);
        self.print_host();
        println!(
            "robot link changes while armed: {} {link_changes:?}",
            link_changes.len()
        );
        print_operator(&os);
        let beside_stall = unplanned.iter().filter(|(_, h)| *h).count();
        println!(
            "unplanned stops: {} ({} beside CPUs unavailable to real-time threads for more than {} ms in all) {:?}",
            unplanned.len(),
            beside_stall,
            STALE_S * 1e3,
            unplanned.iter().map(|(l, _)| l).collect::<Vec<_>>()
        );
        self.print_rss();
    }

    /// The robot's stops while armed and before the operator's exit, but its farewell: each
    /// stop's line, and whether CPUs were unavailable to real-time threads for longer than
    /// [`STALE_S`] in all just before it.
    fn unplanned_stops(&self, armed: Option<Instant>) -> Vec<(String, bool)> {
        let op_end = self.watched.op_end;
        self.robot_all
            .iter()
            .filter_map(|(t, l)| Some((t, safety(l)?)))
            .filter(|(t, l)| {
                // The operator's last command releases the deadman as it ends: that
                // OperatorStop, within a second of the operator's exit, is planned.
                let farewell = l.reason == SafetyReason::OperatorStop
                    && op_end.saturating_duration_since(**t) < Duration::from_secs(1);
                l.to == SafetyState::Stopping
                    && **t < op_end
                    && armed.is_some_and(|a| **t > a)
                    && !farewell
            })
            .map(|(t, l)| self.stop_line(*t, &l))
            .collect()
    }

    /// One unplanned stop's line (the command's age, the host's steal, the CPUs' availability
    /// before it) and whether the CPUs explain it.
    fn stop_line(&self, t: Instant, l: &SafetyEvent) -> (String, bool) {
        let lateness: Vec<&CpuLateness> = self.probed.iter().map(|p| &p.lateness).collect();
        // The stale command's whole age, and 200 ms more, before the line arrived.
        let to_s = t.duration_since(self.t0).as_secs_f64();
        let from_s = to_s - l.command_age_ms.unwrap_or(0.0) * 1e-3 - 0.2;
        let worst: Vec<(usize, f64)> = self
            .probed
            .iter()
            .map(|p| (p.lateness.cpu, p.lateness.worst_overlapping(from_s, to_s)))
            .collect();
        let union_s = unavailable_union_s(&lateness, from_s, to_s);
        let host_stalled = union_s > STALE_S;
        let unavailable: Vec<String> = worst
            .iter()
            .map(|&(cpu, w)| format!("cpu{cpu} {:.1} ms", w * 1e3))
            .collect();
        let line = format!(
            "t={} s reason={:?} command age {:?} ms (I/O clock), {:?} ms (watchdog, loop running time); \
             host steal in the second before: {} ms; longest a CPU could not run a real-time \
             thread in the command's age + 200 ms before: {} (at least one CPU unavailable: \
             {:.1} ms of it)",
            l.t_s,
            l.reason,
            l.command_age_ms,
            l.watchdog_age_ms,
            steal_before_ms(&self.watched.steal, t).map_or("unknown".into(), |v| format!("{v:.0}")),
            unavailable.join(", "),
            union_s * 1e3
        );
        (line, host_stalled)
    }

    /// The robot's link-state changes while armed (Degraded puts it under its speed limit,
    /// Lost stops it): what the stalls did to the monitor. Each with its time since the start
    /// and before the operator's exit was seen (the bench polls it every 200 ms; the link goes
    /// Lost after the operator's last command, its farewell).
    fn link_changes(&self, armed: Option<Instant>) -> Vec<String> {
        let op_end = self.watched.op_end;
        self.robot_all
            .iter()
            .filter_map(|(t, l)| match robot_event(l)? {
                RobotEvent::Link(e) => Some((t, e)),
                _ => None,
            })
            .filter(|(t, _)| **t < op_end && armed.is_some_and(|a| **t > a))
            .map(|(t, l)| {
                format!(
                    "{:?} at {:.3} s ({:.3} s before the operator's exit was seen)",
                    l.state,
                    t.duration_since(self.t0).as_secs_f64(),
                    op_end.duration_since(*t).as_secs_f64()
                )
            })
            .collect()
    }

    /// The robot loop's figures from its summary.
    fn print_robot_loop(&self, rs: &RobotSummary) {
        let lp = &rs.loop_;
        println!(
            "robot loop: {} ticks, overruns {}, lateness p50 {} us p99 {} us max {} us, stalls {} (longest {} ms), SCHED_FIFO {}; publisher stalls {:?} (longest {:?} ms); tuner searches {:?}",
            lp.ticks,
            lp.overruns,
            lp.late_p50_us,
            lp.late_p99_us,
            lp.late_max_us,
            lp.stalls,
            lp.longest_stall_ms,
            lp.realtime,
            rs.io_stalls,
            rs.io_longest_stall_ms,
            rs.searches
        );
    }

    /// The host's steal over the run and each CPU's availability to real-time threads.
    fn print_host(&self) {
        let steal = &self.watched.steal;
        let run_steal = match (
            steal.first().and_then(|x| x.1),
            steal.last().and_then(|x| x.1),
        ) {
            (Some(a), Some(b)) => format!("{:.2} s of CPU time over the run", b - a),
            _ => "not reported by this kernel".into(),
        };
        println!("host steal (CPU time the hypervisor took from this VM, all vCPUs): {run_steal}");
        for p in &self.probed {
            let c = &p.lateness;
            println!(
                "cpu{} availability (probe: SCHED_FIFO 1 {}, pinned {}, 1 ms grid): {} wake-ups, late p50 {} us p99 {} us p99.9 {} us max {:.1} ms; late > 5 ms {}, > 20 ms {}",
                c.cpu,
                p.realtime,
                p.pinned,
                c.wakeups(),
                c.quantile_us(0.5),
                c.quantile_us(0.99),
                c.quantile_us(0.999),
                c.max_late_s() * 1e3,
                c.count_later_than(0.005),
                c.count_later_than(0.020)
            );
        }
    }

    /// Both stations' RSS samples and their growth from the first to the last.
    fn print_rss(&self) {
        let rss = &self.watched.rss;
        for (t, r, o) in rss {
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
}

/// The operator's RTT and its publisher's and loop's figures, from its summary.
fn print_operator(os: &OperatorSummary) {
    println!(
        "RTT (operator, network): p50 {:?} us, p99 {:?} us, p99.9 {:?} us; loss {:?} ({:?} lost of {:?})",
        os.rtt_p50_us, os.rtt_p99_us, os.rtt_p999_us, os.loss_frac, os.lost, os.received
    );
    println!(
        "operator: commands sent {}, superseded {} (the publisher fell behind), publish errors {}; loop overruns {}, longest late {} ms",
        os.commands_sent,
        os.commands_superseded,
        os.publish_errors,
        os.loop_overruns,
        os.loop_longest_late_ms
    );
}
