//! The intelligent switch (paper 4, MODEL.md §3): after each window, compare the real loop's
//! ISE with the shadow ISE of the best vetted candidate; adopt a candidate only if it beats the
//! real loop by a margin, and bring it in through a smoothing function so the valve command has
//! no step; if a later real window is worse than the linear controller would have been (its
//! shadow estimate on that window), blend back to the linear gains. Every decision is returned
//! as a [`LedgerEntry`].
//!
//! Smoothing: the C¹ *smoothstep* `w(τ) = 3τ² − 2τ³`, `τ = (t − t_start)/blend_s` clamped to
//! `[0, 1]`. Its slope is 0 at both ends and at most 1.5 in the middle, so a gain moves by at
//! most `1.5·Δgain·dt/blend_s` per tick of length `dt`.
//!
//! Pure: no I/O, no clock, no threads. Time is always an argument `t_s` \[s\].

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, in_range, positive};

use crate::control::Gains;
use crate::tuning::filtration::Vetted;

/// Settings of the intelligent switch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SwitchConfig {
    /// A candidate is adopted only if its shadow ISE is below `real ISE · (1 − margin_frac)`
    /// (fraction, `[0, 1)`).
    pub margin_frac: f64,
    /// Duration of the smoothing blend from old to new gains \[s\] (> 0).
    pub blend_s: f64,
    /// While off the linear gains, the real ISE may exceed the linear controller's shadow
    /// estimate by this fraction before the switch rolls back (fraction, `[0, 1)`).
    pub rollback_margin_frac: f64,
    /// The linear controller's gains: the start point and the fallback.
    pub linear: Gains,
}

impl Default for SwitchConfig {
    fn default() -> Self {
        Self {
            margin_frac: 0.05,
            blend_s: 0.5,
            rollback_margin_frac: 0.1,
            linear: Gains::PAPER_A,
        }
    }
}

/// A fraction in `[0, 1)`.
fn fraction(key: &str, value: f64) -> Result<(), Invalid> {
    in_range(key, value, 0.0, 1.0)?;
    if value >= 1.0 {
        return Err(Invalid::new(key, format!("must be < 1, got {value}")));
    }
    Ok(())
}

impl Validate for SwitchConfig {
    fn validate(&self) -> Result<(), Invalid> {
        fraction("margin_frac", self.margin_frac)?;
        positive("blend_s", self.blend_s)?;
        fraction("rollback_margin_frac", self.rollback_margin_frac)?;
        self.linear.validate_in("linear")
    }
}

/// What the switch is told at the end of a window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowReport {
    /// Window number.
    pub window: u64,
    /// Time at which the window ended \[s\].
    pub t_end_s: f64,
    /// The real loop's ISE over the window just finished [m²·s].
    pub real_ise_m2s: f64,
    /// Shadow-simulator ISE of the linear gains on that same window: the estimate of what the
    /// linear controller would have done [m²·s].
    pub linear_ise_est_m2s: f64,
    /// The best candidate the tuner vetted on that window, if any.
    pub best: Option<Vetted>,
    /// Shadow ISE of the current target gains on that same window, when known [m²·s]. A
    /// candidate must also beat it by the margin: model bias then cancels, and the switch does
    /// not chase candidates that only look better than the real loop because the shadow is
    /// optimistic.
    pub current_shadow_ise_m2s: Option<f64>,
}

pub use teleop_common::msg::SwitchOutcome;
pub use teleop_common::schema::LedgerEntry;

/// The intelligent switch: which gains the real loop uses, and when to change them.
#[derive(Debug, Clone, PartialEq)]
pub struct IntelligentSwitch {
    cfg: SwitchConfig,
    /// Gains at the start of the current blend.
    from: Gains,
    /// Gains at the end of the current blend (the target).
    to: Gains,
    /// Start of the current blend [s] (always finite).
    t_start_s: f64,
    /// `1/blend_s` [1/s]; infinite (instantaneous changes) if `blend_s` is not finite and > 0.
    inv_blend_per_s: f64,
    /// Last window number seen by [`IntelligentSwitch::decide`].
    last_window: u64,
}

/// Whether an ISE value is usable: finite and not negative.
fn usable(ise_m2s: f64) -> bool {
    ise_m2s.is_finite() && ise_m2s >= 0.0
}

impl IntelligentSwitch {
    /// A switch on `cfg.linear`, not blending. `cfg` should have passed
    /// [`Validate::validate`]; if `blend_s` is not finite and > 0, changes are instantaneous.
    pub fn new(cfg: SwitchConfig) -> Self {
        let inv_blend_per_s = if cfg.blend_s.is_finite() && cfg.blend_s > 0.0 {
            1.0 / cfg.blend_s
        } else {
            f64::INFINITY
        };
        Self {
            cfg,
            from: cfg.linear,
            to: cfg.linear,
            t_start_s: 0.0,
            inv_blend_per_s,
            last_window: 0,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &SwitchConfig {
        &self.cfg
    }

    /// Blend progress `τ` at `t_s`, unclamped (NaN if `t_s` is NaN).
    fn tau(&self, t_s: f64) -> f64 {
        (t_s - self.t_start_s) * self.inv_blend_per_s
    }

    /// The gains the real loop uses at `t_s` \[s\]: the smoothstep blend `3τ² − 2τ³` from the
    /// previous to the target gains, `τ = (t − t_start)/blend_s` clamped to `[0, 1]`.
    ///
    /// Called every tick by the real-time loop: O(1), no allocation, no panic. Before the
    /// blend start (including `t_s = −∞`) it gives the previous gains; at and after the end
    /// (including `t_s = +∞`) exactly the target. A NaN `t_s` gives the target: the gains the
    /// switch has decided on, never an extrapolation.
    pub fn gains_at(&self, t_s: f64) -> Gains {
        let tau = self.tau(t_s);
        if tau.is_nan() || tau >= 1.0 {
            self.to
        } else if tau <= 0.0 {
            self.from
        } else {
            let w = tau * tau * (3.0 - 2.0 * tau);
            self.from.lerp(self.to, w)
        }
    }

    /// The target gains (where the current or last blend ends).
    pub fn target(&self) -> Gains {
        self.to
    }

    /// Whether the target is the linear controller's gains.
    pub fn on_linear(&self) -> bool {
        self.to == self.cfg.linear
    }

    /// Whether, at `t_s` \[s\], the gains in use are not yet the target (a blend is pending or
    /// in progress). False for a NaN `t_s`, consistent with [`Self::gains_at`].
    pub fn is_blending(&self, t_s: f64) -> bool {
        self.from != self.to && self.tau(t_s) < 1.0
    }

    /// Starts a blend at `t_s` from the gains in use now to `to`.
    fn blend_to(&mut self, t_s: f64, to: Gains) {
        self.from = self.gains_at(t_s);
        self.to = to;
        self.t_start_s = t_s;
    }

    /// The end-of-window decision at `t_s` \[s\]; returns the ledger entry (the caller stores it).
    ///
    /// In order: (1) off the linear gains, a real ISE above `linear_ise_est·(1 +
    /// rollback_margin_frac)`, or a non-finite real ISE or estimate, rolls back to the linear
    /// gains; (2) a finite candidate whose shadow ISE is below `real·(1 − margin_frac)` and
    /// whose gains differ from the target is switched to; (3) otherwise the gains are kept
    /// (no candidate) or the candidate rejected. Every blend starts from the gains in use at
    /// `t_s`, so a decision in the middle of a blend does not jump. A non-finite `t_s` changes
    /// nothing (Kept/Rejected).
    pub fn decide(&mut self, t_s: f64, r: &WindowReport) -> LedgerEntry {
        self.last_window = r.window;
        let now = self.gains_at(t_s);
        let real = r.real_ise_m2s;
        let est = r.linear_ise_est_m2s;
        let shadow = r.best.map(|c| c.shadow_ise_m2s());
        let entry = |to: Gains, outcome: SwitchOutcome, reason: String| LedgerEntry {
            window: r.window,
            t_s,
            from: now,
            to,
            real_ise_m2s: real,
            shadow_ise_m2s: shadow,
            linear_ise_est_m2s: est,
            outcome,
            reason,
        };
        let hold = if r.best.is_some() {
            SwitchOutcome::Rejected
        } else {
            SwitchOutcome::Kept
        };

        if !t_s.is_finite() {
            return entry(
                self.to,
                hold,
                format!("decision time {t_s} s is not finite: nothing changed"),
            );
        }

        // 1. Rollback.
        if let Some(why) = self.rollback_reason(real, est) {
            let linear = self.cfg.linear;
            self.blend_to(t_s, linear);
            return entry(
                linear,
                SwitchOutcome::RolledBack,
                format!("{why}: back to linear {linear}"),
            );
        }

        // 2. Switch, 3. keep / reject.
        let Some(c) = r.best else {
            return entry(
                self.to,
                SwitchOutcome::Kept,
                format!("no candidate; real ISE {real:e} m²·s; keeping {}", self.to),
            );
        };
        let cand = c.gains();
        let sh = c.shadow_ise_m2s();
        let bar = real * (1.0 - self.cfg.margin_frac);
        let reject = self.reject_reason(real, cand, sh, r.current_shadow_ise_m2s);
        match reject {
            Some(why) => entry(
                self.to,
                SwitchOutcome::Rejected,
                format!("{why}; keeping {}", self.to),
            ),
            None => {
                self.blend_to(t_s, cand);
                entry(
                    cand,
                    SwitchOutcome::Switched,
                    format!(
                        "candidate shadow ISE {sh:e} m²·s < real {real:e} m²·s × (1 − {}) = \
                         {bar:e} m²·s: blending to {cand} over {} s",
                        self.cfg.margin_frac, self.cfg.blend_s
                    ),
                )
            }
        }
    }

    /// Why the gains in use must go back to the linear ones (never while on them): a real ISE
    /// or linear estimate that is not usable, or a real ISE above the estimate by more than
    /// the rollback margin.
    fn rollback_reason(&self, real: f64, est: f64) -> Option<String> {
        if self.on_linear() {
            return None;
        }
        let limit = est * (1.0 + self.cfg.rollback_margin_frac);
        if !usable(real) {
            Some(format!("real ISE {real:e} m²·s is not usable"))
        } else if !usable(est) {
            Some(format!(
                "linear ISE estimate {est:e} m²·s is not usable: cannot show the \
                 current gains beat the linear controller"
            ))
        } else if real > limit {
            Some(format!(
                "real ISE {real:e} m²·s > linear estimate {est:e} m²·s × (1 + {}) = \
                 {limit:e} m²·s",
                self.cfg.rollback_margin_frac
            ))
        } else {
            None
        }
    }

    /// Why candidate `cand` with shadow ISE `sh` is not switched to, against the real ISE
    /// and the current gains' shadow ISE; None: switch.
    fn reject_reason(
        &self,
        real: f64,
        cand: Gains,
        sh: f64,
        current_shadow_ise_m2s: Option<f64>,
    ) -> Option<String> {
        let bar = real * (1.0 - self.cfg.margin_frac);
        if !usable(real) {
            Some(format!("real ISE {real:e} m²·s is not usable"))
        } else if !usable(sh) {
            Some(format!("candidate shadow ISE {sh:e} m²·s is not usable"))
        } else if !cand.is_valid() {
            Some(format!("candidate gains {cand} are not finite and >= 0"))
        } else if sh >= bar {
            Some(format!(
                "candidate shadow ISE {sh:e} m²·s not below real {real:e} m²·s × (1 − {}) = \
                 {bar:e} m²·s",
                self.cfg.margin_frac
            ))
        } else if let Some(cur) =
            current_shadow_ise_m2s.filter(|c| usable(*c) && sh >= *c * (1.0 - self.cfg.margin_frac))
        {
            Some(format!(
                "candidate shadow ISE {sh:e} m²·s not below the current gains' shadow ISE \
                 {cur:e} m²·s × (1 − {})",
                self.cfg.margin_frac
            ))
        } else if cand == self.to {
            Some(format!("candidate {cand} is already the target"))
        } else {
            None
        }
    }

    /// Test/ops hook: propose `v` at `t_s` \[s\] bypassing the margin (not the type: it is still
    /// [`Vetted`]), blending from the gains in use. Used to show rollback after a bad proposal.
    /// A non-finite `t_s` or gains that are not finite and >= 0 are rejected.
    pub fn force(&mut self, t_s: f64, v: Vetted, reason: &str) -> LedgerEntry {
        let now = self.gains_at(t_s);
        let cand = v.gains();
        let (outcome, why) = if !t_s.is_finite() {
            (
                SwitchOutcome::Rejected,
                format!("forced ({reason}) at non-finite time {t_s} s: nothing changed"),
            )
        } else if !cand.is_valid() {
            (
                SwitchOutcome::Rejected,
                format!("forced ({reason}) gains {cand} are not finite and >= 0"),
            )
        } else {
            self.blend_to(t_s, cand);
            (
                SwitchOutcome::Switched,
                format!(
                    "forced ({reason}): blending to {cand} over {} s",
                    self.cfg.blend_s
                ),
            )
        };
        LedgerEntry {
            window: self.last_window,
            t_s,
            from: now,
            to: self.to,
            real_ise_m2s: f64::NAN,
            shadow_ise_m2s: Some(v.shadow_ise_m2s()),
            linear_ise_est_m2s: f64::NAN,
            outcome,
            reason: why,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{Pid, PidConfig};

    const A: Gains = Gains::PAPER_A;
    const G: Gains = Gains::PAPER_G;
    const DT_S: f64 = 0.001;

    fn sw() -> IntelligentSwitch {
        IntelligentSwitch::new(SwitchConfig::default())
    }

    fn report(window: u64, real: f64, est: f64, best: Option<(Gains, f64)>) -> WindowReport {
        WindowReport {
            window,
            t_end_s: window as f64,
            real_ise_m2s: real,
            linear_ise_est_m2s: est,
            best: best.map(|(g, s)| Vetted::new(g, s)),
            current_shadow_ise_m2s: None,
        }
    }

    fn max_abs_diff(a: Gains, b: Gains) -> [f64; 3] {
        [
            (a.k1 - b.k1).abs(),
            (a.k2 - b.k2).abs(),
            (a.k3 - b.k3).abs(),
        ]
    }

    #[test]
    fn starts_on_linear_not_blending() {
        let s = sw();
        assert!(s.on_linear());
        assert_eq!(s.target(), A);
        assert_eq!(s.gains_at(0.0), A);
        assert_eq!(s.gains_at(-5.0), A);
        assert!(!s.is_blending(0.0));
    }

    #[test]
    fn blend_is_continuous_monotone_exact_at_end_and_from_before() {
        let mut s = sw();
        let e = s.force(1.0, Vetted::new(G, 0.01), "test");
        assert_eq!(e.outcome, SwitchOutcome::Switched);
        assert_eq!(e.from, A);
        assert_eq!(e.to, G);
        let delta = max_abs_diff(A, G);
        let blend_s = s.config().blend_s;
        let mut prev = s.gains_at(0.5);
        assert_eq!(prev, A);
        for k in 501..=2000 {
            let t = k as f64 * DT_S;
            let g = s.gains_at(t);
            if t < 1.0 {
                assert_eq!(g, A, "before the start at t={t}");
            }
            if t >= 1.0 + blend_s {
                assert_eq!(g, G, "exact target at t={t}");
                assert!(!s.is_blending(t));
            } else if t >= 1.0 {
                assert!(s.is_blending(t));
            }
            let d = max_abs_diff(prev, g);
            for i in 0..3 {
                let bound = delta[i] * 1.5 * DT_S / blend_s * (1.0 + 1e-9);
                assert!(d[i] <= bound, "tick change {} > {bound} at t={t}", d[i]);
            }
            // monotone: every PAPER_G gain is above PAPER_A's
            assert!(
                g.k1 >= prev.k1 && g.k2 >= prev.k2 && g.k3 >= prev.k3,
                "t={t}"
            );
            prev = g;
        }
        assert_eq!(s.gains_at(1.0 + blend_s), G);
        assert_eq!(s.gains_at(f64::INFINITY), G);
        assert_eq!(s.gains_at(f64::NEG_INFINITY), A);
        assert_eq!(s.gains_at(f64::NAN), G);
        assert!(!s.is_blending(f64::NAN));
    }

    #[test]
    fn valve_command_has_no_step_at_the_switch() {
        let e_m = 0.05;
        let mut s = sw();
        let mut pid_blend = Pid::new(PidConfig::default());
        let mut pid_step = Pid::new(PidConfig::default());
        let t_switch_s = 0.5;
        let mut switched = false;
        let (mut prev_b, mut prev_s) = (None::<f64>, None::<f64>);
        let (mut max_b, mut max_s) = (0.0_f64, 0.0_f64);
        for k in 0..2000 {
            let t = k as f64 * DT_S;
            if !switched && t >= t_switch_s {
                let e = s.decide(t, &report(1, 0.0208, 0.0208, Some((G, 0.0088))));
                assert_eq!(e.outcome, SwitchOutcome::Switched, "{}", e.reason);
                switched = true;
            }
            let ub = pid_blend.update(&s.gains_at(t), e_m, DT_S).u_v;
            let gs = if switched { G } else { A };
            let us = pid_step.update(&gs, e_m, DT_S).u_v;
            if let Some(p) = prev_b {
                max_b = max_b.max((ub - p).abs());
            }
            if let Some(p) = prev_s {
                max_s = max_s.max((us - p).abs());
            }
            prev_b = Some(ub);
            prev_s = Some(us);
        }
        assert!(max_b < 0.05, "blended step {max_b} V");
        assert!(max_s > 4.0, "instantaneous step {max_s} V");
        assert_eq!(s.gains_at(2.0), G);
    }

    #[test]
    fn decision_mid_blend_starts_from_the_current_blend() {
        let mut s = sw();
        s.decide(0.0, &report(1, 0.02, 0.02, Some((G, 0.01))));
        let t = 0.2;
        let before = s.gains_at(t);
        assert_ne!(before, A);
        assert_ne!(before, G);
        let c = Gains {
            k1: 80.0,
            k2: 0.4,
            k3: 0.05,
        };
        // real ≤ estimate: no rollback; candidate better than real by > margin
        let e = s.decide(t, &report(2, 0.015, 0.02, Some((c, 0.01))));
        assert_eq!(e.outcome, SwitchOutcome::Switched, "{}", e.reason);
        assert_eq!(e.from, before);
        assert_eq!(s.gains_at(t), before, "no jump at the decision");
        let d = max_abs_diff(before, s.gains_at(t + DT_S));
        assert!(d[0] < 0.5, "K1 moved {} in one tick", d[0]);
        assert_eq!(s.gains_at(t + 0.5), c);

        // a rollback mid-blend also starts from the blended value
        let t2 = t + 0.1;
        let before2 = s.gains_at(t2);
        let e = s.decide(t2, &report(3, 0.03, 0.02, None));
        assert_eq!(e.outcome, SwitchOutcome::RolledBack, "{}", e.reason);
        assert_eq!(e.from, before2);
        assert_eq!(s.gains_at(t2), before2);
        assert_eq!(s.gains_at(t2 + 0.5), A);
    }

    #[test]
    fn margin_is_respected() {
        let mut s = sw();
        let real = 0.02;
        let e = s.decide(1.0, &report(1, real, real, Some((G, real * 0.96))));
        assert_eq!(e.outcome, SwitchOutcome::Rejected, "{}", e.reason);
        assert_eq!(e.shadow_ise_m2s, Some(real * 0.96));
        assert!(e.reason.contains("not below"), "{}", e.reason);
        assert!(s.on_linear());
        assert_eq!(s.gains_at(1.0), A);

        let e = s.decide(2.0, &report(2, real, real, Some((G, real * 0.94))));
        assert_eq!(e.outcome, SwitchOutcome::Switched, "{}", e.reason);
        assert_eq!(s.target(), G);
        assert!(!s.on_linear());
    }

    #[test]
    fn no_candidate_is_kept_and_same_candidate_is_rejected() {
        let mut s = sw();
        let e = s.decide(1.0, &report(1, 0.02, 0.02, None));
        assert_eq!(e.outcome, SwitchOutcome::Kept);
        assert_eq!((e.from, e.to), (A, A));
        assert_eq!(e.shadow_ise_m2s, None);

        let e = s.decide(2.0, &report(2, 0.02, 0.02, Some((A, 0.001))));
        assert_eq!(e.outcome, SwitchOutcome::Rejected);
        assert!(e.reason.contains("already the target"), "{}", e.reason);

        s.decide(3.0, &report(3, 0.02, 0.02, Some((G, 0.01))));
        let e = s.decide(4.0, &report(4, 0.01, 0.02, Some((G, 0.001))));
        assert_eq!(e.outcome, SwitchOutcome::Rejected);
        assert_eq!(s.target(), G);
    }

    #[test]
    fn rollback_when_real_is_worse_than_linear_estimate() {
        let mut s = sw();
        s.decide(1.0, &report(1, 0.0208, 0.0208, Some((G, 0.0088))));
        assert_eq!(s.target(), G);

        // real ≤ estimate keeps the gains
        let e = s.decide(2.0, &report(2, 0.0090, 0.0208, None));
        assert_eq!(e.outcome, SwitchOutcome::Kept, "{}", e.reason);
        assert_eq!(s.target(), G);
        let e = s.decide(3.0, &report(3, 0.0208, 0.0208, None));
        assert_eq!(
            e.outcome,
            SwitchOutcome::Kept,
            "equal is not worse: {}",
            e.reason
        );
        assert_eq!(s.gains_at(3.0), G);

        // real > estimate rolls back, even if a candidate is offered
        let e = s.decide(4.0, &report(4, 0.0300, 0.0208, Some((G, 0.001))));
        assert_eq!(e.outcome, SwitchOutcome::RolledBack, "{}", e.reason);
        assert_eq!((e.from, e.to), (G, A));
        assert!(s.on_linear());
        assert!(s.is_blending(4.1));
        assert_eq!(s.gains_at(4.0), G);
        assert_eq!(s.gains_at(4.5), A);

        // on linear, a bad window does not "roll back" again
        let e = s.decide(5.0, &report(5, 1.0, 0.0208, None));
        assert_eq!(e.outcome, SwitchOutcome::Kept);
    }

    #[test]
    fn rollback_margin_tolerates_small_excess() {
        let cfg = SwitchConfig {
            rollback_margin_frac: 0.1,
            ..SwitchConfig::default()
        };
        let mut s = IntelligentSwitch::new(cfg);
        s.decide(0.0, &report(1, 0.02, 0.02, Some((G, 0.01))));
        let e = s.decide(1.0, &report(2, 0.0215, 0.02, None));
        assert_eq!(e.outcome, SwitchOutcome::Kept, "{}", e.reason);
        let e = s.decide(2.0, &report(3, 0.0225, 0.02, None));
        assert_eq!(e.outcome, SwitchOutcome::RolledBack, "{}", e.reason);
    }

    #[test]
    fn forced_bad_proposal_rolls_back_in_one_decision() {
        let mut s = sw();
        let bad = Gains {
            k1: 500.0,
            k2: 5.0,
            k3: 0.0,
        };
        let e = s.force(1.0, Vetted::new(bad, 0.5), "rollback demo");
        assert_eq!(e.outcome, SwitchOutcome::Switched);
        assert!(e.reason.contains("rollback demo"));
        assert!(e.real_ise_m2s.is_nan());
        assert_eq!(s.target(), bad);
        let e = s.decide(2.0, &report(7, 0.08, 0.02, None));
        assert_eq!(e.outcome, SwitchOutcome::RolledBack, "{}", e.reason);
        assert!(s.on_linear());
        assert_eq!(s.gains_at(2.5), A);

        // force refuses a non-finite time and invalid gains
        let e = s.force(f64::NAN, Vetted::new(G, 0.01), "x");
        assert_eq!(e.outcome, SwitchOutcome::Rejected);
        let e = s.force(
            3.0,
            Vetted::new(
                Gains {
                    k1: f64::NAN,
                    k2: 0.0,
                    k3: 0.0,
                },
                0.01,
            ),
            "x",
        );
        assert_eq!(e.outcome, SwitchOutcome::Rejected);
        assert_eq!(s.target(), A);
        assert_eq!(e.window, 7);
    }

    #[test]
    fn non_finite_reports_never_switch_and_never_panic() {
        let bad = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -1.0];
        // On linear: no switch whatever is non-finite.
        for &x in &bad {
            for r in [
                report(1, x, 0.02, Some((G, 0.001))),
                report(1, 0.02, 0.02, Some((G, x))),
                report(1, x, x, Some((G, x))),
                report(1, 0.02, x, None),
            ] {
                let mut s = sw();
                let e = s.decide(1.0, &r);
                assert_ne!(e.outcome, SwitchOutcome::Switched, "{r:?}: {}", e.reason);
                assert!(s.on_linear());
                assert_eq!(s.gains_at(1.0), A);
            }
        }
        // Off linear: a non-usable real ISE or estimate rolls back, never to a candidate.
        for &x in &bad {
            for r in [
                report(2, x, 0.02, Some((G, 0.001))),
                report(2, 0.01, x, Some((G, 0.001))),
            ] {
                let mut s = sw();
                let c = Gains {
                    k1: 60.0,
                    k2: 0.3,
                    k3: 0.05,
                };
                s.decide(0.0, &report(1, 0.02, 0.02, Some((c, 0.01))));
                let e = s.decide(1.0, &r);
                assert_eq!(e.outcome, SwitchOutcome::RolledBack, "{r:?}: {}", e.reason);
                assert!(s.on_linear());
            }
        }
        // Non-finite decision time: nothing changes.
        for t in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut s = sw();
            let e = s.decide(t, &report(1, 0.02, 0.02, Some((G, 0.001))));
            assert_eq!(e.outcome, SwitchOutcome::Rejected);
            assert!(s.on_linear());
            assert_eq!(s.gains_at(0.0), A);
        }
        // Non-finite candidate gains are rejected.
        let mut s = sw();
        let nan_g = Gains {
            k1: f64::NAN,
            k2: 0.3,
            k3: 0.03,
        };
        let e = s.decide(1.0, &report(1, 0.02, 0.02, Some((nan_g, 0.001))));
        assert_eq!(e.outcome, SwitchOutcome::Rejected);
        // gains_at is safe for any t.
        for t in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -1e300, 1e300] {
            assert!(s.gains_at(t).is_valid());
        }
    }

    #[test]
    fn invalid_blend_time_makes_changes_instantaneous_not_nan() {
        for b in [0.0, -1.0, f64::NAN] {
            let mut s = IntelligentSwitch::new(SwitchConfig {
                blend_s: b,
                ..SwitchConfig::default()
            });
            s.decide(1.0, &report(1, 0.02, 0.02, Some((G, 0.001))));
            assert_eq!(s.gains_at(0.5), A);
            assert_eq!(s.gains_at(1.0), G);
            assert_eq!(s.gains_at(2.0), G);
        }
    }

    #[test]
    fn config_validation() {
        assert!(SwitchConfig::default().validate().is_ok());
        let cases: [(&str, SwitchConfig); 10] = {
            let d = SwitchConfig::default();
            [
                ("blend_s", SwitchConfig { blend_s: 0.0, ..d }),
                ("blend_s", SwitchConfig { blend_s: -0.1, ..d }),
                (
                    "blend_s",
                    SwitchConfig {
                        blend_s: f64::INFINITY,
                        ..d
                    },
                ),
                (
                    "margin_frac",
                    SwitchConfig {
                        margin_frac: -0.01,
                        ..d
                    },
                ),
                (
                    "margin_frac",
                    SwitchConfig {
                        margin_frac: 1.0,
                        ..d
                    },
                ),
                (
                    "margin_frac",
                    SwitchConfig {
                        margin_frac: f64::NAN,
                        ..d
                    },
                ),
                (
                    "rollback_margin_frac",
                    SwitchConfig {
                        rollback_margin_frac: 1.0,
                        ..d
                    },
                ),
                (
                    "rollback_margin_frac",
                    SwitchConfig {
                        rollback_margin_frac: -0.5,
                        ..d
                    },
                ),
                (
                    "linear.k1",
                    SwitchConfig {
                        linear: Gains { k1: -1.0, ..A },
                        ..d
                    },
                ),
                (
                    "linear.k3",
                    SwitchConfig {
                        linear: Gains { k3: f64::NAN, ..A },
                        ..d
                    },
                ),
            ]
        };
        for (key, cfg) in cases {
            let err = cfg.validate().unwrap_err();
            assert_eq!(err.key, key, "{cfg:?}: {err:?}");
        }
        let ok = SwitchConfig {
            margin_frac: 0.0,
            rollback_margin_frac: 0.99,
            ..SwitchConfig::default()
        };
        assert!(ok.validate().is_ok());
    }

    #[test]
    fn toml_defaults_and_unknown_fields() {
        let empty: SwitchConfig = toml::from_str("").unwrap();
        assert_eq!(empty, SwitchConfig::default());
        let partial: SwitchConfig =
            toml::from_str("blend_s = 1.5\nlinear = { k1 = 40.0, k2 = 0.2, k3 = 0.01 }").unwrap();
        assert_eq!(partial.blend_s, 1.5);
        assert_eq!(partial.margin_frac, 0.05);
        assert_eq!(partial.rollback_margin_frac, 0.1);
        assert_eq!(
            partial.linear,
            Gains {
                k1: 40.0,
                k2: 0.2,
                k3: 0.01
            }
        );
        assert!(toml::from_str::<SwitchConfig>("blend_secs = 1.0").is_err());
        let back: SwitchConfig =
            toml::from_str(&toml::to_string(&SwitchConfig::default()).unwrap()).unwrap();
        assert_eq!(back, SwitchConfig::default());
    }

    #[test]
    fn ledger_entry_serializes() {
        let mut s = sw();
        let e = s.decide(1.0, &report(1, 0.02, 0.02, Some((G, 0.01))));
        let text = toml::to_string(&e).unwrap();
        assert!(text.contains("outcome = \"Switched\""), "{text}");
        assert!(text.contains("shadow_ise_m2s = 0.01"), "{text}");
    }

    #[test]
    fn candidate_must_also_beat_the_current_gains_on_the_shadow() {
        let mut sw = IntelligentSwitch::new(SwitchConfig::default());
        let g = Gains {
            k1: 100.0,
            k2: 0.4,
            k3: 0.1,
        };
        let mut r = report(0, 1.0, 1.0, Some((g, 0.5)));
        r.current_shadow_ise_m2s = Some(0.51);
        assert_eq!(
            sw.decide(1.0, &r).outcome,
            SwitchOutcome::Rejected,
            "2 % better than current on the shadow"
        );
        r.current_shadow_ise_m2s = Some(0.6);
        assert_eq!(sw.decide(2.0, &r).outcome, SwitchOutcome::Switched);
    }
}
