#![allow(clippy::unwrap_used, clippy::panic)] // a test harness: failing loudly is the point
//! The controlled stop on the emulated rig, without a network: the supervisor, the PID and
//! the plant ticked at 1 kHz in simulated time. The command stream stops mid-motion; the
//! robot must detect it within stale_ms + one tick, stand still within 200 ms and not move
//! past the hold point by more than 2 mm.

use teleop_robot::control::damping::DampingConfig;
use teleop_robot::control::safety::{
    CommandView, LinkState, SafetyConfig, SafetyInput, SafetyState, SafetySupervisor,
};
use teleop_robot::control::servo::{Servo, StopServoConfig};
use teleop_robot::control::stop_report::StopObserver;
use teleop_robot::control::{Gains, PidConfig};
use teleop_robot::hydraulics::{HydraulicParams, ModelOptions};
use teleop_robot::plant::{EmulatedRig, Plant, RigConfig, Scenario};

fn run(
    scenario: &str,
    gains: Gains,
    stop_at_s: f64,
) -> (f64, f64, teleop_robot::control::stop_report::StopFigures) {
    let sc = Scenario::load(scenario).unwrap();
    let mut rig = EmulatedRig::new(
        &HydraulicParams::default(),
        RigConfig::default(),
        ModelOptions::default(),
        &sc,
        3,
    );
    let cfg = SafetyConfig::default();
    let mut sup = SafetySupervisor::new(cfg, 0.5);
    let p = HydraulicParams::default().cylinder;
    let mut servo = Servo::new(
        PidConfig::default(),
        DampingConfig::default(),
        StopServoConfig::default(),
        (p.a1_m2, p.a2_m2),
    );
    let mut obs = StopObserver::new(0.002, 0.05, 0.6);
    let mut last_cmd_s = 0.0;
    let mut hold = None;
    let mut detect_ms = f64::NAN;
    let mut x0_m = f64::NAN;
    let dt = 1e-3;
    for k in 0..((stop_at_s + 1.0) / dt) as usize {
        let t = k as f64 * dt;
        let streaming = t < stop_at_s;
        if streaming {
            last_cmd_s = t;
        }
        let pos = if t < 1.0 {
            0.5
        } else {
            0.5 + 0.1 * (std::f64::consts::TAU * 0.5 * (t - 1.0)).sin()
        };
        let m = rig.measure();
        let out = sup.step(
            dt,
            &SafetyInput {
                now_s: t,
                command: Some(CommandView {
                    seq: k as u64,
                    setpoint_pos_m: pos,
                    setpoint_vel_mps: 0.0,
                    deadman: t > 0.6,
                    stop_request: false,
                }),
                command_age_s: t - last_cmd_s,
                link: LinkState::Healthy,
                peer_alive: true,
                x_m: m.x_m,
                v_mps: m.v_mps,
                sensors_ok: m.is_finite(),
            },
        );
        let truth = rig.truth().unwrap().state;
        if let Some((_, to, _)) = out.transition {
            if to == SafetyState::Stopping {
                detect_ms = (t - last_cmd_s) * 1e3;
                obs.start(t, truth.x_m(), truth.v_mps(), detect_ms);
                x0_m = truth.x_m();
            }
            if to == SafetyState::Holding {
                hold = Some(out.setpoint_m);
            }
        }
        if let Some(f) = obs.update(t, truth.x_m(), truth.v_mps(), hold) {
            // Distance from where the piston was when the stop began to the farthest point.
            let dist_m = (f.hold_m - x0_m).abs() + f.past_hold_m;
            return (detect_ms, dist_m, f);
        }
        let u = servo.update(&gains, &out, &m, dt);
        rig.step(u, dt).unwrap();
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

/// Runs every gain set × stop instant on `scenario`; checks detection, distance and the
/// overrun past the hold point, returns the longest standstill time [ms].
fn worst_standstill_ms(scenario: &str) -> f64 {
    let mut worst_ms: f64 = 0.0;
    for gains in GAINS {
        for stop_at in STOP_AT_S {
            let (detect_ms, dist_m, f) = run(scenario, gains, stop_at);
            eprintln!(
                "{scenario} {gains} stop at {stop_at} s: detect {detect_ms:.0} ms, standstill {:.0} ms, past hold {:.2} mm, stopping distance {:.1} mm",
                f.standstill_ms,
                f.past_hold_m * 1e3,
                dist_m * 1e3
            );
            assert!(detect_ms <= 20.0 + 1.0 + 1e-9, "detection {detect_ms} ms");
            // The shaped stop covers |v|·(|v|/2a + (T1+T2)/2) = 17.6 mm from 0.31 m/s on the
            // setpoint, plus the piston's lag: 18.6 mm measured at most.
            assert!(dist_m <= 0.022, "stopping distance {} mm", dist_m * 1e3);
            assert!(
                f.past_hold_m <= 0.002,
                "{} mm past the hold point",
                f.past_hold_m * 1e3
            );
            assert!(!f.standstill_ms.is_nan(), "never still within 600 ms");
            worst_ms = worst_ms.max(f.standstill_ms);
        }
    }
    worst_ms
}

#[test]
fn stale_command_stop_on_the_emulated_rig() {
    // Nominal supply: the bound, standstill within 200 ms (measured 73–193 ms).
    let nominal_ms = worst_standstill_ms("sine");
    assert!(nominal_ms <= 200.0, "standstill after {nominal_ms} ms");
}

#[test]
fn stale_command_stop_at_half_supply_pressure() {
    // The supply falls to 50 % at 2 s (paper 5.2): the valve gives √2 less flow, the stop
    // settles more slowly (measured at most 257 ms); a regression bound.
    let half_ms = worst_standstill_ms("pressure-drop");
    assert!(half_ms <= 300.0, "standstill after {half_ms} ms");
}
