//! End-to-end tests of the haptic loop (the paper's haptic test, passivity under delay): both
//! binaries on loopback,
//! the emulated rig with the test ball, the operator's simulated PHANTOM with its hand model.
//! The operator writes a per-tick trace (`--trace-csv`); the tests read it after the run.
//! Measured figures are printed with `eprintln!` (run with `--nocapture` to see them).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use teleop_tests::harness::{
    self, ARM_TIMEOUT, SafetyReason, SafetyState, Station, exclusive, free_port, is_any_link,
    is_safety_to, scratch_file,
};
use teleop_tests::impair::{self, Impairment, Protocol, ProxyConfig};

const STEP: Duration = Duration::from_secs(3);
/// Runs of a paper test until one stays on a healthy link ([`paper_test`]).
const HEALTHY_ATTEMPTS: u32 = 3;
/// The ball's surface on the slider (robot/scenarios/contact-slow.toml) [m].
const BALL_SURFACE_M: f64 = 0.51;

/// One row of the operator's trace.
#[derive(Debug, Clone, Copy)]
struct Row {
    t_s: f64,
    device_m: f64,
    setpoint_m: f64,
    robot_pos_m: f64,
    robot_force_n: f64,
    armed: bool,
    force_target_n: f64,
    force_hand_n: f64,
    rendering: bool,
    pc_damping: f64,
    pc_energy_j: f64,
}

fn read_trace(path: &Path) -> Vec<Row> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let c = [
        col("t_s"),
        col("device_m"),
        col("setpoint_m"),
        col("robot_pos_m"),
        col("robot_force_n"),
        col("robot_safety"),
        col("force_target_n"),
        col("force_hand_n"),
        col("force_status"),
        col("pc_damping_n_s_per_m"),
        col("pc_energy_j"),
    ];
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let n = |i: usize| f[c[i]].parse::<f64>().unwrap_or(f64::NAN);
            Row {
                t_s: n(0),
                device_m: n(1),
                setpoint_m: n(2),
                robot_pos_m: n(3),
                robot_force_n: n(4),
                armed: f[c[5]] == "Armed",
                force_target_n: n(6),
                force_hand_n: n(7),
                rendering: f[c[8]] == "Rendering",
                pc_damping: n(9),
                pc_energy_j: n(10),
            }
        })
        .collect()
}

fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

struct HapticRun<'a> {
    name: &'a str,
    intent: &'a str,
    duration_s: f64,
    /// The robot's scenario (its ball).
    scenario: &'a str,
    robot_extra: &'a [&'a str],
    operator_extra: &'a [&'a str],
    /// One-way delay through a TCP proxy [ms]; none: direct loopback.
    delay_ms: Option<f64>,
}

/// One run's outcome: the operator's trace and the robot's safety transitions, each as
/// (to, reason).
struct RunOutcome {
    rows: Vec<Row>,
    transitions: Vec<(SafetyState, SafetyReason)>,
}

impl RunOutcome {
    /// Did the robot leave Armed for anything but the operator's farewell stop? (The
    /// monitor's Degraded → speed limit, or a stop.)
    fn left_armed(&self) -> Option<&(SafetyState, SafetyReason)> {
        self.transitions
            .iter()
            .skip_while(|(to, _)| *to != SafetyState::Armed)
            .take_while(|(_, reason)| *reason != SafetyReason::OperatorStop)
            .find(|(to, _)| *to != SafetyState::Armed)
    }
}

/// Runs robot (ball scenario, no tuner) + operator to the end.
fn haptic_run(r: &HapticRun<'_>) -> RunOutcome {
    let port = free_port();
    let mut robot_args = vec!["--scenario", r.scenario, "--no-tuner"];
    robot_args.extend_from_slice(r.robot_extra);
    let mut robot = Station::robot(
        &format!("{}-robot", r.name),
        r.name,
        &format!("tcp/127.0.0.1:{port}"),
        &robot_args,
    )
    .unwrap();
    robot.wait_for(STEP, is_any_link).unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let proxy = r.delay_ms.map(|d| {
        rt.block_on(impair::start(ProxyConfig {
            listen: SocketAddr::from(([127, 0, 0, 1], 0)),
            upstream: SocketAddr::from(([127, 0, 0, 1], port)),
            impairment: Impairment {
                delay_ms: d,
                ..Impairment::default()
            },
            blackouts: Vec::new(),
            protocol: Protocol::Tcp,
        }))
        .unwrap()
    });
    let connect = match &proxy {
        Some(p) => format!("tcp/{}", p.local_addr()),
        None => format!("tcp/127.0.0.1:{port}"),
    };
    let trace = scratch_file(&format!("{}.csv", r.name)).unwrap();
    let dur = format!("{}", r.duration_s);
    let trace_s = trace.display().to_string();
    let mut op_args = vec![
        "--intent",
        r.intent,
        "--duration-s",
        &dur,
        "--trace-csv",
        &trace_s,
    ];
    op_args.extend_from_slice(r.operator_extra);
    let mut op =
        Station::operator(&format!("{}-operator", r.name), r.name, &connect, &op_args).unwrap();
    robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    op.wait_exit(Duration::from_secs_f64(r.duration_s + 20.0))
        .unwrap();
    robot.terminate().unwrap();
    if let Some(p) = proxy {
        rt.block_on(p.shutdown());
    }
    let lines = robot.all_lines();
    let safety: Vec<_> = lines.iter().filter_map(harness::safety).collect();
    eprintln!(
        "{}: robot safety transitions: {}",
        r.name,
        safety
            .iter()
            .map(|s| format!("{:?}→{:?} ({:?})", s.from, s.to, s.reason))
            .collect::<Vec<_>>()
            .join(", ")
    );
    RunOutcome {
        rows: read_trace(&trace),
        transitions: safety.iter().map(|s| (s.to, s.reason)).collect(),
    }
}

/// Squeeze (penetration rising) against release (falling) in penetration bins: the number
/// of bins where the squeeze force is above the release force, of the bins with both.
fn hysteresis(rows: &[Row], bins: usize) -> (usize, usize, Vec<(f64, f64, f64)>) {
    let contact: Vec<&Row> = rows
        .iter()
        .filter(|r| r.armed && r.robot_pos_m > BALL_SURFACE_M && r.robot_force_n.is_finite())
        .collect();
    let Some(peak) = contact
        .iter()
        .map(|r| r.robot_pos_m - BALL_SURFACE_M)
        .max_by(f64::total_cmp)
    else {
        return (0, 0, Vec::new());
    };
    let i_peak = contact
        .iter()
        .position(|r| r.robot_pos_m - BALL_SURFACE_M == peak)
        .unwrap_or(0);
    let mut sums = vec![(0.0, 0usize, 0.0, 0usize); bins];
    for (i, r) in contact.iter().enumerate() {
        let d = (r.robot_pos_m - BALL_SURFACE_M) / peak;
        let b = ((d * bins as f64) as usize).min(bins - 1);
        if i <= i_peak {
            sums[b].0 += r.robot_force_n;
            sums[b].1 += 1;
        } else {
            sums[b].2 += r.robot_force_n;
            sums[b].3 += 1;
        }
    }
    let mut table = Vec::new();
    let (mut above, mut both) = (0, 0);
    for (b, s) in sums.iter().enumerate() {
        if s.1 > 5 && s.3 > 5 {
            let (sq, rel) = (s.0 / s.1 as f64, s.2 / s.3 as f64);
            both += 1;
            if sq > rel {
                above += 1;
            }
            table.push(((b as f64 + 0.5) / bins as f64 * peak, sq, rel));
        }
    }
    (above, both, table)
}

/// The paper's haptic test for one intent: tracking (slider vs PHANTOM), hysteresis, force in
/// the hand.
/// Returns the tracking RMS and max error [m] and the p99 of |hand − sensed/35| [N].
///
/// The figures are those of a run on a healthy link: a run in which the robot's link monitor
/// went Degraded (a stall of either station's process, e.g. a descheduled vCPU, can do that)
/// puts the robot under its speed limit, by design, and the slider then lags the hand for
/// reasons that are not the tracking's. Such a run is reported and repeated, at most
/// `HEALTHY_ATTEMPTS` times in all; if none stays healthy the test fails.
fn paper_test(name: &str, intent: &str, duration_s: f64) -> (f64, f64, f64) {
    let rows = healthy_run_rows(name, intent, duration_s);
    let armed: Vec<&Row> = rows.iter().filter(|r| r.armed).collect();
    assert!(
        armed.len() as f64 > (duration_s - 3.0) * 1000.0 * 0.9,
        "armed for {} ticks",
        armed.len()
    );
    let tr = Tracking::of(&armed);
    // Hysteresis of the contact force against position.
    let (above, both, table) = hysteresis(&rows, 10);
    let hf = HandForce::of(&armed);
    let peak_robot = armed.iter().map(|r| r.robot_force_n).fold(0.0f64, f64::max);
    let peak_hand = armed
        .iter()
        .map(|r| r.force_hand_n.abs())
        .fold(0.0f64, f64::max);
    let pen = armed
        .iter()
        .map(|r| r.robot_pos_m - BALL_SURFACE_M)
        .fold(0.0f64, f64::max);
    let pc_ticks = armed.iter().filter(|r| r.pc_damping > 0.0).count();
    eprintln!(
        "FIGURES {name}: armed ticks {}; slider vs PHANTOM RMS {:.3} mm max {:.3} mm \
         (vs sent setpoint RMS {:.3} mm); peak penetration {:.2} mm, peak robot force {peak_robot:.1} N, \
         peak hand force {peak_hand:.3} N; hand − sensed/35 over {} contact ticks: p50 {:.4} N \
         p99 {:.4} N max {:.4} N (sensor resolution ÷ 35 = {:.4} N); all {} contact ticks: {} within \
         resolution, p99 {:.4} N; passivity active {pc_ticks} ticks; \
         hysteresis squeeze > release in {above}/{both} bins: {}",
        armed.len(),
        tr.rms_m * 1e3,
        tr.max_m * 1e3,
        tr.setpoint_rms_m * 1e3,
        pen * 1e3,
        hf.contact_ticks,
        hf.p50_n,
        hf.p99_n,
        hf.max_n,
        0.5 / 35.0,
        hf.all_contact.len(),
        hf.all_within,
        percentile(hf.all_contact.clone(), 0.99),
        table
            .iter()
            .map(|(d, s, r)| format!("{:.1}mm {s:.1}/{r:.1}N", d * 1e3))
            .collect::<Vec<_>>()
            .join(", ")
    );
    assert!(pen > 0.01, "never pressed 10 mm into the ball: {pen}");
    assert!(
        peak_hand > 1.0 && peak_hand <= 7.0 + 1e-9,
        "peak hand force {peak_hand}"
    );
    assert!(
        both >= 5 && above * 10 >= both * 8,
        "hysteresis: {above}/{both}"
    );
    assert!(
        hf.contact_ticks > 200,
        "only {} contact ticks",
        hf.contact_ticks
    );
    assert!(
        hf.p50_n <= 0.5 / 35.0,
        "hand force vs sensed/35: p50 {} N",
        hf.p50_n
    );
    (tr.rms_m, tr.max_m, hf.p99_n)
}

/// The rows of a run of `intent` in which the robot stayed armed throughout (see
/// [`paper_test`]), after at most `HEALTHY_ATTEMPTS` runs.
fn healthy_run_rows(name: &str, intent: &str, duration_s: f64) -> Vec<Row> {
    let mut attempt = 0;
    loop {
        attempt += 1;
        let run = haptic_run(&HapticRun {
            name,
            intent,
            duration_s,
            scenario: "contact-slow",
            robot_extra: &[],
            operator_extra: &[],
            delay_ms: None,
        });
        match run.left_armed() {
            None => break run.rows,
            Some((to, reason)) => {
                eprintln!(
                    "{name}: attempt {attempt}: the robot went {to:?} ({reason:?}) during the run"
                );
                assert!(
                    attempt < HEALTHY_ATTEMPTS,
                    "{name}: the robot left Armed in each of {attempt} runs (last: {to:?}, {reason:?})"
                );
            }
        }
    }
}

/// The slider follows the PHANTOM: robot position against the device position mapped onto
/// the stroke (offset 0.5 m, scale 1), at the same tick; and against the setpoint sent.
struct Tracking {
    rms_m: f64,
    max_m: f64,
    setpoint_rms_m: f64,
}

impl Tracking {
    fn of(armed: &[&Row]) -> Self {
        let errs: Vec<f64> = armed
            .iter()
            .map(|r| r.robot_pos_m - (0.5 + r.device_m))
            .collect();
        let rms_m = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        let max_m = errs.iter().fold(0.0f64, |a, e| a.max(e.abs()));
        let sp_errs: Vec<f64> = armed.iter().map(|r| r.robot_pos_m - r.setpoint_m).collect();
        let setpoint_rms_m =
            (sp_errs.iter().map(|e| e * e).sum::<f64>() / sp_errs.len() as f64).sqrt();
        Self {
            rms_m,
            max_m,
            setpoint_rms_m,
        }
    }
}

/// Force in the hand against the sensed force ÷ 35.
struct HandForce {
    /// Ticks in contact while rendering, not clamped, no passivity damping.
    contact_ticks: usize,
    /// |hand − target| over those ticks [N].
    p50_n: f64,
    p99_n: f64,
    max_n: f64,
    /// |hand − target| over every contact tick, passivity damping included: what the damping
    /// adds (beyond the 7 N limit the target is the limit) [N].
    all_contact: Vec<f64>,
    /// Of those, within the sensor's resolution ÷ 35.
    all_within: usize,
}

impl HandForce {
    fn of(armed: &[&Row]) -> Self {
        let ferr: Vec<f64> = armed
            .iter()
            .filter(|r| r.robot_force_n > 5.0 && r.rendering && r.pc_damping == 0.0)
            .map(|r| (r.force_hand_n - r.force_target_n).abs())
            .collect();
        let all_contact: Vec<f64> = armed
            .iter()
            .filter(|r| r.robot_force_n > 5.0)
            .map(|r| (r.force_hand_n - r.force_target_n.clamp(-7.0, 7.0)).abs())
            .collect();
        Self {
            contact_ticks: ferr.len(),
            p50_n: percentile(ferr.clone(), 0.5),
            p99_n: percentile(ferr.clone(), 0.99),
            max_n: ferr.iter().fold(0.0f64, |a, e| a.max(*e)),
            all_within: all_contact.iter().filter(|e| **e <= 0.5 / 35.0).count(),
            all_contact,
        }
    }
}

#[test]
fn paper_haptic_test_slow_contact() {
    let _g = exclusive();
    let (rms, max, f_p99) = paper_test("haptic_slow", "contact-slow", 13.0);
    assert!(rms < 0.006 && max < 0.012, "slow: RMS {rms} m, max {max} m");
    // Slow contact stays within the passivity margin: the force is the sensed force ÷ 35
    // on (nearly) every contact tick.
    assert!(
        f_p99 <= 0.5 / 35.0,
        "hand force vs sensed/35: p99 {f_p99} N"
    );
}

#[test]
fn paper_haptic_test_fast_contact() {
    let _g = exclusive();
    let (rms, max, _) = paper_test("haptic_fast", "contact-fast", 4.5);
    assert!(rms < 0.02 && max < 0.06, "fast: RMS {rms} m, max {max} m");
}

/// The intent of the passivity test: into the ball (1 cm past the surface if nothing pushed
/// back) in 2 s, hold, a 5 mm jab at 6 s (the disturbance that starts an oscillation if the
/// loop is active), hold again. Like the built-in intents, a patient operator: if the robot
/// has not armed 1.5 s after the press (the press came before its link had been healthy for
/// its re-arm period, as at 100 ms round trip on a slow start), release and press again.
const PRESS_AND_HOLD: &str = r#"deadman_at_s = 0.7
rearm_retry_s = 1.5
[motion]
kind = "waypoints"
points = [[1.5, 0.0], [3.5, 0.02], [6.0, 0.02], [6.05, 0.025], [6.1, 0.02], [20.0, 0.02]]
"#;

/// The robot's ball for the passivity test: ten times stiffer than the paper's test ball
/// (robot/scenarios/contact-slow.toml), so that at 100 ms round trip the contact as the hand
/// feels it (about 800 N/m after the 35:1 scaling) is stiffer than the hand's grip.
const STIFF_BALL: &str = r#"name = "stiff-ball"
description = "the test ball, ten times stiffer (passivity test)"
duration_s = 20.0

[reference]
kind = "waypoints"
points = [[0.0, 0.5], [20.0, 0.5]]

[contact]
surface_m = 0.51
stiffness_n_per_m_pow = 250000.0
exponent = 1.5
damping_n_s_per_m_pow = 75000.0
"#;

/// A station file that lets the link stay Healthy at 100 ms round trip (the default
/// thresholds call anything above 30 ms Degraded, where the robot does not arm).
const LONG_LINK_MONITOR: &str = "[monitor]\ndegraded_rtt_ms = 250.0\ndegraded_jitter_ms = 20.0\n";

/// The operator's station file for the passivity test: the long-link monitor, a loose grip
/// (hand damping 3 N·s/m instead of 20: damping ratio about 0.1) and force scaled 10:1
/// instead of 35:1 (the contact feels 3.5 times stiffer): the stress case for a delayed
/// haptic loop. (At 35:1 with the default grip the delayed contact settles with or
/// without the controller.)
const LOOSE_GRIP_OPERATOR: &str = "[monitor]\ndegraded_rtt_ms = 250.0\ndegraded_jitter_ms = 20.0\n\
    [device.simulated.hand]\ndamping_n_s_per_m = 3.0\n[force]\nscale_down = 10.0\n";

/// Settling figures over the last `last_s` seconds: peak-to-peak device position [m] and
/// hand force [N], and the observed energy at the end [J].
fn settle(rows: &[Row], last_s: f64) -> (f64, f64, f64, usize) {
    let t_end = rows.last().map_or(0.0, |r| r.t_s);
    let tail: Vec<&Row> = rows.iter().filter(|r| r.t_s >= t_end - last_s).collect();
    let p2p = |f: &dyn Fn(&Row) -> f64| {
        let (lo, hi) = tail
            .iter()
            .map(|r| f(r))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
        hi - lo
    };
    (
        p2p(&|r| r.device_m),
        p2p(&|r| r.force_hand_n),
        rows.last().map_or(f64::NAN, |r| r.pc_energy_j),
        rows.iter().filter(|r| r.pc_damping > 0.0).count(),
    )
}

#[test]
fn passivity_keeps_a_delayed_contact_bounded() {
    let _g = exclusive();
    let intent = scratch_file("press-and-hold.toml").unwrap();
    std::fs::write(&intent, PRESS_AND_HOLD).unwrap();
    let robot_cfg = scratch_file("robot-long-link.toml").unwrap();
    std::fs::write(&robot_cfg, LONG_LINK_MONITOR).unwrap();
    let ball = scratch_file("stiff-ball.toml").unwrap();
    std::fs::write(&ball, STIFF_BALL).unwrap();
    let ball_s = ball.display().to_string();
    let op_cfg = scratch_file("operator-long-link.toml").unwrap();
    std::fs::write(&op_cfg, LOOSE_GRIP_OPERATOR).unwrap();
    let (intent_s, robot_s, op_s) = (
        intent.display().to_string(),
        robot_cfg.display().to_string(),
        op_cfg.display().to_string(),
    );
    let mut figures = Vec::new();
    for (label, extra) in [("on", &[][..]), ("off", &["--no-passivity"][..])] {
        let mut op_extra = vec!["--config", op_s.as_str()];
        op_extra.extend_from_slice(extra);
        let rows = haptic_run(&HapticRun {
            name: &format!("passivity_{label}"),
            intent: &intent_s,
            duration_s: 12.0,
            scenario: &ball_s,
            // A long link gets a longer stale limit than loopback's 20 ms (the proxy's own
            // scheduling adds jitter on top of the 50 ms).
            robot_extra: &["--config", robot_s.as_str(), "--stale-ms", "60"],
            operator_extra: &op_extra,
            delay_ms: Some(50.0),
        })
        .rows;
        let armed = rows.iter().filter(|r| r.armed).count();
        let (x_p2p, f_p2p, e_end, pc_ticks) = settle(&rows, 3.0);
        let f_max = rows
            .iter()
            .map(|r| r.force_hand_n.abs())
            .fold(0.0f64, f64::max);
        let x_max = rows
            .iter()
            .map(|r| r.device_m)
            .fold(f64::NEG_INFINITY, f64::max);
        let peak_robot = rows.iter().map(|r| r.robot_force_n).fold(0.0f64, f64::max);
        eprintln!(
            "FIGURES passivity {label} (100 ms round trip): armed ticks {armed}; last 3 s \
             peak-to-peak hand position {:.3} mm, hand force {f_p2p:.3} N; max hand force \
             {f_max:.3} N, max device x {:.2} mm, peak robot force {peak_robot:.1} N; energy at end \
             {e_end:.4} J; damping active {pc_ticks} ticks",
            x_p2p * 1e3,
            x_max * 1e3
        );
        figures.push((label, armed, x_p2p, f_p2p, f_max, peak_robot));
    }
    let (_, armed, x_p2p, f_p2p, f_max, peak_robot) = figures[0];
    assert!(armed > 8000, "with passivity: armed only {armed} ticks");
    assert!(
        peak_robot > 20.0,
        "with passivity: never in contact ({peak_robot} N)"
    );
    assert!(f_max <= 7.0 + 1e-9, "with passivity: force {f_max} N");
    assert!(
        x_p2p < 0.0005 && f_p2p < 0.5,
        "with passivity: not settled ({x_p2p} m, {f_p2p} N peak-to-peak)"
    );
}

#[test]
fn a_run_is_healthy_unless_the_robot_leaves_armed_before_the_farewell_stop() {
    use SafetyReason as R;
    use SafetyState as S;
    let run = |t: &[(SafetyState, SafetyReason)]| RunOutcome {
        rows: Vec::new(),
        transitions: t.to_vec(),
    };
    let healthy = run(&[
        (S::Armed, R::None),
        (S::Stopping, R::OperatorStop),
        (S::Holding, R::None),
    ]);
    assert_eq!(healthy.left_armed(), None);
    // A run whose link went Degraded after arming.
    let degraded = run(&[
        (S::Armed, R::None),
        (S::SpeedLimited, R::LinkDegraded),
        (S::Armed, R::None),
        (S::Stopping, R::OperatorStop),
    ]);
    assert_eq!(
        degraded.left_armed(),
        Some(&(S::SpeedLimited, R::LinkDegraded))
    );
    let stopped = run(&[(S::Armed, R::None), (S::Stopping, R::StaleCommand)]);
    assert_eq!(stopped.left_armed().map(|t| t.1), Some(R::StaleCommand));
    // Before arming nothing counts (the robot starts Disarmed).
    assert_eq!(
        run(&[(S::SpeedLimited, R::LinkDegraded), (S::Armed, R::None)]).left_armed(),
        None
    );
}
