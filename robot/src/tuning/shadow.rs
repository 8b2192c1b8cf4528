//! The shadow simulator: the nominal model, run beside the real loop.
//!
//! Each finished window of the real loop becomes a [`WindowData`]: the estimated plant state
//! and the real controller's state at the window's start, the reference, and the measured
//! disturbances (supply pressure, contact force) tick by tick. A candidate gain set is judged
//! by re-running that window on the nominal model with those gains ([`Shadow::evaluate`]):
//! its ISE and the filtration's verdict. The shadow never touches the real plant.
//!
//! The contact force is replayed as measured on the real rig: a candidate whose trajectory
//! differs by millimetres from the real one sees the real force, not the force its own
//! trajectory would have produced (a contact model is not identified online; see
//! ARCHITECTURE.md).

use crate::control::{Gains, TICK_S};
use crate::hydraulics::{ConstantForce, HydraulicModel, Inputs};
use crate::tuning::filtration::{Evaluation, FiltrationConfig, Rejection};
use crate::tuning::margin::RestLoops;
use crate::tuning::window::WindowData;

/// The shadow simulator: the nominal model and the filtration bounds.
#[derive(Debug, Clone)]
pub struct Shadow {
    model: HydraulicModel,
    filtration: FiltrationConfig,
}

impl Shadow {
    /// A shadow of the nominal `model`.
    pub fn new(model: HydraulicModel, filtration: FiltrationConfig) -> Self {
        Self { model, filtration }
    }

    /// The nominal model.
    pub fn model(&self) -> &HydraulicModel {
        &self.model
    }

    /// The filtration bounds.
    pub fn filtration(&self) -> &FiltrationConfig {
        &self.filtration
    }

    /// Re-runs window `w` with `gains`. Stops early (cut short) once the ISE exceeds
    /// `cutoff_ise_m2s` (`f64::INFINITY`: run it all). Overshoot and stroke are judged on
    /// the part run; a cut-short candidate is not rejected for saturation (it lost anyway).
    pub fn evaluate(&self, w: &WindowData, gains: Gains, cutoff_ise_m2s: f64) -> Evaluation {
        self.run(w, gains, cutoff_ise_m2s, |_| {})
    }

    /// Judges `gains` on window `w` as a search does: first the margin of the loops at rest
    /// (`rest`, from [`RestLoops::for_window`]; `None` when the check is off), and only gains
    /// that hold them are run on the window ([`Shadow::evaluate`]).
    pub fn judge(
        &self,
        rest: Option<&RestLoops>,
        w: &WindowData,
        gains: Gains,
        cutoff_ise_m2s: f64,
    ) -> Evaluation {
        if rest.is_some_and(|r| !r.passes(&gains)) {
            return Evaluation {
                ise_m2s: f64::INFINITY,
                cut_short: false,
                rejection: Some(Rejection::LowMargin),
            };
        }
        self.evaluate(w, gains, cutoff_ise_m2s)
    }

    /// Re-runs all of window `w` with `gains` like [`Shadow::evaluate`] and also returns the
    /// shadow's position at each tick it ran \[m\] (shorter than the window when rejected).
    pub fn trajectory(&self, w: &WindowData, gains: Gains) -> (Evaluation, Vec<f64>) {
        let mut x_m = Vec::with_capacity(w.len());
        let e = self.run(w, gains, f64::INFINITY, |x| x_m.push(x));
        (e, x_m)
    }

    /// The evaluation; `on_tick(x)` sees the position at the start of each tick run.
    fn run(
        &self,
        w: &WindowData,
        gains: Gains,
        cutoff_ise_m2s: f64,
        mut on_tick: impl FnMut(f64),
    ) -> Evaluation {
        let f = &self.filtration;
        let stroke_m = self.model.params().cylinder.stroke_m;
        let u_max = w.pid.config().u_max_v;
        let (ref_lo, ref_hi) = w.allowed_range_m();
        let mut pid = w.pid;
        let mut drive = w.drive;
        let mut s = w.initial;
        let mut ise = 0.0;
        let mut saturated_ticks = 0usize;
        let load = 0.0;
        for k in 0..w.len() {
            let r = w.reference_m[k];
            let x = s.x_m();
            on_tick(x);
            let e = r - x;
            if !s.is_finite() || e.abs() > f.diverge_error_m {
                return Evaluation {
                    ise_m2s: ise,
                    cut_short: false,
                    rejection: Some(Rejection::Diverged),
                };
            }
            if x < f.stroke_margin_m || x > stroke_m - f.stroke_margin_m {
                return Evaluation {
                    ise_m2s: ise,
                    cut_short: false,
                    rejection: Some(Rejection::OutOfStroke),
                };
            }
            if x > ref_hi + f.overshoot_m || x < ref_lo - f.overshoot_m {
                return Evaluation {
                    ise_m2s: ise,
                    cut_short: false,
                    rejection: Some(Rejection::Overshoot),
                };
            }
            ise += e * e * TICK_S;
            if ise > cutoff_ise_m2s {
                return Evaluation {
                    ise_m2s: ise,
                    cut_short: true,
                    rejection: None,
                };
            }
            let out = pid.update(&gains, e, TICK_S);
            if out.u_v.abs() >= u_max {
                saturated_ticks += 1;
            }
            let inp = Inputs {
                u_v: drive.apply(out.u_v, TICK_S),
                ps_pa: w.ps_pa[k],
                load_mass_kg: load,
            };
            self.model
                .advance(&mut s, &inp, &ConstantForce(w.fext_n[k]), TICK_S);
        }
        let rejection = if !s.is_finite() {
            Some(Rejection::Diverged)
        } else if saturated_ticks as f64 > f.max_saturated_frac * w.len() as f64 {
            Some(Rejection::Saturated)
        } else {
            None
        };
        Evaluation {
            ise_m2s: ise,
            cut_short: false,
            rejection,
        }
    }
}
