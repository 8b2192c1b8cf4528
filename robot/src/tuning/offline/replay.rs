//! Windows judged again: a recording's windows through the core ([`replay`]), and one window
//! of a scenario as the tuner would see it ([`record_window`]) for `evaluate` and `optimize`.

use teleop_common::config::Invalid;
use teleop_common::schema::JudgedWindow;

use super::config::{TuneConfig, TuneError, ticks};
use crate::control::{Gains, Pid, PidConfig, TICK_S};
use crate::hydraulics::{HydraulicModel, HydraulicParams, ModelOptions};
use crate::parallel::ParallelMap;
use crate::plant::observer::StateObserver;
use crate::plant::{EmulatedRig, Plant};
use crate::tuning::core::{CoreSettings, TunerCore};
use crate::tuning::filtration::FiltrationConfig;
use crate::tuning::optim::OptimError;
use crate::tuning::search::SearchSettings;
use crate::tuning::shadow::Shadow;
use crate::tuning::switch::{IntelligentSwitch, LedgerEntry, SwitchConfig};
use crate::tuning::window::WindowData;

/// What a replay decided on one window.
#[derive(Debug, Clone, PartialEq)]
pub struct Replayed {
    /// The best candidate the search found, if any.
    pub candidate: Option<Gains>,
    /// Its shadow ISE [m²·s].
    pub shadow_ise_m2s: Option<f64>,
    /// The switch's decision.
    pub entry: LedgerEntry,
}

/// Judges a recording's windows again, in order, through the core ([`TunerCore::replay`])
/// with a switch that starts as the station's did: the candidates, shadow ISEs and decisions
/// the live tuner made, when `nominal`, `filtration`, `search` and `switch` are the
/// station's settings.
pub fn replay(
    windows: &[JudgedWindow],
    nominal: &HydraulicParams,
    filtration: FiltrationConfig,
    search: &SearchSettings,
    switch: SwitchConfig,
    pid: PidConfig,
    runner: &dyn ParallelMap,
) -> Result<Vec<Replayed>, OptimError> {
    let shadow = Shadow::new(
        HydraulicModel::with_options(nominal.clone(), ModelOptions::default()),
        filtration,
    );
    let settings = CoreSettings {
        window_ticks: 2,
        onset_ticks: 0,
        dt_s: TICK_S,
        search: search.clone(),
    };
    let mut core = TunerCore::new(settings, shadow, IntelligentSwitch::new(switch))?;
    Ok(windows
        .iter()
        .filter_map(|w| core.replay(w, pid, runner))
        .map(|r| Replayed {
            candidate: r.search.best.map(|b| b.gains()),
            shadow_ise_m2s: r.report.shadow_ise_m2s,
            entry: r.entry,
        })
        .collect())
}

/// The window `[start_s, start_s + window_s)` of `cfg.scenario` as the tuner would see it with
/// the linear gains in the loop from t = 0: the fixed cost of `teleop-robot evaluate` and
/// `optimize`, so that any optimiser can be compared on exactly the same window.
pub fn record_window(
    cfg: &TuneConfig,
    start_s: f64,
    window_s: f64,
) -> Result<WindowData, TuneError> {
    let start_tick = ticks(start_s);
    let window_ticks = ticks(window_s);
    if !start_s.is_finite() || start_s < 0.0 || window_ticks < 2 {
        return Err(Invalid::new(
            "window_s",
            format!(
                "a window of at least 2 ticks from a start ≥ 0, got {window_s} s from {start_s} s"
            ),
        )
        .into());
    }
    let nominal =
        HydraulicModel::with_options(cfg.shadow_params().clone(), ModelOptions::default());
    let mut rig = EmulatedRig::new(
        &cfg.params,
        cfg.rig.clone(),
        ModelOptions::default(),
        &cfg.scenario,
        cfg.seed,
    );
    let mut observer = StateObserver::new(nominal);
    let mut pid = Pid::new(cfg.pid);
    let linear = cfg.switch.linear;
    let mut window = WindowData {
        index: 0,
        t0_s: start_tick as f64 * TICK_S,
        initial: rig.state().to_owned(),
        pid,
        drive: *observer.drive(),
        reference_m: Vec::with_capacity(window_ticks),
        ps_pa: Vec::with_capacity(window_ticks),
        fext_n: Vec::with_capacity(window_ticks),
    };
    for k in 0..start_tick + window_ticks {
        let t_s = k as f64 * TICK_S;
        let meas = rig.measure();
        if k == start_tick {
            window.initial = observer.estimate(&meas);
            window.pid = pid;
            window.drive = *observer.drive();
        }
        let r = cfg.scenario.reference.at(t_s);
        let u = pid.update(&linear, r - meas.x_m, TICK_S).u_v;
        if k >= start_tick {
            window.reference_m.push(r);
            window.ps_pa.push(meas.ps_pa);
            window.fext_n.push(meas.force_n);
        }
        observer.update(&meas, u);
        if rig.step(u, TICK_S).is_err() {
            break;
        }
    }
    Ok(window)
}
