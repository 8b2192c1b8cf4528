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
use teleop_common::msg::Command;
use teleop_common::schema::ShutdownOutcome;
use teleop_common::schema::robot::RobotSummary;
use teleop_common::shutdown::StopCause;
use teleop_common::telemetry::{read_recording, topics};
use teleop_tests::harness::{
    ARM_TIMEOUT, SafetyReason, SafetyState, ShutdownFigures, Station, armed_pair, exclusive,
    exit_bounds, free_port, is_any_link, is_safety_to, operator_summary, robot_status,
    robot_summary, safety, scratch_file, shutdown, stop_figures,
};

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
    let mut args = vec!["--config", &robot_file, "--tuner", &tuner_file];
    args.extend_from_slice(robot_extra);
    let (robot, op) = armed_pair(name, free_port(), &args, &["--intent", "sine"]).unwrap();
    let mut last: Option<(f64, f64)> = None;
    // The sine moves at least MOVING_MPS for most of its 2 s period; the search starts with
    // the first full window (2 s).
    robot
        .wait_for(Duration::from_secs(20), |v| {
            let Some(s) = robot_status(v) else {
                return false;
            };
            if s.safety != SafetyState::Armed {
                return false;
            }
            // A position that was not finite is written as null and read back as NaN.
            let (t, x) = (s.t_s, s.x_m);
            if x.is_nan() {
                return false;
            }
            let prev = last.replace((t, x));
            let searching = s.tuner.is_some_and(|a| a.searching);
            prev.is_some_and(|(t0, x0)| t > t0 && ((x - x0) / (t - t0)).abs() > MOVING_MPS)
                && searching
        })
        .unwrap();
    (robot, op)
}

/// The robot's `shutdown` event (its figures and whether the valve was centred) and summary
/// after it exited.
fn shutdown_lines(robot: &Station) -> ((ShutdownFigures, bool), RobotSummary) {
    let sd = robot
        .last_typed(shutdown)
        .unwrap_or_else(|| panic!("no shutdown line\n{}", robot.context()));
    let sum = robot
        .last_typed(robot_summary)
        .unwrap_or_else(|| panic!("no summary line\n{}", robot.context()));
    (sd, sum)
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
        .filter_map(safety)
        .find(|s| s.to == SafetyState::Stopping)
        .unwrap_or_else(|| panic!("no stop\n{}", robot.context()));
    assert_eq!(stopping.reason, SafetyReason::ShutdownStop, "{stopping:?}");
    assert_eq!(stopping.from, SafetyState::Armed, "{stopping:?}");
    let holding = lines
        .iter()
        .filter_map(safety)
        .find(|s| s.to == SafetyState::Holding)
        .unwrap_or_else(|| panic!("no hold\n{}", robot.context()));
    assert_eq!(holding.reason, SafetyReason::ShutdownStop);
    let (sd, sum) = shutdown_lines(&robot);
    let (f, valve_centred) = sd;
    assert_eq!(f.outcome, ShutdownOutcome::Controlled, "{sd:?}");
    assert_eq!(
        f.cause,
        if sig == Signal::SIGTERM {
            StopCause::Sigterm
        } else {
            StopCause::Sigint
        }
    );
    assert!(valve_centred, "{sd:?}");
    assert_eq!(f.state_at_request, SafetyState::Armed);
    let v_mps = f.v_at_request_mps;
    assert!(!v_mps.is_nan(), "no velocity at the request: {sd:?}");
    assert!(v_mps.abs() > MOVING_MPS * 0.5, "not moving: {sd:?}");
    let standstill_ms = f.standstill_ms.unwrap();
    let stop_ms = f.stop_ms;
    assert!(
        standstill_ms <= STANDSTILL_MS,
        "standstill {standstill_ms} ms"
    );
    assert!(stop_ms <= bounds.robot_stop.as_secs_f64() * 1e3);
    // The search was running (the status said so) and the exit did not wait for it: it was
    // cancelled, or (at SCHED_IDLE on a busy machine it may get no CPU) left to the exit.
    let cancelled = sum.searches_cancelled.unwrap_or(0) >= 1;
    let left_behind = sum.searches.is_none();
    assert!(cancelled || left_behind, "{sum:?}");
    // Every window that ended is judged or skipped with a reason.
    let w = sum
        .windows
        .unwrap_or_else(|| panic!("no window counts: {sum:?}"));
    assert_eq!(
        w.finished,
        w.judged + w.skipped_searching + w.skipped_blend + w.skipped_not_tracking,
        "{w:?}"
    );
    assert!(
        w.judged_moving <= w.moving && w.moving <= w.finished,
        "{w:?}"
    );
    // The loop's lateness split by the search's flag covers every wake-up, and the search
    // was running at some of them (the status said so before the signal).
    let split = sum
        .loop_
        .by_search
        .unwrap_or_else(|| panic!("no lateness split with the tuner on: {sum:?}"));
    assert_eq!(
        split.searching.ticks + split.idle.ticks,
        sum.loop_.ticks,
        "{split:?} {:?}",
        sum.loop_
    );
    assert!(split.searching.ticks > 0, "{split:?}");
    assert!(sum.valve_centred);
    let teardown_ms = sum.teardown_ms;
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
        .wait_for(Duration::from_secs(2), |v| {
            is_safety_to(v, SafetyState::Stopping)
        })
        .unwrap();
    robot.signal(Signal::SIGTERM).unwrap();
    let status = robot
        .wait_exit(robot.exit_bound() + Duration::from_secs(5))
        .unwrap();
    let exit_ms = sent.elapsed().as_secs_f64() * 1e3;
    assert!(status.success());
    let (sd, _) = shutdown_lines(&robot);
    let (f, valve_centred) = sd;
    eprintln!(
        "FIGURES {name}: valve centred after {:.1} ms, exit {exit_ms:.0} ms",
        f.stop_ms
    );
    assert_eq!(f.requests, 2, "{sd:?}");
    assert_eq!(f.outcome, ShutdownOutcome::Forced, "{sd:?}");
    assert!(valve_centred);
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
    robot.wait_for(ARM_TIMEOUT, is_any_link).unwrap();
    let mut op = Station::operator(
        &format!("{name}-operator"),
        name,
        &tcp(port),
        &["--intent", "sine", "--record", &rec_arg],
    )
    .unwrap();
    robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    // Into the sine (it starts after the intent's first second).
    robot
        .wait_for(Duration::from_secs(10), |v| {
            robot_status(v).is_some_and(|s| s.t_s > 3.0)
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
        .find_map(operator_summary)
        .unwrap_or_else(|| panic!("no summary\n{}", op.context()));
    let stop = robot
        .wait_typed(Duration::from_secs(2), |v| {
            safety(v).filter(|s| s.to == SafetyState::Stopping)
        })
        .unwrap();
    assert_eq!(stop.reason, SafetyReason::OperatorStop, "{stop:?}");
    let figures = robot
        .wait_typed(Duration::from_secs(2), stop_figures)
        .unwrap();
    let standstill_ms = figures.standstill_ms;
    assert!(!standstill_ms.is_nan(), "no standstill figure: {figures:?}");
    // The recording is finished (footer written), its last command releases the deadman.
    let r = read_recording(&rec).unwrap();
    assert!(!r.info.truncated, "operator recording not finished");
    let last_cmd = r
        .messages
        .iter()
        .rev()
        .find(|m| m.topic == topics::OPERATOR_CMD)
        .unwrap();
    let cmd: Command = serde_json::from_value(last_cmd.value.clone())
        .unwrap_or_else(|e| panic!("not a command ({e}): {}", last_cmd.value));
    assert!(!cmd.deadman, "{}", last_cmd.value);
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

#[test]
fn sigterm_to_the_operator_releases_the_deadman_and_exits_in_bound() {
    operator_stop_request("shutdown_op_sigterm", Signal::SIGTERM);
}

#[test]
fn sigint_to_the_operator_releases_the_deadman_and_exits_in_bound() {
    operator_stop_request("shutdown_op_sigint", Signal::SIGINT);
}
