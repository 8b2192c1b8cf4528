//! End-to-end tests of a stop request to either station on loopback: SIGTERM or SIGINT to
//! the robot while it is armed, moving and searching is a controlled stop (ShutdownStop to
//! standstill, the valve centred, the event), and the robot exits within the stop's time +
//! `[shutdown] exit_ms`; a second signal during the stop centres the valve at once; SIGTERM or
//! SIGINT to the operator sends its last command with the deadman released (the robot stops
//! for OperatorStop, not for a stale command), closes its recording and exits within
//! `exit_ms`. Measured figures are printed with `eprintln!` (`--nocapture`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use nix::sys::signal::Signal;
use serde_json::Value;
use teleop_common::telemetry::{read_recording, topics};
use teleop_tests::harness::{
    Station, event, exclusive, exit_bounds, free_port, is_safety_to, num, scratch_file, str_of,
};

/// Arming: link Healthy 500 ms + the simulated operator's deadman press + Zenoh set-up.
const ARM_TIMEOUT: Duration = Duration::from_secs(10);
/// The robot's status period in these tests [s] (written into its station file).
const STATUS_PERIOD_S: f64 = 0.05;
/// Standstill after a stop request: the same bound as after a lost link.
const STANDSTILL_MS: f64 = 200.0;
/// A speed the sine intent exceeds for most of its period [m/s]: "moving".
const MOVING_MPS: f64 = 0.05;

fn tcp(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A robot station file with fast status lines, and a tuner file whose search runs far longer
/// than any test (a natural BF-PSO run of 50 × 20 × 50 chemotactic steps, a budget to match):
/// a stop request always finds the search running.
fn long_search_files() -> (String, String) {
    let robot = scratch_file("robot-long-search.toml").unwrap();
    std::fs::write(
        &robot,
        format!("status_period_s = {STATUS_PERIOD_S}\n[tuner]\nbudget = 10000000\n"),
    )
    .unwrap();
    let tuner = scratch_file("tuner-long-search.toml").unwrap();
    std::fs::write(&tuner, "[bfpso]\nnc = 50\nnre = 20\nned = 50\n").unwrap();
    (robot.display().to_string(), tuner.display().to_string())
}

/// Starts the robot with the long search and a sine operator; returns both once the robot is
/// armed, its tuner is searching and the piston moves faster than [`MOVING_MPS`] (two status
/// lines apart).
fn armed_moving_searching(name: &str, robot_extra: &[&str]) -> (Station, Station) {
    let (robot_file, tuner_file) = long_search_files();
    let port = free_port();
    let mut args = vec!["--config", &robot_file, "--tuner", &tuner_file];
    args.extend_from_slice(robot_extra);
    let robot = Station::robot(&format!("{name}-robot"), name, &tcp(port), &args).unwrap();
    robot.wait_event(ARM_TIMEOUT, "link").unwrap();
    let op = Station::operator(
        &format!("{name}-operator"),
        name,
        &tcp(port),
        &["--intent", "sine"],
    )
    .unwrap();
    robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, "Armed"))
        .unwrap();
    let mut last: Option<(f64, f64)> = None;
    // The sine moves at least MOVING_MPS for most of its 2 s period; the search starts with
    // the first full window (2 s).
    robot
        .wait_for(Duration::from_secs(20), |v| {
            if event(v) != "status" || str_of(v, "safety") != "Armed" {
                return false;
            }
            let (Some(t), Some(x)) = (num(v, "/t_s"), num(v, "/x_m")) else {
                return false;
            };
            let prev = last.replace((t, x));
            let searching = v.pointer("/tuner/searching").and_then(Value::as_bool) == Some(true);
            prev.is_some_and(|(t0, x0)| t > t0 && ((x - x0) / (t - t0)).abs() > MOVING_MPS)
                && searching
        })
        .unwrap();
    (robot, op)
}

/// The robot's `shutdown` event and summary after it exited.
fn shutdown_lines(robot: &Station) -> (Value, Value) {
    let lines = robot.all_lines();
    let find = |name: &str| {
        lines
            .iter()
            .rev()
            .find(|v| event(v) == name)
            .cloned()
            .unwrap_or_else(|| panic!("no {name} line\n{}", robot.context()))
    };
    (find("shutdown"), find("summary"))
}

/// SIGTERM or SIGINT to an armed, moving, searching robot: a controlled stop, the valve
/// centred, the exit bounded.
fn robot_stop_request(name: &str, sig: Signal) {
    let _g = exclusive();
    let bounds = exit_bounds().unwrap();
    let (mut robot, mut op) = armed_moving_searching(name, &[]);
    let sent = robot.signal(sig).unwrap();
    let status = robot
        .wait_exit(robot.exit_bound() + Duration::from_secs(5))
        .unwrap();
    let exit_ms = sent.elapsed().as_secs_f64() * 1e3;
    assert!(status.success(), "{name}: exit status {status}");
    let lines = robot.all_lines();
    let stopping = lines
        .iter()
        .find(|v| is_safety_to(v, "Stopping"))
        .unwrap_or_else(|| panic!("no stop\n{}", robot.context()));
    assert_eq!(str_of(stopping, "reason"), "ShutdownStop", "{stopping}");
    assert_eq!(str_of(stopping, "from"), "Armed", "{stopping}");
    let holding = lines
        .iter()
        .find(|v| is_safety_to(v, "Holding"))
        .unwrap_or_else(|| panic!("no hold\n{}", robot.context()));
    assert_eq!(str_of(holding, "reason"), "ShutdownStop");
    let (sd, sum) = shutdown_lines(&robot);
    let f = &sd["figures"];
    assert_eq!(f["outcome"], "controlled", "{sd}");
    assert_eq!(
        f["cause"],
        if sig == Signal::SIGTERM {
            "sigterm"
        } else {
            "sigint"
        }
    );
    assert_eq!(sd["valve_centred"], true, "{sd}");
    assert_eq!(f["state_at_request"], "Armed");
    let v_mps = num(f, "/v_at_request_mps").unwrap();
    assert!(v_mps.abs() > MOVING_MPS * 0.5, "not moving: {sd}");
    let standstill_ms = num(f, "/standstill_ms").unwrap();
    let stop_ms = num(f, "/stop_ms").unwrap();
    assert!(
        standstill_ms <= STANDSTILL_MS,
        "standstill {standstill_ms} ms"
    );
    assert!(stop_ms <= bounds.robot_stop.as_secs_f64() * 1e3);
    // The search was running (the status said so) and the exit did not wait for it: it was
    // cancelled, or (at SCHED_IDLE on a busy machine it may get no CPU) left to the exit.
    let cancelled = num(&sum, "/searches_cancelled").unwrap_or(0.0) >= 1.0;
    let left_behind = sum["searches"].is_null();
    assert!(cancelled || left_behind, "{sum}");
    assert_eq!(sum["valve_centred"], true);
    let teardown_ms = num(&sum, "/teardown_ms").unwrap();
    eprintln!(
        "FIGURES {name}: {sig} at {:.1} mm/s -> standstill {standstill_ms:.0} ms, valve centred {stop_ms:.0} ms, \
         teardown {teardown_ms:.1} ms, exit {exit_ms:.0} ms after the signal; search {}",
        v_mps * 1e3,
        if cancelled {
            "cancelled"
        } else {
            "left to the exit"
        }
    );
    // The exit bound: the stop's time + exit_ms from the request.
    let bound_ms = stop_ms + bounds.robot_exit.as_secs_f64() * 1e3;
    assert!(
        exit_ms <= bound_ms,
        "{name}: exit {exit_ms:.0} ms after the signal, bound {bound_ms:.0} ms\n{}",
        robot.context()
    );
    // The operator sees the robot go; it still ends cleanly.
    op.terminate().unwrap();
}

#[test]
fn sigterm_to_an_armed_moving_searching_robot_is_a_controlled_stop() {
    robot_stop_request("shutdown_sigterm", Signal::SIGTERM);
}

#[test]
fn sigint_to_an_armed_moving_searching_robot_is_a_controlled_stop() {
    robot_stop_request("shutdown_sigint", Signal::SIGINT);
}

#[test]
fn a_second_signal_during_the_stop_centres_the_valve_at_once() {
    let _g = exclusive();
    let name = "shutdown_twice";
    let (mut robot, mut op) = armed_moving_searching(name, &[]);
    let sent = robot.signal(Signal::SIGTERM).unwrap();
    // The second request comes during the stop (about 200 ms long): wait for the stop to
    // have begun, then signal again.
    robot
        .wait_for(Duration::from_secs(2), |v| is_safety_to(v, "Stopping"))
        .unwrap();
    robot.signal(Signal::SIGTERM).unwrap();
    let status = robot
        .wait_exit(robot.exit_bound() + Duration::from_secs(5))
        .unwrap();
    let exit_ms = sent.elapsed().as_secs_f64() * 1e3;
    assert!(status.success());
    let (sd, _) = shutdown_lines(&robot);
    let f = &sd["figures"];
    eprintln!(
        "FIGURES {name}: valve centred after {} ms, exit {exit_ms:.0} ms",
        f["stop_ms"]
    );
    assert_eq!(f["requests"], 2, "{sd}");
    assert_eq!(f["outcome"], "forced", "{sd}");
    assert_eq!(sd["valve_centred"], true);
    op.terminate().unwrap();
}

/// SIGTERM or SIGINT to the operator while the robot is armed and moving.
fn operator_stop_request(name: &str, sig: Signal) {
    let _g = exclusive();
    let bounds = exit_bounds().unwrap();
    let rec = scratch_file("operator.mcap").unwrap();
    let rec_arg = rec.display().to_string();
    let port = free_port();
    let mut robot =
        Station::robot(&format!("{name}-robot"), name, &tcp(port), &["--no-tuner"]).unwrap();
    robot.wait_event(ARM_TIMEOUT, "link").unwrap();
    let mut op = Station::operator(
        &format!("{name}-operator"),
        name,
        &tcp(port),
        &["--intent", "sine", "--record", &rec_arg],
    )
    .unwrap();
    robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, "Armed"))
        .unwrap();
    // Into the sine (it starts after the intent's first second).
    robot
        .wait_for(Duration::from_secs(10), |v| {
            event(v) == "status" && num(v, "/t_s").is_some_and(|t| t > 3.0)
        })
        .unwrap();
    let sent = op.signal(sig).unwrap();
    let status = op
        .wait_exit(op.exit_bound() + Duration::from_secs(5))
        .unwrap();
    let exit_ms = sent.elapsed().as_secs_f64() * 1e3;
    assert!(status.success(), "{name}: {status}");
    // Its summary line, and the robot stopped because the operator let go.
    op.all_lines()
        .iter()
        .find(|v| event(v) == "summary")
        .unwrap_or_else(|| panic!("no summary\n{}", op.context()));
    let stop = robot
        .wait_for(Duration::from_secs(2), |v| is_safety_to(v, "Stopping"))
        .unwrap();
    assert_eq!(str_of(&stop, "reason"), "OperatorStop", "{stop}");
    let figures = robot.wait_event(Duration::from_secs(2), "stop").unwrap();
    let standstill_ms = num(&figures, "/figures/standstill_ms").unwrap();
    // The recording is finished (footer written), its last command releases the deadman.
    let r = read_recording(&rec).unwrap();
    assert!(!r.info.truncated, "operator recording not finished");
    let last_cmd = r
        .messages
        .iter()
        .rev()
        .find(|m| m.topic == topics::OPERATOR_CMD)
        .unwrap();
    let deadman = find_key(&last_cmd.value, "deadman");
    assert_eq!(deadman, Some(&Value::Bool(false)), "{}", last_cmd.value);
    eprintln!(
        "FIGURES {name}: {sig}: operator exit {exit_ms:.0} ms after the signal; robot OperatorStop, standstill {standstill_ms:.0} ms"
    );
    let bound_ms = bounds.operator_exit.as_secs_f64() * 1e3;
    assert!(
        exit_ms <= bound_ms,
        "{name}: exit {exit_ms:.0} ms after the signal, bound {bound_ms:.0} ms\n{}",
        op.context()
    );
    assert!(
        standstill_ms <= STANDSTILL_MS,
        "standstill {standstill_ms} ms"
    );
    robot.terminate().unwrap();
}

/// The first value of `key` anywhere in `v`.
fn find_key<'a>(v: &'a Value, key: &str) -> Option<&'a Value> {
    match v {
        Value::Object(m) => m
            .get(key)
            .or_else(|| m.values().find_map(|x| find_key(x, key))),
        Value::Array(a) => a.iter().find_map(|x| find_key(x, key)),
        _ => None,
    }
}

#[test]
fn sigterm_to_the_operator_releases_the_deadman_and_exits_in_bound() {
    operator_stop_request("shutdown_op_sigterm", Signal::SIGTERM);
}

#[test]
fn sigint_to_the_operator_releases_the_deadman_and_exits_in_bound() {
    operator_stop_request("shutdown_op_sigint", Signal::SIGINT);
}
