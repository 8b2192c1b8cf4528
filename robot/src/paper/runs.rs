//! The paper's results as values: what each experiment measured, as the report's markdown
//! and its figures (`report::plot::paper`) read them, and the contact constants they share.
//! Nothing here runs an experiment, so the figures can read these types without importing
//! the experiments.

use std::path::PathBuf;

use crate::control::Gains;
use crate::tuning::improvement::Recovery;
use crate::tuning::margin::Margins;
use crate::tuning::offline::TuneReport;
use crate::tuning::optim::Algo;
use teleop_common::msg::SwitchOutcome;
use teleop_common::schema::operator::OperatorSummary;

/// The operator station's rendering of the contact force at its defaults (`[force]` of
/// deploy/config/operator.toml, the paper's 5.4): robot force ÷ 35, at most 7 N.
pub use teleop_common::force::{HAND_LIMIT_N, HAND_SCALE_DOWN};

/// Half-width of the moving average that the hand force's oscillation is measured about \[s\].
pub const OSCILLATION_HALF_WIDTH_S: f64 = 0.025;

/// A force-sensor reading above this is contact: 20 standard deviations of the built-in
/// sensor's noise \[N\].
pub const CONTACT_THRESHOLD_N: f64 = 5.0;

/// One experiment of the simulator-validity test.
#[derive(Debug, Clone)]
pub struct ValidityRun {
    /// The experiment's name.
    pub name: String,
    /// What it is.
    pub description: String,
    /// Kept out of identification.
    pub held_out: bool,
    /// Sample times \[s\].
    pub t_s: Vec<f64>,
    /// Measured x \[m\], p1, p2 \[Pa\].
    pub measured: [Vec<f64>; 3],
    /// The nominal model's prediction of the same.
    pub nominal: [Vec<f64>; 3],
    /// The identified model's, when given.
    pub identified: Option<[Vec<f64>; 3]>,
    /// RMS errors of x \[m\], p1, p2 \[Pa\]: nominal.
    pub nominal_rms: [f64; 3],
    /// The same, identified.
    pub identified_rms: Option<[f64; 3]>,
}

/// How a candidate of the search fared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PointKind {
    /// Its whole ISE was computed.
    Accepted,
    /// Stopped once its ISE passed the cut-off (a worse candidate).
    CutShort,
    /// The filtration rejected it (diverged, saturated, overshoot, out of stroke).
    Rejected,
}

/// One candidate the optimiser sent to the shadow.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchPoint {
    /// K1, K2, K3.
    pub k: [f64; 3],
    /// Its cost (ISE, a lower bound when cut short; ∞ when rejected) [m²·s].
    pub cost: f64,
    /// How it fared.
    pub kind: PointKind,
}

/// One optimiser on the search-behaviour window.
#[derive(Debug, Clone)]
pub struct SearchRun {
    /// Which.
    pub algo: Algo,
    /// Every candidate, in the order sent.
    pub points: Vec<SearchPoint>,
    /// (evaluations, best cost so far) after each batch.
    pub history: Vec<(usize, f64)>,
    /// The best gains.
    pub best: [f64; 3],
    /// Their ISE [m²·s].
    pub best_ise_m2s: f64,
    /// Real evaluations.
    pub evaluations: usize,
    /// Evaluations until the best cost was within 1 % of the run's final best.
    pub evals_to_1pct: Option<usize>,
    /// Wall time \[s\].
    pub wall_s: f64,
}

impl SearchRun {
    /// Candidates that fared `kind`.
    pub fn count(&self, kind: PointKind) -> usize {
        self.points.iter().filter(|p| p.kind == kind).count()
    }
}

/// A `tune` run against gains A throughout on the same rig and seed.
#[derive(Debug, Clone)]
pub struct TunedRun {
    /// The scenario's name.
    pub scenario: String,
    /// The tuned run (with its trace).
    pub tuned: TuneReport,
    /// Gains A throughout.
    pub baseline: TuneReport,
    /// Time to improvement of each disturbance, tuned.
    pub recoveries: Vec<Recovery>,
    /// The same with gains A.
    pub baseline_recoveries: Vec<Recovery>,
    /// Wall time of both runs \[s\].
    pub wall_s: f64,
    /// The tuner's window \[s\].
    pub window_s: f64,
}

/// A gain set the switch applied, and how it did on the first whole window after.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AppliedSet {
    /// Time of the switch \[s\].
    pub t_s: f64,
    /// The set.
    pub gains: Gains,
    /// The real ISE of the first whole window that ran it [m²·s] (None: the run ended
    /// first).
    pub ise_m2s: Option<f64>,
    /// Gains A's real ISE over the same stretch, in the run with gains A throughout
    /// [m²·s].
    pub gains_a_ise_m2s: Option<f64>,
}

impl TunedRun {
    /// How many gain sets the switch applied.
    pub fn switch_count(&self) -> usize {
        self.tuned
            .ledger
            .iter()
            .filter(|e| e.outcome == SwitchOutcome::Switched)
            .count()
    }

    /// The starting gains (the baseline's, gains A by default: time 0, their first whole
    /// window) and then every set the switch applied, each with its first whole window's
    /// real ISE and the baseline's over the same stretch.
    pub fn after_switches(&self) -> Vec<AppliedSet> {
        let start = (self.baseline.windows.first()).map(|w| (0.0, w.gains, f64::NEG_INFINITY));
        let switched = self
            .tuned
            .ledger
            .iter()
            .filter(|e| e.outcome == SwitchOutcome::Switched)
            .map(|e| (e.t_s, e.to, e.t_s + self.window_s - 1e-9));
        start
            .into_iter()
            .chain(switched)
            .map(|(t_s, gains, after_s)| {
                let next = self
                    .tuned
                    .windows
                    .iter()
                    .find(|w| w.t_s > after_s && w.gains == gains);
                AppliedSet {
                    t_s,
                    gains,
                    ise_m2s: next.map(|w| w.real_ise_m2s),
                    gains_a_ise_m2s: next.map(|w| self.baseline.ise_between(w.t0_s, w.t_s)),
                }
            })
            .collect()
    }
}

/// One of the paper's Table 3 rows held fixed on our rig.
#[derive(Debug, Clone, Copy)]
pub struct RowRun {
    /// A to G.
    pub label: char,
    /// The row's gains.
    pub gains: Gains,
    /// The paper's cost.
    pub paper_cost: f64,
    /// Median real ISE per window over the run's second half [m²·s].
    pub median_ise_m2s: f64,
    /// The row's loop on the shadow's model linearised at rest at mid-stroke, at full supply
    /// (`tuning::margin`); `None` if the linearisation failed.
    pub at_rest: Option<Margins>,
}

/// A contact run with the tuner on.
#[derive(Debug, Clone)]
pub struct ContactRun {
    /// The scenario's name.
    pub scenario: String,
    /// The run.
    pub report: TuneReport,
    /// Largest force-sensor reading \[N\].
    pub max_force_n: f64,
    /// Largest force in the hand \[N\].
    pub max_hand_n: f64,
    /// Time the hand force sat at its limit \[s\].
    pub hand_limited_s: f64,
    /// RMS of the hand force about its moving average while in contact \[N\].
    pub oscillation_rms_n: f64,
    /// Largest deviation of the same \[N\].
    pub oscillation_max_n: f64,
    /// ∫ F·v dt over the run: the energy the rig put into the ball, net of what the ball
    /// gave back (> 0: the contact dissipated it; the force–position loop's area) \[J\].
    pub contact_energy_j: f64,
    /// RMS tracking error while in contact \[m\].
    pub contact_rms_m: f64,
    /// Switches and rollbacks of the run.
    pub switches: usize,
    /// Rollbacks of the run.
    pub rollbacks: usize,
}

/// The force in the hand for a force-sensor reading `force_n` (compression positive).
pub fn hand_force_n(force_n: f64) -> f64 {
    (force_n / HAND_SCALE_DOWN).clamp(-HAND_LIMIT_N, HAND_LIMIT_N)
}

/// A live run of both stations (`deploy/demo.sh --out DIR`): the operator's figures at its
/// end, with the passivity observer's.
#[derive(Debug, Clone)]
pub struct LiveRun {
    /// The run's directory.
    pub dir: PathBuf,
    /// The operator station's summary.
    pub operator: OperatorSummary,
}

/// The search-behaviour experiment's scenario and window \[s\]: name, start, end.
pub type SearchWindow = (String, f64, f64);

/// Every result.
#[derive(Debug, Clone)]
pub struct PaperResults {
    /// Simulator validity.
    pub validity: Vec<ValidityRun>,
    /// The scenario and window of the search-behaviour test.
    pub search_window: SearchWindow,
    /// Search behaviour: PSO, BF-PSO.
    pub search: Vec<SearchRun>,
    /// The search-behaviour experiment's box.
    pub bounds: ([f64; 3], [f64; 3]),
    /// The pressure drop.
    pub pressure: TunedRun,
    /// The mass disturbance.
    pub mass: TunedRun,
    /// Table 3's rows on our rig.
    pub rows: Vec<RowRun>,
    /// The scenario the rows ran.
    pub rows_scenario: String,
    /// Slow and fast contact.
    pub contact: Vec<ContactRun>,
    /// Live runs of both stations, when given.
    pub live: Vec<LiveRun>,
    /// Whether the shadow ran identified parameters.
    pub identified: bool,
    /// Wall time of everything \[s\].
    pub wall_s: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hand_feels_a_35th_of_the_force_up_to_7_n() {
        assert_eq!(hand_force_n(70.0), 2.0);
        assert_eq!(hand_force_n(-35.0), -1.0);
        assert_eq!(hand_force_n(1000.0), HAND_LIMIT_N);
        assert_eq!(hand_force_n(-1000.0), -HAND_LIMIT_N);
    }
}
