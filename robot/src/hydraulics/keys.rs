//! The plant file's numeric parameters by their dotted names (`valve.wn_rad_s`), so that a rig
//! file can override or drift any of them and identification can treat a chosen set as a
//! vector.

use std::collections::BTreeMap;

use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize};

use super::params::HydraulicParams;

/// Declares [`PARAM_KEYS`] and the accessors from one list, so that they cannot disagree.
macro_rules! param_keys {
    ($($section:ident . $name:ident),* $(,)?) => {
        /// Every numeric key of the plant file that holds a physical parameter, in file
        /// order. `integrator.substeps` (a count, not a property of the plant) is not among
        /// them.
        pub const PARAM_KEYS: &[&str] = &[$(concat!(stringify!($section), ".", stringify!($name))),*];

        impl HydraulicParams {
            /// The parameter named `key` (one of [`PARAM_KEYS`]), or `None` for an unknown key.
            pub fn get(&self, key: &str) -> Option<f64> {
                match key {
                    $(concat!(stringify!($section), ".", stringify!($name)) => Some(self.$section.$name),)*
                    _ => None,
                }
            }

            /// The parameter named `key`, to change it; `None` for an unknown key.
            pub fn get_mut(&mut self, key: &str) -> Option<&mut f64> {
                match key {
                    $(concat!(stringify!($section), ".", stringify!($name)) => Some(&mut self.$section.$name),)*
                    _ => None,
                }
            }
        }
    };
}

param_keys!(
    cylinder.a1_m2,
    cylinder.a2_m2,
    cylinder.stroke_m,
    cylinder.mass_kg,
    cylinder.v01_m3,
    cylinder.v02_m3,
    supply.ps_pa,
    supply.pt_pa,
    supply.p_relief_pa,
    valve.gain,
    valve.zeta,
    valve.wn_rad_s,
    valve.cs_m3_per_s_v_sqrt_pa,
    valve.u_max_v,
    valve.dp_tr_pa,
    valve.nominal_flow_m3_s,
    leakage.li_m3_per_s_pa,
    leakage.l1_m3_per_s_pa,
    leakage.l2_m3_per_s_pa,
    leakage.l3_m3_per_s_pa,
    leakage.l4_m3_per_s_pa,
    leakage.us1_v,
    leakage.us2_v,
    leakage.us3_v,
    leakage.us4_v,
    fluid.a1,
    fluid.a2,
    fluid.a3,
    fluid.emax_pa,
    fluid.pmax_pa,
    friction.fc_n,
    friction.fs_n,
    friction.kv_n_s_per_m,
    friction.vs_mps,
    friction.sigma0_n_per_m,
    friction.sigma1_n_s_per_m,
    end_stop.stiffness_n_per_m,
    end_stop.damping_n_s_per_m,
);

/// Values by dotted parameter key, as a rig file writes them: either flat
/// (`"friction.fc_n" = 80.0`, or TOML's dotted `friction.fc_n = 80.0`) or as sub-tables
/// (`[parameters.friction]` then `fc_n = 80.0`). Keys are checked against [`PARAM_KEYS`] by
/// the owner's validation, which names the key.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct ParamTable(pub BTreeMap<String, f64>);

impl ParamTable {
    /// Whether no key is set.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The first key that is not a parameter of the plant file.
    pub fn unknown_key(&self) -> Option<&str> {
        let probe = HydraulicParams::default();
        self.0
            .keys()
            .find(|k| probe.get(k).is_none())
            .map(String::as_str)
    }
}

impl<'de> Deserialize<'de> for ParamTable {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let raw = toml::Table::deserialize(d)?;
        let mut out = BTreeMap::new();
        flatten("", &raw, &mut out).map_err(D::Error::custom)?;
        Ok(Self(out))
    }
}

fn flatten(prefix: &str, t: &toml::Table, out: &mut BTreeMap<String, f64>) -> Result<(), String> {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Float(x) => {
                out.insert(key, *x);
            }
            // A whole number is a number too (`mass_kg = 250`).
            toml::Value::Integer(i) => {
                out.insert(key, *i as f64);
            }
            toml::Value::Table(sub) => flatten(&key, sub, out)?,
            other => {
                return Err(format!(
                    "`{key}`: expected a number, got {}",
                    other.type_str()
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flatten_numbers(prefix: &str, v: &toml::Value, out: &mut Vec<String>) {
        if let toml::Value::Table(t) = v {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten_numbers(&key, v, out);
            }
        } else if let toml::Value::Float(_) = v {
            out.push(prefix.to_owned());
        }
    }

    #[test]
    fn the_keys_are_every_number_of_the_plant_file() {
        let p = HydraulicParams::default();
        let v = toml::Value::try_from(&p).unwrap();
        let mut found = Vec::new();
        flatten_numbers("", &v, &mut found);
        // The prior ranges and the command path (`[drive]`: the controller's delay and the
        // amplifier, which a rig file sets in its own `[drive]`) are not model parameters.
        found.retain(|k| !k.starts_with("ranges.") && !k.starts_with("drive."));
        let mut keys: Vec<String> = PARAM_KEYS.iter().map(|k| (*k).to_owned()).collect();
        keys.sort();
        found.sort();
        assert_eq!(keys, found);
        for k in PARAM_KEYS {
            let mut q = p.clone();
            *q.get_mut(k).unwrap() = 12.5;
            assert_eq!(q.get(k), Some(12.5), "{k}");
            assert_ne!(q, p, "{k}");
        }
        assert_eq!(p.get("valve"), None);
        assert_eq!(p.get("integrator.substeps"), None);
    }
}
