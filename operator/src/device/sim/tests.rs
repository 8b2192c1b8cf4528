//! Tests of the simulated PHANTOM and the scripted hand.

use super::*;
use crate::device::BUTTON_2;
use crate::script::Script;
use proptest::prelude::*;

const DT_S: f64 = 1e-3;

fn dev(cfg: SimConfig, intent: Intent) -> SimPhantom {
    SimPhantom::new(cfg, intent).unwrap()
}

fn hold(pos_m: f64) -> Intent {
    Intent {
        motion: Script::Hold { pos_m },
        deadman: Deadman::Never,
        clutch: vec![],
        rearm_retry_s: None,
    }
}

/// Runs at 1 kHz to `t_end_s` with a constant force; returns the max |reading − intent|
/// on the mapped axis [mm] after `from_s`.
fn max_tracking_error_mm(d: &mut SimPhantom, t_end_s: f64, from_s: f64) -> f64 {
    let axis = d.config().axis;
    let mut worst: f64 = 0.0;
    let n = (t_end_s / DT_S).round() as usize;
    for i in 1..=n {
        let t = i as f64 * DT_S;
        let r = d.read(t).unwrap();
        if t >= from_s {
            let want_mm = d.intent().at(t).0 * 1e3;
            worst = worst.max((r.pos_mm[axis] - want_mm).abs());
        }
    }
    worst
}

fn in_box(p_mm: [f64; 3]) -> bool {
    let l = DeviceLimits::PHANTOM_PREMIUM_1_5;
    (0..3).all(|a| p_mm[a] >= l.workspace_min_mm[a] && p_mm[a] <= l.workspace_max_mm[a])
}

#[test]
fn tracks_slow_intent_in_free_space() {
    // While moving the error is about friction / stiffness (0.2 N / 600 N/m ≈ 0.33 mm), more
    // at the corners; the test prints it.
    let mut d = dev(
        SimConfig::default(),
        Intent::builtin("contact-slow", 1.0).unwrap(),
    );
    let e = max_tracking_error_mm(&mut d, 12.0, 0.0);
    eprintln!("contact-slow max tracking error {e:.3} mm");
    assert!(e < 1.0, "slow tracking error {e} mm");
    // The fast one (±200 mm/s, reversing in an instant) lags more.
    let mut d = dev(
        SimConfig::default(),
        Intent::builtin("contact-fast", 1.0).unwrap(),
    );
    let e = max_tracking_error_mm(&mut d, 3.0, 0.0);
    eprintln!("contact-fast max tracking error {e:.3} mm");
    assert!(e < 10.0, "fast tracking error {e} mm");
    // Each axis works as the mapped one.
    for axis in 0..3 {
        let cfg = SimConfig {
            axis,
            ..SimConfig::default()
        };
        let mut d = dev(cfg, Intent::builtin("sine", 0.5).unwrap());
        let e = max_tracking_error_mm(&mut d, 4.0, 0.0);
        eprintln!("sine axis {axis} max tracking error {e:.3} mm");
        assert!(e < 10.0, "axis {axis}: {e} mm");
        let s = d.state();
        for other in (0..3).filter(|&o| o != axis) {
            assert!(s.pos_m[other].abs() < 1e-9, "{:?}", s.pos_m);
        }
    }
}

#[test]
fn yields_by_force_over_stiffness() {
    // The yield is F/k (3 N against 600 N/m: 5 mm) within 2 %, on the mapped axis and off it.
    for (axis_f, f_n) in [(0usize, -3.0), (0, 2.0), (1, 3.0), (2, -1.5)] {
        let cfg = SimConfig::default();
        let k = if axis_f == cfg.axis {
            cfg.hand.stiffness_n_per_m
        } else {
            cfg.hand.off_axis_stiffness_n_per_m
        };
        let mut d = dev(cfg, hold(0.02));
        let mut f = [0.0; 3];
        f[axis_f] = f_n;
        d.command_force(f).unwrap();
        let mut r = d.read(0.0).unwrap();
        for i in 1..=4000 {
            r = d.read(i as f64 * DT_S).unwrap();
        }
        let rest_mm = if axis_f == 0 { 20.0 } else { 0.0 };
        let yield_mm = r.pos_mm[axis_f] - rest_mm;
        let want_mm = f_n / k * 1e3;
        eprintln!("axis {axis_f}, {f_n} N: yield {yield_mm:.4} mm (F/k {want_mm:.4} mm)");
        assert!(
            ((yield_mm - want_mm) / want_mm).abs() < 0.02,
            "yield {yield_mm} mm vs {want_mm} mm"
        );
    }
}

#[test]
fn reading_is_quantised() {
    let mut d = dev(SimConfig::default(), Intent::builtin("sine", 0.1).unwrap());
    d.command_force([0.3, -0.7, 1.1]).unwrap();
    let mut distinct = std::collections::BTreeSet::new();
    for i in 1..=2000 {
        let r = d.read(i as f64 * DT_S).unwrap();
        for p in r.pos_mm {
            let q = p / 0.007;
            assert!(
                (q - q.round()).abs() < 1e-6,
                "{p} mm is not a multiple of 0.007"
            );
        }
        distinct.insert((r.pos_mm[0] / 0.007).round() as i64);
        // The reading is the true position to within half a quantum.
        let s = d.state();
        assert!((r.pos_mm[0] - s.pos_m[0] * 1e3).abs() <= 0.0035 + 1e-9);
    }
    assert!(distinct.len() > 100);
}

#[test]
fn never_leaves_the_workspace() {
    let l = DeviceLimits::PHANTOM_PREMIUM_1_5;
    for axis in 0..3 {
        for sign in [1.0, -1.0] {
            let cfg = SimConfig {
                axis,
                ..SimConfig::default()
            };
            let mut d = dev(cfg, hold(sign * 1.0));
            d.command_force([sign * 7.0, sign * 7.0, sign * 7.0])
                .unwrap();
            let mut r = d.read(0.0).unwrap();
            for i in 1..=2000 {
                r = d.read(i as f64 * DT_S).unwrap();
                assert!(in_box(r.pos_mm), "{:?}", r.pos_mm);
                let s = d.state();
                assert!(in_box(s.pos_m.map(|x| x * 1e3)), "{:?}", s.pos_m);
            }
            // It sits on the stop.
            let stop = if sign > 0.0 {
                l.workspace_max_mm[axis]
            } else {
                l.workspace_min_mm[axis]
            };
            assert!((r.pos_mm[axis] - stop).abs() < 0.007, "{r:?}");
        }
    }
}

#[test]
fn backdrive_friction_holds_against_a_tiny_force() {
    let cfg = |_: ()| SimConfig {
        hand: HandConfig {
            stiffness_n_per_m: 0.0,
            off_axis_stiffness_n_per_m: 0.0,
            ..HandConfig::default()
        },
        ..SimConfig::default()
    };
    let travel_mm = |f_n: f64, friction_n: f64| {
        let mut c = cfg(());
        c.backdrive_friction_n = friction_n;
        let mut d = dev(c, hold(0.0));
        d.command_force([f_n, 0.0, 0.0]).unwrap();
        let r0 = d.read(0.0).unwrap();
        let mut r = r0;
        for i in 1..=1000 {
            r = d.read(i as f64 * DT_S).unwrap();
        }
        r.pos_mm[0] - r0.pos_mm[0]
    };
    // Over 1 s a force below the friction only creeps (the smoothing), one above it moves, and
    // without friction the small force moves freely; the test prints the distances.
    let tiny = travel_mm(0.1, 0.2);
    let moving = travel_mm(0.5, 0.2);
    let frictionless = travel_mm(0.1, 0.0);
    eprintln!(
        "1 s travel: 0.1 N {tiny:.3} mm, 0.5 N {moving:.3} mm, 0.1 N no friction {frictionless:.3} mm"
    );
    assert!(tiny.abs() < 0.6, "{tiny} mm");
    assert!(moving > 12.0, "{moving} mm");
    assert!(frictionless > 4.0, "{frictionless} mm");
}

#[test]
fn buttons_follow_deadman_and_clutch() {
    let intent = Intent::from_toml(Intent::EXAMPLE_TOML).unwrap();
    let mut d = dev(SimConfig::default(), intent);
    let at = |d: &mut SimPhantom, t: f64| d.read(t).unwrap().buttons;
    assert_eq!(at(&mut d, 0.0), 0);
    assert_eq!(at(&mut d, 0.699), 0);
    assert_eq!(at(&mut d, 0.7), BUTTON_1);
    assert_eq!(at(&mut d, 3.999), BUTTON_1);
    assert_eq!(at(&mut d, 4.0), BUTTON_1 | BUTTON_2);
    assert_eq!(at(&mut d, 4.999), BUTTON_1 | BUTTON_2);
    assert_eq!(at(&mut d, 5.0), BUTTON_1);
    assert_eq!(at(&mut d, 20.0), BUTTON_1);
    // Built-ins: pressed 0.8 s before the motion, not before 0.2 s; never clutched.
    for name in Intent::BUILTIN {
        let i = Intent::builtin(name, 1.5).unwrap();
        assert_eq!(i.deadman, Deadman::PressAt(0.7));
        assert_eq!(i.rearm_retry_s, Some(BUILTIN_RETRY_S));
        assert_eq!(i.buttons_at(0.69), 0);
        assert_eq!(i.buttons_at(0.7), BUTTON_1);
        assert_eq!(
            Intent::builtin(name, 0.5).unwrap().deadman,
            Deadman::PressAt(0.2)
        );
        // Motion starts at start_s from 0.
        assert_eq!(i.at(1.5).0, 0.0);
        assert_eq!(i.at(1.0), (0.0, 0.0));
    }
    assert!(Intent::builtin("spiral", 1.0).is_none());
    let slow = Intent::builtin("contact-slow", 1.0).unwrap();
    assert!((slow.at(6.0).0 - 0.05).abs() < 1e-12 && slow.at(11.0).0.abs() < 1e-12);
    let fast = Intent::builtin("contact-fast", 1.0).unwrap();
    assert!((fast.at(1.5).0 - 0.1).abs() < 1e-12 && fast.at(2.0).0.abs() < 1e-12);
    let sine = Intent::builtin("sine", 1.0).unwrap();
    assert!((sine.at(1.5).0 - 0.1).abs() < 1e-12);
    let held = Intent {
        deadman: Deadman::HeldThroughout,
        ..hold(0.0)
    };
    assert_eq!(held.buttons_at(0.0), BUTTON_1);
}

/// Reads at 1 kHz from `from_s` to `to_s` showing the robot not armed; returns the
/// instants [s] where the deadman bit changes.
fn deadman_edges(d: &mut SimPhantom, from_s: f64, to_s: f64, armed: bool) -> Vec<(f64, bool)> {
    let mut out = Vec::new();
    let mut last = None;
    let n = ((to_s - from_s) / DT_S).round() as u64;
    for k in 0..=n {
        let t = from_s + k as f64 * DT_S;
        let pressed = d.read(t).unwrap().buttons & BUTTON_1 != 0;
        if last != Some(pressed) {
            out.push(((t * 1e3).round() / 1e3, pressed));
            last = Some(pressed);
        }
        d.observe_robot(armed);
    }
    out
}

#[test]
fn patient_operator_presses_again_until_the_robot_arms() {
    let intent = Intent {
        deadman: Deadman::PressAt(0.7),
        rearm_retry_s: Some(1.5),
        ..hold(0.0)
    };
    let mut d = dev(SimConfig::default(), intent.clone());
    // Not armed: pressed at 0.7; seen held 1.5 s at 2.2, let go from the next reading
    // until 2.5; again at 4.0.
    let e = deadman_edges(&mut d, 0.0, 4.4, false);
    assert_eq!(
        e,
        vec![
            (0.0, false),
            (0.7, true),
            (2.201, false),
            (2.5, true),
            (4.001, false),
            (4.3, true)
        ]
    );
    assert_eq!(d.deadman_retries(), 2);
    // Armed from then on: held, no more retries, even if the robot disarms later
    // (a latched robot re-arms only on the operator's decision, not a script's).
    assert_eq!(deadman_edges(&mut d, 4.401, 5.0, true), vec![(4.401, true)]);
    assert_eq!(
        deadman_edges(&mut d, 5.001, 20.0, false),
        vec![(5.001, true)]
    );
    assert_eq!(d.deadman_retries(), 2);
    // At most MAX_RETRIES.
    let mut d = dev(SimConfig::default(), intent.clone());
    let e = deadman_edges(&mut d, 0.0, 60.0, false);
    assert_eq!(d.deadman_retries(), MAX_RETRIES);
    // Each cycle: held 1.5 s (to the millisecond tick), let go 0.3 s.
    let &(last_s, last_pressed) = e.last().unwrap();
    let expect_s = 0.7 + 1.8 * f64::from(MAX_RETRIES);
    assert!(last_pressed && (last_s - expect_s).abs() <= 0.011, "{e:?}");
    // No retry without the option, nor for a deadman held throughout or never pressed.
    for (deadman, retry) in [
        (Deadman::PressAt(0.7), None),
        (Deadman::HeldThroughout, Some(1.5)),
        (Deadman::Never, Some(1.5)),
    ] {
        let mut d = dev(
            SimConfig::default(),
            Intent {
                deadman,
                rearm_retry_s: retry,
                ..hold(0.0)
            },
        );
        let e = deadman_edges(&mut d, 0.0, 10.0, false);
        assert!(e.len() <= 2, "{deadman:?} {retry:?}: {e:?}");
        assert_eq!(d.deadman_retries(), 0);
    }
    // Bad values are refused.
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let i = Intent {
            rearm_retry_s: Some(bad),
            ..intent.clone()
        };
        assert_eq!(i.validate().unwrap_err().key, "rearm_retry_s");
    }
}

#[test]
fn comes_to_rest_without_energy_growth() {
    for axis in 0..3 {
        let cfg = SimConfig {
            axis,
            ..SimConfig::default()
        };
        let (m, k_on, k_off) = (
            cfg.hand.mass_kg,
            cfg.hand.stiffness_n_per_m,
            cfg.hand.off_axis_stiffness_n_per_m,
        );
        let mut d = dev(cfg, hold(0.0));
        d.set_state([0.03, -0.02, 0.01], [0.2, 0.1, -0.3]);
        let energy = |s: SimState| {
            (0..3)
                .map(|a| {
                    let k = if a == axis { k_on } else { k_off };
                    0.5 * m * s.vel_mps[a].powi(2) + 0.5 * k * s.pos_m[a].powi(2)
                })
                .sum::<f64>()
        };
        let e0 = energy(d.state());
        let mut prev = e0;
        for i in 1..=3000 {
            d.read(i as f64 * DT_S).unwrap();
            let e = energy(d.state());
            assert!(
                e <= prev * (1.0 + 1e-12) + 1e-15,
                "energy grew at step {i}: {prev} → {e}"
            );
            prev = e;
        }
        let s = d.state();
        eprintln!("axis {axis}: energy {e0:.3e} J → {prev:.3e} J in 3 s");
        assert!(prev < 1e-9 * e0, "{prev} of {e0}");
        assert!(s.pos_m.iter().all(|x| x.abs() < 1e-5), "{s:?}");
        assert!(s.vel_mps.iter().all(|v| v.abs() < 1e-4), "{s:?}");
    }
}

#[test]
fn time_backwards_nan_and_huge_gaps() {
    let mut d = dev(SimConfig::default(), Intent::builtin("sine", 0.0).unwrap());
    let r1 = d.read(0.3).unwrap();
    let s1 = d.state();
    assert_eq!(d.read(0.2).unwrap(), r1);
    assert_eq!(d.read(0.3).unwrap(), r1);
    assert_eq!(d.read(f64::NAN).unwrap(), r1);
    assert_eq!(d.read(f64::INFINITY).unwrap(), r1);
    assert_eq!(d.state(), s1);
    // A day's gap integrates only the last 0.1 s and ends near the intent.
    let r = d.read(86_400.25).unwrap();
    assert_eq!(d.state().t_s, 86_400.25);
    assert!(r.pos_mm.iter().all(|p| p.is_finite()));
    assert!(in_box(r.pos_mm));
    // Command clamped to 7 N, NaN counts as zero.
    d.command_force([30.0, 40.0, f64::NAN]).unwrap();
    let f = d.state().force_n;
    assert!((f[0] - 4.2).abs() < 1e-12 && (f[1] - 5.6).abs() < 1e-12 && f[2] == 0.0);
    assert_eq!(d.name(), "simulated PHANTOM Premium 1.5");
    assert_eq!(d.limits(), DeviceLimits::PHANTOM_PREMIUM_1_5);
}

#[test]
fn noise_is_seeded() {
    let run = |seed: u64| {
        let cfg = SimConfig {
            sensor_noise_mm: 0.05,
            seed,
            ..SimConfig::default()
        };
        let mut d = dev(cfg, hold(0.0));
        (1..=2000)
            .map(|i| d.read(i as f64 * DT_S).unwrap().pos_mm[1])
            .collect::<Vec<_>>()
    };
    let a = run(7);
    assert_eq!(a, run(7));
    assert_ne!(a, run(8));
    let mean = a.iter().sum::<f64>() / a.len() as f64;
    let sd = (a.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / a.len() as f64).sqrt();
    assert!(
        mean.abs() < 0.01 && (sd - 0.05).abs() < 0.01,
        "mean {mean}, sd {sd}"
    );
}

#[test]
fn intent_toml_round_trips_and_refuses_unknown_keys() {
    let i = Intent::from_toml(Intent::EXAMPLE_TOML).unwrap();
    assert_eq!(
        i,
        Intent {
            motion: Script::Waypoints {
                points: vec![[1.5, 0.0], [6.5, 0.05], [11.5, 0.0]]
            },
            deadman: Deadman::PressAt(0.7),
            clutch: vec![[4.0, 5.0]],
            rearm_retry_s: Some(1.5),
        }
    );
    let text = i.to_toml().unwrap();
    assert_eq!(Intent::from_toml(&text).unwrap(), i);
    for name in Intent::BUILTIN {
        for deadman in [
            Deadman::PressAt(0.2),
            Deadman::HeldThroughout,
            Deadman::Never,
        ] {
            let b = Intent {
                deadman,
                ..Intent::builtin(name, 1.25).unwrap()
            };
            assert_eq!(Intent::from_toml(&b.to_toml().unwrap()).unwrap(), b);
        }
    }
    let e = Intent::from_toml(&format!("speed = 2.0\n{}", Intent::EXAMPLE_TOML)).unwrap_err();
    assert!(e.contains("speed"), "{e}");
    let e = Intent::from_toml(&format!("{}scale = 2.0\n", Intent::EXAMPLE_TOML)).unwrap_err();
    assert!(e.contains("scale"), "{e}");
    let e = Intent::from_toml("clutch = []\n[motion]\nkind = \"hold\"\npos_m = 0.0\n").unwrap_err();
    assert!(e.contains("deadman_at_s"), "{e}");
    let e = Intent::from_toml(
        "deadman_at_s = 0.5\nclutch = [[5.0, 4.0]]\n[motion]\nkind = \"hold\"\npos_m = 0.0\n",
    )
    .unwrap_err();
    assert!(e.contains("clutch[0]"), "{e}");
    let e = Intent::from_toml(
        "deadman_at_s = 0.5\n[motion]\nkind = \"waypoints\"\npoints = [[2.0, 0.0], [1.0, 0.1]]\n",
    )
    .unwrap_err();
    assert!(e.contains("motion.points"), "{e}");
    let e = Intent::from_toml("deadman = \"never\"\n[motion]\nkind = \"hold\"\npos_m = nan\n")
        .unwrap_err();
    assert!(e.contains("motion.pos_m"), "{e}");
    // Embedded in a larger file, the same format.
    #[derive(Deserialize)]
    struct Outer {
        #[allow(dead_code)]
        intent: Intent,
    }
    let nested = format!(
        "[intent]\n{}",
        Intent::EXAMPLE_TOML.replace("[motion]", "[intent.motion]")
    );
    assert!(toml::from_str::<Outer>(&nested).is_ok());
}

#[test]
fn the_demo_intent_runs_its_steps_in_order_and_bad_sequences_are_named() {
    let i = Intent::from_toml(include_str!("../../../../deploy/demo/intent.toml")).unwrap();
    let at = |t: f64| i.at(t).0;
    assert_eq!(at(0.0), 0.0);
    assert!((at(6.5) - 0.05).abs() < 1e-12, "{}", at(6.5));
    assert!((at(13.0) + 0.045).abs() < 1e-12, "{}", at(13.0));
    // The sine takes over at 14 s from its centre, 80 mm amplitude at 0.5 Hz.
    assert!((at(14.0) + 0.09).abs() < 1e-12);
    assert!((at(14.5) - (-0.09 + 0.08)).abs() < 1e-12, "{}", at(14.5));
    assert!((at(15.5) - (-0.09 - 0.08)).abs() < 1e-12, "{}", at(15.5));
    assert!(i.deadman.pressed(0.7) && !i.deadman.pressed(0.6));
    assert_eq!(i.rearm_retry_s, Some(1.5));
    // It round-trips through the file format.
    assert_eq!(Intent::from_toml(&i.to_toml().unwrap()).unwrap(), i);
    let bad = |motion: &str| {
        Intent::from_toml(&format!("deadman_at_s = 0.5\n[motion]\n{motion}")).unwrap_err()
    };
    let e = bad("kind = \"sequence\"\nsteps = []\n");
    assert!(e.contains("`motion.steps` must not be empty"), "{e}");
    let e = bad(
        "kind = \"sequence\"\nsteps = [{ from_s = 2.0, motion = { kind = \"hold\", pos_m = 0.0 } }, { from_s = 1.0, motion = { kind = \"hold\", pos_m = 0.0 } }]\n",
    );
    assert!(
        e.contains("`motion.steps[1].from_s` must not decrease"),
        "{e}"
    );
    let e = bad(
        "kind = \"sequence\"\nsteps = [{ from_s = 0.0, motion = { kind = \"sine\", center_m = 0.0, amplitude_m = 0.1, freq_hz = -1.0 } }]\n",
    );
    assert!(e.contains("motion.steps[0].motion.freq_hz"), "{e}");
    let e = bad(
        "kind = \"sequence\"\nsteps = [{ from_s = 0.0, motion = { kind = \"hold\", pos_m = 0.0, speed = 1.0 } }]\n",
    );
    assert!(e.contains("speed"), "{e}");
}

#[test]
fn invalid_config_names_the_key() {
    let bad = |cfg: SimConfig, key: &str| {
        let e = SimPhantom::new(cfg, hold(0.0)).unwrap_err();
        assert!(matches!(e, DeviceError::Config(_)), "{e}");
        assert!(e.to_string().contains(key), "{e} should name {key}");
    };
    let base = SimConfig::default;
    let hand = |h: HandConfig| SimConfig { hand: h, ..base() };
    bad(
        hand(HandConfig {
            mass_kg: -0.4,
            ..HandConfig::default()
        }),
        "hand.mass_kg",
    );
    bad(
        hand(HandConfig {
            stiffness_n_per_m: f64::NAN,
            ..HandConfig::default()
        }),
        "hand.stiffness_n_per_m",
    );
    bad(
        hand(HandConfig {
            off_axis_damping_n_s_per_m: -1.0,
            ..HandConfig::default()
        }),
        "hand.off_axis_damping_n_s_per_m",
    );
    bad(SimConfig { axis: 3, ..base() }, "axis");
    bad(
        SimConfig {
            substeps: 0,
            ..base()
        },
        "substeps",
    );
    bad(
        SimConfig {
            resolution_mm: 0.0,
            ..base()
        },
        "resolution_mm",
    );
    bad(
        SimConfig {
            backdrive_friction_n: f64::INFINITY,
            ..base()
        },
        "backdrive_friction_n",
    );
    bad(
        SimConfig {
            sensor_noise_mm: -0.1,
            ..base()
        },
        "sensor_noise_mm",
    );
    let e = SimPhantom::new(base(), hold(f64::NAN)).unwrap_err();
    assert!(e.to_string().contains("motion.pos_m"), "{e}");
    // TOML: defaults fill in, unknown keys are refused by name.
    let c: SimConfig = toml::from_str("axis = 1\n[hand]\nmass_kg = 0.5\n").unwrap();
    assert_eq!(c.axis, 1);
    assert_eq!(c.hand.mass_kg, 0.5);
    assert_eq!(c.hand.stiffness_n_per_m, 600.0);
    assert_eq!(c.resolution_mm, 0.007);
    let e = toml::from_str::<SimConfig>("axes = 1\n").unwrap_err();
    assert!(e.to_string().contains("axes"), "{e}");
    let e = toml::from_str::<SimConfig>("[hand]\ngrip = 1\n").unwrap_err();
    assert!(e.to_string().contains("grip"), "{e}");
    let round: SimConfig = toml::from_str(&toml::to_string(&base()).unwrap()).unwrap();
    assert_eq!(round, base());
    assert!(base().validate().is_ok());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn random_forces_stay_finite_and_inside(
        axis in 0usize..3,
        hold_m in -1.0f64..1.0,
        steps in proptest::collection::vec(
            (-7.0f64..7.0, -7.0f64..7.0, -7.0f64..7.0, 1e-4f64..0.02),
            1..400,
        ),
        noise in prop_oneof![Just(0.0), 0.0f64..0.1],
        seed in any::<u64>(),
    ) {
        let cfg = SimConfig { axis, sensor_noise_mm: noise, seed, ..SimConfig::default() };
        let mut d = dev(cfg, hold(hold_m));
        let mut t = 0.0;
        for (fx, fy, fz, dt) in steps {
            d.command_force([fx, fy, fz]).unwrap();
            t += dt;
            let r = d.read(t).unwrap();
            let s = d.state();
            prop_assert!(r.pos_mm.iter().all(|p| p.is_finite()));
            prop_assert!(in_box(r.pos_mm), "{:?}", r.pos_mm);
            prop_assert!(s.pos_m.iter().chain(&s.vel_mps).chain(&s.hand_force_n).all(|v| v.is_finite()));
            prop_assert!(in_box(s.pos_m.map(|x| x * 1e3)), "{:?}", s.pos_m);
            let f = s.force_n;
            prop_assert!((f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt() <= 7.0 + 1e-9);
        }
    }
}
