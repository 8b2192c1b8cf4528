//! Log-posterior evaluations per second on one core: the scalar replay (one parameter vector
//! at a time, the reference the tests compare against) against the batched one (four at once,
//! structure of arrays, compiled for the CPU's vector unit). Three 5 s experiments of the
//! nominal rig, 2 RK4 steps per sample as `identify` uses.
//!
//! After criterion's two groups, which run one after the other, the bench times the two paths
//! in pairs, alternately (scalar then batched, batched then scalar), and prints the median of
//! each and the median of the pairs' ratios: a machine whose speed drifts between criterion's
//! groups (a shared host) moves both halves of a pair alike.
//!
//! `cargo bench -p teleop-robot --bench identify`; the pairs alone:
//! `cargo bench -p teleop-robot --bench identify -- NONE` (a filter no criterion group matches).

#![allow(clippy::expect_used)] // a bench with broken built-in data should stop loudly

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, Throughput};
use teleop_robot::hydraulics::{HydraulicParams, LANES};
use teleop_robot::identify::experiment::{self, EXPERIMENTS, ExperimentSettings};
use teleop_robot::identify::{ExperimentData, Posterior};
use teleop_robot::parallel::Serial;
use teleop_robot::plant::RigConfig;
use teleop_robot::stats::{self, quantile_of_sorted};

/// The posterior's data: the three experiments identification fits, run on the nominal rig.
fn fixture() -> (HydraulicParams, Vec<ExperimentData>) {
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
    (nominal, data)
}

/// One group of parameter vectors near the nominal one.
fn thetas(post: &Posterior<'_>, nominal: &HydraulicParams) -> Vec<Vec<f64>> {
    let t0 = post.theta_of(nominal);
    (0..LANES)
        .map(|j| t0.iter().map(|t| t + 0.01 * j as f64).collect())
        .collect()
}

/// Criterion's two groups: the scalar path, then the batched one.
fn identify_bench(c: &mut Criterion, post: &Posterior<'_>, thetas: &[Vec<f64>]) {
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
            post.log_posterior_batch(black_box(thetas), &mut out);
            out.iter().sum::<f64>()
        })
    });
    g.finish();
}

/// Pairs timed by [`paired`].
const PAIRS: usize = 61;

/// The scalar and the batched path timed in alternating pairs; prints per-evaluation medians
/// and the median ratio with its quartiles.
fn paired(post: &Posterior<'_>, thetas: &[Vec<f64>]) {
    let mut out = vec![f64::NEG_INFINITY; LANES];
    let scalar = || {
        let t = Instant::now();
        black_box(
            thetas
                .iter()
                .map(|t| post.log_posterior(black_box(t)))
                .sum::<f64>(),
        );
        t.elapsed().as_secs_f64()
    };
    let mut batched = || {
        let t = Instant::now();
        post.log_posterior_batch(black_box(thetas), &mut out);
        black_box(out.iter().sum::<f64>());
        t.elapsed().as_secs_f64()
    };
    // Warm-up: one of each.
    scalar();
    batched();
    let (mut s_s, mut b_s, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..PAIRS {
        let (s, b) = if i % 2 == 0 {
            let s = scalar();
            (s, batched())
        } else {
            let b = batched();
            (scalar(), b)
        };
        s_s.push(s);
        b_s.push(b);
        ratio.push(s / b);
    }
    for v in [&mut s_s, &mut b_s, &mut ratio] {
        stats::sort(v);
    }
    let per_eval_ms = |t: f64| t * 1e3 / LANES as f64;
    println!(
        "paired ({PAIRS} pairs of {LANES} evaluations): scalar {:.3} ms, batched {:.3} ms per \
         evaluation (medians); scalar/batched median {:.3}, quartiles {:.3}–{:.3}",
        per_eval_ms(quantile_of_sorted(&s_s, 0.5)),
        per_eval_ms(quantile_of_sorted(&b_s, 0.5)),
        quantile_of_sorted(&ratio, 0.5),
        quantile_of_sorted(&ratio, 0.25),
        quantile_of_sorted(&ratio, 0.75),
    );
}

fn main() {
    let (nominal, data) = fixture();
    let post = Posterior::new(&nominal, &data, 2, &Serial).expect("posterior");
    let thetas = thetas(&post, &nominal);
    let mut c = Criterion::default().configure_from_args();
    identify_bench(&mut c, &post, &thetas);
    c.final_summary();
    // Criterion's test mode (no `--bench`, as `cargo test --benches` runs it) checks that the
    // bench runs; the pairs are for measuring only.
    if std::env::args().any(|a| a == "--bench") {
        paired(&post, &thetas);
    }
}
