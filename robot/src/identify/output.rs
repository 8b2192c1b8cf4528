//! What `identify` writes: the posterior table, the correlation matrix, the identified plant
//! file and a machine-readable summary.

use std::fmt::Write as _;

use serde::Serialize;

use super::replay::CHANNELS;
use super::run::{Identification, ParamPosterior};
use crate::hydraulics::HydraulicParams;

/// Correlations at least this strong are listed as pairs the data cannot separate well.
pub const STRONG_CORRELATION: f64 = 0.9;

/// How the run was made, for the table's header.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunInfo {
    /// The data files.
    pub data: Vec<String>,
    /// Held-out files (validation only).
    pub held_out: Vec<String>,
    /// `dram` or `ensemble`.
    pub sampler: String,
    /// Chains or walkers.
    pub chains: usize,
    /// Iterations per chain, burn-in included.
    pub iterations: usize,
    /// Of which burn-in.
    pub burn_in: usize,
    /// RK4 steps per sample in the likelihood.
    pub substeps: u32,
    /// Seed.
    pub seed: u64,
    /// Wall time of the fits and the sampling \[s\].
    pub wall_s: f64,
}

/// One parameter's line of the machine-readable summary: its posterior and whether the
/// interval holds the true value.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamLine {
    /// The posterior.
    #[serde(flatten)]
    pub posterior: ParamPosterior,
    /// Interval holds the true value.
    pub covers_truth: Option<bool>,
}

/// Held-out (or any) prediction errors of one experiment, nominal against identified.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PredictionLine {
    /// Experiment.
    pub experiment: String,
    /// Held out of identification.
    pub held_out: bool,
    /// RMS error of the nominal model per channel.
    pub nominal_rms: [f64; 4],
    /// RMS error of the identified model per channel.
    pub identified_rms: [f64; 4],
    /// Fraction of samples inside the 95 % posterior-predictive band, per channel.
    pub band_coverage: [f64; 4],
}

/// The machine-readable summary (`summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// How it ran.
    pub run: RunInfo,
    /// Every R-hat and ESS met the thresholds.
    pub converged: bool,
    /// Parameters that did not, with why.
    pub not_converged: Vec<String>,
    /// Weakly identified parameters.
    pub weak: Vec<String>,
    /// Per parameter.
    pub params: Vec<ParamLine>,
    /// Residual sd per channel at the identified point.
    pub sigma: [f64; 4],
    /// Residual autocorrelation time per channel (the likelihood's weights are its inverse).
    pub residual_tau: [f64; 4],
    /// Acceptance rate.
    pub acceptance: f64,
    /// Acceptance of the independence steps from the Laplace approximation, when there were
    /// any (near one: the posterior is near Gaussian).
    pub independence_acceptance: Option<f64>,
    /// Log posterior at the identified point.
    pub best_log_post: f64,
    /// Prediction errors per experiment.
    pub predictions: Vec<PredictionLine>,
    /// The held supplies whose uncertainty the intervals carry; `None` when it could not be
    /// computed.
    pub held_supplies: Option<Vec<SupplyLine>>,
}

/// One held supply: the replay's input and its standard error.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SupplyLine {
    /// Experiment.
    pub experiment: String,
    /// Mean of the supply readings \[Pa\].
    pub mean_pa: f64,
    /// Its standard error \[Pa\].
    pub sd_pa: f64,
}

/// The summary of `id`; `names` are the identification's experiments in the posterior's order.
pub fn summary(
    id: &Identification,
    run: RunInfo,
    predictions: Vec<PredictionLine>,
    names: &[String],
) -> Summary {
    Summary {
        run,
        converged: id.converged,
        not_converged: id.not_converged.clone(),
        weak: id.weak.clone(),
        params: id
            .params
            .iter()
            .map(|p| ParamLine {
                posterior: p.clone(),
                covers_truth: p.covers_truth(),
            })
            .collect(),
        sigma: id.sigma,
        residual_tau: id.residual_tau,
        acceptance: id.acceptance,
        independence_acceptance: id.independence_acceptance,
        best_log_post: id.best_log_post,
        predictions,
        held_supplies: id.held_supplies.as_ref().map(|v| {
            v.iter()
                .map(|h| SupplyLine {
                    experiment: names
                        .get(h.experiment)
                        .cloned()
                        .unwrap_or_else(|| h.experiment.to_string()),
                    mean_pa: h.mean_pa,
                    sd_pa: h.sd_pa,
                })
                .collect()
        }),
    }
}

/// The posterior table and verdicts as markdown.
pub fn table(s: &Summary, id: &Identification) -> String {
    let mut o = String::new();
    run_lines(&mut o, s);
    held_supplies(&mut o, s);
    verdicts(&mut o, s);
    parameter_table(&mut o, s);
    correlated_pairs(&mut o, id);
    predictions(&mut o, s);
    o
}

/// The run: data, sampler, acceptance, the identified point and the residuals.
fn run_lines(o: &mut String, s: &Summary) {
    let _ = writeln!(o, "# Identification\n");
    let _ = writeln!(o, "- data: {}", s.run.data.join(", "));
    if !s.run.held_out.is_empty() {
        let _ = writeln!(o, "- held out: {}", s.run.held_out.join(", "));
    }
    let _ = writeln!(
        o,
        "- sampler: {} with {} chains × {} iterations (the first {} burn-in), seed {}, \
         likelihood with {} RK4 steps per sample; {:.1} s wall",
        s.run.sampler,
        s.run.chains,
        s.run.iterations,
        s.run.burn_in,
        s.run.seed,
        s.run.substeps,
        s.run.wall_s
    );
    let _ = writeln!(o, "- acceptance rate: {:.3}", s.acceptance);
    if let Some(a) = s.independence_acceptance {
        let _ = writeln!(
            o,
            "- independence steps accepted: {a:.3} ({})",
            if a >= 0.5 {
                "the posterior is close to its Laplace approximation"
            } else {
                "the posterior is far from its Laplace approximation: the random walk carries \
                 the chains, and they need more iterations"
            }
        );
    }
    let _ = writeln!(
        o,
        "- log posterior at the identified point: {:.1}",
        s.best_log_post
    );
    let _ = writeln!(o, "- residual sd and autocorrelation time per channel:");
    for (c, name) in CHANNELS.iter().enumerate() {
        let _ = writeln!(
            o,
            "  - {name}: σ = {:.4e}, τ = {:.1} samples (likelihood weight {:.4})",
            s.sigma[c],
            s.residual_tau[c],
            1.0 / s.residual_tau[c]
        );
    }
}

/// The held supplies and their standard errors, when the run held any.
fn held_supplies(o: &mut String, s: &Summary) {
    match &s.held_supplies {
        Some(v) if !v.is_empty() => {
            let _ = writeln!(
                o,
                "- held supplies (replayed at the mean of their readings; the intervals carry \
                 its standard error):"
            );
            for h in v {
                let _ = writeln!(
                    o,
                    "  - {}: {:.4e} Pa ± {:.0} Pa",
                    h.experiment, h.mean_pa, h.sd_pa
                );
            }
        }
        Some(_) => {}
        None => {
            let _ = writeln!(
                o,
                "- held supplies: their uncertainty could not be carried (singular Hessian at \
                 the MAP); the intervals are the chains' alone"
            );
        }
    }
}

/// Convergence and the weakly identified parameters.
fn verdicts(o: &mut String, s: &Summary) {
    let verdict = if s.converged {
        "converged: every R-hat ≤ 1.01 and every bulk and tail ESS ≥ 400".to_owned()
    } else {
        format!(
            "NOT CONVERGED: {} (run longer: --iterations, --max-iterations)",
            s.not_converged.join("; ")
        )
    };
    let _ = writeln!(o, "- {verdict}");
    if s.weak.is_empty() {
        let _ = writeln!(o, "- weakly identified (posterior sd > 0.5 prior sd): none");
    } else {
        let _ = writeln!(
            o,
            "- weakly identified (posterior sd > 0.5 prior sd; not recovered, whatever the \
             interval): {}",
            s.weak.join(", ")
        );
    }
}

/// One row per parameter (with its true value when known), and the coverage of the true values.
fn parameter_table(o: &mut String, s: &Summary) {
    let has_truth = s.params.iter().any(|l| l.posterior.truth.is_some());
    let _ = writeln!(o);
    if has_truth {
        let _ = writeln!(
            o,
            "| parameter | start | true | MAP | mean | sd | 2.5 % | 97.5 % | R-hat | ESS bulk | ESS tail | τ | sd/prior | verdict |"
        );
        let _ = writeln!(
            o,
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
        );
    } else {
        let _ = writeln!(
            o,
            "| parameter | start | MAP | mean | sd | 2.5 % | 97.5 % | R-hat | ESS bulk | ESS tail | τ | sd/prior | verdict |"
        );
        let _ = writeln!(o, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    }
    for l in &s.params {
        let p = &l.posterior;
        let verdict = if p.weak {
            "weakly identified".to_owned()
        } else {
            match l.covers_truth {
                Some(true) => "recovered".to_owned(),
                Some(false) => "true value outside the 95 % interval".to_owned(),
                None => "identified".to_owned(),
            }
        };
        let truth = if has_truth {
            format!(" {} |", p.truth.map_or("—".into(), |t| format!("{t:.5e}")))
        } else {
            String::new()
        };
        let _ = writeln!(
            o,
            "| {} | {:.5e} |{truth} {:.5e} | {:.5e} | {:.3e} | {:.5e} | {:.5e} | {:.4} | {:.0} | {:.0} | {:.1} | {:.4} | {verdict} |",
            p.key,
            p.start,
            p.map,
            p.mean,
            p.sd,
            p.q025,
            p.q975,
            p.rhat,
            p.ess_bulk,
            p.ess_tail,
            p.iat,
            p.sd_ratio
        );
    }
    if has_truth {
        let covered = s
            .params
            .iter()
            .filter(|l| l.covers_truth == Some(true))
            .count();
        let _ = writeln!(
            o,
            "\n{covered} of {} true values lie inside their 95 % intervals.",
            s.params.len()
        );
    }
}

/// The strongly correlated pairs.
fn correlated_pairs(o: &mut String, id: &Identification) {
    let pairs = strong_pairs(id);
    let _ = writeln!(
        o,
        "\n## Strongly correlated pairs (|ρ| ≥ {STRONG_CORRELATION})\n"
    );
    if pairs.is_empty() {
        let _ = writeln!(o, "none");
    }
    for (a, b, r) in pairs {
        let _ = writeln!(o, "- {a} – {b}: ρ = {r:+.3}");
    }
}

/// The open-loop prediction errors per experiment, when predicted.
fn predictions(o: &mut String, s: &Summary) {
    if !s.predictions.is_empty() {
        let _ = writeln!(
            o,
            "\n## Open-loop prediction RMS error, nominal → identified\n"
        );
        let _ = writeln!(
            o,
            "| experiment | x [m] | p1 [Pa] | p2 [Pa] | us [V] | in 95 % band (x, p1, p2, us) |"
        );
        let _ = writeln!(o, "|---|---|---|---|---|---|");
        for p in &s.predictions {
            let cell = |c: usize| {
                format!(
                    "{:.3e} → {:.3e} ({:.0}×)",
                    p.nominal_rms[c],
                    p.identified_rms[c],
                    p.nominal_rms[c] / p.identified_rms[c]
                )
            };
            let _ = writeln!(
                o,
                "| {}{} | {} | {} | {} | {} | {:.2}, {:.2}, {:.2}, {:.2} |",
                p.experiment,
                if p.held_out { " (held out)" } else { "" },
                cell(0),
                cell(1),
                cell(2),
                cell(3),
                p.band_coverage[0],
                p.band_coverage[1],
                p.band_coverage[2],
                p.band_coverage[3]
            );
        }
    }
}

/// Pairs of parameters with |ρ| ≥ [`STRONG_CORRELATION`], strongest first.
pub fn strong_pairs(id: &Identification) -> Vec<(String, String, f64)> {
    let d = id.params.len();
    let mut out = Vec::new();
    for i in 0..d {
        for j in i + 1..d {
            let r = id.correlation[(i, j)];
            if r.abs() >= STRONG_CORRELATION {
                out.push((id.params[i].key.clone(), id.params[j].key.clone(), r));
            }
        }
    }
    out.sort_by(|a, b| b.2.abs().total_cmp(&a.2.abs()));
    out
}

/// The correlation matrix as CSV, keys as the first row and column.
pub fn correlation_csv(id: &Identification) -> String {
    let mut o = String::from("parameter");
    for p in &id.params {
        let _ = write!(o, ",{}", p.key);
    }
    o.push('\n');
    for (i, p) in id.params.iter().enumerate() {
        o.push_str(&p.key);
        for j in 0..id.params.len() {
            let _ = write!(o, ",{:.4}", id.correlation[(i, j)]);
        }
        o.push('\n');
    }
    o
}

/// The identified plant as a plant file (the format of `deploy/config/plant.toml`, loadable
/// by `--params` and `--shadow-params`), with a header saying where it came from.
pub fn plant_toml(params: &HydraulicParams, s: &Summary) -> Result<String, toml::ser::Error> {
    let body = toml::to_string(params)?;
    let mut o = String::new();
    let _ = writeln!(
        o,
        "# Plant parameters identified by `teleop-robot identify` from {} ({} sampler, {} × {} \
         iterations, seed {}).",
        s.run.data.join(", "),
        s.run.sampler,
        s.run.chains,
        s.run.iterations,
        s.run.seed
    );
    let _ = writeln!(
        o,
        "# The identified keys ([ranges]) hold the highest-posterior point found; see \
         posterior.md beside this file for their intervals. Every other key is the start's."
    );
    if !s.weak.is_empty() {
        let _ = writeln!(o, "# Weakly identified: {}.", s.weak.join(", "));
    }
    o.push('\n');
    o.push_str(&body);
    Ok(o)
}
