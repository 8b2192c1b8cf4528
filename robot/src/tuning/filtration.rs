//! Filtration (paper 4.1): candidates that diverge, saturate, overshoot or leave the stroke
//! are rejected, and so are those whose loop at rest lacks the stability margin
//! ([`super::margin`], beyond the paper); only improvements are kept. A gain set reaches the switch only as
//! [`Vetted`], which nothing outside `tuning` can construct.

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, in_range, positive};

use crate::control::Gains;

/// Why a candidate is rejected (paper 4.1, Figs. 11–12).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rejection {
    /// The simulated state became non-finite or the error exceeded the divergence bound.
    Diverged,
    /// The valve was saturated for more than the allowed fraction of the window.
    Saturated,
    /// The position went past the reference's range (widened to where it started,
    /// [`WindowData::allowed_range_m`](super::window::WindowData::allowed_range_m)) by more
    /// than the overshoot bound.
    Overshoot,
    /// The piston left the stroke (reached an end stop).
    OutOfStroke,
    /// The loop linearised at rest where the window's operator may stop is unstable, or its
    /// sensitivity peak exceeds the bound ([`crate::tuning::margin::RestLoops`]). Judged
    /// before the window is run.
    LowMargin,
}

impl Rejection {
    /// Every reason, for counting.
    pub const ALL: [Rejection; 5] = [
        Rejection::Diverged,
        Rejection::Saturated,
        Rejection::Overshoot,
        Rejection::OutOfStroke,
        Rejection::LowMargin,
    ];

    /// Kebab-case name.
    pub fn name(self) -> &'static str {
        match self {
            Rejection::Diverged => "diverged",
            Rejection::Saturated => "saturated",
            Rejection::Overshoot => "overshoot",
            Rejection::OutOfStroke => "out-of-stroke",
            Rejection::LowMargin => "low-margin",
        }
    }
}

/// Bounds of the filtration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FiltrationConfig {
    /// |reference − x| beyond this is divergence \[m\].
    pub diverge_error_m: f64,
    /// Largest fraction of the window's ticks with the valve command at its clamp [-].
    pub max_saturated_frac: f64,
    /// How far x may go past the window's reference range, widened to where x starts
    /// ([`WindowData::allowed_range_m`](super::window::WindowData::allowed_range_m)) \[m\].
    pub overshoot_m: f64,
    /// Margin inside each end of the stroke that counts as leaving it \[m\].
    pub stroke_margin_m: f64,
    /// Largest sensitivity peak Ms of the loop linearised at rest over the window's range
    /// ([`crate::tuning::margin::RestLoops`]); an unstable loop is always rejected. 0 turns
    /// the check off [-].
    pub max_sensitivity: f64,
}

impl Default for FiltrationConfig {
    fn default() -> Self {
        Self {
            diverge_error_m: 0.2,
            max_saturated_frac: 0.5,
            overshoot_m: 0.01,
            stroke_margin_m: 0.0,
            max_sensitivity: DEFAULT_MAX_SENSITIVITY,
        }
    }
}

/// The default bound on the sensitivity peak at rest: 2, the least robust end of the range
/// Åström and Hägglund design PID loops to (1.4–2), a gain margin of at least 2 and a phase
/// margin of at least 29°.
pub const DEFAULT_MAX_SENSITIVITY: f64 = 2.0;

impl Validate for FiltrationConfig {
    fn validate(&self) -> Result<(), Invalid> {
        positive("diverge_error_m", self.diverge_error_m)?;
        in_range("max_saturated_frac", self.max_saturated_frac, 0.0, 1.0)?;
        positive("overshoot_m", self.overshoot_m)?;
        in_range("stroke_margin_m", self.stroke_margin_m, 0.0, 0.1)?;
        if self.max_sensitivity != 0.0 {
            in_range("max_sensitivity", self.max_sensitivity, 1.1, 100.0).map_err(|_| {
                Invalid::new(
                    "max_sensitivity",
                    format!(
                        "must be 0 (off) or within [1.1, 100], got {}: a sensitivity peak \
                         below 1.1 leaves almost no gains, and above 100 bounds nothing",
                        self.max_sensitivity
                    ),
                )
            })?;
        }
        Ok(())
    }
}

/// The shadow's judgement of one candidate on one window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    /// ISE ∫(ref − x)² dt over the window, or over the part run when cut short [m²·s].
    pub ise_m2s: f64,
    /// The evaluation stopped once the ISE passed the cut-off: `ise_m2s` is a lower bound.
    pub cut_short: bool,
    /// `Some(reason)` when the filtration rejects the candidate.
    pub rejection: Option<Rejection>,
}

impl Evaluation {
    /// A candidate whose loop at rest lacks the margin: rejected before it is run.
    pub fn low_margin() -> Self {
        Self {
            ise_m2s: f64::INFINITY,
            cut_short: false,
            rejection: Some(Rejection::LowMargin),
        }
    }

    /// The value given to the optimiser: the ISE, or +∞ for a rejected candidate.
    pub fn cost(&self) -> f64 {
        if self.rejection.is_some() {
            f64::INFINITY
        } else {
            self.ise_m2s
        }
    }
}

/// A gain set that passed the filtration on the shadow simulator, with its shadow ISE.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vetted {
    gains: Gains,
    shadow_ise_m2s: f64,
}

impl Vetted {
    /// Only the filtration (and tests inside `tuning`) make these.
    pub(in crate::tuning) fn new(gains: Gains, shadow_ise_m2s: f64) -> Self {
        Self {
            gains,
            shadow_ise_m2s,
        }
    }

    /// The gains.
    pub fn gains(&self) -> Gains {
        self.gains
    }

    /// Their ISE on the shadow simulator over the window they were vetted on [m²·s].
    pub fn shadow_ise_m2s(&self) -> f64 {
        self.shadow_ise_m2s
    }
}

/// Rejections counted by reason, and what else the filtration saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct FiltrationCounts {
    /// Diverged candidates.
    pub diverged: u64,
    /// Candidates that saturated the valve most of the window.
    pub saturated: u64,
    /// Candidates that overshot the reference range.
    pub overshoot: u64,
    /// Candidates that left the stroke.
    pub out_of_stroke: u64,
    /// Candidates whose loop at rest is unstable or too sensitive (never run).
    pub low_margin: u64,
    /// Candidates cut short (their ISE passed the cut-off: not better).
    pub cut_short: u64,
    /// Complete, accepted evaluations that were not better than the best so far.
    pub not_better: u64,
    /// Accepted improvements (each became the best so far).
    pub improvements: u64,
}

impl FiltrationCounts {
    /// All rejections by the filtration's bounds.
    pub fn rejected(&self) -> u64 {
        self.diverged + self.saturated + self.overshoot + self.out_of_stroke + self.low_margin
    }

    /// The count for one reason.
    pub fn of(&self, r: Rejection) -> u64 {
        match r {
            Rejection::Diverged => self.diverged,
            Rejection::Saturated => self.saturated,
            Rejection::Overshoot => self.overshoot,
            Rejection::OutOfStroke => self.out_of_stroke,
            Rejection::LowMargin => self.low_margin,
        }
    }

    /// Adds another window's counts.
    pub fn add(&mut self, o: &FiltrationCounts) {
        self.diverged += o.diverged;
        self.saturated += o.saturated;
        self.overshoot += o.overshoot;
        self.out_of_stroke += o.out_of_stroke;
        self.low_margin += o.low_margin;
        self.cut_short += o.cut_short;
        self.not_better += o.not_better;
        self.improvements += o.improvements;
    }
}

/// The filtration over one window's search: counts every rejection by reason and keeps only
/// improvements (the paper's "better generations", Fig. 12).
#[derive(Debug, Clone, Default)]
pub struct Filtration {
    counts: FiltrationCounts,
    best: Option<Vetted>,
    evaluations: usize,
    improvements: Vec<(usize, f64)>,
    rejected: Option<Vec<Gains>>,
}

impl Filtration {
    /// An empty filtration.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty filtration that also remembers every rejected gain set (for audits and tests).
    pub fn recording_rejections() -> Self {
        Self {
            rejected: Some(Vec::new()),
            ..Self::default()
        }
    }

    /// Judges one evaluation of `gains`; returns whether it became the best so far.
    pub fn observe(&mut self, gains: Gains, e: &Evaluation) -> bool {
        self.evaluations += 1;
        if let Some(r) = e.rejection {
            match r {
                Rejection::Diverged => self.counts.diverged += 1,
                Rejection::Saturated => self.counts.saturated += 1,
                Rejection::Overshoot => self.counts.overshoot += 1,
                Rejection::OutOfStroke => self.counts.out_of_stroke += 1,
                Rejection::LowMargin => self.counts.low_margin += 1,
            }
            if let Some(log) = self.rejected.as_mut() {
                log.push(gains);
            }
            return false;
        }
        if e.cut_short {
            self.counts.cut_short += 1;
            return false;
        }
        let better = e.ise_m2s.is_finite()
            && gains.is_valid()
            && self.best.is_none_or(|b| e.ise_m2s < b.shadow_ise_m2s());
        if better {
            self.best = Some(Vetted::new(gains, e.ise_m2s));
            self.counts.improvements += 1;
            self.improvements.push((self.evaluations, e.ise_m2s));
        } else {
            self.counts.not_better += 1;
        }
        better
    }

    /// The best candidate kept so far.
    pub fn best(&self) -> Option<Vetted> {
        self.best
    }

    /// Counts by reason.
    pub fn counts(&self) -> &FiltrationCounts {
        &self.counts
    }

    /// (evaluation number, ISE) of every improvement: the filtered convergence curve.
    pub fn improvements(&self) -> &[(usize, f64)] {
        &self.improvements
    }

    /// Every rejected gain set, when recording.
    pub fn rejected(&self) -> Option<&[Gains]> {
        self.rejected.as_deref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(ise: f64, rejection: Option<Rejection>, cut_short: bool) -> Evaluation {
        Evaluation {
            ise_m2s: ise,
            cut_short,
            rejection,
        }
    }

    #[test]
    fn keeps_only_improvements_and_counts_rejections() {
        let mut f = Filtration::recording_rejections();
        let g = |k1| Gains {
            k1,
            k2: 0.3,
            k3: 0.03,
        };
        assert!(f.observe(g(10.0), &ev(0.5, None, false)));
        assert!(!f.observe(g(20.0), &ev(0.6, None, false)));
        assert!(!f.observe(g(30.0), &ev(0.01, Some(Rejection::Overshoot), false)));
        assert!(!f.observe(g(40.0), &ev(0.7, None, true)));
        assert!(f.observe(g(50.0), &ev(0.2, None, false)));
        assert!(!f.observe(g(60.0), &ev(0.0, Some(Rejection::Saturated), false)));
        let c = f.counts();
        assert_eq!(
            (
                c.overshoot,
                c.saturated,
                c.cut_short,
                c.not_better,
                c.improvements
            ),
            (1, 1, 1, 1, 2)
        );
        assert_eq!(c.rejected(), 2);
        assert_eq!(f.best().unwrap().gains(), g(50.0));
        assert_eq!(f.improvements(), &[(1, 0.5), (5, 0.2)]);
        assert_eq!(f.rejected().unwrap(), &[g(30.0), g(60.0)]);
    }

    #[test]
    fn a_rejected_candidate_never_becomes_best_even_with_a_tiny_ise() {
        let mut f = Filtration::new();
        for r in Rejection::ALL {
            f.observe(Gains::PAPER_G, &ev(1e-12, Some(r), false));
        }
        assert!(f.best().is_none());
        assert_eq!(f.counts().rejected(), Rejection::ALL.len() as u64);
    }
}
