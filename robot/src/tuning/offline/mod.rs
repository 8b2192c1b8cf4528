//! The whole scheme offline, in simulated time (`teleop-robot tune`): the emulated rig as the
//! real system, driven by the PID with the switch's gains; the state observer, and the
//! intelligent controller's core ([`TunerCore`]: windows, shadow, optimiser, filtration,
//! switch) as in operation, with online re-identification of the shadow between windows.
//!
//! Timing: the core searches each window as it ends and the switch decides at its end; in
//! simulated time the search takes no time, so its gains act from the next tick on. (Live,
//! a search takes up to a window of wall time, and windows that end meanwhile are skipped:
//! the same core, driven by the tuner thread.)

mod config;
mod replay;
mod report;

pub use config::{MAX_DURATION_S, TuneConfig, TuneError};
pub use replay::{Replayed, record_window, replay};
pub use report::{ShadowPath, TickTrace, TuneReport, WindowRecord};

use teleop_common::config::Validate;

use crate::control::{Pid, TICK_S};
use crate::hydraulics::{HydraulicModel, HydraulicParams, ModelOptions};
use crate::identify::online::{OnlineError, OnlineIdentifier};
use crate::identify::replay as model_replay;
use crate::identify::window::MeasurementWindow;
use crate::parallel::ParallelMap;
use crate::parallel::Serial;
use crate::plant::EmulatedRig;
use crate::plant::Plant;
use crate::plant::observer::StateObserver;
use crate::tuning::core::{ForceHook, JudgedRecord, ModelSwap, TunerCore, TunerRecord};
use crate::tuning::sample::LoopSample;
use crate::tuning::search::Live;
use config::ticks;

/// Runs the scheme; `runner` evaluates the shadow's batches.
pub fn run(cfg: &TuneConfig, runner: &dyn ParallelMap) -> Result<TuneReport, TuneError> {
    run_with_hook(cfg, runner, &mut |_, _, _| None)
}

/// As [`run`], with a hook called at each window's end before the switch decides.
pub fn run_with_hook(
    cfg: &TuneConfig,
    runner: &dyn ParallelMap,
    hook: &mut ForceHook<'_>,
) -> Result<TuneReport, TuneError> {
    cfg.validate()?;
    let total_ticks = ticks(cfg.duration_s);
    let mut run = OfflineRun::new(cfg, total_ticks)?;
    for k in 0..total_ticks {
        if !run.tick(k, runner, hook)? {
            break;
        }
    }
    Ok(run.finish())
}

/// The online identifier of a run and the measurements it reads.
struct Reidentifier {
    id: OnlineIdentifier,
    window_ticks: usize,
    segment_ticks: usize,
}

/// An offline run under way: the rig and its controller, the one observer, the core.
struct OfflineRun<'c> {
    cfg: &'c TuneConfig,
    rig: EmulatedRig,
    pid: Pid,
    observer: StateObserver,
    core: TunerCore,
    /// The last measurements, for the shadow's prediction error and re-identification.
    samples: MeasurementWindow,
    online: Option<Reidentifier>,
    /// The parameters the shadow runs.
    shadow_params: HydraulicParams,
    report: TuneReport,
}

impl<'c> OfflineRun<'c> {
    fn new(cfg: &'c TuneConfig, total_ticks: usize) -> Result<Self, TuneError> {
        let shadow_params = cfg.shadow_params().clone();
        let nominal = HydraulicModel::with_options(shadow_params.clone(), ModelOptions::default());
        let core = cfg.core()?;
        let online = match &cfg.reidentify {
            Some(c) => Some(Reidentifier {
                id: OnlineIdentifier::new(*c, &shadow_params, None)?,
                window_ticks: ticks(c.window_s),
                segment_ticks: ticks(c.segment_s),
            }),
            None => None,
        };
        let kept_ticks = online
            .as_ref()
            .map_or(0, |o| o.window_ticks)
            .max(ticks(cfg.window_s));
        Ok(Self {
            rig: EmulatedRig::new(
                &cfg.params,
                cfg.rig.clone(),
                ModelOptions::default(),
                &cfg.scenario,
                cfg.seed,
            ),
            pid: Pid::new(cfg.pid),
            observer: StateObserver::new(nominal),
            core,
            samples: MeasurementWindow::new(kept_ticks, TICK_S),
            online,
            shadow_params,
            report: TuneReport {
                errors: Vec::with_capacity(total_ticks + 1),
                ..TuneReport::default()
            },
            cfg,
        })
    }

    /// Tick `k`: the loop, then the core (a window that ends is searched and decided at
    /// once); false when the rig faulted.
    fn tick(
        &mut self,
        k: usize,
        runner: &dyn ParallelMap,
        hook: &mut ForceHook<'_>,
    ) -> Result<bool, TuneError> {
        let Some(sample) = self.step_loop(k) else {
            return Ok(false);
        };
        self.core.push(&sample);
        if self.cfg.trace {
            self.report.samples.push(sample);
        }
        if let Some(job) = self.core.take_search(self.cfg.budget_evals) {
            let judged = self.core.search(&job, runner, Live::default());
            if let Some(e) = judged.search_error.clone() {
                return Err(e.into());
            }
            let d = self.core.decide_with(job, judged, hook);
            if d.target_changed {
                self.report.reached_loop.push(self.core.switch().target());
            }
        }
        for r in self.core.take_records() {
            self.take(r)?;
        }
        Ok(true)
    }

    /// The rig's tick `k` under the PID with the switch's gains; its sample, or None when
    /// the rig faulted.
    fn step_loop(&mut self, k: usize) -> Option<LoopSample> {
        let t_s = k as f64 * TICK_S;
        let meas = self.rig.measure();
        let ref_m = self.cfg.scenario.reference.at(t_s);
        let gains = self.core.switch().gains_at(t_s);
        let estimate = self.observer.estimate(&meas);
        let drive = *self.observer.drive();
        let pid = self.pid;
        let e = ref_m - meas.x_m;
        let u_v = self.pid.update(&gains, e, TICK_S).u_v;
        self.samples.push(&meas, u_v, estimate.0.into());
        self.observer.update(&meas, u_v);
        if self.cfg.trace {
            self.report.trace.push(TickTrace {
                t_s,
                ref_m,
                x_m: meas.x_m,
                v_mps: meas.v_mps,
                force_n: meas.force_n,
                ps_pa: meas.ps_pa,
            });
        }
        self.report.errors.push((t_s, e));
        if let Err(f) = self.rig.step(u_v, TICK_S) {
            self.report.fault = Some(f);
            return None;
        }
        Some(LoopSample {
            t_s,
            ref_m,
            meas,
            u_v,
            pid,
            tracking: true,
            gains,
            estimate,
            drive,
        })
    }

    /// One record of the core's.
    fn take(&mut self, r: TunerRecord) -> Result<(), TuneError> {
        if let TunerRecord::Judged(j) = &r {
            self.judged(j);
            self.reidentify(j.t_end_s)?;
        }
        if self.cfg.trace {
            self.report.records.push(r);
        }
        Ok(())
    }

    /// A judged window into the report, with the shadow's prediction error over it.
    fn judged(&mut self, j: &JudgedRecord) {
        let f = &j.search;
        let window = &j.judged;
        if self.cfg.trace {
            self.report.shadow_paths.push(ShadowPath {
                t0_s: window.t0_s,
                x_m: f.current_shadow_m.clone(),
            });
        }
        self.report.totals.add(&f.counts);
        self.report.rejected.extend(f.rejected.iter().copied());
        self.report.convergence.push(f.history.clone());
        // The shadow's prediction of the window just ended, before any swap below.
        let p = &self.shadow_params;
        let shadow_rms = self
            .samples
            .last(window.reference_m.len(), self.cfg.params.supply.pt_pa)
            .map_or([f64::NAN; 3], |d| {
                let m = model_replay::model_for(p, &d, p.integrator.substeps);
                let r = model_replay::rms_errors(&m, &d);
                [r[0], r[1], r[2]]
            });
        self.report.windows.push(WindowRecord {
            window: window.window,
            t0_s: window.t0_s,
            t_s: j.t_end_s,
            gains: window.gains,
            real_ise_m2s: window.real_ise_m2s,
            shadow_ise_m2s: f.best.map(|b| b.shadow_ise_m2s()),
            linear_ise_est_m2s: f.linear_ise_est_m2s,
            current_shadow_ise_m2s: f.current_shadow_ise_m2s,
            outcome: j.entry.outcome,
            evaluations: f.evaluations,
            counts: f.counts,
            shadow_rms,
            model_version: j.model_version,
        });
        self.report.ledger.push(j.entry.clone());
    }

    /// Re-identification at a window's end at `t_end_s`, on non-overlapping windows of its
    /// own length; a swap goes to the observer and the core.
    fn reidentify(&mut self, t_end_s: f64) -> Result<(), TuneError> {
        let Some(o) = self.online.as_mut() else {
            return Ok(());
        };
        if self.samples.len() < o.window_ticks || self.samples.since_taken() < o.window_ticks {
            return Ok(());
        }
        let Some(d) = self.samples.segments(
            o.window_ticks,
            o.segment_ticks,
            self.cfg.params.supply.pt_pa,
        ) else {
            return Ok(());
        };
        self.samples.mark_taken();
        match o.id.update(&d, t_end_s, &Serial) {
            Ok(u) => {
                if u.swapped {
                    self.shadow_params = o.id.shadow_params();
                    self.observer.set_model(HydraulicModel::with_options(
                        self.shadow_params.clone(),
                        ModelOptions::default(),
                    ));
                    self.core.swap_model(ModelSwap {
                        params: self.shadow_params.clone(),
                        version: self.core.model_version() + 1,
                    });
                }
                self.report.model_updates.push((t_end_s, u));
                Ok(())
            }
            // A window the model cannot replay (a fault, a contact) is skipped.
            Err(OnlineError::Diverged) => Ok(()),
            Err(e) => Err(e.into()),
        }
    }

    fn finish(mut self) -> TuneReport {
        for r in self.core.take_records() {
            // Only restarts and skips can be left: a judged window was taken at its tick.
            if self.cfg.trace {
                self.report.records.push(r);
            }
        }
        if let Some(&(t_s, e)) = self.report.errors.last() {
            self.report.errors.push((t_s + TICK_S, e));
        }
        self.report.window_counts = self.core.counts();
        self.report
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Gains;
    use crate::plant::{RigConfig, Scenario};
    use crate::runtime::ThreadedRunner;
    use crate::tuning::cost::GainBounds;
    use crate::tuning::filtration::Rejection;
    use crate::tuning::filtration::Vetted;
    use crate::tuning::shadow::Shadow;
    use crate::tuning::switch::{IntelligentSwitch, SwitchOutcome};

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
            let r = run(&c, &crate::parallel::Serial).unwrap();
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
        c.trace = true;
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
        // Every new target the switch sent came from the search of the window it decided on:
        // that search's vetted best, never one of its rejections. (The same gains may be
        // rejected on a later window, as the warm start the search tries first: a window
        // judges its own candidates, not the loop's past.)
        let mut switched = Vec::new();
        for rec in &r.records {
            let TunerRecord::Judged(j) = rec else {
                continue;
            };
            if j.entry.outcome != SwitchOutcome::Switched {
                continue;
            }
            let to = j.entry.to;
            let best = j.search.best.map(|b| b.gains());
            assert_eq!(
                best,
                Some(to),
                "window {}: switched to {to}, not to its vetted best",
                j.entry.window
            );
            assert!(
                !j.search.rejected.contains(&to),
                "window {}: {to} was rejected yet reached the loop",
                j.entry.window
            );
            switched.push(to);
        }
        assert!(!switched.is_empty());
        assert!(switched.iter().all(|g| r.reached_loop.contains(g)));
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
        let r = run_with_hook(&c, &crate::parallel::Serial, &mut hook).unwrap();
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
        let b = run(&c, &crate::parallel::Serial).unwrap();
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
            run(&c, &crate::parallel::Serial),
            Err(TuneError::Invalid(_))
        ));
        c.window_s = 1e6;
        assert!(matches!(
            run(&c, &crate::parallel::Serial),
            Err(TuneError::Invalid(_))
        ));
    }
}
