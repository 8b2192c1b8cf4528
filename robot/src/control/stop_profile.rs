//! The setpoint of a category-2 stop: the velocity ramps from `v0` to zero at `decel`, and the
//! ramp is smoothed by up to two moving averages (boxcars) of lengths `T1` and `T2`.
//!
//! A plain trapezoid steps the setpoint's acceleration at the start and at the end of the
//! ramp; each step rings the modelled axis's lightly damped hydraulic mode (about 13–18 Hz, a
//! period of 55–77 ms). A moving average of length `T` has zeros at multiples of `1/T`, so
//! a boxcar near the mode's period cancels most of the ringing, and two of different lengths
//! widen that notch over the mode's range. The result is an S-curve: the velocity is
//! continuous and monotone, the deceleration never exceeds `decel` and ramps in and out over
//! `T1 + T2`. The price is distance: each boxcar delays the ramp by `T/2`, so the stop covers
//! `|v0|·(|v0|/(2·decel) + (T1 + T2)/2)` instead of `v0²/(2·decel)`.
//!
//! Closed form, so the profile does not depend on the tick (no buffer, no accumulated
//! error): with `v_tr` the trapezoid (constant `v0` before the stop, so the averages start
//! "full"), the boxcar of a function is the difference of its antiderivative over the window
//! divided by `T`, applied twice; the displacement is one more antiderivative. Each k-th
//! antiderivative of the trapezoid is a sum of truncated powers. Pure, no panic on any input.

/// One stop's profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopProfile {
    v0_mps: f64,
    decel_mps2: f64,
    shaper_s: [f64; 2],
    /// Length of the trapezoid's ramp [s].
    ramp_s: f64,
}

impl StopProfile {
    /// A stop from velocity `v0_mps` at `decel_mps2`, smoothed by boxcars of `shaper_s`
    /// seconds (0 = none). Non-finite or non-positive values are taken as "stop at once".
    pub fn new(v0_mps: f64, decel_mps2: f64, shaper_s: [f64; 2]) -> Self {
        let v0 = if v0_mps.is_finite() { v0_mps } else { 0.0 };
        let decel = if decel_mps2.is_finite() && decel_mps2 > 0.0 {
            decel_mps2
        } else {
            f64::INFINITY
        };
        let shaper = shaper_s.map(|t| if t.is_finite() && t > 0.0 { t } else { 0.0 });
        let ramp_s = if decel.is_finite() {
            v0.abs() / decel
        } else {
            0.0
        };
        Self {
            v0_mps: if decel.is_finite() { v0 } else { 0.0 },
            decel_mps2: decel,
            shaper_s: shaper,
            ramp_s,
        }
    }

    /// Time from the stop's start until the velocity is zero \[s\].
    pub fn duration_s(&self) -> f64 {
        if self.v0_mps == 0.0 {
            return 0.0;
        }
        self.ramp_s + self.shaper_s[0] + self.shaper_s[1]
    }

    /// Distance covered from the start to the end (signed, in the direction of `v0`) \[m\].
    pub fn distance_m(&self) -> f64 {
        self.at(self.duration_s()).0
    }

    /// Displacement from the start \[m\] and velocity [m/s] at `t_s` after the start
    /// (clamped to `[0, duration]`; exactly zero velocity from the end on).
    pub fn at(&self, t_s: f64) -> (f64, f64) {
        if self.v0_mps == 0.0 {
            return (0.0, 0.0);
        }
        let end = self.duration_s();
        let t = if t_s.is_finite() {
            t_s.clamp(0.0, end)
        } else {
            0.0
        };
        let disp = self.anti(&self.shaper_s, 1, t) - self.anti(&self.shaper_s, 1, 0.0);
        let v = if t >= end {
            0.0
        } else {
            self.anti(&self.shaper_s, 0, t)
        };
        (disp, v)
    }

    /// The `k`-th antiderivative of the trapezoid smoothed by the boxcars `shapers`, at `t`.
    fn anti(&self, shapers: &[f64], k: i32, t: f64) -> f64 {
        match shapers.split_last() {
            None => self.base(k, t),
            Some((&w, rest)) if w > 0.0 => {
                (self.anti(rest, k + 1, t) - self.anti(rest, k + 1, t - w)) / w
            }
            Some((_, rest)) => self.anti(rest, k, t),
        }
    }

    /// The `k`-th antiderivative of the trapezoid `v0 − sign(v0)·decel·(ramp(t) − ramp(t − T))`
    /// (`ramp(t) = max(t, 0)`), at `t`.
    fn base(&self, k: i32, t: f64) -> f64 {
        // k-th antiderivative of 1 is t^k/k!; of ramp(t) it is max(t,0)^(k+1)/(k+1)!.
        let fact = |n: i32| (1..=n).map(f64::from).product::<f64>();
        let pow = |x: f64, n: i32| x.powi(n) / fact(n);
        let ramp_k = |x: f64| if x > 0.0 { pow(x, k + 1) } else { 0.0 };
        let s = self.v0_mps.signum();
        self.v0_mps * pow(t, k) - s * self.decel_mps2 * (ramp_k(t) - ramp_k(t - self.ramp_s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_shaping_it_is_the_trapezoid() {
        let p = StopProfile::new(0.5, 4.0, [0.0, 0.0]);
        assert!((p.duration_s() - 0.125).abs() < 1e-15);
        assert!((p.distance_m() - 0.5 * 0.5 / 8.0).abs() < 1e-12);
        for k in 0..=125 {
            let t = k as f64 * 1e-3;
            let (x, v) = p.at(t);
            assert!((v - (0.5 - 4.0 * t).max(0.0)).abs() < 1e-12, "{t}: {v}");
            assert!((x - (0.5 * t - 2.0 * t * t)).abs() < 1e-12, "{t}: {x}");
        }
    }

    #[test]
    fn shaped_profile_is_smooth_monotone_and_bounded() {
        for (v0, decel, sh) in [
            (0.31, 8.0, [0.030, 0.045]),
            (-0.5, 8.0, [0.030, 0.045]),
            (0.2, 15.0, [0.065, 0.0]),
            (0.01, 8.0, [0.030, 0.045]), // ramp shorter than the shapers
        ] {
            let p = StopProfile::new(v0, decel, sh);
            let want = v0.abs() / decel + sh[0] + sh[1];
            assert!((p.duration_s() - want).abs() < 1e-12);
            let dist = v0.abs() * (v0.abs() / (2.0 * decel) + (sh[0] + sh[1]) / 2.0);
            assert!(
                (p.distance_m() * v0.signum() - dist).abs() < 1e-9,
                "{v0} {decel} {sh:?}: {} vs {dist}",
                p.distance_m()
            );
            let dt = 1e-4;
            let n = (p.duration_s() / dt).ceil() as usize + 10;
            let (mut x_prev, mut v_prev) = p.at(0.0);
            assert!((v_prev - v0).abs() < 1e-12, "starts at v0");
            assert_eq!(x_prev, 0.0);
            for i in 1..=n {
                let (x, v) = p.at(i as f64 * dt);
                // Never reverses, never exceeds the deceleration, position integrates v.
                assert!(v * v0.signum() >= -1e-12 && (v - v_prev) * v0.signum() <= 1e-12);
                assert!((v - v_prev).abs() <= decel * dt * (1.0 + 1e-6) + 1e-12);
                assert!((x - x_prev - 0.5 * (v + v_prev) * dt).abs() < 1e-9);
                (x_prev, v_prev) = (x, v);
            }
            assert_eq!(v_prev, 0.0, "ends at exactly zero");
            assert!((x_prev - p.distance_m()).abs() < 1e-15);
        }
    }

    #[test]
    fn degenerate_inputs_stop_at_once() {
        for p in [
            StopProfile::new(0.0, 8.0, [0.03, 0.045]),
            StopProfile::new(f64::NAN, 8.0, [0.03, 0.045]),
            StopProfile::new(0.3, 0.0, [0.03, 0.045]),
            StopProfile::new(0.3, f64::INFINITY, [f64::NAN, -1.0]),
        ] {
            assert_eq!(p.duration_s(), 0.0);
            assert_eq!(p.at(0.01), (0.0, 0.0));
        }
        let p = StopProfile::new(0.3, 8.0, [f64::NAN, -1.0]);
        assert_eq!(p, StopProfile::new(0.3, 8.0, [0.0, 0.0]));
        assert_eq!(p.at(f64::NAN), (0.0, 0.3));
    }
}
