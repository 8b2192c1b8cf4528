//! The valve orifice's signed square root, regularised near zero pressure drop.

/// Precomputed constants of the regularised orifice `q(dp)`.
///
/// `q(dp) = sign(dp)·sqrt(|dp|)` for `|dp| ≥ dp_tr`, and the C¹ polynomial
/// `dp·(3 − |dp|/dp_tr) / (2·sqrt(dp_tr))` below it: same value and slope at `dp_tr`, a finite
/// slope `3/(2·sqrt(dp_tr))` at zero, odd in `dp`. The finite slope keeps the pressure equations
/// from becoming stiff when a chamber pressure approaches the supply or tank pressure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Orifice {
    pub(super) dp_tr_pa: f64,
    pub(super) inv_dp_tr: f64,
    pub(super) half_inv_sqrt_dp_tr: f64,
}

impl Orifice {
    /// An orifice with transition pressure `dp_tr_pa` (> 0, checked by the parameter file).
    pub fn new(dp_tr_pa: f64) -> Self {
        Self {
            dp_tr_pa,
            inv_dp_tr: 1.0 / dp_tr_pa,
            half_inv_sqrt_dp_tr: 0.5 / dp_tr_pa.sqrt(),
        }
    }

    /// The transition pressure \[Pa\].
    pub fn dp_tr_pa(&self) -> f64 {
        self.dp_tr_pa
    }

    /// `q(dp)` [Pa^½].
    #[inline(always)]
    pub fn q(&self, dp_pa: f64) -> f64 {
        let a = dp_pa.abs();
        if a >= self.dp_tr_pa {
            a.sqrt().copysign(dp_pa)
        } else {
            dp_pa * (3.0 - a * self.inv_dp_tr) * self.half_inv_sqrt_dp_tr
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DP_TR: f64 = 1e5;

    #[test]
    fn matches_sqrt_above_transition() {
        let o = Orifice::new(DP_TR);
        for dp in [1e5, 2e5, 1e6, 1.4e7] {
            assert!((o.q(dp) - f64::sqrt(dp)).abs() < 1e-9);
            assert!((o.q(-dp) + f64::sqrt(dp)).abs() < 1e-9);
        }
        assert_eq!(o.q(0.0), 0.0);
    }

    #[test]
    fn slope_is_finite_at_zero() {
        let o = Orifice::new(DP_TR);
        let h = 1e-3;
        let slope = (o.q(h) - o.q(-h)) / (2.0 * h);
        assert!((slope - 1.5 / DP_TR.sqrt()).abs() < 1e-9, "{slope}");
    }

    proptest! {
        #[test]
        fn odd_symmetry(dp in -2e7f64..2e7) {
            let o = Orifice::new(DP_TR);
            prop_assert_eq!(o.q(-dp), -o.q(dp));
        }

        #[test]
        fn continuous_with_continuous_slope_at_transition(dp_tr in 1e3f64..1e6, eps_rel in 1e-9f64..1e-6) {
            let o = Orifice::new(dp_tr);
            let eps = eps_rel * dp_tr;
            let below = o.q(dp_tr - eps);
            let above = o.q(dp_tr + eps);
            // Value: a jump would be of order sqrt(dp_tr); continuity leaves only slope*2eps.
            let slope = 0.5 / dp_tr.sqrt();
            prop_assert!((above - below - 2.0 * eps * slope).abs() <= 1e-3 * 2.0 * eps * slope + 1e-12);
            // Slope on each side, by one-sided differences.
            let s_below = (o.q(dp_tr) - o.q(dp_tr - eps)) / eps;
            let s_above = (o.q(dp_tr + eps) - o.q(dp_tr)) / eps;
            prop_assert!((s_below - slope).abs() <= 1e-3 * slope);
            prop_assert!((s_above - slope).abs() <= 1e-3 * slope);
        }

        #[test]
        fn monotonic(a in -2e7f64..2e7, b in -2e7f64..2e7) {
            let o = Orifice::new(DP_TR);
            let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
            prop_assert!(o.q(lo) <= o.q(hi));
        }
    }
}
