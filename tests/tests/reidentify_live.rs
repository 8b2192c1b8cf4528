//! End-to-end test of online re-identification in the robot station: on the warm-oil rig
//! (every leakage doubles over 60 s) the station re-identifies its shadow from its own
//! measurements while the operator moves it, publishes each update on
//! `teleop/<rig>/robot/model` and its event stream, records them, and its leakage follows the
//! rig's. Figures are printed with `eprintln!`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use teleop_common::msg::{ModelOutcome, ModelReport};
use teleop_common::telemetry::{read_recording, topics};
use teleop_robot::hydraulics::HydraulicParams;
use teleop_tests::harness::{
    ARM_TIMEOUT, SafetyState, Station, exclusive, free_port, is_any_link, is_safety_to,
    model_report, robot_summary, scratch_file,
};

const STEP: Duration = Duration::from_secs(3);

/// How long the operator moves the robot \[s\].
const MOTION_S: f64 = 20.0;

#[test]
fn the_station_re_identifies_its_shadow_from_its_own_measurements() {
    let _g = exclusive();
    let name = "reidentify_live";
    let port = free_port();
    let r_path = scratch_file("robot-reid.mcap").unwrap();
    let r_arg = r_path.display().to_string();
    let mut robot = Station::robot(
        &format!("{name}-robot"),
        name,
        &format!("tcp/127.0.0.1:{port}"),
        &[
            "--rig",
            "deploy/rigs/warm-oil.toml",
            "--reidentify",
            "--record",
            &r_arg,
        ],
    )
    .unwrap();
    robot.wait_for(STEP, is_any_link).unwrap();
    let mut op = Station::operator(
        &format!("{name}-operator"),
        name,
        &format!("tcp/127.0.0.1:{port}"),
        &["--intent", "sine", "--duration-s", &MOTION_S.to_string()],
    )
    .unwrap();
    robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    // The first window is 2 s of tracking; its update waits behind no search (its own thread).
    robot
        .wait_typed(Duration::from_secs(20), model_report)
        .unwrap();
    op.wait_exit(Duration::from_secs_f64(MOTION_S + 30.0))
        .unwrap();
    robot.terminate().unwrap();
    let summary = robot
        .wait_typed(STEP, robot_summary)
        .unwrap_or_else(|e| panic!("{e}\n{}", robot.context()));
    let figures = summary
        .reidentification
        .unwrap_or_else(|| panic!("no re-identification figures: {}", robot.context()));
    let reports: Vec<ModelReport> = robot.all_lines().iter().filter_map(model_report).collect();
    let recorded = read_recording(&r_path)
        .unwrap()
        .messages
        .iter()
        .filter(|m| m.topic == topics::ROBOT_MODEL)
        .map(|m| serde_json::from_value::<ModelReport>(m.value.clone()).unwrap())
        .collect::<Vec<_>>();
    let last = reports
        .iter()
        .rev()
        .find(|m| m.outcome != ModelOutcome::Skipped)
        .unwrap_or_else(|| panic!("no update: {}", robot.context()));
    let li = last
        .params
        .iter()
        .find(|p| p.key == "leakage.li_m3_per_s_pa")
        .unwrap_or_else(|| panic!("no li in {last:?}"));
    let nominal_li = HydraulicParams::default().leakage.li_m3_per_s_pa;
    // The rig's leakage doubles exponentially over its first 60 s of loop time.
    let truth_li = nominal_li * 2f64.powf(last.t_s.min(60.0) / 60.0);
    eprintln!(
        "FIGURES {name}: {} reports ({} recorded); updates {}, swaps {}, skipped {}, dropped {}; \
         busy {:.1} ms in all, longest {:.1} ms, {:.2} % of a core; loop lateness p99 {} us, \
         overruns {}; at {:.1} s li {:.4e} (shadow {:.4e}) against the rig's {:.4e} ({:+.1} %), \
         nominal {:.4e}",
        reports.len(),
        recorded.len(),
        figures.updates,
        figures.swaps,
        figures.skipped,
        figures.dropped,
        figures.busy_ms,
        figures.longest_ms,
        figures.busy_frac * 100.0,
        summary.loop_.late_p99_us,
        summary.loop_.overruns,
        last.t_s,
        li.value,
        li.shadow,
        truth_li,
        (li.value / truth_li - 1.0) * 100.0,
        nominal_li,
    );
    // One report per window taken, on stdout and in the recording alike.
    assert_eq!(reports.len() as u64, figures.updates + figures.skipped);
    assert_eq!(recorded, reports);
    // At SCHED_IDLE the thread may be starved on a busy machine and drop windows, so the
    // count of updates is not asserted beyond two; what they find is.
    assert!(figures.updates >= 2, "{figures:?}");
    assert!(figures.swaps >= 1, "{figures:?}");
    assert_eq!(reports.last().map(|m| m.version), Some(figures.swaps));
    // The identified leakage follows the warming oil: by 10 s of loop time the rig's is 12 %
    // above nominal, so within 5 % of it is away from the nominal value.
    assert!(last.t_s >= 10.0, "the last update at {} s", last.t_s);
    assert!(
        (li.value / truth_li - 1.0).abs() < 0.05,
        "li {:.4e} against the rig's {truth_li:.4e}",
        li.value
    );
    assert!(summary.valve_centred);
}
