#![allow(clippy::unwrap_used, clippy::panic)] // a test harness: failing loudly is the point
//! The controlled stops on the emulated rig, without a network: the loop's own composition
//! ([`ServoLoop::step`], what the 1 kHz loop calls: tick, end of control, plant), ticked at
//! 1 kHz in simulated time.
//!
//! - A stale command: the command stream stops mid-motion; the robot must detect it within
//!   stale_ms + one tick, stand still within 200 ms and not move past the hold point by more
//!   than 2 mm.
//! - A stop request (the loop's shutdown path): mid-motion the station is asked to end; the
//!   axis must stop (ShutdownStop) and stand still within the same 200 ms, then the loop's
//!   end of control ends it and the valve is centred (`Plant::safe_state`); a second
//!   request during the stop centres the valve at once.

use teleop_common::shutdown::StopCause;
use teleop_robot::control::damping::DampingConfig;
use teleop_robot::control::safety::{
    CommandView, LinkState, SafetyConfig, SafetyReason, SafetyState,
};
use teleop_robot::control::servo::StopServoConfig;
use teleop_robot::control::servo_loop::{LoopInput, ServoLoop};
use teleop_robot::control::shutdown::{ShutdownConfig, ShutdownFigures, ShutdownOutcome};
use teleop_robot::control::stop_report::{StopFigures, StopObserver};
use teleop_robot::control::tick::{TickConfig, TickInput};
use teleop_robot::control::{Gains, PidConfig};
use teleop_robot::hydraulics::{HydraulicParams, ModelOptions};
use teleop_robot::plant::{EmulatedRig, Plant, RigConfig, Scenario};

const DT: f64 = 1e-3;
/// The loop's settle window (`shutdown.settle_ms`, 50 ms) in ticks.
const SETTLE_TICKS: usize = 50;

/// How the run is ended.
#[derive(Debug, Clone, Copy, PartialEq)]
enum End {
    /// The command stream stops at this time.
    StaleAt(f64),
    /// A stop request at this time (and a second one this much later, if any).
    RequestAt(f64, Option<f64>),
}

/// What a run saw.
#[derive(Debug)]
struct Run {
    /// Reason of the transition to Stopping.
    reason: SafetyReason,
    /// From the end of the stream (or the request) to Stopping [ms].
    detect_ms: f64,
    /// Distance from where the piston was when the stop began to the farthest point [m].
    dist_m: f64,
    /// The stop figures on the rig's true motion (its excursion and distance up to the end
    /// of control, when there was one: after it the centred valve lets the piston drift by
    /// leakage, which the test after_the_end_of_control_… measures).
    figures: StopFigures,
    /// The loop's end of control (requests only).
    shutdown: Option<ShutdownFigures>,
    /// The largest true speed (over 10 ms) in the settle window before the valve was
    /// centred [m/s].
    v_settle_max_mps: f64,
    /// The rig after the loop ended.
    rig: EmulatedRig,
}

fn rig(scenario: &str) -> EmulatedRig {
    EmulatedRig::new(
        &HydraulicParams::default(),
        RigConfig::default(),
        ModelOptions::default(),
        &Scenario::load(scenario).unwrap(),
        3,
    )
}

fn tick_config() -> TickConfig {
    let p = HydraulicParams::default().cylinder;
    TickConfig {
        period_s: DT,
        safety: SafetyConfig::default(),
        pid: PidConfig::default(),
        damping: DampingConfig::default(),
        stop_servo: StopServoConfig::default(),
        areas_m2: (p.a1_m2, p.a2_m2),
    }
}

/// The operator's hand: mid-stroke, then a 0.1 m, 0.5 Hz sine from 1 s (0.31 m/s at its
/// zero crossings); the deadman pressed from 0.6 s.
fn intent(t: f64) -> (f64, f64, bool) {
    let w = std::f64::consts::TAU * 0.5;
    let (pos, vel) = if t < 1.0 {
        (0.5, 0.0)
    } else {
        (
            0.5 + 0.1 * (w * (t - 1.0)).sin(),
            0.1 * w * (w * (t - 1.0)).cos(),
        )
    };
    (pos, vel, t > 0.6)
}

/// The operator's command of tick `k` at `t` s ([`intent`]).
fn command_at(k: usize, t: f64) -> CommandView {
    let (pos, vel, deadman) = intent(t);
    CommandView {
        seq: k as u64,
        setpoint_pos_m: pos,
        setpoint_vel_mps: vel,
        deadman,
        stop_request: false,
    }
}

/// The loop's input at tick `k` (`t` s): the newest command `cmd`, last fresh at
/// `last_cmd_s`, and `requests` stop requests.
fn input(
    t: f64,
    cmd: Option<CommandView>,
    last_cmd_s: f64,
    requests: u32,
    gains: Gains,
) -> LoopInput {
    LoopInput {
        t_s: t,
        tick: TickInput {
            now_s: t,
            command: cmd.map(|c| (c, last_cmd_s)),
            link: LinkState::Healthy,
            peer_alive: true,
            shutdown: false,
        },
        requests,
        cause: StopCause::Sigterm,
        gains,
    }
}

fn servo_loop() -> ServoLoop {
    ServoLoop::new(&tick_config(), ShutdownConfig::default(), 0.5)
}

/// The run's result once the stop's figures are in: `stopping` is (reason, detection time
/// \[ms\], position where the stop began \[m\]).
fn finished(
    stopping: (SafetyReason, f64, f64),
    figures: StopFigures,
    shutdown: Option<ShutdownFigures>,
    v_settle_max_mps: f64,
    rig: EmulatedRig,
) -> Run {
    let (reason, detect_ms, x0_m) = stopping;
    Run {
        reason,
        detect_ms,
        dist_m: (figures.hold_m - x0_m).abs() + figures.past_hold_m,
        figures,
        shutdown,
        v_settle_max_mps,
        rig,
    }
}

fn run(scenario: &str, gains: Gains, end: End) -> Run {
    let mut rig = rig(scenario);
    let mut servo = servo_loop();
    let mut obs = StopObserver::new(0.002, 0.05, 0.6);
    let mut last_cmd_s = 0.0;
    let mut cmd = None;
    let mut hold = None;
    let mut stopping: Option<(SafetyReason, f64, f64)> = None;
    let mut ended: Option<ShutdownFigures> = None;
    let mut at_safe: Option<StopFigures> = None;
    let mut recent_x = std::collections::VecDeque::with_capacity(SETTLE_TICKS + 1);
    let mut v_settle_max_mps = f64::NAN;
    let (end_at, second_at) = match end {
        End::StaleAt(t) => (t, None),
        End::RequestAt(t, second) => (t, second.map(|d| t + d)),
    };
    for k in 0..((end_at + 1.5) / DT) as usize {
        let t = k as f64 * DT;
        if ended.is_some() {
            // After the end of control the loop is gone; the rig, stepped on with whatever
            // command, keeps its valve centred.
            let truth = rig.truth().unwrap().state;
            if let Some(figures) = obs.update(t, truth.x_m(), truth.v_mps(), hold) {
                // Judged up to the end of control: the loop must not centre the valve
                // before the piston stands still.
                let figures = at_safe.unwrap_or(figures);
                return finished(stopping.unwrap(), figures, ended, v_settle_max_mps, rig);
            }
            rig.step(10.0, DT).unwrap();
            continue;
        }
        if matches!(end, End::RequestAt(..)) || t < end_at {
            last_cmd_s = t;
            cmd = Some(command_at(k, t));
        }
        let requests = match end {
            End::RequestAt(..) if second_at.is_some_and(|s| t >= s - 1e-9) => 2,
            End::RequestAt(..) if t >= end_at - 1e-9 => 1,
            _ => 0,
        };
        let step = servo.step(&mut rig, &input(t, cmd, last_cmd_s, requests, gains));
        let truth = step.truth.unwrap().state;
        if let Some((_, to, reason)) = step.out.safety.transition {
            if to == SafetyState::Stopping {
                let detect_ms = (t - end_at) * 1e3;
                obs.start(t, truth.x_m(), truth.v_mps(), detect_ms);
                stopping = Some((reason, detect_ms, truth.x_m()));
            }
            if to == SafetyState::Holding {
                hold = Some(step.out.safety.setpoint_m);
            }
        }
        let f = obs.update(t, truth.x_m(), truth.v_mps(), hold);
        if recent_x.len() == SETTLE_TICKS + 1 {
            recent_x.pop_front();
        }
        recent_x.push_back(truth.x_m());
        if step.end.is_some() {
            ended = step.end;
            assert!(step.valve_centred && rig.is_safe());
            at_safe = obs.snapshot();
            // The true speed over 10 ms, as the loop smooths the measured one.
            v_settle_max_mps = (10..recent_x.len())
                .map(|i| (recent_x[i] - recent_x[i - 10]).abs() / (10.0 * DT))
                .fold(0.0, f64::max);
        }
        if let Some(figures) = f {
            let figures = at_safe.unwrap_or(figures);
            return finished(stopping.unwrap(), figures, ended, v_settle_max_mps, rig);
        }
    }
    panic!("no stop observed");
}

/// The tracking gains the stop must work after: the paper's A and G and a stiff set.
const GAINS: [Gains; 3] = [
    Gains::PAPER_A,
    Gains::PAPER_G,
    Gains {
        k1: 200.0,
        k2: 0.0,
        k3: 0.5,
    },
];

/// Stop instants over a period of the 0.31 m/s sine (zero crossings, peaks and between).
const STOP_AT_S: [f64; 13] = [
    3.0, 3.1, 3.15, 3.25, 3.4, 3.5, 3.6, 3.65, 3.75, 3.9, 4.02, 4.2, 4.4,
];

/// Checks detection, distance and the overrun past the hold point of one stop.
fn check_stop(label: &str, r: &Run) {
    let f = &r.figures;
    eprintln!(
        "{label}: {:?} detect {:.0} ms, standstill {:.0} ms, past hold {:.2} mm, stopping distance {:.1} mm",
        r.reason,
        r.detect_ms,
        f.standstill_ms,
        f.past_hold_m * 1e3,
        r.dist_m * 1e3
    );
    // The shaped stop covers |v|·(|v|/2a + (T1+T2)/2) = 17.6 mm from 0.31 m/s on the
    // setpoint, plus the piston's lag; 22 mm bounds both.
    assert!(r.dist_m <= 0.022, "stopping distance {} mm", r.dist_m * 1e3);
    assert!(
        f.past_hold_m <= 0.002,
        "{} mm past the hold point",
        f.past_hold_m * 1e3
    );
}

/// Runs every gain set × stop instant on `scenario` ending with `end(stop_at)`; returns the
/// longest standstill time [ms].
fn worst_standstill_ms(scenario: &str, end: impl Fn(f64) -> End) -> f64 {
    let mut worst_ms: f64 = 0.0;
    for gains in GAINS {
        for stop_at in STOP_AT_S {
            let r = run(scenario, gains, end(stop_at));
            check_stop(&format!("{scenario} {gains} stop at {stop_at} s"), &r);
            let standstill_ms = match end(stop_at) {
                End::StaleAt(_) => {
                    assert_eq!(r.reason, SafetyReason::StaleCommand);
                    assert!(
                        r.detect_ms <= 20.0 + 1.0 + 1e-9,
                        "detection {} ms",
                        r.detect_ms
                    );
                    assert!(
                        !r.figures.standstill_ms.is_nan(),
                        "never still within 600 ms"
                    );
                    r.figures.standstill_ms
                }
                End::RequestAt(..) => {
                    assert_eq!(r.reason, SafetyReason::ShutdownStop);
                    // The request is seen on its own tick.
                    assert!(r.detect_ms.abs() < 1e-6, "detection {} ms", r.detect_ms);
                    let s = r.shutdown.unwrap();
                    assert_eq!(s.outcome, ShutdownOutcome::Controlled, "{s:?}");
                    assert_eq!(s.state_at_request, SafetyState::Armed);
                    // The loop judged the standstill on the measured position (its speed
                    // over 10 ms); over that settle window the true speed over 10 ms stayed
                    // below the 2 mm/s threshold (+0.5 mm/s: the sensor's noise).
                    assert!(
                        r.v_settle_max_mps <= 0.0025,
                        "true speed up to {} mm/s in the settle window: {s:?}",
                        r.v_settle_max_mps * 1e3
                    );
                    assert!(r.rig.is_safe());
                    assert_eq!(r.rig.applied_u_v(), 0.0);
                    s.standstill_ms.unwrap()
                }
            };
            worst_ms = worst_ms.max(standstill_ms);
        }
    }
    worst_ms
}

#[test]
fn stale_command_stop_on_the_emulated_rig() {
    // Nominal supply: the required bound, standstill within 200 ms.
    let nominal_ms = worst_standstill_ms("sine", End::StaleAt);
    assert!(nominal_ms <= 200.0, "standstill after {nominal_ms} ms");
}

#[test]
fn stale_command_stop_at_half_supply_pressure() {
    // The supply falls to 50 % at 2 s (paper 5.2): the valve gives √2 less flow, the stop
    // settles more slowly; 300 ms is a regression bound.
    let half_ms = worst_standstill_ms("pressure-drop", End::StaleAt);
    assert!(half_ms <= 300.0, "standstill after {half_ms} ms");
}

#[test]
fn stop_request_is_a_controlled_stop_then_the_valve_centred() {
    // The same bound as for a lost link: standstill within 200 ms of the request.
    let ms = worst_standstill_ms("sine", |t| End::RequestAt(t, None));
    assert!(ms <= 200.0, "standstill after {ms} ms");
}

#[test]
fn after_the_end_of_control_the_valve_stays_centred_and_the_piston_still() {
    let r = run("sine", Gains::PAPER_A, End::RequestAt(3.25, None));
    let s = r.shutdown.unwrap();
    assert!(s.v_at_request_mps.abs() > 0.2, "{s:?}");
    let mut rig = r.rig;
    let x0 = rig.truth().unwrap().state.x_m();
    // Stepped on for a second with a full-opening command: the safe state ignores it.
    for _ in 0..1000 {
        rig.step(10.0, DT).unwrap();
        assert_eq!(rig.applied_u_v(), 0.0);
    }
    let st = rig.truth().unwrap().state;
    assert!(st.us_v().abs() < 0.01, "spool at {} V", st.us_v());
    // A centred, critically lapped valve holds the piston but for leakage: the emulated rig
    // has no load-holding valve, so it drifts (a hardware plant closes its own in
    // safe_state). The test bounds the drift to 2 mm in the first second, the standstill
    // speed (it prints the figure).
    let drift_m = (st.x_m() - x0).abs();
    eprintln!(
        "drift with the valve centred: {:.3} mm in 1 s",
        drift_m * 1e3
    );
    assert!(drift_m < 2e-3, "drifted {} mm", drift_m * 1e3);
}

#[test]
fn a_second_request_centres_the_valve_at_once() {
    // At the sine's zero crossing (fastest), a second request 30 ms into the stop.
    let r = run("sine", Gains::PAPER_G, End::RequestAt(3.5, Some(0.03)));
    let s = r.shutdown.unwrap();
    assert_eq!(s.outcome, ShutdownOutcome::Forced);
    assert_eq!(s.requests, 2);
    assert!((s.stop_ms - 30.0).abs() < 1.5, "{s:?}");
    assert!(r.rig.is_safe());
    assert_eq!(r.rig.applied_u_v(), 0.0);
}

/// The piston's true motion while the loop holds it after a stale-command stop at
/// `stop_at` s: the peak-to-peak of its position [m] and of the valve command [V] over the
/// last `judged_s` of `hold_s` in Holding.
fn hold_after_stale_stop(
    scenario: &str,
    gains: Gains,
    stop_at: f64,
    hold_s: f64,
    judged_s: f64,
) -> (f64, f64) {
    let mut rig = rig(scenario);
    let mut servo = servo_loop();
    let (mut last_cmd_s, mut cmd) = (0.0, None);
    let mut held_since = None;
    let (mut x_lo, mut x_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut u_lo, mut u_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for k in 0.. {
        let t = k as f64 * DT;
        if t < stop_at {
            last_cmd_s = t;
            cmd = Some(command_at(k, t));
        }
        let step = servo.step(&mut rig, &input(t, cmd, last_cmd_s, 0, gains));
        let out = &step.out;
        if out.safety.state == SafetyState::Holding {
            let since = *held_since.get_or_insert(t);
            if t - since >= hold_s {
                break;
            }
            if t - since >= hold_s - judged_s {
                let x = step.truth.unwrap().state.x_m();
                (x_lo, x_hi) = (x_lo.min(x), x_hi.max(x));
                (u_lo, u_hi) = (u_lo.min(out.u_v), u_hi.max(out.u_v));
            }
        } else {
            assert!(
                held_since.is_none(),
                "left Holding for {:?} at {t} s",
                out.safety.state
            );
            assert!(
                t < stop_at + 2.0,
                "not holding 2 s after the stream stopped"
            );
        }
    }
    (x_hi - x_lo, u_hi - u_lo)
}

#[test]
fn the_hold_after_a_stop_stays_still() {
    // A stop's hold lasts as long as the link stays down: the hold gains must hold the
    // piston still at rest whatever gains were tracking, not just bring it to a standstill
    // (a loop unstable at rest rings at the hydraulic mode, about 15 Hz, and grows into a
    // limit cycle over seconds). Judged over the last 2 s of 8 s in Holding.
    for scenario in ["sine", "pressure-drop"] {
        for gains in GAINS {
            for stop_at in [3.0, 3.5, 3.9] {
                let (x_pp_m, u_pp_v) = hold_after_stale_stop(scenario, gains, stop_at, 8.0, 2.0);
                eprintln!(
                    "{scenario} {gains} stop at {stop_at} s: held {:.4} mm peak to peak, valve {:.4} V",
                    x_pp_m * 1e3,
                    u_pp_v
                );
                assert!(
                    x_pp_m < 1e-4,
                    "{scenario} {gains} at {stop_at} s: {} mm",
                    x_pp_m * 1e3
                );
            }
        }
    }
}
