//! The tuner's configuration file (`deploy/config/tuner.toml`): optimiser parameters, gain
//! bounds, filtration and switch. Every key optional, unknown keys refused.

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, in_range};

use super::cost::GainBounds;
use super::filtration::FiltrationConfig;
use super::optim::{Algo, AlgoParams, BfPsoParams, BfoParams, PsoParams};
use super::switch::SwitchConfig;

/// The tuner file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TunerConfig {
    /// BF-PSO parameters.
    pub bfpso: BfPsoParams,
    /// Plain PSO parameters (baseline).
    pub pso: PsoParams,
    /// Plain BFO parameters (baseline).
    pub bfo: BfoParams,
    /// Search bounds on K1, K2, K3.
    pub bounds: GainBounds,
    /// Filtration bounds.
    pub filtration: FiltrationConfig,
    /// Intelligent switch.
    pub switch: SwitchConfig,
}

impl TunerConfig {
    /// The parameters of `algo` from this file.
    pub fn algo_params(&self, algo: Algo) -> AlgoParams {
        match algo {
            Algo::BfPso => AlgoParams::BfPso(self.bfpso.clone()),
            Algo::Pso => AlgoParams::Pso(self.pso.clone()),
            Algo::Bfo => AlgoParams::Bfo(self.bfo.clone()),
        }
    }
}

impl Validate for TunerConfig {
    fn validate(&self) -> Result<(), Invalid> {
        for algo in Algo::ALL {
            self.algo_params(algo)
                .validate()
                .map_err(|e| e.prefixed(algo.name()))?;
        }
        self.bounds.validate().map_err(|e| e.prefixed("bounds"))?;
        self.filtration
            .validate()
            .map_err(|e| e.prefixed("filtration"))?;
        self.switch.validate().map_err(|e| e.prefixed("switch"))
    }
}

/// The bounds of a tuner window's length \[s\], live (`[tuner] window_s`) and offline
/// (`tune --window-s`): at least 0.1 s (100 ticks, enough for the shadow's ISE to say
/// something about the gains), at most 10 minutes.
pub fn check_window_s(key: &str, window_s: f64) -> Result<(), Invalid> {
    in_range(key, window_s, 0.1, 600.0)
}

/// The bounds of the first window of motion's length \[s\]: 0 (off), or within [0.05, 600].
pub fn check_onset_window_s(key: &str, onset_window_s: f64) -> Result<(), Invalid> {
    if onset_window_s == 0.0 {
        return Ok(());
    }
    in_range(key, onset_window_s, 0.05, 600.0).map_err(|_| {
        Invalid::new(
            key,
            format!("must be 0 (off) or within [0.05, 600] s, got {onset_window_s}"),
        )
    })
}

/// A search's budget: at least one evaluation.
pub fn check_budget(key: &str, budget_evals: usize) -> Result<(), Invalid> {
    if budget_evals == 0 {
        return Err(Invalid::new(key, "must be at least 1"));
    }
    Ok(())
}

/// The shipped tuner file, which lists every default.
pub const DEFAULT_TUNER_TOML: &str = include_str!("../../../deploy/config/tuner.toml");

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::config::parse_toml;

    #[test]
    fn shipped_file_lists_exactly_the_defaults() {
        let c: TunerConfig = parse_toml(DEFAULT_TUNER_TOML, "tuner.toml").unwrap();
        assert_eq!(c, TunerConfig::default());
    }

    #[test]
    fn bad_values_are_named() {
        let e = parse_toml::<TunerConfig>("[bfpso]\ns = 3\n", "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("bfpso"), "{e}");
        let e = parse_toml::<TunerConfig>(
            "[bounds]\nlo = [1.0, 0.0, 0.0]\nhi = [0.5, 1.0, 1.0]\n",
            "t",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("bounds.hi[0]"), "{e}");
        let e = parse_toml::<TunerConfig>("[switch]\nblend = 1.0\n", "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("blend"), "{e}");
    }
}
