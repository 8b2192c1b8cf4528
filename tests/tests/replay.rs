//! One search for the live tuner and offline `tune`: a robot station records a loopback run
//! with its tuner on (every judged window as its search saw it, `/robot/window`); the
//! windows, judged again offline by `teleop_robot::tuning::offline::replay` with the
//! station's settings, give the same candidates and the same decisions as the live tuner made
//! (the `/robot/tuning` reports and the ledger events of the same recording): the same
//! candidate, the same shadow ISE and the same decision, window by window, through the one
//! core (`teleop_robot::tuning::core::TunerCore`) that both drive.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use teleop_common::msg::TuningReport;
use teleop_common::schema::{JudgedWindow, RobotEvent};
use teleop_common::telemetry::{read_recording, topics};
use teleop_robot::control::PidConfig;
use teleop_robot::hydraulics::HydraulicParams;
use teleop_robot::runtime::ThreadedRunner;
use teleop_robot::station::RobotConfig;
use teleop_robot::tuning::config::TunerConfig;
use teleop_robot::tuning::offline::replay;
use teleop_robot::tuning::search::SearchSettings;
use teleop_tests::harness::{armed_pair, exclusive, free_port, scratch_file};

/// Evaluations per search: small, so that several windows are judged in a short run.
const BUDGET: usize = 80;
/// How long the operator moves the robot [s]: the sine starts after 1 s, windows are 2 s.
const RUN_S: u64 = 14;

#[test]
#[allow(clippy::too_many_lines)] // a test: the run, the recording read back, each window compared
fn a_recordings_windows_replayed_offline_give_the_live_tuners_candidates_and_decisions() {
    let _g = exclusive();
    let name = "replay";
    let rec = scratch_file("robot-replay.mcap").unwrap();
    let rec_arg = rec.display().to_string();
    let cfg_path = scratch_file("robot-replay.toml").unwrap();
    std::fs::write(&cfg_path, format!("[tuner]\nbudget = {BUDGET}\n")).unwrap();
    let cfg_arg = cfg_path.display().to_string();
    let dur = RUN_S.to_string();
    let (mut robot, mut op) = armed_pair(
        name,
        free_port(),
        &["--config", &cfg_arg, "--record", &rec_arg],
        &["--intent", "sine", "--duration-s", &dur],
    )
    .unwrap();
    op.wait_exit(Duration::from_secs(RUN_S + 20)).unwrap();
    robot.terminate().unwrap();

    let r = read_recording(&rec).unwrap();
    let windows: Vec<JudgedWindow> = r
        .messages
        .iter()
        .filter(|m| m.topic == topics::ROBOT_WINDOW)
        .map(|m| serde_json::from_value(m.value.clone()).unwrap())
        .collect();
    let ledger: Vec<_> = r
        .messages
        .iter()
        .filter(|m| m.topic == topics::ROBOT_EVENTS)
        .filter_map(
            |m| match serde_json::from_value::<RobotEvent>(m.value.clone()) {
                Ok(RobotEvent::Tuning { ledger }) => Some(ledger),
                _ => None,
            },
        )
        .collect();
    let reports: Vec<_> = r
        .messages
        .iter()
        .filter(|m| m.topic == topics::ROBOT_TUNING)
        .map(|m| serde_json::from_value::<TuningReport>(m.value.clone()).unwrap())
        .collect();
    assert!(
        windows.len() >= 2,
        "only {} windows judged in {RUN_S} s",
        windows.len()
    );
    assert_eq!(windows.len(), ledger.len());
    assert_eq!(windows.len(), reports.len());

    // The station's settings: its defaults, the budget above.
    let station = RobotConfig::default();
    let tuner = TunerConfig::default();
    let search = SearchSettings {
        algo: station.tuner.algo.search().map(|a| tuner.algo_params(a)),
        bounds: tuner.bounds,
        budget_evals: BUDGET,
        seed: station.tuner.seed,
        record_rejections: false,
        // Each window's own (its warm starts and budget) are in the recording.
        warm_starts: Vec::new(),
    };
    let replayed = replay(
        &windows,
        &HydraulicParams::default(),
        tuner.filtration,
        &search,
        tuner.switch,
        PidConfig::default(),
        &ThreadedRunner::new(1),
    )
    .unwrap();
    assert_eq!(
        replayed.len(),
        windows.len(),
        "a window the live tuner judged was not replayed"
    );
    let mut switched = 0;
    for ((again, live), report) in replayed.iter().zip(&ledger).zip(&reports) {
        eprintln!(
            "FIGURES {name}: window {} live {:?} {:?} {:?} -> {} | replay {:?} {:?} {:?} -> {}",
            live.window,
            report.candidate,
            report.shadow_ise_m2s,
            live.outcome,
            live.to,
            again.candidate.map(|g| g.to_array()),
            again.shadow_ise_m2s,
            again.entry.outcome,
            again.entry.to
        );
        assert_eq!(again.entry.window, live.window);
        assert_eq!(
            again.candidate.map(|g| g.to_array()),
            report.candidate,
            "window {}: another candidate",
            live.window
        );
        assert_eq!(
            again.shadow_ise_m2s, report.shadow_ise_m2s,
            "window {}: another shadow ISE",
            live.window
        );
        assert_eq!(again.entry.outcome, live.outcome, "window {}", live.window);
        assert_eq!(again.entry.from, live.from, "window {}", live.window);
        assert_eq!(again.entry.to, live.to, "window {}", live.window);
        switched += usize::from(again.entry.from != again.entry.to);
    }
    eprintln!(
        "FIGURES {name}: {} windows replayed, {switched} switched, all as live",
        replayed.len()
    );
}
