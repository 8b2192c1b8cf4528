//! The optimisers in a box where almost every candidate fails the margin at rest: on the sine
//! scenario's window [4, 6] s as `teleop-robot optimize --scenario sine` builds it (the
//! emulated rig with the linear gains up to the window, the shadow on the shadow's
//! parameters, the default filtration), in the box K1 ∈ [0, 300], K2 ∈ [0, 50], K3 ∈ [0, 5].
//!
//! Prints the feasible fraction and the best ISE of uniform random samples, then, for BF-PSO,
//! PSO and BFO over seeds 0.., how many seeds found vetted (feasible) gains and the median,
//! least and largest best ISE, with the margin's violation ranked by Deb's rules (the
//! optimisers' way) and, for comparison, with every rejection a flat +∞ (the shadow's cost
//! seen through `Cost::evaluate_batch` alone).
//!
//! ```text
//! cargo run --release -p teleop-robot --example constrained_search -- [--budget N] [--seeds N] [--samples N] [--threads N]
//! ```
//! Defaults: budget 1500, 10 seeds, 3000 samples, one thread per core (the figures do not
//! depend on the threads).

use std::error::Error;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_robot::hydraulics::HydraulicModel;
use teleop_robot::plant::Scenario;
use teleop_robot::runtime::ThreadedRunner;
use teleop_robot::tuning::cost::{GainBounds, ShadowCost};
use teleop_robot::tuning::filtration::Filtration;
use teleop_robot::tuning::offline::{TuneConfig, record_window};
use teleop_robot::tuning::optim::{Algo, Bounds, Cost, Score};
use teleop_robot::tuning::shadow::Shadow;
use teleop_robot::tuning::window::WindowData;

/// The box of the comparison.
const WIDE: GainBounds = GainBounds {
    lo: [0.0, 0.0, 0.0],
    hi: [300.0, 50.0, 5.0],
};

/// The seed of the random samples.
const SAMPLES_SEED: u64 = 2024;

struct Args {
    budget: usize,
    seeds: u64,
    samples: usize,
    threads: usize,
}

fn args() -> Result<Args, Box<dyn Error>> {
    let mut a = Args {
        budget: 1500,
        seeds: 10,
        samples: 3000,
        threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let value = it.next().ok_or_else(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--budget" => a.budget = value.parse()?,
            "--seeds" => a.seeds = value.parse()?,
            "--samples" => a.samples = value.parse()?,
            "--threads" => a.threads = value.parse()?,
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    Ok(a)
}

/// The shadow's cost with every rejection a flat +∞: only `evaluate_batch`.
struct Flat<'a>(ShadowCost<'a>);

impl Cost for Flat<'_> {
    fn dim(&self) -> usize {
        self.0.dim()
    }

    fn evaluate_batch(&mut self, xs: &[Vec<f64>], bounds: &[f64], out: &mut [f64]) {
        self.0.evaluate_batch(xs, bounds, out);
    }
}

/// One optimiser's runs over the seeds.
struct Row {
    label: String,
    /// Best vetted ISE per seed [m²·s] (∞: none).
    best_ise_m2s: Vec<f64>,
    evaluations: Vec<f64>,
}

fn median(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    }
}

impl Row {
    fn print(&self, random_best_ise_m2s: f64) {
        let mut best = self.best_ise_m2s.clone();
        best.sort_by(f64::total_cmp);
        let mut evals = self.evaluations.clone();
        evals.sort_by(f64::total_cmp);
        let feasible = best.iter().filter(|b| b.is_finite()).count();
        let m = median(&best);
        println!(
            "{:<18} {:>6}  {:>10.4e} {:>10.4e} {:>10.4e}  {:>6.0}  {}",
            self.label,
            format!("{feasible}/{}", best.len()),
            m,
            best.first().copied().unwrap_or(f64::NAN),
            best.last().copied().unwrap_or(f64::NAN),
            median(&evals),
            if m <= random_best_ise_m2s {
                "yes"
            } else {
                "no"
            },
        );
    }
}

fn main() -> Result<(), Box<dyn Error>> {
    let a = args()?;
    let cfg = TuneConfig {
        bounds: WIDE,
        ..TuneConfig::new(Scenario::load("sine")?)
    };
    let (start_s, window_s) = (4.0, 2.0);
    let window = record_window(&cfg, start_s, window_s)?;
    let shadow = Shadow::new(
        HydraulicModel::new(cfg.shadow_params().clone()),
        cfg.filtration,
    );
    let runner = ThreadedRunner::new(a.threads);
    let bounds = Bounds::new(WIDE.lo.to_vec(), WIDE.hi.to_vec())?;
    println!(
        "sine window [{start_s}, {}] s, box [0,300]x[0,50]x[0,5], max sensitivity {}, budget {}",
        start_s + window_s,
        cfg.filtration.max_sensitivity,
        a.budget
    );

    let random_best = random_search(&shadow, &window, &runner, a.samples);

    println!(
        "{:<18} {:>6}  {:>10} {:>10} {:>10}  {:>6}  median <= random best",
        "optimiser", "vetted", "median ISE", "min ISE", "max ISE", "evals"
    );
    for algo in Algo::ALL {
        for flat in [false, true] {
            let mut row = Row {
                label: format!("{algo}{}", if flat { " (flat +inf)" } else { "" }),
                best_ise_m2s: Vec::new(),
                evaluations: Vec::new(),
            };
            for seed in 0..a.seeds {
                let cost = ShadowCost::new(&shadow, &window, &runner, Filtration::new());
                let mut opt = algo.build_default()?;
                let (r, vetted) = if flat {
                    let mut c = Flat(cost);
                    let r = opt.run(&mut c, &bounds, a.budget, seed)?;
                    (r, c.0.filtration().best())
                } else {
                    let mut c = cost;
                    let r = opt.run(&mut c, &bounds, a.budget, seed)?;
                    (r, c.filtration().best())
                };
                // The run's best is the filtration's vetted best, or nothing.
                let vetted_ise_m2s = vetted.map_or(f64::INFINITY, |v| v.shadow_ise_m2s());
                if vetted_ise_m2s.to_bits() != r.best_cost.to_bits() {
                    return Err(format!(
                        "{algo} seed {seed}: best {} but vetted {vetted_ise_m2s}",
                        r.best_cost
                    )
                    .into());
                }
                row.best_ise_m2s.push(r.best_cost);
                row.evaluations.push(r.evaluations as f64);
            }
            row.print(random_best);
        }
    }
    Ok(())
}

/// `samples` gains drawn uniformly in the box, judged as a search judges them: prints the
/// fraction the filtration accepts and the best ISE; returns the best [m²·s].
fn random_search(
    shadow: &Shadow,
    window: &WindowData,
    runner: &ThreadedRunner,
    samples: usize,
) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(SAMPLES_SEED);
    let xs: Vec<Vec<f64>> = (0..samples)
        .map(|_| {
            (0..3)
                .map(|i| rng.random_range(WIDE.lo[i]..WIDE.hi[i]))
                .collect()
        })
        .collect();
    let mut cost = ShadowCost::new(shadow, window, runner, Filtration::new());
    let mut scores = vec![Score::of_cost(f64::INFINITY); samples];
    cost.evaluate_scored(&xs, &vec![f64::INFINITY; samples], &mut scores);
    let accepted = scores.iter().filter(|s| s.accepted()).count();
    let best = scores
        .iter()
        .map(Score::accepted_cost)
        .fold(f64::INFINITY, f64::min);
    let c = cost.filtration().counts();
    println!(
        "random search: {samples} uniform samples (seed {SAMPLES_SEED}): {accepted} vetted ({:.2} %), best ISE {best:.4e} m2s; rejected low-margin {}, other {}",
        100.0 * accepted as f64 / samples as f64,
        c.low_margin,
        c.rejected() - c.low_margin
    );
    best
}
