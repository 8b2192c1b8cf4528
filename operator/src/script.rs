//! Scripted operator intent: where the operator's hand puts the setpoint over time, and when
//! the deadman is pressed. Pure.

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, finite, non_negative};

/// A setpoint script.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Script {
    /// Stay at `pos_m`.
    Hold {
        /// \[m\]
        pos_m: f64,
    },
    /// `center + amplitude·sin(2π·freq·(t − start))` from `start_s` on (`center` before).
    Sine {
        /// \[m\]
        center_m: f64,
        /// \[m\]
        amplitude_m: f64,
        /// \[Hz\]
        freq_hz: f64,
        /// \[s\]
        #[serde(default)]
        start_s: f64,
    },
    /// Piecewise linear through `[t_s, x_m]` points, held after the last one.
    Waypoints {
        /// `[t_s, x_m]`, times increasing.
        points: Vec<[f64; 2]>,
    },
    /// One motion after another: each step's motion rules from its `from_s` until the next
    /// step's (the first step's also before its `from_s`). Times inside each motion are
    /// absolute, like everywhere else.
    Sequence {
        /// The steps, `from_s` not decreasing.
        steps: Vec<Step>,
    },
}

/// One step of a [`Script::Sequence`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Step {
    /// When this step's motion takes over \[s\].
    pub from_s: f64,
    /// The motion.
    pub motion: Script,
}

impl Validate for Script {
    /// Checks that every time and position is finite, waypoint and step times do not
    /// decrease and sine frequencies are ≥ 0; the error names the key (`points[2]`,
    /// `steps[1].motion.freq_hz`).
    fn validate(&self) -> Result<(), Invalid> {
        match self {
            Script::Hold { pos_m } => finite("pos_m", *pos_m),
            Script::Sine {
                center_m,
                amplitude_m,
                freq_hz,
                start_s,
            } => {
                finite("center_m", *center_m)?;
                finite("amplitude_m", *amplitude_m)?;
                finite("start_s", *start_s)?;
                non_negative("freq_hz", *freq_hz)
            }
            Script::Waypoints { points } => {
                for (i, p) in points.iter().enumerate() {
                    finite(&format!("points[{i}]"), p[0])?;
                    finite(&format!("points[{i}]"), p[1])?;
                }
                match points.windows(2).position(|w| w[1][0] < w[0][0]) {
                    Some(i) => Err(Invalid::new(
                        format!("points[{}]", i + 1),
                        format!(
                            "times must not decrease: at {} s after {} s",
                            points[i + 1][0],
                            points[i][0]
                        ),
                    )),
                    None => Ok(()),
                }
            }
            Script::Sequence { steps } => {
                if steps.is_empty() {
                    return Err(Invalid::new("steps", "must not be empty"));
                }
                for (i, st) in steps.iter().enumerate() {
                    st.validate_in(&format!("steps[{i}]"))?;
                }
                match steps.windows(2).position(|w| w[1].from_s < w[0].from_s) {
                    Some(i) => Err(Invalid::new(
                        format!("steps[{}].from_s", i + 1),
                        format!(
                            "must not decrease: from {} s after {} s",
                            steps[i + 1].from_s,
                            steps[i].from_s
                        ),
                    )),
                    None => Ok(()),
                }
            }
        }
    }
}

impl Validate for Step {
    /// Checks that `from_s` is finite and the motion valid; the error names the key
    /// (`from_s`, `motion.freq_hz`).
    fn validate(&self) -> Result<(), Invalid> {
        finite("from_s", self.from_s)?;
        self.motion.validate_in("motion")
    }
}

impl Script {
    /// A built-in script by name: `hold`, `sine`, `contact-slow`, `contact-fast`.
    /// The motion starts at `start_s` (the deadman is pressed before it).
    pub fn builtin(name: &str, start_s: f64) -> Option<Script> {
        let wp = |pts: &[[f64; 2]]| Script::Waypoints {
            points: pts.iter().map(|p| [p[0] + start_s, p[1]]).collect(),
        };
        Some(match name {
            "hold" => Script::Hold { pos_m: 0.5 },
            "sine" => Script::Sine {
                center_m: 0.5,
                amplitude_m: 0.1,
                freq_hz: 0.5,
                start_s,
            },
            // About 5 cm in 5 s into the ball (surface 0.51 m) and 5 s back.
            "contact-slow" => wp(&[[0.0, 0.5], [5.0, 0.55], [10.0, 0.5]]),
            // About 10 cm in 0.5 s and back.
            "contact-fast" => wp(&[[0.0, 0.5], [0.5, 0.6], [1.0, 0.5]]),
            _ => return None,
        })
    }

    /// The names of the built-in scripts.
    pub const BUILTIN: [&'static str; 4] = ["hold", "sine", "contact-slow", "contact-fast"];

    /// Setpoint position and velocity at `t_s`.
    pub fn at(&self, t_s: f64) -> (f64, f64) {
        match self {
            Script::Sequence { steps } => {
                let step = steps
                    .iter()
                    .rev()
                    .find(|s| s.from_s <= t_s)
                    .or_else(|| steps.first());
                step.map_or((0.5, 0.0), |s| s.motion.at(t_s))
            }
            Script::Hold { pos_m } => (*pos_m, 0.0),
            Script::Sine {
                center_m,
                amplitude_m,
                freq_hz,
                start_s,
            } => {
                if t_s < *start_s {
                    return (*center_m, 0.0);
                }
                let w = std::f64::consts::TAU * freq_hz;
                let ph = w * (t_s - start_s);
                (
                    center_m + amplitude_m * ph.sin(),
                    amplitude_m * w * ph.cos(),
                )
            }
            Script::Waypoints { points } => {
                let Some(first) = points.first() else {
                    return (0.5, 0.0);
                };
                if t_s <= first[0] {
                    return (first[1], 0.0);
                }
                for w in points.windows(2) {
                    let (a, b) = (w[0], w[1]);
                    if t_s <= b[0] && b[0] > a[0] {
                        let v = (b[1] - a[1]) / (b[0] - a[0]);
                        return (a[1] + v * (t_s - a[0]), v);
                    }
                }
                (points.last().map_or(first[1], |p| p[1]), 0.0)
            }
        }
    }
}

/// When the scripted operator holds the deadman.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Deadman {
    /// Released until `t_s`, pressed after (a deliberate press: arms the robot).
    PressAt(f64),
    /// Pressed from the start and never released (no release→press edge: never arms).
    HeldThroughout,
    /// Never pressed.
    Never,
}

impl Validate for Deadman {
    /// Checks that a press time is finite and not negative (station time starts at 0); the
    /// key is the press time's in an intent file, `deadman_at_s`.
    fn validate(&self) -> Result<(), Invalid> {
        match self {
            Deadman::PressAt(t) => non_negative("deadman_at_s", *t),
            Deadman::HeldThroughout | Deadman::Never => Ok(()),
        }
    }
}

impl Deadman {
    /// Whether the deadman is pressed at `t_s`.
    pub fn pressed(&self, t_s: f64) -> bool {
        match self {
            Deadman::PressAt(t) => t_s >= *t,
            Deadman::HeldThroughout => true,
            Deadman::Never => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_and_values() {
        for n in Script::BUILTIN {
            assert!(Script::builtin(n, 1.0).is_some());
        }
        assert!(Script::builtin("spiral", 0.0).is_none());
        let s = Script::builtin("sine", 1.0).unwrap();
        assert_eq!(s.at(0.5), (0.5, 0.0));
        let (x, _) = s.at(1.5);
        assert!((x - 0.6).abs() < 1e-12);
        let c = Script::builtin("contact-slow", 1.0).unwrap();
        let (x, v) = c.at(3.5);
        assert!((x - 0.525).abs() < 1e-12 && (v - 0.01).abs() < 1e-12);
        assert_eq!(c.at(20.0), (0.5, 0.0));
        assert!(Deadman::PressAt(1.0).pressed(1.0) && !Deadman::PressAt(1.0).pressed(0.9));
        assert!(!Deadman::Never.pressed(5.0) && Deadman::HeldThroughout.pressed(0.0));
    }
}
