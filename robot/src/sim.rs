//! Offline simulation: a scenario run in simulated time, faster than real time.
//!
//! Closed loop: the PID drives the plant from the measured position. Open loop: a valve
//! input drives `u` directly, for model validation. Each 1 ms tick gives one [`Row`]: the
//! state at `t = k ms` and the valve command applied from there to the next tick.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_common::config::{self, Invalid, Validate};

use crate::control::{Gains, Pid, PidConfig, TICK_S};
use crate::hydraulics::{HydraulicParams, ModelOptions};
use crate::plant::{EmulatedRig, Plant, PlantFault, RigConfig, Scenario};

/// Which plant to drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantKind {
    /// The nominal model with perfect sensors.
    Nominal,
    /// The emulated rig: true parameters, sensor models.
    Emulated,
}

impl std::str::FromStr for PlantKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "nominal" => Ok(PlantKind::Nominal),
            "emulated" => Ok(PlantKind::Emulated),
            other => Err(format!(
                "unknown plant {other:?}: expected nominal or emulated"
            )),
        }
    }
}

/// An open-loop valve input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ValveInput {
    /// `u = from` before `at_s`, `to` after.
    Step {
        /// \[V\]
        from_v: f64,
        /// \[V\]
        to_v: f64,
        /// \[s\]
        at_s: f64,
    },
    /// `u = offset + amp·sin(2π·freq·t)`.
    Sine {
        /// \[V\]
        amp_v: f64,
        /// \[Hz\]
        freq_hz: f64,
        /// \[V\]
        offset_v: f64,
    },
    /// A new uniform random value in [−amp, amp] every `hold_s` (seeded by the run's seed).
    Random {
        /// \[V\]
        amp_v: f64,
        /// \[s\]
        hold_s: f64,
    },
}

/// Why a valve-input spec could not be parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "bad valve input {spec:?}: {reason} (forms: step:to=V,at=S[,from=V] | sine:amp=V,freq=HZ[,offset=V] | random:amp=V,hold=S)"
)]
pub struct ValveInputError {
    spec: String,
    reason: String,
}

impl std::str::FromStr for ValveInput {
    type Err = ValveInputError;
    fn from_str(spec: &str) -> Result<Self, Self::Err> {
        let err = |reason: String| ValveInputError {
            spec: spec.to_owned(),
            reason,
        };
        let (kind, rest) = spec
            .split_once(':')
            .ok_or_else(|| err("missing ':'".into()))?;
        let mut kv = std::collections::BTreeMap::new();
        for part in rest.split(',').filter(|p| !p.trim().is_empty()) {
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| err(format!("{part:?} is not key=value")))?;
            let val: f64 = v
                .trim()
                .parse()
                .map_err(|_| err(format!("{k} = {v:?} is not a number")))?;
            if !val.is_finite() {
                return Err(err(format!("{k} must be finite")));
            }
            kv.insert(k.trim().to_owned(), val);
        }
        let mut take = |k: &str, default: Option<f64>| -> Result<f64, ValveInputError> {
            kv.remove(k)
                .or(default)
                .ok_or_else(|| err(format!("missing {k}=")))
        };
        let input = match kind {
            "step" => ValveInput::Step {
                to_v: take("to", None)?,
                at_s: take("at", Some(0.0))?,
                from_v: take("from", Some(0.0))?,
            },
            "sine" => ValveInput::Sine {
                amp_v: take("amp", None)?,
                freq_hz: take("freq", None)?,
                offset_v: take("offset", Some(0.0))?,
            },
            "random" => ValveInput::Random {
                amp_v: take("amp", None)?,
                hold_s: take("hold", Some(0.05))?,
            },
            other => return Err(err(format!("unknown kind {other:?}"))),
        };
        input
            .validate()
            .map_err(|e| err(format!("{} {}", e.key, e.reason)))?;
        if let Some(k) = kv.keys().next() {
            return Err(err(format!("unknown key {k:?}")));
        }
        Ok(input)
    }
}

impl Validate for ValveInput {
    /// Keys as the spec names them (`to`, `at`, `from`, `amp`, `freq`, `offset`, `hold`).
    fn validate(&self) -> Result<(), Invalid> {
        match *self {
            ValveInput::Step { from_v, to_v, at_s } => {
                config::finite("to", to_v)?;
                config::finite("at", at_s)?;
                config::finite("from", from_v)
            }
            ValveInput::Sine {
                amp_v,
                freq_hz,
                offset_v,
            } => {
                config::finite("amp", amp_v)?;
                config::finite("freq", freq_hz)?;
                config::finite("offset", offset_v)
            }
            ValveInput::Random { amp_v, hold_s } => {
                config::finite("amp", amp_v)?;
                if hold_s.is_nan() || hold_s <= 0.0 {
                    return Err(Invalid::new("hold", "must be > 0"));
                }
                config::finite("hold", hold_s)
            }
        }
    }
}

/// One row of the output: the state at `t_s` and the command applied from `t_s` on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Time \[s\].
    pub t_s: f64,
    /// Reference \[m\] (NaN in open loop).
    pub ref_m: f64,
    /// True piston position \[m\].
    pub x_m: f64,
    /// True piston velocity [m/s].
    pub v_mps: f64,
    /// True chamber 1 pressure \[Pa\].
    pub p1_pa: f64,
    /// True chamber 2 pressure \[Pa\].
    pub p2_pa: f64,
    /// True spool signal \[V\].
    pub us_v: f64,
    /// Valve command applied until the next row \[V\].
    pub u_v: f64,
    /// True friction force \[N\].
    pub friction_n: f64,
    /// True external (contact) force \[N\].
    pub fext_n: f64,
}

impl Row {
    /// The CSV header.
    pub const CSV_HEADER: &'static str =
        "t_s,ref_m,x_m,v_mps,p1_pa,p2_pa,us_v,u_v,friction_n,fext_n";
}

/// Everything a run needs.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// The scenario (reference and disturbances).
    pub scenario: Scenario,
    /// Nominal parameters.
    pub params: HydraulicParams,
    /// How the emulated rig differs from nominal (ignored for the nominal plant).
    pub rig: RigConfig,
    /// Which plant.
    pub plant: PlantKind,
    /// Controller gains (closed loop).
    pub gains: Gains,
    /// Controller settings.
    pub pid: PidConfig,
    /// Open-loop input instead of the controller.
    pub valve_input: Option<ValveInput>,
    /// Friction / leakage switches.
    pub options: ModelOptions,
    /// Run length \[s\] (default: the scenario's).
    pub duration_s: f64,
    /// Seed for sensor noise, random loads and random inputs.
    pub seed: u64,
}

impl SimConfig {
    /// The longest run \[s\].
    pub const MAX_DURATION_S: f64 = 86_400.0;
}

impl Validate for SimConfig {
    fn validate(&self) -> Result<(), Invalid> {
        self.scenario.validate_in("scenario")?;
        self.params.validate_in("params")?;
        self.rig.validate_in("rig")?;
        self.pid.validate_in("pid")?;
        config::finite("gains.k1", self.gains.k1)?;
        config::finite("gains.k2", self.gains.k2)?;
        config::finite("gains.k3", self.gains.k3)?;
        if let Some(input) = &self.valve_input {
            input.validate_in("valve_input")?;
        }
        if !(self.duration_s > 0.0 && self.duration_s <= Self::MAX_DURATION_S) {
            return Err(Invalid::new(
                "duration_s",
                format!(
                    "must be in (0, {}], got {}",
                    Self::MAX_DURATION_S,
                    self.duration_s
                ),
            ));
        }
        Ok(())
    }
}

impl SimConfig {
    /// A closed-loop run of `scenario` on the nominal plant with the default parameters and gains A.
    pub fn new(scenario: Scenario) -> Self {
        Self {
            duration_s: scenario.duration_s,
            scenario,
            params: HydraulicParams::default(),
            rig: RigConfig::default(),
            plant: PlantKind::Nominal,
            gains: Gains::PAPER_A,
            pid: PidConfig::default(),
            valve_input: None,
            options: ModelOptions::default(),
            seed: 0,
        }
    }

    /// Builds the plant this run drives.
    pub fn build_plant(&self) -> EmulatedRig {
        let rig_cfg = match self.plant {
            PlantKind::Nominal => RigConfig::nominal(),
            PlantKind::Emulated => self.rig.clone(),
        };
        EmulatedRig::new(
            &self.params,
            rig_cfg,
            self.options,
            &self.scenario,
            self.seed,
        )
    }
}

/// The one-line result of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// ISE ∫(ref − x)² dt over the run, true position [m²·s] (NaN in open loop).
    pub ise_m2s: f64,
    /// Largest |ref − x| \[m\] (NaN in open loop).
    pub max_abs_e_m: f64,
    /// Final true position \[m\].
    pub final_x_m: f64,
    /// Rows produced.
    pub rows: usize,
    /// The plant fault that ended the run early, if any.
    pub fault: Option<PlantFault>,
}

/// Why a run stopped.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The row sink failed (e.g. a closed pipe or a full disk).
    #[error("writing output: {0}")]
    Output(#[from] std::io::Error),
}

/// Runs `cfg`, calling `sink` with every row, and returns the summary.
pub fn run(
    cfg: &SimConfig,
    mut sink: impl FnMut(&Row) -> std::io::Result<()>,
) -> Result<Summary, SimError> {
    let mut plant = cfg.build_plant();
    let mut pid = Pid::new(cfg.pid);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7661_6c76); // "valv"
    let mut random_u = 0.0;
    let mut random_next_s = 0.0;
    let ticks = (cfg.duration_s / TICK_S).round() as usize;
    let mut ise = 0.0;
    let mut max_e: f64 = 0.0;
    let mut rows = 0;
    let mut fault = None;
    for k in 0..=ticks {
        let t_s = k as f64 * TICK_S;
        let meas = plant.measure();
        let (ref_m, u_v) = match cfg.valve_input {
            Some(input) => {
                let u = match input {
                    ValveInput::Step { from_v, to_v, at_s } => {
                        if t_s < at_s {
                            from_v
                        } else {
                            to_v
                        }
                    }
                    ValveInput::Sine {
                        amp_v,
                        freq_hz,
                        offset_v,
                    } => offset_v + amp_v * (std::f64::consts::TAU * freq_hz * t_s).sin(),
                    ValveInput::Random { amp_v, hold_s } => {
                        if t_s >= random_next_s {
                            random_u = rng.random_range(-amp_v.abs()..=amp_v.abs());
                            random_next_s += hold_s;
                        }
                        random_u
                    }
                };
                (
                    f64::NAN,
                    u.clamp(-cfg.params.valve.u_max_v, cfg.params.valve.u_max_v),
                )
            }
            None => {
                let r = cfg.scenario.reference.at(t_s);
                (r, pid.update(&cfg.gains, r - meas.x_m, TICK_S).u_v)
            }
        };
        let Some(truth) = plant.truth() else {
            break;
        };
        let s = truth.state;
        let row = Row {
            t_s,
            ref_m,
            x_m: s.x_m(),
            v_mps: s.v_mps(),
            p1_pa: s.p1_pa(),
            p2_pa: s.p2_pa(),
            us_v: s.us_v(),
            u_v,
            friction_n: truth.friction_n,
            fext_n: truth.fext_n,
        };
        sink(&row)?;
        rows += 1;
        if k == ticks {
            break;
        }
        if ref_m.is_finite() {
            let e = ref_m - s.x_m();
            ise += e * e * TICK_S;
            max_e = max_e.max(e.abs());
        }
        if let Err(f) = plant.step(u_v, TICK_S) {
            fault = Some(f);
            break;
        }
    }
    let final_x_m = plant.truth().map_or(f64::NAN, |t| t.state.x_m());
    let open = cfg.valve_input.is_some();
    Ok(Summary {
        ise_m2s: if open { f64::NAN } else { ise },
        max_abs_e_m: if open { f64::NAN } else { max_e },
        final_x_m,
        rows,
        fault,
    })
}

/// Writes one row as CSV (shortest round-trip float formatting).
pub fn write_csv_row(w: &mut impl std::io::Write, r: &Row) -> std::io::Result<()> {
    writeln!(
        w,
        "{},{},{},{},{},{},{},{},{},{}",
        r.t_s, r.ref_m, r.x_m, r.v_mps, r.p1_pa, r.p2_pa, r.us_v, r.u_v, r.friction_n, r.fext_n
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_default_run_passes_and_a_bad_value_is_named_by_its_key() {
        let scenario = Scenario::load("sine").unwrap();
        let cfg = SimConfig::new(scenario);
        assert_eq!(cfg.validate(), Ok(()));
        let key = |c: &SimConfig| c.validate().map_err(|e| e.key);
        let mut c = cfg.clone();
        c.duration_s = 0.0;
        assert_eq!(key(&c), Err("duration_s".into()));
        c.duration_s = SimConfig::MAX_DURATION_S + 1.0;
        assert_eq!(key(&c), Err("duration_s".into()));
        let mut c = cfg.clone();
        c.gains.k2 = f64::INFINITY;
        assert_eq!(key(&c), Err("gains.k2".into()));
        let mut c = cfg.clone();
        c.pid.u_max_v = 0.0;
        assert_eq!(key(&c), Err("pid.u_max_v".into()));
        let mut c = cfg.clone();
        c.params.integrator.substeps = 0;
        assert_eq!(key(&c), Err("params.integrator.substeps".into()));
        let mut c = cfg;
        c.valve_input = Some(ValveInput::Random {
            amp_v: 1.0,
            hold_s: 0.0,
        });
        assert_eq!(key(&c), Err("valve_input.hold".into()));
    }

    #[test]
    fn valve_input_specs() {
        assert_eq!(
            "step:to=10,at=0.01".parse::<ValveInput>().unwrap(),
            ValveInput::Step {
                from_v: 0.0,
                to_v: 10.0,
                at_s: 0.01
            }
        );
        assert_eq!(
            "sine:amp=2,freq=5".parse::<ValveInput>().unwrap(),
            ValveInput::Sine {
                amp_v: 2.0,
                freq_hz: 5.0,
                offset_v: 0.0
            }
        );
        for bad in [
            "step",
            "step:at=1",
            "sine:amp=x,freq=1",
            "ramp:to=1",
            "step:to=1,colour=2",
            "random:amp=1,hold=0",
            "step:to=nan",
        ] {
            let e = bad.parse::<ValveInput>().unwrap_err().to_string();
            assert!(e.contains("bad valve input"), "{bad}: {e}");
        }
    }

    #[test]
    fn rows_follow_the_documented_timing() {
        let mut cfg = SimConfig::new(Scenario::load("sine").unwrap());
        cfg.duration_s = 0.01;
        let mut rows = Vec::new();
        let s = run(&cfg, |r| {
            rows.push(*r);
            Ok(())
        })
        .unwrap();
        assert_eq!(s.rows, 11, "t = 0, 1, ..., 10 ms");
        assert_eq!(rows[0].t_s, 0.0);
        assert!((rows[10].t_s - 0.01).abs() < 1e-12);
        assert_eq!(rows[0].x_m, 0.5, "starts at mid-stroke");
        assert_eq!(rows[0].v_mps, 0.0, "at rest");
        let a = crate::hydraulics::HydraulicParams::default().cylinder;
        assert!(
            (rows[0].p1_pa * a.a1_m2 - rows[0].p2_pa * a.a2_m2).abs() < 1e-6,
            "pressures in balance"
        );
    }
}

#[cfg(test)]
mod closed_loop_tests {
    use super::*;
    use crate::plant::scenario::Reference;

    fn ise(cfg: &SimConfig) -> (f64, Vec<Row>) {
        let mut rows = Vec::new();
        let s = run(cfg, |r| {
            rows.push(*r);
            Ok(())
        })
        .unwrap();
        assert!(s.fault.is_none());
        (s.ise_m2s, rows)
    }

    fn sine_around(center_m: f64, amplitude_m: f64, substeps: u32) -> SimConfig {
        let mut sc = Scenario::load("sine").unwrap();
        sc.reference = Reference::Sine {
            center_m,
            amplitude_m,
            freq_hz: 0.5,
        };
        sc.initial.x_m = Some(center_m);
        let mut cfg = SimConfig::new(sc);
        cfg.duration_s = 5.0;
        cfg.params.integrator.substeps = substeps;
        cfg
    }

    /// Halving h changes a 5 s closed-loop trajectory by < 1e-4 (relative ISE), mid-stroke
    /// and within 2 cm of each end stop.
    #[test]
    fn step_halving_converges() {
        for (name, c, a) in [
            ("mid-stroke", 0.5, 0.1),
            ("near x=0", 0.012, 0.008),
            ("near x=L", 0.988, 0.008),
        ] {
            let (i10, rows10) = ise(&sine_around(c, a, 10));
            let (i20, rows20) = ise(&sine_around(c, a, 20));
            let rel = ((i10 - i20) / i20).abs();
            let max_dx = rows10
                .iter()
                .zip(&rows20)
                .map(|(a, b)| (a.x_m - b.x_m).abs())
                .fold(0.0, f64::max);
            eprintln!(
                "{name}: ISE {i10:.6e} vs {i20:.6e}, relative {rel:.2e}, max |dx| {max_dx:.2e} m"
            );
            assert!(rel < 1e-4, "{name}: relative ISE change {rel:e}");
        }
    }

    #[test]
    fn paper_gains_g_beat_gains_a_on_the_sine() {
        let mut cfg = SimConfig::new(Scenario::load("sine").unwrap());
        cfg.gains = Gains::PAPER_A;
        let (ise_a, _) = ise(&cfg);
        cfg.gains = Gains::PAPER_G;
        let (ise_g, _) = ise(&cfg);
        eprintln!(
            "sine 0.1 m 0.5 Hz 20 s: ISE A {ise_a:.5e}, G {ise_g:.5e}, ratio {:.2}",
            ise_a / ise_g
        );
        assert!(ise_g < ise_a);
    }

    /// Squeezing the ball and releasing it trace different force–penetration curves:
    /// squeeze above release at every penetration both visit.
    #[test]
    fn contact_force_shows_hysteresis() {
        let cfg = SimConfig::new(Scenario::load("contact-slow").unwrap());
        let surface = cfg.scenario.contact.unwrap().surface_m;
        let (_, rows) = ise(&cfg);
        let bins = 10;
        let max_pen = rows.iter().map(|r| r.x_m - surface).fold(0.0, f64::max);
        assert!(
            max_pen > 0.02,
            "the scenario must squeeze the ball: {max_pen}"
        );
        let mut squeeze = vec![(0.0, 0usize); bins];
        let mut release = vec![(0.0, 0usize); bins];
        for r in &rows {
            let pen = r.x_m - surface;
            if pen <= 0.05 * max_pen || r.v_mps.abs() < 1e-4 {
                continue;
            }
            let b = ((pen / max_pen) * bins as f64).min(bins as f64 - 1.0) as usize;
            let slot = if r.v_mps > 0.0 {
                &mut squeeze[b]
            } else {
                &mut release[b]
            };
            slot.0 += r.fext_n;
            slot.1 += 1;
        }
        let mut compared = 0;
        for b in 0..bins {
            if squeeze[b].1 > 5 && release[b].1 > 5 {
                let fs = squeeze[b].0 / squeeze[b].1 as f64;
                let fr = release[b].0 / release[b].1 as f64;
                eprintln!("bin {b}: squeeze {fs:.1} N, release {fr:.1} N");
                assert!(fs > fr, "bin {b}: squeeze {fs} <= release {fr}");
                compared += 1;
            }
        }
        assert!(compared >= 5, "only {compared} bins compared");
    }

    #[test]
    fn emulated_rig_differs_from_nominal_and_repeats_with_its_seed() {
        let mut cfg = SimConfig::new(Scenario::load("sine").unwrap());
        cfg.duration_s = 2.0;
        let (nominal, _) = ise(&cfg);
        cfg.plant = PlantKind::Emulated;
        cfg.seed = 5;
        let (emu1, _) = ise(&cfg);
        let (emu2, _) = ise(&cfg);
        cfg.seed = 6;
        let (emu3, _) = ise(&cfg);
        assert_eq!(emu1, emu2);
        assert_ne!(emu1, emu3);
        assert!((emu1 / nominal - 1.0).abs() > 1e-3, "{emu1} vs {nominal}");
    }
}
