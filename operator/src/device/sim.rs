//! The simulated PHANTOM Premium 1.5 with a model of the operator's hand (pure).
//!
//! The stylus tip and the hand holding it are one point mass per device axis (hand + PHANTOM
//! arm, [`HandConfig::mass_kg`]). On each axis the hand pulls the tip toward where the operator
//! wants it with a grip/arm spring and damper, `k·(x_intent − x) + b·(v_intent − v)`; the scripted
//! [`Intent`] moves only the mapped axis ([`SimConfig::axis`]), the other two axes are held at
//! the device centre (0) by the off-axis grip. The device renders the commanded force (clamped
//! with [`clamp_force`] to [`DeviceLimits::max_force_n`]), back-drive friction opposes the motion
//! (Coulomb, smoothed by `tanh(|v| / friction_smoothing_mps)` so it is continuous), and the
//! mechanical stops of the workspace box ([`DeviceLimits::PHANTOM_PREMIUM_1_5`]) hold the tip
//! inside it: position clamped to the box, outward velocity zeroed (an inelastic stop).
//!
//! Integration: backward Euler in the spring, the dampers and the (linearised) friction, so it
//! is stable for any valid setting; the step is at most [`MAX_STEP_S`] (and at least
//! [`SimConfig::substeps`] steps per [`read`](HapticDevice::read) interval). Time is only the
//! `t_s` argument of `read`: no clock, no thread. SI units inside; millimetres only in the
//! [`DeviceReading`], quantised to [`SimConfig::resolution_mm`].

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{
    BUTTON_1, BUTTON_2, DeviceError, DeviceLimits, DeviceReading, HapticDevice, clamp_force,
};
use crate::script::{Deadman, Script};

/// Longest integration step [s]: `read` intervals longer than `substeps × MAX_STEP_S` get more
/// substeps.
pub const MAX_STEP_S: f64 = 0.25e-3;

/// Longest stretch of time one `read` integrates [s]: after a longer gap only the last
/// `MAX_GAP_S` before `t_s` is integrated (at most 400 steps), so a stalled caller never hangs.
pub const MAX_GAP_S: f64 = 0.1;

/// The operator's hand and the device's moving mass: a mass–spring–damper per device axis that
/// follows the scripted intent and yields to the rendered force.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandConfig {
    /// Moving mass: hand + PHANTOM arm at the tip [kg]. Default 0.4.
    pub mass_kg: f64,
    /// Grip/arm stiffness along the mapped axis [N/m]. Default 600 (a 3 N push moves the hand
    /// 5 mm). 0 allowed (a hand that only damps).
    pub stiffness_n_per_m: f64,
    /// Grip/arm damping along the mapped axis [N·s/m]. Default 20 (damping ratio ≈ 0.65 with
    /// the defaults; natural frequency ≈ 6.2 Hz).
    pub damping_n_s_per_m: f64,
    /// Stiffness holding the two other axes at the device centre [N/m]. Default 600.
    pub off_axis_stiffness_n_per_m: f64,
    /// Damping on the two other axes [N·s/m]. Default 20.
    pub off_axis_damping_n_s_per_m: f64,
}

impl Default for HandConfig {
    fn default() -> Self {
        HandConfig {
            mass_kg: 0.4,
            stiffness_n_per_m: 600.0,
            damping_n_s_per_m: 20.0,
            off_axis_stiffness_n_per_m: 600.0,
            off_axis_damping_n_s_per_m: 20.0,
        }
    }
}

/// `Err` naming `key` unless `v` is finite and `v > 0` (or `v ≥ 0` when `zero_ok`).
fn check(key: &str, v: f64, zero_ok: bool) -> Result<(), String> {
    let ok = v.is_finite() && (v > 0.0 || (zero_ok && v == 0.0));
    if ok {
        Ok(())
    } else {
        let want = if zero_ok { "≥ 0" } else { "> 0" };
        Err(format!("{key} must be finite and {want} (got {v})"))
    }
}

impl HandConfig {
    /// Checks every value; the error names the bad key (`hand.mass_kg`, ...).
    pub fn validate(&self) -> Result<(), String> {
        check("hand.mass_kg", self.mass_kg, false)?;
        check("hand.stiffness_n_per_m", self.stiffness_n_per_m, true)?;
        check("hand.damping_n_s_per_m", self.damping_n_s_per_m, true)?;
        check(
            "hand.off_axis_stiffness_n_per_m",
            self.off_axis_stiffness_n_per_m,
            true,
        )?;
        check(
            "hand.off_axis_damping_n_s_per_m",
            self.off_axis_damping_n_s_per_m,
            true,
        )
    }
}

/// Settings of the simulated PHANTOM Premium 1.5. The workspace box (the mechanical stops),
/// the force cap and the nominal resolution are those of [`DeviceLimits::PHANTOM_PREMIUM_1_5`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// The device axis the intent moves: 0 = X (right), 1 = Y (up), 2 = Z (toward the user).
    /// Default 0.
    pub axis: usize,
    /// Back-drive (Coulomb) friction of the device [N]. Default 0.2 (MODEL.md §4).
    pub backdrive_friction_n: f64,
    /// Speed over which the friction rises to its full value, `F·tanh(|v| / this)` [m/s].
    /// Default 0.001 (1 mm/s). Below it friction acts like a damper of
    /// `backdrive_friction_n / friction_smoothing_mps` (200 N·s/m by default): a steady force
    /// `F` under the friction creeps at `friction_smoothing_mps · atanh(F / friction)`
    /// (0.55 mm/s for 0.1 N against 0.2 N).
    pub friction_smoothing_mps: f64,
    /// Position resolution of the reading [mm]: every reading is a multiple of it. Default
    /// 0.007 (MODEL.md §4).
    pub resolution_mm: f64,
    /// Least number of integration steps per `read` interval (more are taken to keep each step
    /// ≤ [`MAX_STEP_S`]). Default 4 (0.25 ms at a 1 kHz read). 1 to 1000.
    pub substeps: u32,
    /// Standard deviation of Gaussian sensor noise added to each reading's axes [mm] before
    /// quantisation. Default 0 (none).
    pub sensor_noise_mm: f64,
    /// Seed of the noise generator (ChaCha8). Default 0.
    pub seed: u64,
    /// The operator's hand.
    pub hand: HandConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            axis: 0,
            backdrive_friction_n: 0.2,
            friction_smoothing_mps: 0.001,
            resolution_mm: 0.007,
            substeps: 4,
            sensor_noise_mm: 0.0,
            seed: 0,
            hand: HandConfig::default(),
        }
    }
}

impl SimConfig {
    /// Checks every value; the error names the bad key (`axis`, `hand.mass_kg`, ...).
    pub fn validate(&self) -> Result<(), String> {
        if self.axis > 2 {
            return Err(format!(
                "axis must be 0 (X), 1 (Y) or 2 (Z) (got {})",
                self.axis
            ));
        }
        check("backdrive_friction_n", self.backdrive_friction_n, true)?;
        check("friction_smoothing_mps", self.friction_smoothing_mps, false)?;
        check("resolution_mm", self.resolution_mm, false)?;
        if !(1..=1000).contains(&self.substeps) {
            return Err(format!(
                "substeps must be 1 to 1000 (got {})",
                self.substeps
            ));
        }
        check("sensor_noise_mm", self.sensor_noise_mm, true)?;
        self.hand.validate()
    }
}

/// Where the operator wants the stylus over time, and when the buttons are held.
///
/// `motion` positions are metres on the mapped device axis ([`SimConfig::axis`]) from the
/// device centre. In serde (and [`Intent::from_toml`]) an intent reads and writes as
/// [`Intent::EXAMPLE_TOML`] shows; it is validated on reading.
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
    /// (see [`HapticDevice::observe_robot`]). The robot counts a press only after its link has
    /// been healthy for a while, so a press made during a start-up hiccup of the link is
    /// dropped; an operator watching the display would press again. `None`: press once.
    pub rearm_retry_s: Option<f64>,
}

/// How long the patient operator of [`Intent::rearm_retry_s`] releases the deadman before
/// pressing it again [s] (longer than a command period, shorter than the robot's 500 ms
/// healthy period so that a retry never waits for it twice).
pub const RETRY_RELEASE_S: f64 = 0.3;

/// Most re-presses of [`Intent::rearm_retry_s`].
pub const MAX_RETRIES: u32 = 10;

/// Re-arm retry in built-in intents [s].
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
        intent.validate()?;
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

impl Intent {
    /// The names of the built-in intents.
    pub const BUILTIN: [&'static str; 4] = ["hold", "sine", "contact-slow", "contact-fast"];

    /// An intent file: top-level `deadman_at_s` (press time [s]) or `deadman` (`"held-throughout"`
    /// or `"never"`), optional `clutch` intervals, optional `rearm_retry_s` (see
    /// [`Intent::rearm_retry_s`]; absent: press once), and a `[motion]` table in the form of
    /// [`Script`] (`kind` = `hold` / `sine` / `waypoints`). Unknown keys are refused.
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

    /// Checks that every time and position is finite, waypoint times increase, sine frequency
    /// ≥ 0, clutch intervals have `from_s ≤ to_s` and `rearm_retry_s` is > 0; the error names
    /// the key.
    pub fn validate(&self) -> Result<(), String> {
        let fin = |key: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(format!("intent: {key} must be finite (got {v})"))
            }
        };
        self.motion
            .validate("motion")
            .map_err(|e| format!("intent: {e}"))?;
        if let Deadman::PressAt(t) = self.deadman {
            fin("deadman_at_s", t)?;
        }
        if let Some(r) = self.rearm_retry_s
            && !(r.is_finite() && r > 0.0)
        {
            return Err(format!(
                "intent: rearm_retry_s must be finite and > 0 (got {r})"
            ));
        }
        for (i, c) in self.clutch.iter().enumerate() {
            if !(c[0].is_finite() && c[1].is_finite() && c[0] <= c[1]) {
                return Err(format!(
                    "intent: clutch[{i}] must be [from_s, to_s] with finite from_s ≤ to_s (got [{}, {}])",
                    c[0], c[1]
                ));
            }
        }
        Ok(())
    }

    /// The intended position [m] and velocity [m/s] on the mapped axis at `t_s`.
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

/// The simulated device's state, for tests and recordings (SI units, device frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SimState {
    /// Model time [s] (the last `read` that advanced it).
    pub t_s: f64,
    /// Stylus tip position [m] (unquantised, no noise).
    pub pos_m: [f64; 3],
    /// Stylus tip velocity [m/s].
    pub vel_mps: [f64; 3],
    /// Where the operator's hand wants the tip on the mapped axis at `t_s` [m].
    pub intent_pos_m: f64,
    /// Force the device renders (the last command, clamped) [N].
    pub force_n: [f64; 3],
    /// Force of the hand's grip on the tip in the last step [N] (springs and dampers only).
    pub hand_force_n: [f64; 3],
}

/// The simulated PHANTOM Premium 1.5 held by a scripted hand; see the [module docs](self).
#[derive(Debug, Clone)]
pub struct SimPhantom {
    cfg: SimConfig,
    intent: Intent,
    limits: DeviceLimits,
    t_s: f64,
    pos_m: [f64; 3],
    vel_mps: [f64; 3],
    force_n: [f64; 3],
    hand_force_n: [f64; 3],
    rng: ChaCha8Rng,
    reading: DeviceReading,
    retry: Retry,
}

/// The patient operator's re-press state ([`Intent::rearm_retry_s`]).
#[derive(Debug, Clone, Copy)]
struct Retry {
    /// The robot was seen armed: no more retries.
    armed_seen: bool,
    /// Since when the deadman has been held without the robot arming [s].
    pressed_since_s: Option<f64>,
    /// The deadman is let go until then [s].
    release_until_s: f64,
    /// Re-presses so far.
    count: u32,
}

impl SimPhantom {
    /// A device at rest where the intent puts the hand at `t = 0` (clamped into the workspace),
    /// model time 0, no force commanded. [`DeviceError::Config`] names a bad setting.
    pub fn new(cfg: SimConfig, intent: Intent) -> Result<SimPhantom, DeviceError> {
        cfg.validate().map_err(DeviceError::Config)?;
        intent.validate().map_err(DeviceError::Config)?;
        let mut pos_m = [0.0; 3];
        pos_m[cfg.axis] = intent.at(0.0).0;
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let mut dev = SimPhantom {
            cfg,
            intent,
            limits: DeviceLimits::PHANTOM_PREMIUM_1_5,
            t_s: 0.0,
            pos_m,
            vel_mps: [0.0; 3],
            force_n: [0.0; 3],
            hand_force_n: [0.0; 3],
            rng,
            reading: DeviceReading {
                pos_mm: [0.0; 3],
                buttons: 0,
            },
            retry: Retry {
                armed_seen: false,
                pressed_since_s: None,
                release_until_s: f64::NEG_INFINITY,
                count: 0,
            },
        };
        dev.clamp_to_box();
        dev.update_reading();
        Ok(dev)
    }

    /// The settings.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// The intent the hand follows.
    pub fn intent(&self) -> &Intent {
        &self.intent
    }

    /// How many times the patient operator pressed the deadman again
    /// ([`Intent::rearm_retry_s`]).
    pub fn deadman_retries(&self) -> u32 {
        self.retry.count
    }

    /// The buttons at the model time: the intent's, with the deadman let go during a retry.
    fn buttons(&self) -> u32 {
        let b = self.intent.buttons_at(self.t_s);
        if self.t_s < self.retry.release_until_s {
            b & !BUTTON_1
        } else {
            b
        }
    }

    /// The model's state.
    pub fn state(&self) -> SimState {
        SimState {
            t_s: self.t_s,
            pos_m: self.pos_m,
            vel_mps: self.vel_mps,
            intent_pos_m: self.intent.at(self.t_s).0,
            force_n: self.force_n,
            hand_force_n: self.hand_force_n,
        }
    }

    /// Puts the tip at `pos_m` moving at `vel_mps` (e.g. an initial offset in a test);
    /// non-finite components count as zero, the position is clamped into the workspace.
    pub fn set_state(&mut self, pos_m: [f64; 3], vel_mps: [f64; 3]) {
        let fin = |c: f64| if c.is_finite() { c } else { 0.0 };
        self.pos_m = pos_m.map(fin);
        self.vel_mps = vel_mps.map(fin);
        self.clamp_to_box();
        self.update_reading();
    }

    /// Advances the model from `t0_s` to `t1_s` (`t1_s > t0_s`, at most `MAX_GAP_S` apart).
    fn advance(&mut self, t0_s: f64, t1_s: f64) {
        let gap_s = t1_s - t0_s;
        let needed = (gap_s / MAX_STEP_S - 1e-9).ceil().max(1.0) as u32;
        let n = needed.max(self.cfg.substeps);
        let dt = gap_s / f64::from(n);
        let h = self.cfg.hand.clone();
        let m = h.mass_kg;
        for i in 1..=n {
            let t = t0_s + dt * f64::from(i);
            let (x_int, v_int) = self.intent.at(t);
            // Friction, linearised about the current speed: F·tanh(|v|/vs)/|v| as a damper.
            let speed = self.vel_mps.iter().map(|v| v * v).sum::<f64>().sqrt();
            let vs = self.cfg.friction_smoothing_mps;
            let fc = self.cfg.backdrive_friction_n;
            let c_fric = if speed > 1e-9 * vs {
                fc * (speed / vs).tanh() / speed
            } else {
                fc / vs
            };
            for a in 0..3 {
                let (k, b, xt, vt) = if a == self.cfg.axis {
                    (h.stiffness_n_per_m, h.damping_n_s_per_m, x_int, v_int)
                } else {
                    (
                        h.off_axis_stiffness_n_per_m,
                        h.off_axis_damping_n_s_per_m,
                        0.0,
                        0.0,
                    )
                };
                let (x, v) = (self.pos_m[a], self.vel_mps[a]);
                // Backward Euler in spring, damper and friction: m(v' − v) = dt·(F +
                // k(xt − x − dt·v') + b(vt − v') − c·v'), x' = x + dt·v'.
                let num = m * v + dt * (self.force_n[a] + k * (xt - x) + b * vt);
                let den = m + dt * (b + c_fric) + dt * dt * k;
                let v_new = num / den;
                let x_new = x + dt * v_new;
                self.hand_force_n[a] = k * (xt - x_new) + b * (vt - v_new);
                self.vel_mps[a] = v_new;
                self.pos_m[a] = x_new;
            }
            self.clamp_to_box();
        }
    }

    /// The mechanical stops: position clamped into the workspace, outward velocity zeroed.
    fn clamp_to_box(&mut self) {
        for a in 0..3 {
            let lo = self.limits.workspace_min_mm[a] * 1e-3;
            let hi = self.limits.workspace_max_mm[a] * 1e-3;
            if self.pos_m[a] <= lo {
                self.pos_m[a] = lo;
                self.vel_mps[a] = self.vel_mps[a].max(0.0);
            } else if self.pos_m[a] >= hi {
                self.pos_m[a] = hi;
                self.vel_mps[a] = self.vel_mps[a].min(0.0);
            }
        }
    }

    /// A fresh reading at the model time: noise (if any), quantised, within the box.
    fn update_reading(&mut self) {
        let res = self.cfg.resolution_mm;
        let sigma = self.cfg.sensor_noise_mm;
        let mut pos_mm = [0.0; 3];
        for (a, out) in pos_mm.iter_mut().enumerate() {
            let mut x = self.pos_m[a] * 1e3;
            if sigma > 0.0 {
                x += sigma * gaussian(&mut self.rng);
            }
            let (lo, hi) = (
                self.limits.workspace_min_mm[a],
                self.limits.workspace_max_mm[a],
            );
            let mut q = (x / res).round();
            if q * res > hi {
                q = (hi / res).floor();
            }
            if q * res < lo {
                q = (lo / res).ceil();
            }
            *out = q * res;
        }
        self.reading = DeviceReading {
            pos_mm,
            buttons: self.buttons(),
        };
    }
}

/// A standard normal sample (Box–Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl HapticDevice for SimPhantom {
    fn name(&self) -> &str {
        "simulated PHANTOM Premium 1.5"
    }

    fn limits(&self) -> DeviceLimits {
        self.limits
    }

    /// Integrates the hand and device from the last model time to `t_s` (the last
    /// [`MAX_GAP_S`] of it after a longer gap) and returns the reading there. `t_s` not after
    /// the model time, or not finite: no step, the previous reading.
    fn read(&mut self, t_s: f64) -> Result<DeviceReading, DeviceError> {
        if t_s.is_finite() && t_s > self.t_s {
            let t0_s = self.t_s.max(t_s - MAX_GAP_S);
            self.advance(t0_s, t_s);
            self.t_s = t_s;
            self.update_reading();
        }
        Ok(self.reading)
    }

    fn command_force(&mut self, force_n: [f64; 3]) -> Result<(), DeviceError> {
        self.force_n = clamp_force(force_n, self.limits.max_force_n);
        Ok(())
    }

    /// The patient operator of [`Intent::rearm_retry_s`]: at the model time of the last
    /// `read`, a deadman held `rearm_retry_s` without the robot arming is let go for
    /// [`RETRY_RELEASE_S`] (from the next reading on).
    fn observe_robot(&mut self, robot_armed: bool) {
        let r = &mut self.retry;
        if robot_armed {
            r.armed_seen = true;
        }
        let Some(retry_s) = self.intent.rearm_retry_s else {
            return;
        };
        if r.armed_seen
            || r.count >= MAX_RETRIES
            || !matches!(self.intent.deadman, Deadman::PressAt(_))
        {
            return;
        }
        if self.reading.buttons & BUTTON_1 == 0 {
            r.pressed_since_s = None;
            return;
        }
        let since_s = *r.pressed_since_s.get_or_insert(self.t_s);
        if self.t_s - since_s >= retry_s {
            r.release_until_s = self.t_s + RETRY_RELEASE_S;
            r.pressed_since_s = None;
            r.count += 1;
            tracing::warn!(
                retry = r.count,
                t_s = self.t_s,
                "simulated operator: the robot did not arm {retry_s} s after the deadman press; \
                 releasing it for {RETRY_RELEASE_S} s and pressing again"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DT_S: f64 = 1e-3;

    fn dev(cfg: SimConfig, intent: Intent) -> SimPhantom {
        SimPhantom::new(cfg, intent).unwrap()
    }

    fn hold(pos_m: f64) -> Intent {
        Intent {
            motion: Script::Hold { pos_m },
            deadman: Deadman::Never,
            clutch: vec![],
            rearm_retry_s: None,
        }
    }

    /// Runs at 1 kHz to `t_end_s` with a constant force; returns the max |reading − intent|
    /// on the mapped axis [mm] after `from_s`.
    fn max_tracking_error_mm(d: &mut SimPhantom, t_end_s: f64, from_s: f64) -> f64 {
        let axis = d.config().axis;
        let mut worst: f64 = 0.0;
        let n = (t_end_s / DT_S).round() as usize;
        for i in 1..=n {
            let t = i as f64 * DT_S;
            let r = d.read(t).unwrap();
            if t >= from_s {
                let want_mm = d.intent().at(t).0 * 1e3;
                worst = worst.max((r.pos_mm[axis] - want_mm).abs());
            }
        }
        worst
    }

    fn in_box(p_mm: [f64; 3]) -> bool {
        let l = DeviceLimits::PHANTOM_PREMIUM_1_5;
        (0..3).all(|a| p_mm[a] >= l.workspace_min_mm[a] && p_mm[a] <= l.workspace_max_mm[a])
    }

    #[test]
    fn tracks_slow_intent_in_free_space() {
        // Measured: 0.37 mm max error (friction 0.2 N / 600 N/m ≈ 0.33 mm while moving at
        // 10 mm/s, plus the corners).
        let mut d = dev(
            SimConfig::default(),
            Intent::builtin("contact-slow", 1.0).unwrap(),
        );
        let e = max_tracking_error_mm(&mut d, 12.0, 0.0);
        eprintln!("contact-slow max tracking error {e:.3} mm");
        assert!(e < 1.0, "slow tracking error {e} mm");
        // The fast one (±200 mm/s, reversing in an instant) lags more: measured 4.2 mm.
        let mut d = dev(
            SimConfig::default(),
            Intent::builtin("contact-fast", 1.0).unwrap(),
        );
        let e = max_tracking_error_mm(&mut d, 3.0, 0.0);
        eprintln!("contact-fast max tracking error {e:.3} mm");
        assert!(e < 10.0, "fast tracking error {e} mm");
        // Each axis works as the mapped one.
        for axis in 0..3 {
            let cfg = SimConfig {
                axis,
                ..SimConfig::default()
            };
            let mut d = dev(cfg, Intent::builtin("sine", 0.5).unwrap());
            let e = max_tracking_error_mm(&mut d, 4.0, 0.0);
            eprintln!("sine axis {axis} max tracking error {e:.3} mm");
            assert!(e < 10.0, "axis {axis}: {e} mm");
            let s = d.state();
            for other in (0..3).filter(|&o| o != axis) {
                assert!(s.pos_m[other].abs() < 1e-9, "{:?}", s.pos_m);
            }
        }
    }

    #[test]
    fn yields_by_force_over_stiffness() {
        // Measured: 5.000 mm for 3 N against 600 N/m (−0.00 %), also off-axis.
        for (axis_f, f_n) in [(0usize, -3.0), (0, 2.0), (1, 3.0), (2, -1.5)] {
            let cfg = SimConfig::default();
            let k = if axis_f == cfg.axis {
                cfg.hand.stiffness_n_per_m
            } else {
                cfg.hand.off_axis_stiffness_n_per_m
            };
            let mut d = dev(cfg, hold(0.02));
            let mut f = [0.0; 3];
            f[axis_f] = f_n;
            d.command_force(f).unwrap();
            let mut r = d.read(0.0).unwrap();
            for i in 1..=4000 {
                r = d.read(i as f64 * DT_S).unwrap();
            }
            let rest_mm = if axis_f == 0 { 20.0 } else { 0.0 };
            let yield_mm = r.pos_mm[axis_f] - rest_mm;
            let want_mm = f_n / k * 1e3;
            eprintln!("axis {axis_f}, {f_n} N: yield {yield_mm:.4} mm (F/k {want_mm:.4} mm)");
            assert!(
                ((yield_mm - want_mm) / want_mm).abs() < 0.02,
                "yield {yield_mm} mm vs {want_mm} mm"
            );
        }
    }

    #[test]
    fn reading_is_quantised() {
        let mut d = dev(SimConfig::default(), Intent::builtin("sine", 0.1).unwrap());
        d.command_force([0.3, -0.7, 1.1]).unwrap();
        let mut distinct = std::collections::BTreeSet::new();
        for i in 1..=2000 {
            let r = d.read(i as f64 * DT_S).unwrap();
            for p in r.pos_mm {
                let q = p / 0.007;
                assert!(
                    (q - q.round()).abs() < 1e-6,
                    "{p} mm is not a multiple of 0.007"
                );
            }
            distinct.insert((r.pos_mm[0] / 0.007).round() as i64);
            // The reading is the true position to within half a quantum.
            let s = d.state();
            assert!((r.pos_mm[0] - s.pos_m[0] * 1e3).abs() <= 0.0035 + 1e-9);
        }
        assert!(distinct.len() > 100);
    }

    #[test]
    fn never_leaves_the_workspace() {
        let l = DeviceLimits::PHANTOM_PREMIUM_1_5;
        for axis in 0..3 {
            for sign in [1.0, -1.0] {
                let cfg = SimConfig {
                    axis,
                    ..SimConfig::default()
                };
                let mut d = dev(cfg, hold(sign * 1.0));
                d.command_force([sign * 7.0, sign * 7.0, sign * 7.0])
                    .unwrap();
                let mut r = d.read(0.0).unwrap();
                for i in 1..=2000 {
                    r = d.read(i as f64 * DT_S).unwrap();
                    assert!(in_box(r.pos_mm), "{:?}", r.pos_mm);
                    let s = d.state();
                    assert!(in_box(s.pos_m.map(|x| x * 1e3)), "{:?}", s.pos_m);
                }
                // It sits on the stop.
                let stop = if sign > 0.0 {
                    l.workspace_max_mm[axis]
                } else {
                    l.workspace_min_mm[axis]
                };
                assert!((r.pos_mm[axis] - stop).abs() < 0.007, "{r:?}");
            }
        }
    }

    #[test]
    fn backdrive_friction_holds_against_a_tiny_force() {
        let cfg = |_: ()| SimConfig {
            hand: HandConfig {
                stiffness_n_per_m: 0.0,
                off_axis_stiffness_n_per_m: 0.0,
                ..HandConfig::default()
            },
            ..SimConfig::default()
        };
        let travel_mm = |f_n: f64, friction_n: f64| {
            let mut c = cfg(());
            c.backdrive_friction_n = friction_n;
            let mut d = dev(c, hold(0.0));
            d.command_force([f_n, 0.0, 0.0]).unwrap();
            let r0 = d.read(0.0).unwrap();
            let mut r = r0;
            for i in 1..=1000 {
                r = d.read(i as f64 * DT_S).unwrap();
            }
            r.pos_mm[0] - r0.pos_mm[0]
        };
        // Measured over 1 s: 0.1 N creeps 0.48 mm (the smoothing), 0.5 N moves 14.7 mm, and
        // 0.1 N without friction 4.9 mm.
        let tiny = travel_mm(0.1, 0.2);
        let moving = travel_mm(0.5, 0.2);
        let frictionless = travel_mm(0.1, 0.0);
        eprintln!(
            "1 s travel: 0.1 N {tiny:.3} mm, 0.5 N {moving:.3} mm, 0.1 N no friction {frictionless:.3} mm"
        );
        assert!(tiny.abs() < 0.6, "{tiny} mm");
        assert!(moving > 12.0, "{moving} mm");
        assert!(frictionless > 4.0, "{frictionless} mm");
    }

    #[test]
    fn buttons_follow_deadman_and_clutch() {
        let intent = Intent::from_toml(Intent::EXAMPLE_TOML).unwrap();
        let mut d = dev(SimConfig::default(), intent);
        let at = |d: &mut SimPhantom, t: f64| d.read(t).unwrap().buttons;
        assert_eq!(at(&mut d, 0.0), 0);
        assert_eq!(at(&mut d, 0.699), 0);
        assert_eq!(at(&mut d, 0.7), BUTTON_1);
        assert_eq!(at(&mut d, 3.999), BUTTON_1);
        assert_eq!(at(&mut d, 4.0), BUTTON_1 | BUTTON_2);
        assert_eq!(at(&mut d, 4.999), BUTTON_1 | BUTTON_2);
        assert_eq!(at(&mut d, 5.0), BUTTON_1);
        assert_eq!(at(&mut d, 20.0), BUTTON_1);
        // Built-ins: pressed 0.8 s before the motion, not before 0.2 s; never clutched.
        for name in Intent::BUILTIN {
            let i = Intent::builtin(name, 1.5).unwrap();
            assert_eq!(i.deadman, Deadman::PressAt(0.7));
            assert_eq!(i.rearm_retry_s, Some(BUILTIN_RETRY_S));
            assert_eq!(i.buttons_at(0.69), 0);
            assert_eq!(i.buttons_at(0.7), BUTTON_1);
            assert_eq!(
                Intent::builtin(name, 0.5).unwrap().deadman,
                Deadman::PressAt(0.2)
            );
            // Motion starts at start_s from 0.
            assert_eq!(i.at(1.5).0, 0.0);
            assert_eq!(i.at(1.0), (0.0, 0.0));
        }
        assert!(Intent::builtin("spiral", 1.0).is_none());
        let slow = Intent::builtin("contact-slow", 1.0).unwrap();
        assert!((slow.at(6.0).0 - 0.05).abs() < 1e-12 && slow.at(11.0).0.abs() < 1e-12);
        let fast = Intent::builtin("contact-fast", 1.0).unwrap();
        assert!((fast.at(1.5).0 - 0.1).abs() < 1e-12 && fast.at(2.0).0.abs() < 1e-12);
        let sine = Intent::builtin("sine", 1.0).unwrap();
        assert!((sine.at(1.5).0 - 0.1).abs() < 1e-12);
        let held = Intent {
            deadman: Deadman::HeldThroughout,
            ..hold(0.0)
        };
        assert_eq!(held.buttons_at(0.0), BUTTON_1);
    }

    /// Reads at 1 kHz from `from_s` to `to_s` showing the robot not armed; returns the
    /// instants [s] where the deadman bit changes.
    fn deadman_edges(d: &mut SimPhantom, from_s: f64, to_s: f64, armed: bool) -> Vec<(f64, bool)> {
        let mut out = Vec::new();
        let mut last = None;
        let n = ((to_s - from_s) / DT_S).round() as u64;
        for k in 0..=n {
            let t = from_s + k as f64 * DT_S;
            let pressed = d.read(t).unwrap().buttons & BUTTON_1 != 0;
            if last != Some(pressed) {
                out.push(((t * 1e3).round() / 1e3, pressed));
                last = Some(pressed);
            }
            d.observe_robot(armed);
        }
        out
    }

    #[test]
    fn patient_operator_presses_again_until_the_robot_arms() {
        let intent = Intent {
            deadman: Deadman::PressAt(0.7),
            rearm_retry_s: Some(1.5),
            ..hold(0.0)
        };
        let mut d = dev(SimConfig::default(), intent.clone());
        // Not armed: pressed at 0.7; seen held 1.5 s at 2.2, let go from the next reading
        // until 2.5; again at 4.0.
        let e = deadman_edges(&mut d, 0.0, 4.4, false);
        assert_eq!(
            e,
            vec![
                (0.0, false),
                (0.7, true),
                (2.201, false),
                (2.5, true),
                (4.001, false),
                (4.3, true)
            ]
        );
        assert_eq!(d.deadman_retries(), 2);
        // Armed from then on: held, no more retries, even if the robot disarms later
        // (a latched robot re-arms only on the operator's decision, not a script's).
        assert_eq!(deadman_edges(&mut d, 4.401, 5.0, true), vec![(4.401, true)]);
        assert_eq!(
            deadman_edges(&mut d, 5.001, 20.0, false),
            vec![(5.001, true)]
        );
        assert_eq!(d.deadman_retries(), 2);
        // At most MAX_RETRIES.
        let mut d = dev(SimConfig::default(), intent.clone());
        let e = deadman_edges(&mut d, 0.0, 60.0, false);
        assert_eq!(d.deadman_retries(), MAX_RETRIES);
        // Each cycle: held 1.5 s (to the millisecond tick), let go 0.3 s.
        let &(last_s, last_pressed) = e.last().unwrap();
        let expect_s = 0.7 + 1.8 * f64::from(MAX_RETRIES);
        assert!(last_pressed && (last_s - expect_s).abs() <= 0.011, "{e:?}");
        // No retry without the option, nor for a deadman held throughout or never pressed.
        for (deadman, retry) in [
            (Deadman::PressAt(0.7), None),
            (Deadman::HeldThroughout, Some(1.5)),
            (Deadman::Never, Some(1.5)),
        ] {
            let mut d = dev(
                SimConfig::default(),
                Intent {
                    deadman,
                    rearm_retry_s: retry,
                    ..hold(0.0)
                },
            );
            let e = deadman_edges(&mut d, 0.0, 10.0, false);
            assert!(e.len() <= 2, "{deadman:?} {retry:?}: {e:?}");
            assert_eq!(d.deadman_retries(), 0);
        }
        // Bad values are refused.
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let i = Intent {
                rearm_retry_s: Some(bad),
                ..intent.clone()
            };
            assert!(i.validate().unwrap_err().contains("rearm_retry_s"));
        }
    }

    #[test]
    fn comes_to_rest_without_energy_growth() {
        for axis in 0..3 {
            let cfg = SimConfig {
                axis,
                ..SimConfig::default()
            };
            let (m, k_on, k_off) = (
                cfg.hand.mass_kg,
                cfg.hand.stiffness_n_per_m,
                cfg.hand.off_axis_stiffness_n_per_m,
            );
            let mut d = dev(cfg, hold(0.0));
            d.set_state([0.03, -0.02, 0.01], [0.2, 0.1, -0.3]);
            let energy = |s: SimState| {
                (0..3)
                    .map(|a| {
                        let k = if a == axis { k_on } else { k_off };
                        0.5 * m * s.vel_mps[a].powi(2) + 0.5 * k * s.pos_m[a].powi(2)
                    })
                    .sum::<f64>()
            };
            let e0 = energy(d.state());
            let mut prev = e0;
            for i in 1..=3000 {
                d.read(i as f64 * DT_S).unwrap();
                let e = energy(d.state());
                assert!(
                    e <= prev * (1.0 + 1e-12) + 1e-15,
                    "energy grew at step {i}: {prev} → {e}"
                );
                prev = e;
            }
            let s = d.state();
            eprintln!("axis {axis}: energy {e0:.3e} J → {prev:.3e} J in 3 s");
            assert!(prev < 1e-9 * e0, "{prev} of {e0}");
            assert!(s.pos_m.iter().all(|x| x.abs() < 1e-5), "{s:?}");
            assert!(s.vel_mps.iter().all(|v| v.abs() < 1e-4), "{s:?}");
        }
    }

    #[test]
    fn time_backwards_nan_and_huge_gaps() {
        let mut d = dev(SimConfig::default(), Intent::builtin("sine", 0.0).unwrap());
        let r1 = d.read(0.3).unwrap();
        let s1 = d.state();
        assert_eq!(d.read(0.2).unwrap(), r1);
        assert_eq!(d.read(0.3).unwrap(), r1);
        assert_eq!(d.read(f64::NAN).unwrap(), r1);
        assert_eq!(d.read(f64::INFINITY).unwrap(), r1);
        assert_eq!(d.state(), s1);
        // A day's gap integrates only the last 0.1 s and ends near the intent.
        let r = d.read(86_400.25).unwrap();
        assert_eq!(d.state().t_s, 86_400.25);
        assert!(r.pos_mm.iter().all(|p| p.is_finite()));
        assert!(in_box(r.pos_mm));
        // Command clamped to 7 N, NaN counts as zero.
        d.command_force([30.0, 40.0, f64::NAN]).unwrap();
        let f = d.state().force_n;
        assert!((f[0] - 4.2).abs() < 1e-12 && (f[1] - 5.6).abs() < 1e-12 && f[2] == 0.0);
        assert_eq!(d.name(), "simulated PHANTOM Premium 1.5");
        assert_eq!(d.limits(), DeviceLimits::PHANTOM_PREMIUM_1_5);
    }

    #[test]
    fn noise_is_seeded() {
        let run = |seed: u64| {
            let cfg = SimConfig {
                sensor_noise_mm: 0.05,
                seed,
                ..SimConfig::default()
            };
            let mut d = dev(cfg, hold(0.0));
            (1..=2000)
                .map(|i| d.read(i as f64 * DT_S).unwrap().pos_mm[1])
                .collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a, run(7));
        assert_ne!(a, run(8));
        let mean = a.iter().sum::<f64>() / a.len() as f64;
        let sd = (a.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / a.len() as f64).sqrt();
        assert!(
            mean.abs() < 0.01 && (sd - 0.05).abs() < 0.01,
            "mean {mean}, sd {sd}"
        );
    }

    #[test]
    fn intent_toml_round_trips_and_refuses_unknown_keys() {
        let i = Intent::from_toml(Intent::EXAMPLE_TOML).unwrap();
        assert_eq!(
            i,
            Intent {
                motion: Script::Waypoints {
                    points: vec![[1.5, 0.0], [6.5, 0.05], [11.5, 0.0]]
                },
                deadman: Deadman::PressAt(0.7),
                clutch: vec![[4.0, 5.0]],
                rearm_retry_s: Some(1.5),
            }
        );
        let text = i.to_toml().unwrap();
        assert_eq!(Intent::from_toml(&text).unwrap(), i);
        for name in Intent::BUILTIN {
            for deadman in [
                Deadman::PressAt(0.2),
                Deadman::HeldThroughout,
                Deadman::Never,
            ] {
                let b = Intent {
                    deadman,
                    ..Intent::builtin(name, 1.25).unwrap()
                };
                assert_eq!(Intent::from_toml(&b.to_toml().unwrap()).unwrap(), b);
            }
        }
        let e = Intent::from_toml(&format!("speed = 2.0\n{}", Intent::EXAMPLE_TOML)).unwrap_err();
        assert!(e.contains("speed"), "{e}");
        let e = Intent::from_toml(&format!("{}scale = 2.0\n", Intent::EXAMPLE_TOML)).unwrap_err();
        assert!(e.contains("scale"), "{e}");
        let e =
            Intent::from_toml("clutch = []\n[motion]\nkind = \"hold\"\npos_m = 0.0\n").unwrap_err();
        assert!(e.contains("deadman_at_s"), "{e}");
        let e = Intent::from_toml(
            "deadman_at_s = 0.5\nclutch = [[5.0, 4.0]]\n[motion]\nkind = \"hold\"\npos_m = 0.0\n",
        )
        .unwrap_err();
        assert!(e.contains("clutch[0]"), "{e}");
        let e = Intent::from_toml(
            "deadman_at_s = 0.5\n[motion]\nkind = \"waypoints\"\npoints = [[2.0, 0.0], [1.0, 0.1]]\n",
        )
        .unwrap_err();
        assert!(e.contains("motion.points"), "{e}");
        let e = Intent::from_toml("deadman = \"never\"\n[motion]\nkind = \"hold\"\npos_m = nan\n")
            .unwrap_err();
        assert!(e.contains("motion.pos_m"), "{e}");
        // Embedded in a larger file, the same format.
        #[derive(Deserialize)]
        struct Outer {
            #[allow(dead_code)]
            intent: Intent,
        }
        let nested = format!(
            "[intent]\n{}",
            Intent::EXAMPLE_TOML.replace("[motion]", "[intent.motion]")
        );
        assert!(toml::from_str::<Outer>(&nested).is_ok());
    }

    #[test]
    fn the_demo_intent_runs_its_steps_in_order_and_bad_sequences_are_named() {
        let i = Intent::from_toml(include_str!("../../../deploy/demo/intent.toml")).unwrap();
        let at = |t: f64| i.at(t).0;
        assert_eq!(at(0.0), 0.0);
        assert!((at(6.5) - 0.05).abs() < 1e-12, "{}", at(6.5));
        assert!((at(13.0) + 0.045).abs() < 1e-12, "{}", at(13.0));
        // The sine takes over at 14 s from its centre, 80 mm amplitude at 0.5 Hz.
        assert!((at(14.0) + 0.09).abs() < 1e-12);
        assert!((at(14.5) - (-0.09 + 0.08)).abs() < 1e-12, "{}", at(14.5));
        assert!((at(15.5) - (-0.09 - 0.08)).abs() < 1e-12, "{}", at(15.5));
        assert!(i.deadman.pressed(0.7) && !i.deadman.pressed(0.6));
        assert_eq!(i.rearm_retry_s, Some(1.5));
        // It round-trips through the file format.
        assert_eq!(Intent::from_toml(&i.to_toml().unwrap()).unwrap(), i);
        let bad = |motion: &str| {
            Intent::from_toml(&format!("deadman_at_s = 0.5\n[motion]\n{motion}")).unwrap_err()
        };
        let e = bad("kind = \"sequence\"\nsteps = []\n");
        assert!(e.contains("motion.steps must not be empty"), "{e}");
        let e = bad(
            "kind = \"sequence\"\nsteps = [{ from_s = 2.0, motion = { kind = \"hold\", pos_m = 0.0 } }, { from_s = 1.0, motion = { kind = \"hold\", pos_m = 0.0 } }]\n",
        );
        assert!(e.contains("motion.steps from_s must not decrease"), "{e}");
        let e = bad(
            "kind = \"sequence\"\nsteps = [{ from_s = 0.0, motion = { kind = \"sine\", center_m = 0.0, amplitude_m = 0.1, freq_hz = -1.0 } }]\n",
        );
        assert!(e.contains("motion.steps[0].motion.freq_hz"), "{e}");
        let e = bad(
            "kind = \"sequence\"\nsteps = [{ from_s = 0.0, motion = { kind = \"hold\", pos_m = 0.0, speed = 1.0 } }]\n",
        );
        assert!(e.contains("speed"), "{e}");
    }

    #[test]
    fn invalid_config_names_the_key() {
        let bad = |cfg: SimConfig, key: &str| {
            let e = SimPhantom::new(cfg, hold(0.0)).unwrap_err();
            assert!(matches!(e, DeviceError::Config(_)), "{e}");
            assert!(e.to_string().contains(key), "{e} should name {key}");
        };
        let base = SimConfig::default;
        let hand = |h: HandConfig| SimConfig { hand: h, ..base() };
        bad(
            hand(HandConfig {
                mass_kg: -0.4,
                ..HandConfig::default()
            }),
            "hand.mass_kg",
        );
        bad(
            hand(HandConfig {
                stiffness_n_per_m: f64::NAN,
                ..HandConfig::default()
            }),
            "hand.stiffness_n_per_m",
        );
        bad(
            hand(HandConfig {
                off_axis_damping_n_s_per_m: -1.0,
                ..HandConfig::default()
            }),
            "hand.off_axis_damping_n_s_per_m",
        );
        bad(SimConfig { axis: 3, ..base() }, "axis");
        bad(
            SimConfig {
                substeps: 0,
                ..base()
            },
            "substeps",
        );
        bad(
            SimConfig {
                resolution_mm: 0.0,
                ..base()
            },
            "resolution_mm",
        );
        bad(
            SimConfig {
                backdrive_friction_n: f64::INFINITY,
                ..base()
            },
            "backdrive_friction_n",
        );
        bad(
            SimConfig {
                sensor_noise_mm: -0.1,
                ..base()
            },
            "sensor_noise_mm",
        );
        let e = SimPhantom::new(base(), hold(f64::NAN)).unwrap_err();
        assert!(e.to_string().contains("motion.pos_m"), "{e}");
        // TOML: defaults fill in, unknown keys are refused by name.
        let c: SimConfig = toml::from_str("axis = 1\n[hand]\nmass_kg = 0.5\n").unwrap();
        assert_eq!(c.axis, 1);
        assert_eq!(c.hand.mass_kg, 0.5);
        assert_eq!(c.hand.stiffness_n_per_m, 600.0);
        assert_eq!(c.resolution_mm, 0.007);
        let e = toml::from_str::<SimConfig>("axes = 1\n").unwrap_err();
        assert!(e.to_string().contains("axes"), "{e}");
        let e = toml::from_str::<SimConfig>("[hand]\ngrip = 1\n").unwrap_err();
        assert!(e.to_string().contains("grip"), "{e}");
        let round: SimConfig = toml::from_str(&toml::to_string(&base()).unwrap()).unwrap();
        assert_eq!(round, base());
        assert!(base().validate().is_ok());
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        #[test]
        fn random_forces_stay_finite_and_inside(
            axis in 0usize..3,
            hold_m in -1.0f64..1.0,
            steps in proptest::collection::vec(
                (-7.0f64..7.0, -7.0f64..7.0, -7.0f64..7.0, 1e-4f64..0.02),
                1..400,
            ),
            noise in prop_oneof![Just(0.0), 0.0f64..0.1],
            seed in any::<u64>(),
        ) {
            let cfg = SimConfig { axis, sensor_noise_mm: noise, seed, ..SimConfig::default() };
            let mut d = dev(cfg, hold(hold_m));
            let mut t = 0.0;
            for (fx, fy, fz, dt) in steps {
                d.command_force([fx, fy, fz]).unwrap();
                t += dt;
                let r = d.read(t).unwrap();
                let s = d.state();
                prop_assert!(r.pos_mm.iter().all(|p| p.is_finite()));
                prop_assert!(in_box(r.pos_mm), "{:?}", r.pos_mm);
                prop_assert!(s.pos_m.iter().chain(&s.vel_mps).chain(&s.hand_force_n).all(|v| v.is_finite()));
                prop_assert!(in_box(s.pos_m.map(|x| x * 1e3)), "{:?}", s.pos_m);
                let f = s.force_n;
                prop_assert!((f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt() <= 7.0 + 1e-9);
            }
        }
    }
}
