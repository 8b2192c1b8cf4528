//! End-to-end tests of the stations' MCAP recordings: both stations record
//! a loopback run and finish their files on a clean exit; a robot killed with SIGKILL leaves a
//! file that reads back up to about its last second. Figures are printed with `eprintln!`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use teleop_common::msg::LinkReport;
use teleop_common::schema::operator::OperatorSummary;
use teleop_common::telemetry::{Recording, read_recording, topics};
use teleop_robot::identify::{DataRules, data, recording};
use teleop_tests::harness::{
    ARM_TIMEOUT, SafetyState, Station, bins, exclusive, free_port, is_any_link, is_safety_to,
    operator_summary, robot_status, scratch_file,
};
use wait_timeout::ChildExt;

const STEP: Duration = Duration::from_secs(3);

fn count(rec: &Recording, topic: &str) -> usize {
    rec.messages.iter().filter(|m| m.topic == topic).count()
}

#[test]
fn both_stations_record_a_run() {
    let _g = exclusive();
    let name = "recording_clean";
    let run = record_a_run(name);
    check_recorded_counts(name, &run);
    check_link_reports(name, &run);
    check_identification_data(name, &run);
}

/// A clean run's two recordings and the operator's summary.
struct RecordedRun {
    r_path: PathBuf,
    o_path: PathBuf,
    r: Recording,
    o: Recording,
    op_sum: OperatorSummary,
}

/// Both stations record a 5 s run (no tuner) and end cleanly.
fn record_a_run(name: &str) -> RecordedRun {
    let port = free_port();
    let (r_path, o_path) = (
        scratch_file("robot.mcap").unwrap(),
        scratch_file("operator.mcap").unwrap(),
    );
    let r_arg = r_path.display().to_string();
    let o_arg = o_path.display().to_string();
    let mut robot = Station::robot(
        &format!("{name}-robot"),
        name,
        &format!("tcp/127.0.0.1:{port}"),
        &["--record", &r_arg, "--no-tuner"],
    )
    .unwrap();
    robot.wait_for(STEP, is_any_link).unwrap();
    let mut op = Station::operator(
        &format!("{name}-operator"),
        name,
        &format!("tcp/127.0.0.1:{port}"),
        &["--intent", "sine", "--duration-s", "5", "--record", &o_arg],
    )
    .unwrap();
    robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    op.wait_exit(Duration::from_secs(25)).unwrap();
    let op_sum = op.wait_typed(STEP, operator_summary).unwrap();
    robot.terminate().unwrap();
    let r = read_recording(&r_path).unwrap();
    let o = read_recording(&o_path).unwrap();
    RecordedRun {
        r_path,
        o_path,
        r,
        o,
        op_sum,
    }
}

/// Both files finished, each topic's count (printed), nothing lost, times increasing.
fn check_recorded_counts(name: &str, run: &RecordedRun) {
    let (r, o) = (&run.r, &run.o);
    let sent = run.op_sum.commands_sent as usize;
    // The robot's events topic carries the same events as its stdout.
    let armed_recorded = r
        .messages
        .iter()
        .any(|m| m.topic == topics::ROBOT_EVENTS && is_safety_to(&m.value, SafetyState::Armed));
    eprintln!(
        "FIGURES {name}: robot file {} B: {} messages ({} states, {} link, {} events), truncated {}; \
         operator file {} B: {} messages ({} commands of {sent} sent, {} trace, {} states, {} link, {} events), truncated {}",
        std::fs::metadata(&run.r_path).unwrap().len(),
        r.messages.len(),
        count(r, topics::ROBOT_STATE),
        count(r, topics::ROBOT_LINK),
        count(r, topics::ROBOT_EVENTS),
        r.info.truncated,
        std::fs::metadata(&run.o_path).unwrap().len(),
        o.messages.len(),
        count(o, topics::OPERATOR_CMD),
        count(o, topics::OPERATOR_TRACE),
        count(o, topics::ROBOT_STATE),
        count(o, topics::OPERATOR_LINK),
        count(o, topics::OPERATOR_EVENTS),
        o.info.truncated,
    );
    assert!(
        !r.info.truncated && !o.info.truncated,
        "clean exits finish both files"
    );
    assert_eq!(r.info.station.as_deref(), Some("robot"));
    assert_eq!(o.info.station.as_deref(), Some("operator"));
    assert!(armed_recorded, "the robot's arming is in its recording");
    // Nothing lost on a clean run: every command (sent, or skipped after a stall of the
    // publisher) and every tick's trace is recorded; the last command, the deadman released
    // after the last tick, is not a tick.
    let superseded = run.op_sum.commands_superseded as usize;
    assert_eq!(count(o, topics::OPERATOR_CMD), sent + superseded);
    assert_eq!(count(o, topics::OPERATOR_TRACE), sent + superseded - 1);
    // The robot records a state per tick while the operator runs (5 s) and after it; it
    // sends the newest at each wake-up, one per tick unless it woke late (a loaded machine),
    // and the operator receives what was sent.
    assert!(
        count(r, topics::ROBOT_STATE) > 4500,
        "{}",
        count(r, topics::ROBOT_STATE)
    );
    assert!(
        count(o, topics::ROBOT_STATE) > 2500,
        "{}",
        count(o, topics::ROBOT_STATE)
    );
    assert!(count(r, topics::ROBOT_LINK) >= 40 && count(o, topics::OPERATOR_LINK) >= 40);
    // Log times increase.
    assert!(r.messages.windows(2).all(|w| w[0].t_ns <= w[1].t_ns));
}

/// Both stations' link reports carry their loop's lateness (the operator's were zeros).
fn check_link_reports(name: &str, run: &RecordedRun) {
    for (rec, topic) in [
        (&run.r, topics::ROBOT_LINK),
        (&run.o, topics::OPERATOR_LINK),
    ] {
        let last = rec
            .messages
            .iter()
            .rev()
            .find(|m| m.topic == topic)
            .unwrap();
        let report: LinkReport = serde_json::from_value(last.value.clone())
            .unwrap_or_else(|e| panic!("{topic}: not a link report ({e}): {}", last.value));
        let (p99, max) = (report.loop_late_p99_us, report.loop_late_max_us);
        eprintln!("FIGURES {name}: {topic}: loop lateness p99 {p99} us, max {max} us");
        assert!(p99 >= 1.0 && max >= 1.0, "{topic}: {}", last.value);
    }
}

/// The robot's recording is identification data, read directly and through `export`.
fn check_identification_data(name: &str, run: &RecordedRun) {
    // Runs of 0.1 s or more: a loaded machine's publisher skips ticks now and then.
    let rules = DataRules {
        min_duration_s: 0.1,
        ..DataRules::default()
    };
    let direct = recording::read_recording(&run.r_path, &rules, 3e5).unwrap();
    let in_runs: usize = direct.runs.iter().map(|d| d.len()).sum();
    eprintln!(
        "FIGURES {name}: as identification data: {} states, {} gaps, {} runs ({in_runs} samples), {} short runs left out",
        direct.states,
        direct.gaps,
        direct.runs.len(),
        direct.short_runs
    );
    assert_eq!(direct.states, count(&run.r, topics::ROBOT_STATE));
    assert!(in_runs <= direct.states && direct.gaps + 1 >= direct.runs.len());
    // `export` keeps the runs of at least 1 s (the default rules), each as one file: the same
    // samples as the direct read's run over the same ticks.
    let exported = export(&run.r_path);
    let long_runs = direct.runs.iter().filter(|d| d.duration_s() >= 1.0).count();
    assert_eq!(exported.len(), long_runs, "{exported:?}");
    for p in &exported {
        let back = data::read_csv(p, &rules).unwrap();
        let run = direct
            .runs
            .iter()
            .find(|d| d.meta.get("ticks") == back.meta.get("ticks"))
            .unwrap_or_else(|| panic!("{}: no run over the same ticks", p.display()));
        assert_eq!(back.x_m, run.x_m, "{}", p.display());
        assert_eq!(back.us_v, run.us_v);
        assert_eq!(back.ps_pa, run.ps_pa);
    }
}

/// `teleop-robot export` of the recording at `r_path` (within 60 s); the identification files
/// it wrote.
fn export(r_path: &Path) -> Vec<PathBuf> {
    let out = r_path.with_extension("export");
    let mut export = std::process::Command::new(&bins().unwrap().robot)
        .arg("export")
        .arg(r_path)
        .arg("--out")
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let status = match export.wait_timeout(Duration::from_secs(60)).unwrap() {
        Some(s) => s,
        None => {
            let _ = export.kill();
            panic!("export did not finish in 60 s");
        }
    };
    assert!(status.success());
    std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("identification_"))
        })
        .collect()
}

#[test]
fn a_killed_robot_loses_at_most_about_a_second() {
    let _g = exclusive();
    let name = "recording_kill9";
    let port = free_port();
    let r_path = scratch_file("robot-killed.mcap").unwrap();
    let r_arg = r_path.display().to_string();
    let mut robot = Station::robot(
        &format!("{name}-robot"),
        name,
        &format!("tcp/127.0.0.1:{port}"),
        &["--record", &r_arg, "--no-tuner"],
    )
    .unwrap();
    robot.wait_for(STEP, is_any_link).unwrap();
    let mut op = Station::operator(
        &format!("{name}-operator"),
        name,
        &format!("tcp/127.0.0.1:{port}"),
        &["--intent", "sine"],
    )
    .unwrap();
    robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    // Three more status lines (about 3 s of recording; whatever the safety state), then
    // SIGKILL.
    for _ in 0..3 {
        robot.wait_for(STEP, |v| robot_status(v).is_some()).unwrap();
    }
    let last_status_t_s = robot.last_typed(robot_status).map(|s| s.t_s).unwrap();
    let alive_s = robot.started.elapsed().as_secs_f64();
    robot.kill9();
    op.terminate().unwrap();
    let r = read_recording(&r_path).unwrap();
    let last_state_s = r
        .messages
        .iter()
        .filter(|m| m.topic == topics::ROBOT_STATE)
        .map(|m| m.t_ns as f64 * 1e-9)
        .fold(0.0f64, f64::max);
    let lost_s = alive_s - last_state_s;
    eprintln!(
        "FIGURES {name}: killed after {alive_s:.3} s of process life (last status t_s {last_status_t_s:.3}); \
         recording truncated {}, {} messages, last robot state at {last_state_s:.3} s: lost {:.0} ms",
        r.info.truncated,
        r.messages.len(),
        lost_s * 1e3
    );
    assert!(
        r.info.truncated,
        "a killed station cannot have finished its file"
    );
    assert!(count(&r, topics::ROBOT_STATE) > 1000);
    // Flushed every second (plus up to 100 ms between polls, plus the process's start-up
    // before its clock started, which only makes the figure larger).
    assert!(lost_s < 1.5, "lost {lost_s:.3} s of recording");
}
