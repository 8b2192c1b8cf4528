//! The numbers a correct model reproduces (MODEL.md §1).

use super::model::ix;
use super::*;

fn model_no_fric_no_leak() -> HydraulicModel {
    HydraulicModel::with_options(
        HydraulicParams::default(),
        ModelOptions {
            friction: false,
            leakage: false,
        },
    )
}

/// The valve alone: a step in u; overshoot and peak time of us.
#[test]
fn valve_step_overshoot_and_peak_time() {
    let m = HydraulicModel::new(HydraulicParams::default());
    let mut s = m.rest_state(0.5);
    let inp = m.nominal_inputs(1.0);
    let h = 1e-6;
    let (mut peak, mut t_peak, mut t) = (0.0f64, 0.0, 0.0);
    let mut settled_at = 0.0;
    let k = m.params().valve.gain;
    while t < 0.04 {
        m.rk4_step(&mut s, &inp, &FreeSpace, h);
        t += h;
        if s.us_v() > peak {
            peak = s.us_v();
            t_peak = t;
        }
        if (s.us_v() - k).abs() > 0.02 * k {
            settled_at = t;
        }
    }
    let overshoot_pct = (peak / k - 1.0) * 100.0;
    let t_peak_ms = t_peak * 1e3;
    eprintln!(
        "valve step: overshoot {overshoot_pct:.3} %, peak {t_peak_ms:.3} ms, 2 % settling {:.2} ms",
        settled_at * 1e3
    );
    assert!(
        (overshoot_pct - 12.0).abs() <= 0.3,
        "overshoot {overshoot_pct} %"
    );
    assert!((t_peak_ms - 7.87).abs() <= 0.1, "peak at {t_peak_ms} ms");
    // MODEL.md's "≈ 14.9 ms" is the envelope estimate 4/(ζ·ωn); the response itself leaves
    // the 2 % band for the last time earlier.
    let envelope_ms = 4.0 / (m.params().valve.zeta * m.params().valve.wn_rad_s) * 1e3;
    assert!((envelope_ms - 14.9).abs() < 0.05, "{envelope_ms}");
    assert!(
        settled_at * 1e3 <= envelope_ms && settled_at * 1e3 > 10.0,
        "settling {} ms",
        settled_at * 1e3
    );
}

fn steady_velocity(m: &HydraulicModel, u_v: f64, x0_m: f64) -> (f64, HydraulicState) {
    let mut s = m.rest_state(x0_m);
    let inp = m.nominal_inputs(u_v);
    let mut v_sum = 0.0;
    let mut n = 0;
    for k in 0..400 {
        m.advance(&mut s, &inp, &FreeSpace, 1e-3);
        if k >= 300 {
            v_sum += s.v_mps();
            n += 1;
        }
    }
    (v_sum / f64::from(n), s)
}

#[test]
fn steady_velocity_at_full_opening_matches_the_formula() {
    let m = model_no_fric_no_leak();
    let p = m.params();
    let (a1, a2) = (p.cylinder.a1_m2, p.cylinder.a2_m2);
    let (ps, pt) = (p.supply.ps_pa, p.supply.pt_pa);
    let c = p.valve.gain * p.valve.cs_m3_per_s_v_sqrt_pa * 10.0;
    let denom = a1.powi(3) + a2.powi(3);
    let v_ext = c * ((a1 * ps - a2 * pt) / denom).sqrt();
    let v_ret = c * ((a2 * ps - a1 * pt) / denom).sqrt();
    assert!((v_ext - 1.293).abs() < 1e-3, "formula gives {v_ext}");
    assert!((v_ret - 0.925).abs() < 1e-3, "mirror formula gives {v_ret}");

    let (v, s) = steady_velocity(&m, 10.0, 0.05);
    eprintln!(
        "extend: {v:.5} m/s vs {v_ext:.5} ({:+.3} %)",
        (v / v_ext - 1.0) * 100.0
    );
    assert!((v / v_ext - 1.0).abs() < 0.01, "extend {v} vs {v_ext}");
    assert!(s.x_m() < 1.0, "still inside the stroke while measuring");

    let (v, s) = steady_velocity(&m, -10.0, 0.95);
    eprintln!(
        "retract: {v:.5} m/s vs {:.5} ({:+.3} %)",
        -v_ret,
        (-v / v_ret - 1.0) * 100.0
    );
    assert!((-v / v_ret - 1.0).abs() < 0.01, "retract {v} vs {v_ret}");
    assert!(s.x_m() > 0.0);
}

/// `G(p) = ∫₀^p dp'/β(p')` by composite Simpson.
fn g_of_p(m: &HydraulicModel, p_pa: f64) -> f64 {
    let n = 20_000;
    let h = p_pa / f64::from(n);
    let f = |p: f64| 1.0 / m.bulk_modulus_pa(p);
    let mut sum = f(0.0) + f(p_pa);
    for i in 1..n {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        sum += w * f(f64::from(i) * h);
    }
    sum * h / 3.0
}

/// A closed valve and no leakage: no oil enters or leaves a chamber, so its oil mass is
/// constant: `V(x)·exp(G(p))` is invariant (dρ/ρ = dp/β). The swept volume `A·Δx` must be
/// matched by the compression of the oil in each chamber. The paper's printed sign for
/// chamber 2 (`−A2·ẋ`) breaks this by `2·A2·Δx`.
#[test]
fn volume_balance_with_a_closed_valve() {
    let m = HydraulicModel::with_options(
        HydraulicParams::default(),
        ModelOptions {
            friction: true,
            leakage: false,
        },
    );
    // Unbalanced pressures, valve centred: the piston moves by compressing the oil.
    let mut s = HydraulicState::new(0.0, 0.0, 0.5, 0.0, 8e6, 5e6, 0.0);
    let inp = m.nominal_inputs(0.0);
    let inv = |s: &HydraulicState| {
        let (v1, v2) = m.volumes_m3(s.x_m());
        (
            v1 * g_of_p(&m, s.p1_pa()).exp(),
            v2 * g_of_p(&m, s.p2_pa()).exp(),
        )
    };
    let (i1_0, i2_0) = inv(&s);
    let x0 = s.x_m();
    let mut max_dx: f64 = 0.0;
    for _ in 0..300 {
        m.advance(&mut s, &inp, &FreeSpace, 1e-3);
        max_dx = max_dx.max((s.x_m() - x0).abs());
    }
    let (i1, i2) = inv(&s);
    // In volume units: the oil volume each chamber would hold at p = 0.
    let err1 = (i1 - i1_0).abs();
    let err2 = (i2 - i2_0).abs();
    let a2_dx = m.params().cylinder.a2_m2 * (s.x_m() - x0).abs();
    eprintln!(
        "closed valve: moved {:.3} mm, chamber errors {err1:.2e} / {err2:.2e} m³, A2·Δx = {a2_dx:.2e} m³",
        max_dx * 1e3
    );
    assert!(
        max_dx > 1e-4,
        "the piston must actually move for the test to mean anything"
    );
    assert!(err1 < 1e-9 && err2 < 1e-9, "{err1:e} {err2:e}");
    assert!(a2_dx > 100.0 * 1e-9, "the sign error would be visible");
}

/// 10 s of saturating random input: finite, inside the stroke ±1 mm, pressures in range.
#[test]
fn saturating_random_input_stays_bounded() {
    use rand::{Rng, SeedableRng};
    let m = HydraulicModel::new(HydraulicParams::default());
    for seed in 0..4u64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut s = m.rest_state(0.5);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let mut u = 0.0;
        for k in 0..10_000 {
            if k % 50 == 0 {
                // Mostly saturated: ±10 V, occasionally beyond the clamp.
                u = if rng.random_bool(0.5) { 15.0 } else { -15.0 } * rng.random_range(0.7..1.0);
            }
            m.advance(&mut s, &m.nominal_inputs(u), &FreeSpace, 1e-3);
            assert!(s.is_finite(), "seed {seed}: non-finite at tick {k}: {s:?}");
            lo = lo.min(s.x_m());
            hi = hi.max(s.x_m());
            assert!((0.0..=16e6).contains(&s.p1_pa()) && (0.0..=16e6).contains(&s.p2_pa()));
        }
        eprintln!(
            "seed {seed}: x in [{:.4} mm, {:.4} mm from L]",
            lo * 1e3,
            (hi - 1.0) * 1e3
        );
        assert!(
            lo > -1e-3 && hi < 1.0 + 1e-3,
            "seed {seed}: x in [{lo}, {hi}]"
        );
        assert!(
            lo < 0.01 || hi > 0.99,
            "the input must drive the piston into a stop"
        );
    }
}

#[test]
fn rest_state_is_in_balance_and_stays_put() {
    let m = HydraulicModel::with_options(
        HydraulicParams::default(),
        ModelOptions {
            friction: true,
            leakage: false,
        },
    );
    let mut s = m.rest_state(0.3);
    let a = &m.params().cylinder;
    assert!((s.p1_pa() * a.a1_m2 - s.p2_pa() * a.a2_m2).abs() < 1e-6);
    for _ in 0..100 {
        m.advance(&mut s, &m.nominal_inputs(0.0), &FreeSpace, 1e-3);
    }
    assert!((s.x_m() - 0.3).abs() < 1e-12, "{}", s.x_m());
    assert!(s.0[ix::V].abs() < 1e-12, "{}", s.0[ix::V]);
}

#[test]
fn bulk_modulus_is_natural_log_and_clamped_at_zero() {
    let m = HydraulicModel::new(HydraulicParams::default());
    let b = m.bulk_modulus_pa(14e6);
    let expect = 0.3102 * 1.8e9 * (49.18 * 0.5 + 1.843f64).ln();
    assert!((b - expect).abs() < 1e-3);
    assert_eq!(m.bulk_modulus_pa(-1e6), m.bulk_modulus_pa(0.0));
}
