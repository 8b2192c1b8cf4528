//! What an offline run needs ([`TuneConfig`]), its bounds, and why a run could not start or
//! go on ([`TuneError`]).

use teleop_common::config::{Invalid, Validate, in_range, positive};

use crate::control::{PidConfig, TICK_S};
use crate::hydraulics::{HydraulicModel, HydraulicParams, ModelOptions};
use crate::identify::online::{OnlineConfig, OnlineError};
use crate::plant::{RigConfig, Scenario};
use crate::tuning::config::{check_budget, check_onset_window_s, check_window_s};
use crate::tuning::core::{CoreSettings, TunerCore};
use crate::tuning::cost::GainBounds;
use crate::tuning::filtration::FiltrationConfig;
use crate::tuning::optim::{AlgoParams, OptimError};
use crate::tuning::search::SearchSettings;
use crate::tuning::shadow::Shadow;
use crate::tuning::switch::{IntelligentSwitch, SwitchConfig};

/// Everything an offline tuning run needs.
#[derive(Debug, Clone)]
pub struct TuneConfig {
    /// The scenario (reference, disturbances, duration).
    pub scenario: Scenario,
    /// Run length \[s\].
    pub duration_s: f64,
    /// Nominal parameters: the rig applies its offsets to them, and the shadow runs them
    /// unless `shadow_params` is given.
    pub params: HydraulicParams,
    /// The shadow's own parameters (an identified plant); `params` when `None`.
    pub shadow_params: Option<HydraulicParams>,
    /// The emulated rig's offsets and sensors.
    pub rig: RigConfig,
    /// Controller settings.
    pub pid: PidConfig,
    /// The optimiser and its parameters; `None` keeps the linear gains throughout.
    pub algo: Option<AlgoParams>,
    /// Window length T \[s\].
    pub window_s: f64,
    /// Length of the first window after the reference starts to move from rest \[s\]
    /// ([`crate::tuning::onset`]); 0, or `window_s` and more, keeps every window whole.
    pub onset_window_s: f64,
    /// Most evaluations per window's search.
    pub budget_evals: usize,
    /// Search bounds.
    pub bounds: GainBounds,
    /// Filtration bounds.
    pub filtration: FiltrationConfig,
    /// Switch settings (its `linear` gains are the starting gains).
    pub switch: SwitchConfig,
    /// Seed of the rig (noise, loads) and of the searches.
    pub seed: u64,
    /// Remember every rejected gain set (audit; costs memory).
    pub record_rejections: bool,
    /// Online re-identification of the shadow from the rig's measurements; `None`: the
    /// shadow keeps its parameters.
    pub reidentify: Option<OnlineConfig>,
    /// Keep every tick's reference, position and force, each window's shadow trajectory for
    /// the gains in the loop and the core's records ([`super::TuneReport::trace`],
    /// [`super::TuneReport::shadow_paths`], [`super::TuneReport::records`], and its samples).
    pub trace: bool,
}

impl TuneConfig {
    /// The parameters the shadow (and the state observer) run.
    pub fn shadow_params(&self) -> &HydraulicParams {
        self.shadow_params.as_ref().unwrap_or(&self.params)
    }

    /// Defaults: BF-PSO, 2 s windows, the paper's gains A as the linear controller.
    pub fn new(scenario: Scenario) -> Self {
        Self {
            duration_s: scenario.duration_s,
            scenario,
            params: HydraulicParams::default(),
            shadow_params: None,
            rig: RigConfig::default(),
            pid: PidConfig::default(),
            algo: Some(AlgoParams::BfPso(Default::default())),
            window_s: 2.0,
            onset_window_s: 1.0,
            budget_evals: 5000,
            bounds: GainBounds::default(),
            filtration: FiltrationConfig::default(),
            switch: SwitchConfig::default(),
            seed: 1,
            record_rejections: false,
            reidentify: None,
            trace: false,
        }
    }

    /// The core this run drives: its settings, the shadow on [`TuneConfig::shadow_params`]
    /// with the filtration, the switch at the linear gains. The live tuner's core is built
    /// from the station's settings the same way.
    pub fn core(&self) -> Result<TunerCore, OptimError> {
        let nominal =
            HydraulicModel::with_options(self.shadow_params().clone(), ModelOptions::default());
        TunerCore::new(
            self.core_settings(),
            Shadow::new(nominal, self.filtration),
            IntelligentSwitch::new(self.switch),
        )
    }

    /// The core's settings for this run.
    pub fn core_settings(&self) -> CoreSettings {
        CoreSettings {
            window_ticks: ticks(self.window_s),
            onset_ticks: ticks(self.onset_window_s),
            dt_s: TICK_S,
            search: SearchSettings {
                algo: self.algo.clone(),
                bounds: self.bounds,
                budget_evals: self.budget_evals,
                seed: self.seed,
                record_rejections: self.record_rejections,
                warm_starts: Vec::new(),
            },
        }
    }
}

/// The longest offline run \[s\].
pub const MAX_DURATION_S: f64 = 86_400.0;

impl Validate for TuneConfig {
    /// The same bounds as the station's `[tuner]` for the settings they share; the window no
    /// longer than the run.
    fn validate(&self) -> Result<(), Invalid> {
        positive("duration_s", self.duration_s)?;
        in_range("duration_s", self.duration_s, 0.0, MAX_DURATION_S)?;
        check_window_s("window_s", self.window_s)?;
        if self.window_s > self.duration_s {
            return Err(Invalid::new(
                "window_s",
                format!(
                    "must be at most the run ({} s), got {}",
                    self.duration_s, self.window_s
                ),
            ));
        }
        check_onset_window_s("onset_window_s", self.onset_window_s)?;
        check_budget("budget_evals", self.budget_evals)?;
        self.pid.validate().map_err(|e| e.prefixed("pid"))?;
        self.bounds.validate().map_err(|e| e.prefixed("bounds"))?;
        self.filtration
            .validate()
            .map_err(|e| e.prefixed("filtration"))?;
        self.switch.validate().map_err(|e| e.prefixed("switch"))?;
        if let Some(a) = &self.algo {
            a.validate()
                .map_err(|e| Invalid::new("algo", e.to_string()))?;
        }
        Ok(())
    }
}

/// `s` seconds in whole ticks (0 for what is not a positive length).
pub(super) fn ticks(s: f64) -> usize {
    if s.is_finite() && s > 0.0 {
        (s / TICK_S).round() as usize
    } else {
        0
    }
}

/// Why a run could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    /// Bad settings.
    #[error(transparent)]
    Invalid(#[from] Invalid),
    /// Bad optimiser parameters or bounds.
    #[error(transparent)]
    Optim(#[from] OptimError),
    /// Re-identification could not start or failed.
    #[error("re-identification: {0}")]
    Online(#[from] OnlineError),
}
