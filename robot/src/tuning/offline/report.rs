//! What an offline run produced ([`TuneReport`]): its judged windows, ledger, counts and
//! traces, and the figures measured on them (real ISE, time to improvement).

use serde::Serialize;

use teleop_common::schema::{Disturbance, WindowCounts};

use super::config::{TuneConfig, ticks};
use crate::control::{Gains, TICK_S};
use crate::identify::online::OnlineUpdate;
use crate::plant::PlantFault;
use crate::tuning::core::TunerRecord;
use crate::tuning::filtration::FiltrationCounts;
use crate::tuning::improvement::{self, IseWindow, Recovery};
use crate::tuning::sample::LoopSample;
use crate::tuning::switch::{LedgerEntry, SwitchOutcome};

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

/// One judged window of the run.
#[derive(Debug, Clone, Serialize)]
pub struct WindowRecord {
    /// Window index.
    pub window: u64,
    /// Start of the window \[s\].
    pub t0_s: f64,
    /// End of the window \[s\].
    pub t_s: f64,
    /// The gains in the real loop over the window (one set: a change restarts a window).
    pub gains: Gains,
    /// The real loop's ISE over the window [m²·s].
    pub real_ise_m2s: f64,
    /// The best vetted candidate's shadow ISE on the window, if the search found one [m²·s].
    pub shadow_ise_m2s: Option<f64>,
    /// Shadow ISE of the linear gains on the window [m²·s].
    pub linear_ise_est_m2s: f64,
    /// Shadow ISE of the gains the switch had in the loop over the window, the shadow's
    /// prediction of `real_ise_m2s` [m²·s] (∞: rejected).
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
    /// Every judged window, in order.
    pub windows: Vec<WindowRecord>,
    /// Every switch decision.
    pub ledger: Vec<LedgerEntry>,
    /// Filtration counts over the whole run.
    pub totals: FiltrationCounts,
    /// The windows: judged, skipped by reason, restarted.
    pub window_counts: WindowCounts,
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
    /// Every judged window's shadow trajectory for the gains in the loop, when
    /// [`TuneConfig::trace`].
    pub shadow_paths: Vec<ShadowPath>,
    /// The core's records in order, when [`TuneConfig::trace`].
    pub records: Vec<TunerRecord>,
    /// Every sample the core took, in order, when [`TuneConfig::trace`]: the stream that,
    /// fed to another core built by [`TuneConfig::core`] and searched at each window's end,
    /// gives [`TuneReport::records`] again.
    pub samples: Vec<LoopSample>,
    /// Every tick's time and tracking error, (t \[s\], reference − position \[m\]), and
    /// the end of the last tick with its error again: the real ISE and the time to
    /// improvement are measured on them.
    pub errors: Vec<(f64, f64)>,
}

impl TuneReport {
    /// The real loop's ISE over the ticks from `t0_s` up to the end `t_s` (the end of the
    /// last tick, as [`WindowRecord`]'s) [m²·s]: another run's window compared on the same
    /// stretch of the scenario.
    pub fn ise_between(&self, t0_s: f64, t_s: f64) -> f64 {
        self.errors
            .iter()
            .filter(|(t, _)| *t > t0_s - 0.5 * TICK_S && *t < t_s - 0.5 * TICK_S)
            .map(|(_, e)| e * e * TICK_S)
            .sum()
    }

    /// The real loop's ISE from `from_s` to the end of the run [m²·s].
    pub fn real_ise_after(&self, from_s: f64) -> f64 {
        self.errors
            .last()
            .map_or(0.0, |(end_s, _)| self.ise_between(from_s, *end_s))
    }

    /// The run's disturbances: each start of motion of the scenario's reference after it
    /// stood still (the loop comes up at rest, so the run's first tick ends a rest; the
    /// report's definition, [`improvement::disturbances`]) and the scenario's supply and
    /// load changes.
    pub fn disturbances(&self, cfg: &TuneConfig) -> Vec<Disturbance> {
        let n = self.errors.len().saturating_sub(1);
        let setpoints: Vec<(f64, f64)> = self.errors[..n]
            .iter()
            .map(|(t, _)| (*t, cfg.scenario.reference.at(*t)))
            .collect();
        improvement::disturbances(&setpoints, true, cfg.scenario.disturbances())
    }

    /// The time to improvement after each of the run's disturbances (see
    /// [`crate::tuning::improvement`]): the real loop's ISE in windows of `cfg.window_s` counted from
    /// each disturbance ([`improvement::binned_ise`], as the report bins a recording), not
    /// the tuner's windows, whose first after a start of motion is shorter.
    pub fn recoveries(&self, cfg: &TuneConfig) -> Vec<Recovery> {
        // The window as run: a whole number of ticks.
        let window_s = ticks(cfg.window_s) as f64 * TICK_S;
        let disturbances = self.disturbances(cfg);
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
