//! How far the open-loop replay at an emulated rig's true parameters is from its data: per
//! channel, the residuals' RMS and their integrated autocorrelation time (1 for white sensor
//! noise). A large τ at the truth is model error the identification's intervals do not
//! cover.
//!
//! `cargo run --release -p teleop-robot --example residuals_at_truth -- exp/steps.csv ...`
//! (files written by `teleop-robot experiment`, whose headers carry the rig's true values).
//! With `SMOOTH_PS=1` it also replays each file with the measured supply pressure replaced by
//! its 101-sample moving average and by its mean: whether the supply sensor's noise, as an
//! input, is what the replay's error comes from.

use std::error::Error;
use std::path::PathBuf;

use teleop_robot::hydraulics::HydraulicParams;
use teleop_robot::identify::run::residual_taus;
use teleop_robot::identify::{DataRules, Posterior, Serial, data, replay};

fn main() -> Result<(), Box<dyn Error>> {
    let files: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
    if files.is_empty() {
        return Err("give one or more experiment CSVs (teleop-robot experiment)".into());
    }
    let rules = DataRules::default();
    let data = files
        .iter()
        .map(|p| data::read_csv(p, &rules))
        .collect::<Result<Vec<_>, _>>()?;
    let truth = data[0].truth();
    if truth.is_empty() {
        return Err(
            "no `true.<key>` lines in the first file's header (not an emulated rig?)".into(),
        );
    }
    let mut params = HydraulicParams::default();
    for (k, v) in &truth {
        if let Some(x) = params.get_mut(k) {
            *x = *v;
        }
    }
    let substeps = 2;
    let post = Posterior::new(&params, &data, substeps, &Serial)?;
    let tau = residual_taus(&post, &post.theta_of(&params));
    println!("channels x, p1, p2, us at the truth, {substeps} RK4 substeps per sample");
    println!("integrated autocorrelation time of the residuals: {tau:.2?}");
    for (d, sub) in data.iter().flat_map(|d| [(d, 2u32), (d, 10)]) {
        let m = replay::model_for(&params, d, sub);
        let r = replay::rms_errors(&m, d);
        println!(
            "{} at {sub} substeps: RMS x {:.3e} m, p1 {:.3e} Pa, p2 {:.3e} Pa, us {:.3e} V",
            d.name, r[0], r[1], r[2], r[3]
        );
    }
    if std::env::var_os("SMOOTH_PS").is_some() {
        for d in &data {
            let mut d2 = d.clone();
            d2.ps_pa = smooth(&d.ps_pa, 50);
            let m = replay::model_for(&params, &d2, substeps);
            let r = replay::rms_errors(&m, &d2);
            println!(
                "{} smoothed ps: RMS x {:.3e} m, p1 {:.3e} Pa",
                d.name, r[0], r[1]
            );
            let mut d3 = d.clone();
            let mean = d.ps_pa.iter().sum::<f64>() / d.ps_pa.len() as f64;
            d3.ps_pa = vec![mean; d.ps_pa.len()];
            let m = replay::model_for(&params, &d3, substeps);
            let r = replay::rms_errors(&m, &d3);
            println!(
                "{} constant ps: RMS x {:.3e} m, p1 {:.3e} Pa",
                d.name, r[0], r[1]
            );
        }
    }
    Ok(())
}

/// The moving average of `v` over `2·half + 1` samples (fewer at the ends).
fn smooth(v: &[f64], half: usize) -> Vec<f64> {
    (0..v.len())
        .map(|i| {
            let a = i.saturating_sub(half);
            let b = (i + half + 1).min(v.len());
            v[a..b].iter().sum::<f64>() / (b - a) as f64
        })
        .collect()
}
