//! The report on recordings made here with the stations' own recorder: known states, windows,
//! decisions, events and round trips in; the figures, the time alignment and the files out.

use std::path::PathBuf;

use teleop_common::msg::{
    LinkReport, LinkState, ModelOutcome, ModelParam, ModelReport, RobotState, SafetyReason,
    SafetyState, Station, SwitchOutcome, TuningReport,
};
use teleop_common::schema::robot::{LinkFigures, LoopStatus, RobotStatus, SafetyEvent};
use teleop_common::schema::{
    Gains, LedgerEntry, RobotEvent, SCHEMA_VERSION, ShadowWindow, StopFigures, TraceRow,
};
use teleop_common::telemetry::{Recorder, RecorderOptions, topics};

use super::data::{ReportData, percentile};
use super::write_report;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("teleop-report-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn state(
    seq: u64,
    t_ns: u64,
    pos_m: f64,
    vel_mps: f64,
    force_n: f64,
    gains: [f64; 3],
) -> RobotState {
    RobotState {
        seq,
        t_ns,
        tick: seq,
        echo_seq: seq,
        echo_sent_ns: 0,
        hold_ns: 0,
        echo_session_id: 7,
        pos_m,
        vel_mps,
        setpoint_pos_m: pos_m + 0.001,
        force_n,
        force_saturated: false,
        p1_pa: 5e6,
        p2_pa: 5e6,
        u_v: 0.0,
        us_v: 0.0,
        ps_pa: 7e6,
        gains,
        safety: if seq < 9000 {
            SafetyState::Armed
        } else {
            SafetyState::Holding
        },
        safety_reason: SafetyReason::None,
        authority_session_id: 7,
    }
}

fn link(station: Station, t_ns: u64, state: LinkState) -> LinkReport {
    LinkReport {
        station,
        t_ns,
        state,
        rtt_p50_us: 180.0,
        rtt_p99_us: 500.0,
        rtt_p999_us: 900.0,
        rtt_last_us: 170.0,
        jitter_us: 20.0,
        loss_frac: 0.0,
        stale_ms: 1.0,
        received: 1000,
        lost: 0,
        decode_errors: 0,
        loop_overruns: 3,
        loop_late_p99_us: 40.0,
        loop_late_max_us: 300.0,
    }
}

const A: [f64; 3] = [30.0, 3.0, 0.1];
const B: [f64; 3] = [80.0, 9.5, 0.45];
/// Loop time + this = robot clock.
const LOOP_OFFSET_S: f64 = 0.25;
/// Operator clock − robot clock.
const OP_OFFSET_S: f64 = 3.0;
/// Round trip of every state in the operator recording.
const RTT_US: u64 = 400;

/// A status line at loop time `t_s`.
fn status(t_s: f64) -> RobotEvent {
    RobotEvent::Status(RobotStatus {
        t_s,
        safety: SafetyState::Armed,
        reason: SafetyReason::None,
        x_m: 0.5,
        setpoint_m: 0.5,
        force_n: 0.0,
        gains: A,
        link: LinkFigures {
            state: LinkState::Healthy,
            rtt_p50_us: 180.0,
            rtt_p99_us: 500.0,
            loss_frac: 0.0,
            received: 1000,
            lost: 0,
            stale_ms: Some(1.0),
        },
        loop_: LoopStatus {
            ticks: 1000,
            overruns: 0,
            late_p99_us: 40,
            late_max_us: 300,
            state_drops: 0,
            tuner_drops: 0,
        },
        tuner: None,
    })
}

/// 10 s of robot recording: a contact squeeze and release, a switch A → B at loop time 4 s,
/// a safety stop at 9 s.
fn robot_recording(dir: &std::path::Path) -> PathBuf {
    robot_recording_with(dir, RecorderOptions::default())
}

// A test fixture: the recording written message by message, in the order a station writes it.
#[allow(clippy::too_many_lines)]
fn robot_recording_with(dir: &std::path::Path, options: RecorderOptions) -> PathBuf {
    let path = dir.join("robot.mcap");
    let mut r = Recorder::create_with(&path, "robot", 0, options).unwrap();
    for k in 1..10_000u64 {
        let t = k as f64 * 1e-3;
        let phase = (t / 10.0 * std::f64::consts::TAU).sin();
        let gains = if t >= 4.0 + LOOP_OFFSET_S { B } else { A };
        let (pos, vel) = (0.5 + 0.05 * phase, 0.05 * phase.cos());
        let force = if pos > 0.51 {
            2e4 * (pos - 0.51) + if vel > 0.0 { 20.0 } else { 0.0 }
        } else {
            0.0
        };
        r.record(
            topics::ROBOT_STATE,
            k * 1_000_000,
            &state(k, k * 1_000_000, pos, vel, force, gains),
        )
        .unwrap();
        if k % 100 == 0 {
            let st = if (5000..6000).contains(&k) {
                LinkState::Degraded
            } else {
                LinkState::Healthy
            };
            r.record(
                topics::ROBOT_LINK,
                k * 1_000_000,
                &link(Station::Robot, k * 1_000_000, st),
            )
            .unwrap();
        }
        if k % 1000 == 0 {
            r.record(
                topics::ROBOT_EVENTS,
                k * 1_000_000,
                &status(t - LOOP_OFFSET_S),
            )
            .unwrap();
        }
    }
    for w in 0..4u64 {
        let t_end = 2.0 * (w + 1) as f64;
        let outcome = if w == 1 {
            SwitchOutcome::Switched
        } else {
            SwitchOutcome::Kept
        };
        let t_ns = ((t_end + LOOP_OFFSET_S) * 1e9) as u64;
        r.record(
            topics::ROBOT_TUNING,
            t_ns,
            &TuningReport {
                window: w,
                t_s: t_end,
                gains: if w >= 1 { B } else { A },
                candidate: Some(B),
                real_ise_m2s: 4e-5 / (w + 1) as f64,
                shadow_ise_m2s: Some(1e-5),
                linear_ise_est_m2s: 4e-5,
                outcome,
                evaluations: 60,
                rejected: 5,
            },
        )
        .unwrap();
        // The leakage re-identified upward by 5 % a window, swapped from the second on.
        let li = 1.19e-12 * (1.0 + 0.05 * w as f64);
        r.record(
            topics::ROBOT_MODEL,
            t_ns,
            &ModelReport {
                t_s: t_end,
                update: w + 1,
                version: w,
                outcome: if w == 0 {
                    ModelOutcome::Kept
                } else {
                    ModelOutcome::Swapped
                },
                source: teleop_common::msg::ModelSource::Nominal,
                reidentifying: true,
                window_s: 2.0,
                busy_ms: 12.0,
                params: vec![ModelParam {
                    key: "leakage.li_m3_per_s_pa".into(),
                    value: li,
                    q025: 0.98 * li,
                    q975: 1.02 * li,
                    shadow: if w == 0 { 1.19e-12 } else { li },
                }],
            },
        )
        .unwrap();
        let n = 400;
        r.record(
            topics::ROBOT_SHADOW,
            t_ns,
            &ShadowWindow {
                window: w,
                t0_s: t_end - 2.0,
                dt_s: 0.005,
                gains: A,
                ref_m: vec![0.5; n],
                real_m: vec![0.499; n],
                shadow_m: vec![0.4995; n],
                shadow_ise_m2s: Some(1e-5),
                real_ise_m2s: 4e-5,
                convergence: vec![[10.0, 3e-5], [30.0, 2e-5], [60.0, 1e-5]],
            },
        )
        .unwrap();
        r.record(
            topics::ROBOT_EVENTS,
            t_ns,
            &RobotEvent::Tuning {
                ledger: LedgerEntry {
                    window: w,
                    t_s: t_end,
                    from: Gains::from_array(A),
                    to: Gains::from_array(if w == 1 { B } else { A }),
                    real_ise_m2s: 4e-5,
                    shadow_ise_m2s: Some(1e-5),
                    // Not finite: written as null, read back as NaN.
                    linear_ise_est_m2s: f64::NAN,
                    outcome,
                    reason: "better by 75 %".into(),
                },
            },
        )
        .unwrap();
    }
    // Two windows the tuner passed over.
    for (w, moving, reason) in [
        (4, true, teleop_common::schema::SkipReason::Searching),
        (5, false, teleop_common::schema::SkipReason::Blend),
    ] {
        r.record(
            topics::ROBOT_EVENTS,
            8_500_000_000,
            &RobotEvent::WindowSkipped(teleop_common::schema::WindowSkipped {
                window: w,
                t0_s: 6.0,
                t_s: 8.0,
                moving,
                reason,
            }),
        )
        .unwrap();
    }
    r.record(
        topics::ROBOT_EVENTS,
        1_000_000,
        &RobotEvent::RigTruth(teleop_common::schema::robot::RigTruth {
            t_s: vec![0.0, 8.0],
            params: [(
                "leakage.li_m3_per_s_pa".to_owned(),
                vec![1.19e-12, 1.19e-12 * 1.4],
            )]
            .into(),
            disturbances: Vec::new(),
        }),
    )
    .unwrap();
    r.record(
        topics::ROBOT_EVENTS,
        9_000_000_000,
        &RobotEvent::Safety(SafetyEvent {
            t_s: 9.0 - LOOP_OFFSET_S,
            from: SafetyState::Armed,
            to: SafetyState::Stopping,
            reason: SafetyReason::StaleCommand,
            x_m: 0.5,
            setpoint_m: 0.5,
            command_age_ms: Some(21.0),
            watchdog_age_ms: Some(21.0),
        }),
    )
    .unwrap();
    r.record(
        topics::ROBOT_EVENTS,
        9_300_000_000,
        &RobotEvent::Stop {
            figures: StopFigures {
                t_stop_s: 9.0 - LOOP_OFFSET_S,
                command_age_ms: 21.0,
                standstill_ms: 130.0,
                hold_m: 0.5,
                past_hold_m: 0.0004,
            },
        },
    )
    .unwrap();
    r.finish().unwrap();
    path
}

/// The operator's side of the same run: its clock runs OP_OFFSET_S ahead; every state
/// arrives RTT/2 after the robot sent it, and answers a command sent RTT before arrival.
fn operator_recording(dir: &std::path::Path) -> PathBuf {
    let path = dir.join("operator.mcap");
    let mut r = Recorder::create(&path, "operator", 0).unwrap();
    let off_ns = (OP_OFFSET_S * 1e9) as u64;
    for k in 1..10_000u64 {
        let robot_ns = k * 1_000_000;
        let rx_ns = robot_ns + off_ns + RTT_US * 500;
        let mut st = state(k, robot_ns, 0.5, 0.0, 0.0, A);
        st.echo_sent_ns = rx_ns - RTT_US * 1000 - 50_000;
        st.hold_ns = 50_000;
        r.record(topics::ROBOT_STATE, rx_ns, &st).unwrap();
        let t_s = rx_ns as f64 * 1e-9;
        r.record(
            topics::OPERATOR_TRACE,
            rx_ns,
            &TraceRow {
                t_s,
                device_m: 0.5,
                setpoint_m: 0.5,
                deadman: true,
                clutch: false,
                enabled: true,
                robot_pos_m: 0.5,
                robot_force_n: 35.0,
                robot_safety: Some(SafetyState::Armed),
                state_age_ms: 0.2,
                force_target_n: 1.0,
                force_hand_n: 1.0,
                force_status: "Rendering".into(),
                pc_damping_n_s_per_m: 0.0,
                pc_energy_j: 0.0,
                link_ok: true,
            },
        )
        .unwrap();
        if k % 100 == 0 {
            r.record(
                topics::OPERATOR_LINK,
                rx_ns,
                &link(Station::Operator, rx_ns, LinkState::Healthy),
            )
            .unwrap();
        }
    }
    r.finish().unwrap();
    path
}

#[test]
fn both_recordings_give_every_plot_aligned_figures_and_the_switch_list() {
    let dir = scratch("both");
    let robot = robot_recording(&dir);
    let op = operator_recording(&dir);
    let d = ReportData::read(&[op.clone(), robot.clone()]).unwrap();
    // Loop time shifted onto the robot clock by the status events.
    assert!(
        (d.loop_offset_s - LOOP_OFFSET_S).abs() < 1e-9,
        "{}",
        d.loop_offset_s
    );
    assert!((d.tuning[0].0 - (2.0 + LOOP_OFFSET_S)).abs() < 1e-9);
    assert!((d.windows[1].t0_s - (2.0 + LOOP_OFFSET_S)).abs() < 1e-9);
    // Re-identification reports on the same axis, in order.
    assert_eq!(d.models.len(), 4);
    assert!((d.models[1].0 - (4.0 + LOOP_OFFSET_S)).abs() < 1e-9);
    assert_eq!(d.models[3].1.version, 3);
    let truth = d.rig_truth.as_ref().unwrap();
    assert_eq!(
        truth.value_at("leakage.li_m3_per_s_pa", 4.0),
        Some(1.19e-12 * 1.2)
    );
    assert!((d.safety[0].t_s - 9.0).abs() < 1e-9);
    // Operator clock aligned within a microsecond (its offset and half the round trip).
    let off = d.operator_offset_s.unwrap();
    assert!((off - OP_OFFSET_S).abs() < 1e-6, "{off}");
    assert!(
        (d.hand[0].t_s - (0.001 + RTT_US as f64 * 0.5e-6)).abs() < 1e-6,
        "{}",
        d.hand[0].t_s
    );
    // Round trips: arrival − sent − hold.
    assert_eq!(d.rtt_us.len(), 9999);
    let mut v = d.rtt_us.clone();
    v.sort_by(f64::total_cmp);
    assert!((percentile(&v, 0.99).unwrap() - RTT_US as f64).abs() < 1e-3);

    let out = dir.join("report");
    let r = write_report(&[robot, op], &out).unwrap();
    assert!(r.skipped.is_empty(), "{:?}", r.skipped);
    for name in [
        "position.png",
        "force_position.png",
        "hand_force.png",
        "ise.png",
        "convergence.png",
        "gains.png",
        "model.png",
        "rtt.png",
        "link.png",
        "summary.txt",
    ] {
        let p = out.join(name);
        let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        if name.ends_with(".png") {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name}");
            assert!(bytes.len() > 10_000, "{name}: {} bytes", bytes.len());
        }
    }
    let s = &r.summary;
    assert!(
        s.contains("4 windows judged: 1 switched, 0 rolled back, 3 kept"),
        "{s}"
    );
    assert!(
        s.contains(
            "tuner windows: 4 of 6 windows judged (0 of 1 while moving, 0 %); skipped: \
             1 search running, 1 blend or switch in the window"
        ),
        "{s}"
    );
    assert!(
        s.contains("   30.0    3.00  0.100 ->    80.0    9.50  0.450"),
        "{s}"
    );
    assert!(s.contains("p50 400 µs"), "{s}");
    assert!(s.contains("Armed -> Stopping (StaleCommand)"), "{s}");
    assert!(s.contains("standstill after 130 ms"), "{s}");
    assert!(
        s.contains("servo while armed: 8999 states, setpoint − position RMS 1.00 mm"),
        "{s}"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("summary.txt")).unwrap(),
        *s
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_operator_recording_alone_still_reports_and_says_what_is_missing() {
    let dir = scratch("op");
    let op = operator_recording(&dir);
    let r = write_report(&[op], &dir.join("report")).unwrap();
    assert!(r.summary.contains("no robot recording"), "{}", r.summary);
    assert!(
        r.skipped.iter().any(|s| s.starts_with("ise.png")),
        "{:?}",
        r.skipped
    );
    assert!(r.skipped.iter().any(|s| s.starts_with("convergence.png")));
    assert!(dir.join("report/position.png").exists());
    assert!(dir.join("report/rtt.png").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_recording_says_its_schema_version_and_a_newer_one_is_refused() {
    let dir = scratch("schema");
    // Written before the schema had a version: read, with a note.
    let old = robot_recording_with(
        &dir,
        RecorderOptions {
            schema_version: None,
            ..RecorderOptions::default()
        },
    );
    let d = ReportData::read(&[old]).unwrap();
    assert!(
        d.notes.iter().any(|n| n.contains("read as version 1")),
        "{:?}",
        d.notes
    );
    assert_eq!(d.decisions.len(), 4);
    // From a newer build: refused, saying why.
    let newer = robot_recording_with(
        &dir,
        RecorderOptions {
            schema_version: Some(SCHEMA_VERSION + 1),
            ..RecorderOptions::default()
        },
    );
    let e = ReportData::read(&[newer]).unwrap_err().to_string();
    assert!(e.contains("cannot read this robot recording"), "{e}");
    assert!(
        e.contains(&format!("version {}", SCHEMA_VERSION + 1)),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_inputs_are_refused_with_the_reason() {
    let dir = scratch("bad");
    let robot = robot_recording(&dir);
    let e = write_report(&[robot.clone(), robot], &dir.join("r")).unwrap_err();
    assert!(
        e.to_string()
            .contains("two recordings of the robot station"),
        "{e}"
    );
    let e = write_report(&[], &dir.join("r")).unwrap_err();
    assert!(e.to_string().contains("one or two recordings"), "{e}");
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    assert!(write_report(&[junk], &dir.join("r")).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn time_to_improvement_counts_from_the_motion_start_and_the_rigs_supply_drop() {
    use super::data::{StatePoint, recoveries};
    use crate::tuning::improvement::Verdict;
    use teleop_common::schema::{Disturbance, DisturbanceKind};
    // Robot clock = loop time + 0.5 s. Still until 1.5 s (robot clock), then a 0.5 Hz sine.
    // The tracking error is 1 mm in the first window after each disturbance, 0.5 mm after;
    // the supply drops at 20 s loop time (20.5 s on the report axis).
    let at = |t: f64| {
        let (sp, e) = if t < 1.5 {
            (0.5, 0.0)
        } else if t < 3.5 || (20.5..22.5).contains(&t) {
            (0.5 + 0.08 * (std::f64::consts::PI * (t - 1.5)).sin(), 1e-3)
        } else {
            (0.5 + 0.08 * (std::f64::consts::PI * (t - 1.5)).sin(), 5e-4)
        };
        StatePoint {
            t_s: t,
            pos_m: sp - e,
            setpoint_m: sp,
            vel_mps: 0.0,
            force_n: 0.0,
            gains: [0.0; 3],
            safety: SafetyState::Armed,
        }
    };
    let d = ReportData {
        states: (0..40_000).map(|k| at(k as f64 * 1e-3)).collect(),
        loop_offset_s: 0.5,
        rig_truth: Some(teleop_common::schema::robot::RigTruth {
            t_s: vec![0.0],
            params: Default::default(),
            disturbances: vec![Disturbance {
                at_s: 20.0,
                kind: DisturbanceKind::Supply,
                label: "supply to 50 %".into(),
            }],
        }),
        ..Default::default()
    };
    let r = recoveries(&d).unwrap();
    assert_eq!(r.window_s, 2.0);
    let got: Vec<(f64, Verdict, Option<usize>)> = r
        .recoveries
        .iter()
        .map(|x| ((x.at_s * 1e3).round() / 1e3, x.verdict, x.windows_to))
        .collect();
    assert_eq!(
        got,
        vec![
            (1.5, Verdict::Settled, Some(2)),
            (20.5, Verdict::Settled, Some(2))
        ]
    );
    let settled = r.recoveries[1].settled_ise_m2s.unwrap();
    assert!((settled - 2.0 * 2.5e-7).abs() < 1e-9, "{settled}");
    let text = super::summary::summary(&d);
    assert!(text.contains("## Time to improvement"), "{text}");
    assert!(text.contains("supply to 50 %"), "{text}");
}
