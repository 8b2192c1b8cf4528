//! Tuner figures (prints them; not criterion: these are whole-run measurements).
//!
//! 1. Shadow candidate evaluations per second on a 2 s window at 10 substeps, 1 and 2 threads.
//! 2. Wall time of one full default BF-PSO run on that window, against the window length.
//! 3. BF-PSO vs PSO vs BFO: median best ISE over 20 seeds at equal budgets.
//! 4. The margin at rest: the time to linearise a window's loops and to judge one candidate.
//!
//! `cargo bench -p teleop-robot --bench tuner` (add `-- --quick` for 5 seeds and budgets
//! 300/1000 only).

#![allow(clippy::expect_used)] // a bench stops loudly on a broken built-in scenario

use std::time::Instant;

use rand::{Rng, SeedableRng};
use teleop_robot::control::Gains;
use teleop_robot::hydraulics::HydraulicModel;
use teleop_robot::parallel::MapInto;
use teleop_robot::plant::Scenario;
use teleop_robot::runtime::ThreadedRunner;
use teleop_robot::stats;
use teleop_robot::tuning::cost::ShadowCost;
use teleop_robot::tuning::filtration::Filtration;
use teleop_robot::tuning::filtration::{Evaluation, FiltrationConfig};
use teleop_robot::tuning::margin::RestLoops;
use teleop_robot::tuning::offline::{TuneConfig, record_window};
use teleop_robot::tuning::optim::{Algo, AlgoParams, Bounds};
use teleop_robot::tuning::shadow::Shadow;
use teleop_robot::tuning::window::WindowData;

/// The median of `v` (sorted in place; +∞ between two infinite values: a run that found
/// nothing).
fn median(v: &mut [f64]) -> f64 {
    stats::sort(v);
    stats::median_of_sorted(v)
}

/// What every section measures on: the pressure-drop scenario's window [4, 6] s, its shadow,
/// the shipped gain bounds and 96 candidates drawn uniformly in them.
struct Fixture {
    cfg: TuneConfig,
    window: WindowData,
    shadow: Shadow,
    bounds: Bounds,
    candidates: Vec<Gains>,
}

impl Fixture {
    fn new() -> Self {
        let cfg = TuneConfig::new(Scenario::load("pressure-drop").expect("built-in"));
        let window = record_window(&cfg, 4.0, 2.0).expect("window");
        let shadow = Shadow::new(HydraulicModel::new(cfg.params.clone()), cfg.filtration);
        let bounds = Bounds::new(cfg.bounds.lo.to_vec(), cfg.bounds.hi.to_vec()).expect("bounds");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let candidates: Vec<Gains> = (0..96)
            .map(|_| Gains {
                k1: rng.random_range(cfg.bounds.lo[0]..cfg.bounds.hi[0]),
                k2: rng.random_range(cfg.bounds.lo[1]..cfg.bounds.hi[1]),
                k3: rng.random_range(cfg.bounds.lo[2]..cfg.bounds.hi[2]),
            })
            .collect();
        Self {
            cfg,
            window,
            shadow,
            bounds,
            candidates,
        }
    }
}

/// Section 1: evaluations per second, 1 and 2 threads, and the speed-up.
fn evaluation_rates(f: &Fixture) {
    let n = f.candidates.len();
    let mut rates = Vec::new();
    for threads in [1usize, 2] {
        let runner = ThreadedRunner::new(threads);
        let mut out = vec![
            Evaluation {
                ise_m2s: 0.0,
                cut_short: false,
                rejection: None
            };
            n
        ];
        let mut samples = Vec::new();
        for _ in 0..5 {
            let t0 = Instant::now();
            runner.map_into(&mut out, &|i| {
                f.shadow.evaluate(&f.window, f.candidates[i], f64::INFINITY)
            });
            samples.push(n as f64 / t0.elapsed().as_secs_f64());
        }
        let r = median(&mut samples);
        println!(
            "evaluations/s, {threads} thread(s): {r:.0} (median of 5 batches of {n}); {:.2} ms per evaluation per thread",
            1e3 * threads as f64 / r
        );
        rates.push(r);
    }
    println!("2-thread speed-up: {:.2}x", rates[1] / rates[0]);
}

/// Section 2: a full default BF-PSO run, 1 and 2 threads.
fn full_runs(f: &Fixture) {
    for threads in [1usize, 2] {
        let runner = ThreadedRunner::new(threads);
        let mut walls = Vec::new();
        let mut evals = 0;
        for seed in 0..3 {
            let mut cost = ShadowCost::new(&f.shadow, &f.window, &runner, Filtration::new());
            let mut opt = Algo::BfPso.build_default().expect("default params");
            let t0 = Instant::now();
            let r = opt.run(&mut cost, &f.bounds, 100_000, seed).expect("run");
            walls.push(t0.elapsed().as_secs_f64());
            evals = r.evaluations;
        }
        println!(
            "full default BF-PSO run, {threads} thread(s): median {:.2} s wall for a 2.0 s window ({:.2}x the window), ~{evals} evaluations",
            median(&mut walls.clone()),
            median(&mut walls) / 2.0
        );
    }
}

/// Section 3, the algorithms at equal budgets: in the shipped bounds (the optimum on the
/// margin at rest, inside the box, see docs/MEASUREMENTS.md) and, with the margin off, in
/// wide bounds (the contest before the margin).
fn contest(f: &Fixture, quick: bool) {
    let runner = ThreadedRunner::new(2);
    let seeds: u64 = if quick { 5 } else { 20 };
    let budgets: &[usize] = if quick {
        &[300, 1000]
    } else {
        &[300, 1000, 3000]
    };
    let wide = Bounds::new(vec![0.0, 0.0, 0.0], vec![2000.0, 50.0, 20.0]).expect("bounds");
    let unbounded = Shadow::new(
        HydraulicModel::new(f.cfg.params.clone()),
        FiltrationConfig {
            max_sensitivity: 0.0,
            ..f.cfg.filtration
        },
    );
    let sets = [
        ("shipped bounds [5,200]x[0,2]x[0,0.5]", &f.bounds, &f.shadow),
        (
            "wide bounds [0,2000]x[0,50]x[0,20], margin off",
            &wide,
            &unbounded,
        ),
    ];
    for (label, b, shadow) in sets {
        println!("{label}: median best ISE over {seeds} seeds [m2s] (evaluations used, median):");
        for &budget in budgets {
            let mut line = format!("  budget {budget:>5}:");
            for algo in Algo::ALL {
                let mut best = Vec::new();
                let mut used = Vec::new();
                for seed in 0..seeds {
                    let mut cost = ShadowCost::new(shadow, &f.window, &runner, Filtration::new());
                    let mut opt = AlgoParams::build(algo.default_params()).expect("params");
                    let r = opt.run(&mut cost, b, budget, seed).expect("run");
                    best.push(r.best_cost);
                    used.push(r.evaluations as f64);
                }
                line += &format!(
                    "  {algo} {:.4e} ({:.0})",
                    median(&mut best),
                    median(&mut used)
                );
            }
            println!("{line}");
        }
    }
}

/// Section 4, the margin at rest: linearising the window's loops, and judging one candidate.
fn margin_at_rest(f: &Fixture) {
    let n = f.candidates.len();
    let max_sensitivity = f.cfg.filtration.max_sensitivity;
    let mut walls = Vec::new();
    for _ in 0..21 {
        let t0 = Instant::now();
        let loops = RestLoops::for_window(f.shadow.model(), &f.window, max_sensitivity);
        walls.push(t0.elapsed().as_secs_f64());
        std::hint::black_box(loops);
    }
    let loops = RestLoops::for_window(f.shadow.model(), &f.window, max_sensitivity)
        .expect("the margin is on by default");
    let mut per = Vec::new();
    for _ in 0..5 {
        let t0 = Instant::now();
        let passed = f.candidates.iter().filter(|g| loops.passes(g)).count();
        per.push(t0.elapsed().as_secs_f64() / n as f64);
        std::hint::black_box(passed);
    }
    let passed = f.candidates.iter().filter(|g| loops.passes(g)).count();
    println!(
        "margin at rest: {:.2} ms to linearise a window's 3 loops (median of 21); {:.1} us to judge one candidate (median of 5 batches of {n}; {passed} of the {n} pass)",
        1e3 * median(&mut walls),
        1e6 * median(&mut per)
    );
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let f = Fixture::new();
    println!(
        "window: pressure-drop [4, 6] s, {} ticks, 10 substeps",
        f.window.len()
    );
    evaluation_rates(&f);
    full_runs(&f);
    contest(&f, quick);
    margin_at_rest(&f);
}
