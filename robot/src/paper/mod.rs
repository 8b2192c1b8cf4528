//! The paper's experiments, run on the emulated rig and written up side by side with the
//! paper's figures (`teleop-robot paper --out DIR`).
//!
//! Each experiment is a function of the configuration and the seed, run in simulated time
//! through the same code as `experiment`, `optimize` and `tune`; [`write()`] renders one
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

mod experiments;
mod markdown;
pub(crate) mod runs;

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::control::Gains;
use crate::hydraulics::HydraulicParams;
use crate::identify::experiment::ExperimentError;
use crate::parallel::ParallelMap;
use crate::plant::{RigConfig, Scenario, ScenarioError};
use crate::report::ReportError;
use crate::report::plot::paper as plots;
use crate::tuning::config::TunerConfig;
use crate::tuning::cost::GainBounds;
use crate::tuning::offline::{TuneConfig, TuneError};
use crate::tuning::optim::{Algo, OptimError};
use teleop_common::config::{Invalid, Validate};
use teleop_common::schema::operator::OperatorEvent;

pub use experiments::contact_figures;
pub use runs::{
    AppliedSet, CONTACT_THRESHOLD_N, ContactRun, HAND_LIMIT_N, HAND_SCALE_DOWN, LiveRun,
    OSCILLATION_HALF_WIDTH_S, PaperResults, PointKind, RowRun, SearchPoint, SearchRun,
    SearchWindow, TunedRun, ValidityRun, hand_force_n,
};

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

impl Validate for PaperConfig {
    fn validate(&self) -> Result<(), Invalid> {
        self.params.validate_in("params")?;
        if let Some(p) = &self.identified {
            p.validate_in("identified")?;
        }
        self.rig.validate_in("rig")?;
        self.tuner.validate_in("tuner")?;
        if self.search_budget == 0 {
            return Err(Invalid::new("search_budget", "must be at least 1"));
        }
        self.search_box.validate_in("search_box")
    }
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

/// Runs every experiment.
pub fn run(
    cfg: &PaperConfig,
    runner: &dyn ParallelMap,
    progress: &mut dyn Progress,
) -> Result<PaperResults, PaperError> {
    let t0 = Instant::now();
    let validity = experiments::validity(cfg, progress)?;
    let (search_window, search) = experiments::search(cfg, runner, progress)?;
    let pressure = experiments::tuned(cfg, "pressure-drop", runner, progress)?;
    let mass = experiments::tuned(cfg, "mass", runner, progress)?;
    let rows_scenario = "sine".to_owned();
    let rows = experiments::rows(cfg, &rows_scenario, runner, progress)?;
    let contact = experiments::contact(cfg, runner, progress)?;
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

    fn config() -> PaperConfig {
        let params = HydraulicParams::default();
        let tuner = TunerConfig::default();
        PaperConfig {
            params,
            identified: None,
            rig: RigConfig::default(),
            search_box: tuner.bounds,
            tuner,
            seed: 1,
            search_budget: 1000,
        }
    }

    #[test]
    fn the_default_settings_pass_and_a_bad_value_is_named_by_its_key() {
        assert_eq!(config().validate(), Ok(()));
        let key = |c: PaperConfig| c.validate().map_err(|e| e.key);
        let mut c = config();
        c.search_budget = 0;
        assert_eq!(key(c), Err("search_budget".to_owned()));
        let mut c = config();
        c.search_box.hi[1] = -1.0;
        assert_eq!(key(c), Err("search_box.hi[1]".to_owned()));
        let mut c = config();
        let mut identified = HydraulicParams::default();
        identified.cylinder.mass_kg = -1.0;
        c.identified = Some(identified);
        assert!(matches!(key(c), Err(k) if k.starts_with("identified.")));
    }
}
