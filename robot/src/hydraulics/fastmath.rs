//! Table-driven `2^x` and `ln x` for the model's hot path (the Stribeck curve and the bulk
//! modulus, evaluated at every RK4 stage).
//!
//! `f64::exp` and `f64::ln` are calls into libm: the call, the special-case checks, and the
//! spilling of every live floating-point register around it (all are caller-saved) sit on
//! the RK4 stage's dependency chain. These are inlined and branch-free, with the classical
//! reduction: a 128-entry table built once from libm, then a short polynomial. Both stay
//! within a few ulp of libm (bounds in the tests below); the tables are built from libm's
//! own `exp2` and `ln`, so they do not depend on hand-copied constants.

use std::f64::consts::LN_2;

/// Entries per table: the reduced argument is within 1/256 of a table point.
const N: usize = 128;

/// Coefficients of `exp(t)`, `t = r·ln2/128`, in `r` (Taylor; the degree-6 term is below
/// 6e-19 relative for |r| ≤ 1/2).
const E1: f64 = LN_2 / 128.0;
const E2: f64 = E1 * E1 / 2.0;
const E3: f64 = E2 * E1 / 3.0;
const E4: f64 = E3 * E1 / 4.0;
const E5: f64 = E4 * E1 / 5.0;

/// `2^(n/128)` for `n ≤ 0` (any `n`: below −1020·128 the result is 0, as the true value is
/// below 1e-307; NaN stays NaN).
#[derive(Clone, Copy, PartialEq)]
pub struct Exp2Table {
    /// Bits of `2^(j/128)`, minus `j << 45` (added back by the exponent arithmetic).
    bits: [u64; N],
}

impl std::fmt::Debug for Exp2Table {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Exp2Table").finish_non_exhaustive()
    }
}

impl Default for Exp2Table {
    fn default() -> Self {
        Self::new()
    }
}

impl Exp2Table {
    /// The table, from libm's `exp2`.
    pub fn new() -> Self {
        let mut bits = [0u64; N];
        for (j, b) in (0u32..).zip(bits.iter_mut()) {
            *b = (f64::from(j) / 128.0)
                .exp2()
                .to_bits()
                .wrapping_sub(u64::from(j) << 45);
        }
        Self { bits }
    }

    /// `a·2^(n/128)`, with `a` applied to the table value (off the polynomial's chain);
    /// within 4 ulp of libm's `exp2` (8.9e-16 relative) for `n` in [−1020·128, 0] (tested).
    #[inline(always)]
    pub fn mul_exp2_n128(&self, a: f64, n: f64) -> f64 {
        // 1.5·2^52: adding it rounds to an integer, which lands in the low bits.
        const SHIFT: f64 = 6_755_399_441_055_744.0;
        const N_MIN: f64 = -1020.0 * 128.0;
        // n = 128·k + j + r with integers k, j (0 ≤ j < 128) and |r| ≤ 1/2:
        // 2^(n/128) = 2^k · 2^(j/128) · exp(r·ln2/128).
        let kd = n + SHIFT;
        let kbits = kd.to_bits();
        let r = n - (kd - SHIFT);
        // The integer's low 7 bits index the table, the rest (two's complement) adds to the
        // exponent field: `kbits << 45` puts bit 7 at bit 52, the table entry cancels bits 0..7.
        let j = (kbits % N as u64) as usize;
        let scale = f64::from_bits(self.bits[j].wrapping_add(kbits << 45));
        // Estrin's scheme: three multiply-adds in parallel, then two levels.
        let r2 = r * r;
        let r4 = r2 * r2;
        let p = ((1.0 + E1 * r) + r2 * (E2 + E3 * r)) + r4 * (E4 + E5 * r);
        if n <= N_MIN { 0.0 } else { (a * scale) * p }
    }

    /// [`Self::mul_exp2_n128`] in each of `L` lanes, the same operations lane by lane, each
    /// step a loop over the lanes (vector instructions once inlined), the table read lane by
    /// lane.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lane loops by index, as in `batch`
    pub fn mul_exp2_n128_lanes<const L: usize>(&self, a: [f64; L], n: [f64; L]) -> [f64; L] {
        const SHIFT: f64 = 6_755_399_441_055_744.0;
        const N_MIN: f64 = -1020.0 * 128.0;
        let mut kbits = [0u64; L];
        let mut r = [0.0; L];
        for i in 0..L {
            let kd = n[i] + SHIFT;
            kbits[i] = kd.to_bits();
            r[i] = n[i] - (kd - SHIFT);
        }
        let mut scale = [0.0; L];
        for i in 0..L {
            let j = (kbits[i] % N as u64) as usize;
            scale[i] = f64::from_bits(self.bits[j].wrapping_add(kbits[i] << 45));
        }
        let mut out = [0.0; L];
        for i in 0..L {
            let r = r[i];
            let r2 = r * r;
            let r4 = r2 * r2;
            let p = ((1.0 + E1 * r) + r2 * (E2 + E3 * r)) + r4 * (E4 + E5 * r);
            let v = (a[i] * scale[i]) * p;
            out[i] = if n[i] <= N_MIN { 0.0 } else { v };
        }
        out
    }
}

/// Coefficients of `ln(1 + r) − r` over r² (Taylor; the degree-7 term is below 2e-18 for
/// |r| ≤ 1/256).
const L2: f64 = -1.0 / 2.0;
const L3: f64 = 1.0 / 3.0;
const L4: f64 = -1.0 / 4.0;
const L5: f64 = 1.0 / 5.0;
const L6: f64 = -1.0 / 6.0;

/// `ln x` for positive normal `x` (the model's arguments are ≥ a3 > 1).
#[derive(Clone, Copy, PartialEq)]
pub struct LnTable {
    /// Per mantissa interval `[1 + i/128, 1 + (i+1)/128)`: `1/c` rounded for `c` its centre,
    /// and `−ln` of that rounded value.
    tab: [[f64; 2]; N],
}

impl std::fmt::Debug for LnTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LnTable").finish_non_exhaustive()
    }
}

impl Default for LnTable {
    fn default() -> Self {
        Self::new()
    }
}

impl LnTable {
    /// The table, from libm's `ln`.
    pub fn new() -> Self {
        let mut tab = [[0.0; 2]; N];
        for (i, t) in (0u32..).zip(tab.iter_mut()) {
            let inv_c = 1.0 / (1.0 + f64::from(2 * i + 1) / 256.0);
            *t = [inv_c, -inv_c.ln()];
        }
        Self { tab }
    }

    /// `ln x` for positive normal `x`; within 3 ulp of libm's `ln` for x in [1.5, 64], and
    /// 2.5e-16 absolute in [1, 1.5] (tested).
    #[inline(always)]
    pub fn ln(&self, x: f64) -> f64 {
        const MANTISSA: u64 = (1 << 52) - 1;
        const ONE: u64 = 0x3ff0_0000_0000_0000;
        // x = 2^k·m, m in [1, 2) in interval i; m·(1/c) = 1 + r with |r| < 1/255:
        // ln x = k·ln2 − ln(1/c) + ln(1 + r).
        let bits = x.to_bits();
        let i = ((bits >> 45) % N as u64) as usize;
        let k = (bits >> 52) as i64 - 1023;
        let m = f64::from_bits((bits & MANTISSA) | ONE);
        let [inv_c, log_c] = self.tab[i];
        // m·(1/c) is within a factor 2 of 1: the subtraction is exact.
        let r = m * inv_c - 1.0;
        let hi = k as f64 * LN_2 + log_c;
        // Estrin's scheme: ln(1 + r) = r + r²·(L2 + L3·r) + r⁴·(L4 + L5·r + L6·r²).
        let r2 = r * r;
        let r4 = r2 * r2;
        ((hi + r) + r2 * (L2 + L3 * r)) + r4 * ((L4 + L5 * r) + r2 * L6)
    }

    /// [`Self::ln`] in each of `L` lanes, the same operations lane by lane, each step a loop
    /// over the lanes (vector instructions once inlined), the table read lane by lane.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lane loops by index, as in `batch`
    pub fn ln_lanes<const L: usize>(&self, x: [f64; L]) -> [f64; L] {
        const MANTISSA: u64 = (1 << 52) - 1;
        const ONE: u64 = 0x3ff0_0000_0000_0000;
        // 2^52 as f64: `from_bits(e | bits(2^52)) − 2^52` is e exactly for e < 2^52, the
        // integer-to-float conversion AVX2 lacks for 64-bit lanes.
        const TWO52_BITS: u64 = 0x4330_0000_0000_0000;
        const TWO52: f64 = 4_503_599_627_370_496.0;
        let mut idx = [0usize; L];
        let mut k = [0.0; L];
        let mut m = [0.0; L];
        for i in 0..L {
            let bits = x[i].to_bits();
            idx[i] = ((bits >> 45) % N as u64) as usize;
            k[i] = (f64::from_bits((bits >> 52) | TWO52_BITS) - TWO52) - 1023.0;
            m[i] = f64::from_bits((bits & MANTISSA) | ONE);
        }
        let mut inv_c = [0.0; L];
        let mut log_c = [0.0; L];
        for i in 0..L {
            [inv_c[i], log_c[i]] = self.tab[idx[i]];
        }
        let mut out = [0.0; L];
        for i in 0..L {
            let r = m[i] * inv_c[i] - 1.0;
            let hi = k[i] * LN_2 + log_c[i];
            let r2 = r * r;
            let r4 = r2 * r2;
            out[i] = ((hi + r) + r2 * (L2 + L3 * r)) + r4 * ((L4 + L5 * r) + r2 * L6);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulp(x: f64) -> f64 {
        let x = x.abs();
        f64::from_bits(x.to_bits() + 1) - x
    }

    #[test]
    fn exp2_within_4_ulp_of_libm() {
        let t = Exp2Table::new();
        let mut worst: f64 = 0.0;
        // Dense near 0 (the Stribeck curve's range), then out to the underflow limit.
        for i in 0..=2_000_000u32 {
            let n = -f64::from(i) * 1e-3 * 1.000_000_7;
            for n in [n, n * 61.3] {
                let want = (n / 128.0).exp2();
                let got = t.mul_exp2_n128(1.0, n);
                if n > -1020.0 * 128.0 {
                    worst = worst.max((got - want).abs() / ulp(want));
                } else {
                    assert_eq!(got, 0.0);
                }
            }
        }
        eprintln!("exp2: worst {worst:.2} ulp");
        assert!(worst <= 4.0, "{worst} ulp");
        assert_eq!(t.mul_exp2_n128(1.0, 0.0), 1.0);
        assert_eq!(t.mul_exp2_n128(1.0, -131_000.0), 0.0);
        assert_eq!(t.mul_exp2_n128(1.0, f64::NEG_INFINITY), 0.0);
        assert!(t.mul_exp2_n128(1.0, f64::NAN).is_nan());
    }

    #[test]
    fn ln_within_3_ulp_of_libm() {
        let t = LnTable::new();
        let (mut worst, mut worst_abs): (f64, f64) = (0.0, 0.0);
        for i in 0..=4_000_000u32 {
            // [1, 64], with the ends of every table interval hit exactly now and then.
            let x = 1.0 + f64::from(i) * (63.0 / 4e6);
            let want = x.ln();
            let err = (t.ln(x) - want).abs();
            if x >= 1.5 {
                worst = worst.max(err / ulp(want));
            } else {
                // Near 1 the reduction's rounding is absolute: ~1e-16 (ln x ≥ ln a3 > 0.6
                // in the model).
                worst_abs = worst_abs.max(err);
            }
        }
        eprintln!("ln: worst {worst:.2} ulp, {worst_abs:.2e} below 1.5");
        assert!(worst_abs <= 2.5e-16, "{worst_abs}");
        assert!(worst <= 3.0, "{worst} ulp");
    }

    /// The lane forms give the scalar forms' results bit for bit, the ends of the ranges,
    /// NaN and infinities included.
    #[test]
    fn lanes_match_the_scalar_forms_bit_for_bit() {
        let e = Exp2Table::new();
        let l = LnTable::new();
        let mut n = vec![
            0.0,
            -0.5,
            -131_000.0,
            f64::NEG_INFINITY,
            f64::NAN,
            -1020.0 * 128.0,
        ];
        let mut x = vec![1.0, 1.5, 2.0, 63.9, 1e-300, f64::INFINITY, f64::NAN, 0.75];
        for i in 0..4000u32 {
            n.push(-f64::from(i) * 0.731);
            x.push(1.0 + f64::from(i) * 0.0157);
        }
        for c in n.chunks_exact(2) {
            let a = [1.5, -2.0];
            let got = e.mul_exp2_n128_lanes(a, [c[0], c[1]]);
            for k in 0..2 {
                assert_eq!(got[k].to_bits(), e.mul_exp2_n128(a[k], c[k]).to_bits());
            }
        }
        for c in x.chunks_exact(4) {
            let got = l.ln_lanes([c[0], c[1], c[2], c[3]]);
            for k in 0..4 {
                assert_eq!(got[k].to_bits(), l.ln(c[k]).to_bits(), "{}", c[k]);
            }
        }
    }
}
