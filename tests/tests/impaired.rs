//! End-to-end tests of the two stations through the user-space impairment proxy: injected
//! delay shows in the RTT, a blackout longer than `stale_ms` stops the robot, 5 % datagram
//! loss on UDP never moves it unexpectedly. The operator connects to the proxy, the proxy
//! forwards to the robot's listen port. Measured figures are printed with `eprintln!` (run
//! with `--nocapture` to see them).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::net::SocketAddr;
use std::time::Duration;

use serde_json::Value;
use teleop_common::schema::operator::OperatorSummary;
use teleop_common::schema::robot::{LinkEvent, SafetyEvent};
use teleop_tests::harness::{
    ARM_TIMEOUT, LinkState, RobotEvent, SafetyReason, SafetyState, Station, exclusive, free_port,
    free_udp_port, is_any_link, is_link, is_safety_to, operator_summary, robot_event, robot_status,
    robot_summary, safety, stop_figures,
};
use teleop_tests::impair::{self, Impairment, Protocol, ProxyConfig, ProxyHandle};
use tokio::runtime::Runtime;

/// Any single state change expected "soon".
const STEP: Duration = Duration::from_secs(3);
/// Allowed error of the RTT median on top of the loopback base [ms].
const RTT_TOLERANCE_MS: f64 = 2.0;

fn runtime() -> Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn loopback(port: u16) -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], port))
}

fn proxy(rt: &Runtime, upstream: u16, impairment: Impairment, protocol: Protocol) -> ProxyHandle {
    rt.block_on(impair::start(ProxyConfig {
        listen: loopback(0),
        upstream: loopback(upstream),
        impairment,
        blackouts: Vec::new(),
        protocol,
    }))
    .unwrap()
}

/// The robot's link event on this line, if it is one.
fn robot_link(v: &Value) -> Option<LinkEvent> {
    match robot_event(v)? {
        RobotEvent::Link(l) => Some(l),
        _ => None,
    }
}

/// A safety transition as `from->to(reason)`.
fn transition(s: &SafetyEvent) -> String {
    format!("{:?}->{:?}({:?})", s.from, s.to, s.reason)
}

fn delay(delay_ms: f64) -> Impairment {
    Impairment {
        delay_ms,
        ..Impairment::default()
    }
}

/// Fresh robot + sine operator through a TCP proxy with `delay_ms` one way, 6 s; returns
/// the operator summary.
fn delayed_run(rt: &Runtime, delay_ms: f64) -> OperatorSummary {
    let name = format!("injected_delay_{delay_ms:.0}ms");
    let port = free_port();
    let robot = Station::robot(
        &format!("{name}-robot"),
        &name,
        &format!("tcp/127.0.0.1:{port}"),
        &[],
    )
    .unwrap();
    robot.wait_for(STEP, is_any_link).unwrap();
    let px = proxy(rt, port, delay(delay_ms), Protocol::Tcp);
    let mut op = Station::operator(
        &format!("{name}-operator"),
        &name,
        &format!("tcp/{}", px.local_addr()),
        &["--intent", "sine", "--duration-s", "6"],
    )
    .unwrap();
    op.wait_exit(Duration::from_secs(25)).unwrap();
    let sum = op.wait_typed(STEP, operator_summary).unwrap();
    // The counters once the proxy's threads have ended: final.
    let stats = rt.block_on(px.shutdown());
    let safety: Vec<String> = robot
        .all_lines()
        .iter()
        .filter_map(safety)
        .map(|s| transition(&s))
        .collect();
    eprintln!(
        "FIGURES {name}: operator rtt p50={:?} us p99={:?} us p99.9={:?} us total_p50={:?} us \
         received={:?} link={:?}; robot safety {safety:?}; proxy c2u {} B, u2c {} B",
        sum.rtt_p50_us,
        sum.rtt_p99_us,
        sum.rtt_p999_us,
        sum.rtt_total_p50_us,
        sum.received,
        sum.link,
        stats.client_to_upstream.bytes_forwarded,
        stats.upstream_to_client.bytes_forwarded,
    );
    sum
}

#[test]
fn injected_delay_shows_in_rtt() {
    let _g = exclusive();
    let rt = runtime();
    let base_ms = delayed_run(&rt, 0.0).rtt_p50_us.unwrap() / 1e3;
    assert!(base_ms > 0.0, "no RTT measured at delay 0");
    let mut rows = Vec::new();
    for d in [10.0, 50.0, 100.0] {
        let p50_ms = delayed_run(&rt, d).rtt_p50_us.unwrap() / 1e3;
        rows.push((d, p50_ms));
    }
    for (d, p50_ms) in &rows {
        eprintln!(
            "FIGURES injected_delay: one-way {d} ms -> rtt p50 {p50_ms:.3} ms \
             (expected {:.0} ms, error {:+.3} ms, base {base_ms:.3} ms)",
            2.0 * d,
            p50_ms - 2.0 * d
        );
    }
    for (d, p50_ms) in rows {
        assert!(
            (p50_ms - 2.0 * d).abs() <= RTT_TOLERANCE_MS + base_ms,
            "one-way {d} ms: rtt p50 {p50_ms} ms not within {RTT_TOLERANCE_MS} + {base_ms} ms of {}",
            2.0 * d
        );
    }
}

#[test]
fn blackout_longer_than_stale_triggers_safe_stop() {
    let _g = exclusive();
    let rt = runtime();
    let name = "blackout_longer_than_stale";
    let port = free_port();
    let robot = Station::robot(
        &format!("{name}-robot"),
        name,
        &format!("tcp/127.0.0.1:{port}"),
        &[],
    )
    .unwrap();
    robot.wait_for(STEP, is_any_link).unwrap();
    let px = proxy(&rt, port, Impairment::default(), Protocol::Tcp);
    let op = Station::operator(
        &format!("{name}-operator"),
        name,
        &format!("tcp/{}", px.local_addr()),
        &["--intent", "sine"],
    )
    .unwrap();
    robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    // Moving: two status lines while Armed.
    for _ in 0..2 {
        robot
            .wait_for(STEP, |v| {
                robot_status(v).is_some_and(|s| s.safety == SafetyState::Armed)
            })
            .unwrap();
    }
    let pre: Vec<Value> = robot
        .all_lines()
        .into_iter()
        .filter(|v| is_safety_to(v, SafetyState::Stopping))
        .collect();
    assert!(pre.is_empty(), "stopped before the blackout: {pre:?}");
    px.blackout_now(0.1);
    let stopping = robot.wait_typed(STEP, safety).unwrap();
    let holding = robot.wait_typed(STEP, safety).unwrap();
    let stop = robot.wait_typed(STEP, stop_figures).unwrap();
    eprintln!(
        "FIGURES {name}: 100 ms blackout -> {:?} reason={:?} command_age_ms={:?}; then {:?} ; stop figures {stop:?}",
        stopping.to, stopping.reason, stopping.command_age_ms, holding.to,
    );
    assert!(stopping.to == SafetyState::Stopping, "{stopping:?}");
    assert_eq!(stopping.reason, SafetyReason::StaleCommand, "{stopping:?}");
    assert!(holding.to == SafetyState::Holding, "{holding:?}");
    // Latched after the link comes back (TCP: the held bytes are released after the blackout).
    robot
        .expect_none(Duration::from_millis(1500), "re-arm", |v| {
            is_safety_to(v, SafetyState::Armed)
        })
        .unwrap();
    drop(op);
    rt.block_on(px.shutdown());
}

#[test]
fn five_percent_loss_never_moves_the_robot_unexpectedly() {
    let _g = exclusive();
    let rt = runtime();
    let name = "five_percent_loss";
    let port = free_udp_port();
    let mut robot = Station::robot(
        &format!("{name}-robot"),
        name,
        &format!("udp/127.0.0.1:{port}"),
        &[],
    )
    .unwrap();
    robot.wait_for(STEP, is_any_link).unwrap();
    let px = proxy(
        &rt,
        port,
        Impairment {
            loss_frac: 0.05,
            seed: 7,
            ..Impairment::default()
        },
        Protocol::Udp,
    );
    let mut op = Station::operator(
        &format!("{name}-operator"),
        name,
        &format!("udp/{}", px.local_addr()),
        &["--intent", "sine", "--duration-s", "8"],
    )
    .unwrap();
    robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    op.wait_exit(Duration::from_secs(25)).unwrap();
    let op_sum = op.wait_typed(STEP, operator_summary).unwrap();
    robot.terminate().unwrap();
    robot.wait_typed(STEP, robot_summary).unwrap();
    // The counters once the proxy's threads have ended: final.
    let stats = rt.block_on(px.shutdown());

    let lines = robot.all_lines();
    // Only what happened while the operator ran: up to the last robot status while Armed
    // or SpeedLimited (the operator leaving at the end stops the robot, as it should).
    let last_moving = lines
        .iter()
        .rposition(|v| {
            robot_status(v)
                .is_some_and(|s| matches!(s.safety, SafetyState::Armed | SafetyState::SpeedLimited))
        })
        .unwrap();
    let armed_at = lines
        .iter()
        .position(|v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    let window = &lines[armed_at..=last_moving];
    let lost: Vec<&Value> = window
        .iter()
        .filter(|v| is_link(v, LinkState::Lost))
        .collect();
    let link_changes: Vec<String> = window
        .iter()
        .filter_map(robot_link)
        .map(|l| format!("{:?}@{:.3}", l.state, l.t_s))
        .collect();
    let bad: Vec<&Value> = window
        .iter()
        .filter(|v| is_safety_to(v, SafetyState::Stopping) || is_safety_to(v, SafetyState::Faulted))
        .collect();
    let safety: Vec<String> = window
        .iter()
        .filter_map(safety)
        .map(|s| transition(&s))
        .collect();
    let losses: Vec<f64> = window
        .iter()
        .filter_map(robot_status)
        .map(|s| s.link.loss_frac)
        .collect();
    let last_status = robot_status(&lines[last_moving]).expect("found as a status line");
    let robot_loss = last_status.link.loss_frac;
    let lost_n = last_status.link.lost as f64;
    let received_n = last_status.link.received as f64;
    let cumulative = lost_n / (lost_n + received_n);
    eprintln!(
        "FIGURES {name}: robot status loss_frac over the run {losses:?}, last {robot_loss} \
         (cumulative {lost_n}/{} = {cumulative:.4}); link changes after arming {link_changes:?}; \
         safety {safety:?}; operator summary loss_frac={:?} rtt p50={:?} us p99={:?} us \
         tracking={:?}; proxy c2u received {} dropped {}, u2c received {} dropped {}",
        lost_n + received_n,
        op_sum.loss_frac,
        op_sum.rtt_p50_us,
        op_sum.rtt_p99_us,
        op_sum.tracking,
        stats.client_to_upstream.datagrams_received,
        stats.client_to_upstream.datagrams_dropped,
        stats.upstream_to_client.datagrams_received,
        stats.upstream_to_client.datagrams_dropped,
    );
    assert!(lost.is_empty(), "robot link went Lost: {link_changes:?}");
    assert!(bad.is_empty(), "unexpected stop or fault: {bad:?}");
    assert!(
        (0.02..=0.10).contains(&robot_loss),
        "robot loss_frac {robot_loss} not in [0.02, 0.10]"
    );
}
