//! The whole scheme offline, in simulated time (`teleop-robot tune`): the emulated rig as the
//! real system; the state observer, shadow simulator, optimiser, filtration and intelligent
//! switch as in operation.
//!
//! Timing: the tuner searches on each finished window and the switch decides at its end; in
//! simulated time the search takes no time, so its gains can act from the next window on.
//! (Live, a default BF-PSO search takes about one window of wall time: see the benchmark.)

use serde::Serialize;

use teleop_common::schema::JudgedWindow;

use super::cost::{Deadline, GainBounds};
use super::filtration::FiltrationConfig;
use super::filtration::FiltrationCounts;
use super::improvement::{self, IseWindow, Recovery};
use super::onset::{Cut, WindowPlan};
use super::optim::{AlgoParams, Bounds, OptimError};
use super::search::{Live, SearchSettings, judge};
use super::shadow::{BatchRunner, Shadow};
use super::switch::{IntelligentSwitch, LedgerEntry, SwitchConfig, SwitchOutcome};
use super::window::WindowData;
use crate::control::{Gains, Pid, PidConfig, TICK_S};
use crate::hydraulics::{HydraulicModel, HydraulicParams, ModelOptions};
use crate::identify::online::{OnlineConfig, OnlineError, OnlineIdentifier, OnlineUpdate};
use crate::identify::window::MeasurementWindow;
use crate::identify::{Serial, replay};
use crate::plant::observer::StateObserver;
use crate::plant::{EmulatedRig, Plant, PlantFault, RigConfig, Scenario};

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
    /// ([`super::onset`]); 0, or `window_s` and more, keeps every window whole.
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
    /// Keep every tick's reference, position and force, and each window's shadow trajectory
    /// for the gains in the loop ([`TuneReport::trace`], [`TuneReport::shadow_paths`]).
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
}

/// One tick of the rig as the loop saw it ([`TuneConfig::trace`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TickTrace {
    /// Loop time \[s\].
    pub t_s: f64,
    /// Reference \[m\].
    pub ref_m: f64,
    /// Measured position \[m\].
    pub x_m: f64,
    /// Measured velocity [m/s].
    pub v_mps: f64,
    /// Force sensor reading, positive in compression \[N\].
    pub force_n: f64,
    /// Measured supply pressure \[Pa\].
    pub ps_pa: f64,
}

/// The shadow's trajectory over one window for the gains the loop ran then.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShadowPath {
    /// Loop time of the window's first tick \[s\].
    pub t0_s: f64,
    /// Position at each tick the shadow ran \[m\].
    pub x_m: Vec<f64>,
}

/// One window of the run.
#[derive(Debug, Clone, Serialize)]
pub struct WindowRecord {
    /// Window index.
    pub window: u64,
    /// Start of the window \[s\].
    pub t0_s: f64,
    /// End of the window \[s\].
    pub t_s: f64,
    /// The gains in the real loop at the window's end (after any blend in it).
    pub gains: Gains,
    /// The real loop's ISE over the window [m²·s].
    pub real_ise_m2s: f64,
    /// The best vetted candidate's shadow ISE on the window, if the search found one [m²·s].
    pub shadow_ise_m2s: Option<f64>,
    /// Shadow ISE of the linear gains on the window [m²·s].
    pub linear_ise_est_m2s: f64,
    /// Shadow ISE of the gains the switch had in the loop over the window, the shadow's
    /// prediction of `real_ise_m2s` when no blend ran in it [m²·s] (∞: rejected).
    pub current_shadow_ise_m2s: f64,
    /// The switch's decision at the window's end.
    pub outcome: SwitchOutcome,
    /// Real evaluations the search spent.
    pub evaluations: usize,
    /// The filtration's counts for this window's search.
    pub counts: FiltrationCounts,
    /// The shadow's open-loop prediction error over the window, RMS of (x \[m\], p1 \[Pa\],
    /// p2 \[Pa\]): the model replayed from the window's first measured sample under the
    /// measured valve command and supply, against the measurements.
    pub shadow_rms: [f64; 3],
    /// Swaps of the shadow's parameters so far (0: the starting parameters).
    pub model_version: u64,
}

/// What a run produced.
#[derive(Debug, Clone, Default)]
pub struct TuneReport {
    /// Every window, in order.
    pub windows: Vec<WindowRecord>,
    /// Every switch decision.
    pub ledger: Vec<LedgerEntry>,
    /// Filtration counts over the whole run.
    pub totals: FiltrationCounts,
    /// Every gain set the switch sent to the real loop (blend targets), in order.
    pub reached_loop: Vec<Gains>,
    /// Every rejected candidate, when recording.
    pub rejected: Vec<Gains>,
    /// Best-ISE-versus-evaluations of each window's search (convergence).
    pub convergence: Vec<Vec<(usize, f64)>>,
    /// A plant fault that ended the run early.
    pub fault: Option<PlantFault>,
    /// Every re-identification update, with the time it was made \[s\].
    pub model_updates: Vec<(f64, OnlineUpdate)>,
    /// Every tick, when [`TuneConfig::trace`].
    pub trace: Vec<TickTrace>,
    /// Every window's shadow trajectory for the gains in the loop, when [`TuneConfig::trace`].
    pub shadow_paths: Vec<ShadowPath>,
    /// Every tick's time and tracking error, (t \[s\], reference − position \[m\]), and
    /// the end of the last tick with its error again: the time to improvement is measured on
    /// them, in windows of its own.
    pub errors: Vec<(f64, f64)>,
}

impl TuneReport {
    /// The real loop's ISE over the ticks from `t0_s` up to the end `t_s` (the end of the
    /// last tick, as [`WindowRecord`]'s), as a window's [m²·s]: another run's window compared
    /// on the same stretch of the scenario.
    pub fn ise_between(&self, t0_s: f64, t_s: f64) -> f64 {
        self.errors
            .iter()
            .filter(|(t, _)| *t > t0_s - 0.5 * TICK_S && *t < t_s - 0.5 * TICK_S)
            .map(|(_, e)| e * e * TICK_S)
            .sum()
    }

    /// Sum of the real ISE over windows whose end lies after `from_s` [m²·s].
    pub fn real_ise_after(&self, from_s: f64) -> f64 {
        self.windows
            .iter()
            .filter(|w| w.t_s - 0.5 * TICK_S > from_s)
            .map(|w| w.real_ise_m2s)
            .sum()
    }
}

impl TuneReport {
    /// The time to improvement after each of the scenario's disturbances (see
    /// [`super::improvement`]): the real loop's ISE in windows of `cfg.window_s` counted from
    /// each disturbance ([`improvement::binned_ise`], as the report bins a recording), not
    /// the tuner's windows, whose first after a start of motion is shorter.
    pub fn recoveries(&self, cfg: &TuneConfig) -> Vec<Recovery> {
        // The window as run: a whole number of ticks.
        let window_s = (cfg.window_s / TICK_S).round() * TICK_S;
        let disturbances = cfg.scenario.all_disturbances();
        let windows: Vec<IseWindow> =
            improvement::binned_ise(&self.errors, &disturbances, window_s, 1.5 * TICK_S);
        let end_s = self.errors.last().map_or(0.0, |(t, _)| *t);
        improvement::recoveries(
            &windows,
            &disturbances,
            end_s,
            improvement::phases(cfg.scenario.reference.period_s(), window_s),
        )
    }
}

/// Why a run could not start.
#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    /// Bad optimiser parameters or bounds.
    #[error(transparent)]
    Optim(#[from] OptimError),
    /// Bad window.
    #[error("window_s must be at least 2 ticks and at most the run, got {0} s")]
    Window(f64),
    /// Re-identification could not start or failed.
    #[error("re-identification: {0}")]
    Online(#[from] OnlineError),
}

/// A hook that may replace the switch's decision at a window's end (tests: forced proposals).
pub type ForceHook<'a> = dyn FnMut(u64, &mut IntelligentSwitch, f64) -> Option<LedgerEntry> + 'a;

/// Runs the scheme; `runner` evaluates the shadow's batches.
pub fn run(cfg: &TuneConfig, runner: &dyn BatchRunner) -> Result<TuneReport, TuneError> {
    run_with_hook(cfg, runner, &mut |_, _, _| None)
}

/// As [`run`], with a hook called at each window's end before the switch decides.
pub fn run_with_hook(
    cfg: &TuneConfig,
    runner: &dyn BatchRunner,
    hook: &mut ForceHook<'_>,
) -> Result<TuneReport, TuneError> {
    let window_ticks = (cfg.window_s / TICK_S).round() as usize;
    let total_ticks = (cfg.duration_s / TICK_S).round() as usize;
    if window_ticks < 2 || window_ticks > total_ticks.max(2) || !cfg.window_s.is_finite() {
        return Err(TuneError::Window(cfg.window_s));
    }
    Bounds::new(cfg.bounds.lo.to_vec(), cfg.bounds.hi.to_vec())?;
    if let Some(a) = &cfg.algo {
        a.validate().map_err(OptimError::from)?;
    }
    let search = SearchSettings {
        algo: cfg.algo.clone(),
        bounds: cfg.bounds,
        budget_evals: cfg.budget_evals,
        seed: cfg.seed,
        record_rejections: cfg.record_rejections,
        warm_starts: Vec::new(),
    };
    let nominal =
        HydraulicModel::with_options(cfg.shadow_params().clone(), ModelOptions::default());
    let mut shadow = Shadow::new(nominal.clone(), cfg.filtration);
    let mut online = match &cfg.reidentify {
        Some(c) => Some(OnlineIdentifier::new(*c, cfg.shadow_params(), None)?),
        None => None,
    };
    let mut shadow_params = cfg.shadow_params().clone();
    let mut model_version = 0u64;
    let reid_ticks = cfg
        .reidentify
        .map_or(0, |c| (c.window_s / TICK_S).round() as usize);
    let mut samples = MeasurementWindow::new(reid_ticks.max(window_ticks), TICK_S);
    let mut rig = EmulatedRig::new(
        &cfg.params,
        cfg.rig.clone(),
        ModelOptions::default(),
        &cfg.scenario,
        cfg.seed,
    );
    let mut observer = StateObserver::new(nominal);
    let mut pid = Pid::new(cfg.pid);
    let mut switch = IntelligentSwitch::new(cfg.switch);
    let linear = cfg.switch.linear;
    let mut plan = WindowPlan::new(window_ticks, onset_ticks(cfg), TICK_S);
    // The real loop's ISE over the window being recorded [m²·s]; its ticks are `refs`.
    let mut w_ise_m2s = 0.0f64;
    let mut report = TuneReport {
        errors: Vec::with_capacity(total_ticks + 1),
        ..TuneReport::default()
    };

    let mut window_index = 0u64;
    let mut w_start: Option<(
        f64,
        crate::hydraulics::HydraulicState,
        Pid,
        crate::hydraulics::CommandPath,
    )> = None;
    let (mut refs, mut ps, mut fext) = (
        Vec::with_capacity(window_ticks),
        Vec::with_capacity(window_ticks),
        Vec::with_capacity(window_ticks),
    );

    for k in 0..total_ticks {
        let t_s = k as f64 * TICK_S;
        let meas = rig.measure();
        let r = cfg.scenario.reference.at(t_s);
        if plan.push(r) == Cut::Restart {
            // Motion starts: the still ticks so far are dropped, the window starts here.
            w_start = None;
            w_ise_m2s = 0.0;
            refs.clear();
            ps.clear();
            fext.clear();
        }
        if w_start.is_none() {
            w_start = Some((
                t_s,
                observer.estimate(&meas),
                pid.clone(),
                *observer.drive(),
            ));
        }
        let gains = switch.gains_at(t_s);
        let e = r - meas.x_m;
        let u = pid.update(&gains, e, TICK_S).u_v;
        refs.push(r);
        ps.push(meas.ps_pa);
        fext.push(meas.force_n);
        let est = observer.estimate(&meas).0;
        samples.push(
            &meas,
            u,
            [est[0], est[1], est[2], est[3], est[4], est[5], est[6]],
        );
        observer.update(&meas, u);
        if cfg.trace {
            report.trace.push(TickTrace {
                t_s,
                ref_m: r,
                x_m: meas.x_m,
                v_mps: meas.v_mps,
                force_n: meas.force_n,
                ps_pa: meas.ps_pa,
            });
        }
        report.errors.push((t_s, e));
        if let Err(f) = rig.step(u, TICK_S) {
            report.fault = Some(f);
            break;
        }
        w_ise_m2s += e * e * TICK_S;
        if refs.len() < plan.current_ticks() {
            continue;
        }
        let real_ise = std::mem::take(&mut w_ise_m2s);
        plan.window_ended();
        // A window has ended at t_end.
        let t_end = (k + 1) as f64 * TICK_S;
        let Some((t0_s, initial, pid0, drive)) = w_start.take() else {
            continue;
        };
        let window = WindowData {
            index: window_index,
            t0_s,
            initial,
            pid: pid0,
            drive,
            reference_m: std::mem::take(&mut refs),
            ps_pa: std::mem::take(&mut ps),
            fext_n: std::mem::take(&mut fext),
        };
        let judged = judge(
            &shadow,
            &window,
            runner,
            &search,
            linear,
            switch.target(),
            Live::default(),
        );
        if let Some(e) = judged.search_error {
            return Err(e.into());
        }
        if cfg.trace {
            let (_, x_m) = shadow.trajectory(&window, gains);
            report.shadow_paths.push(ShadowPath { t0_s, x_m });
        }
        let best = judged.best;
        let evaluations = judged.evaluations;
        let counts = judged.counts;
        let linear_ise_est_m2s = judged.linear_ise_est_m2s;
        let current_shadow_ise_m2s = judged.current_shadow_ise_m2s;
        report.totals.add(&counts);
        report.rejected.extend(judged.rejected.iter().copied());
        report.convergence.push(judged.history.clone());
        let wr = judged.report(window_index, t_end, real_ise);
        let target_before = switch.target();
        let entry = match hook(window_index, &mut switch, t_end) {
            Some(forced) => forced,
            None => switch.decide(t_end, &wr),
        };
        if switch.target() != target_before {
            report.reached_loop.push(switch.target());
        }
        report.windows.push(WindowRecord {
            window: window_index,
            t0_s,
            t_s: t_end,
            gains,
            real_ise_m2s: real_ise,
            shadow_ise_m2s: best.map(|b| b.shadow_ise_m2s()),
            linear_ise_est_m2s,
            current_shadow_ise_m2s,
            outcome: entry.outcome,
            evaluations,
            counts,
            shadow_rms: [f64::NAN; 3],
            model_version,
        });
        report.ledger.push(entry);
        // The shadow's prediction of the window just ended, before any swap below.
        let rms = samples
            .last(window.len(), cfg.params.supply.pt_pa)
            .map_or([f64::NAN; 3], |d| {
                let m = replay::model_for(&shadow_params, &d, shadow_params.integrator.substeps);
                let r = replay::rms_errors(&m, &d);
                [r[0], r[1], r[2]]
            });
        if let Some(last) = report.windows.last_mut() {
            last.shadow_rms = rms;
            last.model_version = model_version;
        }
        // Re-identification on non-overlapping windows of its own length.
        if let Some(id) = online.as_mut()
            && samples.len() >= reid_ticks
            && samples.since_taken() >= reid_ticks
            && let Some(d) = samples.segments(
                reid_ticks,
                (id.config().segment_s / TICK_S).round() as usize,
                cfg.params.supply.pt_pa,
            )
        {
            samples.mark_taken();
            match id.update(&d, t_end, &Serial) {
                Ok(u) => {
                    if u.swapped {
                        shadow_params = id.shadow_params();
                        let m = HydraulicModel::with_options(
                            shadow_params.clone(),
                            ModelOptions::default(),
                        );
                        shadow = Shadow::new(m.clone(), cfg.filtration);
                        observer.set_model(m);
                        model_version += 1;
                    }
                    report.model_updates.push((t_end, u));
                }
                // A window the model cannot replay (a fault, a contact) is skipped.
                Err(OnlineError::Diverged) => {}
                Err(e) => return Err(e.into()),
            }
        }
        window_index += 1;
        refs.reserve(window_ticks);
        ps.reserve(window_ticks);
        fext.reserve(window_ticks);
    }
    if let Some(&(t_s, e)) = report.errors.last() {
        report.errors.push((t_s + TICK_S, e));
    }
    Ok(report)
}

/// The first window of motion as run \[ticks\] ([`WindowPlan`]).
fn onset_ticks(cfg: &TuneConfig) -> usize {
    if cfg.onset_window_s.is_finite() && cfg.onset_window_s > 0.0 {
        (cfg.onset_window_s / TICK_S).round() as usize
    } else {
        0
    }
}

/// What a replay decided on one window.
#[derive(Debug, Clone, PartialEq)]
pub struct Replayed {
    /// The best candidate the search found, if any.
    pub candidate: Option<Gains>,
    /// The switch's decision.
    pub entry: LedgerEntry,
}

/// Judges a recording's windows again, in order, with the live tuner's search ([`judge`]) and a
/// switch that starts as the station's did: the candidates and decisions the live tuner
/// made, when `nominal`, `filtration`, `search` and `switch` are the station's settings.
pub fn replay(
    windows: &[JudgedWindow],
    nominal: &HydraulicParams,
    filtration: FiltrationConfig,
    search: &SearchSettings,
    switch: SwitchConfig,
    pid: PidConfig,
    runner: &dyn BatchRunner,
) -> Vec<Replayed> {
    let shadow = Shadow::new(
        HydraulicModel::with_options(nominal.clone(), ModelOptions::default()),
        filtration,
    );
    let mut sw = IntelligentSwitch::new(switch);
    windows
        .iter()
        .map(|w| {
            let window = WindowData::from_record(w, pid, nominal.drive, nominal.valve.u_max_v);
            // The search as it ran live: its warm starts and its budget, where recorded.
            let search = SearchSettings {
                warm_starts: w.warm_starts.clone(),
                budget_evals: w.budget_evals.map_or(search.budget_evals, |b| b as usize),
                ..search.clone()
            };
            // A search that ended at its deadline ends after as many evaluations again.
            let stop_at = |n: u64| w.deadline_evals.is_some_and(|d| n >= d);
            let judged = judge(
                &shadow,
                &window,
                runner,
                &search,
                switch.linear,
                sw.target(),
                Live {
                    deadline: Some(Deadline(&stop_at)),
                    ..Live::default()
                },
            );
            let report = judged.report(w.window, w.decided_at_s, w.real_ise_m2s);
            Replayed {
                candidate: judged.best.map(|b| b.gains()),
                entry: sw.decide(w.decided_at_s, &report),
            }
        })
        .collect()
}

/// The window `[start_s, start_s + window_s)` of `cfg.scenario` as the tuner would see it with
/// the linear gains in the loop from t = 0: the fixed cost of `teleop-robot evaluate` and
/// `optimize`, so that any optimiser can be compared on exactly the same window.
pub fn record_window(
    cfg: &TuneConfig,
    start_s: f64,
    window_s: f64,
) -> Result<WindowData, TuneError> {
    let start_tick = (start_s / TICK_S).round() as usize;
    let window_ticks = (window_s / TICK_S).round() as usize;
    if !start_s.is_finite() || start_s < 0.0 || !window_s.is_finite() || window_ticks < 2 {
        return Err(TuneError::Window(window_s));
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
        pid: pid.clone(),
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
            window.pid = pid.clone();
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::ThreadedRunner;
    use crate::tuning::filtration::Rejection;
    use crate::tuning::filtration::Vetted;

    fn cfg(name: &str) -> TuneConfig {
        TuneConfig::new(Scenario::load(name).unwrap())
    }

    /// A window that starts just after a step of the reference (the piston 0.1 m behind it,
    /// outside the window's reference range) is judged on the way in, not rejected as an
    /// overshoot; a piston that shoots past the step's level still is.
    #[test]
    fn a_window_behind_a_step_is_not_an_overshoot() {
        let c = cfg("pulse"); // 0.5 m, stepping to 0.6 m at 1 s
        let w = record_window(&c, 1.001, 1.0).unwrap();
        let (lo, hi) = w.reference_range_m();
        assert!(
            (hi - lo).abs() < 1e-12 && (lo - 0.6).abs() < 1e-12,
            "{lo} {hi}"
        );
        assert!(w.initial.x_m() < lo - 0.05, "starts behind the step");
        let (a_lo, a_hi) = w.allowed_range_m();
        assert_eq!((a_lo, a_hi), (w.initial.x_m(), hi));
        let shadow = Shadow::new(
            HydraulicModel::with_options(c.params.clone(), ModelOptions::default()),
            c.filtration,
        );
        let e = shadow.evaluate(&w, c.switch.linear, f64::INFINITY);
        assert_eq!(e.rejection, None, "{e:?}");
        // A loop fast enough to shoot past the step's level is still rejected.
        let e = shadow.evaluate(&w, Gains::from_array([3000.0, 0.0, 0.0]), f64::INFINITY);
        assert_eq!(e.rejection, Some(Rejection::Overshoot), "{e:?}");
    }

    /// The trajectory the report plots is the evaluation the switch judges: same ISE, one
    /// position per tick, and it follows the reference like the loop it shadows.
    #[test]
    fn shadow_trajectory_is_its_evaluation() {
        let c = cfg("sine");
        let w = record_window(&c, 4.0, 2.0).unwrap();
        let shadow = Shadow::new(
            HydraulicModel::with_options(c.params.clone(), ModelOptions::default()),
            c.filtration,
        );
        let g = c.switch.linear;
        let (e, x_m) = shadow.trajectory(&w, g);
        assert_eq!(e, shadow.evaluate(&w, g, f64::INFINITY));
        assert!(e.rejection.is_none(), "{e:?}");
        assert_eq!(x_m.len(), w.len());
        let ise: f64 = w
            .reference_m
            .iter()
            .zip(&x_m)
            .map(|(r, x)| (r - x) * (r - x) * TICK_S)
            .sum();
        assert!(
            (ise - e.ise_m2s).abs() <= 1e-12 * e.ise_m2s.max(1e-12),
            "{ise} vs {}",
            e.ise_m2s
        );
        let max_e = w
            .reference_m
            .iter()
            .zip(&x_m)
            .map(|(r, x)| (r - x).abs())
            .fold(0.0, f64::max);
        // Gains A lag the 0.31 m/s peak of the sine by v / (Kq·K1) ≈ 0.31 / (0.129·33) ≈ 73 mm.
        assert!(
            (0.06..0.09).contains(&max_e),
            "max |ref − shadow| = {max_e} m"
        );
    }

    /// The shadow models the loop's command path: on a rig with the nominal parameters and
    /// perfect sensors whose commands wait 3 control periods, a shadow that knows it predicts
    /// each window's real ISE closely; one that assumes an instantaneous path does not.
    #[test]
    fn the_shadow_follows_the_command_path() {
        use crate::hydraulics::DriveParams;
        let slow = DriveParams {
            delay_ticks: 3,
            slew_v_per_s: 2000.0,
            ..DriveParams::default()
        };
        let mismatch = |shadow_drive: DriveParams| {
            let mut c = cfg("sine");
            c.duration_s = 12.0;
            c.algo = None;
            c.switch.linear = Gains {
                k1: 150.0,
                k2: 0.3,
                k3: 0.3,
            };
            c.rig = RigConfig {
                drive: Some(slow),
                ..RigConfig::nominal()
            };
            let mut shadow = c.params.clone();
            shadow.drive = shadow_drive;
            c.shadow_params = Some(shadow);
            let r = run(&c, &crate::tuning::shadow::SerialRunner).unwrap();
            let mut m: Vec<f64> = r
                .windows
                .iter()
                .skip(1)
                .map(|w| (w.current_shadow_ise_m2s / w.real_ise_m2s - 1.0).abs())
                .collect();
            m.sort_by(f64::total_cmp);
            m[m.len() / 2]
        };
        let known = mismatch(slow);
        let ignored = mismatch(DriveParams::ideal());
        eprintln!("median |shadow/real − 1|: path modelled {known:.3e}, ignored {ignored:.3e}");
        assert!(known < 1e-4, "{known}");
        assert!(ignored > 100.0 * known, "{ignored} vs {known}");
    }

    /// Starting from gains A, the real rig's ISE over the second half of the run is at least
    /// `factor`× lower than with gains A throughout, on the same windows. The paper's headline
    /// (Table 3: 0.0208 → 0.0088, 2.4×) is reached on this model only by gains that ring when
    /// the operator stops (rows past K1 ≈ 100 are unstable at rest, `tuning::margin`); within
    /// the margin at rest the sine, pulse and pressure-drop runs gain 1.4–1.8×, the mass and
    /// contact runs more than 2× (docs/MEASUREMENTS.md).
    fn lowers_the_second_half_ise(name: &str, factor: f64) {
        let runner = ThreadedRunner::new(2);
        let tuned_cfg = cfg(name);
        let tuned = run(&tuned_cfg, &runner).unwrap();
        let linear = run(
            &TuneConfig {
                algo: None,
                ..tuned_cfg.clone()
            },
            &runner,
        )
        .unwrap();
        assert!(tuned.fault.is_none() && linear.fault.is_none());
        let half = tuned_cfg.duration_s / 2.0;
        let (j_tuned, j_linear) = (tuned.real_ise_after(half), linear.real_ise_after(half));
        let switches: Vec<String> = tuned
            .ledger
            .iter()
            .filter(|e| e.outcome == SwitchOutcome::Switched)
            .map(|e| format!("{:.0}s→{}", e.t_s, e.to))
            .collect();
        eprintln!(
            "{name}: second-half real ISE tuned {j_tuned:.4e} vs gains A {j_linear:.4e}: {:.2}× lower; switches {switches:?}",
            j_linear / j_tuned
        );
        assert!(
            j_linear >= factor * j_tuned,
            "{name}: {j_tuned:e} vs {j_linear:e}, not {factor}× lower"
        );
    }

    #[test]
    fn tuning_lowers_ise_sine() {
        lowers_the_second_half_ise("sine", 1.4);
    }

    #[test]
    fn tuning_lowers_ise_pulse() {
        lowers_the_second_half_ise("pulse", 1.3);
    }

    #[test]
    fn tuning_lowers_ise_pressure_drop() {
        lowers_the_second_half_ise("pressure-drop", 1.5);
    }

    #[test]
    fn tuning_halves_ise_mass() {
        lowers_the_second_half_ise("mass", 2.0);
    }

    #[test]
    fn tuning_halves_ise_contact() {
        lowers_the_second_half_ise("contact-slow", 2.0);
    }

    /// The gains a tuned run leaves in the loop hold the piston still when the operator stops:
    /// on the nominal model, holding a reference 1 mm away at mid-stroke, they settle. With
    /// the margin check off, the same run leaves gains that ring at the hydraulic mode.
    #[test]
    fn the_gains_left_in_the_loop_hold_the_piston_still() {
        let last_gains = |max_sensitivity: f64| {
            let mut c = cfg("sine");
            c.filtration.max_sensitivity = max_sensitivity;
            let r = run(&c, &ThreadedRunner::new(2)).unwrap();
            r.ledger
                .iter()
                .rev()
                .find(|e| e.outcome == SwitchOutcome::Switched)
                .map(|e| e.to)
                .expect("a switch")
        };
        let model = HydraulicModel::new(HydraulicParams::default());
        let on = last_gains(crate::tuning::filtration::DEFAULT_MAX_SENSITIVITY);
        let off = last_gains(0.0);
        let (pp_on, pp_off) = (
            crate::tuning::margin::holding_peak_to_peak_m(&model, on),
            crate::tuning::margin::holding_peak_to_peak_m(&model, off),
        );
        eprintln!("holding still: {on} {pp_on:.3e} m peak to peak; check off {off} {pp_off:.3e} m");
        assert!(pp_on < 1e-4, "{on}: {pp_on} m");
        assert!(pp_off > 1e-3, "{off}: {pp_off} m");
    }

    /// With bounds wide enough that the search meets unstable, saturating and overshooting
    /// gains, not one rejected gain set reaches the real loop.
    #[test]
    fn no_rejected_candidate_reaches_the_real_loop() {
        let mut c = cfg("pulse");
        c.duration_s = 10.0;
        // Wide enough for every reason, narrow enough in K1 and K3 that gains holding the
        // margin at rest are found.
        c.bounds = GainBounds {
            lo: [0.0, 0.0, 0.0],
            hi: [400.0, 50.0, 2.0],
        };
        c.budget_evals = 400;
        c.record_rejections = true;
        let r = run(&c, &ThreadedRunner::new(2)).unwrap();
        eprintln!(
            "rejected {} (diverged {}, saturated {}, overshoot {}, out-of-stroke {}, low-margin {}); {} gain sets reached the loop",
            r.rejected.len(),
            r.totals.diverged,
            r.totals.saturated,
            r.totals.overshoot,
            r.totals.out_of_stroke,
            r.totals.low_margin,
            r.reached_loop.len()
        );
        assert!(
            r.rejected.len() > 50,
            "the test needs rejections to mean anything"
        );
        assert!(!r.reached_loop.is_empty());
        assert_eq!(r.rejected.len() as u64, r.totals.rejected());
        for g in &r.reached_loop {
            assert!(
                !r.rejected.contains(g),
                "{g} was rejected yet reached the loop"
            );
        }
    }

    /// A forced bad proposal (sluggish gains) is rolled back at the end of the next window.
    #[test]
    fn forced_bad_proposal_rolls_back_within_one_window() {
        let mut c = cfg("sine");
        c.duration_s = 10.0;
        c.algo = None;
        let bad = Gains {
            k1: 6.0,
            k2: 0.0,
            k3: 0.0,
        };
        let mut hook = |w: u64, sw: &mut IntelligentSwitch, t: f64| {
            (w == 1).then(|| sw.force(t, Vetted::new(bad, 0.0), "test: forced bad proposal"))
        };
        let r = run_with_hook(&c, &super::super::shadow::SerialRunner, &mut hook).unwrap();
        let outcomes: Vec<SwitchOutcome> = r.ledger.iter().map(|e| e.outcome).collect();
        eprintln!(
            "forced bad proposal: {outcomes:?}; real ISE per window {:?}",
            r.windows.iter().map(|w| w.real_ise_m2s).collect::<Vec<_>>()
        );
        assert_eq!(r.ledger[1].to, bad);
        assert_eq!(
            r.ledger[2].outcome,
            SwitchOutcome::RolledBack,
            "{:?}",
            r.ledger[2]
        );
        assert_eq!(r.ledger[2].to, c.switch.linear);
        assert!(r.windows[2].real_ise_m2s > r.windows[2].linear_ise_est_m2s);
    }

    #[test]
    fn a_seed_repeats_a_run_exactly() {
        let mut c = cfg("pulse");
        c.duration_s = 4.0;
        c.budget_evals = 200;
        let a = run(&c, &ThreadedRunner::new(2)).unwrap();
        let b = run(&c, &super::super::shadow::SerialRunner).unwrap();
        assert_eq!(a.ledger, b.ledger, "threads must not change the result");
        let w: Vec<f64> = a.windows.iter().map(|w| w.real_ise_m2s).collect();
        let v: Vec<f64> = b.windows.iter().map(|w| w.real_ise_m2s).collect();
        assert_eq!(w, v);
        // A window's ISE read back from the run's errors over its stretch.
        assert!(a.windows.len() >= 2);
        for w in &a.windows {
            let again = a.ise_between(w.t0_s, w.t_s);
            assert!(
                (again - w.real_ise_m2s).abs() <= 1e-9 * w.real_ise_m2s,
                "window {}: {again} against {}",
                w.window,
                w.real_ise_m2s
            );
        }
    }

    #[test]
    fn bad_windows_are_refused() {
        let mut c = cfg("sine");
        c.window_s = 0.0;
        assert!(matches!(
            run(&c, &super::super::shadow::SerialRunner),
            Err(TuneError::Window(_))
        ));
        c.window_s = 1e6;
        assert!(matches!(
            run(&c, &super::super::shadow::SerialRunner),
            Err(TuneError::Window(_))
        ));
    }
}
