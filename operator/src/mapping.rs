//! Mapping from the haptic device to the slider (paper 5.4): one device axis (default X) onto
//! the stroke, with scale and offset; a clutch that indexes the device while its button is
//! held, with no jump on release; the deadman button; the setpoint limited to the stroke and
//! to a velocity bound; and the force along the robot's axis turned back into the device frame.
//! Device millimetres come in; SI metres go out. Pure: time and inputs are arguments.

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, above, finite, positive};

use crate::device::{BUTTON_1, BUTTON_2, DeviceReading, check_axis};

/// Mapping settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MappingConfig {
    /// Device axis that drives the slider: 0 = X (right), 1 = Y (up), 2 = Z (toward the user).
    pub axis: usize,
    /// Slider metres per device metre (negative reverses the direction; not zero).
    pub scale: f64,
    /// Slider position when the device axis is at its centre, before any clutching \[m\].
    pub offset_m: f64,
    /// Lowest setpoint sent \[m\] (the stroke starts at 0).
    pub stroke_min_m: f64,
    /// Highest setpoint sent \[m\] (the stroke ends at L = 1 m).
    pub stroke_max_m: f64,
    /// Fastest the setpoint may move [m/s].
    pub max_speed_mps: f64,
    /// Cut-off of the low-pass filter on the velocity feed-forward \[Hz\].
    pub velocity_cutoff_hz: f64,
    /// Button mask of the deadman (held = enable).
    pub deadman_button: u32,
    /// Button mask of the clutch (held = index: the slider stays, the device moves freely).
    pub clutch_button: u32,
}

impl Default for MappingConfig {
    fn default() -> Self {
        Self {
            axis: 0,
            scale: 1.0,
            offset_m: 0.5,
            stroke_min_m: 0.01,
            stroke_max_m: 0.99,
            max_speed_mps: 0.5,
            velocity_cutoff_hz: 30.0,
            deadman_button: BUTTON_1,
            clutch_button: BUTTON_2,
        }
    }
}

impl Validate for MappingConfig {
    /// Checks the settings; the error names the key.
    fn validate(&self) -> Result<(), Invalid> {
        check_axis("axis", self.axis)?;
        if !self.scale.is_finite() || self.scale == 0.0 {
            return Err(Invalid::new(
                "scale",
                format!("must be finite and non-zero, got {}", self.scale),
            ));
        }
        finite("offset_m", self.offset_m)?;
        above(
            "stroke_max_m",
            self.stroke_max_m,
            "stroke_min_m",
            self.stroke_min_m,
        )?;
        positive("max_speed_mps", self.max_speed_mps)?;
        positive("velocity_cutoff_hz", self.velocity_cutoff_hz)?;
        if self.deadman_button == 0 {
            return Err(Invalid::new(
                "deadman_button",
                "button mask must be non-zero",
            ));
        }
        if self.clutch_button == 0 {
            return Err(Invalid::new(
                "clutch_button",
                "button mask must be non-zero",
            ));
        }
        if self.deadman_button & self.clutch_button != 0 {
            return Err(Invalid::new(
                "clutch_button",
                "must not share a button with deadman_button",
            ));
        }
        Ok(())
    }
}

/// One tick's setpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Slider position setpoint \[m\].
    pub pos_m: f64,
    /// Velocity feed-forward (low-passed setpoint rate) [m/s].
    pub vel_mps: f64,
    /// Deadman held.
    pub deadman: bool,
    /// Clutch held (indexing: the setpoint stays where it was).
    pub clutch: bool,
    /// The stroke or the velocity bound cut the setpoint this tick.
    pub limited: bool,
    /// The device position along the mapped axis \[m\].
    pub device_m: f64,
}

/// The mapping's state: the current offset (moved by clutching), the last setpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Mapping {
    cfg: MappingConfig,
    offset_m: f64,
    last: Option<Setpoint>,
    vel_mps: f64,
}

impl Mapping {
    /// A fresh mapping; `cfg` must have passed [`MappingConfig::validate`] (values that did
    /// not are sanitised, never trusted).
    pub fn new(cfg: MappingConfig) -> Self {
        Self {
            offset_m: cfg.offset_m,
            cfg,
            last: None,
            vel_mps: 0.0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &MappingConfig {
        &self.cfg
    }

    /// The current offset (the slider position at device centre, after clutching) \[m\].
    pub fn offset_m(&self) -> f64 {
        self.offset_m
    }

    /// Where the device at `device_m` would put the slider, unlimited [m].
    fn target_m(&self, device_m: f64) -> f64 {
        self.offset_m + self.cfg.scale * device_m
    }

    /// One tick of `dt_s` with a device reading.
    pub fn step(&mut self, dt_s: f64, reading: &DeviceReading) -> Setpoint {
        let axis = self.cfg.axis.min(2);
        let raw_mm = reading.pos_mm[axis];
        let device_m = if raw_mm.is_finite() {
            raw_mm * 1e-3
        } else {
            // A non-finite reading holds the last device position (and so the setpoint).
            self.last.map_or(0.0, |s| s.device_m)
        };
        let deadman = reading.buttons & self.cfg.deadman_button != 0;
        let clutch = reading.buttons & self.cfg.clutch_button != 0;
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s.min(0.1)
        } else {
            0.0
        };
        let (lo, hi) = (self.cfg.stroke_min_m, self.cfg.stroke_max_m);
        let prev = self.last.map(|s| s.pos_m);
        let (pos_m, limited) = if clutch {
            // Indexing: the slider stays; on release the offset makes the device's new
            // position map to where the slider is, so nothing jumps.
            let here = prev.unwrap_or_else(|| self.target_m(device_m).clamp(lo, hi));
            self.offset_m = here - self.cfg.scale * device_m;
            (here, false)
        } else {
            let target = self.target_m(device_m);
            let in_stroke = target.clamp(lo, hi);
            match prev {
                None => (in_stroke, in_stroke != target),
                Some(p) => {
                    let max_step = self.cfg.max_speed_mps * dt;
                    let next = p + (in_stroke - p).clamp(-max_step, max_step);
                    (next, next != target)
                }
            }
        };
        let rate = match prev {
            Some(p) if dt > 0.0 => (pos_m - p) / dt,
            _ => 0.0,
        };
        if dt > 0.0 {
            let a = 1.0 - (-std::f64::consts::TAU * self.cfg.velocity_cutoff_hz * dt).exp();
            self.vel_mps += a * (rate - self.vel_mps);
        }
        let sp = Setpoint {
            pos_m,
            vel_mps: self.vel_mps,
            deadman,
            clutch,
            limited,
            device_m,
        };
        self.last = Some(sp);
        sp
    }

    /// The force to command in the device frame for a force along the slider's axis
    /// `slider_force_n` (positive towards +x of the slider): along the mapped axis, with the
    /// scale's sign, so that a force opposing the slider's penetration opposes the hand's
    /// motion that causes it.
    pub fn device_force(&self, slider_force_n: f64) -> [f64; 3] {
        let mut f = [0.0; 3];
        f[self.cfg.axis.min(2)] = slider_force_n * self.cfg.scale.signum();
        f
    }
}

/// The deadman as sent to the robot: the stylus button, counted only while the operator's
/// enable is set, the device has no fault, and the button has been seen released since the
/// last device fault (and since start). A fault must not fake the robot's deliberate
/// release → press re-arm edge; a button held throughout never arms. (Setting the enable —
/// the UI's arm key — is a deliberate act of its own and may produce the edge.)
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeadmanGate {
    released_seen: bool,
}

impl DeadmanGate {
    /// One tick: returns the deadman to send.
    pub fn step(&mut self, button: bool, enabled: bool, device_fault: bool) -> bool {
        if device_fault {
            self.released_seen = false;
        } else if !button {
            self.released_seen = true;
        }
        button && enabled && !device_fault && self.released_seen
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x_mm: f64, buttons: u32) -> DeviceReading {
        DeviceReading {
            pos_mm: [x_mm, 3.0, -4.0],
            buttons,
        }
    }

    #[test]
    fn maps_mm_to_metres_with_scale_and_offset() {
        let mut m = Mapping::new(MappingConfig {
            scale: 2.0,
            ..MappingConfig::default()
        });
        let s = m.step(1e-3, &at(10.0, BUTTON_1));
        assert!((s.pos_m - 0.52).abs() < 1e-12 && s.deadman && !s.clutch && !s.limited);
        let mut y = Mapping::new(MappingConfig {
            axis: 1,
            ..MappingConfig::default()
        });
        assert!((y.step(1e-3, &at(10.0, 0)).pos_m - 0.503).abs() < 1e-12);
    }

    #[test]
    fn limits_to_the_stroke_and_the_speed() {
        let mut m = Mapping::new(MappingConfig::default());
        assert_eq!(m.step(1e-3, &at(0.0, 0)).pos_m, 0.5);
        // A 100 mm jump in one tick moves the setpoint by at most 0.5 mm.
        let s = m.step(1e-3, &at(100.0, 0));
        assert!((s.pos_m - 0.5005).abs() < 1e-12 && s.limited);
        let mut last = s.pos_m;
        for _ in 0..2000 {
            let s = m.step(1e-3, &at(1000.0, 0));
            assert!(s.pos_m - last <= 0.0005 + 1e-12);
            last = s.pos_m;
        }
        assert_eq!(last, 0.99, "held at the stroke's end");
        assert!((m.step(1e-3, &at(1000.0, 0)).vel_mps).abs() < 1e-3);
    }

    #[test]
    fn clutch_indexes_without_a_jump() {
        let mut m = Mapping::new(MappingConfig::default());
        let s0 = m.step(1e-3, &at(20.0, BUTTON_1));
        assert!((s0.pos_m - 0.52).abs() < 1e-12);
        // Hold the clutch and move the device back 50 mm: the setpoint stays.
        for k in 1..=50 {
            let s = m.step(1e-3, &at(20.0 - k as f64, BUTTON_1 | BUTTON_2));
            assert!((s.pos_m - 0.52).abs() < 1e-12 && s.clutch);
        }
        // Release: no jump; then the device moves the slider from there.
        let s = m.step(1e-3, &at(-30.0, BUTTON_1));
        assert!((s.pos_m - 0.52).abs() < 1e-12, "{}", s.pos_m);
        let s = m.step(1e-3, &at(-29.9, BUTTON_1));
        assert!((s.pos_m - 0.5201).abs() < 1e-9);
        assert!((m.offset_m() - 0.55).abs() < 1e-9);
    }

    #[test]
    fn non_finite_reading_holds() {
        let mut m = Mapping::new(MappingConfig::default());
        m.step(1e-3, &at(10.0, 0));
        let s = m.step(1e-3, &at(f64::NAN, 0));
        assert!((s.pos_m - 0.51).abs() < 1e-12 && s.pos_m.is_finite() && s.vel_mps.is_finite());
    }

    #[test]
    fn force_follows_the_axis_and_the_scale_sign() {
        let m = Mapping::new(MappingConfig::default());
        assert_eq!(m.device_force(-3.0), [-3.0, 0.0, 0.0]);
        let r = Mapping::new(MappingConfig {
            axis: 2,
            scale: -0.5,
            ..MappingConfig::default()
        });
        assert_eq!(r.device_force(-3.0), [0.0, 0.0, 3.0]);
    }

    #[test]
    fn deadman_gate_needs_a_release_after_a_fault() {
        let mut g = DeadmanGate::default();
        // Held from the start: never counts.
        assert!(!(0..10).any(|_| g.step(true, true, false)));
        // Released, then pressed: counts.
        assert!(!g.step(false, true, false));
        assert!(g.step(true, true, false));
        // A one-tick device fault, button still held: no false → true edge after it.
        assert!(!g.step(true, true, true));
        assert!(!(0..10).any(|_| g.step(true, true, false)));
        // Release and press again: counts.
        assert!(!g.step(false, true, false));
        assert!(g.step(true, true, false));
        // The enable gates it.
        assert!(!g.step(true, false, false));
        assert!(g.step(true, true, false));
    }

    #[test]
    fn bad_settings_are_named() {
        for (c, key) in [
            (
                MappingConfig {
                    axis: 3,
                    ..MappingConfig::default()
                },
                "axis",
            ),
            (
                MappingConfig {
                    scale: 0.0,
                    ..MappingConfig::default()
                },
                "scale",
            ),
            (
                MappingConfig {
                    stroke_max_m: 0.0,
                    ..MappingConfig::default()
                },
                "stroke_max_m",
            ),
            (
                MappingConfig {
                    max_speed_mps: f64::NAN,
                    ..MappingConfig::default()
                },
                "max_speed_mps",
            ),
            (
                MappingConfig {
                    clutch_button: BUTTON_1,
                    ..MappingConfig::default()
                },
                "clutch_button",
            ),
        ] {
            assert_eq!(c.validate().unwrap_err().key, key);
        }
        assert!(MappingConfig::default().validate().is_ok());
    }
}
