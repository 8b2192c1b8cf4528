//! The operator station's configuration file (`deploy/config/operator.toml`).

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, in_range, positive};
use teleop_common::link::monitor::MonitorConfig;

use crate::force::ForceConfig;

/// The operator station.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OperatorConfig {
    /// Rig name: keys are `teleop/<rig>/...`.
    pub rig: String,
    /// Loop period [ms].
    pub period_ms: f64,
    /// Status line period on stdout [s].
    pub status_period_s: f64,
    /// Force rendering.
    pub force: ForceConfig,
    /// Operator-side link monitor.
    pub monitor: MonitorConfig,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        Self {
            rig: "rig1".into(),
            period_ms: 1.0,
            status_period_s: 1.0,
            force: ForceConfig::default(),
            monitor: MonitorConfig::default(),
        }
    }
}

impl Validate for OperatorConfig {
    fn validate(&self) -> Result<(), Invalid> {
        teleop_common::keys::check_rig(&self.rig)
            .map_err(|e| Invalid::new("rig", e.to_string()))?;
        in_range("period_ms", self.period_ms, 0.1, 100.0)?;
        positive("status_period_s", self.status_period_s)?;
        let f = &self.force;
        positive("force.scale_down", f.scale_down)?;
        positive("force.limit_n", f.limit_n)?;
        positive("force.continuous_n", f.continuous_n)?;
        positive("force.rate_n_per_s", f.rate_n_per_s)?;
        positive("force.stale_ms", f.stale_ms)?;
        self.monitor
            .validate()
            .map_err(|e| Invalid::new(format!("monitor.{}", e.field), e.reason))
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
        ] {
            let e = parse_toml::<OperatorConfig>(t, "x")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{t}: {e}");
        }
    }
}
