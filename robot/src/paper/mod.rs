//! The paper's experiments, run on the emulated rig and written up side by side with the
//! paper's figures (`teleop-robot paper --out DIR`).
//!
//! Each experiment is a function of the configuration and the seed, run in simulated time
//! through the same code as `experiment`, `optimize` and `tune`; [`write`] renders one
//! markdown report with a PNG per figure and a table per result, the paper's value beside
//! ours. Progress goes through [`Progress`], so that this module has no terminal of its own.
//!
//! What each experiment is:
//! - **Simulator validity (Fig. 9):** the identification experiments (paper §3.1) on the rig,
//!   the model replayed open loop against what the rig's sensors measured.
//! - **Search behaviour (Figs. 10–12):** PSO and BF-PSO on one shadow window in the tuner's
//!   box, every candidate kept (accepted, cut short, rejected by the filtration) and each
//!   one's convergence; safety compared as the share of candidates rejected.
//! - **Table 3:** the gain sets the switch applied in a pressure-drop run with each one's real
//!   ISE beside gains A's on the same stretch; and the paper's rows A–G, each held fixed on
//!   our rig.
//! - **Pressure drop (Figs. 13–14), mass disturbance (5.3):** `tune` runs against gains A
//!   throughout, with the time to improvement.
//! - **Contact (5.4, 5.4.1):** the slow and the fast contact with the tuner on: the force in
//!   the hand at the operator's scale and limit, its oscillation, and the force–position loop.

mod markdown;

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::control::Gains;
use crate::hydraulics::{HydraulicModel, HydraulicParams};
use crate::identify::experiment::{self, EXPERIMENTS, ExperimentError, ExperimentSettings};
use crate::identify::replay;
use crate::plant::{RigConfig, Scenario, ScenarioError};
use crate::report::ReportError;
use crate::report::plot::paper as plots;
use crate::tuning::config::TunerConfig;
use crate::tuning::cost::{GainBounds, ShadowCost};
use crate::tuning::filtration::Filtration;
use crate::tuning::improvement::Recovery;
use crate::tuning::margin::{LinearPlant, Margins};
use crate::tuning::offline::{self, TuneConfig, TuneError, TuneReport};
use crate::tuning::optim::{Algo, Bounds, Cost, OptimError};
use crate::tuning::shadow::{BatchRunner, Shadow, TICK_S};
use teleop_common::msg::SwitchOutcome;
use teleop_common::schema::operator::{OperatorEvent, OperatorSummary};

/// The paper's Table 3: label, gains, "max real system cost value end of single iteration".
pub const PAPER_TABLE3: [(char, Gains, f64); 7] = [
    ('A', g(33.000, 0.300, 0.030), 0.02079),
    ('B', g(55.664, 0.352, 0.046), 0.01235),
    ('C', g(64.701, 0.490, 0.008), 0.01201),
    ('D', g(83.229, 0.376, 0.070), 0.01189),
    ('E', g(112.819, 0.409, 0.079), 0.00981),
    ('F', g(120.018, 0.639, 0.008), 0.00938),
    ('G', g(126.429, 0.451, 0.118), 0.00882),
];

const fn g(k1: f64, k2: f64, k3: f64) -> Gains {
    Gains { k1, k2, k3 }
}

/// The operator station's rendering of the contact force at its defaults (`[force]` of
/// deploy/config/operator.toml, the paper's 5.4): robot force ÷ 35, at most 7 N.
pub use teleop_common::force::{HAND_LIMIT_N, HAND_SCALE_DOWN};

/// Half-width of the moving average that the hand force's oscillation is measured about \[s\].
pub const OSCILLATION_HALF_WIDTH_S: f64 = 0.025;

/// Why the experiments could not run or be written.
#[derive(Debug, thiserror::Error)]
pub enum PaperError {
    /// A built-in scenario did not load.
    #[error("scenario: {0}")]
    Scenario(#[from] ScenarioError),
    /// An identification experiment failed on the rig.
    #[error("experiment: {0}")]
    Experiment(#[from] ExperimentError),
    /// A tuning run failed.
    #[error("tuning run: {0}")]
    Tune(#[from] TuneError),
    /// The optimiser refused its input.
    #[error("optimiser: {0}")]
    Optim(#[from] OptimError),
    /// A figure could not be drawn.
    #[error("figure: {0}")]
    Plot(#[from] ReportError),
    /// A live run's operator events hold no summary (the station did not end cleanly).
    #[error("{0}: no operator summary (did the run end?)")]
    NoSummary(PathBuf),
    /// The report could not be written.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// Where the experiments report how far they are.
pub trait Progress {
    /// An experiment of `steps` steps begins.
    fn begin(&mut self, experiment: &str, steps: u64);
    /// One step of it is done.
    fn step(&mut self, what: &str);
    /// It is done; `summary` is its result in one line.
    fn end(&mut self, summary: &str);
}

/// No progress shown.
#[derive(Debug, Default)]
pub struct Silent;

impl Progress for Silent {
    fn begin(&mut self, _: &str, _: u64) {}
    fn step(&mut self, _: &str) {}
    fn end(&mut self, _: &str) {}
}

/// What the experiments run on.
#[derive(Debug, Clone)]
pub struct PaperConfig {
    /// The nominal plant (the shadow's parameters unless `identified`).
    pub params: HydraulicParams,
    /// Identified parameters: the shadow runs them, and validity compares them too.
    pub identified: Option<HydraulicParams>,
    /// The emulated rig.
    pub rig: RigConfig,
    /// Optimiser, bounds, filtration and switch.
    pub tuner: TunerConfig,
    /// Seed of every run.
    pub seed: u64,
    /// Evaluations of each optimiser in the search-behaviour experiment.
    pub search_budget: usize,
    /// The box of the search-behaviour experiment (`teleop-robot paper` gives it the tuner
    /// file's bounds: the box the live tuner searches, most of which the margin at rest
    /// rejects).
    pub search_box: GainBounds,
}

/// A force-sensor reading above this is contact: 20 standard deviations of the built-in
/// sensor's noise \[N\].
pub const CONTACT_THRESHOLD_N: f64 = 5.0;

impl PaperConfig {
    fn tune_config(&self, scenario: &str) -> Result<TuneConfig, PaperError> {
        let scenario = Scenario::load(scenario)?;
        Ok(TuneConfig {
            params: self.params.clone(),
            shadow_params: self.identified.clone(),
            rig: self.rig.clone(),
            bounds: self.tuner.bounds,
            filtration: self.tuner.filtration,
            switch: self.tuner.switch,
            algo: Some(self.tuner.algo_params(Algo::BfPso)),
            seed: self.seed,
            trace: true,
            ..TuneConfig::new(scenario)
        })
    }
}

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

/// Records every candidate on its way to the cost.
struct Recording<'a> {
    inner: &'a mut dyn Cost,
    points: Vec<SearchPoint>,
}

impl Cost for Recording<'_> {
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    fn evaluate_batch(&mut self, xs: &[Vec<f64>], bounds: &[f64], out: &mut [f64]) {
        self.inner.evaluate_batch(xs, bounds, out);
        for ((x, b), c) in xs.iter().zip(bounds).zip(out.iter()) {
            let kind = if !c.is_finite() {
                PointKind::Rejected
            } else if b.is_finite() && c > b {
                PointKind::CutShort
            } else {
                PointKind::Accepted
            };
            let at = |i: usize| x.get(i).copied().unwrap_or(f64::NAN);
            self.points.push(SearchPoint {
                k: [at(0), at(1), at(2)],
                cost: *c,
                kind,
            });
        }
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

/// Reads the operator's summary from a demo run's `operator.jsonl`.
pub fn read_live(dir: &Path) -> Result<LiveRun, PaperError> {
    let path = dir.join("operator.jsonl");
    let text = std::fs::read_to_string(&path).map_err(|source| PaperError::Io {
        path: path.clone(),
        source,
    })?;
    let summary = text
        .lines()
        .filter_map(|l| serde_json::from_str::<OperatorEvent>(l).ok())
        .find_map(|e| match e {
            OperatorEvent::Summary(s) => Some(*s),
            _ => None,
        })
        .ok_or_else(|| PaperError::NoSummary(path.clone()))?;
    Ok(LiveRun {
        dir: dir.to_owned(),
        operator: summary,
    })
}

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

/// Runs every experiment.
pub fn run(
    cfg: &PaperConfig,
    runner: &dyn BatchRunner,
    progress: &mut dyn Progress,
) -> Result<PaperResults, PaperError> {
    let t0 = Instant::now();
    let validity = validity(cfg, progress)?;
    let (search_window, search) = search(cfg, runner, progress)?;
    let pressure = tuned(cfg, "pressure-drop", runner, progress)?;
    let mass = tuned(cfg, "mass", runner, progress)?;
    let rows_scenario = "sine".to_owned();
    let rows = rows(cfg, &rows_scenario, runner, progress)?;
    let contact = contact(cfg, runner, progress)?;
    Ok(PaperResults {
        validity,
        search_window,
        search,
        bounds: (cfg.search_box.lo, cfg.search_box.hi),
        pressure,
        mass,
        rows,
        rows_scenario,
        contact,
        live: Vec::new(),
        identified: cfg.identified.is_some(),
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

fn channels(p: &replay::Prediction) -> [Vec<f64>; 3] {
    [p.x_m.clone(), p.p1_pa.clone(), p.p2_pa.clone()]
}

fn validity(
    cfg: &PaperConfig,
    progress: &mut dyn Progress,
) -> Result<Vec<ValidityRun>, PaperError> {
    progress.begin("simulator validity (Fig. 9)", EXPERIMENTS.len() as u64);
    let settings = ExperimentSettings::default();
    let substeps = cfg.params.integrator.substeps;
    let mut out = Vec::new();
    for spec in &EXPERIMENTS {
        let mut rig = experiment::emulated_rig(spec, &settings, &cfg.params, &cfg.rig, cfg.seed);
        let d = experiment::run(spec, &settings, &mut rig, cfg.params.supply.pt_pa, cfg.seed)?;
        let nominal = replay::model_for(&cfg.params, &d, substeps);
        let identified = cfg
            .identified
            .as_ref()
            .map(|p| replay::model_for(p, &d, substeps));
        let rms3 = |r: [f64; 4]| [r[0], r[1], r[2]];
        out.push(ValidityRun {
            name: spec.name.to_owned(),
            description: spec.description.to_owned(),
            held_out: spec.held_out,
            t_s: d.t_s.clone(),
            measured: [d.x_m.clone(), d.p1_pa.clone(), d.p2_pa.clone()],
            nominal: channels(&replay::predict(&nominal, &d)),
            identified: identified
                .as_ref()
                .map(|m| channels(&replay::predict(m, &d))),
            nominal_rms: rms3(replay::rms_errors(&nominal, &d)),
            identified_rms: identified.as_ref().map(|m| rms3(replay::rms_errors(m, &d))),
        });
        progress.step(spec.name);
    }
    let worst = out
        .iter()
        .map(|v| v.identified_rms.unwrap_or(v.nominal_rms)[0])
        .fold(0.0, f64::max);
    progress.end(&format!("worst position RMS {:.3} mm", worst * 1e3));
    Ok(out)
}

/// The search-behaviour experiment's scenario and window \[s\]: name, start, end.
pub type SearchWindow = (String, f64, f64);

/// The search-behaviour window: the sine's [4, 6] s.
const SEARCH_SCENARIO: &str = "sine";
const SEARCH_WINDOW: (f64, f64) = (4.0, 2.0);

fn search(
    cfg: &PaperConfig,
    runner: &dyn BatchRunner,
    progress: &mut dyn Progress,
) -> Result<(SearchWindow, Vec<SearchRun>), PaperError> {
    progress.begin("search behaviour (Figs. 10-12)", 2);
    let tc = cfg.tune_config(SEARCH_SCENARIO)?;
    let window = offline::record_window(&tc, SEARCH_WINDOW.0, SEARCH_WINDOW.1)?;
    let shadow = Shadow::new(
        crate::hydraulics::HydraulicModel::new(tc.shadow_params().clone()),
        tc.filtration,
    );
    let bounds = Bounds::new(cfg.search_box.lo.to_vec(), cfg.search_box.hi.to_vec())?;
    let mut runs = Vec::new();
    for algo in [Algo::Pso, Algo::BfPso] {
        let mut cost = ShadowCost::new(&shadow, &window, runner, Filtration::new());
        let mut rec = Recording {
            inner: &mut cost,
            points: Vec::new(),
        };
        let mut opt = cfg.tuner.algo_params(algo).build()?;
        let t0 = Instant::now();
        let r = opt.run(&mut rec, &bounds, cfg.search_budget, cfg.seed)?;
        let wall_s = t0.elapsed().as_secs_f64();
        let at = |i: usize| r.best_x.get(i).copied().unwrap_or(f64::NAN);
        // Without a vetted candidate there is no best to come within 1 % of.
        let evals_to_1pct = r
            .history
            .iter()
            .find(|(_, c)| r.best_cost.is_finite() && *c <= r.best_cost * 1.01)
            .map(|(n, _)| *n);
        runs.push(SearchRun {
            algo,
            points: rec.points,
            history: r.history.clone(),
            best: [at(0), at(1), at(2)],
            best_ise_m2s: r.best_cost,
            evaluations: r.evaluations,
            evals_to_1pct,
            wall_s,
        });
        progress.step(algo.name());
    }
    progress.end(&format!(
        "rejected: PSO {}, BF-PSO {}",
        runs[0].count(PointKind::Rejected),
        runs[1].count(PointKind::Rejected)
    ));
    Ok((
        (
            SEARCH_SCENARIO.to_owned(),
            SEARCH_WINDOW.0,
            SEARCH_WINDOW.0 + SEARCH_WINDOW.1,
        ),
        runs,
    ))
}

fn tuned(
    cfg: &PaperConfig,
    scenario: &str,
    runner: &dyn BatchRunner,
    progress: &mut dyn Progress,
) -> Result<TunedRun, PaperError> {
    progress.begin(scenario, 2);
    let t0 = Instant::now();
    let tc = cfg.tune_config(scenario)?;
    let tuned = offline::run(&tc, runner)?;
    progress.step("tuned");
    let base_cfg = TuneConfig {
        algo: None,
        ..tc.clone()
    };
    let baseline = offline::run(&base_cfg, runner)?;
    progress.step("gains A");
    let recoveries = tuned.recoveries(&tc);
    let baseline_recoveries = baseline.recoveries(&base_cfg);
    let run = TunedRun {
        scenario: scenario.to_owned(),
        tuned,
        baseline,
        recoveries,
        baseline_recoveries,
        wall_s: t0.elapsed().as_secs_f64(),
        window_s: tc.window_s,
    };
    let times: Vec<String> = run.recoveries.iter().map(|r| r.time_text()).collect();
    progress.end(&format!("time to improvement: {}", times.join(", ")));
    Ok(run)
}

/// Median of the real ISE of the windows ending in the second half.
fn second_half_median(r: &TuneReport, duration_s: f64) -> f64 {
    let mut v: Vec<f64> = r
        .windows
        .iter()
        .filter(|w| w.t_s > duration_s / 2.0 + 1e-9)
        .map(|w| w.real_ise_m2s)
        .collect();
    crate::stats::sort(&mut v);
    crate::stats::upper_median_of_sorted(&v)
}

fn rows(
    cfg: &PaperConfig,
    scenario: &str,
    runner: &dyn BatchRunner,
    progress: &mut dyn Progress,
) -> Result<Vec<RowRun>, PaperError> {
    progress.begin("Table 3 rows A-G", PAPER_TABLE3.len() as u64);
    let mut out = Vec::new();
    for (label, gains, paper_cost) in PAPER_TABLE3 {
        let mut tc = cfg.tune_config(scenario)?;
        tc.algo = None;
        tc.trace = false;
        tc.switch.linear = gains;
        let r = offline::run(&tc, runner)?;
        let model = HydraulicModel::new(tc.shadow_params().clone());
        let ps_pa = model.params().supply.ps_pa;
        let rest = model.rest_state_at_supply(0.5 * model.params().cylinder.stroke_m, ps_pa);
        let delay = model.params().drive.delay_ticks;
        let at_rest = LinearPlant::at(&model, &rest, 0.0, ps_pa, 0.0, delay, TICK_S)
            .map(|p| p.margins(&gains, &tc.pid));
        out.push(RowRun {
            label,
            gains,
            paper_cost,
            median_ise_m2s: second_half_median(&r, tc.duration_s),
            at_rest,
        });
        progress.step(&label.to_string());
    }
    progress.end(&format!(
        "G/A: ours {:.3}, paper {:.3}",
        out[6].median_ise_m2s / out[0].median_ise_m2s,
        out[6].paper_cost / out[0].paper_cost
    ));
    Ok(out)
}

fn contact(
    cfg: &PaperConfig,
    runner: &dyn BatchRunner,
    progress: &mut dyn Progress,
) -> Result<Vec<ContactRun>, PaperError> {
    progress.begin("contact, tuner on (5.4, 5.4.1)", 2);
    let mut out = Vec::new();
    for scenario in ["contact-slow", "contact-fast"] {
        let tc = cfg.tune_config(scenario)?;
        let report = offline::run(&tc, runner)?;
        out.push(contact_figures(scenario, report));
        progress.step(scenario);
    }
    progress.end(&format!(
        "largest hand force {:.2} N (slow), {:.2} N (fast)",
        out[0].max_hand_n, out[1].max_hand_n
    ));
    Ok(out)
}

/// The contact figures of a traced run.
pub fn contact_figures(scenario: &str, report: TuneReport) -> ContactRun {
    let tr = &report.trace;
    let hand: Vec<f64> = tr.iter().map(|t| hand_force_n(t.force_n)).collect();
    let mean = replay::centred_mean(&hand, (OSCILLATION_HALF_WIDTH_S / TICK_S).round() as usize);
    let (mut ss, mut n, mut max_dev, mut e_ss, mut limited) = (0.0, 0usize, 0.0f64, 0.0, 0usize);
    for (k, t) in tr.iter().enumerate() {
        if hand[k].abs() >= HAND_LIMIT_N {
            limited += 1;
        }
        if t.force_n.abs() <= CONTACT_THRESHOLD_N {
            continue;
        }
        let dev = hand[k] - mean[k];
        ss += dev * dev;
        max_dev = max_dev.max(dev.abs());
        let e = t.ref_m - t.x_m;
        e_ss += e * e;
        n += 1;
    }
    let energy: f64 = tr.iter().map(|t| t.force_n * t.v_mps * TICK_S).sum();
    let outcome = |o: SwitchOutcome| report.ledger.iter().filter(|e| e.outcome == o).count();
    ContactRun {
        scenario: scenario.to_owned(),
        max_force_n: tr.iter().map(|t| t.force_n.abs()).fold(0.0, f64::max),
        max_hand_n: hand.iter().map(|h| h.abs()).fold(0.0, f64::max),
        hand_limited_s: limited as f64 * TICK_S,
        oscillation_rms_n: if n > 0 { (ss / n as f64).sqrt() } else { 0.0 },
        oscillation_max_n: max_dev,
        contact_energy_j: energy,
        contact_rms_m: if n > 0 { (e_ss / n as f64).sqrt() } else { 0.0 },
        switches: outcome(SwitchOutcome::Switched),
        rollbacks: outcome(SwitchOutcome::RolledBack),
        report,
    }
}

/// Writes `paper.md` and its figures into `dir`; returns the files written.
pub fn write(r: &PaperResults, dir: &Path) -> Result<Vec<PathBuf>, PaperError> {
    std::fs::create_dir_all(dir).map_err(|source| PaperError::Io {
        path: dir.to_owned(),
        source,
    })?;
    let mut files = Vec::new();
    for v in &r.validity {
        let path = dir.join(format!("fig9-validity-{}.png", v.name));
        plots::validity(&path, v)?;
        files.push(path);
    }
    let path = dir.join("fig10-11-search.png");
    plots::search(&path, &r.search, r.bounds)?;
    files.push(path);
    let path = dir.join("fig12-convergence.png");
    plots::convergence(&path, &r.search)?;
    files.push(path);
    for (run, name) in [
        (&r.pressure, "fig13-14-pressure-drop.png"),
        (&r.mass, "fig15-mass.png"),
    ] {
        let path = dir.join(name);
        plots::tracking(&path, run)?;
        files.push(path);
    }
    for c in &r.contact {
        let path = dir.join(format!("fig21-22-{}.png", c.scenario));
        plots::contact(&path, c)?;
        files.push(path);
    }
    let md = markdown::render(r, &files);
    let path = dir.join("paper.md");
    std::fs::write(&path, md).map_err(|source| PaperError::Io {
        path: path.clone(),
        source,
    })?;
    files.push(path);
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tuning::offline::TickTrace;
    use crate::tuning::optim::FnCost;

    #[test]
    fn the_hand_feels_a_35th_of_the_force_up_to_7_n() {
        assert_eq!(hand_force_n(70.0), 2.0);
        assert_eq!(hand_force_n(-35.0), -1.0);
        assert_eq!(hand_force_n(1000.0), HAND_LIMIT_N);
        assert_eq!(hand_force_n(-1000.0), -HAND_LIMIT_N);
    }

    fn traced(force_n: impl Fn(usize) -> f64, v_mps: impl Fn(usize) -> f64) -> TuneReport {
        let trace = (0..4000)
            .map(|k| TickTrace {
                t_s: k as f64 * TICK_S,
                ref_m: 0.5,
                x_m: 0.5 - 1e-3,
                v_mps: v_mps(k),
                force_n: force_n(k),
                ps_pa: 14e6,
            })
            .collect();
        TuneReport {
            trace,
            ..TuneReport::default()
        }
    }

    /// A contact whose force rises smoothly to 100 N and carries a 40 Hz ripple of 35 N
    /// (1 N in the hand): the oscillation is the ripple's RMS in the hand; the energy is
    /// ∫F·v dt; the time at the hand's limit is counted.
    #[test]
    fn contact_figures_measure_the_ripple_energy_and_limit() {
        let contact = |k: usize| (1000..3000).contains(&k);
        let mean_n = |k: usize| {
            if !contact(k) {
                return 0.0;
            }
            let ramp = ((k - 1000).min(3000 - k) as f64 / 200.0).min(1.0);
            100.0 * ramp
        };
        let ripple_n = |k: usize| {
            let t_s = k as f64 * TICK_S;
            if contact(k) {
                35.0 * (2.0 * std::f64::consts::PI * 40.0 * t_s).sin()
            } else {
                0.0
            }
        };
        let c = contact_figures(
            "synthetic",
            traced(
                |k| mean_n(k) + ripple_n(k),
                |k| if contact(k) { 0.01 } else { 0.0 },
            ),
        );
        // A sine of amplitude 1 N has RMS 1/√2; the 51 ms average leaves a few % of it.
        let want = 1.0 / 2f64.sqrt();
        assert!(
            (c.oscillation_rms_n - want).abs() < 0.05,
            "{}",
            c.oscillation_rms_n
        );
        assert!(
            c.oscillation_max_n > 0.9 && c.oscillation_max_n < 1.15,
            "{}",
            c.oscillation_max_n
        );
        // ∫ F v dt at 0.01 m/s: the ripple's whole periods cancel, the mean's ramps give
        // 100 N × (2 s − 0.2 s).
        assert!(
            (c.contact_energy_j - 1.8).abs() < 0.01,
            "{}",
            c.contact_energy_j
        );
        assert!((c.contact_rms_m - 1e-3).abs() < 1e-12);
        assert_eq!(c.hand_limited_s, 0.0);
        assert!(
            (c.max_hand_n - 135.0 / 35.0).abs() < 0.01,
            "{}",
            c.max_hand_n
        );

        // 300 N from 3.5 s on: 8.6 N, held at the hand's 7 N for 0.5 s.
        let c = contact_figures(
            "limit",
            traced(|k| if k >= 3500 { 300.0 } else { 0.0 }, |_| 0.0),
        );
        assert!(
            (c.hand_limited_s - 0.5).abs() < 1e-9,
            "{}",
            c.hand_limited_s
        );
        assert_eq!(c.max_hand_n, HAND_LIMIT_N);
        assert_eq!(c.contact_energy_j, 0.0);
    }

    /// Every candidate is recorded with how it fared: rejected (non-finite), cut short
    /// (above a finite cut-off) or accepted.
    #[test]
    fn the_recording_cost_sorts_every_candidate() {
        let mut inner = FnCost::new(3, |x: &[f64]| if x[0] > 1.0 { f64::INFINITY } else { x[1] });
        let mut rec = Recording {
            inner: &mut inner,
            points: Vec::new(),
        };
        let xs = vec![
            vec![0.5, 2.0, 0.0],
            vec![2.0, 0.0, 0.0],
            vec![0.1, 0.3, 0.0],
        ];
        let mut out = vec![0.0; 3];
        rec.evaluate_batch(&xs, &[1.0, f64::INFINITY, f64::INFINITY], &mut out);
        let kinds: Vec<PointKind> = rec.points.iter().map(|p| p.kind).collect();
        assert_eq!(
            kinds,
            [
                PointKind::CutShort,
                PointKind::Rejected,
                PointKind::Accepted
            ]
        );
        assert_eq!(rec.points[2].k, [0.1, 0.3, 0.0]);
    }
}
