//! `teleop-robot run`: the robot station's flags and its handler (the station file, the
//! plant, rig and shadow files, the scenario the rig takes), the work in
//! `runtime::robot`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use teleop_common::config;
use teleop_common::link::session::SessionConfig;
use teleop_common::shutdown::StopRequests;
use teleop_robot::hydraulics::{HydraulicParams, ModelOptions};
use teleop_robot::plant::{EmulatedRig, RigConfig, Scenario, scenario::Reference};
use teleop_robot::runtime::robot::{self, RobotRun};
use teleop_robot::sim::PlantKind;
use teleop_robot::station::RobotConfig;
use teleop_robot::tuning::config::TunerConfig;

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Robot station file (TOML; see deploy/config/robot.toml); defaults when absent.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Zenoh configuration (JSON5; see deploy/zenoh/); Zenoh's defaults when absent.
    #[arg(long)]
    zenoh: Option<PathBuf>,
    /// Listen on this endpoint (repeatable), replacing the Zenoh file's, e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    listen: Vec<String>,
    /// Connect to this endpoint (repeatable), replacing the Zenoh file's.
    #[arg(long)]
    connect: Vec<String>,
    /// Rig name (overrides the station file): keys are teleop/<rig>/...
    #[arg(long)]
    rig_name: Option<String>,
    /// Scenario whose disturbances and initial state the emulated rig takes (its reference is
    /// ignored: the operator commands the robot). Default: free space, mid-stroke.
    #[arg(long)]
    scenario: Option<String>,
    /// Plant: emulated (true parameters offset from nominal, sensor noise) or nominal.
    #[arg(long, default_value = "emulated")]
    plant: PlantKind,
    /// Seed of the rig (sensor noise, random loads).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Stop after this long [s]; runs until Ctrl-C when absent.
    #[arg(long)]
    duration_s: Option<f64>,
    /// Plant parameter file (TOML).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Emulated-rig file (TOML; see deploy/rigs/warm-oil.toml); default: built-in.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// The shadow simulator's plant file (e.g. `identify`'s identified.toml); overrides the
    /// station file's tuner.shadow_params; default: the --params file.
    #[arg(long)]
    shadow_params: Option<PathBuf>,
    /// Tuner search file (TOML, like deploy/config/tuner.toml); overrides the station file's.
    #[arg(long)]
    tuner: Option<PathBuf>,
    /// Turn the live tuner off (the linear gains stay).
    #[arg(long)]
    no_tuner: bool,
    /// Re-identify the shadow online from the station's own measurements (sets the station
    /// file's tuner.reidentify; its reid_* keys set the window, forgetting and smallest
    /// change). Reports go to teleop/<rig>/robot/model and the recording.
    #[arg(long)]
    reidentify: bool,
    /// Record the station's streams and events (every tick's robot state, link, tuning and
    /// re-identification reports, safety/authority/stop events, an emulated rig's true
    /// parameters) into this MCAP file (Foxglove reads it; `teleop-robot export` turns it into
    /// CSV, `identify --data` reads it). Flushed every second.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Override safety.stale_ms [ms].
    #[arg(long)]
    stale_ms: Option<f64>,
    /// Override loop.rt_priority (0: normal scheduling).
    #[arg(long)]
    rt_priority: Option<u8>,
}

/// `teleop-robot run`: the robot station until Ctrl-C or `--duration-s`.
pub fn run_station(a: RunArgs) -> Result<()> {
    let cfg = station_config(&a)?;
    let search_file = a
        .tuner
        .clone()
        .or(cfg.tuner.search_file.clone().map(PathBuf::from));
    let search: TunerConfig = match &search_file {
        Some(p) => config::load_toml(p)?,
        None => TunerConfig::default(),
    };
    let params: HydraulicParams = match &a.params {
        Some(p) => config::load_toml(p)?,
        None => HydraulicParams::default(),
    };
    let rig = RigConfig::load(a.rig.as_deref(), &params)?;
    let shadow_file =
        a.shadow_params
            .clone()
            .or(cfg.tuner.shadow_params.clone().map(PathBuf::from));
    let shadow: HydraulicParams = match &shadow_file {
        Some(p) => config::load_toml(p)?,
        None => params.clone(),
    };
    let scenario = rig_scenario(a.scenario.as_deref(), &params)?;
    if let Some(d) = a.duration_s
        && (!d.is_finite() || d <= 0.0)
    {
        bail!("--duration-s must be > 0, got {d}");
    }
    let rig_cfg = match a.plant {
        PlantKind::Nominal => RigConfig::nominal(),
        PlantKind::Emulated => rig,
    };
    let rig_truth = a.record.as_ref().map(|_| {
        let mut t = rig_cfg.truth_record(&params);
        t.disturbances = scenario.disturbances();
        t
    });
    let plant = EmulatedRig::new(&params, rig_cfg, ModelOptions::default(), &scenario, a.seed);
    let requests = StopRequests::new();
    requests
        .install_signals()
        .context("installing the signal handler")?;
    let summary = robot::run(RobotRun {
        config: cfg,
        session: SessionConfig {
            file: a.zenoh,
            listen: a.listen,
            connect: a.connect,
            overrides: Vec::new(),
        },
        search,
        nominal: shadow,
        plant: Box::new(plant),
        duration_s: a.duration_s,
        requests,
        record: a.record,
        rig_truth,
        shadow_source: if shadow_file.is_some() {
            teleop_common::msg::ModelSource::Identified
        } else {
            teleop_common::msg::ModelSource::Nominal
        },
    })?;
    tracing::info!(
        ticks = summary.loop_report.ticks,
        overruns = summary.loop_report.overruns,
        late_p99_us = summary.loop_report.late_p99_us,
        late_max_us = summary.loop_report.late_max_us,
        searches = summary.searches,
        teardown_ms = summary.teardown_ms,
        "robot station stopped"
    );
    Ok(())
}

/// The station file (or the defaults) with the flags' overrides, checked.
fn station_config(a: &RunArgs) -> Result<RobotConfig> {
    let mut cfg: RobotConfig = match &a.config {
        Some(p) => config::load_toml(p)?,
        None => RobotConfig::default(),
    };
    if let Some(r) = &a.rig_name {
        cfg.rig = r.clone();
    }
    if let Some(ms) = a.stale_ms {
        cfg.safety.stale_ms = ms;
    }
    if let Some(p) = a.rt_priority {
        cfg.loop_.rt_priority = p;
    }
    if a.no_tuner {
        cfg.tuner.enabled = false;
    }
    if a.reidentify {
        if a.no_tuner {
            bail!(
                "--reidentify re-identifies the tuner's shadow: it needs the tuner (drop --no-tuner)"
            );
        }
        cfg.tuner.reidentify = true;
    }
    config::check(&cfg, "station settings")?;
    Ok(cfg)
}

/// The scenario whose disturbances and initial state the rig takes: `name`'s, or free space
/// at mid-stroke; checked against the stroke.
fn rig_scenario(name: Option<&str>, params: &HydraulicParams) -> Result<Scenario> {
    let scenario = match name {
        Some(s) => Scenario::load(s)?,
        None => Scenario {
            name: "free".into(),
            description: "free space, mid-stroke".into(),
            duration_s: 86_400.0,
            reference: Reference::Hold {
                pos_m: 0.5 * params.cylinder.stroke_m,
            },
            initial: Default::default(),
            supply: Vec::new(),
            mass: None,
            contact: None,
        },
    };
    scenario.check_stroke(params.cylinder.stroke_m)?;
    Ok(scenario)
}
