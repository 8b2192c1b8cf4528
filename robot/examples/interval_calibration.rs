//! How well the identification's intervals are calibrated on emulated rigs picked by a seed
//! (every identified parameter off nominal by a factor drawn in [0.7, 1.3], as the recovery
//! test), or on experiment files whose headers carry the rig's true values.
//!
//! Per parameter, the z-score (MAP − truth)/sd in ln θ with three sds at the MAP: the Laplace
//! one; the Laplace one with the held supplies' uncertainty added
//! ([`fit::held_supplies`], what `identify` reports); and the sandwich `H⁻¹VH⁻¹`, V the
//! score's long-run covariance over batches of 1, 100 and 1000 samples
//! ([`fit::score_curvatures`]: model error correlated in time would show there). With
//! `--mcmc N` it also runs `identify`'s chains (N iterations, then on in blocks up to 32N
//! until they converge, as `identify` does; `identify`'s default N is 2000), counts the 95 % intervals that hold the truth and
//! prints the recovery table.
//!
//! ```text
//! cargo run --release -p teleop-robot --example interval_calibration -- [--mcmc N] SEED...
//! cargo run --release -p teleop-robot --example interval_calibration -- [--mcmc N] --files A.csv B.csv ...
//! ```

use std::error::Error;
use std::path::PathBuf;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_robot::hydraulics::HydraulicParams;
use teleop_robot::identify::experiment::{self, EXPERIMENTS, ExperimentSettings};
use teleop_robot::identify::fit::{self, FitSettings};
use teleop_robot::identify::run::{self, Identification, IdentifySettings, residual_taus};
use teleop_robot::identify::{DataRules, ExperimentData, Posterior, data};
use teleop_robot::plant::RigConfig;
use teleop_robot::runtime::ThreadedRunner;

const BATCHES: [usize; 3] = [1, 100, 1000];

/// The three experiments identification uses (the held-out one dropped) on the rig of `seed`,
/// and the rig's true parameters.
fn seeded(
    seed: u64,
    nominal: &HydraulicParams,
) -> Result<(Vec<ExperimentData>, HydraulicParams), Box<dyn Error>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rig = RigConfig::default();
    for k in nominal.ranges.keys() {
        rig.relative
            .0
            .insert(k.to_owned(), rng.random_range(-0.3..=0.3));
    }
    let settings = ExperimentSettings::default();
    let mut out = Vec::new();
    let mut truth = None;
    for spec in EXPERIMENTS.iter().filter(|s| !s.held_out) {
        let mut plant = experiment::emulated_rig(spec, &settings, nominal, &rig, seed);
        truth.get_or_insert_with(|| plant.model().params().clone());
        let pt = plant.model().params().supply.pt_pa;
        out.push(experiment::run(spec, &settings, &mut plant, pt, seed)?);
    }
    Ok((out, truth.ok_or("no experiment")?))
}

fn from_files(
    files: &[PathBuf],
    nominal: &HydraulicParams,
) -> Result<(Vec<ExperimentData>, HydraulicParams), Box<dyn Error>> {
    let rules = DataRules::default();
    let d = files
        .iter()
        .map(|p| data::read_csv(p, &rules))
        .collect::<Result<Vec<_>, _>>()?;
    let mut truth = nominal.clone();
    let header = d.first().map(ExperimentData::truth).unwrap_or_default();
    if header.is_empty() {
        return Err(
            "no `true.<key>` lines in the first file's header (not an emulated rig?)".into(),
        );
    }
    for (k, v) in header {
        if let Some(x) = truth.get_mut(&k) {
            *x = v;
        }
    }
    Ok((d, truth))
}

fn main() -> Result<(), Box<dyn Error>> {
    let (mcmc, files, seeds) = parse_args()?;
    let nominal = HydraulicParams::default();
    let cases: Vec<(String, u64)> = if files.is_empty() {
        seeds
            .iter()
            .map(|s| (format!("rig seed {s}"), *s))
            .collect()
    } else {
        vec![("files".to_owned(), 1)]
    };
    if cases.is_empty() {
        return Err("give rig seeds, or --files with experiment CSVs".into());
    }
    let runner = ThreadedRunner::per_core();
    let mut tally = Tally {
        misses: vec![0usize; 2 + BATCHES.len()],
        ..Tally::default()
    };
    for (name, seed) in &cases {
        let (data, truth) = if files.is_empty() {
            seeded(*seed, &nominal)?
        } else {
            from_files(&files, &nominal)?
        };
        z_scores(name, &nominal, &data, &truth, &runner, &mut tally)?;
        if let Some(iterations) = mcmc {
            chains(
                iterations,
                *seed,
                (&nominal, &truth),
                &data,
                &runner,
                &mut tally,
            )?;
        }
    }
    let Tally {
        misses,
        total,
        covered,
        converged,
    } = tally;
    print!(
        "|z| > 1.96 in {total}: Laplace {}, +supply {}",
        misses[0], misses[1]
    );
    for (b, m) in BATCHES.iter().zip(&misses[2..]) {
        print!(", sandwich b={b} {m}");
    }
    println!();
    if mcmc.is_some() {
        println!(
            "chains: {covered} of {total} intervals hold the truth; {converged} of {} runs converged",
            cases.len()
        );
    }
    Ok(())
}

/// `--mcmc N`, `--files ...` and the seeds.
type Args = (Option<usize>, Vec<PathBuf>, Vec<u64>);

fn parse_args() -> Result<Args, Box<dyn Error>> {
    let mut args = std::env::args().skip(1).peekable();
    let mut mcmc = None;
    let mut files = Vec::new();
    let mut seeds = Vec::new();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--mcmc" => mcmc = Some(args.next().ok_or("--mcmc needs N")?.parse::<usize>()?),
            "--files" => files.extend(args.by_ref().map(PathBuf::from)),
            s => seeds.push(s.parse::<u64>()?),
        }
    }
    Ok((mcmc, files, seeds))
}

/// What the cases add up to: per sd, the z-scores beyond ±1.96; the parameters; and, with
/// the chains, the intervals that hold the truth and the runs that converged.
#[derive(Debug, Default)]
struct Tally {
    misses: Vec<usize>,
    total: usize,
    covered: usize,
    converged: usize,
}

/// Prints one case's z-scores at the MAP under each sd (Laplace, with the supplies, the
/// sandwiches) and counts them in `tally`.
fn z_scores(
    name: &str,
    nominal: &HydraulicParams,
    data: &[ExperimentData],
    truth: &HydraulicParams,
    runner: &ThreadedRunner,
    tally: &mut Tally,
) -> Result<(), Box<dyn Error>> {
    let mut post = Posterior::new(nominal, data, 2, runner)?;
    let fs = FitSettings::default();
    let f1 = fit::fit_map(&post, &post.theta_of(nominal), &fs).ok_or("diverges")?;
    let tau = residual_taus(&post, &f1.theta);
    post.set_weights(tau.map(|t| 1.0 / t));
    let f2 = fit::fit_map(&post, &f1.theta, &fs).ok_or("diverges")?;
    let supplies = fit::held_supplies(&post, &f2.theta, fs.fd_step).ok_or("diverges")?;
    let mut covs = vec![
        f2.covariance.clone(),
        &f2.covariance + fit::held_supply_covariance(&supplies, post.dim()),
    ];
    for b in BATCHES {
        let (h, v) = fit::score_curvatures(&post, &f2.theta, b, fs.fd_step).ok_or("diverges")?;
        let h_inv = h.cholesky().ok_or("singular H")?.inverse();
        covs.push(&h_inv * v * &h_inv);
    }
    let t_true = post.theta_of(truth);
    println!("{name}: residual τ per channel {tau:.1?}");
    print!(
        "  {:>28} {:>9} {:>9}",
        "z = (MAP − truth)/sd", "Laplace", "+supply"
    );
    for b in BATCHES {
        print!(" {:>9}", format!("V b={b}"));
    }
    println!();
    for (j, k) in post.keys().iter().enumerate() {
        print!("  {k:>28}");
        for (i, c) in covs.iter().enumerate() {
            let z = (f2.theta[j] - t_true[j]) / c[(j, j)].sqrt();
            tally.misses[i] += usize::from(z.abs() > 1.96);
            print!(" {z:>9.2}");
        }
        println!();
        tally.total += 1;
    }
    Ok(())
}

/// Runs `identify`'s chains on one case (`iterations`, then on to 32 times as many until
/// they converge), prints their coverage and the recovery table, and counts them in `tally`.
fn chains(
    iterations: usize,
    seed: u64,
    (nominal, truth): (&HydraulicParams, &HydraulicParams),
    data: &[ExperimentData],
    runner: &ThreadedRunner,
    tally: &mut Tally,
) -> Result<(), Box<dyn Error>> {
    let s = IdentifySettings {
        iterations,
        max_iterations: 32 * iterations,
        seed,
        ..IdentifySettings::default()
    };
    let t0 = std::time::Instant::now();
    let mut post2 = Posterior::new(nominal, data, 2, runner)?;
    let truth_map = post2
        .keys()
        .iter()
        .filter_map(|k| Some((k.clone(), truth.get(k)?)))
        .collect();
    let id = run::identify(&mut post2, nominal, &truth_map, &s, &mut |_, _| {})?;
    let wall_s = t0.elapsed().as_secs_f64();
    let inside = id
        .params
        .iter()
        .filter(|p| p.covers_truth() == Some(true))
        .count();
    let outside: Vec<&str> = id
        .params
        .iter()
        .filter(|p| p.covers_truth() == Some(false))
        .map(|p| p.key.as_str())
        .collect();
    let rhat = id.params.iter().map(|p| p.rhat).fold(0.0, f64::max);
    let ess = id
        .params
        .iter()
        .map(|p| p.ess_bulk.min(p.ess_tail))
        .fold(f64::INFINITY, f64::min);
    println!(
        "  chains ({} of at most {} iterations): {inside}/{} intervals hold the truth, outside {outside:?}; \
         acceptance {:.3} (independence steps {}), max R-hat {rhat:.4}, min ESS {ess:.0}, converged {}; {wall_s:.1} s",
        id.iterations,
        s.max_iterations,
        id.params.len(),
        id.acceptance,
        id.independence_acceptance
            .map_or("none".to_owned(), |a| format!("{a:.3}")),
        id.converged
    );
    tally.covered += inside;
    tally.converged += usize::from(id.converged);
    recovery_table(&id, nominal);
    Ok(())
}

/// The recovery table, each value in % off nominal.
fn recovery_table(id: &Identification, nominal: &HydraulicParams) {
    println!(
        "  | parameter | true | MAP | 95 % interval | R-hat | ESS (bulk, tail) | weak | holds |"
    );
    println!("  |---|---|---|---|---|---|---|---|");
    for p in &id.params {
        let nom = nominal.get(&p.key).unwrap_or(f64::NAN);
        let pct = |v: f64| 100.0 * (v / nom - 1.0);
        println!(
            "  | {} | {:+.4} % | {:+.4} % | [{:+.4}, {:+.4}] % | {:.4} | {:.0}, {:.0} | {} | {} |",
            p.key,
            pct(p.truth.unwrap_or(f64::NAN)),
            pct(p.map),
            pct(p.q025),
            pct(p.q975),
            p.rhat,
            p.ess_bulk,
            p.ess_tail,
            if p.weak { "weak" } else { "no" },
            if p.covers_truth() == Some(true) {
                "yes"
            } else {
                "NO"
            }
        );
    }
}
