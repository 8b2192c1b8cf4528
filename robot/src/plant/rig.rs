//! The emulated rig: the stand-in for the real hydraulic system (MODEL.md §2).
//!
//! The same equations as the shadow simulator, but with "true" parameters that differ from
//! the nominal ones (group offsets, any key's relative offset or true value, drifts during the
//! run), sensor models, and the scenario's disturbances: supply-pressure changes, load mass,
//! contact with the test ball.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

use teleop_common::config::{
    self, ConfigError, Invalid, Validate, above, finite, in_range, non_negative,
};

use super::contact::{ForceSensorParams, HuntCrossley};
use super::scenario::{MassSchedule, Scenario, SupplyStep, supply_fraction};
use super::sensors::{self, SensorParams};
use super::{Measurement, Plant, PlantFault, Truth};
use crate::hydraulics::{
    CommandPath, DriveParams, HydraulicModel, HydraulicParams, HydraulicState, Inputs,
    ModelOptions, ParamTable,
};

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
///
/// The true parameters are the nominal ones with, in this order: the group offsets of
/// `[offsets]`, the relative offsets of `[relative]`, the true values of `[parameters]`; then
/// the `[[drift]]` entries move some of them during the run. `[relative]` and `[parameters]`
/// take any key of the plant file by its dotted name (`friction.kv_n_s_per_m`), flat or as
/// sub-tables. A file that sets `[relative]`, `[parameters]` or `[[drift]]` and no `[offsets]`
/// has no group offsets; a file with none of them has the built-in ones. A key that
/// `[offsets]` does not name keeps its built-in offset, as before `[relative]` existed.
/// `[drive]` gives the rig's command path (delay, D/A steps, slew) when it differs from the
/// plant file's.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigConfig {
    /// Group offsets (cs, friction, bulk modulus, all leakages, mass); when absent, the
    /// built-in ones unless `relative`, `parameters` or `drift` is set.
    pub offsets: Option<ParamOffsets>,
    /// Relative offsets by dotted key: 0.3 is 30 % above nominal.
    pub relative: ParamTable,
    /// True values by dotted key.
    pub parameters: ParamTable,
    /// Parameters that move during the run.
    pub drift: Vec<Drift>,
    /// Position, velocity, pressure and spool sensors.
    pub sensors: SensorParams,
    /// The force sensor.
    pub force_sensor: ForceSensorParams,
    /// The rig's own command path from the controller to the valve (delay, D/A steps,
    /// slew); when absent, the plant file's `[drive]`.
    pub drive: Option<DriveParams>,
}

/// How a drifting parameter moves between its two values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DriftShape {
    /// A straight line in time.
    #[default]
    Linear,
    /// Geometric: the same factor in every equal interval (v0·(v1/v0)^fraction), as a
    /// thermally driven viscosity or leakage changes.
    Exponential,
}

/// A parameter that moves from its true value at `from_s` to another at `to_s`, and stays
/// there. Exactly one of `to` and `factor` gives the end value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Drift {
    /// The dotted key (`leakage.li_m3_per_s_pa`).
    pub key: String,
    /// Start of the change \[s\].
    pub from_s: f64,
    /// End of the change \[s\].
    pub to_s: f64,
    /// The end value, in the key's unit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub to: Option<f64>,
    /// The end value as a factor of the value at `from_s` (2.0 doubles it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub factor: Option<f64>,
    /// How it moves.
    #[serde(default)]
    pub shape: DriftShape,
}

impl Drift {
    /// The end value, given the value at the start.
    fn end_value(&self, start: f64) -> f64 {
        match (self.to, self.factor) {
            (Some(v), _) => v,
            (None, Some(f)) => start * f,
            (None, None) => start,
        }
    }

    /// The value at `t_s`, given the value at the start.
    pub fn value_at(&self, start: f64, t_s: f64) -> f64 {
        let end = self.end_value(start);
        let frac = ((t_s - self.from_s) / (self.to_s - self.from_s)).clamp(0.0, 1.0);
        match self.shape {
            DriftShape::Linear => start + (end - start) * frac,
            DriftShape::Exponential => start * (end / start).powf(frac),
        }
    }
}

impl RigConfig {
    /// The nominal plant: no offsets, perfect sensors, the plant file's command path (for
    /// validation runs).
    pub fn nominal() -> Self {
        Self {
            offsets: Some(ParamOffsets::none()),
            relative: ParamTable::default(),
            parameters: ParamTable::default(),
            drift: Vec::new(),
            sensors: SensorParams::ideal(),
            force_sensor: ForceSensorParams::ideal(),
            drive: None,
        }
    }

    /// The rig file at `path` (the built-in rig when `None`), checked against the nominal
    /// parameters it modifies: every true value it gives, at the start and at the ends of its
    /// drifts, must be physical.
    pub fn load(path: Option<&Path>, nominal: &HydraulicParams) -> Result<Self, ConfigError> {
        let (cfg, origin) = match path {
            Some(p) => (config::load_toml::<Self>(p)?, p.display().to_string()),
            None => (Self::default(), "built-in rig".to_owned()),
        };
        cfg.check_against(nominal)
            .map_err(|inv| ConfigError::Invalid {
                origin,
                key: inv.key,
                reason: inv.reason,
            })?;
        Ok(cfg)
    }

    /// The rig's command path: its own `[drive]`, or the plant file's.
    pub fn drive_params(&self, nominal: &HydraulicParams) -> DriveParams {
        self.drive.unwrap_or(nominal.drive)
    }

    /// The group offsets in force.
    pub fn group_offsets(&self) -> ParamOffsets {
        match self.offsets {
            Some(o) => o,
            None if self.relative.is_empty()
                && self.parameters.is_empty()
                && self.drift.is_empty() =>
            {
                ParamOffsets::default()
            }
            None => ParamOffsets::none(),
        }
    }

    /// The true parameters at the start of a run whose nominal parameters are `nominal`.
    /// Keys were checked by [`Validate`]; an unknown one here is skipped.
    pub fn true_params(&self, nominal: &HydraulicParams) -> HydraulicParams {
        let mut p = self.group_offsets().apply(nominal);
        for (k, rel) in &self.relative.0 {
            if let Some(v) = p.get_mut(k) {
                *v *= 1.0 + rel;
            }
        }
        for (k, val) in &self.parameters.0 {
            if let Some(v) = p.get_mut(k) {
                *v = *val;
            }
        }
        p
    }

    /// The true parameters at `t_s` (the drifts applied to [`RigConfig::true_params`]).
    pub fn true_params_at(&self, nominal: &HydraulicParams, t_s: f64) -> HydraulicParams {
        let mut p = self.true_params(nominal);
        apply_drifts(&self.drift, &mut p, t_s);
        p
    }

    /// The true values of `nominal`'s identified keys (its `[ranges]`) and of every drifting
    /// key, sampled every [`TRUTH_SAMPLE_S`] up to the end of the last drift (one sample
    /// without drifts): what a recording keeps for the report.
    pub fn truth_record(
        &self,
        nominal: &HydraulicParams,
    ) -> teleop_common::schema::robot::RigTruth {
        let end_s = self.drift.iter().map(|d| d.to_s).fold(0.0, f64::max);
        let n = (end_s / TRUTH_SAMPLE_S).ceil() as usize + 1;
        let t_s: Vec<f64> = (0..n).map(|i| i as f64 * TRUTH_SAMPLE_S).collect();
        let mut keys: Vec<&str> = nominal.ranges.0.keys().map(String::as_str).collect();
        keys.extend(self.drift.iter().map(|d| d.key.as_str()));
        keys.sort_unstable();
        keys.dedup();
        let at: Vec<HydraulicParams> = t_s
            .iter()
            .map(|&t| self.true_params_at(nominal, t))
            .collect();
        let params = keys
            .into_iter()
            .filter_map(|k| {
                let v: Option<Vec<f64>> = at.iter().map(|p| p.get(k)).collect();
                Some((k.to_owned(), v?))
            })
            .collect();
        teleop_common::schema::robot::RigTruth {
            t_s,
            params,
            disturbances: Vec::new(),
        }
    }

    /// Checks the true parameters that `nominal` and this file give, at the start and at the
    /// end of every drift, and names the key of the first that is not physical.
    pub fn check_against(&self, nominal: &HydraulicParams) -> Result<(), Invalid> {
        let mut times = vec![0.0];
        times.extend(self.drift.iter().flat_map(|d| [d.from_s, d.to_s]));
        for t in times {
            self.true_params_at(nominal, t).validate().map_err(|e| {
                Invalid::new(
                    e.key,
                    format!("{} (the rig's true value at t = {t} s)", e.reason),
                )
            })?;
        }
        Ok(())
    }
}

/// The sampling period of [`RigConfig::truth_record`] \[s\].
pub const TRUTH_SAMPLE_S: f64 = 0.5;

/// Sets every drifting key of `p` to its value at `t_s`; each drift starts from the value
/// the earlier ones left.
fn apply_drifts(drifts: &[Drift], p: &mut HydraulicParams, t_s: f64) {
    for d in drifts {
        if let Some(v) = p.get_mut(&d.key) {
            *v = d.value_at(*v, t_s);
        }
    }
}

impl Validate for RigConfig {
    fn validate(&self) -> Result<(), Invalid> {
        if let Some(o) = &self.offsets {
            o.validate().map_err(|e| e.prefixed("offsets"))?;
        }
        for (section, table) in [
            ("relative", &self.relative),
            ("parameters", &self.parameters),
        ] {
            if let Some(k) = table.unknown_key() {
                return Err(Invalid::new(
                    format!("{section}.{k}"),
                    "is not a parameter of the plant file (see deploy/config/plant.toml)",
                ));
            }
            for (k, v) in &table.0 {
                finite(&format!("{section}.{k}"), *v)?;
            }
        }
        for (k, v) in &self.relative.0 {
            in_range(&format!("relative.{k}"), *v, -0.9, 9.0)?;
            if self.parameters.0.contains_key(k) {
                return Err(Invalid::new(
                    format!("relative.{k}"),
                    "is also set in [parameters]: give the true value or the offset, not both",
                ));
            }
        }
        for (i, d) in self.drift.iter().enumerate() {
            let key = format!("drift[{i}]");
            (|| {
                if HydraulicParams::default().get(&d.key).is_none() {
                    return Err(Invalid::new(
                        "key",
                        format!("`{}` is not a parameter of the plant file", d.key),
                    ));
                }
                non_negative("from_s", d.from_s)?;
                above("to_s", d.to_s, "from_s", d.from_s)?;
                match (d.to, d.factor) {
                    (Some(v), None) => finite("to", v)?,
                    (None, Some(f)) => in_range("factor", f, 0.01, 100.0)?,
                    _ => return Err(Invalid::new("to", "give exactly one of `to` and `factor`")),
                }
                if d.shape == DriftShape::Exponential && d.to.is_some_and(|v| v <= 0.0) {
                    return Err(Invalid::new(
                        "to",
                        "an exponential drift needs a positive end value",
                    ));
                }
                Ok(())
            })()
            .map_err(|e| e.prefixed(&key))?;
            let overlaps = self.drift[..i]
                .iter()
                .any(|o| o.key == d.key && o.to_s > d.from_s && d.to_s > o.from_s);
            if overlaps {
                return Err(Invalid::new(
                    format!("{key}.from_s"),
                    format!("overlaps an earlier drift of `{}`", d.key),
                ));
            }
        }
        self.sensors.validate().map_err(|e| e.prefixed("sensors"))?;
        if let Some(d) = &self.drive {
            d.validate().map_err(|e| e.prefixed("drive"))?;
        }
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
    /// The true parameters at the start (the drifts start from them).
    truth_start: HydraulicParams,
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
    /// The command path from the controller to the valve.
    drive: CommandPath,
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
        let truth = cfg.true_params(nominal);
        let model = HydraulicModel::with_options(truth.clone(), opts);
        let drive = CommandPath::new(cfg.drive_params(nominal), truth.valve.u_max_v);
        let x0 = scenario
            .initial
            .x_m
            .unwrap_or(0.5 * nominal.cylinder.stroke_m);
        let state = model.rest_state(x0);
        Self {
            ps_nominal_pa: model.params().supply.ps_pa,
            model,
            cfg,
            truth_start: truth,
            state,
            t_s: 0.0,
            supply: scenario.supply.clone(),
            mass: scenario.mass_schedule(seed),
            contact: scenario.contact.map(HuntCrossley),
            rng: ChaCha8Rng::seed_from_u64(seed),
            fault: None,
            safe: false,
            applied_u_v: 0.0,
            drive,
        }
    }

    /// The rig's configuration.
    pub fn config(&self) -> &RigConfig {
        &self.cfg
    }

    /// The true model (true parameters now).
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

    /// The voltage the valve received over the last step, after the rig's command path
    /// \[V\] (0 once in the safe state).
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
        // The safe state and a bad command centre the valve at once (the amplifier's output
        // goes to 0 V); otherwise the command takes the rig's path to the valve.
        let (u, bad) = if self.safe {
            (0.0, false)
        } else if u_v.is_finite() {
            (self.drive.apply(u_v, dt_s), false)
        } else {
            self.drive.reset();
            (0.0, true)
        };
        self.applied_u_v = u;
        if !self.cfg.drift.is_empty() {
            let (start, drifts, t_s) = (&self.truth_start, &self.cfg.drift, self.t_s);
            self.model.update_params(|p| {
                for d in drifts {
                    if let (Some(v), Some(v0)) = (p.get_mut(&d.key), start.get(&d.key)) {
                        *v = v0;
                    }
                }
                apply_drifts(drifts, p, t_s);
            });
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hydraulics::PARAM_KEYS;
    use teleop_common::config::parse_toml;

    fn rig(text: &str) -> Result<RigConfig, ConfigError> {
        let cfg: RigConfig = parse_toml(text, "rig.toml")?;
        cfg.check_against(&HydraulicParams::default())
            .map_err(|inv| ConfigError::Invalid {
                origin: "rig.toml".into(),
                key: inv.key,
                reason: inv.reason,
            })?;
        Ok(cfg)
    }

    #[test]
    fn legacy_offsets_files_keep_their_meaning() {
        let nominal = HydraulicParams::default();
        let cfg = rig("[offsets]\ncs = 0.1\nleakage = 1.0\n").unwrap();
        let p = cfg.true_params(&nominal);
        assert_eq!(
            p.valve.cs_m3_per_s_v_sqrt_pa,
            nominal.valve.cs_m3_per_s_v_sqrt_pa * 1.1
        );
        assert_eq!(
            p.leakage.l2_m3_per_s_pa,
            nominal.leakage.l2_m3_per_s_pa * 2.0
        );
        // Keys not named in [offsets] keep their built-in offsets.
        assert_eq!(
            p.friction.fc_n,
            nominal.friction.fc_n * (1.0 + ParamOffsets::default().fc)
        );
        // No file: the built-in offsets.
        let built_in = RigConfig::default().true_params(&nominal);
        assert_eq!(built_in, ParamOffsets::default().apply(&nominal));
        assert_ne!(built_in, nominal);
    }

    #[test]
    fn every_plant_key_can_be_set_or_offset() {
        let nominal = HydraulicParams::default();
        for key in PARAM_KEYS {
            let v0 = nominal.get(key).unwrap();
            // A true value 10 % above nominal (or 1.0 for a key whose nominal is 0).
            let target = if v0 == 0.0 { 1.0e-13 } else { v0 * 1.1 };
            let cfg = rig(&format!("[parameters]\n\"{key}\" = {target:e}\n")).unwrap();
            let got = cfg.true_params(&nominal).get(key).unwrap();
            assert_eq!(got, target, "{key}");
            let cfg = rig(&format!("[relative]\n\"{key}\" = 0.1\n")).unwrap();
            let got = cfg.true_params(&nominal).get(key).unwrap();
            assert_eq!(got, v0 * 1.1, "{key}");
            // No group offsets once [relative] or [parameters] is given: the other keys
            // keep their nominal values.
            let other = if *key == "friction.fc_n" {
                "valve.gain"
            } else {
                "friction.fc_n"
            };
            assert_eq!(
                cfg.true_params(&nominal).get(other),
                nominal.get(other),
                "{key}"
            );
        }
    }

    #[test]
    fn sub_tables_dotted_and_quoted_keys_are_the_same() {
        let a = rig("[relative.friction]\nfc_n = 0.2\n").unwrap();
        let b = rig("[relative]\nfriction.fc_n = 0.2\n").unwrap();
        let c = rig("[relative]\n\"friction.fc_n\" = 0.2\n").unwrap();
        assert_eq!(a, b);
        assert_eq!(b, c);
        let whole = rig("[parameters]\n\"cylinder.mass_kg\" = 250\n").unwrap();
        assert_eq!(
            whole
                .true_params(&HydraulicParams::default())
                .cylinder
                .mass_kg,
            250.0
        );
    }

    #[test]
    fn bad_rig_files_are_refused_with_the_key() {
        for (text, key) in [
            (
                "[relative]\n\"friction.fcn\" = 0.1\n",
                "relative.friction.fcn",
            ),
            (
                "[parameters]\n\"valves.gain\" = 0.1\n",
                "parameters.valves.gain",
            ),
            (
                "[relative]\n\"valve.gain\" = -0.95\n",
                "relative.valve.gain",
            ),
            ("[relative]\n\"valve.gain\" = nan\n", "relative.valve.gain"),
            (
                "[parameters]\n\"cylinder.mass_kg\" = -3.0\n",
                "cylinder.mass_kg",
            ),
            (
                "[relative]\n\"valve.gain\" = 0.1\n[parameters]\n\"valve.gain\" = 1.0\n",
                "relative.valve.gain",
            ),
            (
                "[[drift]]\nkey = \"friction.kv\"\nfrom_s = 0.0\nto_s = 1.0\nfactor = 2.0\n",
                "drift[0].key",
            ),
            (
                "[[drift]]\nkey = \"friction.kv_n_s_per_m\"\nfrom_s = 2.0\nto_s = 1.0\nfactor = 2.0\n",
                "drift[0].to_s",
            ),
            (
                "[[drift]]\nkey = \"friction.kv_n_s_per_m\"\nfrom_s = 0.0\nto_s = 1.0\n",
                "drift[0].to",
            ),
            (
                "[[drift]]\nkey = \"friction.kv_n_s_per_m\"\nfrom_s = 0.0\nto_s = 1.0\nto = 1.0\nfactor = 2.0\n",
                "drift[0].to",
            ),
            (
                "[[drift]]\nkey = \"friction.kv_n_s_per_m\"\nfrom_s = 0.0\nto_s = 10.0\nfactor = 2.0\n\
                 [[drift]]\nkey = \"friction.kv_n_s_per_m\"\nfrom_s = 5.0\nto_s = 20.0\nfactor = 2.0\n",
                "drift[1].from_s",
            ),
            (
                "[[drift]]\nkey = \"cylinder.mass_kg\"\nfrom_s = 0.0\nto_s = 10.0\nto = -5.0\n",
                "cylinder.mass_kg",
            ),
        ] {
            let err = rig(text).unwrap_err().to_string();
            assert!(err.contains(&format!("`{key}`")), "{text}: {err}");
        }
        let err = rig("[relative]\n\"valve.gain\" = \"x\"\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("valve.gain"), "{err}");
    }

    #[test]
    fn drifts_ramp_between_their_times_and_hold_after() {
        let nominal = HydraulicParams::default();
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../deploy/rigs/warm-oil.toml"
        ))
        .unwrap();
        let cfg = rig(&text).unwrap();
        let start = cfg.true_params(&nominal);
        let li0 = start.leakage.li_m3_per_s_pa;
        let kv0 = start.friction.kv_n_s_per_m;
        let at = |t| cfg.true_params_at(&nominal, t);
        assert_eq!(at(0.0).leakage.li_m3_per_s_pa, li0);
        // Exponential: half-way is the geometric mean.
        let mid = at(30.0).leakage.li_m3_per_s_pa;
        assert!((mid / (li0 * 2f64.sqrt()) - 1.0).abs() < 1e-12, "{mid}");
        assert!((at(60.0).leakage.li_m3_per_s_pa / (2.0 * li0) - 1.0).abs() < 1e-12);
        assert!((at(600.0).friction.kv_n_s_per_m / (0.7 * kv0) - 1.0).abs() < 1e-12);

        // The rig's model follows the same values as it steps.
        let scenario = Scenario::load("sine").unwrap();
        let mut r = EmulatedRig::new(&nominal, cfg.clone(), ModelOptions::default(), &scenario, 1);
        for _ in 0..30_000 {
            r.step(0.0, 1e-3).unwrap();
        }
        let li = r.model().params().leakage.li_m3_per_s_pa;
        let want = at(30.0 - 1e-3).leakage.li_m3_per_s_pa;
        assert!((li / want - 1.0).abs() < 1e-9, "{li} vs {want}");

        // Linear drifts in sequence: the second starts where the first ended.
        let lin = rig(
            "[[drift]]\nkey = \"cylinder.mass_kg\"\nfrom_s = 0.0\nto_s = 10.0\nto = 300.0\n\
             [[drift]]\nkey = \"cylinder.mass_kg\"\nfrom_s = 20.0\nto_s = 30.0\nfactor = 0.5\n",
        )
        .unwrap();
        let m = |t| lin.true_params_at(&nominal, t).cylinder.mass_kg;
        assert_eq!(m(5.0), 0.5 * (nominal.cylinder.mass_kg + 300.0));
        assert_eq!(m(15.0), 300.0);
        assert_eq!(m(25.0), 225.0);
        assert_eq!(m(40.0), 150.0);

        // The recording's truth: every identified key, sampled to the end of the drifts.
        let truth = cfg.truth_record(&nominal);
        assert_eq!(truth.t_s.len(), 121);
        assert_eq!(truth.t_s[120], 60.0);
        assert_eq!(truth.params.len(), nominal.ranges.0.len());
        assert_eq!(
            truth.value_at("leakage.li_m3_per_s_pa", 30.0),
            Some(at(30.0).leakage.li_m3_per_s_pa)
        );
        assert_eq!(
            truth.value_at("friction.kv_n_s_per_m", 99.0),
            Some(0.7 * kv0)
        );
        assert_eq!(
            truth.value_at("cylinder.mass_kg", 12.0),
            Some(start.cylinder.mass_kg)
        );
    }

    #[test]
    fn the_command_reaches_the_valve_through_the_rigs_path() {
        let nominal = HydraulicParams::default();
        let scenario = Scenario::load("sine").unwrap();
        let cmds = [1.0, 2.0, -3.0, 25.0, 0.5, 0.5, 0.5];
        let applied = |text: &str| {
            let cfg = rig(text).unwrap();
            let mut r = EmulatedRig::new(&nominal, cfg, ModelOptions::default(), &scenario, 1);
            cmds.iter()
                .map(|&u| {
                    r.step(u, 1e-3).unwrap();
                    r.applied_u_v()
                })
                .collect::<Vec<f64>>()
        };
        // The plant file's path: one period of delay, the amplifier's ±10 V, 16-bit steps.
        let step = nominal.drive.dac_resolution_v;
        let got = applied("[offsets]\ncs = 0.0\n");
        assert_eq!(nominal.drive.delay_ticks, 1);
        assert_eq!(got[0], 0.0);
        for (g, want) in got[1..].iter().zip([1.0, 2.0, -3.0, 10.0, 0.5, 0.5]) {
            assert!((g - want).abs() <= step / 2.0, "{got:?}");
        }
        // A rig file's own path: no delay or steps, a slew of 2 V per period.
        let got = applied(
            "[offsets]\ncs = 0.0\n[drive]\ndelay_ticks = 0\ndac_resolution_v = 0.0\nslew_v_per_s = 2000.0\n",
        );
        let want = [1.0, 2.0, 0.0, 2.0, 0.5, 0.5, 0.5];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{got:?}");
        }
        let err = rig("[drive]\ndelay_ticks = 20\n").unwrap_err().to_string();
        assert!(err.contains("`drive.delay_ticks`"), "{err}");
    }

    #[test]
    fn shipped_rig_files_load() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/rigs");
        let mut n = 0;
        for e in std::fs::read_dir(dir).unwrap() {
            let path = e.unwrap().path();
            RigConfig::load(Some(&path), &HydraulicParams::default())
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            n += 1;
        }
        assert!(n >= 2);
    }
}
