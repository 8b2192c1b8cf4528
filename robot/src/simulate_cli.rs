//! `teleop-robot simulate`: its flags and its handler, the work in `sim`.

use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use teleop_common::config::{self, Validate};
use teleop_robot::control::Gains;
use teleop_robot::hydraulics::{HydraulicParams, ModelOptions};
use teleop_robot::plant::{RigConfig, Scenario};
use teleop_robot::sim::{self, PlantKind, Row, SimConfig, ValveInput};

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Built-in scenario name (see `teleop-robot scenarios`) or path to a scenario TOML file.
    #[arg(long, default_value = "sine")]
    scenario: String,
    /// Controller gains K1,K2,K3 [V/m, V/(m s), V s/m]; default: the paper's row A.
    #[arg(long, default_value = "33,0.3,0.03", value_parser = crate::parse_gains)]
    gains: Gains,
    /// Run length [s]; default: the scenario's.
    #[arg(long)]
    duration_s: Option<f64>,
    /// Plant: `nominal` (nominal parameters, perfect sensors) or `emulated` (true parameters
    /// offset from nominal, sensor noise).
    #[arg(long, default_value = "nominal")]
    plant: PlantKind,
    /// Seed for sensor noise, random loads and random valve input.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output CSV path, `-` for stdout; no CSV when absent.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Open loop: drive the valve directly instead of the controller.
    /// Forms: step:to=V,at=S[,from=V] | sine:amp=V,freq=HZ[,offset=V] | random:amp=V,hold=S.
    #[arg(long)]
    valve_input: Option<ValveInput>,
    /// RK4 substeps per 1 ms tick (overrides the parameter file).
    #[arg(long)]
    substeps: Option<u32>,
    /// Turn LuGre friction off (validation runs).
    #[arg(long)]
    no_friction: bool,
    /// Turn leakage off (validation runs).
    #[arg(long)]
    no_leakage: bool,
    /// Plant parameter file (TOML); default: the paper's values (deploy/config/plant.toml).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Emulated-rig file (TOML: offsets, relative, parameters, drift, sensors, force_sensor; see
    /// deploy/rigs/warm-oil.toml); default: built-in.
    #[arg(long)]
    rig: Option<PathBuf>,
}

/// `teleop-robot simulate`: one scenario offline, a CSV row per tick, a summary line.
pub fn simulate(a: SimulateArgs) -> Result<()> {
    let mut params: HydraulicParams = match &a.params {
        Some(p) => config::load_toml(p)?,
        None => HydraulicParams::default(),
    };
    if let Some(n) = a.substeps {
        if n == 0 || n > 10_000 {
            bail!("--substeps must be in 1..=10000, got {n}");
        }
        params.integrator.substeps = n;
    }
    let rig = RigConfig::load(a.rig.as_deref(), &params)?;
    let scenario = Scenario::load(&a.scenario)?;
    scenario.check_stroke(params.cylinder.stroke_m)?;
    let cfg = SimConfig {
        duration_s: a.duration_s.unwrap_or(scenario.duration_s),
        params,
        rig,
        plant: a.plant,
        gains: a.gains,
        valve_input: a.valve_input,
        options: ModelOptions {
            friction: !a.no_friction,
            leakage: !a.no_leakage,
        },
        seed: a.seed,
        ..SimConfig::new(scenario)
    };
    // The files were checked as they loaded: what can fail here is a flag, named as one.
    if let Err(e) = cfg.validate() {
        bail!("--{} {}", e.key.replace('_', "-"), e.reason);
    }

    let mut out: Option<Box<dyn Write>> = match &a.csv {
        None => None,
        Some(p) if p.as_os_str() == "-" => Some(Box::new(BufWriter::new(std::io::stdout().lock()))),
        Some(p) => Some(Box::new(BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        ))),
    };
    if let Some(w) = out.as_mut() {
        writeln!(w, "{}", Row::CSV_HEADER)?;
    }
    let t0 = Instant::now();
    let summary = sim::run(&cfg, |row| match out.as_mut() {
        Some(w) => sim::write_csv_row(w, row),
        None => Ok(()),
    })?;
    if let Some(mut w) = out {
        w.flush().context("flushing CSV")?;
    }
    let wall_s = t0.elapsed().as_secs_f64();
    eprintln!(
        "scenario={} plant={:?} gains={} ise_m2s={:.6e} max_abs_e_m={:.6} final_x_m={:.6} rows={} wall_s={:.3} speed={:.0}x",
        cfg.scenario.name,
        cfg.plant,
        cfg.gains,
        summary.ise_m2s,
        summary.max_abs_e_m,
        summary.final_x_m,
        summary.rows,
        wall_s,
        cfg.duration_s / wall_s.max(1e-9),
    );
    if let Some(f) = summary.fault {
        bail!("plant fault at row {}: {f}", summary.rows);
    }
    Ok(())
}
