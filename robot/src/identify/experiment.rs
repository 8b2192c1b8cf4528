//! The identification experiments (paper §3.1): the valve driven by a rich input about a slow
//! position loop, under different loads and supply pressures, the sensors recorded.
//!
//! The paper's three experiments differ in valve input, mass load and supply pressure; a
//! fourth, with an input none of them uses, is held out for validation. Each runs on a
//! [`Plant`], so the same code drives the emulated rig and a real one.
//!
//! The valve command is `u = kp·(r(t) − x) + e(t)`: the excitation `e` makes the piston
//! move at the speeds and frequencies the model must reproduce, the weak proportional loop
//! (its bandwidth well below the excitation's) keeps it inside the stroke, and its setpoint
//! `r` sweeps once over a good part of the stroke so that the chamber volumes vary. The command is
//! recorded as applied, so identification replays it open loop.

use std::fmt::Write as _;

use super::data::{ExperimentData, Sample};
use crate::hydraulics::{HydraulicParams, ModelOptions, PARAM_KEYS};
use crate::plant::scenario::{Initial, MassDisturbance, Reference, SupplyStep};
use crate::plant::{EmulatedRig, Plant, PlantFault, RigConfig, Scenario};

/// The valve input of an experiment (the excitation `e(t)` added to the position loop).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Excitation {
    /// Steps through `levels_v`, each held `hold_s`, repeated.
    Steps {
        /// The levels \[V\].
        levels_v: &'static [f64],
        /// How long each is held \[s\].
        hold_s: f64,
    },
    /// A Schroeder-phased multisine: `n` sines log-spaced from `f_lo_hz` to `f_hi_hz`, of
    /// equal amplitude, `rms_v` in all.
    Multisine {
        /// Lowest frequency \[Hz\].
        f_lo_hz: f64,
        /// Highest frequency \[Hz\].
        f_hi_hz: f64,
        /// Number of sines.
        n: u32,
        /// RMS of the sum \[V\].
        rms_v: f64,
    },
    /// A maximum-length pseudo-random binary sequence (9-bit LFSR, x⁹ + x⁵ + 1): ±`amplitude_v`,
    /// one bit every `clock_s`, the register seeded from the experiment's seed.
    Prbs {
        /// \[V\]
        amplitude_v: f64,
        /// \[s\]
        clock_s: f64,
    },
    /// A linear chirp from `f0_hz` to `f1_hz` over the experiment.
    Chirp {
        /// \[Hz\]
        f0_hz: f64,
        /// \[Hz\]
        f1_hz: f64,
        /// \[V\]
        amplitude_v: f64,
    },
}

/// One experiment: its input and conditions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExperimentSpec {
    /// Name (the file's stem).
    pub name: &'static str,
    /// What it is, in one line.
    pub description: &'static str,
    /// The valve input.
    pub input: Excitation,
    /// Mass on the slider \[kg\].
    pub load_kg: f64,
    /// Supply pressure as a fraction of the plant file's.
    pub supply_fraction: f64,
    /// Kept out of identification, for validation.
    pub held_out: bool,
}

/// The paper's three identification experiments and the held-out one.
pub const EXPERIMENTS: [ExperimentSpec; 4] = [
    ExperimentSpec {
        name: "steps",
        description: "valve steps of 0.8-3 V held 0.4 s, no load, nominal supply",
        input: Excitation::Steps {
            levels_v: &[1.5, -1.5, 2.5, -2.5, 0.8, -0.8, 3.0, -3.0, 0.0],
            hold_s: 0.4,
        },
        load_kg: 0.0,
        supply_fraction: 1.0,
        held_out: false,
    },
    ExperimentSpec {
        name: "multisine",
        description: "multisine 0.3-25 Hz, 1.2 V rms, 150 kg load, nominal supply",
        input: Excitation::Multisine {
            f_lo_hz: 0.3,
            f_hi_hz: 25.0,
            n: 12,
            rms_v: 1.2,
        },
        load_kg: 150.0,
        supply_fraction: 1.0,
        held_out: false,
    },
    ExperimentSpec {
        name: "prbs",
        description: "PRBS +-1.5 V, 25 ms clock, no load, supply at 60 %",
        input: Excitation::Prbs {
            amplitude_v: 1.5,
            clock_s: 0.025,
        },
        load_kg: 0.0,
        supply_fraction: 0.6,
        held_out: false,
    },
    ExperimentSpec {
        name: "chirp-holdout",
        description: "held out: chirp 0.2-15 Hz, 1.5 V, 75 kg load, supply at 80 %",
        input: Excitation::Chirp {
            f0_hz: 0.2,
            f1_hz: 15.0,
            amplitude_v: 1.5,
        },
        load_kg: 75.0,
        supply_fraction: 0.8,
        held_out: true,
    },
];

/// The experiment named `name`.
pub fn by_name(name: &str) -> Option<&'static ExperimentSpec> {
    EXPERIMENTS.iter().find(|e| e.name == name)
}

/// How every experiment runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExperimentSettings {
    /// Length of each experiment \[s\].
    pub duration_s: f64,
    /// Sampling (and control) period \[s\].
    pub dt_s: f64,
    /// The experiment opens with this long at rest (the loop holding the centre, no
    /// excitation); the replay starts from a line fitted over these samples. 0 by default:
    /// from the null-point balance the pressures creep during a rest in a way a line does not
    /// follow, and the first sample alone gave the better start on the emulated rig.
    pub rest_s: f64,
    /// The emulated rig holds the centre this long, unrecorded, before the experiment \[s\].
    /// 0 by default: the rig then starts standing in its null-point balance (velocity 0,
    /// bristles relaxed), the state the replay's start assumes; after a hold the pressures
    /// still creep and the piston is not quite still, which the replay cannot see.
    pub settle_s: f64,
    /// Centre of the position loop \[m\].
    pub centre_m: f64,
    /// The loop's setpoint sweeps `centre ± sweep_m` once per experiment (a sine), so that
    /// the chambers' volumes vary and the dead volumes separate from the bulk modulus \[m\].
    pub sweep_m: f64,
    /// Gain of the position loop [V/m].
    pub kp_v_per_m: f64,
    /// The experiment stops with an error if the piston gets farther than this from the
    /// centre \[m\].
    pub max_excursion_m: f64,
}

impl Default for ExperimentSettings {
    fn default() -> Self {
        Self {
            duration_s: 5.0,
            dt_s: 1e-3,
            rest_s: 0.0,
            settle_s: 0.0,
            centre_m: 0.5,
            sweep_m: 0.2,
            kp_v_per_m: 30.0,
            max_excursion_m: 0.4,
        }
    }
}

/// Why an experiment stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExperimentError {
    /// The plant faulted.
    #[error("experiment {name}: plant fault at t = {t_s:.3} s: {fault}")]
    Fault {
        /// The experiment.
        name: String,
        /// When.
        t_s: f64,
        /// The fault.
        fault: PlantFault,
    },
    /// The piston left the allowed excursion: the input is too strong for this rig.
    #[error(
        "experiment {name}: the piston reached x = {x_m:.3} m at t = {t_s:.3} s, more than \
         {max_m} m from the centre; the valve was centred"
    )]
    Excursion {
        /// The experiment.
        name: String,
        /// When.
        t_s: f64,
        /// Where.
        x_m: f64,
        /// The limit.
        max_m: f64,
    },
}

impl Excitation {
    /// The excitation at `t_s` \[V\]; `lfsr` is the PRBS register (ignored by the others).
    fn at(&self, t_s: f64, duration_s: f64, lfsr: &mut Lfsr) -> f64 {
        use std::f64::consts::{PI, TAU};
        match *self {
            Excitation::Steps { levels_v, hold_s } => {
                if levels_v.is_empty() {
                    return 0.0;
                }
                let i = (t_s / hold_s) as usize % levels_v.len();
                levels_v[i]
            }
            Excitation::Multisine {
                f_lo_hz,
                f_hi_hz,
                n,
                rms_v,
            } => {
                let n = n.max(1);
                let a = rms_v * (2.0 / f64::from(n)).sqrt();
                (0..n)
                    .map(|k| {
                        let frac = if n > 1 {
                            f64::from(k) / f64::from(n - 1)
                        } else {
                            0.0
                        };
                        let f = f_lo_hz * (f_hi_hz / f_lo_hz).powf(frac);
                        // Schroeder phases keep the crest factor low.
                        let phase = -PI * f64::from(k) * f64::from(k + 1) / f64::from(n);
                        a * (TAU * f * t_s + phase).sin()
                    })
                    .sum()
            }
            Excitation::Prbs {
                amplitude_v,
                clock_s,
            } => {
                let bit = lfsr.bit_at((t_s / clock_s) as u64);
                if bit { amplitude_v } else { -amplitude_v }
            }
            Excitation::Chirp {
                f0_hz,
                f1_hz,
                amplitude_v,
            } => {
                let k = (f1_hz - f0_hz) / duration_s.max(1e-9);
                amplitude_v * (TAU * (f0_hz * t_s + 0.5 * k * t_s * t_s)).sin()
            }
        }
    }
}

/// A 9-bit Fibonacci LFSR (x⁹ + x⁵ + 1, period 511), stepped on demand.
#[derive(Debug, Clone, Copy)]
struct Lfsr {
    state: u16,
    step: u64,
}

impl Lfsr {
    fn new(seed: u64) -> Self {
        // Any non-zero 9-bit state lies on the one maximal cycle.
        let s = (seed % 511) as u16 + 1;
        Self { state: s, step: 0 }
    }

    fn bit_at(&mut self, step: u64) -> bool {
        while self.step < step {
            let fb = ((self.state >> 8) ^ (self.state >> 4)) & 1;
            self.state = ((self.state << 1) | fb) & 0x1ff;
            self.step += 1;
        }
        self.state & 1 == 1
    }
}

/// The emulated rig of `spec`: `rig`'s true parameters about `nominal`, the experiment's
/// supply pressure and load, at rest at the loop's centre.
pub fn emulated_rig(
    spec: &ExperimentSpec,
    settings: &ExperimentSettings,
    nominal: &HydraulicParams,
    rig: &RigConfig,
    seed: u64,
) -> EmulatedRig {
    let scenario = Scenario {
        name: spec.name.to_owned(),
        description: spec.description.to_owned(),
        duration_s: settings.duration_s,
        reference: Reference::Hold {
            pos_m: settings.centre_m,
        },
        initial: Initial {
            x_m: Some(settings.centre_m),
        },
        supply: vec![SupplyStep {
            at_s: 0.0,
            fraction: spec.supply_fraction,
            ramp_s: 0.0,
        }],
        mass: Some(MassDisturbance {
            random_until_s: 0.0,
            random_interval_s: 1.0,
            random_max_kg: 0.0,
            fixed_kg: spec.load_kg,
        }),
        contact: None,
    };
    let mut r = EmulatedRig::new(
        nominal,
        rig.clone(),
        ModelOptions::default(),
        &scenario,
        seed,
    );
    // Start in the balance of the experiment's own supply pressure, as a rig that has stood
    // at this supply does.
    let mut at_supply = r.model().params().clone();
    at_supply.supply.ps_pa *= spec.supply_fraction;
    let rest = crate::hydraulics::HydraulicModel::new(at_supply).rest_state(settings.centre_m);
    r.set_state(rest);
    // Hold the centre, unrecorded, for `settle_s` (0 by default, see there).
    let settle_ticks = (settings.settle_s / settings.dt_s).round() as usize;
    for _ in 0..settle_ticks {
        let m = r.measure();
        let u_v = settings.kp_v_per_m * (settings.centre_m - m.x_m);
        if r.step(u_v, settings.dt_s).is_err() {
            break;
        }
    }
    r
}

/// The header lines of an emulated rig's data: its true parameters at t = 0 and its drifts.
pub fn truth_metadata(rig: &EmulatedRig) -> Vec<(String, String)> {
    let p = rig.model().params();
    let mut out: Vec<(String, String)> = PARAM_KEYS
        .iter()
        .filter_map(|k| Some((format!("true.{k}"), format!("{:e}", p.get(k)?))))
        .collect();
    for (i, d) in rig.config().drift.iter().enumerate() {
        let mut v = format!("{} {} {} {:?}", d.key, d.from_s, d.to_s, d.shape);
        if let Some(to) = d.to {
            let _ = write!(v, " to={to}");
        }
        if let Some(f) = d.factor {
            let _ = write!(v, " factor={f}");
        }
        out.push((format!("drift.{i}"), v));
    }
    out
}

/// Runs `spec` on `plant` and returns what its sensors measured. `pt_pa` is the tank
/// pressure written to the data (a rig without a tank sensor gives its nominal one). On a
/// fault or an excursion the valve is centred (the plant's safe state) before the error
/// returns.
pub fn run(
    spec: &ExperimentSpec,
    settings: &ExperimentSettings,
    plant: &mut dyn Plant,
    pt_pa: f64,
    seed: u64,
) -> Result<ExperimentData, ExperimentError> {
    let n = (settings.duration_s / settings.dt_s).round() as usize;
    let mut d = ExperimentData {
        name: spec.name.to_owned(),
        dt_s: settings.dt_s,
        ..ExperimentData::default()
    };
    for (k, v) in [
        ("experiment", spec.name.to_owned()),
        ("description", spec.description.to_owned()),
        ("dt_s", format!("{}", settings.dt_s)),
        ("seed", seed.to_string()),
        ("load_kg", format!("{}", spec.load_kg)),
        ("supply_fraction", format!("{}", spec.supply_fraction)),
        ("held_out", spec.held_out.to_string()),
        ("kp_v_per_m", format!("{}", settings.kp_v_per_m)),
        ("sweep_m", format!("{}", settings.sweep_m)),
        ("rest_s", format!("{}", settings.rest_s)),
        // The protocol: one supply setting throughout, and the rig standing at rest in its
        // balance when the run starts (see `replay::supply_input` and `initial_state`).
        ("supply", "held".to_owned()),
        ("start", "rest".to_owned()),
    ] {
        d.meta.insert(k.to_owned(), v);
    }
    let mut lfsr = Lfsr::new(seed);
    for k in 0..n {
        let t_s = k as f64 * settings.dt_s;
        let m = plant.measure();
        if (m.x_m - settings.centre_m).abs() > settings.max_excursion_m {
            // Already failing: the safe state's own error adds nothing to the report.
            let _ = plant.safe_state();
            return Err(ExperimentError::Excursion {
                name: spec.name.to_owned(),
                t_s,
                x_m: m.x_m,
                max_m: settings.max_excursion_m,
            });
        }
        // After the rest: the sweep and the excitation, on their own clock.
        let te_s = t_s - settings.rest_s;
        let (sweep_m, excitation_v) = if te_s < 0.0 {
            (0.0, 0.0)
        } else {
            let span_s = (settings.duration_s - settings.rest_s).max(1e-9);
            (
                settings.sweep_m * (std::f64::consts::TAU * te_s / span_s).sin(),
                spec.input.at(te_s, span_s, &mut lfsr),
            )
        };
        let u_v = settings.kp_v_per_m * (settings.centre_m + sweep_m - m.x_m) + excitation_v;
        d.push(Sample {
            t_s,
            u_v,
            ps_pa: m.ps_pa,
            pt_pa,
            load_kg: spec.load_kg,
            x_m: m.x_m,
            p1_pa: m.p1_pa,
            p2_pa: m.p2_pa,
            us_v: m.us_v,
            force_n: m.force_n,
        });
        if let Err(fault) = plant.step(u_v, settings.dt_s) {
            let _ = plant.safe_state();
            return Err(ExperimentError::Fault {
                name: spec.name.to_owned(),
                t_s,
                fault,
            });
        }
    }
    // The experiment is over: the valve is centred, as at the end of any control.
    let _ = plant.safe_state();
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_experiment_stays_in_the_stroke_and_excites_the_valve() {
        let nominal = HydraulicParams::default();
        let settings = ExperimentSettings::default();
        for spec in &EXPERIMENTS {
            let mut rig = emulated_rig(spec, &settings, &nominal, &RigConfig::default(), 3);
            let d = run(spec, &settings, &mut rig, nominal.supply.pt_pa, 3).unwrap();
            assert_eq!(d.len(), 5000, "{}", spec.name);
            let (lo, hi) = d
                .x_m
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                    (a.min(x), b.max(x))
                });
            assert!(hi - lo > 0.02, "{}: moved only {} m", spec.name, hi - lo);
            assert!(lo > 0.15 && hi < 0.85, "{}: {lo}..{hi}", spec.name);
            let us_rms = (d.us_v.iter().map(|u| u * u).sum::<f64>() / d.len() as f64).sqrt();
            assert!(us_rms > 0.3, "{}: spool rms {us_rms}", spec.name);
            assert!(rig.is_safe());
        }
    }

    #[test]
    fn the_prbs_register_has_the_full_period() {
        let mut l = Lfsr::new(5);
        let first: Vec<bool> = (0..511).map(|i| l.bit_at(i)).collect();
        let again: Vec<bool> = (511..1022).map(|i| l.bit_at(i)).collect();
        assert_eq!(first, again);
        let ones = first.iter().filter(|b| **b).count();
        // A maximal-length sequence of 9 bits has 256 ones and 255 zeros.
        assert_eq!(ones, 256);
    }
}
