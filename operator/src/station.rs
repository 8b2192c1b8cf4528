//! The operator station's configuration file (`deploy/config/operator.toml`).

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, in_range, positive};
use teleop_common::link::monitor::MonitorConfig;

use crate::device::hd::HdConfig;
use crate::device::sim::SimConfig;
use crate::force::ForceConfig;
use crate::mapping::MappingConfig;
use crate::passivity::PassivityConfig;

/// Which haptic device the station drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DeviceKind {
    /// The simulated PHANTOM Premium 1.5 with a model of the operator's hand.
    Simulated,
    /// A real device through OpenHaptics (libHD, loaded at run time).
    Openhaptics,
}

/// The haptic device.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeviceSection {
    /// `simulated` or `openhaptics`.
    pub kind: DeviceKind,
    /// The simulated PHANTOM (its axis is the mapping's).
    pub simulated: SimConfig,
    /// OpenHaptics.
    pub openhaptics: HdConfig,
}

impl Default for DeviceSection {
    fn default() -> Self {
        Self {
            kind: DeviceKind::Simulated,
            simulated: SimConfig::default(),
            openhaptics: HdConfig::default(),
        }
    }
}

impl Validate for DeviceSection {
    /// Both devices' settings (the one not used too: a file is right or wrong as a whole).
    fn validate(&self) -> Result<(), Invalid> {
        self.simulated.validate_in("simulated")?;
        self.openhaptics.validate_in("openhaptics")
    }
}

/// The operator station.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OperatorConfig {
    /// Rig name: keys are `teleop/<rig>/...`.
    pub rig: String,
    /// Loop period \[ms\].
    pub period_ms: f64,
    /// SCHED_FIFO priority of the loop thread, 1–99 (0: normal scheduling). Refused (no
    /// CAP_SYS_NICE / RLIMIT_RTPRIO): a warning, and the loop runs at normal priority.
    pub rt_priority: u8,
    /// Status line period on stdout \[s\].
    pub status_period_s: f64,
    /// Most time from a stop request to the exit \[ms\]: the loop's last command (deadman
    /// released) goes out at once, then the threads, the recording and the Zenoh session get
    /// this long, and the station exits without what has not finished.
    pub exit_ms: f64,
    /// The haptic device.
    pub device: DeviceSection,
    /// Device → slider mapping.
    pub mapping: MappingConfig,
    /// Force rendering.
    pub force: ForceConfig,
    /// Passivity observer and controller.
    pub passivity: PassivityConfig,
    /// Operator-side link monitor.
    pub monitor: MonitorConfig,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        Self {
            rig: "rig1".into(),
            period_ms: 1.0,
            rt_priority: 70,
            status_period_s: 1.0,
            exit_ms: 500.0,
            device: DeviceSection::default(),
            mapping: MappingConfig::default(),
            force: ForceConfig::default(),
            passivity: PassivityConfig::default(),
            monitor: MonitorConfig::default(),
        }
    }
}

impl Validate for OperatorConfig {
    fn validate(&self) -> Result<(), Invalid> {
        teleop_common::keys::check_rig(&self.rig)
            .map_err(|e| Invalid::new("rig", e.to_string()))?;
        in_range("period_ms", self.period_ms, 0.1, 100.0)?;
        if self.rt_priority > 99 {
            return Err(Invalid::new(
                "rt_priority",
                format!("must be 0 (normal) to 99, got {}", self.rt_priority),
            ));
        }
        positive("status_period_s", self.status_period_s)?;
        in_range("exit_ms", self.exit_ms, 50.0, 60_000.0)?;
        self.force.validate_in("force")?;
        self.mapping.validate_in("mapping")?;
        self.passivity.validate_in("passivity")?;
        self.device.validate_in("device")?;
        self.monitor.validate_in("monitor")
    }
}

/// The shipped operator station file, which lists every default.
pub const DEFAULT_OPERATOR_TOML: &str = include_str!("../../deploy/config/operator.toml");

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::config::parse_toml;

    #[test]
    fn shipped_file_lists_exactly_the_defaults() {
        let c: OperatorConfig = parse_toml(DEFAULT_OPERATOR_TOML, "operator.toml").unwrap();
        assert_eq!(c, OperatorConfig::default());
    }

    #[test]
    fn bad_values_are_named() {
        for (t, key) in [
            ("[force]\nlimit_n = -7.0\n", "force.limit_n"),
            ("[forces]\n", "forces"),
            ("rig = ''\n", "rig"),
            ("[mapping]\nscale = 0.0\n", "mapping.scale"),
            (
                "[passivity]\nmin_speed_mps = 0.0\n",
                "passivity.min_speed_mps",
            ),
            ("[device.simulated.hand]\nmass_kg = -1.0\n", "mass_kg"),
            ("[device]\nkind = 'falcon'\n", "kind"),
        ] {
            let e = parse_toml::<OperatorConfig>(t, "x")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{t}: {e}");
        }
    }
}
