//! `experiment`, `identify` and `loglik`: learning the shadow simulator from the rig's data.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use teleop_common::config;
use teleop_common::config::Validate;
use teleop_robot::hydraulics::HydraulicParams;
use teleop_robot::identify::data::ExperimentData;
use teleop_robot::identify::experiment::{self, EXPERIMENTS, ExperimentSettings};
use teleop_robot::identify::run::{self, Identification, IdentifySettings, SamplerKind, Stage};
use teleop_robot::identify::{DataRules, Posterior, data, output, predictive, recording};
use teleop_robot::plant::RigConfig;
use teleop_robot::report::plot::identify as plots;
use teleop_robot::runtime::ThreadedRunner;

/// `teleop-robot experiment`.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// Directory for the data files (created): one `<experiment>.csv` per experiment.
    #[arg(long)]
    out: PathBuf,
    /// Nominal plant parameters (TOML); default: the paper's values.
    #[arg(long)]
    params: Option<PathBuf>,
    /// Emulated-rig file (TOML; see deploy/rigs/); default: the built-in rig.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Seed of the rig's sensor noise and of the PRBS.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Length of each experiment [s].
    #[arg(long, default_value_t = 5.0)]
    duration_s: f64,
    /// Run only these experiments (comma-separated names; default: all four).
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
}

pub fn experiment(a: ExperimentArgs) -> Result<()> {
    let nominal: HydraulicParams = match &a.params {
        Some(p) => config::load_toml(p)?,
        None => HydraulicParams::default(),
    };
    let rig = RigConfig::load(a.rig.as_deref(), &nominal)?;
    if !(a.duration_s.is_finite() && (1.0..=600.0).contains(&a.duration_s)) {
        bail!("--duration-s must be in [1, 600], got {}", a.duration_s);
    }
    for name in &a.only {
        if experiment::by_name(name).is_none() {
            let names: Vec<&str> = EXPERIMENTS.iter().map(|e| e.name).collect();
            bail!(
                "--only: no experiment `{name}` (there are: {})",
                names.join(", ")
            );
        }
    }
    let settings = ExperimentSettings {
        duration_s: a.duration_s,
        ..ExperimentSettings::default()
    };
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    for spec in EXPERIMENTS
        .iter()
        .filter(|s| a.only.is_empty() || a.only.iter().any(|n| n == s.name))
    {
        let mut plant = experiment::emulated_rig(spec, &settings, &nominal, &rig, a.seed);
        let truth = experiment::truth_metadata(&plant);
        let pt_pa = plant.model().params().supply.pt_pa;
        let mut data = experiment::run(spec, &settings, &mut plant, pt_pa, a.seed)?;
        data.meta.insert("rig".into(), "emulated".into());
        data.meta.extend(truth);
        let path = a.out.join(format!("{}.csv", spec.name));
        std::fs::write(&path, data.to_csv())
            .with_context(|| format!("writing {}", path.display()))?;
        let (lo, hi) = data
            .x_m
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &x| {
                (l.min(x), h.max(x))
            });
        println!(
            "{:<14} {} rows  x {lo:.3}..{hi:.3} m  {}{}",
            spec.name,
            data.len(),
            path.display(),
            if spec.held_out { "  (held out)" } else { "" }
        );
    }
    Ok(())
}

/// `teleop-robot identify`.
#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// Experiment data (CSV, see `teleop-robot experiment`), or a robot station's recording
    /// (`run --record`, .mcap: one experiment per run of consecutive ticks; the tank pressure
    /// from --params, the load taken as 0 kg: a run that carried a mass biases the fit);
    /// repeatable. A file whose header says `held_out = true` is used for
    /// validation only.
    #[arg(long, num_args = 1.., required_unless_present = "list_params")]
    data: Vec<PathBuf>,
    /// More validation-only files (never in the likelihood).
    #[arg(long, num_args = 1..)]
    held_out: Vec<PathBuf>,
    /// Output directory (created): posterior.md, summary.json, correlation.csv,
    /// identified.toml, traces.png, pairs.png, predictive_<experiment>.png.
    #[arg(long, required_unless_present = "list_params")]
    out: Option<PathBuf>,
    /// Plant file to start from: its values are the first guess and its [ranges] the priors
    /// (the keys listed are identified); default: deploy/config/plant.toml's values.
    #[arg(long)]
    params: Option<PathBuf>,
    /// Print the identified parameters, in θ's order (the order `loglik` reads), and exit.
    #[arg(long)]
    list_params: bool,
    /// Sampler: dram | ensemble.
    #[arg(long, default_value = "dram")]
    sampler: String,
    /// DRAM chains (at least 4).
    #[arg(long, default_value_t = 4)]
    chains: usize,
    /// DRAM with delayed rejection: a second proposal, 1/5 the size, after each rejection.
    /// Off by default (plain adaptive Metropolis): started from the Laplace covariance, the
    /// chains converge in fewer evaluations without it.
    #[arg(long)]
    delayed_rejection: bool,
    /// DRAM: probability that a step is an independence step instead of the random walk,
    /// from the Laplace approximation at the MAP (then from the chains' pooled mean and
    /// covariance); 0 turns them off. Where the posterior is near Gaussian most are accepted
    /// and the chains converge in a fraction of the iterations; their acceptance is reported.
    #[arg(long, default_value_t = 0.5)]
    independence_weight: f64,
    /// Ensemble walkers (even, at least twice the number of parameters); default 2·d + 2.
    #[arg(long)]
    walkers: Option<usize>,
    /// Iterations per chain or walker of the first run, burn-in included.
    #[arg(long, default_value_t = 2_000)]
    iterations: usize,
    /// While the chains have not converged (R-hat > 1.01 or ESS < 400), they run on in
    /// blocks (a quarter of the iterations so far, at least an eighth of --iterations and
    /// 100) up to this many in all (burn-in the same fraction of the total); default 32 ×
    /// --iterations; equal to --iterations, the chains run once.
    #[arg(long)]
    max_iterations: Option<usize>,
    /// Fraction of the iterations dropped as burn-in (the chains start near the MAP).
    #[arg(long, default_value_t = 0.25)]
    burn_in_fraction: f64,
    /// Seed of the chains' starts and of the sampler.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// RK4 steps per sample in the likelihood (the shadow uses the plant file's own).
    #[arg(long, default_value_t = 2)]
    substeps: u32,
    /// The data's sampling period [ms]; a CSV with another is refused. A recording's states
    /// carry loop ticks, not times: they are read at this period (the station's
    /// loop.period_ms).
    #[arg(long, default_value_t = 1.0)]
    dt_ms: f64,
    /// Shortest usable file [s]: a shorter CSV is refused; a recording's shorter runs are left
    /// out (and counted).
    #[arg(long, default_value_t = 1.0)]
    min_duration_s: f64,
    /// Write identified.toml even when the chains have not converged.
    #[arg(long)]
    force: bool,
    /// Threads for the replays (default: one per core).
    #[arg(long)]
    threads: Option<usize>,
}

/// `teleop-robot loglik`.
#[derive(Debug, Args)]
pub struct LoglikArgs {
    /// Experiment data (CSV or a robot recording), as for `identify`.
    #[arg(long, num_args = 1.., required = true)]
    data: Vec<PathBuf>,
    /// Plant file (the values of the keys not identified, and the [ranges]).
    #[arg(long)]
    params: Option<PathBuf>,
    /// RK4 steps per sample.
    #[arg(long, default_value_t = 2)]
    substeps: u32,
    /// Residual autocorrelation times x,p1,p2,us (identify's posterior.md and summary.json
    /// give them); the likelihood weighs each channel by 1/τ. Default 1,1,1,1.
    #[arg(long, value_delimiter = ',', num_args = 4)]
    tau: Vec<f64>,
    /// The data's sampling period [ms].
    #[arg(long, default_value_t = 1.0)]
    dt_ms: f64,
}

fn load_start(params: &Option<PathBuf>) -> Result<HydraulicParams> {
    Ok(match params {
        Some(p) => config::load_toml(p)?,
        None => HydraulicParams::default(),
    })
}

/// One data file's experiments: a CSV is one; a robot station's recording (`.mcap`) gives one
/// per run of consecutive ticks (the tank pressure, not measured, from the plant file).
fn read_data(path: &Path, rules: &DataRules, pt_pa: f64) -> Result<Vec<data::ExperimentData>> {
    if path.extension().is_some_and(|e| e == "mcap") {
        let r = recording::read_recording(path, rules, pt_pa)?;
        eprintln!(
            "{}: {} robot states, {} gap(s); {} run(s) of consecutive ticks used, {} shorter than {} s left out",
            path.display(),
            r.states,
            r.gaps,
            r.runs.len(),
            r.short_runs,
            rules.min_duration_s
        );
        Ok(r.runs)
    } else {
        Ok(vec![data::read_csv(path, rules)?])
    }
}

fn data_rules(dt_ms: f64, min_duration_s: f64) -> Result<DataRules> {
    if !(dt_ms.is_finite() && dt_ms > 0.0 && dt_ms <= 1000.0) {
        bail!("--dt-ms must be in (0, 1000], got {dt_ms}");
    }
    if !(min_duration_s.is_finite() && min_duration_s >= 0.0) {
        bail!("--min-duration-s must be ≥ 0, got {min_duration_s}");
    }
    Ok(DataRules {
        dt_s: dt_ms * 1e-3,
        min_duration_s,
        ..DataRules::default()
    })
}

pub fn identify(a: IdentifyArgs) -> Result<()> {
    let start = load_start(&a.params)?;
    if a.list_params {
        for k in start.ranges.keys() {
            println!("{k}");
        }
        return Ok(());
    }
    let Some(out) = a.out.clone() else {
        bail!("--out is required");
    };
    let settings = identify_settings(&a)?;
    if a.substeps == 0 || a.substeps > 100 {
        bail!("--substeps must be in 1..=100, got {}", a.substeps);
    }
    let rules = data_rules(a.dt_ms, a.min_duration_s)?;
    let runner = match a.threads {
        Some(0) => bail!("--threads must be at least 1"),
        Some(n) => ThreadedRunner::new(n),
        None => ThreadedRunner::per_core(),
    };
    let (fit_data, held_out) = read_fit_and_held_out(&a, &rules, start.supply.pt_pa)?;
    let truth = fit_data[0].truth();
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut post = Posterior::new(&start, &fit_data, a.substeps, &runner)?;
    eprintln!(
        "identifying {} parameters from {} file(s) ({} held out)",
        post.dim(),
        fit_data.len(),
        held_out.len()
    );
    let (id, wall_s) = identify_with_bar(&mut post, &start, &truth, &settings)?;
    let mut files = Vec::new();
    let predictions = predict(
        &id,
        &post,
        &start,
        (&fit_data, &held_out),
        &a,
        &out,
        &mut files,
    )?;
    let info = run_info(&a, &settings, &id, (&fit_data, &held_out), wall_s);
    let names: Vec<String> = fit_data.iter().map(|d| d.name.clone()).collect();
    let summary = output::summary(&id, info, predictions, &names);
    let table = output::table(&summary, &id);
    write_outputs(&id, &summary, &table, a.force, &out, &mut files)?;
    print!("{table}");
    for f in &files {
        println!("wrote {}", f.display());
    }
    if !id.converged {
        let msg = format!(
            "the chains have not converged: {}",
            id.not_converged.join("; ")
        );
        if a.force {
            eprintln!("warning: {msg}; identified.toml written anyway (--force)");
        } else {
            bail!(
                "{msg}; no identified.toml written (after {} iterations; run longer with \
                 --iterations or --max-iterations, or --force)",
                id.iterations
            );
        }
    }
    Ok(())
}

/// The identification's settings from the flags, checked by [`IdentifySettings`]'s own
/// bounds; a bad value is named by its flag.
fn identify_settings(a: &IdentifyArgs) -> Result<IdentifySettings> {
    let sampler = match a.sampler.as_str() {
        "dram" => SamplerKind::Dram,
        "ensemble" => SamplerKind::Ensemble,
        other => bail!("--sampler must be dram or ensemble, got `{other}`"),
    };
    let settings = IdentifySettings {
        sampler,
        chains: a.chains,
        delayed_rejection: a.delayed_rejection,
        independence_weight: a.independence_weight,
        walkers: a.walkers,
        iterations: a.iterations,
        max_iterations: a.max_iterations.unwrap_or(32 * a.iterations),
        burn_in_fraction: a.burn_in_fraction,
        seed: a.seed,
        ..IdentifySettings::default()
    };
    match settings.validate() {
        Ok(()) => Ok(settings),
        Err(e) if e.key == "max_iterations" => bail!(
            "--max-iterations ({}) must be at least --iterations ({})",
            settings.max_iterations,
            settings.iterations
        ),
        Err(e) => bail!("--{} {}", e.key.replace('_', "-"), e.reason),
    }
}

/// Every `--data` file's experiments, split by their `held_out` mark, and the
/// `--held-out` files'; all read and checked before any sampling.
fn read_fit_and_held_out(
    a: &IdentifyArgs,
    rules: &DataRules,
    pt_pa: f64,
) -> Result<(Vec<ExperimentData>, Vec<ExperimentData>)> {
    let mut fit_data = Vec::new();
    let mut held_out = Vec::new();
    for p in &a.data {
        for d in read_data(p, rules, pt_pa)? {
            if d.meta.get("held_out").is_some_and(|v| v == "true") {
                held_out.push(d);
            } else {
                fit_data.push(d);
            }
        }
    }
    for p in &a.held_out {
        held_out.extend(read_data(p, rules, pt_pa)?);
    }
    if fit_data.is_empty() {
        bail!("every --data file is marked held_out: nothing to identify from");
    }
    Ok((fit_data, held_out))
}

/// [`run::identify`] with a progress bar on stderr (the MAP's fits, then the sampling);
/// returns the identification and its wall time [s].
fn identify_with_bar(
    post: &mut Posterior<'_>,
    start: &HydraulicParams,
    truth: &BTreeMap<String, f64>,
    settings: &IdentifySettings,
) -> Result<(Identification, f64)> {
    let bar = ProgressBar::new(settings.iterations as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix:>8} [{bar:36}] {pos}/{len} {elapsed_precise} ETA {eta_precise} {msg}",
        )
        .map_err(|e| anyhow::anyhow!("progress bar template: {e}"))?
        .progress_chars("=> "),
    );
    bar.set_prefix("MAP");
    let t0 = Instant::now();
    // When sampling began: the MAP's share of the wall time.
    let mut sampling_from: Option<Instant> = None;
    let id = run::identify(post, start, truth, settings, &mut |stage, p| match stage {
        Stage::Fit => {
            bar.set_prefix("MAP");
            bar.set_message(format!("fit {}/{}", p.iterations_done, p.iterations_total));
        }
        Stage::Sample => {
            sampling_from.get_or_insert_with(Instant::now);
            bar.set_prefix("sampling");
            // A run extended until convergence lengthens the bar by each block.
            let end = p.iterations_overall + p.iterations_total - p.iterations_done;
            if end as u64 > bar.length().unwrap_or(0) {
                bar.set_length(end as u64);
            }
            bar.set_position(p.iterations_overall as u64);
            let rhat = p
                .max_split_rhat
                .map_or("—".to_owned(), |r| format!("{r:.3}"));
            bar.set_message(format!("acc {:.2} R-hat {rhat}", p.acceptance_rate));
        }
    })?;
    bar.finish_and_clear();
    let wall_s = t0.elapsed().as_secs_f64();
    let map_s = sampling_from.map_or(wall_s, |t| (t - t0).as_secs_f64());
    tracing::info!(map_s, sampling_s = wall_s - map_s, "identification done");
    Ok((id, wall_s))
}

/// The predictive band of every experiment, fitted then held out: its line of the summary,
/// and its figure (added to `files`).
fn predict(
    id: &Identification,
    post: &Posterior<'_>,
    start: &HydraulicParams,
    (fit_data, held_out): (&[ExperimentData], &[ExperimentData]),
    a: &IdentifyArgs,
    out: &Path,
    files: &mut Vec<PathBuf>,
) -> Result<Vec<output::PredictionLine>> {
    let mut predictions = Vec::new();
    for (d, held) in fit_data
        .iter()
        .map(|d| (d, false))
        .chain(held_out.iter().map(|d| (d, true)))
    {
        let b = predictive::band(id, post, start, d, 100, a.seed);
        predictions.push(predictive::prediction_line(
            &b,
            d,
            &id.identified,
            start,
            held,
        ));
        files.push(plots::predictive(&b, d, held, out)?);
    }
    Ok(predictions)
}

/// The run's description for the summary: its data, its sampler in words, its length.
fn run_info(
    a: &IdentifyArgs,
    settings: &IdentifySettings,
    id: &Identification,
    (fit_data, held_out): (&[ExperimentData], &[ExperimentData]),
    wall_s: f64,
) -> output::RunInfo {
    let paths = |v: &[ExperimentData]| v.iter().map(|d| d.path.display().to_string()).collect();
    output::RunInfo {
        data: paths(fit_data),
        held_out: paths(held_out),
        sampler: match settings.sampler {
            SamplerKind::Dram => {
                let walk = if a.delayed_rejection {
                    "adaptive Metropolis with delayed rejection"
                } else {
                    "adaptive Metropolis, no delayed rejection"
                };
                if a.independence_weight > 0.0 {
                    format!(
                        "dram ({walk}; {:.0} % of the steps independence steps from the \
                         Laplace approximation, adapted to the chains)",
                        100.0 * a.independence_weight
                    )
                } else {
                    format!("dram ({walk})")
                }
            }
            SamplerKind::Ensemble => a.sampler.clone(),
        },
        chains: id.draws.n_chains(),
        iterations: id.iterations,
        burn_in: (id.iterations as f64 * a.burn_in_fraction) as usize,
        substeps: a.substeps,
        seed: a.seed,
        wall_s,
    }
}

/// Writes posterior.md, summary.json, correlation.csv, the traces' and pairs' figures, and
/// identified.toml when the chains converged (or `force`); a stale identified.toml is
/// removed otherwise. Every file written is added to `files`.
fn write_outputs(
    id: &Identification,
    summary: &output::Summary,
    table: &str,
    force: bool,
    out: &Path,
    files: &mut Vec<PathBuf>,
) -> Result<()> {
    let write = |name: &str, text: &str, files: &mut Vec<PathBuf>| -> Result<()> {
        let p = out.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
        files.push(p);
        Ok(())
    };
    write("posterior.md", table, files)?;
    write(
        "summary.json",
        &serde_json::to_string_pretty(summary).context("summary as JSON")?,
        files,
    )?;
    write("correlation.csv", &output::correlation_csv(id), files)?;
    let traces = out.join("traces.png");
    plots::traces(id, &traces)?;
    files.push(traces);
    let pairs = out.join("pairs.png");
    plots::pairs(id, &pairs)?;
    files.push(pairs);
    let toml_path = out.join("identified.toml");
    if id.converged || force {
        let text = output::plant_toml(&id.identified, summary).context("identified plant")?;
        write("identified.toml", &text, files)?;
    } else if toml_path.exists() {
        // An older run's file would be mistaken for this one's.
        std::fs::remove_file(&toml_path)
            .with_context(|| format!("removing the stale {}", toml_path.display()))?;
    }
    Ok(())
}

pub fn loglik(a: LoglikArgs) -> Result<()> {
    use std::io::{BufRead, Write};
    use teleop_robot::identify::Posterior;

    let start = load_start(&a.params)?;
    let rules = data_rules(a.dt_ms, 0.0)?;
    if a.substeps == 0 || a.substeps > 100 {
        bail!("--substeps must be in 1..=100, got {}", a.substeps);
    }
    let mut data = Vec::new();
    for p in &a.data {
        data.extend(read_data(p, &rules, start.supply.pt_pa)?);
    }
    let runner = ThreadedRunner::per_core();
    let mut post = Posterior::new(&start, &data, a.substeps, &runner)?;
    if !a.tau.is_empty() {
        if let Some(t) = a.tau.iter().find(|t| !(t.is_finite() && **t >= 1.0)) {
            bail!("--tau: every value must be ≥ 1, got {t}");
        }
        post.set_weights([
            1.0 / a.tau[0],
            1.0 / a.tau[1],
            1.0 / a.tau[2],
            1.0 / a.tau[3],
        ]);
    }
    let d = post.dim();
    let stdin = std::io::stdin();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut bad = 0usize;
    for (i, line) in stdin.lock().lines().enumerate() {
        let line = line.context("reading stdin")?;
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        let values: Result<Vec<f64>, String> = t
            .split([',', ' ', '\t'])
            .filter(|s| !s.is_empty())
            .map(|s| {
                s.parse::<f64>()
                    .map_err(|_| format!("`{s}` is not a number"))
            })
            .collect();
        let result = values.and_then(|v| {
            if v.len() != d {
                return Err(format!(
                    "{} values, {d} expected (in the order of `identify --list-params`)",
                    v.len()
                ));
            }
            if let Some(x) = v.iter().find(|x| !(x.is_finite() && **x > 0.0)) {
                return Err(format!("{x} is not a positive parameter value"));
            }
            Ok(v.iter().map(|x| x.ln()).collect::<Vec<f64>>())
        });
        match result {
            Ok(theta) => {
                let lp = post.log_posterior(&theta);
                if lp.is_finite() {
                    writeln!(out, "{lp:.6}")?;
                } else {
                    writeln!(out, "-inf")?;
                }
            }
            Err(e) => {
                bad += 1;
                writeln!(out, "error: line {}: {e}", i + 1)?;
            }
        }
    }
    out.flush().context("writing stdout")?;
    if bad > 0 {
        bail!("{bad} bad line(s)");
    }
    Ok(())
}
