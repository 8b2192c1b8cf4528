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
//!
//! The scripted hand's [`Intent`] (motion, buttons, the patient re-press) is in `intent`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, non_negative, positive};

use super::{
    BUTTON_1, DeviceError, DeviceLimits, DeviceReading, HapticDevice, check_axis, clamp_force,
};
use crate::script::Deadman;

mod intent;
#[cfg(test)]
mod tests;

pub use self::intent::{BUILTIN_RETRY_S, Intent, MAX_RETRIES, RETRY_RELEASE_S};

/// Longest integration step \[s\]: `read` intervals longer than `substeps × MAX_STEP_S` get more
/// substeps.
pub const MAX_STEP_S: f64 = 0.25e-3;

/// Longest stretch of time one `read` integrates \[s\]: after a longer gap only the last
/// `MAX_GAP_S` before `t_s` is integrated (at most 400 steps), so a stalled caller never hangs.
pub const MAX_GAP_S: f64 = 0.1;

/// The operator's hand and the device's moving mass: a mass–spring–damper per device axis that
/// follows the scripted intent and yields to the rendered force.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandConfig {
    /// Moving mass: hand + PHANTOM arm at the tip \[kg\]. Default 0.4.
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

impl Validate for HandConfig {
    /// Checks every value; the error names the bad key (`mass_kg`, ...).
    fn validate(&self) -> Result<(), Invalid> {
        positive("mass_kg", self.mass_kg)?;
        non_negative("stiffness_n_per_m", self.stiffness_n_per_m)?;
        non_negative("damping_n_s_per_m", self.damping_n_s_per_m)?;
        non_negative(
            "off_axis_stiffness_n_per_m",
            self.off_axis_stiffness_n_per_m,
        )?;
        non_negative(
            "off_axis_damping_n_s_per_m",
            self.off_axis_damping_n_s_per_m,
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
    /// Back-drive (Coulomb) friction of the device \[N\]. Default 0.2 (MODEL.md §4).
    pub backdrive_friction_n: f64,
    /// Speed over which the friction rises to its full value, `F·tanh(|v| / this)` [m/s].
    /// Default 0.001 (1 mm/s). Below it friction acts like a damper of
    /// `backdrive_friction_n / friction_smoothing_mps` (200 N·s/m by default): a steady force
    /// `F` under the friction creeps at `friction_smoothing_mps · atanh(F / friction)`
    /// (0.55 mm/s for 0.1 N against 0.2 N).
    pub friction_smoothing_mps: f64,
    /// Position resolution of the reading \[mm\]: every reading is a multiple of it. Default
    /// 0.007 (MODEL.md §4).
    pub resolution_mm: f64,
    /// Least number of integration steps per `read` interval (more are taken to keep each step
    /// ≤ [`MAX_STEP_S`]). Default 4 (0.25 ms at a 1 kHz read). 1 to 1000.
    pub substeps: u32,
    /// Standard deviation of Gaussian sensor noise added to each reading's axes \[mm\] before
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

impl Validate for SimConfig {
    /// Checks every value; the error names the bad key (`axis`, `hand.mass_kg`, ...).
    fn validate(&self) -> Result<(), Invalid> {
        check_axis("axis", self.axis)?;
        non_negative("backdrive_friction_n", self.backdrive_friction_n)?;
        positive("friction_smoothing_mps", self.friction_smoothing_mps)?;
        positive("resolution_mm", self.resolution_mm)?;
        if !(1..=1000).contains(&self.substeps) {
            return Err(Invalid::new(
                "substeps",
                format!("must be 1 to 1000, got {}", self.substeps),
            ));
        }
        non_negative("sensor_noise_mm", self.sensor_noise_mm)?;
        self.hand.validate_in("hand")
    }
}

/// The simulated device's state, for tests and recordings (SI units, device frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SimState {
    /// Model time \[s\] (the last `read` that advanced it).
    pub t_s: f64,
    /// Stylus tip position \[m\] (unquantised, no noise).
    pub pos_m: [f64; 3],
    /// Stylus tip velocity [m/s].
    pub vel_mps: [f64; 3],
    /// Where the operator's hand wants the tip on the mapped axis at `t_s` \[m\].
    pub intent_pos_m: f64,
    /// Force the device renders (the last command, clamped) \[N\].
    pub force_n: [f64; 3],
    /// Force of the hand's grip on the tip in the last step \[N\] (springs and dampers only).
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
        intent
            .validate()
            .map_err(|e| DeviceError::Config(e.prefixed("intent")))?;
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
