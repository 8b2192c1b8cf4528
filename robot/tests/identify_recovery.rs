//! Recovery: an emulated rig picked by a seed, every identified parameter up to ±30 % off
//! nominal, identified from the three experiments by DRAM. On the held-out experiment the
//! identified model's open-loop RMS error must be at least 5× below the nominal model's in
//! position and in both pressures. The 95 % intervals must hold the true value for at least
//! 90 % of the parameters, the bar, and the chains must converge (R-hat ≤ 1.01, ESS ≥
//! 400) at `identify`'s defaults. The bar over several rigs is measured by
//! `examples/interval_calibration` (docs/MEASUREMENTS.md).

#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)] // tests fail loudly

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_robot::hydraulics::HydraulicParams;
use teleop_robot::identify::experiment::{self, EXPERIMENTS, ExperimentSettings};
use teleop_robot::identify::run::{self, IdentifySettings, SamplerKind};
use teleop_robot::identify::{Posterior, replay};
use teleop_robot::plant::RigConfig;
use teleop_robot::runtime::ThreadedRunner;

/// A rig whose every identified parameter is off nominal by a factor drawn uniformly in
/// [0.7, 1.3], picked by `seed`.
fn seeded_rig(seed: u64, nominal: &HydraulicParams) -> RigConfig {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rig = RigConfig::default();
    for k in nominal.ranges.keys() {
        rig.relative
            .0
            .insert(k.to_owned(), rng.random_range(-0.3..=0.3));
    }
    rig
}

fn recover(seed: u64, sampler: SamplerKind) {
    let nominal = HydraulicParams::default();
    let rig = seeded_rig(seed, &nominal);
    let settings = ExperimentSettings::default();
    let mut data = Vec::new();
    let mut truth_params = None;
    for spec in &EXPERIMENTS {
        let mut plant = experiment::emulated_rig(spec, &settings, &nominal, &rig, seed);
        truth_params.get_or_insert_with(|| plant.model().params().clone());
        let pt = plant.model().params().supply.pt_pa;
        data.push(experiment::run(spec, &settings, &mut plant, pt, seed).unwrap());
    }
    let truth_params = truth_params.unwrap();
    let truth = nominal
        .ranges
        .keys()
        .map(|k| (k.to_owned(), truth_params.get(k).unwrap()))
        .collect();
    let held_out = data.pop().unwrap();
    let runner = ThreadedRunner::per_core();
    let mut post = Posterior::new(&nominal, &data, 2, &runner).unwrap();
    let s = IdentifySettings {
        sampler,
        seed,
        ..IdentifySettings::default()
    };
    let id = run::identify(&mut post, &nominal, &truth, &s, &mut |_, _| {}).unwrap();

    println!(
        "rig seed {seed}, {sampler:?}, {} iterations, acceptance {:.3} (independence steps {:?}):",
        id.iterations, id.acceptance, id.independence_acceptance
    );
    println!("  parameter | true | MAP | 2.5 % | 97.5 % | R-hat | ESS | weak | in");
    let mut covered = 0;
    for p in &id.params {
        let inside = p.covers_truth().unwrap();
        covered += usize::from(inside);
        println!(
            "  {} | {:.5e} | {:.5e} | {:.5e} | {:.5e} | {:.3} | {:.0} | {} | {}",
            p.key,
            p.truth.unwrap(),
            p.map,
            p.q025,
            p.q975,
            p.rhat,
            p.ess_bulk.min(p.ess_tail),
            p.weak,
            inside
        );
    }
    let n = id.params.len();
    let nominal_rms = replay::rms_errors(&replay::model_for(&nominal, &held_out, 10), &held_out);
    let ident_rms =
        replay::rms_errors(&replay::model_for(&id.identified, &held_out, 10), &held_out);
    println!(
        "  {covered}/{n} covered; held-out RMS nominal {nominal_rms:?}, identified {ident_rms:?}"
    );
    assert!(id.converged, "not converged: {:?}", id.not_converged);
    assert!(
        covered as f64 >= 0.9 * n as f64,
        "only {covered} of {n} true values inside their 95 % intervals"
    );
    for (c, name) in ["x", "p1", "p2"].iter().enumerate() {
        let ratio = nominal_rms[c] / ident_rms[c];
        assert!(
            ratio >= 5.0,
            "held-out {name}: nominal {} vs identified {} (only {ratio:.1}×)",
            nominal_rms[c],
            ident_rms[c]
        );
    }
}

#[test]
fn dram_recovers_a_seeded_rig() {
    recover(101, SamplerKind::Dram);
}
