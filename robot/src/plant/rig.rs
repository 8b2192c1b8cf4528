//! The emulated rig: the stand-in for the real hydraulic system (MODEL.md §2).
//!
//! The same equations as the shadow simulator, but with "true" parameters that differ from
//! the nominal ones by [`ParamOffsets`], sensor models, and the scenario's disturbances:
//! supply-pressure changes, load mass, contact with the test ball.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, in_range};

use super::contact::{ForceSensorParams, HuntCrossley};
use super::scenario::{MassSchedule, Scenario, SupplyStep, supply_fraction};
use super::sensors::{self, SensorParams};
use super::{Measurement, Plant, PlantFault, Truth};
use crate::hydraulics::{HydraulicModel, HydraulicParams, HydraulicState, Inputs, ModelOptions};

/// Relative differences of the rig's true parameters from the nominal ones
/// (0.05 means the true value is 5 % above nominal).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ParamOffsets {
    /// Valve flow coefficient cs.
    pub cs: f64,
    /// Coulomb friction Fc.
    pub fc: f64,
    /// Static friction Fs.
    pub fs: f64,
    /// Viscous friction kv.
    pub kv: f64,
    /// Bulk modulus scale (a1·Emax).
    pub bulk_modulus: f64,
    /// All leakage coefficients.
    pub leakage: f64,
    /// Moving mass.
    pub mass: f64,
}

impl Default for ParamOffsets {
    fn default() -> Self {
        Self {
            cs: -0.04,
            fc: 0.05,
            fs: 0.05,
            kv: 0.05,
            bulk_modulus: -0.03,
            leakage: 0.10,
            mass: 0.02,
        }
    }
}

impl ParamOffsets {
    /// No offsets: the rig's true parameters equal the nominal ones.
    pub fn none() -> Self {
        Self {
            cs: 0.0,
            fc: 0.0,
            fs: 0.0,
            kv: 0.0,
            bulk_modulus: 0.0,
            leakage: 0.0,
            mass: 0.0,
        }
    }

    /// The true parameters: `nominal` with these offsets applied.
    pub fn apply(&self, nominal: &HydraulicParams) -> HydraulicParams {
        let mut p = nominal.clone();
        p.valve.cs_m3_per_s_v_sqrt_pa *= 1.0 + self.cs;
        p.friction.fc_n *= 1.0 + self.fc;
        p.friction.fs_n *= 1.0 + self.fs;
        p.friction.kv_n_s_per_m *= 1.0 + self.kv;
        p.fluid.emax_pa *= 1.0 + self.bulk_modulus;
        let l = 1.0 + self.leakage;
        p.leakage.li_m3_per_s_pa *= l;
        p.leakage.l1_m3_per_s_pa *= l;
        p.leakage.l2_m3_per_s_pa *= l;
        p.cylinder.mass_kg *= 1.0 + self.mass;
        p
    }
}

impl Validate for ParamOffsets {
    fn validate(&self) -> Result<(), Invalid> {
        for (k, v) in [
            ("cs", self.cs),
            ("fc", self.fc),
            ("fs", self.fs),
            ("kv", self.kv),
            ("bulk_modulus", self.bulk_modulus),
            ("leakage", self.leakage),
            ("mass", self.mass),
        ] {
            in_range(k, v, -0.9, 9.0)?;
        }
        Ok(())
    }
}

/// How the emulated rig differs from the nominal model, and its sensors.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigConfig {
    /// True-versus-nominal parameter offsets.
    pub offsets: ParamOffsets,
    /// Position, velocity, pressure and spool sensors.
    pub sensors: SensorParams,
    /// The force sensor.
    pub force_sensor: ForceSensorParams,
}

impl RigConfig {
    /// The nominal plant: no offsets, perfect sensors (for validation runs).
    pub fn nominal() -> Self {
        Self {
            offsets: ParamOffsets::none(),
            sensors: SensorParams::ideal(),
            force_sensor: ForceSensorParams::ideal(),
        }
    }
}

impl Validate for RigConfig {
    fn validate(&self) -> Result<(), Invalid> {
        self.offsets.validate().map_err(|e| e.prefixed("offsets"))?;
        self.sensors.validate().map_err(|e| e.prefixed("sensors"))?;
        self.force_sensor
            .validate()
            .map_err(|e| e.prefixed("force_sensor"))
    }
}

/// The emulated rig.
#[derive(Debug, Clone)]
pub struct EmulatedRig {
    model: HydraulicModel,
    cfg: RigConfig,
    state: HydraulicState,
    t_s: f64,
    ps_nominal_pa: f64,
    supply: Vec<SupplyStep>,
    mass: MassSchedule,
    contact: Option<HuntCrossley>,
    rng: ChaCha8Rng,
    fault: Option<PlantFault>,
    /// In the safe state: the valve is commanded to centre whatever `step` is given.
    safe: bool,
    /// The valve command applied by the last step [V].
    applied_u_v: f64,
}

impl EmulatedRig {
    /// A rig whose nominal parameters are `nominal`, emulating `scenario`'s disturbances,
    /// seeded with `seed` (sensor noise and random loads).
    pub fn new(
        nominal: &HydraulicParams,
        cfg: RigConfig,
        opts: ModelOptions,
        scenario: &Scenario,
        seed: u64,
    ) -> Self {
        let truth = cfg.offsets.apply(nominal);
        let model = HydraulicModel::with_options(truth, opts);
        let x0 = scenario
            .initial
            .x_m
            .unwrap_or(0.5 * nominal.cylinder.stroke_m);
        let state = model.rest_state(x0);
        Self {
            ps_nominal_pa: model.params().supply.ps_pa,
            model,
            cfg,
            state,
            t_s: 0.0,
            supply: scenario.supply.clone(),
            mass: scenario.mass_schedule(seed),
            contact: scenario.contact.map(HuntCrossley),
            rng: ChaCha8Rng::seed_from_u64(seed),
            fault: None,
            safe: false,
            applied_u_v: 0.0,
        }
    }

    /// The true model (true parameters).
    pub fn model(&self) -> &HydraulicModel {
        &self.model
    }

    /// The true state.
    pub fn state(&self) -> &HydraulicState {
        &self.state
    }

    /// Replaces the true state (tests and scripted starts).
    pub fn set_state(&mut self, s: HydraulicState) {
        self.state = s;
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<PlantFault> {
        self.fault
    }

    /// The valve command the last step applied \[V\] (0 once in the safe state).
    pub fn applied_u_v(&self) -> f64 {
        self.applied_u_v
    }

    fn inputs(&self, u_v: f64) -> Inputs {
        Inputs {
            u_v,
            ps_pa: self.ps_nominal_pa * supply_fraction(&self.supply, self.t_s),
            load_mass_kg: self.mass.at(self.t_s),
        }
    }
}

impl Plant for EmulatedRig {
    fn measure(&mut self) -> Measurement {
        let s = self.state;
        let sp = self.cfg.sensors;
        let inp = self.inputs(0.0);
        let f_true = self.contact.map_or(0.0, |c| c.force_n(s.x_m(), s.v_mps()));
        let rng = &mut self.rng;
        let (force_n, force_saturated) = self.cfg.force_sensor.read(rng, f_true);
        Measurement {
            x_m: sensors::read(rng, s.x_m(), sp.x_noise_m, sp.x_resolution_m),
            v_mps: sensors::read(rng, s.v_mps(), sp.v_noise_mps, 0.0),
            p1_pa: sensors::read(rng, s.p1_pa(), sp.p_noise_pa, sp.p_resolution_pa),
            p2_pa: sensors::read(rng, s.p2_pa(), sp.p_noise_pa, sp.p_resolution_pa),
            ps_pa: sensors::read(rng, inp.ps_pa, sp.p_noise_pa, sp.p_resolution_pa),
            us_v: sensors::read(rng, s.us_v(), sp.us_noise_v, 0.0),
            force_n,
            force_saturated,
        }
    }

    fn step(&mut self, u_v: f64, dt_s: f64) -> Result<(), PlantFault> {
        if let Some(f) = self.fault {
            return Err(f);
        }
        let (u, bad) = if self.safe {
            (0.0, false)
        } else if u_v.is_finite() {
            (u_v, false)
        } else {
            (0.0, true)
        };
        self.applied_u_v = u;
        let inp = self.inputs(u);
        self.model
            .advance(&mut self.state, &inp, &self.contact, dt_s);
        self.t_s += dt_s;
        if !self.state.is_finite() {
            self.fault = Some(PlantFault::NonFinite);
            return Err(PlantFault::NonFinite);
        }
        if bad {
            Err(PlantFault::BadCommand)
        } else {
            Ok(())
        }
    }

    fn time_s(&self) -> f64 {
        self.t_s
    }

    fn safe_state(&mut self) -> Result<(), PlantFault> {
        // The emulated amplifier's output goes to 0 V at once; the spool then closes at its
        // own dynamics if the emulation is stepped on.
        self.safe = true;
        self.applied_u_v = 0.0;
        Ok(())
    }

    fn is_safe(&self) -> bool {
        self.safe
    }

    fn truth(&self) -> Option<Truth> {
        let inp = self.inputs(0.0);
        let out = self.model.outputs(&self.state, &inp, &self.contact);
        Some(Truth {
            state: self.state,
            friction_n: out.friction_n,
            fext_n: out.fext_n,
            ps_pa: inp.ps_pa,
            load_mass_kg: inp.load_mass_kg,
        })
    }
}
