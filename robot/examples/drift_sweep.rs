//! The drift test of online re-identification for one setting of its knobs: on the warm-oil
//! rig (deploy/rigs/warm-oil.toml: leakages ×2 and kv ×0.7 over 0–60 s), a 0.5 Hz sine with
//! fixed gains for 80 s in simulated time, the shadow started at the rig's true parameters,
//! and the shadow's open-loop x error per 2 s window relative to the first window's; then the
//! same rig without drift for 40 s, where every swap is a false one.
//!
//! ```text
//! cargo run --release -p teleop-robot --example drift_sweep -- [FORGETTING [LEAD_S [INTERVAL_Z [MIN_CHANGE]]]] [--series] [--rig FILE]
//! ```
//! (`--rig` replaces the warm-oil rig by another rig file with drifts.)
//! Missing values take `OnlineConfig`'s defaults.

use std::error::Error;
use std::path::Path;

use teleop_robot::hydraulics::HydraulicParams;
use teleop_robot::identify::online::OnlineConfig;
use teleop_robot::parallel::ParallelMap;
use teleop_robot::plant::{RigConfig, Scenario};
use teleop_robot::runtime::ThreadedRunner;
use teleop_robot::stats;
use teleop_robot::tuning::offline::{self, TuneConfig, TuneReport};

fn rig(path: Option<&str>) -> Result<RigConfig, Box<dyn Error>> {
    let p = path.map(std::path::PathBuf::from).unwrap_or_else(|| {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/rigs/warm-oil.toml")
    });
    Ok(RigConfig::load(Some(&p), &HydraulicParams::default())?)
}

fn run(
    rig_cfg: RigConfig,
    duration_s: f64,
    oc: OnlineConfig,
) -> Result<TuneReport, Box<dyn Error>> {
    let mut cfg = TuneConfig::new(Scenario::load("sine")?);
    cfg.duration_s = duration_s;
    cfg.algo = None;
    cfg.shadow_params = Some(rig_cfg.true_params(&cfg.params));
    cfg.rig = rig_cfg;
    cfg.reidentify = Some(oc);
    let runner = ThreadedRunner::new(1);
    Ok(offline::run(&cfg, &runner as &dyn ParallelMap)?)
}

fn main() -> Result<(), Box<dyn Error>> {
    let mut series = false;
    let mut rig_path = None;
    let mut values: Vec<f64> = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--series" => series = true,
            "--rig" => rig_path = Some(args.next().ok_or("--rig needs a file")?),
            v => values.push(v.parse()?),
        }
    }
    let d = OnlineConfig::default();
    let oc = OnlineConfig {
        forgetting: values.first().copied().unwrap_or(d.forgetting),
        lead_s: values.get(1).copied().unwrap_or(d.lead_s),
        interval_z: values.get(2).copied().unwrap_or(d.interval_z),
        min_change: values.get(3).copied().unwrap_or(d.min_change),
        ..d
    };
    let on = run(rig(rig_path.as_deref())?, 80.0, oc)?;
    let x: Vec<(f64, f64)> = on
        .windows
        .iter()
        .map(|w| (w.t_s, w.shadow_rms[0]))
        .collect();
    let start = x.first().ok_or("no windows")?.1;
    let drifting: Vec<(f64, f64)> = x
        .iter()
        .filter(|(t, _)| *t <= 60.0)
        .map(|(t, v)| (*t, v / start))
        .collect();
    let (worst_t, worst) = drifting
        .iter()
        .copied()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .ok_or("no windows")?;
    let mut ratios: Vec<f64> = drifting.iter().map(|d| d.1).collect();
    stats::sort(&mut ratios);
    let median = stats::upper_median_of_sorted(&ratios);
    let swaps = on.model_updates.iter().filter(|(_, u)| u.swapped).count();
    if series {
        for (t, v) in &x {
            print!("{t:.0}:{:.2} ", v / start);
        }
        println!();
    }
    let mut still = rig(rig_path.as_deref())?;
    still.drift.clear();
    let off = run(still, 40.0, oc)?;
    let false_swaps = off.model_updates.iter().filter(|(_, u)| u.swapped).count();
    println!(
        "forgetting {} lead {} s z {} min_change {}: x error per window over 0-60 s, first \
         {start:.3e} m, median {median:.2}x, worst {worst:.2}x (at {worst_t:.0} s); {swaps} swaps \
         in {} updates; without drift {false_swaps} swaps in {} updates (40 s)",
        oc.forgetting,
        oc.lead_s,
        oc.interval_z,
        oc.min_change,
        on.model_updates.len(),
        off.model_updates.len()
    );
    Ok(())
}
