//! Parameters of the electro-hydraulic servo (MODEL.md §1, the paper's Tables 1 and 2).
//!
//! Every value has the paper's figure as its default, so a TOML file may name only what
//! it changes; unknown keys are refused and every value is checked ([`Validate`]).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, finite, non_negative, positive};

use super::drive::DriveParams;

/// All parameters of the hydraulic model, grouped as in the TOML file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HydraulicParams {
    /// Cylinder geometry and moving mass.
    pub cylinder: CylinderParams,
    /// Supply, tank and relief pressures.
    pub supply: SupplyParams,
    /// Servo valve dynamics and flow.
    pub valve: ValveParams,
    /// Internal and external leakage.
    pub leakage: LeakageParams,
    /// Pressure-dependent bulk modulus of the oil.
    pub fluid: FluidParams,
    /// LuGre friction.
    pub friction: FrictionParams,
    /// Stiff spring–damper end stops at x = 0 and x = L.
    pub end_stop: EndStopParams,
    /// Fixed-step integration.
    pub integrator: IntegratorParams,
    /// The command path from the controller to the valve: D/A steps, delay, slew.
    pub drive: DriveParams,
    /// Prior ranges of identification, by dotted key: the keys listed are identified.
    pub ranges: PriorRanges,
}

/// Cylinder geometry and moving mass.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CylinderParams {
    /// Piston area, chamber 1 (cap side) \[m²\].
    pub a1_m2: f64,
    /// Annulus area, chamber 2 (rod side) \[m²\].
    pub a2_m2: f64,
    /// Stroke L \[m\].
    pub stroke_m: f64,
    /// Moving mass m (piston, rod, slider) \[kg\].
    pub mass_kg: f64,
    /// Dead volume of chamber 1 and its line \[m³\].
    pub v01_m3: f64,
    /// Dead volume of chamber 2 and its line \[m³\].
    pub v02_m3: f64,
}

impl Default for CylinderParams {
    fn default() -> Self {
        Self {
            a1_m2: 8.04e-4,
            a2_m2: 4.24e-4,
            stroke_m: 1.0,
            mass_kg: 210.0,
            v01_m3: 1.07e-4,
            v02_m3: 1.07e-4,
        }
    }
}

/// Supply, tank and relief pressures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupplyParams {
    /// Supply pressure ps \[Pa\].
    pub ps_pa: f64,
    /// Tank (return) pressure pt \[Pa\].
    pub pt_pa: f64,
    /// Relief-valve setting: chamber pressures never exceed it \[Pa\].
    pub p_relief_pa: f64,
}

impl Default for SupplyParams {
    fn default() -> Self {
        Self {
            ps_pa: 14e6,
            pt_pa: 0.3e6,
            p_relief_pa: 16e6,
        }
    }
}

/// Servo valve (Bosch Rexroth 4WRPEH 6): second-order spool dynamics and orifice flow.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ValveParams {
    /// Static gain k of the spool dynamics [V/V].
    pub gain: f64,
    /// Damping ratio ζ of the spool dynamics [-].
    pub zeta: f64,
    /// Natural angular frequency ωn of the spool dynamics [rad/s].
    pub wn_rad_s: f64,
    /// Flow coefficient cs [m³ s⁻¹ V⁻¹ Pa^-½].
    pub cs_m3_per_s_v_sqrt_pa: f64,
    /// Command saturation: u is clamped to ±u_max_v \[V\].
    pub u_max_v: f64,
    /// Transition pressure of the regularised square-root orifice \[Pa\].
    pub dp_tr_pa: f64,
    /// Catalogue nominal flow; informational, not used by the equations [m³/s].
    pub nominal_flow_m3_s: f64,
}

impl Default for ValveParams {
    fn default() -> Self {
        Self {
            gain: 0.9907,
            zeta: 0.5588,
            wn_rad_s: 481.3,
            cs_m3_per_s_v_sqrt_pa: 3.021e-8,
            u_max_v: 10.0,
            dp_tr_pa: 1e5,
            nominal_flow_m3_s: 0.00067,
        }
    }
}

/// Leakage coefficients (eqs. 12–13).
///
/// `l3`, `l4` and `us1_v..us4_v` are listed in the paper's Table 2 for a spool-position
/// leakage model that the paper does not describe; they are kept here, and unused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LeakageParams {
    /// Internal (cross-piston) leakage Li [m³ s⁻¹ Pa⁻¹].
    pub li_m3_per_s_pa: f64,
    /// External leakage of chamber 1 to tank l1 [m³ s⁻¹ Pa⁻¹].
    pub l1_m3_per_s_pa: f64,
    /// External leakage of chamber 2 to tank l2 [m³ s⁻¹ Pa⁻¹].
    pub l2_m3_per_s_pa: f64,
    /// Unused (Table 2) [m³ s⁻¹ Pa⁻¹].
    pub l3_m3_per_s_pa: f64,
    /// Unused (Table 2) [m³ s⁻¹ Pa⁻¹].
    pub l4_m3_per_s_pa: f64,
    /// Unused (Table 2) \[V\].
    pub us1_v: f64,
    /// Unused (Table 2) \[V\].
    pub us2_v: f64,
    /// Unused (Table 2) \[V\].
    pub us3_v: f64,
    /// Unused (Table 2) \[V\].
    pub us4_v: f64,
}

impl Default for LeakageParams {
    fn default() -> Self {
        Self {
            li_m3_per_s_pa: 1.19e-12,
            l1_m3_per_s_pa: 1.038e-13,
            l2_m3_per_s_pa: 8.485e-13,
            l3_m3_per_s_pa: 5.422e-13,
            l4_m3_per_s_pa: 0.0,
            us1_v: 0.0,
            us2_v: 0.0,
            us3_v: 0.0,
            us4_v: 0.0,
        }
    }
}

/// Bulk modulus β(p) = a1·Emax·ln(a2·p/pmax + a3) (eq. 15, natural log).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FluidParams {
    /// a1 [-].
    pub a1: f64,
    /// a2 [-].
    pub a2: f64,
    /// a3 [-].
    pub a3: f64,
    /// Emax \[Pa\].
    pub emax_pa: f64,
    /// pmax \[Pa\].
    pub pmax_pa: f64,
}

impl Default for FluidParams {
    fn default() -> Self {
        Self {
            a1: 0.3102,
            a2: 49.18,
            a3: 1.843,
            emax_pa: 1.8e9,
            pmax_pa: 2.8e7,
        }
    }
}

/// LuGre friction (eqs. 8–10).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrictionParams {
    /// Coulomb friction Fc \[N\].
    pub fc_n: f64,
    /// Static (stiction) friction Fs \[N\].
    pub fs_n: f64,
    /// Viscous coefficient kv [N s/m].
    pub kv_n_s_per_m: f64,
    /// Stribeck velocity vs [m/s].
    pub vs_mps: f64,
    /// Bristle stiffness σ0 [N/m].
    pub sigma0_n_per_m: f64,
    /// Bristle damping σ1 [N s/m].
    pub sigma1_n_s_per_m: f64,
}

impl Default for FrictionParams {
    fn default() -> Self {
        Self {
            fc_n: 74.81,
            fs_n: 2921.0,
            kv_n_s_per_m: 87.74,
            vs_mps: 0.1624,
            sigma0_n_per_m: 1521.0,
            sigma1_n_s_per_m: 848.3,
        }
    }
}

/// End stops: a one-sided spring–damper acting only beyond x = 0 and x = L.
///
/// The defaults keep the full-speed piston (1.3 m/s, 210 kg) within 1 mm of the stroke
/// with the valve fully open, and stay inside RK4's stability region at h = 0.1 ms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EndStopParams {
    /// Stiffness [N/m].
    pub stiffness_n_per_m: f64,
    /// Damping [N s/m].
    pub damping_n_s_per_m: f64,
}

impl Default for EndStopParams {
    fn default() -> Self {
        Self {
            stiffness_n_per_m: 1.0e9,
            damping_n_s_per_m: 4.0e5,
        }
    }
}

/// Fixed-step RK4.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IntegratorParams {
    /// RK4 steps per 1 ms control tick (h = 1 ms / substeps).
    pub substeps: u32,
}

impl Default for IntegratorParams {
    fn default() -> Self {
        Self { substeps: 10 }
    }
}

/// The prior ranges of `teleop-robot identify`: `[low, high]` per dotted key of
/// [`PARAM_KEYS`](super::keys::PARAM_KEYS), in the key's unit. The keys listed are the
/// parameters identified (log-uniform prior between the bounds); the others are held at their
/// values. A plant file's `[ranges]` table replaces the whole default set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct PriorRanges(pub BTreeMap<String, [f64; 2]>);

/// The parameters identified by default and their ranges: about ×0.5 to ×2 of the nominal
/// value (leakages ×0.25 to ×4; a3 from 1.198, since a3 > 1 keeps the bulk modulus positive at
/// p = 0). Left out, with the reason: the areas and the stroke (geometry, measured from
/// drawings); `fluid.a1` (it acts only through a1·Emax, so Emax carries both);
/// `fluid.pmax_pa` (it acts only through a2/pmax); the supply and tank pressures (measured
/// inputs); the end stops (not touched in an experiment); the unused and informational keys.
const DEFAULT_RANGES: [(&str, f64, f64); 19] = [
    ("cylinder.mass_kg", 105.0, 420.0),
    ("cylinder.v01_m3", 5.35e-05, 2.14e-04),
    ("cylinder.v02_m3", 5.35e-05, 2.14e-04),
    ("fluid.a2", 24.59, 98.36),
    ("fluid.a3", 1.198, 3.686),
    ("fluid.emax_pa", 9.0e8, 3.6e9),
    ("friction.fc_n", 37.4, 149.6),
    ("friction.fs_n", 1460.0, 5842.0),
    ("friction.kv_n_s_per_m", 43.87, 175.5),
    ("friction.sigma0_n_per_m", 760.5, 3042.0),
    ("friction.sigma1_n_s_per_m", 424.2, 1697.0),
    ("friction.vs_mps", 0.0812, 0.3248),
    ("leakage.l1_m3_per_s_pa", 2.595e-14, 4.152e-13),
    ("leakage.l2_m3_per_s_pa", 2.121e-13, 3.394e-12),
    ("leakage.li_m3_per_s_pa", 2.975e-13, 4.76e-12),
    ("valve.cs_m3_per_s_v_sqrt_pa", 1.51e-08, 6.042e-08),
    ("valve.gain", 0.4954, 1.981),
    ("valve.wn_rad_s", 240.6, 962.6),
    ("valve.zeta", 0.2794, 1.118),
];

impl Default for PriorRanges {
    fn default() -> Self {
        Self(
            DEFAULT_RANGES
                .iter()
                .map(|&(k, lo, hi)| (k.to_owned(), [lo, hi]))
                .collect(),
        )
    }
}

impl PriorRanges {
    /// The identified keys in order (the order of `identify --list-params`).
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.0.keys().map(String::as_str)
    }
}

impl Validate for PriorRanges {
    fn validate(&self) -> Result<(), Invalid> {
        let probe = HydraulicParams::default();
        for (k, [lo, hi]) in &self.0 {
            if probe.get(k).is_none() {
                return Err(Invalid::new(
                    k.as_str(),
                    "is not a parameter of the plant file",
                ));
            }
            if !(lo.is_finite() && hi.is_finite() && *lo > 0.0 && lo < hi) {
                return Err(Invalid::new(
                    k.as_str(),
                    format!("range must be [low, high] with 0 < low < high, got [{lo}, {hi}]"),
                ));
            }
        }
        Ok(())
    }
}

/// The shipped parameter file (`deploy/config/plant.toml`), which lists every default.
pub const DEFAULT_PLANT_TOML: &str = include_str!("../../../deploy/config/plant.toml");

impl Validate for HydraulicParams {
    fn validate(&self) -> Result<(), Invalid> {
        let c = &self.cylinder;
        (|| {
            positive("a1_m2", c.a1_m2)?;
            positive("a2_m2", c.a2_m2)?;
            positive("stroke_m", c.stroke_m)?;
            positive("mass_kg", c.mass_kg)?;
            positive("v01_m3", c.v01_m3)?;
            positive("v02_m3", c.v02_m3)
        })()
        .map_err(|e| e.prefixed("cylinder"))?;

        let s = &self.supply;
        (|| {
            positive("ps_pa", s.ps_pa)?;
            non_negative("pt_pa", s.pt_pa)?;
            positive("p_relief_pa", s.p_relief_pa)?;
            if s.pt_pa >= s.ps_pa {
                return Err(Invalid::new("pt_pa", "must be below ps_pa"));
            }
            if s.p_relief_pa < s.ps_pa {
                return Err(Invalid::new("p_relief_pa", "must be at least ps_pa"));
            }
            Ok(())
        })()
        .map_err(|e| e.prefixed("supply"))?;

        let v = &self.valve;
        (|| {
            positive("gain", v.gain)?;
            positive("zeta", v.zeta)?;
            positive("wn_rad_s", v.wn_rad_s)?;
            positive("cs_m3_per_s_v_sqrt_pa", v.cs_m3_per_s_v_sqrt_pa)?;
            positive("u_max_v", v.u_max_v)?;
            positive("dp_tr_pa", v.dp_tr_pa)?;
            non_negative("nominal_flow_m3_s", v.nominal_flow_m3_s)
        })()
        .map_err(|e| e.prefixed("valve"))?;

        let l = &self.leakage;
        (|| {
            non_negative("li_m3_per_s_pa", l.li_m3_per_s_pa)?;
            non_negative("l1_m3_per_s_pa", l.l1_m3_per_s_pa)?;
            non_negative("l2_m3_per_s_pa", l.l2_m3_per_s_pa)?;
            non_negative("l3_m3_per_s_pa", l.l3_m3_per_s_pa)?;
            non_negative("l4_m3_per_s_pa", l.l4_m3_per_s_pa)?;
            finite("us1_v", l.us1_v)?;
            finite("us2_v", l.us2_v)?;
            finite("us3_v", l.us3_v)?;
            finite("us4_v", l.us4_v)
        })()
        .map_err(|e| e.prefixed("leakage"))?;

        let f = &self.fluid;
        (|| {
            positive("a1", f.a1)?;
            positive("a2", f.a2)?;
            positive("emax_pa", f.emax_pa)?;
            positive("pmax_pa", f.pmax_pa)?;
            finite("a3", f.a3)?;
            // β must stay positive over [0, p_relief]: ln(a3) > 0 at p = 0.
            if f.a3 <= 1.0 {
                return Err(Invalid::new(
                    "a3",
                    format!(
                        "must be > 1 so that the bulk modulus is positive at p = 0, got {}",
                        f.a3
                    ),
                ));
            }
            Ok(())
        })()
        .map_err(|e| e.prefixed("fluid"))?;

        let fr = &self.friction;
        (|| {
            non_negative("fc_n", fr.fc_n)?;
            non_negative("fs_n", fr.fs_n)?;
            non_negative("kv_n_s_per_m", fr.kv_n_s_per_m)?;
            positive("vs_mps", fr.vs_mps)?;
            positive("sigma0_n_per_m", fr.sigma0_n_per_m)?;
            non_negative("sigma1_n_s_per_m", fr.sigma1_n_s_per_m)?;
            if fr.fc_n + fr.fs_n <= 0.0 {
                return Err(Invalid::new(
                    "fc_n",
                    "fc_n and fs_n cannot both be 0 (use --no-friction)",
                ));
            }
            Ok(())
        })()
        .map_err(|e| e.prefixed("friction"))?;

        let e = &self.end_stop;
        (|| {
            positive("stiffness_n_per_m", e.stiffness_n_per_m)?;
            non_negative("damping_n_s_per_m", e.damping_n_s_per_m)
        })()
        .map_err(|e| e.prefixed("end_stop"))?;

        self.ranges.validate().map_err(|e| e.prefixed("ranges"))?;
        self.drive.validate().map_err(|e| e.prefixed("drive"))?;
        if self.integrator.substeps == 0 || self.integrator.substeps > 10_000 {
            return Err(Invalid::new(
                "integrator.substeps",
                format!("must be in 1..=10000, got {}", self.integrator.substeps),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::config::parse_toml;

    #[test]
    fn shipped_file_lists_exactly_the_defaults() {
        let p: HydraulicParams = parse_toml(DEFAULT_PLANT_TOML, "plant.toml").unwrap();
        assert_eq!(p, HydraulicParams::default());
    }

    #[test]
    fn partial_file_takes_defaults() {
        let p: HydraulicParams = parse_toml("[cylinder]\nmass_kg = 300.0\n", "x").unwrap();
        assert_eq!(p.cylinder.mass_kg, 300.0);
        assert_eq!(p.supply, SupplyParams::default());
    }

    #[test]
    fn unknown_key_is_refused_with_its_name() {
        let err = parse_toml::<HydraulicParams>("[valve]\nwn = 3.0\n", "x").unwrap_err();
        assert!(err.to_string().contains("wn"), "{err}");
        let err = parse_toml::<HydraulicParams>("[valves]\n", "x").unwrap_err();
        assert!(err.to_string().contains("valves"), "{err}");
    }

    #[test]
    fn non_physical_values_are_refused_with_the_key() {
        for (text, key) in [
            ("[cylinder]\nmass_kg = -1.0\n", "cylinder.mass_kg"),
            ("[cylinder]\na1_m2 = 0.0\n", "cylinder.a1_m2"),
            ("[valve]\nzeta = nan\n", "valve.zeta"),
            ("[supply]\nps_pa = 1e5\npt_pa = 2e5\n", "supply.pt_pa"),
            ("[fluid]\na3 = 0.5\n", "fluid.a3"),
            ("[integrator]\nsubsteps = 0\n", "integrator.substeps"),
            ("[drive]\ndelay_ticks = 9\n", "drive.delay_ticks"),
            ("[drive]\nslew_v_per_s = -1.0\n", "drive.slew_v_per_s"),
            ("[friction]\nvs_mps = inf\n", "friction.vs_mps"),
        ] {
            let err = parse_toml::<HydraulicParams>(text, "x").unwrap_err();
            assert!(
                err.to_string().contains(&format!("`{key}`")),
                "{text}: {err}"
            );
        }
    }
}
