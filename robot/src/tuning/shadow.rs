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

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, in_range, positive};
use teleop_common::schema::JudgedWindow;

use crate::control::{Gains, Pid, PidConfig};
use crate::hydraulics::{
    CommandPath, ConstantForce, DriveParams, HydraulicModel, HydraulicState, Inputs,
};
use crate::plant::Measurement;
use crate::tuning::margin::RestLoops;

/// The control period \[s\].
pub const TICK_S: f64 = 1e-3;

/// Why a candidate is rejected (paper 4.1, Figs. 11–12).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rejection {
    /// The simulated state became non-finite or the error exceeded the divergence bound.
    Diverged,
    /// The valve was saturated for more than the allowed fraction of the window.
    Saturated,
    /// The position went past the reference's range (widened to where it started,
    /// [`WindowData::allowed_range_m`]) by more than the overshoot bound.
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
    /// ([`WindowData::allowed_range_m`]) \[m\].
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

/// A finished window of the real loop, as the shadow replays it.
#[derive(Debug, Clone)]
pub struct WindowData {
    /// Window index (0-based).
    pub index: u64,
    /// Start time \[s\].
    pub t0_s: f64,
    /// Estimated plant state at the start.
    pub initial: HydraulicState,
    /// The real controller's state at the start (integral, derivative filter).
    pub pid: Pid,
    /// The command path's state at the start, as the observer followed the real commands:
    /// the commands still on their way to the valve and the amplifier's output.
    pub drive: CommandPath,
    /// Reference, one value per tick \[m\].
    pub reference_m: Vec<f64>,
    /// Measured supply pressure per tick \[Pa\].
    pub ps_pa: Vec<f64>,
    /// Measured contact force per tick \[N\].
    pub fext_n: Vec<f64>,
}

impl WindowData {
    /// Window 0 starting at rest at `x_m` at the model's supply, with the default controller
    /// and command path, no contact, following `reference_m` (for tests).
    #[cfg(test)]
    pub(crate) fn from_rest(m: &HydraulicModel, x_m: f64, reference_m: Vec<f64>) -> Self {
        let n = reference_m.len();
        let ps = m.params().supply.ps_pa;
        Self {
            index: 0,
            t0_s: 0.0,
            initial: m.rest_state_at_supply(x_m, ps),
            pid: Pid::new(PidConfig::default()),
            drive: CommandPath::new(DriveParams::default(), m.params().valve.u_max_v),
            reference_m,
            ps_pa: vec![ps; n],
            fext_n: vec![0.0; n],
        }
    }

    /// The window as the recording keeps it, with its real ISE, the decision time and the
    /// gains it ran with.
    pub fn to_record(&self, real_ise_m2s: f64, decided_at_s: f64, gains: Gains) -> JudgedWindow {
        let (pid_integral_v, pid_derivative_mps, pid_last_error_m) = self.pid.state();
        JudgedWindow {
            window: self.index,
            t0_s: self.t0_s,
            initial_state: self.initial.0.into(),
            pid_integral_v,
            pid_derivative_mps,
            pid_last_error_m,
            drive_pending_v: self.drive.pending_v(),
            drive_out_v: self.drive.out_v(),
            reference_m: self.reference_m.clone(),
            ps_pa: self.ps_pa.clone(),
            fext_n: self.fext_n.clone(),
            real_ise_m2s,
            decided_at_s,
            gains,
            warm_starts: Vec::new(),
            budget_evals: None,
            deadline_evals: None,
        }
    }

    /// The window a recording kept, for a controller configured `pid` driving a valve through
    /// `drive` (the shadow's command path and amplifier range ±`u_max_v`).
    pub fn from_record(r: &JudgedWindow, pid: PidConfig, drive: DriveParams, u_max_v: f64) -> Self {
        Self {
            drive: CommandPath::with_state(drive, u_max_v, &r.drive_pending_v, r.drive_out_v),
            index: r.window,
            t0_s: r.t0_s,
            initial: HydraulicState(r.initial_state.into()),
            pid: Pid::with_state(
                pid,
                (r.pid_integral_v, r.pid_derivative_mps, r.pid_last_error_m),
            ),
            reference_m: r.reference_m.clone(),
            ps_pa: r.ps_pa.clone(),
            fext_n: r.fext_n.clone(),
        }
    }

    /// Ticks in the window.
    pub fn len(&self) -> usize {
        self.reference_m.len()
    }

    /// Whether the window holds no tick.
    pub fn is_empty(&self) -> bool {
        self.reference_m.is_empty()
    }

    /// The reference's range over the window \[m\].
    pub fn reference_range_m(&self) -> (f64, f64) {
        self.reference_m
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &r| {
                (lo.min(r), hi.max(r))
            })
    }

    /// Where the piston may go without overshooting \[m\]: the reference's range over the
    /// window, widened to the position the window starts from. A piston that starts outside
    /// the reference's range (behind a step, or lagging) is on its way in, not overshooting;
    /// going past where it started, or past the far side, is.
    pub fn allowed_range_m(&self) -> (f64, f64) {
        let (lo, hi) = self.reference_range_m();
        let x0 = self.initial.x_m();
        if x0.is_finite() {
            (lo.min(x0), hi.max(x0))
        } else {
            (lo, hi)
        }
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
    /// The value given to the optimiser: the ISE, or +∞ for a rejected candidate.
    pub fn cost(&self) -> f64 {
        if self.rejection.is_some() {
            f64::INFINITY
        } else {
            self.ise_m2s
        }
    }
}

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
        let mut pid = w.pid.clone();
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

/// Runs independent evaluations, possibly in parallel. The serial runner lives here; the
/// threaded one is in `crate::runtime` (only runtime modules start threads).
pub trait BatchRunner: Sync {
    /// Fills `out[i] = f(i)` for every i.
    fn run(&self, out: &mut [Evaluation], f: &(dyn Fn(usize) -> Evaluation + Sync));
}

/// One candidate after another, on the calling thread.
#[derive(Debug, Clone, Copy, Default)]
pub struct SerialRunner;

impl BatchRunner for SerialRunner {
    fn run(&self, out: &mut [Evaluation], f: &(dyn Fn(usize) -> Evaluation + Sync)) {
        for (i, o) in out.iter_mut().enumerate() {
            *o = f(i);
        }
    }
}

/// Estimates the full model state from the sensors, tick by tick: position, velocity and
/// pressures as measured; the spool state from the nominal valve dynamics driven by the
/// real valve command passed through the plant file's command path (smoother than
/// differentiating the LVDT); the LuGre bristle state from the nominal friction dynamics
/// driven by the measured velocity.
#[derive(Debug, Clone)]
pub struct StateObserver {
    model: HydraulicModel,
    drive: CommandPath,
    us_v: f64,
    us_rate_v_s: f64,
    z_m: f64,
}

impl StateObserver {
    /// Runs `model` from now on, keeping the estimated spool and bristle states.
    /// The command path's state is kept when the new model's `[drive]` is the same.
    pub fn set_model(&mut self, model: HydraulicModel) {
        if model.params().drive != *self.drive.params()
            || model.params().valve.u_max_v != self.model.params().valve.u_max_v
        {
            self.drive = Self::path(&model);
        }
        self.model = model;
    }

    fn path(model: &HydraulicModel) -> CommandPath {
        CommandPath::new(model.params().drive, model.params().valve.u_max_v)
    }

    /// The command path as the real commands have driven it: its state at the start of the
    /// next tick.
    pub fn drive(&self) -> &CommandPath {
        &self.drive
    }

    /// An observer at rest.
    pub fn new(model: HydraulicModel) -> Self {
        Self {
            drive: Self::path(&model),
            model,
            us_v: 0.0,
            us_rate_v_s: 0.0,
            z_m: 0.0,
        }
    }

    /// The estimate for measurement `m` now.
    pub fn estimate(&self, m: &Measurement) -> HydraulicState {
        HydraulicState::new(
            self.us_v,
            self.us_rate_v_s,
            m.x_m,
            m.v_mps,
            m.p1_pa,
            m.p2_pa,
            self.z_m,
        )
    }

    /// Advances the observer over one tick with the controller's command `u_v` and
    /// measurement `m`.
    pub fn update(&mut self, m: &Measurement, u_v: f64) {
        let u_v = self.drive.apply(u_v, TICK_S);
        // Integrate spool and bristle with the model's own RK4 on a state whose hydraulic
        // part is pinned to the measurement; only the spool and bristle states are kept.
        let mut s = self.estimate(m);
        let inp = Inputs {
            u_v,
            ps_pa: m.ps_pa,
            load_mass_kg: 0.0,
        };
        let v = m.v_mps;
        let n = self.model.substeps().max(1);
        let h = TICK_S / f64::from(n);
        for _ in 0..n {
            // Spool: the exact second-order dynamics; bristle: z' = v − |v|·z/g(v) at the
            // measured v (velocity held over the tick).
            let d = self.model.derivative(&s.0, &inp, &ConstantForce(m.force_n));
            s.0[0] += h * d[0];
            s.0[1] += h * d[1];
            let z_rate = self.model.friction().eval(v, s.z_m()).z_rate_mps;
            s.0[6] += h * z_rate;
        }
        if s.is_finite() {
            self.us_v = s.us_v();
            self.us_rate_v_s = s.us_rate_v_s();
            self.z_m = s.z_m();
        } else {
            let drive = self.drive;
            *self = Self::new(self.model.clone());
            self.drive = drive;
        }
    }
}
