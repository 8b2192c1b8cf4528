//! The linear controller (MODEL.md §3): `u = K1·e + K2·∫e dt + K3·de/dt`, pure.
//!
//! - the output is clamped to ±`u_max_v`;
//! - anti-windup by conditional integration: the integral does not grow while the output is
//!   saturated in the direction the error pushes it, and it is bounded to ±`u_max_v`;
//! - the derivative of the error is low-pass filtered (first order, `derivative_tau_s`), and
//!   the first call takes no derivative kick;
//! - the integral is kept as `∫K2·e dt` (volts), so a change of K2 (the switch blends gains)
//!   does not step the output.

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, non_negative, positive};

pub use teleop_common::schema::{Gains, GainsParseError};

/// Controller settings other than the gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PidConfig {
    /// Output clamp \[V\].
    pub u_max_v: f64,
    /// Time constant of the derivative's low-pass filter \[s\].
    pub derivative_tau_s: f64,
}

impl Default for PidConfig {
    fn default() -> Self {
        Self {
            u_max_v: 10.0,
            derivative_tau_s: 0.002,
        }
    }
}

impl Validate for PidConfig {
    fn validate(&self) -> Result<(), Invalid> {
        positive("u_max_v", self.u_max_v)?;
        non_negative("derivative_tau_s", self.derivative_tau_s)
    }
}

/// One controller output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidOutput {
    /// Valve command after the clamp \[V\].
    pub u_v: f64,
    /// Whether the clamp was active.
    pub saturated: bool,
}

/// The PID state: integral (in volts) and filtered derivative.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pid {
    cfg: PidConfig,
    integral_v: f64,
    d_filt_m_s: f64,
    e_prev_m: Option<f64>,
}

impl Pid {
    /// A controller at rest.
    pub fn new(cfg: PidConfig) -> Self {
        Self {
            cfg,
            integral_v: 0.0,
            d_filt_m_s: 0.0,
            e_prev_m: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &PidConfig {
        &self.cfg
    }

    /// The integral term `∫K2·e dt` \[V\].
    pub fn integral_v(&self) -> f64 {
        self.integral_v
    }

    /// The controller's state: the integral \[V\], the filtered error derivative [m/s] and the
    /// last error \[m\] (None before the first update).
    pub fn state(&self) -> (f64, f64, Option<f64>) {
        (self.integral_v, self.d_filt_m_s, self.e_prev_m)
    }

    /// A controller in the given [`Pid::state`] (the state a recorded window started from).
    pub fn with_state(cfg: PidConfig, state: (f64, f64, Option<f64>)) -> Self {
        Self {
            cfg,
            integral_v: state.0,
            d_filt_m_s: state.1,
            e_prev_m: state.2,
        }
    }

    /// Forgets all history (integral, derivative, previous error).
    pub fn reset(&mut self) {
        self.integral_v = 0.0;
        self.d_filt_m_s = 0.0;
        self.e_prev_m = None;
    }

    /// The reference was moved so that the error is now `e_m`: keeps the integral, forgets
    /// the derivative history, so the jump of the error gives no derivative kick.
    pub fn rebase(&mut self, e_m: f64) {
        self.d_filt_m_s = 0.0;
        self.e_prev_m = e_m.is_finite().then_some(e_m);
    }

    /// One control period: error `e_m` (reference − position), period `dt_s`.
    ///
    /// A non-finite error or gain gives a centred valve (0 V) and leaves the state untouched:
    /// faults are handled by the safety layer, never propagated into the valve.
    pub fn update(&mut self, gains: &Gains, e_m: f64, dt_s: f64) -> PidOutput {
        if !e_m.is_finite() || !gains.is_valid() || !dt_s.is_finite() || dt_s <= 0.0 {
            return PidOutput {
                u_v: 0.0,
                saturated: false,
            };
        }
        let raw_d = match self.e_prev_m {
            Some(prev) => (e_m - prev) / dt_s,
            None => 0.0,
        };
        self.e_prev_m = Some(e_m);
        let alpha = dt_s / (self.cfg.derivative_tau_s + dt_s);
        self.d_filt_m_s += alpha * (raw_d - self.d_filt_m_s);

        let u_max = self.cfg.u_max_v;
        let unclamped = gains.k1 * e_m + self.integral_v + gains.k3 * self.d_filt_m_s;
        let u = unclamped.clamp(-u_max, u_max);
        let saturated = unclamped.abs() > u_max;

        // Conditional integration: freeze while saturated and the error pushes further out.
        let di = gains.k2 * e_m * dt_s;
        let winding = saturated && di * unclamped > 0.0;
        if !winding {
            self.integral_v = (self.integral_v + di).clamp(-u_max, u_max);
        }
        PidOutput { u_v: u, saturated }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn rebase_keeps_the_integral_and_takes_no_derivative_kick() {
        let g = Gains {
            k1: 10.0,
            k2: 2.0,
            k3: 0.5,
        };
        let mut pid = Pid::new(PidConfig::default());
        for k in 0..100 {
            pid.update(&g, 0.02 + 1e-4 * k as f64, 1e-3);
        }
        let i = pid.integral_v();
        // The reference jumps: error 0.03 m -> 0.001 m.
        pid.rebase(0.001);
        let u = pid.update(&g, 0.001, 1e-3).u_v;
        let want = 10.0 * 0.001 + i; // the integral grows after the output is formed
        assert!((u - want).abs() < 1e-12, "{u} vs {want}");
        let mut kicked = pid;
        kicked.rebase(0.03);
        assert!(
            kicked.update(&g, 0.001, 1e-3).u_v < u - 1.0,
            "without rebase: a kick"
        );
    }

    #[test]
    fn proportional_only() {
        let mut pid = Pid::new(PidConfig::default());
        let g = Gains {
            k1: 33.0,
            k2: 0.0,
            k3: 0.0,
        };
        let out = pid.update(&g, 0.1, 1e-3);
        assert!((out.u_v - 3.3).abs() < 1e-12);
        assert!(!out.saturated);
    }

    #[test]
    fn integral_accumulates_and_first_call_has_no_derivative_kick() {
        let mut pid = Pid::new(PidConfig::default());
        let g = Gains {
            k1: 0.0,
            k2: 2.0,
            k3: 1.0,
        };
        let first = pid.update(&g, 0.5, 1e-3);
        assert_eq!(first.u_v, 0.0, "no kick, integral starts at 0");
        for _ in 0..999 {
            pid.update(&g, 0.5, 1e-3);
        }
        // ∫K2 e dt over 1 s = 2·0.5·1 = 1 V.
        assert!(
            (pid.integral_v() - 1.0).abs() < 1e-9,
            "{}",
            pid.integral_v()
        );
    }

    #[test]
    fn anti_windup_holds_the_integral_while_saturated() {
        let mut pid = Pid::new(PidConfig::default());
        let g = Gains {
            k1: 1000.0,
            k2: 10.0,
            k3: 0.0,
        };
        for _ in 0..10_000 {
            let o = pid.update(&g, 0.5, 1e-3);
            assert!(o.saturated);
        }
        assert_eq!(pid.integral_v(), 0.0, "integral must not wind up");
        // Error reverses: output leaves saturation at once.
        let o = pid.update(&g, -0.001, 1e-3);
        assert!((o.u_v + 1.0).abs() < 1e-9 && !o.saturated);
    }

    #[test]
    fn derivative_is_filtered() {
        let cfg = PidConfig {
            u_max_v: 10.0,
            derivative_tau_s: 0.002,
        };
        let mut pid = Pid::new(cfg);
        let g = Gains {
            k1: 0.0,
            k2: 0.0,
            k3: 1.0,
        };
        pid.update(&g, 0.0, 1e-3);
        // A 1 mm step in the error: the raw derivative is 1 m/s; the filter passes a third.
        let o = pid.update(&g, 0.001, 1e-3);
        assert!((o.u_v - 1.0 / 3.0).abs() < 1e-12, "{}", o.u_v);
        // It decays back towards zero when the error stays constant.
        let later = (0..20)
            .map(|_| pid.update(&g, 0.001, 1e-3).u_v)
            .last()
            .unwrap_or(1.0);
        assert!(later.abs() < 1e-3);
    }

    #[test]
    fn changing_k2_does_not_step_the_output() {
        let mut pid = Pid::new(PidConfig::default());
        let g = Gains {
            k1: 0.0,
            k2: 5.0,
            k3: 0.0,
        };
        for _ in 0..500 {
            pid.update(&g, 0.2, 1e-3);
        }
        // The integral is held in volts: a tenfold K2 changes only future increments.
        let mut same = pid;
        let kept = same.update(&g, 0.2, 1e-3).u_v;
        let changed = pid.update(&Gains { k2: 50.0, ..g }, 0.2, 1e-3).u_v;
        assert!((changed - kept).abs() < 1e-12, "{kept} -> {changed}");
        assert!(kept > 0.4, "the integral carries {kept} V");
    }

    #[test]
    fn bad_input_centres_the_valve() {
        let mut pid = Pid::new(PidConfig::default());
        assert_eq!(pid.update(&Gains::PAPER_A, f64::NAN, 1e-3).u_v, 0.0);
        let bad = Gains {
            k1: f64::INFINITY,
            ..Gains::PAPER_A
        };
        assert_eq!(pid.update(&bad, 0.1, 1e-3).u_v, 0.0);
        assert_eq!(pid.update(&Gains::PAPER_A, 0.1, 0.0).u_v, 0.0);
    }

    #[test]
    fn gains_parse() {
        let g: Gains = "126.429, 0.451,0.118".parse().unwrap();
        assert_eq!(g, Gains::PAPER_G);
        assert!(matches!(
            "1,2".parse::<Gains>(),
            Err(GainsParseError::FieldCount(2))
        ));
        assert!(matches!(
            "1,x,2".parse::<Gains>(),
            Err(GainsParseError::NotANumber { index: 2, .. })
        ));
        assert!(matches!(
            "1,-2,2".parse::<Gains>(),
            Err(GainsParseError::OutOfRange { index: 2, .. })
        ));
        assert!("1,2,nan".parse::<Gains>().is_err());
    }

    proptest! {
        #[test]
        fn output_is_always_within_the_clamp(
            k1 in 0.0f64..1e4, k2 in 0.0f64..1e3, k3 in 0.0f64..10.0,
            errors in proptest::collection::vec(-2.0f64..2.0, 1..200),
            u_max in 0.1f64..20.0,
        ) {
            let mut pid = Pid::new(PidConfig { u_max_v: u_max, derivative_tau_s: 0.002 });
            let g = Gains { k1, k2, k3 };
            for e in errors {
                let o = pid.update(&g, e, 1e-3);
                prop_assert!(o.u_v.is_finite());
                prop_assert!(o.u_v.abs() <= u_max);
                prop_assert!(pid.integral_v().abs() <= u_max);
            }
        }
    }
}
