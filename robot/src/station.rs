//! The robot station's configuration file (`deploy/config/robot.toml`).

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, in_range, positive};

use crate::identify::online::OnlineConfig;
use crate::tuning::config::{check_budget, check_onset_window_s, check_window_s};
use crate::tuning::optim::Algo;
use teleop_common::link::monitor::MonitorConfig;

use crate::control::PidConfig;
use crate::control::damping::DampingConfig;
use crate::control::safety::SafetyConfig;
use crate::control::servo::StopServoConfig;
use crate::control::shutdown::ShutdownConfig;

/// Settings of the 1 kHz loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopSettings {
    /// Control period \[ms\].
    pub period_ms: f64,
    /// SCHED_FIFO priority of the loop thread, 1..=99; 0 keeps normal scheduling.
    pub rt_priority: u8,
    /// Lock all memory (mlockall) so the loop never page-faults.
    pub lock_memory: bool,
}

impl Default for LoopSettings {
    fn default() -> Self {
        Self {
            period_ms: 1.0,
            rt_priority: 80,
            lock_memory: true,
        }
    }
}

impl Validate for LoopSettings {
    fn validate(&self) -> Result<(), Invalid> {
        in_range("period_ms", self.period_ms, 0.1, 100.0)?;
        if self.rt_priority > 99 {
            return Err(Invalid::new(
                "rt_priority",
                format!("must be 0..=99, got {}", self.rt_priority),
            ));
        }
        Ok(())
    }
}

/// Which optimiser the live tuner runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TunerAlgo {
    /// BF-PSO, the paper's tuner.
    #[serde(rename = "bfpso")]
    BfPso,
    /// Plain PSO (baseline).
    Pso,
    /// Plain BFO (baseline).
    Bfo,
    /// No search: the windows are only recorded and the linear gains stay.
    None,
}

impl TunerAlgo {
    /// The optimiser to run, if any.
    pub fn search(self) -> Option<Algo> {
        match self {
            Self::BfPso => Some(Algo::BfPso),
            Self::Pso => Some(Algo::Pso),
            Self::Bfo => Some(Algo::Bfo),
            Self::None => None,
        }
    }
}

/// Settings of the live tuner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiveTuner {
    /// Run the tuner at all.
    pub enabled: bool,
    /// bfpso | pso | bfo | none.
    pub algo: TunerAlgo,
    /// Window length T \[s\].
    pub window_s: f64,
    /// Length of the first window after the reference starts to move from rest (within 0.1
    /// mm for 0.3 s, or the station's start) \[s\]: the first better gains then reach the
    /// loop inside the first window of motion. 0, or `window_s` and more, keeps every
    /// window whole.
    pub onset_window_s: f64,
    /// Most evaluations per search.
    pub budget: usize,
    /// Each search's share of a window, in [0, 1): its budget is what the last searches'
    /// evaluation rate (wall time, the rests of `busy_frac` included) fits into this fraction
    /// of `window_s`, at most `budget`, so that the search ends before the next window does
    /// and every window is judged. Each search starts from the current gains and the last
    /// one's best. 0: every search has `budget`, and windows that end during one are
    /// skipped.
    pub pace: f64,
    /// Threads for the shadow's batches. Default 1: leave the other cores to the loop, the
    /// link and the recorder. Priorities do not protect them when every core is busy on a
    /// VM with a CPU quota: the host freezes the whole VM until the next quota period, which
    /// can outlast the 20 ms stale-command limit whatever the threads' priorities (figures:
    /// docs/MEASUREMENTS.md).
    pub threads: usize,
    /// Most of the wall time the search may be busy, in (0, 1]: after each batch of shadow
    /// runs it rests so that busy / (busy + rest) ≤ this. Default 0.5: with the loop, the
    /// link and the recorder the robot then needs about one core, so it stays under a VM's
    /// CPU quota, past which the host freezes the whole VM. 1.0 on a machine with cores to
    /// spare.
    pub busy_frac: f64,
    /// Seed of the searches.
    pub seed: u64,
    /// Optimiser, bounds, filtration and switch settings: a tuner file (like
    /// `deploy/config/tuner.toml`); its defaults when absent.
    pub search_file: Option<String>,
    /// The shadow simulator's plant file (e.g. `identify`'s `identified.toml`), apart from
    /// the rig's; the rig's nominal parameters when absent.
    pub shadow_params: Option<String>,
    /// Re-identify the shadow online from the station's own measurements (a background
    /// thread with a CPU budget of its own, `busy_frac` as the search's; the shadow's parameters swapped only
    /// when the posterior has moved and the new model predicts the last window better).
    /// Needs `[ranges]` for the leakages and kv in the shadow's plant file.
    pub reidentify: bool,
    /// Length of each re-identification window \[s\], at least 1 (it is cut into 1 s
    /// segments).
    pub reid_window_s: f64,
    /// Re-identification forgetting factor λ in (0, 1]: the last posterior's covariance is
    /// divided by it before each window.
    pub reid_forgetting: f64,
    /// The smallest relative change of a re-identified parameter that swaps the shadow's,
    /// in [0, 1).
    pub reid_min_change: f64,
}

impl LiveTuner {
    /// The online re-identification settings, if it is on.
    pub fn online(&self) -> Option<OnlineConfig> {
        self.reidentify.then(|| OnlineConfig {
            window_s: self.reid_window_s,
            forgetting: self.reid_forgetting,
            min_change: self.reid_min_change,
            ..OnlineConfig::default()
        })
    }
}

impl Default for LiveTuner {
    fn default() -> Self {
        Self {
            enabled: true,
            algo: TunerAlgo::BfPso,
            window_s: 2.0,
            onset_window_s: 1.0,
            budget: 2000,
            pace: 0.6,
            threads: 1,
            busy_frac: 0.5,
            seed: 1,
            search_file: None,
            shadow_params: None,
            reidentify: false,
            reid_window_s: OnlineConfig::default().window_s,
            reid_forgetting: OnlineConfig::default().forgetting,
            reid_min_change: OnlineConfig::default().min_change,
        }
    }
}

impl Validate for LiveTuner {
    fn validate(&self) -> Result<(), Invalid> {
        check_window_s("window_s", self.window_s)?;
        check_onset_window_s("onset_window_s", self.onset_window_s)?;
        check_budget("budget", self.budget)?;
        if !(0.0..1.0).contains(&self.pace) {
            return Err(Invalid::new(
                "pace",
                format!("must be in [0, 1), got {}", self.pace),
            ));
        }
        if self.threads == 0 || self.threads > 64 {
            return Err(Invalid::new(
                "threads",
                format!("must be in 1..=64, got {}", self.threads),
            ));
        }
        if !(self.busy_frac > 0.0 && self.busy_frac <= 1.0) {
            return Err(Invalid::new(
                "busy_frac",
                format!("must be in (0, 1], got {}", self.busy_frac),
            ));
        }
        in_range("reid_window_s", self.reid_window_s, 1.0, 600.0)?;
        if !(self.reid_forgetting > 0.0 && self.reid_forgetting <= 1.0) {
            return Err(Invalid::new(
                "reid_forgetting",
                format!("must be in (0, 1], got {}", self.reid_forgetting),
            ));
        }
        if !(self.reid_min_change >= 0.0 && self.reid_min_change < 1.0) {
            return Err(Invalid::new(
                "reid_min_change",
                format!("must be in [0, 1), got {}", self.reid_min_change),
            ));
        }
        Ok(())
    }
}

/// The robot station.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotConfig {
    /// Rig name: the key expressions are `teleop/<rig>/...`.
    pub rig: String,
    /// A holder of command authority silent this long loses it \[s\].
    pub authority_timeout_s: f64,
    /// Status line period on stdout \[s\].
    pub status_period_s: f64,
    /// The loop.
    #[serde(rename = "loop")]
    pub loop_: LoopSettings,
    /// Safe stop.
    pub safety: SafetyConfig,
    /// Robot-side link monitor.
    pub monitor: MonitorConfig,
    /// Controller.
    pub pid: PidConfig,
    /// Pressure feedback during the stop and the hold.
    pub damping: DampingConfig,
    /// The stop servo: hold gains and feed-forward while Stopping and Holding.
    pub stop_servo: StopServoConfig,
    /// The end of control at a stop request.
    pub shutdown: ShutdownConfig,
    /// Live tuner.
    pub tuner: LiveTuner,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            rig: "rig1".into(),
            authority_timeout_s: 1.0,
            status_period_s: 1.0,
            loop_: LoopSettings::default(),
            safety: SafetyConfig::default(),
            monitor: MonitorConfig::default(),
            pid: PidConfig::default(),
            damping: DampingConfig::default(),
            stop_servo: StopServoConfig::default(),
            shutdown: ShutdownConfig::default(),
            tuner: LiveTuner::default(),
        }
    }
}

impl Validate for RobotConfig {
    fn validate(&self) -> Result<(), Invalid> {
        teleop_common::keys::check_rig(&self.rig)
            .map_err(|e| Invalid::new("rig", e.to_string()))?;
        positive("authority_timeout_s", self.authority_timeout_s)?;
        positive("status_period_s", self.status_period_s)?;
        self.loop_.validate_in("loop")?;
        self.safety.validate_in("safety")?;
        self.monitor.validate_in("monitor")?;
        self.pid.validate_in("pid")?;
        self.damping.validate_in("damping")?;
        self.stop_servo.validate_in("stop_servo")?;
        self.shutdown.validate_in("shutdown")?;
        self.tuner.validate_in("tuner")
    }
}

/// The shipped robot station file, which lists every default.
pub const DEFAULT_ROBOT_TOML: &str = include_str!("../../deploy/config/robot.toml");

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::config::parse_toml;

    #[test]
    fn shipped_file_lists_exactly_the_defaults() {
        let c: RobotConfig = parse_toml(DEFAULT_ROBOT_TOML, "robot.toml").unwrap();
        assert_eq!(c, RobotConfig::default());
    }

    #[test]
    fn bad_values_are_named() {
        for (t, key) in [
            ("rig = 'a/b'\n", "rig"),
            ("[safety]\nstale_ms = -1.0\n", "safety.stale_ms"),
            ("[loop]\nperiod_ms = 0.0\n", "loop.period_ms"),
            // An unknown optimiser is refused by the enum: serde names the value.
            ("[tuner]\nalgo = 'ga'\n", "unknown variant `ga`"),
            ("[tuner]\nthreads = 0\n", "tuner.threads"),
            ("[tuner]\npace = 1.0\n", "tuner.pace"),
            ("[tuner]\npace = -0.1\n", "tuner.pace"),
            ("[tuner]\nreid_window_s = 0.5\n", "tuner.reid_window_s"),
            ("[tuner]\nonset_window_s = -1.0\n", "tuner.onset_window_s"),
            ("[tuner]\nonset_window_s = 0.01\n", "tuner.onset_window_s"),
            ("[tuner]\nreid_forgetting = 0\n", "tuner.reid_forgetting"),
            ("[tuner]\nreid_min_change = 1\n", "tuner.reid_min_change"),
            ("[monitor]\nlost_stale_ms = nan\n", "monitor.lost_stale_ms"),
            ("[safety]\nshaper_ms = [30.0, -1.0]\n", "safety.shaper_ms"),
            (
                "[stop_servo]\nhold_gains = { k1 = -1.0, k2 = 0.3, k3 = 0.1 }\n",
                "stop_servo.hold_gains.k1",
            ),
            ("[stop_servo]\nff_lead_s = 0.5\n", "stop_servo.ff_lead_s"),
            ("[shutdown]\nmax_stop_ms = 5.0\n", "shutdown.max_stop_ms"),
        ] {
            let e = parse_toml::<RobotConfig>(t, "x").unwrap_err().to_string();
            assert!(e.contains(key), "{t}: {e}");
        }
    }
}
