//! Tests of the optimiser module (deterministic: fixed seeds, no clocks).

use std::collections::HashMap;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::cache::{Evaluator, Halt};
use super::forage::{Bacterium, disperse};
use super::score::Score;
use super::space::Space;
use super::*;
use teleop_common::config::{Invalid, Validate};

// ---------------------------------------------------------------- test functions

fn sphere(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum()
}

fn rosenbrock(x: &[f64]) -> f64 {
    x.windows(2)
        .map(|w| 100.0 * (w[1] - w[0] * w[0]).powi(2) + (1.0 - w[0]).powi(2))
        .sum()
}

fn rastrigin(x: &[f64]) -> f64 {
    10.0 * x.len() as f64
        + x.iter()
            .map(|v| v * v - 10.0 * (std::f64::consts::TAU * v).cos())
            .sum::<f64>()
}

type TestFn = fn(&[f64]) -> f64;

fn sphere_box() -> Bounds {
    Bounds::cube(3, -5.12, 5.12).expect("valid bounds")
}

fn rosenbrock_box() -> Bounds {
    Bounds::cube(3, -2.0, 2.0).expect("valid bounds")
}

/// BF-PSO with a longer run (Ned = 4, ~2.6k evaluations) and the step shrinking to 0.005.
fn bfpso_long() -> AlgoParams {
    AlgoParams::BfPso(BfPsoParams {
        ned: 4,
        step_size_end: 0.005,
        ..BfPsoParams::default()
    })
}

const SEEDS: std::ops::Range<u64> = 0..8;

/// Runs `params` on `f` for every seed in `SEEDS`; returns (best costs, best of initial batch).
fn run_seeds(params: &AlgoParams, f: TestFn, bounds: &Bounds, budget: usize) -> Vec<(f64, f64)> {
    SEEDS
        .map(|seed| {
            let mut opt = params.clone().build().expect("valid params");
            let mut cost = FnCost::new(3, f);
            let r = opt.run(&mut cost, bounds, budget, seed).expect("run");
            assert!(r.evaluations <= budget);
            (r.best_cost, r.history[0].1)
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Every seed below `max_all`, median below `max_median`.
fn assert_converges(
    params: AlgoParams,
    f: TestFn,
    bounds: Bounds,
    budget: usize,
    max_all: f64,
    max_median: f64,
) {
    let runs = run_seeds(&params, f, &bounds, budget);
    let bests: Vec<f64> = runs.iter().map(|r| r.0).collect();
    for (seed, &b) in SEEDS.zip(&bests) {
        assert!(
            b < max_all,
            "{:?} seed {seed}: best {b} >= {max_all}",
            params.algo()
        );
    }
    let m = median(bests);
    assert!(
        m < max_median,
        "{:?}: median {m} >= {max_median}",
        params.algo()
    );
}

/// Every seed ends below `max_ratio` times the best cost of its initial population.
fn assert_improves(params: AlgoParams, f: TestFn, bounds: Bounds, budget: usize, max_ratio: f64) {
    for (seed, (best, initial)) in SEEDS.zip(run_seeds(&params, f, &bounds, budget)) {
        assert!(
            best < max_ratio * initial,
            "{:?} seed {seed}: best {best} vs initial {initial}",
            params.algo()
        );
    }
}

// Thresholds: every assert sits above the maximum (and the median) over seeds 0..40, a wider
// set than the tests' seeds 0..8; the figures are in docs/MEASUREMENTS.md.

#[test]
fn bfpso_sphere() {
    assert_converges(bfpso_long(), sphere, sphere_box(), 10_000, 1e-3, 1e-4);
}

#[test]
fn bfpso_default_sphere() {
    // Default parameters, natural run.
    let p = Algo::BfPso.default_params();
    assert_converges(p, sphere, sphere_box(), 10_000, 1e-2, 2e-3);
}

#[test]
fn bfpso_rosenbrock() {
    assert_converges(bfpso_long(), rosenbrock, rosenbrock_box(), 10_000, 1.0, 0.2);
}

#[test]
fn bfpso_rastrigin() {
    // Some seeds end in the basin next to the optimum (cost about 1), hence the loose median.
    assert_converges(bfpso_long(), rastrigin, sphere_box(), 10_000, 3.0, 1.5);
}

#[test]
fn pso_sphere() {
    assert_converges(
        Algo::Pso.default_params(),
        sphere,
        sphere_box(),
        2000,
        1e-10,
        1e-12,
    );
}

#[test]
fn pso_rosenbrock() {
    // One slow seed of the 40 sets the maximum.
    assert_converges(
        Algo::Pso.default_params(),
        rosenbrock,
        rosenbrock_box(),
        2000,
        5.0,
        0.5,
    );
}

#[test]
fn pso_rastrigin() {
    assert_converges(
        Algo::Pso.default_params(),
        rastrigin,
        sphere_box(),
        2000,
        4.0,
        1.0,
    );
}

#[test]
fn bfo_sphere() {
    // Default parameters, natural run; the last assert bounds best / initial best.
    let p = Algo::Bfo.default_params();
    assert_converges(p.clone(), sphere, sphere_box(), 10_000, 0.1, 0.03);
    assert_improves(p, sphere, sphere_box(), 10_000, 0.03);
}

#[test]
fn bfo_rosenbrock() {
    let p = Algo::Bfo.default_params();
    assert_converges(p.clone(), rosenbrock, rosenbrock_box(), 10_000, 3.0, 1.0);
    assert_improves(p, rosenbrock, rosenbrock_box(), 10_000, 0.3);
}

#[test]
fn bfo_rastrigin() {
    let p = Algo::Bfo.default_params();
    assert_converges(p.clone(), rastrigin, sphere_box(), 10_000, 12.0, 7.0);
    assert_improves(p, rastrigin, sphere_box(), 10_000, 0.75);
}

// ---------------------------------------------------------------- determinism

fn run_once(algo: Algo, seed: u64, budget: usize) -> OptimResult {
    let mut opt = algo.build_default().expect("defaults are valid");
    let mut cost = FnCost::new(3, rastrigin);
    opt.run(&mut cost, &sphere_box(), budget, seed)
        .expect("run")
}

fn bits(r: &OptimResult) -> (Vec<u64>, Vec<(usize, u64)>) {
    (
        r.best_x.iter().map(|x| x.to_bits()).collect(),
        r.history.iter().map(|&(n, c)| (n, c.to_bits())).collect(),
    )
}

#[test]
fn same_seed_repeats_exactly() {
    for algo in Algo::ALL {
        for seed in [0, 7, u64::MAX] {
            let a = run_once(algo, seed, 1500);
            let b = run_once(algo, seed, 1500);
            assert_eq!(bits(&a), bits(&b), "{algo} seed {seed}");
            assert_eq!(a.best_cost.to_bits(), b.best_cost.to_bits());
            assert_eq!((a.evaluations, a.cache_hits), (b.evaluations, b.cache_hits));
        }
    }
}

#[test]
fn different_seeds_differ() {
    for algo in Algo::ALL {
        let a = run_once(algo, 1, 1500);
        let b = run_once(algo, 2, 1500);
        assert_ne!(bits(&a).0, bits(&b).0, "{algo}");
        assert_ne!(bits(&a).1, bits(&b).1, "{algo}");
    }
}

// ---------------------------------------------------------------- budget and cache

/// Records every position sent, with its cut-off and the returned value, batch by batch.
/// With `cut`, it returns `bound + 1` for a candidate whose true cost is above a finite bound.
struct Recorder {
    f: TestFn,
    cut: bool,
    batches: Vec<Vec<(Vec<f64>, f64, f64)>>,
}

impl Recorder {
    fn new(f: TestFn, cut: bool) -> Self {
        Self {
            f,
            cut,
            batches: Vec::new(),
        }
    }

    fn calls(&self) -> usize {
        self.batches.iter().map(Vec::len).sum()
    }

    fn all_positions(&self) -> impl Iterator<Item = &Vec<f64>> {
        self.batches.iter().flatten().map(|(x, _, _)| x)
    }
}

impl Cost for Recorder {
    fn dim(&self) -> usize {
        3
    }

    fn evaluate_batch(&mut self, xs: &[Vec<f64>], bounds: &[f64], out: &mut [f64]) {
        assert_eq!(xs.len(), bounds.len());
        assert_eq!(xs.len(), out.len());
        assert!(!xs.is_empty(), "empty batch sent");
        let mut batch = Vec::new();
        for ((x, &b), o) in xs.iter().zip(bounds).zip(out.iter_mut()) {
            let v = (self.f)(x);
            *o = if self.cut && b.is_finite() && v > b {
                b + 1.0
            } else {
                v
            };
            batch.push((x.clone(), b, *o));
        }
        self.batches.push(batch);
    }
}

fn key(x: &[f64]) -> Vec<u64> {
    x.iter().map(|v| v.to_bits()).collect()
}

/// The costs of an evaluator's scores.
fn costs(scores: Vec<Score>) -> Vec<f64> {
    scores.into_iter().map(|s| s.cost).collect()
}

#[test]
fn budget_is_never_exceeded() {
    for algo in Algo::ALL {
        for budget in [1, 2, 7, 10, 11, 57, 333, 1000, 5000] {
            for seed in 0..3 {
                let mut opt = algo.build_default().expect("defaults are valid");
                let mut rec = Recorder::new(sphere, true);
                let r = opt.run(&mut rec, &sphere_box(), budget, seed).expect("run");
                assert_eq!(rec.calls(), r.evaluations, "{algo} budget {budget}");
                assert!(r.evaluations <= budget, "{algo} budget {budget}");
                if r.stop_reason == StopReason::BudgetExhausted {
                    assert_eq!(r.evaluations, budget, "{algo}: stopped early");
                }
                assert!(r.best_cost.is_finite());
                assert_eq!(r.history.last().map(|h| h.0), Some(r.evaluations));
            }
        }
    }
}

#[test]
fn natural_runs_end_by_themselves() {
    // Default BF-PSO: S + Ned·Nre·Nc·S·(1 + Ns) + S (one dispersal) = 3220 at most.
    for algo in [Algo::BfPso, Algo::Bfo] {
        for seed in 0..4 {
            let r = run_once(algo, seed, 1_000_000);
            assert_eq!(r.stop_reason, StopReason::Completed);
            assert!(r.evaluations <= 3220, "{algo}: {}", r.evaluations);
        }
    }
    let r = run_once(Algo::BfPso, 0, 1_000_000);
    assert!(r.cache_hits > 0, "reproduced twins should hit the cache");
}

/// No position is evaluated twice in a batch, none is sent again after an exact evaluation, and
/// a cut-short one is sent again only with a cut-off that its lower bound does not answer.
fn check_no_repeats(rec: &Recorder) -> usize {
    // key -> (exact known, lower bound)
    let mut seen: HashMap<Vec<u64>, (bool, f64)> = HashMap::new();
    let mut re_evaluations = 0;
    for batch in &rec.batches {
        let mut in_batch = std::collections::HashSet::new();
        for (x, bound, value) in batch {
            let k = key(x);
            assert!(
                in_batch.insert(k.clone()),
                "position {x:?} twice in one batch"
            );
            if let Some(&(exact, lb)) = seen.get(&k) {
                assert!(
                    !exact,
                    "position {x:?} re-evaluated after an exact evaluation"
                );
                assert!(
                    lb <= *bound,
                    "lower bound {lb} above cut-off {bound} not used"
                );
                re_evaluations += 1;
            }
            let exact = !bound.is_finite() || value <= bound;
            seen.insert(k, (exact, *value));
        }
    }
    re_evaluations
}

#[test]
fn cache_never_repeats_an_exact_evaluation() {
    for algo in Algo::ALL {
        for cut in [false, true] {
            for seed in 0..3 {
                let mut opt = algo.build_default().expect("defaults are valid");
                let mut rec = Recorder::new(rastrigin, cut);
                let r = opt.run(&mut rec, &sphere_box(), 3000, seed).expect("run");
                check_no_repeats(&rec);
                assert_eq!(rec.calls(), r.evaluations);
            }
        }
    }
}

#[test]
fn evaluator_memoises_and_dedups() {
    let b = Bounds::cube(3, -1.0, 1.0).expect("valid");
    let mut rec = Recorder::new(sphere, false);
    {
        let mut ev = Evaluator::new(&mut rec, &b, 100);
        let p = vec![0.5, 0.0, -0.25];
        // Same point three times, one clamping to it, one with -0.0: a single evaluation.
        let batch = vec![
            p.clone(),
            p.clone(),
            vec![0.5, -0.0, -0.25],
            vec![0.5, 0.0, -0.25],
        ];
        let c = ev.eval_exact(&batch).expect("budget");
        assert_eq!(costs(c), vec![0.3125; 4]);
        let c = ev
            .eval_exact(&[vec![7.0, 0.0, -0.25], p.clone()])
            .expect("budget");
        assert_eq!(costs(c), vec![1.0625, 0.3125]);
        let r = ev.finish(StopReason::Completed);
        assert_eq!(r.evaluations, 2);
        assert_eq!(r.cache_hits, 4);
        assert_eq!(r.best_x, p);
        assert_eq!(r.history, vec![(1, 0.3125), (2, 0.3125)]);
    }
    // the clamped point was sent as [1, 0, -0.25]
    assert_eq!(rec.batches[1][0].0, vec![1.0, 0.0, -0.25]);
}

#[test]
fn evaluator_caches_cut_values_as_lower_bounds() {
    let b = Bounds::cube(3, -10.0, 10.0).expect("valid");
    let mut rec = Recorder::new(sphere, true);
    let x = vec![vec![2.0, 1.0, 0.0]]; // true cost 5
    {
        let mut ev = Evaluator::new(&mut rec, &b, 100);
        assert_eq!(ev.eval(&x, &[1.0]).map(costs), Ok(vec![2.0])); // cut: lower bound 2
        assert_eq!(ev.eval(&x, &[1.5]).map(costs), Ok(vec![2.0])); // answered by the bound, no call
        assert_eq!(ev.eval(&x, &[3.0]).map(costs), Ok(vec![4.0])); // bound 2 <= 3: re-evaluated, cut
        assert_eq!(ev.eval(&x, &[f64::INFINITY]).map(costs), Ok(vec![5.0])); // exact needed
        assert_eq!(ev.eval(&x, &[1.0]).map(costs), Ok(vec![5.0])); // exact now known
        let r = ev.finish(StopReason::Completed);
        assert_eq!((r.evaluations, r.cache_hits), (3, 2));
        assert_eq!(r.best_cost, 5.0); // cut values never count as best
    }
    // Within one batch, duplicates are sent once with the largest cut-off.
    let mut rec = Recorder::new(sphere, true);
    {
        let mut ev = Evaluator::new(&mut rec, &b, 100);
        let two = vec![x[0].clone(), x[0].clone()];
        assert_eq!(
            ev.eval(&two, &[1.0, f64::INFINITY]).map(costs),
            Ok(vec![5.0, 5.0])
        );
    }
    assert_eq!(rec.batches.len(), 1);
    assert_eq!(rec.batches[0][0].1, f64::INFINITY);
}

#[test]
fn evaluator_partial_batch_at_budget() {
    let b = Bounds::cube(3, -10.0, 10.0).expect("valid");
    let mut rec = Recorder::new(sphere, false);
    let xs: Vec<Vec<f64>> = (0..5).map(|i| vec![5.0 - i as f64, 0.0, 0.0]).collect();
    {
        let mut ev = Evaluator::new(&mut rec, &b, 3);
        assert_eq!(ev.eval_exact(&xs), Err(Halt::Budget));
        let r = ev.finish(StopReason::BudgetExhausted);
        assert_eq!(r.evaluations, 3);
        assert_eq!(r.best_cost, 9.0); // the best of the three evaluated
    }
    assert_eq!(rec.calls(), 3);
}

#[test]
fn rejected_candidates_are_handled() {
    // NaN for half of the box, INFINITY elsewhere far out: runs, best finite.
    let f: TestFn = |x| {
        if x[0] < 0.0 {
            f64::NAN
        } else if x[1] > 4.0 {
            f64::INFINITY
        } else {
            sphere(x)
        }
    };
    for algo in Algo::ALL {
        let mut opt = algo.build_default().expect("valid");
        let r = opt
            .run(&mut FnCost::new(3, f), &sphere_box(), 2000, 3)
            .expect("run");
        assert!(r.best_cost.is_finite() && r.best_x[0] >= 0.0, "{algo}");
        // Everything rejected: no panic, infinite best inside the box.
        let mut all_bad = FnCost::new(3, |_: &[f64]| f64::NAN);
        let r = opt.run(&mut all_bad, &sphere_box(), 500, 3).expect("run");
        assert_eq!(r.best_cost, f64::INFINITY);
        assert!(r.best_x.iter().all(|x| (-5.12..=5.12).contains(x)));
    }
}

#[test]
fn history_is_monotone() {
    for algo in Algo::ALL {
        let r = run_once(algo, 5, 2000);
        for w in r.history.windows(2) {
            assert!(w[1].0 > w[0].0, "{algo}: evaluations must increase");
            assert!(w[1].1 <= w[0].1, "{algo}: best must not get worse");
        }
        assert_eq!(r.history.last().map(|h| h.1), Some(r.best_cost));
    }
}

// ---------------------------------------------------------------- bounds and dispersal

#[test]
fn positions_stay_in_bounds_and_dispersal_is_uniform() {
    // Minimum at the lower corner (10, 10, 10): a reset-to-zero dispersal would show as 0.
    let b = Bounds::cube(3, 10.0, 20.0).expect("valid");
    let corner: TestFn = |x| x.iter().map(|v| (v - 10.0).powi(2)).sum();
    let bfpso = AlgoParams::BfPso(BfPsoParams {
        ped: 1.0,
        ned: 4,
        ..BfPsoParams::default()
    });
    let bfo = AlgoParams::Bfo(BfoParams {
        ped: 1.0,
        ned: 4,
        ..BfoParams::default()
    });
    for params in [bfpso, bfo, Algo::Pso.default_params()] {
        for seed in 0..3 {
            let mut opt = params.clone().build().expect("valid");
            let mut rec = Recorder::new(corner, false);
            opt.run(&mut rec, &b, 5000, seed).expect("run");
            for x in rec.all_positions() {
                assert!(
                    x.iter().all(|v| (10.0..=20.0).contains(v)),
                    "{x:?} out of box"
                );
            }
        }
    }
}

#[test]
fn disperse_redraws_uniformly_inside_the_box() {
    let b = Bounds::cube(3, 10.0, 20.0).expect("valid");
    let space = Space::new(&b);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut rec = Recorder::new(sphere, false);
    let mut ev = Evaluator::new(&mut rec, &b, 10_000);
    let at_corner = Bacterium {
        z: vec![0.0; 3],
        v: vec![0.0; 3],
        cost: Score::of_cost(0.0),
        health: Score::ZERO,
        pbest_z: vec![0.0; 3],
        pbest_cost: Score::of_cost(0.0),
    };
    let mut colony = vec![at_corner; 400];
    disperse(&mut colony, 1.0, Some(0.2), &space, &mut rng, &mut ev).expect("budget");
    let mut mean = [0.0; 3];
    for bact in &colony {
        let x = space.to_real(&bact.z);
        assert!(x.iter().all(|v| (10.0..=20.0).contains(v)));
        assert!(bact.v.iter().all(|v| v.abs() <= 0.2) && bact.v.iter().any(|v| *v != 0.0));
        assert_eq!(bact.pbest_z, bact.z);
        for (m, v) in mean.iter_mut().zip(&x) {
            *m += v / 400.0;
        }
    }
    // uniform on [10, 20]: mean 15, standard error ~0.14
    assert!(mean.iter().all(|m| (m - 15.0).abs() < 0.6), "{mean:?}");
    // ped = 0 moves nobody and evaluates nothing
    let before: Vec<Vec<f64>> = colony.iter().map(|b| b.z.clone()).collect();
    disperse(&mut colony, 0.0, Some(0.2), &space, &mut rng, &mut ev).expect("budget");
    assert!(colony.iter().zip(&before).all(|(b, z)| &b.z == z));
    assert_eq!(ev.finish(StopReason::Completed).evaluations, 400);
}

// ---------------------------------------------------------------- validation and API

fn param_error_name(r: Result<(), Invalid>) -> String {
    match r {
        Err(e) => e.key,
        Ok(()) => panic!("expected an invalid parameter"),
    }
}

#[test]
fn bfpso_params_validation() {
    let d = BfPsoParams::default;
    assert_eq!(d().validate(), Ok(()));
    let cases: Vec<(BfPsoParams, &str)> = vec![
        (BfPsoParams { s: 0, ..d() }, "s"),
        (BfPsoParams { s: 7, ..d() }, "s"),
        (BfPsoParams { nc: 0, ..d() }, "nc"),
        (BfPsoParams { nre: 0, ..d() }, "nre"),
        (BfPsoParams { ned: 0, ..d() }, "ned"),
        (BfPsoParams { ped: 1.5, ..d() }, "ped"),
        (BfPsoParams { ped: -0.1, ..d() }, "ped"),
        (
            BfPsoParams {
                p_mut: f64::NAN,
                ..d()
            },
            "p_mut",
        ),
        (BfPsoParams { c1: -1.0, ..d() }, "c1"),
        (
            BfPsoParams {
                c2: f64::INFINITY,
                ..d()
            },
            "c2",
        ),
        (
            BfPsoParams {
                inertia_w: 1.5,
                ..d()
            },
            "inertia_w",
        ),
        (
            BfPsoParams {
                inertia_w_end: -0.1,
                ..d()
            },
            "inertia_w_end",
        ),
        (
            BfPsoParams {
                step_size: 0.0,
                ..d()
            },
            "step_size",
        ),
        (
            BfPsoParams {
                step_size_end: 2.0,
                ..d()
            },
            "step_size_end",
        ),
        (
            BfPsoParams {
                v_max_frac: 0.0,
                ..d()
            },
            "v_max_frac",
        ),
    ];
    for (p, name) in cases {
        assert_eq!(param_error_name(p.validate()), name);
        assert!(BfPso::new(p.clone()).is_err());
        assert!(AlgoParams::BfPso(p).build().is_err());
    }
    assert_eq!(BfPsoParams { ns: 0, ..d() }.validate(), Ok(()));
}

#[test]
fn pso_params_validation() {
    let p = PsoParams::default;
    assert_eq!(p().validate(), Ok(()));
    assert_eq!(
        param_error_name(
            PsoParams {
                n_particles: 0,
                ..p()
            }
            .validate()
        ),
        "n_particles"
    );
    assert_eq!(
        param_error_name(
            PsoParams {
                max_iterations: 0,
                ..p()
            }
            .validate()
        ),
        "max_iterations"
    );
    assert_eq!(
        param_error_name(PsoParams { p_mut: 2.0, ..p() }.validate()),
        "p_mut"
    );
    assert_eq!(
        param_error_name(
            PsoParams {
                v_max_frac: 1.5,
                ..p()
            }
            .validate()
        ),
        "v_max_frac"
    );
}

#[test]
fn bfo_params_validation() {
    let f = BfoParams::default;
    assert_eq!(f().validate(), Ok(()));
    assert_eq!(param_error_name(BfoParams { s: 3, ..f() }.validate()), "s");
    assert_eq!(
        param_error_name(
            BfoParams {
                ped: f64::NAN,
                ..f()
            }
            .validate()
        ),
        "ped"
    );
    assert_eq!(
        param_error_name(
            BfoParams {
                step_size: -0.1,
                ..f()
            }
            .validate()
        ),
        "step_size"
    );
}

#[test]
fn run_input_validation() {
    let mut opt = Algo::BfPso.build_default().expect("valid");
    let mut cost = FnCost::new(3, sphere);
    let bad = |lo: Vec<f64>, hi: Vec<f64>| Bounds { lo, hi };
    let mut run = |b: &Bounds, budget| opt.run(&mut cost, b, budget, 0).map(|_| ());
    assert_eq!(run(&sphere_box(), 0), Err(OptimError::ZeroBudget));
    assert_eq!(run(&bad(vec![], vec![]), 10), Err(OptimError::EmptyBounds));
    assert_eq!(
        run(&bad(vec![0.0; 3], vec![1.0; 2]), 10),
        Err(OptimError::BoundsLengthMismatch {
            lo_len: 3,
            hi_len: 2
        })
    );
    assert_eq!(
        run(&bad(vec![0.0; 2], vec![1.0; 2]), 10),
        Err(OptimError::DimensionMismatch {
            cost_dim: 3,
            bounds_dim: 2
        })
    );
    for (lo, hi) in [
        (1.0, 1.0),
        (2.0, 1.0),
        (f64::NAN, 1.0),
        (0.0, f64::INFINITY),
        (-f64::MAX, f64::MAX),
    ] {
        let r = run(&bad(vec![0.0, lo, 0.0], vec![1.0, hi, 1.0]), 10);
        assert!(
            matches!(r, Err(OptimError::InvalidBound { index: 1, .. })),
            "{lo} {hi}"
        );
    }
    assert!(Bounds::cube(3, 1.0, 0.0).is_err());
    assert!(Bounds::new(vec![0.0], vec![1.0]).is_ok());
}

#[test]
fn algo_names_and_builders() {
    for algo in Algo::ALL {
        assert_eq!(algo.name().parse::<Algo>(), Ok(algo));
        assert_eq!(algo.to_string(), algo.name());
        assert_eq!(algo.default_params().algo(), algo);
        assert_eq!(algo.build_default().map(|o| o.algo()).ok(), Some(algo));
    }
    assert_eq!(" BFPSO ".parse::<Algo>(), Ok(Algo::BfPso));
    assert_eq!(
        "ga".parse::<Algo>(),
        Err(OptimError::UnknownAlgo("ga".into()))
    );
}

#[test]
fn params_deserialize_with_defaults_and_deny_unknown_fields() {
    use serde::Deserialize;
    use serde::de::value::{Error, MapDeserializer};
    let partial = MapDeserializer::<_, Error>::new([("s", 4u64), ("nc", 3)].into_iter());
    let p = BfPsoParams::deserialize(partial).expect("known fields");
    assert_eq!(
        p,
        BfPsoParams {
            s: 4,
            nc: 3,
            ..BfPsoParams::default()
        }
    );
    let unknown = MapDeserializer::<_, Error>::new([("swarm_size", 4u64)].into_iter());
    assert!(BfPsoParams::deserialize(unknown).is_err());
    let unknown = MapDeserializer::<_, Error>::new([("bogus", 1u64)].into_iter());
    assert!(PsoParams::deserialize(unknown).is_err());
    let unknown = MapDeserializer::<_, Error>::new([("bogus", 1u64)].into_iter());
    assert!(BfoParams::deserialize(unknown).is_err());
}

// ---------------------------------------------------------------- cancellation

/// A sphere that is cancelled after `cancel_after` evaluations, or out of time after
/// `deadline_after`; it keeps the lowest cost it returned.
struct Stopping {
    evaluations: usize,
    cancel_after: usize,
    deadline_after: usize,
    lowest: f64,
}

impl Stopping {
    fn cancelled_after(n: usize) -> Self {
        Self {
            evaluations: 0,
            cancel_after: n,
            deadline_after: usize::MAX,
            lowest: f64::INFINITY,
        }
    }

    fn out_of_time_after(n: usize) -> Self {
        Self {
            cancel_after: usize::MAX,
            deadline_after: n,
            ..Self::cancelled_after(0)
        }
    }
}

impl Cost for Stopping {
    fn dim(&self) -> usize {
        3
    }

    fn evaluate_batch(&mut self, xs: &[Vec<f64>], _bounds: &[f64], out: &mut [f64]) {
        for (x, o) in xs.iter().zip(out.iter_mut()) {
            *o = sphere(x);
            self.lowest = self.lowest.min(*o);
        }
        self.evaluations += xs.len();
    }

    fn cancelled(&self) -> bool {
        self.evaluations >= self.cancel_after
    }

    fn out_of_time(&self, evaluations: usize) -> bool {
        evaluations >= self.deadline_after
    }
}

#[test]
fn a_cancelled_cost_ends_every_algorithm_at_the_next_batch() {
    for algo in Algo::ALL {
        let mut cost = Stopping::cancelled_after(25);
        let mut opt = algo.build_default().unwrap();
        let r = opt.run(&mut cost, &sphere_box(), 100_000, 7).unwrap();
        assert_eq!(r.stop_reason, StopReason::Cancelled, "{algo}");
        // It stops at the first batch boundary after the cancel: at most one batch more.
        assert!(
            r.evaluations >= 25 && r.evaluations <= 25 + 20,
            "{algo}: {}",
            r.evaluations
        );
        assert_eq!(cost.evaluations, r.evaluations, "{algo}");
        // Cancelled before it starts: nothing is evaluated.
        let mut cost = Stopping::cancelled_after(0);
        let r = opt.run(&mut cost, &sphere_box(), 100_000, 7).unwrap();
        assert_eq!(
            (r.stop_reason, r.evaluations),
            (StopReason::Cancelled, 0),
            "{algo}"
        );
        assert!(r.best_cost.is_infinite());
    }
}

#[test]
fn a_deadline_ends_every_algorithm_at_the_next_batch_and_keeps_what_it_found() {
    for algo in Algo::ALL {
        let mut opt = algo.build_default().unwrap();
        let mut whole = Stopping::out_of_time_after(usize::MAX);
        let full = opt.run(&mut whole, &sphere_box(), 400, 7).unwrap();
        let mut cost = Stopping::out_of_time_after(60);
        let r = opt.run(&mut cost, &sphere_box(), 400, 7).unwrap();
        assert_eq!(r.stop_reason, StopReason::Deadline, "{algo}");
        // The batch under way is finished: at most one batch past the deadline.
        assert!(
            r.evaluations >= 60 && r.evaluations <= 60 + 20,
            "{algo}: {}",
            r.evaluations
        );
        assert_eq!(cost.evaluations, r.evaluations, "{algo}");
        // What was evaluated counts: the best is the lowest cost the run saw.
        assert!(r.best_cost.is_finite(), "{algo}");
        assert_eq!(r.best_cost, cost.lowest, "{algo}");
        // A deadline cuts the run short and changes nothing before it: its history is the
        // whole run's up to there (what a replay of a recorded deadline relies on).
        assert!(full.evaluations > r.evaluations, "{algo}");
        assert_eq!(r.history[..], full.history[..r.history.len()], "{algo}");
        // Out of time from the start: nothing is evaluated.
        let mut cost = Stopping::out_of_time_after(0);
        let r = opt.run(&mut cost, &sphere_box(), 400, 7).unwrap();
        assert_eq!(
            (r.stop_reason, r.evaluations),
            (StopReason::Deadline, 0),
            "{algo}"
        );
    }
}

// ---------------------------------------------------------------- warm starts

#[test]
fn a_warm_start_is_in_the_first_batch_and_the_search_goes_on_from_it() {
    // Rosenbrock's minimum at (1, 1, 1) as a warm start: every algorithm's first batch holds
    // it, so its best is exact from the start; a second, out-of-box start is clamped in.
    for algo in Algo::ALL {
        let mut opt = algo.build_default().expect("valid");
        let starts = vec![vec![1.0, 1.0, 1.0], vec![9.0, -9.0, 0.0], vec![0.5]];
        let r = opt
            .run_from(
                &mut FnCost::new(3, rosenbrock),
                &rosenbrock_box(),
                300,
                5,
                &starts,
            )
            .expect("run");
        assert_eq!(r.best_cost, 0.0, "{algo:?}: {}", r.best_cost);
        assert_eq!(r.best_x, vec![1.0, 1.0, 1.0], "{algo:?}");
        // Without it, 300 evaluations do not find the minimum exactly.
        let cold = algo
            .build_default()
            .expect("valid")
            .run(&mut FnCost::new(3, rosenbrock), &rosenbrock_box(), 300, 5)
            .expect("run");
        assert!(cold.best_cost > 0.0, "{algo:?}");
    }
}

// ---------------------------------------------------------------- constraints (Deb's rules)

/// A small feasible ball far from the box's centre, in the box [-5.12, 5.12]^3: the ball of
/// radius 0.4 (4 % of the range) about (3.5, -3.5, 3.5), 0.025 % of the box (a uniform sample
/// of 1500 holds a point of it with probability 0.31). Inside, the sphere about
/// (3.3, -3.3, 3.3), at most (0.35 + 0.4)² ≈ 0.56; outside, infeasible by the distance to the
/// ball.
const BALL_CENTRE: [f64; 3] = [3.5, -3.5, 3.5];
const BALL_RADIUS: f64 = 0.4;
const BALL_OPTIMUM: [f64; 3] = [3.3, -3.3, 3.3];

fn ball_score(x: &[f64]) -> Score {
    let dist = x
        .iter()
        .zip(BALL_CENTRE)
        .map(|(a, c)| (a - c).powi(2))
        .sum::<f64>()
        .sqrt();
    if dist > BALL_RADIUS {
        Score::infeasible(dist - BALL_RADIUS)
    } else {
        Score::of_cost(
            x.iter()
                .zip(BALL_OPTIMUM)
                .map(|(a, o)| (a - o).powi(2))
                .sum(),
        )
    }
}

/// The ball problem with its violation graded.
struct Graded;

/// The same problem as the optimisers saw it before: every infeasible candidate a flat `+∞`
/// (only `evaluate_batch`, so the default `evaluate_scored` gives violation 0).
struct Flat;

impl Cost for Graded {
    fn dim(&self) -> usize {
        3
    }

    fn evaluate_batch(&mut self, xs: &[Vec<f64>], _bounds: &[f64], out: &mut [f64]) {
        for (x, o) in xs.iter().zip(out.iter_mut()) {
            *o = ball_score(x).cost;
        }
    }

    fn evaluate_scored(&mut self, xs: &[Vec<f64>], _bounds: &[f64], out: &mut [Score]) {
        for (x, o) in xs.iter().zip(out.iter_mut()) {
            *o = ball_score(x);
        }
    }
}

impl Cost for Flat {
    fn dim(&self) -> usize {
        3
    }

    fn evaluate_batch(&mut self, xs: &[Vec<f64>], bounds: &[f64], out: &mut [f64]) {
        Graded.evaluate_batch(xs, bounds, out);
    }
}

#[test]
fn the_graded_violation_leads_every_algorithm_into_a_small_feasible_region() {
    for algo in Algo::ALL {
        let mut found = [0usize; 2];
        for seed in SEEDS {
            let mut opt = algo.build_default().expect("valid");
            let graded = opt
                .run(&mut Graded, &sphere_box(), 1500, seed)
                .expect("run");
            let flat = opt.run(&mut Flat, &sphere_box(), 1500, seed).expect("run");
            for ((n, r), grades) in found.iter_mut().zip([&graded, &flat]).zip([true, false]) {
                if r.best_cost.is_finite() {
                    *n += 1;
                    // What a run returns as its best is feasible, and its cost is the truth.
                    assert_eq!(ball_score(&r.best_x), Score::of_cost(r.best_cost), "{algo}");
                    assert_eq!(r.best_violation, 0.0);
                } else {
                    // Nothing accepted: a graded run returns its least violating candidate;
                    // the flat cost grades nothing (violation 0, cost +inf).
                    assert_eq!(r.best_violation > 0.0, grades, "{algo}: {r:?}");
                }
            }
            // Near the optimum, not merely feasible.
            assert!(
                graded.best_cost < 0.1,
                "{algo} seed {seed}: graded best {}",
                graded.best_cost
            );
        }
        assert_eq!(found[0], SEEDS.count(), "{algo}: graded {found:?}");
        assert!(
            found[1] <= 1,
            "{algo}: flat +inf found it in {} seeds",
            found[1]
        );
    }
}

/// Scores a position by its first coordinate: feasible (cost x0²) for x0 <= 0, infeasible by
/// x0 beyond; records every position sent with its cut-off.
struct HalfLine {
    sent: Vec<(Vec<f64>, f64)>,
}

impl Cost for HalfLine {
    fn dim(&self) -> usize {
        1
    }

    fn evaluate_batch(&mut self, _xs: &[Vec<f64>], _bounds: &[f64], _out: &mut [f64]) {
        unreachable!("the evaluator asks for scores");
    }

    fn evaluate_scored(&mut self, xs: &[Vec<f64>], bounds: &[f64], out: &mut [Score]) {
        for ((x, &b), o) in xs.iter().zip(bounds).zip(out.iter_mut()) {
            self.sent.push((x.clone(), b));
            *o = if x[0] > 0.0 {
                // A cost below the cut-off that the evaluator must ignore: infeasible is +inf.
                Score {
                    cost: 0.0,
                    violation: x[0],
                }
            } else if b.is_finite() && x[0] * x[0] > b {
                Score::of_cost(b + 1e-3) // cut short
            } else {
                Score::of_cost(x[0] * x[0])
            };
        }
    }
}

#[test]
fn the_cache_keeps_violations_exact_and_the_best_feasible() {
    let b = Bounds::cube(1, -10.0, 10.0).expect("valid");
    let mut cost = HalfLine { sent: Vec::new() };
    {
        let mut ev = Evaluator::new(&mut cost, &b, 100);
        // Infeasible only: the best is the least violating, its cost +inf, nothing accepted.
        let s = ev
            .eval(&[vec![3.0], vec![2.0]], &[1.0, 1.0])
            .expect("budget");
        assert_eq!(s, vec![Score::infeasible(3.0), Score::infeasible(2.0)]);
        // A violation under a finite cut-off is exact: answered from the cache under any cut-off.
        let s = ev
            .eval(&[vec![2.0], vec![3.0]], &[f64::INFINITY, 0.5])
            .expect("budget");
        assert_eq!(s, vec![Score::infeasible(2.0), Score::infeasible(3.0)]);
        // A cut-short feasible value is a lower bound, as without constraints.
        let s = ev.eval(&[vec![-2.0]], &[1.0]).expect("budget");
        assert_eq!(s, vec![Score::of_cost(1.001)]);
        assert_eq!(
            ev.eval(&[vec![-2.0]], &[0.5]),
            Ok(vec![Score::of_cost(1.001)])
        );
        let s = ev.eval(&[vec![-2.0]], &[f64::INFINITY]).expect("budget");
        assert_eq!(s, vec![Score::of_cost(4.0)]);
        let r = ev.finish(StopReason::Completed);
        assert_eq!((r.evaluations, r.cache_hits), (4, 3));
        // The history is of accepted costs: +inf until x = -2 was evaluated exactly.
        assert_eq!(
            r.history,
            vec![(2, f64::INFINITY), (3, f64::INFINITY), (4, 4.0)]
        );
        assert_eq!(
            (r.best_x, r.best_cost, r.best_violation),
            (vec![-2.0], 4.0, 0.0)
        );
    }
    assert_eq!(cost.sent.len(), 4);
    let mut cost = HalfLine { sent: Vec::new() };
    let mut ev = Evaluator::new(&mut cost, &b, 100);
    ev.eval_exact(&[vec![3.0], vec![0.5]]).expect("budget");
    let r = ev.finish(StopReason::Completed);
    assert_eq!(
        (r.best_x, r.best_cost, r.best_violation),
        (vec![0.5], f64::INFINITY, 0.5)
    );
}
