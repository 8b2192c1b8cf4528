//! The scripted hand's intent: where the operator wants the stylus over time, when the
//! buttons are held, and the patient operator who presses the deadman again.

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, positive};

use crate::device::{BUTTON_1, BUTTON_2};
use crate::script::{Deadman, Script};

/// Where the operator wants the stylus over time, and when the buttons are held.
///
/// `motion` positions are metres on the mapped device axis
/// ([`SimConfig::axis`](super::SimConfig::axis)) from the device centre. In serde (and
/// [`Intent::from_toml`]) an intent reads and writes as [`Intent::EXAMPLE_TOML`] shows; it is
/// validated on reading.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "IntentFile", into = "IntentFile")]
pub struct Intent {
    /// The hand's motion on the mapped axis [m from the device centre].
    pub motion: Script,
    /// When the stylus button ([`BUTTON_1`], the deadman) is pressed.
    pub deadman: Deadman,
    /// `[from_s, to_s]` intervals during which the clutch button ([`BUTTON_2`]) is held
    /// (`from_s ≤ t < to_s`).
    pub clutch: Vec<[f64; 2]>,
    /// A patient operator (with [`Deadman::PressAt`] only): when the robot has not armed
    /// `rearm_retry_s` after the press, release the deadman for [`RETRY_RELEASE_S`] and press
    /// again, at most [`MAX_RETRIES`] times, and only until the robot is first seen armed
    /// (see [`HapticDevice::observe_robot`](crate::device::HapticDevice::observe_robot)).
    /// The robot counts a press only after its link has been healthy for a while, so a press
    /// made during a start-up hiccup of the link is dropped; an operator watching the display
    /// would press again. `None`: press once.
    pub rearm_retry_s: Option<f64>,
}

/// How long the patient operator of [`Intent::rearm_retry_s`] releases the deadman before
/// pressing it again \[s\] (longer than a command period, shorter than the robot's 500 ms
/// healthy period so that a retry never waits for it twice).
pub const RETRY_RELEASE_S: f64 = 0.3;

/// Most re-presses of [`Intent::rearm_retry_s`].
pub const MAX_RETRIES: u32 = 10;

/// Re-arm retry in built-in intents \[s\].
pub const BUILTIN_RETRY_S: f64 = 1.5;

/// The deadman modes without a time, as written in an intent file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
enum DeadmanMode {
    HeldThroughout,
    Never,
}

/// An intent as written in a file (see [`Intent::EXAMPLE_TOML`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct IntentFile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    deadman_at_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    deadman: Option<DeadmanMode>,
    #[serde(default)]
    clutch: Vec<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    rearm_retry_s: Option<f64>,
    motion: Script,
}

impl TryFrom<IntentFile> for Intent {
    type Error = String;
    fn try_from(f: IntentFile) -> Result<Self, String> {
        let deadman = match (f.deadman_at_s, f.deadman) {
            (Some(t), None) => Deadman::PressAt(t),
            (None, Some(DeadmanMode::HeldThroughout)) => Deadman::HeldThroughout,
            (None, Some(DeadmanMode::Never)) => Deadman::Never,
            (Some(_), Some(_)) => {
                return Err("intent: set either deadman_at_s or deadman, not both".into());
            }
            (None, None) => {
                return Err(
                    "intent: missing deadman_at_s (or deadman = \"held-throughout\" / \"never\")"
                        .into(),
                );
            }
        };
        let intent = Intent {
            motion: f.motion,
            deadman,
            clutch: f.clutch,
            rearm_retry_s: f.rearm_retry_s,
        };
        intent.validate().map_err(|e| format!("intent: {e}"))?;
        Ok(intent)
    }
}

impl From<Intent> for IntentFile {
    fn from(i: Intent) -> Self {
        let (deadman_at_s, deadman) = match i.deadman {
            Deadman::PressAt(t) => (Some(t), None),
            Deadman::HeldThroughout => (None, Some(DeadmanMode::HeldThroughout)),
            Deadman::Never => (None, Some(DeadmanMode::Never)),
        };
        IntentFile {
            deadman_at_s,
            deadman,
            clutch: i.clutch,
            rearm_retry_s: i.rearm_retry_s,
            motion: i.motion,
        }
    }
}

impl Validate for Intent {
    /// Checks that every time and position is finite, waypoint times increase, sine frequency
    /// ≥ 0, the deadman's press time ≥ 0, clutch intervals have `from_s ≤ to_s` and
    /// `rearm_retry_s` is > 0; the error names the key.
    fn validate(&self) -> Result<(), Invalid> {
        self.motion.validate_in("motion")?;
        self.deadman.validate()?;
        if let Some(r) = self.rearm_retry_s {
            positive("rearm_retry_s", r)?;
        }
        for (i, c) in self.clutch.iter().enumerate() {
            if !(c[0].is_finite() && c[1].is_finite() && c[0] <= c[1]) {
                return Err(Invalid::new(
                    format!("clutch[{i}]"),
                    format!(
                        "must be [from_s, to_s] with finite from_s ≤ to_s, got [{}, {}]",
                        c[0], c[1]
                    ),
                ));
            }
        }
        Ok(())
    }
}

impl Intent {
    /// The names of the built-in intents.
    pub const BUILTIN: [&'static str; 4] = ["hold", "sine", "contact-slow", "contact-fast"];

    /// An intent file: top-level `deadman_at_s` (press time \[s\]) or `deadman`
    /// (`"held-throughout"` or `"never"`), optional `clutch` intervals, optional
    /// `rearm_retry_s` (see [`Intent::rearm_retry_s`]; absent: press once), and a `[motion]`
    /// table in the form of [`Script`] (`kind` = `hold` / `sine` / `waypoints`). Unknown keys
    /// are refused.
    pub const EXAMPLE_TOML: &'static str = r#"# intent: the operator's hand, metres on the device axis from the device centre
deadman_at_s = 0.7
clutch = [[4.0, 5.0]]
rearm_retry_s = 1.5
[motion]
kind = "waypoints"
points = [[1.5, 0.0], [6.5, 0.05], [11.5, 0.0]]
"#;

    /// A built-in intent by name (see [`Intent::BUILTIN`]), motion starting at `start_s`:
    /// - `contact-slow`: 0 → +50 mm in 5 s and back in 5 s;
    /// - `contact-fast`: 0 → +100 mm in 0.5 s and back in 0.5 s;
    /// - `sine`: 100 mm amplitude about 0 at 0.5 Hz;
    /// - `hold`: stay at 0.
    ///
    /// The deadman is pressed at `max(start_s − 0.8, 0.2)` (so the robot arms before the motion
    /// starts) and pressed again after [`BUILTIN_RETRY_S`] while the robot does not arm; the
    /// clutch is never held.
    pub fn builtin(name: &str, start_s: f64) -> Option<Intent> {
        let wp = |pts: &[[f64; 2]]| Script::Waypoints {
            points: pts.iter().map(|p| [p[0] + start_s, p[1]]).collect(),
        };
        let motion = match name {
            "hold" => Script::Hold { pos_m: 0.0 },
            "sine" => Script::Sine {
                center_m: 0.0,
                amplitude_m: 0.1,
                freq_hz: 0.5,
                start_s,
            },
            "contact-slow" => wp(&[[0.0, 0.0], [5.0, 0.05], [10.0, 0.0]]),
            "contact-fast" => wp(&[[0.0, 0.0], [0.5, 0.1], [1.0, 0.0]]),
            _ => return None,
        };
        Some(Intent {
            motion,
            deadman: Deadman::PressAt((start_s - 0.8).max(0.2)),
            clutch: Vec::new(),
            rearm_retry_s: Some(BUILTIN_RETRY_S),
        })
    }

    /// Reads an intent file (format: [`Intent::EXAMPLE_TOML`]):
    ///
    /// ```toml
    /// # intent: the operator's hand, metres on the device axis from the device centre
    /// deadman_at_s = 0.7
    /// clutch = [[4.0, 5.0]]
    /// [motion]
    /// kind = "waypoints"
    /// points = [[1.5, 0.0], [6.5, 0.05], [11.5, 0.0]]
    /// ```
    ///
    /// Unknown keys are refused (the error names them), and the values are validated.
    pub fn from_toml(text: &str) -> Result<Intent, String> {
        toml::from_str::<Intent>(text).map_err(|e| format!("intent: {}", e.message()))
    }

    /// Writes the intent in the file format [`Intent::from_toml`] reads.
    pub fn to_toml(&self) -> Result<String, String> {
        toml::to_string(self).map_err(|e| format!("intent: {e}"))
    }

    /// The intended position \[m\] and velocity [m/s] on the mapped axis at `t_s`.
    pub fn at(&self, t_s: f64) -> (f64, f64) {
        self.motion.at(t_s)
    }

    /// The buttons held at `t_s`: [`BUTTON_1`] while the deadman is pressed, [`BUTTON_2`]
    /// during a clutch interval.
    pub fn buttons_at(&self, t_s: f64) -> u32 {
        let mut b = 0;
        if self.deadman.pressed(t_s) {
            b |= BUTTON_1;
        }
        if self.clutch.iter().any(|c| c[0] <= t_s && t_s < c[1]) {
            b |= BUTTON_2;
        }
        b
    }
}
