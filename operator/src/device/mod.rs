//! The haptic device layer: one trait, [`HapticDevice`], with a simulated PHANTOM Premium 1.5
//! (and a model of the operator's hand) and the OpenHaptics HD API (libHD, loaded at run time)
//! behind it. Device units live here and only here: positions in millimetres and forces in
//! newtons in the device's own frame (+X right, +Y up, +Z toward the user, MODEL.md §4);
//! [`crate::mapping`] turns them into SI setpoints.

pub mod hd;
pub mod sim;

use teleop_common::config::Invalid;

/// Button bit of the stylus's first (primary) button, as `HD_DEVICE_BUTTON_1`.
pub const BUTTON_1: u32 = 1 << 0;
/// Button bit of the stylus's second button, as `HD_DEVICE_BUTTON_2`.
pub const BUTTON_2: u32 = 1 << 1;

/// Checks that `axis` names a device axis: 0 = X, 1 = Y, 2 = Z (the mapping's axis and the
/// simulated hand's, which is set to it).
pub fn check_axis(key: &str, axis: usize) -> Result<(), Invalid> {
    if axis > 2 {
        return Err(Invalid::new(
            key,
            format!("must be 0 (X), 1 (Y) or 2 (Z), got {axis}"),
        ));
    }
    Ok(())
}

/// What a device can do, in device units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceLimits {
    /// Lower corner of the usable workspace box \[mm\].
    pub workspace_min_mm: [f64; 3],
    /// Upper corner of the usable workspace box \[mm\].
    pub workspace_max_mm: [f64; 3],
    /// Nominal position resolution \[mm\].
    pub resolution_mm: f64,
    /// Largest force the station will command (the paper's 7 N cap) \[N\].
    pub max_force_n: f64,
    /// Force the device sustains continuously (PHANTOM Premium 1.5: 6.2 N) \[N\].
    pub continuous_force_n: f64,
}

impl DeviceLimits {
    /// PHANTOM Premium 1.5 (MODEL.md §4): 381 W × 267 H × 191 D mm about the centre,
    /// 0.007 mm, 6.2 N continuous, 7 N commanded at most.
    pub const PHANTOM_PREMIUM_1_5: DeviceLimits = DeviceLimits {
        workspace_min_mm: [-190.5, -133.5, -95.5],
        workspace_max_mm: [190.5, 133.5, 95.5],
        resolution_mm: 0.007,
        max_force_n: 7.0,
        continuous_force_n: 6.2,
    };
}

/// One reading of the device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceReading {
    /// Stylus tip position in the device frame \[mm\].
    pub pos_mm: [f64; 3],
    /// Pressed buttons ([`BUTTON_1`], [`BUTTON_2`], ...).
    pub buttons: u32,
}

/// Why the device could not be used.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// The driver library could not be loaded.
    #[error("haptic driver library not found or not loadable (looked for {looked_for}): {reason}")]
    Library {
        /// What was tried, e.g. `libHD.so`, `/opt/OpenHaptics/lib/libHD.so`.
        looked_for: String,
        /// The loader's message.
        reason: String,
    },
    /// A symbol the driver needs is missing from the library.
    #[error("haptic driver library {library} has no symbol `{symbol}`")]
    Symbol {
        /// The library.
        library: String,
        /// The missing symbol.
        symbol: &'static str,
    },
    /// The driver reported an error.
    #[error("haptic driver: {call} failed: error {code:#06x} ({name}), internal {internal}")]
    Driver {
        /// The call that failed, e.g. `hdInitDevice("Default PHANToM")`.
        call: String,
        /// `HDErrorInfo::errorCode`.
        code: u32,
        /// The code's name, e.g. `HD_COMM_ERROR`.
        name: &'static str,
        /// `HDErrorInfo::internalErrorCode`.
        internal: i32,
    },
    /// The device stopped answering (servo loop stalled or ended).
    #[error("haptic device stopped: {0}")]
    Stopped(String),
    /// Bad settings.
    #[error("haptic device settings: {0}")]
    Config(Invalid),
    /// One process opens one HD device at a time (the HD scheduler is process-wide).
    #[error(
        "an HD device is already open in this process (the HD scheduler is process-wide; drop it first)"
    )]
    AlreadyOpen,
}

/// A haptic device: the operator loop reads it and commands a force once per tick.
///
/// Implementations do no blocking I/O in [`read`](Self::read) or
/// [`command_force`](Self::command_force): a hardware driver exchanges values with its own
/// servo thread through wait-free cells, a simulated device integrates its model.
pub trait HapticDevice: Send {
    /// A short name for logs, e.g. `simulated PHANTOM Premium 1.5`.
    fn name(&self) -> &str;
    /// What the device can do.
    fn limits(&self) -> DeviceLimits;
    /// The newest reading at station time `t_s` (a simulated device advances its model to
    /// `t_s` under the force last commanded).
    fn read(&mut self, t_s: f64) -> Result<DeviceReading, DeviceError>;
    /// The force to render from now on, in the device frame \[N\]. The device clamps its
    /// magnitude to [`DeviceLimits::max_force_n`]; non-finite components count as zero.
    fn command_force(&mut self, force_n: [f64; 3]) -> Result<(), DeviceError>;
    /// What the station's display shows the operator, once per tick after [`read`]
    /// (`robot_armed`: the newest robot state is Armed or SpeedLimited). A real device ignores
    /// it (the default); the simulated hand reacts to it as an operator watching the display
    /// would (see `sim::Intent::rearm_retry_s`).
    ///
    /// [`read`]: HapticDevice::read
    fn observe_robot(&mut self, robot_armed: bool) {
        let _ = robot_armed;
    }
}

/// Clamps a force vector's magnitude to `max_n`, with non-finite components taken as zero.
pub fn clamp_force(force_n: [f64; 3], max_n: f64) -> [f64; 3] {
    let f = force_n.map(|c| if c.is_finite() { c } else { 0.0 });
    let mag = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
    if mag > max_n && mag > 0.0 {
        let k = max_n / mag;
        f.map(|c| c * k)
    } else {
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamp_keeps_direction_and_drops_nan() {
        let f = clamp_force([3.0, 4.0, 0.0], 2.5);
        assert!((f[0] - 1.5).abs() < 1e-12 && (f[1] - 2.0).abs() < 1e-12);
        assert_eq!(
            clamp_force([f64::NAN, 1.0, f64::INFINITY], 7.0),
            [0.0, 1.0, 0.0]
        );
        assert_eq!(clamp_force([1.0, 0.0, 0.0], 7.0), [1.0, 0.0, 0.0]);
    }
}
