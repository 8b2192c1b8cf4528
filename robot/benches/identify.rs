//! Log-posterior evaluations per second on one core: the scalar replay (one parameter vector
//! at a time, the reference the tests compare against) against the batched one (four at once,
//! structure of arrays, compiled for the CPU's vector unit). Three 5 s experiments of the
//! nominal rig, 2 RK4 steps per sample as `identify` uses.
//!
//! `cargo bench -p teleop-robot --bench identify`

#![allow(clippy::expect_used)] // a bench with broken built-in data should stop loudly

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use teleop_robot::hydraulics::{HydraulicParams, LANES};
use teleop_robot::identify::experiment::{self, EXPERIMENTS, ExperimentSettings};
use teleop_robot::identify::{ExperimentData, Posterior, Serial};
use teleop_robot::plant::RigConfig;

fn identify_bench(c: &mut Criterion) {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/config/plant.toml"
    ))
    .expect("deploy/config/plant.toml");
    let nominal: HydraulicParams =
        teleop_common::config::parse_toml(&text, "plant").expect("plant.toml parses");
    let settings = ExperimentSettings::default();
    let data: Vec<ExperimentData> = EXPERIMENTS
        .iter()
        .filter(|e| !e.held_out)
        .map(|spec| {
            let mut rig =
                experiment::emulated_rig(spec, &settings, &nominal, &RigConfig::default(), 1);
            experiment::run(spec, &settings, &mut rig, nominal.supply.pt_pa, 1)
                .expect("experiment runs")
        })
        .collect();
    let post = Posterior::new(&nominal, &data, 2, &Serial).expect("posterior");
    let t0 = post.theta_of(&nominal);
    let thetas: Vec<Vec<f64>> = (0..LANES)
        .map(|j| t0.iter().map(|t| t + 0.01 * j as f64).collect())
        .collect();

    let mut g = c.benchmark_group("log_posterior");
    g.sample_size(20);
    g.throughput(Throughput::Elements(LANES as u64));
    g.bench_function("scalar", |b| {
        b.iter(|| {
            thetas
                .iter()
                .map(|t| post.log_posterior(black_box(t)))
                .sum::<f64>()
        })
    });
    g.bench_function("batched", |b| {
        let mut out = vec![f64::NEG_INFINITY; LANES];
        b.iter(|| {
            post.log_posterior_batch(black_box(&thetas), &mut out);
            out.iter().sum::<f64>()
        })
    });
    g.finish();
}

criterion_group!(benches, identify_bench);
criterion_main!(benches);
