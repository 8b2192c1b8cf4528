//! End-to-end tests of the two stations on loopback: tracking and RTT,
//! `kill -9` of either side, restarts. Every test uses its own rig name and free port,
//! every wait is bounded, and the children are killed and reaped on any failure.
//! Measured figures are printed with `eprintln!` (run with `--nocapture` to see them).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::{Duration, Instant};

use serde_json::Value;
use teleop_common::schema::operator::OperatorSummary;
use teleop_common::schema::robot::{AuthorityEvent, RobotSummary, SafetyEvent};
use teleop_tests::harness::{
    ARM_TIMEOUT, LinkState, OperatorEvent, RobotEvent, SafetyReason, SafetyState, Station,
    armed_pair, exclusive, free_port, is_any_link, is_link, is_safety_to, operator_event,
    operator_status, operator_summary, robot_event, robot_safety, robot_status, robot_summary,
    safety, stop_figures,
};

/// Robot `stale_ms` (default).
const STALE_MS: f64 = 20.0;
/// One loop tick.
const TICK_MS: f64 = 1.0;
/// Scheduling slack allowed on top of `stale_ms + 1 tick` for the detection time.
const DETECT_SLACK_MS: f64 = 5.0;
/// Any single state change expected "soon".
const STEP: Duration = Duration::from_secs(3);

fn tcp(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// Robot status lines in state `state`, counted until `n` have arrived.
fn wait_status_n(st: &Station, n: usize, state: SafetyState) -> Result<(), String> {
    for _ in 0..n {
        st.wait_for(STEP, |v| robot_status(v).is_some_and(|s| s.safety == state))?;
    }
    Ok(())
}

/// Is this a stopped (or stopping, or faulted) state?
fn is_stop(s: SafetyState) -> bool {
    matches!(
        s,
        SafetyState::Stopping | SafetyState::Holding | SafetyState::Faulted
    )
}

/// Any robot safety transition out of Armed/SpeedLimited among `lines`.
fn stops_in(lines: &[Value]) -> Vec<SafetyEvent> {
    lines
        .iter()
        .filter_map(safety)
        .filter(|s| is_stop(s.to))
        .collect()
}

/// The robot's command authority event on this line, if it is one.
fn authority(v: &Value) -> Option<AuthorityEvent> {
    match robot_event(v)? {
        RobotEvent::Authority(a) => Some(a),
        _ => None,
    }
}

/// One robot + sine operator run of `secs` seconds; returns (operator summary, robot summary).
/// A stop during the run fails the test, except once when a station's own 1 kHz loop was
/// not scheduled for longer than stale_ms (the robot's loop late by more than 20 ms, or the
/// operator's loop skipping 20 ticks or more): a virtual machine's host can deschedule a
/// vCPU for longer than that, which no priority inside the guest prevents. The run is then
/// repeated, and a second stop fails.
fn sine_run(name: &str, robot_extra: &[&str], secs: u32) -> (OperatorSummary, RobotSummary) {
    match sine_run_once(name, robot_extra, secs) {
        Ok(sums) => sums,
        Err(why) => {
            eprintln!("{name}: {why}\nrepeating the run once");
            sine_run_once(name, robot_extra, secs).unwrap_or_else(|e| panic!("{name}: again: {e}"))
        }
    }
}

fn sine_run_once(
    name: &str,
    robot_extra: &[&str],
    secs: u32,
) -> Result<(OperatorSummary, RobotSummary), String> {
    let dur = secs.to_string();
    let (robot, mut op) = armed_pair(
        name,
        free_port(),
        robot_extra,
        &["--intent", "sine", "--duration-s", &dur],
    )
    .unwrap();
    op.wait_exit(Duration::from_secs(u64::from(secs) + 15))
        .unwrap();
    let op_sum = op.wait_typed(STEP, operator_summary).unwrap();
    let mut robot = robot;
    robot.terminate().unwrap();
    let robot_sum = robot.wait_typed(STEP, robot_summary).unwrap();
    // The robot stops when the operator leaves at the end; a stop while the operator ran
    // shows in the robot state the operator echoes.
    let stops: Vec<_> = op
        .all_lines()
        .iter()
        .filter_map(robot_safety)
        .filter(|r| {
            is_stop(r.state)
                // The operator's last command releases the deadman: that stop is planned.
                && r.reason != SafetyReason::OperatorStop
        })
        .collect();
    if !stops.is_empty() {
        let msg = format!(
            "{name}: the robot stopped during the sine run: {stops:?}\n{}\n{}",
            op.context(),
            robot.context()
        );
        let robot_late_us = robot_sum.loop_.late_max_us as f64;
        let op_commands = (op_sum.commands_sent + op_sum.commands_superseded) as f64;
        let op_skipped_ticks = f64::from(secs) * 1000.0 + 1.0 - op_commands;
        if robot_late_us > 20_000.0 || op_skipped_ticks >= 20.0 {
            return Err(format!(
                "{msg}\nplatform: the robot's loop was late by up to {robot_late_us} µs and the operator's skipped {op_skipped_ticks} ticks"
            ));
        }
        panic!("{msg}");
    }
    Ok((op_sum, robot_sum))
}

fn check_sine(name: &str, op_sum: &OperatorSummary, robot_sum: &RobotSummary) {
    let samples = op_sum.tracking.samples as f64;
    let rms = op_sum.tracking.rms_m.unwrap_or(f64::NAN);
    let max_abs = op_sum.tracking.max_abs_m;
    let p50 = op_sum.rtt_p50_us.unwrap_or(f64::NAN);
    let p99 = op_sum.rtt_p99_us.unwrap_or(f64::NAN);
    let p999 = op_sum.rtt_p999_us.unwrap_or(f64::NAN);
    let total_p50 = op_sum.rtt_total_p50_us.map_or(f64::NAN, |t| t as f64);
    let ticks = robot_sum.loop_.ticks as f64;
    let overruns = robot_sum.loop_.overruns as f64;
    let late_p99 = robot_sum.loop_.late_p99_us;
    let late_max = robot_sum.loop_.late_max_us;
    let realtime = robot_sum.loop_.realtime;
    eprintln!(
        "FIGURES {name}: tracking samples={samples} rms={:.2} mm max_abs={:.2} mm; \
         operator rtt p50={p50} us p99={p99} us p99.9={p999} us total_p50={total_p50} us; \
         robot rtt p50={:?} us; loop ticks={ticks} overruns={overruns} ({:.2} %) \
         lateness p99={late_p99} us max={late_max} us realtime={realtime:?}",
        rms * 1e3,
        max_abs * 1e3,
        robot_sum.rtt_p50_us,
        100.0 * overruns / ticks.max(1.0),
    );
    assert!(
        samples > 3000.0,
        "{name}: tracking samples {samples} <= 3000"
    );
    assert!(
        max_abs < 0.12,
        "{name}: max tracking error {max_abs} m >= 0.12 m"
    );
    assert!(rms < 0.06, "{name}: rms tracking error {rms} m >= 0.06 m");
    assert!(
        p50 > 0.0 && p50 < 5000.0,
        "{name}: rtt_p50_us {p50} not in (0, 5000)"
    );
    assert!(ticks > 0.0, "{name}: no loop ticks");
    assert!(
        overruns < 0.05 * ticks,
        "{name}: {overruns} overruns of {ticks} ticks (>= 5 %)"
    );
}

#[test]
fn tracks_a_sine_and_reports_rtt() {
    let _g = exclusive();
    let (op, robot) = sine_run("tracks_a_sine_tuner", &[], 8);
    check_sine("tracks_a_sine_tuner", &op, &robot);
    let (op, robot) = sine_run("tracks_a_sine_notuner", &["--no-tuner"], 8);
    check_sine("tracks_a_sine_notuner", &op, &robot);
}

/// The operator starts first and presses the deadman before the robot exists: that press
/// cannot arm it (the robot counts an edge only after its link has been healthy). The
/// simulated operator, seeing the robot not armed, releases and presses again; the robot then
/// arms on that deliberate press, not on its own.
#[test]
fn a_lost_first_press_is_repeated_by_the_simulated_operator() {
    let _g = exclusive();
    let name = "a_lost_first_press_is_repeated";
    let port = free_port();
    let op = Station::operator(
        &format!("{name}-operator"),
        name,
        &tcp(port),
        &["--intent", "hold", "--deadman", "0.2"],
    )
    .unwrap();
    // The press at 0.2 s happens with no robot to see it: the operator reports the deadman
    // pressed before the robot starts.
    op.wait_for(STEP, |v| {
        operator_status(v).is_some_and(|s| s.deadman == Some(true))
    })
    .unwrap();
    let robot = Station::robot(&format!("{name}-robot"), name, &tcp(port), &[]).unwrap();
    let armed = robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    let armed_after_ms = robot.started.elapsed().as_secs_f64() * 1e3;
    let robot_started_s = robot.started.duration_since(op.started).as_secs_f64();
    let log = op.stderr_text();
    let retries = log.matches("pressing again").count();
    assert!(
        retries >= 1,
        "armed without a second press ({armed}):\n{}",
        op.context()
    );
    eprintln!(
        "FIGURES {name}: robot started {robot_started_s:.2} s after the operator (its press at \
         0.2 s of its loop already reported); armed {armed_after_ms:.0} ms after its start, after {retries} re-press(es)"
    );
}

/// The robot process is frozen (SIGSTOP … SIGCONT) for 60 ms five times while armed, then for
/// 102 ms five times: the station's own stall is not the link's silence, so the robot must
/// not stop. 60 ms is past the loop's 20 ms command watchdog (before the command age
/// discounted the loop's stalls it usually stopped: on resuming, the loop ran before its I/O
/// thread had handed over the waiting commands); 102 ms is past the link monitor's 100 ms
/// Lost (before the monitor discounted the publisher thread's stalls, a poll on resuming
/// before the waiting commands were delivered made the link Lost, and the robot stopped for
/// it). A link that stays silent still stops it, as the kill -9 and blackout tests show.
#[test]
fn a_frozen_robot_process_does_not_stop_for_its_own_stall() {
    let _g = exclusive();
    let name = "a_frozen_robot_process";
    let extra: Vec<String> = std::env::var("TELEOP_FREEZE_ROBOT_ARGS")
        .map(|v| v.split_whitespace().map(str::to_owned).collect())
        .unwrap_or_default();
    let mut robot_args = vec!["--no-tuner"];
    robot_args.extend(extra.iter().map(String::as_str));
    let port = free_port();
    let mut robot =
        Station::robot(&format!("{name}-robot"), name, &tcp(port), &robot_args).unwrap();
    robot.wait_for(STEP, is_any_link).unwrap();
    let mut op = Station::operator(
        &format!("{name}-operator"),
        name,
        &tcp(port),
        &["--intent", "hold"],
    )
    .unwrap();
    robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    let armed_at = robot.all_lines().len();
    for freeze_ms in [60, 60, 60, 60, 60, 102, 102, 102, 102, 102] {
        robot.freeze(Duration::from_millis(freeze_ms)).unwrap();
        // One status line (1 Hz) between freezes: the robot is running again.
        robot.wait_for(STEP, |v| robot_status(v).is_some()).unwrap();
    }
    // What the robot said up to here is about the freezes; after it, the operator leaves (its
    // farewell stops the robot, and the robot, still running its own shutdown stop, may see
    // the link go Lost, as it should).
    let op_gone_at = robot.all_lines().len();
    op.terminate().unwrap();
    robot.terminate().unwrap();
    let sum = robot.wait_typed(STEP, robot_summary).unwrap();
    let stops: Vec<SafetyEvent> = robot
        .all_lines()
        .iter()
        .filter_map(safety)
        .filter(|s| s.to == SafetyState::Stopping && s.reason != SafetyReason::OperatorStop)
        .filter(|s| s.reason != SafetyReason::ShutdownStop)
        .collect();
    let lost: Vec<Value> = robot.all_lines()[armed_at..op_gone_at]
        .iter()
        .filter(|v| is_link(v, LinkState::Lost))
        .cloned()
        .collect();
    let stalls = sum.loop_.stalls as f64;
    let longest_ms = sum.loop_.longest_stall_ms;
    let io_stalls = sum.io_stalls.map_or(0.0, |n| n as f64);
    let io_longest_ms = sum.io_longest_stall_ms.unwrap_or(0.0);
    eprintln!(
        "FIGURES {name}: 5 freezes of 60 ms and 5 of 102 ms: loop stalls {stalls}, longest \
         {longest_ms:.1} ms; publisher stalls {io_stalls}, longest {io_longest_ms:.1} ms; robot link \
         Lost {} times, stops {}",
        lost.len(),
        stops.len()
    );
    assert!(
        stalls >= 10.0 && longest_ms >= 95.0 && io_stalls >= 10.0 && io_longest_ms >= 95.0,
        "the freezes did not show as stalls: {sum:?}"
    );
    assert!(
        lost.is_empty(),
        "the robot's monitor judged its own stall a lost link: {lost:?}\n{}",
        robot.context()
    );
    assert!(
        stops.is_empty(),
        "stopped for its own stall: {stops:?}\n{}",
        robot.context()
    );
}

#[test]
fn kill9_operator_puts_robot_in_safe_hold() {
    let _g = exclusive();
    let name = "kill9_operator_puts_robot_in_safe_hold";
    let (robot, mut op) = armed_pair(name, free_port(), &[], &["--intent", "sine"]).unwrap();
    // Moving: three robot status lines while Armed (the sine starts at 1.5 s).
    wait_status_n(&robot, 3, SafetyState::Armed).unwrap();
    let before = robot.all_lines().len();
    let pre = stops_in(&robot.all_lines());
    assert!(pre.is_empty(), "robot stopped before the kill: {pre:?}");
    let t_kill = op.kill9();
    let stopping = robot.wait_typed(STEP, safety).unwrap();
    let seen_s = t_kill.elapsed().as_secs_f64();
    assert!(
        stopping.to == SafetyState::Stopping,
        "first safety event after the kill is not to=Stopping: {stopping:?}"
    );
    let age = stopping.command_age_ms.unwrap();
    let reason = stopping.reason;
    let holding = robot.wait_typed(STEP, safety).unwrap();
    assert!(
        holding.to == SafetyState::Holding,
        "after Stopping expected to=Holding: {holding:?}\n{}",
        robot.context()
    );
    let stop = robot.wait_typed(STEP, stop_figures).unwrap();
    let past = stop.past_hold_m;
    assert!(!past.is_nan(), "no past_hold_m figure: {stop:?}");
    let standstill = stop.standstill_ms;
    let ramp_ms = (holding.t_s - stopping.t_s) * 1e3;
    eprintln!(
        "FIGURES {name}: reason={reason:?} command_age_ms={age:.3} (limit {:.0}) \
         from={:?} x_m={:?} setpoint_m={:?}; Stopping->Holding {ramp_ms:.0} ms; \
         stop figures {stop:?}; test saw Stopping {:.0} ms after SIGKILL; \
         lines between kill and Stopping: {}",
        STALE_MS + TICK_MS + DETECT_SLACK_MS,
        stopping.from,
        stopping.x_m,
        stopping.setpoint_m,
        seen_s * 1e3,
        robot.all_lines().len().saturating_sub(before),
    );
    assert!(
        matches!(
            reason,
            SafetyReason::StaleCommand | SafetyReason::LivelinessLost
        ),
        "unexpected stop reason {reason:?}"
    );
    assert!(
        age <= STALE_MS + TICK_MS + DETECT_SLACK_MS,
        "detection: command_age_ms {age} > stale_ms + 1 tick + {DETECT_SLACK_MS} ms slack"
    );
    assert!(past <= 0.002, "moved {past} m past the hold point (> 2 mm)");
    // The emulated rig runs in loop time, so the figure does not depend on the host's
    // scheduling (`robot/tests/stop_on_rig.rs` checks the same bound over a whole sine period).
    assert!(
        !standstill.is_nan(),
        "no standstill figure: the piston never stood still within 0.5 s"
    );
    let s = standstill;
    assert!(s <= 200.0, "standstill after {s} ms (> 200 ms)");
    // Latched: no re-arm while nothing is connected.
    robot
        .expect_none(Duration::from_millis(1500), "re-arm", |v| {
            is_safety_to(v, SafetyState::Armed)
        })
        .unwrap();
}

#[test]
fn kill9_robot_fades_operator_force_and_reports_lost() {
    let _g = exclusive();
    let name = "kill9_robot_fades_operator_force";
    let (mut robot, mut op) = armed_pair(
        name,
        free_port(),
        &["--scenario", "contact-slow"],
        &["--intent", "contact-slow"],
    )
    .unwrap();
    // In contact: an operator status at t >= 4 s with a rendered force.
    let contact = op
        .wait_typed(Duration::from_secs(15), |v| {
            operator_status(v).filter(|s| {
                s.t_s.is_some_and(|t| t >= 4.0) && s.force_n.is_some_and(|f| f.abs() > 0.5)
            })
        })
        .unwrap();
    let max_force_before = op
        .all_lines()
        .iter()
        .filter_map(operator_status)
        .filter_map(|s| s.force_n)
        .fold(0.0f64, |a, f| a.max(f.abs()));
    assert!(max_force_before > 0.0, "no force before the kill");
    let t_kill = robot.kill9();
    let lost = op
        .wait_typed(Duration::from_secs(2), |v| match operator_event(v)? {
            OperatorEvent::Link(l) if l.state == LinkState::Lost => Some(l),
            _ => None,
        })
        .unwrap();
    let lost_after = t_kill.elapsed();
    let faded = op
        .wait_typed(Duration::from_secs(2), operator_status)
        .unwrap();
    let faded_force = faded.force_n.unwrap_or(f64::NAN);
    op.terminate().unwrap();
    let sum = op.wait_typed(STEP, operator_summary).unwrap();
    eprintln!(
        "FIGURES {name}: force at contact status t={:?} s: {:?} N (robot force {:?} N); \
         max |force| before kill {max_force_before:.3} N; Lost seen {:.0} ms after SIGKILL \
         (force_n at Lost {:?}); next status force_n={faded_force} status={:?} robot={:?}; \
         summary max_force_n={:?} force_n={:?}",
        contact.t_s,
        contact.force_n,
        contact.robot.map(|r| r.force_n),
        lost_after.as_secs_f64() * 1e3,
        lost.force_n,
        faded.force_status,
        faded.link,
        sum.max_force_n,
        sum.force_n,
    );
    assert!(
        lost_after <= Duration::from_secs(1),
        "operator reported Lost {lost_after:?} after the kill (> 1 s)"
    );
    assert!(
        faded_force == 0.0,
        "force not faded to zero in the status after Lost: {faded:?}"
    );
}

#[test]
fn restarts_reconnect_and_robot_stays_latched() {
    let _g = exclusive();
    restart_operators();
    restart_robot();
}

/// (a) Operator A arms and leaves; B (deadman held) reconnects but never re-arms; C
/// (release → press) re-arms.
fn restart_operators() {
    let name = "restarts_operators";
    let port = free_port();
    let robot = Station::robot(&format!("{name}-robot"), name, &tcp(port), &[]).unwrap();
    robot.wait_for(STEP, is_any_link).unwrap();
    let mut a = Station::operator(
        &format!("{name}-opA"),
        name,
        &tcp(port),
        &["--intent", "hold", "--session-id", "101"],
    )
    .unwrap();
    robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    a.terminate().unwrap();
    let stopping = robot
        .wait_typed(STEP, |v| {
            safety(v).filter(|s| s.to == SafetyState::Stopping)
        })
        .unwrap();
    robot
        .wait_for(STEP, |v| is_safety_to(v, SafetyState::Holding))
        .unwrap();
    eprintln!(
        "FIGURES {name}: A terminated -> Stopping reason={:?} command_age_ms={:?}",
        stopping.reason, stopping.command_age_ms
    );

    let t_b = Instant::now();
    let mut b = Station::operator(
        &format!("{name}-opB"),
        name,
        &tcp(port),
        &[
            "--intent",
            "hold",
            "--deadman",
            "held",
            "--session-id",
            "102",
        ],
    )
    .unwrap();
    robot
        .wait_for(Duration::from_secs(5), |v| {
            authority(v).is_some_and(|a| a.granted == Some(102))
        })
        .unwrap();
    let granted_b = t_b.elapsed();
    robot
        .wait_for(Duration::from_secs(5), |v| is_link(v, LinkState::Healthy))
        .unwrap();
    let healthy_b = t_b.elapsed();
    // Latched: Healthy link, fresh commands, deadman held throughout: stays Holding.
    robot
        .expect_none(Duration::from_millis(2500), "safety transition", |v| {
            safety(v).is_some()
        })
        .unwrap();
    let last_status = robot.last_typed(robot_status).unwrap();
    assert_eq!(last_status.safety, SafetyState::Holding, "{last_status:?}");
    assert!(last_status.link.received > 0, "{last_status:?}");
    eprintln!(
        "FIGURES {name}: B granted {:.0} ms after its start, robot link Healthy at {:.0} ms; \
         stayed {:?} for 2.5 s (link {:?})",
        granted_b.as_secs_f64() * 1e3,
        healthy_b.as_secs_f64() * 1e3,
        last_status.safety,
        last_status.link
    );
    b.terminate().unwrap();

    // C: deadman released, then pressed at 3 s. Not the default 0.7 s: authority passes to C
    // only `authority_timeout_s` (1 s) after B's last command, and the re-arm needs the
    // release → press edge inside the 500 ms Healthy period that follows; with the press at
    // 0.7 s the edge comes before the grant and C never arms (the grant comes
    // `authority_timeout_s` after B left and the Healthy period `rearm_healthy_ms` after
    // that, both later than 0.7 s).
    let t_c = Instant::now();
    let _c = Station::operator(
        &format!("{name}-opC"),
        name,
        &tcp(port),
        &["--intent", "hold", "--deadman", "3", "--session-id", "103"],
    )
    .unwrap();
    let armed = robot.wait_typed(ARM_TIMEOUT, safety).unwrap();
    assert!(
        armed.to == SafetyState::Armed,
        "C did not re-arm: {armed:?}"
    );
    let grants: Vec<AuthorityEvent> = robot.all_lines().iter().filter_map(authority).collect();
    eprintln!("FIGURES {name}: authority events {grants:?}");
    eprintln!(
        "FIGURES {name}: C re-armed {:.0} ms after its start (from {:?})",
        t_c.elapsed().as_secs_f64() * 1e3,
        armed.from
    );
}

/// (b) The robot is killed and restarted on the same port: the operator reconnects, the new
/// robot stays Disarmed (the operator's deadman edge was long ago).
fn restart_robot() {
    let name = "restarts_robot";
    let port = free_port();
    let mut r1 = Station::robot(&format!("{name}-robot1"), name, &tcp(port), &[]).unwrap();
    r1.wait_for(STEP, is_any_link).unwrap();
    let op = Station::operator(
        &format!("{name}-operator"),
        name,
        &tcp(port),
        &["--intent", "sine"],
    )
    .unwrap();
    r1.wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    op.wait_for(STEP, |v| {
        robot_safety(v).is_some_and(|r| r.state == SafetyState::Armed)
    })
    .unwrap();
    let t_kill = r1.kill9();
    op.wait_for(Duration::from_secs(2), |v| is_link(v, LinkState::Lost))
        .unwrap();
    let lost_ms = t_kill.elapsed().as_secs_f64() * 1e3;
    let t_r2 = Instant::now();
    let r2 = Station::robot(&format!("{name}-robot2"), name, &tcp(port), &[]).unwrap();
    op.wait_for(Duration::from_secs(10), |v| is_link(v, LinkState::Healthy))
        .unwrap();
    let healthy_ms = t_r2.elapsed().as_secs_f64() * 1e3;
    r2.wait_for(Duration::from_secs(5), |v| is_link(v, LinkState::Healthy))
        .unwrap();
    r2.expect_none(Duration::from_millis(2500), "safety transition", |v| {
        safety(v).is_some()
    })
    .unwrap();
    let statuses: Vec<_> = r2.all_lines().iter().filter_map(robot_status).collect();
    assert!(
        statuses.iter().all(|s| s.safety == SafetyState::Disarmed),
        "new robot left Disarmed: {statuses:?}"
    );
    let last = statuses.last().unwrap();
    assert!(last.link.received > 0, "{last:?}");
    eprintln!(
        "FIGURES {name}: operator Lost {lost_ms:.0} ms after SIGKILL of the robot; \
         Healthy again {healthy_ms:.0} ms after the new robot started; new robot stayed \
         Disarmed for 2.5 s ({} status lines, last link {:?})",
        statuses.len(),
        last.link
    );
}
