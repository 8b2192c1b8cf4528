//! Scenarios: a reference (or an operator script) plus scheduled disturbances, from TOML.
//!
//! The paper's tests 5.1–5.4 ship as named scenarios (see [`BUILTIN`]); any other TOML
//! file of the same form can be given by path.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use teleop_common::config::{
    self, ConfigError, Invalid, Validate, finite, in_range, non_negative, positive,
};

use teleop_common::schema::{Disturbance, DisturbanceKind};

use super::contact::ContactParams;

/// A scenario: what the reference does, what disturbs the rig, for how long.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name (`sine`, `pressure-drop`, ...).
    pub name: String,
    /// One line saying what it is.
    #[serde(default)]
    pub description: String,
    /// Length of the run \[s\].
    pub duration_s: f64,
    /// The position reference.
    pub reference: Reference,
    /// Initial conditions (default: at rest at mid-stroke, pressures balanced).
    #[serde(default)]
    pub initial: Initial,
    /// Supply-pressure changes, in time order.
    #[serde(default)]
    pub supply: Vec<SupplyStep>,
    /// Mass disturbance, if any.
    #[serde(default)]
    pub mass: Option<MassDisturbance>,
    /// Contact with a test ball, if any.
    #[serde(default)]
    pub contact: Option<ContactParams>,
}

/// Initial conditions.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Initial {
    /// Initial piston position \[m\]; mid-stroke when absent.
    pub x_m: Option<f64>,
}

/// A change of supply pressure: from `at_s` the supply moves linearly, over `ramp_s`,
/// to `fraction` of the nominal `ps`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupplyStep {
    /// Start of the change \[s\].
    pub at_s: f64,
    /// Target, as a fraction of the nominal supply pressure [-].
    pub fraction: f64,
    /// Duration of the change \[s\].
    #[serde(default)]
    pub ramp_s: f64,
}

/// Random load changes until `random_until_s`, then a fixed load (paper 5.3: a lab
/// technician standing on the slider).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MassDisturbance {
    /// Until when the load changes randomly \[s\].
    pub random_until_s: f64,
    /// Interval between random changes \[s\].
    pub random_interval_s: f64,
    /// Each random load is uniform in [0, random_max_kg] \[kg\].
    pub random_max_kg: f64,
    /// The load from `random_until_s` on \[kg\].
    pub fixed_kg: f64,
}

/// The position reference, `kind = "..."` in TOML.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Reference {
    /// Constant position.
    Hold {
        /// \[m\]
        pos_m: f64,
    },
    /// A step from `from_m` to `to_m` at `at_s`.
    Step {
        /// \[m\]
        from_m: f64,
        /// \[m\]
        to_m: f64,
        /// \[s\]
        at_s: f64,
    },
    /// `center + amplitude·sin(2π·freq·t)`.
    Sine {
        /// \[m\]
        center_m: f64,
        /// \[m\]
        amplitude_m: f64,
        /// \[Hz\]
        freq_hz: f64,
    },
    /// Pulses of `height_m` above `base_m`, `width_s` long, every `period_s`, from `start_s`.
    Pulse {
        /// \[m\]
        base_m: f64,
        /// \[m\]
        height_m: f64,
        /// \[s\]
        period_s: f64,
        /// \[s\]
        width_s: f64,
        /// \[s\]
        #[serde(default)]
        start_s: f64,
    },
    /// A triangle: from `base_m` up by `height_m` over `rise_s`, back over `rise_s`, repeated.
    Ramp {
        /// \[m\]
        base_m: f64,
        /// \[m\]
        height_m: f64,
        /// \[s\]
        rise_s: f64,
    },
    /// Piecewise linear through `points = [[t_s, x_m], ...]`, held after the last point.
    Waypoints {
        /// `[t_s, x_m]` pairs, times strictly increasing.
        points: Vec<[f64; 2]>,
    },
}

impl Reference {
    /// When the reference first moves, if it does before `duration_s` \[s\].
    pub fn motion_start_s(&self, duration_s: f64) -> Option<f64> {
        let t = match self {
            Reference::Hold { .. } => None,
            Reference::Step { from_m, to_m, at_s } => (from_m != to_m).then_some(*at_s),
            Reference::Sine {
                amplitude_m,
                freq_hz,
                ..
            } => (*amplitude_m != 0.0 && *freq_hz > 0.0).then_some(0.0),
            Reference::Pulse {
                height_m, start_s, ..
            } => (*height_m != 0.0).then_some(*start_s),
            Reference::Ramp { height_m, .. } => (*height_m != 0.0).then_some(0.0),
            Reference::Waypoints { points } => points
                .windows(2)
                .find(|w| w[0][1] != w[1][1])
                .map(|w| w[0][0]),
        }?;
        (t < duration_s).then_some(t.max(0.0))
    }

    /// The reference's period, if it repeats \[s\].
    pub fn period_s(&self) -> Option<f64> {
        match self {
            Reference::Sine { freq_hz, .. } if *freq_hz > 0.0 => Some(1.0 / freq_hz),
            Reference::Pulse { period_s, .. } => Some(*period_s),
            Reference::Ramp { rise_s, .. } => Some(2.0 * rise_s),
            _ => None,
        }
    }

    /// The reference position at `t_s` \[m\].
    pub fn at(&self, t_s: f64) -> f64 {
        match self {
            Reference::Hold { pos_m } => *pos_m,
            Reference::Step { from_m, to_m, at_s } => {
                if t_s < *at_s {
                    *from_m
                } else {
                    *to_m
                }
            }
            Reference::Sine {
                center_m,
                amplitude_m,
                freq_hz,
            } => center_m + amplitude_m * (std::f64::consts::TAU * freq_hz * t_s).sin(),
            Reference::Pulse {
                base_m,
                height_m,
                period_s,
                width_s,
                start_s,
            } => {
                if t_s < *start_s {
                    return *base_m;
                }
                let phase = (t_s - start_s).rem_euclid(*period_s);
                if phase < *width_s {
                    base_m + height_m
                } else {
                    *base_m
                }
            }
            Reference::Ramp {
                base_m,
                height_m,
                rise_s,
            } => {
                let phase = t_s.max(0.0).rem_euclid(2.0 * rise_s);
                let frac = if phase < *rise_s {
                    phase / rise_s
                } else {
                    2.0 - phase / rise_s
                };
                base_m + height_m * frac
            }
            Reference::Waypoints { points } => {
                let Some(first) = points.first() else {
                    return 0.0;
                };
                if t_s <= first[0] {
                    return first[1];
                }
                for w in points.windows(2) {
                    let (a, b) = (w[0], w[1]);
                    if t_s <= b[0] {
                        return a[1] + (b[1] - a[1]) * (t_s - a[0]) / (b[0] - a[0]);
                    }
                }
                points.last().map_or(first[1], |p| p[1])
            }
        }
    }

    /// Every position this reference can take, for the stroke check.
    fn extremes(&self) -> (f64, f64) {
        match self {
            Reference::Hold { pos_m } => (*pos_m, *pos_m),
            Reference::Step { from_m, to_m, .. } => (from_m.min(*to_m), from_m.max(*to_m)),
            Reference::Sine {
                center_m,
                amplitude_m,
                ..
            } => (center_m - amplitude_m.abs(), center_m + amplitude_m.abs()),
            Reference::Pulse {
                base_m, height_m, ..
            }
            | Reference::Ramp {
                base_m, height_m, ..
            } => (base_m.min(base_m + height_m), base_m.max(base_m + height_m)),
            Reference::Waypoints { points } => points
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                    (lo.min(p[1]), hi.max(p[1]))
                }),
        }
    }

    fn validate(&self) -> Result<(), Invalid> {
        match self {
            Reference::Hold { pos_m } => finite("pos_m", *pos_m),
            Reference::Step { from_m, to_m, at_s } => {
                finite("from_m", *from_m)?;
                finite("to_m", *to_m)?;
                non_negative("at_s", *at_s)
            }
            Reference::Sine {
                center_m,
                amplitude_m,
                freq_hz,
            } => {
                finite("center_m", *center_m)?;
                finite("amplitude_m", *amplitude_m)?;
                in_range("freq_hz", *freq_hz, 0.0, 50.0)
            }
            Reference::Pulse {
                base_m,
                height_m,
                period_s,
                width_s,
                start_s,
            } => {
                finite("base_m", *base_m)?;
                finite("height_m", *height_m)?;
                positive("period_s", *period_s)?;
                in_range("width_s", *width_s, 0.0, *period_s)?;
                non_negative("start_s", *start_s)
            }
            Reference::Ramp {
                base_m,
                height_m,
                rise_s,
            } => {
                finite("base_m", *base_m)?;
                finite("height_m", *height_m)?;
                positive("rise_s", *rise_s)
            }
            Reference::Waypoints { points } => {
                if points.is_empty() {
                    return Err(Invalid::new("points", "needs at least one [t_s, x_m] pair"));
                }
                for (i, p) in points.iter().enumerate() {
                    finite(&format!("points[{i}].t_s"), p[0])?;
                    finite(&format!("points[{i}].x_m"), p[1])?;
                }
                for (i, w) in points.windows(2).enumerate() {
                    if w[1][0] <= w[0][0] {
                        return Err(Invalid::new(
                            format!("points[{}].t_s", i + 1),
                            "times must increase strictly",
                        ));
                    }
                }
                Ok(())
            }
        }
    }
}

impl Validate for Scenario {
    fn validate(&self) -> Result<(), Invalid> {
        if self.name.trim().is_empty() {
            return Err(Invalid::new("name", "must not be empty"));
        }
        in_range("duration_s", self.duration_s, 1e-3, 86_400.0)?;
        self.reference
            .validate()
            .map_err(|e| e.prefixed("reference"))?;
        if let Some(x) = self.initial.x_m {
            finite("initial.x_m", x)?;
        }
        let mut last_s = f64::NEG_INFINITY;
        for (i, s) in self.supply.iter().enumerate() {
            let key = format!("supply[{i}]");
            (|| {
                non_negative("at_s", s.at_s)?;
                in_range("fraction", s.fraction, 0.05, 1.5)?;
                non_negative("ramp_s", s.ramp_s)
            })()
            .map_err(|e| e.prefixed(&key))?;
            if s.at_s < last_s {
                return Err(Invalid::new(
                    format!("{key}.at_s"),
                    "supply steps must be in time order",
                ));
            }
            last_s = s.at_s + s.ramp_s;
        }
        if let Some(m) = &self.mass {
            (|| {
                non_negative("random_until_s", m.random_until_s)?;
                positive("random_interval_s", m.random_interval_s)?;
                non_negative("random_max_kg", m.random_max_kg)?;
                non_negative("fixed_kg", m.fixed_kg)
            })()
            .map_err(|e| e.prefixed("mass"))?;
        }
        if let Some(c) = &self.contact {
            c.validate().map_err(|e| e.prefixed("contact"))?;
        }
        Ok(())
    }
}

/// Why a scenario could not be had.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Neither a built-in name nor a readable file.
    #[error("no scenario named {0:?} (see `teleop-robot scenarios`) and no such file")]
    Unknown(String),
    /// A file or built-in that does not parse or validate.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A position outside the stroke.
    #[error("scenario {name}: {what} = {value_m} m lies outside the stroke [0, {stroke_m}] m")]
    OutsideStroke {
        /// Scenario name.
        name: String,
        /// Which value.
        what: &'static str,
        /// The value.
        value_m: f64,
        /// The stroke.
        stroke_m: f64,
    },
}

/// The named scenarios shipped with the binary: (name, TOML text).
pub const BUILTIN: &[(&str, &str)] = &[
    ("sine", include_str!("../../scenarios/sine.toml")),
    ("pulse", include_str!("../../scenarios/pulse.toml")),
    ("ramp", include_str!("../../scenarios/ramp.toml")),
    (
        "pressure-drop",
        include_str!("../../scenarios/pressure-drop.toml"),
    ),
    ("mass", include_str!("../../scenarios/mass.toml")),
    (
        "contact-slow",
        include_str!("../../scenarios/contact-slow.toml"),
    ),
    (
        "contact-fast",
        include_str!("../../scenarios/contact-fast.toml"),
    ),
];

impl Scenario {
    /// A built-in scenario by name, or else a TOML file by path.
    pub fn load(name_or_path: &str) -> Result<Scenario, ScenarioError> {
        if let Some((name, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
            return Ok(config::parse_toml(
                text,
                &format!("built-in scenario {name}"),
            )?);
        }
        let path = Path::new(name_or_path);
        if path.is_file() {
            return Ok(config::load_toml(path)?);
        }
        Err(ScenarioError::Unknown(name_or_path.to_owned()))
    }

    /// All built-in scenarios, parsed.
    pub fn builtins() -> Result<Vec<Scenario>, ScenarioError> {
        BUILTIN.iter().map(|(n, _)| Scenario::load(n)).collect()
    }

    /// Checks every position against the stroke `[0, stroke_m]`.
    pub fn check_stroke(&self, stroke_m: f64) -> Result<(), ScenarioError> {
        let (lo, hi) = self.reference.extremes();
        let mut checks = vec![("reference minimum", lo), ("reference maximum", hi)];
        if let Some(x) = self.initial.x_m {
            checks.push(("initial.x_m", x));
        }
        for (what, v) in checks {
            if !(0.0..=stroke_m).contains(&v) {
                return Err(ScenarioError::OutsideStroke {
                    name: self.name.clone(),
                    what,
                    value_m: v,
                    stroke_m,
                });
            }
        }
        Ok(())
    }

    /// Supply pressure at `t_s` as a fraction of nominal [-].
    pub fn supply_fraction(&self, t_s: f64) -> f64 {
        supply_fraction(&self.supply, t_s)
    }

    /// The supply and load changes the rig applies, in time order (changes at the same time
    /// in the order supply, load). The start of motion is the reference's: see
    /// [`Reference::motion_start_s`].
    pub fn disturbances(&self) -> Vec<Disturbance> {
        let mut out: Vec<Disturbance> = self
            .supply
            .iter()
            .map(|s| Disturbance {
                at_s: s.at_s,
                kind: DisturbanceKind::Supply,
                label: if s.ramp_s > 0.0 {
                    format!("supply to {:.0} % over {} s", 100.0 * s.fraction, s.ramp_s)
                } else {
                    format!("supply to {:.0} %", 100.0 * s.fraction)
                },
            })
            .collect();
        if let Some(m) = self.mass {
            if m.random_until_s > 0.0 {
                out.push(Disturbance {
                    at_s: 0.0,
                    kind: DisturbanceKind::Load,
                    label: format!(
                        "random load up to {} kg every {} s",
                        m.random_max_kg, m.random_interval_s
                    ),
                });
            }
            out.push(Disturbance {
                at_s: m.random_until_s,
                kind: DisturbanceKind::Load,
                label: format!("load fixed at {} kg", m.fixed_kg),
            });
        }
        // Stable: equal times keep supply before load.
        out.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        out
    }

    /// Every disturbance of an offline run: the start of the reference's motion (if it
    /// moves within the run) and [`Scenario::disturbances`], in time order.
    pub fn all_disturbances(&self) -> Vec<Disturbance> {
        let mut out = Vec::new();
        if let Some(t) = self.reference.motion_start_s(self.duration_s) {
            out.push(Disturbance {
                at_s: t,
                kind: DisturbanceKind::MotionStart,
                label: "start of motion".into(),
            });
        }
        out.extend(self.disturbances());
        out.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        out
    }

    /// The load-mass schedule drawn with `seed`: piecewise constant.
    pub fn mass_schedule(&self, seed: u64) -> MassSchedule {
        let Some(m) = self.mass else {
            return MassSchedule {
                steps: Vec::new(),
                after_kg: 0.0,
                until_s: 0.0,
                interval_s: 1.0,
            };
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6d61_7373); // "mass"
        let n = (m.random_until_s / m.random_interval_s).ceil() as usize;
        let steps = (0..n)
            .map(|_| rng.random_range(0.0..=m.random_max_kg))
            .collect();
        MassSchedule {
            steps,
            after_kg: m.fixed_kg,
            until_s: m.random_until_s,
            interval_s: m.random_interval_s,
        }
    }
}

/// Supply pressure at `t_s` as a fraction of nominal, for steps in time order [-].
pub fn supply_fraction(steps: &[SupplyStep], t_s: f64) -> f64 {
    let mut frac = 1.0;
    for s in steps {
        if t_s < s.at_s {
            break;
        }
        frac = if s.ramp_s > 0.0 && t_s < s.at_s + s.ramp_s {
            frac + (s.fraction - frac) * (t_s - s.at_s) / s.ramp_s
        } else {
            s.fraction
        };
    }
    frac
}

/// A drawn load-mass schedule.
#[derive(Debug, Clone, PartialEq)]
pub struct MassSchedule {
    steps: Vec<f64>,
    after_kg: f64,
    until_s: f64,
    interval_s: f64,
}

impl MassSchedule {
    /// The load at `t_s` \[kg\].
    pub fn at(&self, t_s: f64) -> f64 {
        if self.steps.is_empty() {
            return self.after_kg;
        }
        if t_s >= self.until_s {
            return self.after_kg;
        }
        let i = (t_s.max(0.0) / self.interval_s) as usize;
        self.steps.get(i).copied().unwrap_or(self.after_kg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_builtins_parse_and_fit_the_stroke() {
        let all = Scenario::builtins().unwrap();
        assert_eq!(all.len(), BUILTIN.len());
        for (s, (name, _)) in all.iter().zip(BUILTIN) {
            assert_eq!(&s.name, name);
            s.check_stroke(1.0).unwrap();
            assert!(!s.description.is_empty(), "{name} has no description");
        }
    }

    #[test]
    fn references() {
        let sine = Reference::Sine {
            center_m: 0.5,
            amplitude_m: 0.1,
            freq_hz: 0.5,
        };
        assert!((sine.at(0.5) - 0.6).abs() < 1e-12);
        let pulse = Reference::Pulse {
            base_m: 0.5,
            height_m: 0.1,
            period_s: 4.0,
            width_s: 2.0,
            start_s: 1.0,
        };
        assert_eq!(pulse.at(0.5), 0.5);
        assert_eq!(pulse.at(1.5), 0.6);
        assert_eq!(pulse.at(3.5), 0.5);
        assert_eq!(pulse.at(5.1), 0.6);
        let ramp = Reference::Ramp {
            base_m: 0.4,
            height_m: 0.2,
            rise_s: 5.0,
        };
        assert!((ramp.at(2.5) - 0.5).abs() < 1e-12);
        assert!((ramp.at(7.5) - 0.5).abs() < 1e-12);
        assert!((ramp.at(10.0) - 0.4).abs() < 1e-12);
        let wp = Reference::Waypoints {
            points: vec![[0.0, 0.5], [1.0, 0.6], [3.0, 0.4]],
        };
        assert!((wp.at(0.5) - 0.55).abs() < 1e-12);
        assert!((wp.at(2.0) - 0.5).abs() < 1e-12);
        assert!((wp.at(9.0) - 0.4).abs() < 1e-12);
    }

    #[test]
    fn supply_and_mass_schedules() {
        let s = Scenario::load("pressure-drop").unwrap();
        assert_eq!(s.supply_fraction(0.0), 1.0);
        assert!((s.supply_fraction(100.0) - 0.5).abs() < 1e-12);
        let m = Scenario::load("mass").unwrap();
        let sched = m.mass_schedule(3);
        let fixed = m.mass.unwrap().fixed_kg;
        assert_eq!(sched.at(25.0), fixed);
        let early: Vec<f64> = (0..40).map(|i| sched.at(i as f64 * 0.5)).collect();
        assert!(early.iter().any(|&v| v != early[0]), "random until 20 s");
        assert_eq!(sched, m.mass_schedule(3), "seeded");
    }

    #[test]
    fn bad_scenarios_are_refused_with_the_key() {
        let cases = [
            (
                "name='x'\nduration_s=1\n[reference]\nkind='sine'\ncenter_m=0.5\namplitude_m=0.1\nfreq_hz=0.5\ncolour=3\n",
                "colour",
            ),
            (
                "name='x'\nduration_s=-1\n[reference]\nkind='hold'\npos_m=0.5\n",
                "duration_s",
            ),
            (
                "name='x'\nduration_s=1\n[reference]\nkind='waypoints'\npoints=[[0,0.5],[0,0.6]]\n",
                "reference.points[1].t_s",
            ),
            (
                "name='x'\nduration_s=1\n[reference]\nkind='spiral'\n",
                "spiral",
            ),
            (
                "name='x'\nduration_s=1\n[reference]\nkind='hold'\npos_m=0.5\n[[supply]]\nat_s=1\nfraction=0\n",
                "supply[0].fraction",
            ),
        ];
        for (text, key) in cases {
            let err = config::parse_toml::<Scenario>(text, "t")
                .unwrap_err()
                .to_string();
            assert!(err.contains(key), "{key}: {err}");
        }
        let s: Scenario = config::parse_toml(
            "name='x'\nduration_s=1\n[reference]\nkind='hold'\npos_m=1.5\n",
            "t",
        )
        .unwrap();
        assert!(matches!(
            s.check_stroke(1.0),
            Err(ScenarioError::OutsideStroke { .. })
        ));
        assert!(matches!(
            Scenario::load("no-such"),
            Err(ScenarioError::Unknown(_))
        ));
    }

    #[test]
    fn the_builtins_name_their_disturbances_in_time_order() {
        let at = |name: &str| -> Vec<(f64, DisturbanceKind)> {
            Scenario::load(name)
                .unwrap()
                .all_disturbances()
                .iter()
                .map(|d| (d.at_s, d.kind))
                .collect()
        };
        use DisturbanceKind::*;
        assert_eq!(at("sine"), vec![(0.0, MotionStart)]);
        assert_eq!(at("pressure-drop"), vec![(0.0, MotionStart), (2.0, Supply)]);
        assert_eq!(
            at("mass"),
            vec![(0.0, MotionStart), (0.0, Supply), (0.0, Load), (20.0, Load)]
        );
        let drop = Scenario::load("pressure-drop").unwrap().disturbances();
        assert_eq!(drop[0].label, "supply to 50 % over 0.5 s");
        let waypoints = Reference::Waypoints {
            points: vec![[0.0, 0.5], [1.5, 0.5], [6.5, 0.55]],
        };
        assert_eq!(waypoints.motion_start_s(60.0), Some(1.5));
        assert_eq!(waypoints.motion_start_s(1.0), None);
        assert_eq!(Reference::Hold { pos_m: 0.5 }.motion_start_s(9.0), None);
        let ramp = Scenario::load("mass").unwrap().reference;
        assert_eq!(ramp.period_s(), Some(10.0));
    }
}
