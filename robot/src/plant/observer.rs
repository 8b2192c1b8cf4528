//! The state observer: the full model state estimated from the sensors, tick by tick.

use crate::control::TICK_S;
use crate::hydraulics::{CommandPath, ConstantForce, HydraulicModel, HydraulicState, Inputs};
use crate::plant::Measurement;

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
