//! How far the open-loop replay at an emulated rig's true parameters is from its data: per
//! channel, the residuals' RMS and their integrated autocorrelation time (1 for white sensor
//! noise). A large τ at the truth is model error the identification's intervals do not
//! cover.
//!
//! `cargo run --release -p teleop-robot --example residuals_at_truth -- exp/steps.csv ...`
//! (files written by `teleop-robot experiment`, whose headers carry the rig's true values).
//! Each file is also replayed from the model's rest state at its first position (where the
//! experiments start) instead of the state the replay estimates from the first samples.

use std::error::Error;
use std::path::PathBuf;

use teleop_robot::hydraulics::HydraulicParams;
use teleop_robot::identify::run::residual_taus;
use teleop_robot::identify::{DataRules, Posterior, data, replay};
use teleop_robot::parallel::Serial;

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
    // The same replays started from the rig's own start, the model's rest state at the
    // first position (the experiments start at rest in the balance of their supply).
    for d in &data {
        let mut at_supply = params.clone();
        at_supply.supply.ps_pa = replay::supply_input(d)[0];
        let rest = teleop_robot::hydraulics::HydraulicModel::new(at_supply).rest_state(d.x_m[0]);
        let mut d2 = d.clone();
        d2.initial_state = Some(rest.0.into());
        let m = replay::model_for(&params, &d2, substeps);
        let r = replay::rms_errors(&m, &d2);
        println!(
            "{} from the rest state: RMS x {:.3e} m, p1 {:.3e} Pa, p2 {:.3e} Pa",
            d.name, r[0], r[1], r[2]
        );
    }
    Ok(())
}
