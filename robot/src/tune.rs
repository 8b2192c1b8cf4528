//! `tune`, `evaluate` and `optimize`: the intelligent scheme offline.

use std::io::{BufRead, BufWriter, Write};
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use teleop_common::config::{self, Validate};

use crate::PlantFiles;
use teleop_robot::control::Gains;
use teleop_robot::hydraulics::HydraulicParams;
use teleop_robot::identify::online::OnlineConfig;
use teleop_robot::plant::{RigConfig, Scenario};
use teleop_robot::runtime::ThreadedRunner;
use teleop_robot::tuning::config::TunerConfig;
use teleop_robot::tuning::cost::ShadowCost;
use teleop_robot::tuning::filtration::Filtration;
use teleop_robot::tuning::filtration::{DEFAULT_MAX_SENSITIVITY, FiltrationConfig};
use teleop_robot::tuning::improvement::{self, Recovery};
use teleop_robot::tuning::margin::RestLoops;
use teleop_robot::tuning::offline::{self, TuneConfig, TuneReport};
use teleop_robot::tuning::optim::{Algo, Bounds};
use teleop_robot::tuning::shadow::Shadow;
use teleop_robot::tuning::switch::SwitchOutcome;

use crate::{EvaluateArgs, OptimizeArgs, TuneArgs, TunerCommon};

/// The plant, rig, shadow and tuner files of `f`, read and checked, and the batch runner.
pub(crate) fn load_files(
    f: &PlantFiles,
) -> Result<(
    HydraulicParams,
    RigConfig,
    Option<HydraulicParams>,
    TunerConfig,
    ThreadedRunner,
)> {
    let params: HydraulicParams = match &f.params {
        Some(p) => config::load_toml(p)?,
        None => HydraulicParams::default(),
    };
    let rig = RigConfig::load(f.rig.as_deref(), &params)?;
    let shadow_params: Option<HydraulicParams> = match &f.shadow_params {
        Some(p) => Some(config::load_toml(p)?),
        None => None,
    };
    let tuner: TunerConfig = match &f.tuner {
        Some(p) => config::load_toml(p)?,
        None => TunerConfig::default(),
    };
    let runner = match f.threads {
        Some(0) => bail!("--threads must be at least 1"),
        Some(n) => ThreadedRunner::new(n),
        None => ThreadedRunner::per_core(),
    };
    Ok((params, rig, shadow_params, tuner, runner))
}

fn base_config(c: &TunerCommon) -> Result<(TuneConfig, TunerConfig, ThreadedRunner)> {
    let (params, rig, shadow_params, tuner, runner) = load_files(&c.files)?;
    let scenario = Scenario::load(&c.scenario)?;
    scenario.check_stroke(params.cylinder.stroke_m)?;
    let cfg = TuneConfig {
        params,
        shadow_params,
        rig,
        bounds: tuner.bounds,
        filtration: tuner.filtration,
        switch: tuner.switch,
        seed: c.seed,
        ..TuneConfig::new(scenario)
    };
    Ok((cfg, tuner, runner))
}

fn parse_algo(s: &str) -> Result<Algo> {
    s.parse::<Algo>()
        .map_err(|e| anyhow::anyhow!("--algo: {e}"))
}

/// The run `a` asks for: the files, the scenario, the optimiser and the command line's
/// settings, checked once by [`TuneConfig`]'s own bounds.
fn tune_config(a: &TuneArgs) -> Result<(TuneConfig, ThreadedRunner)> {
    let (mut cfg, tuner, runner) = base_config(&a.common)?;
    cfg.algo = match a.algo.as_str() {
        "none" => None,
        other => Some(tuner.algo_params(parse_algo(other)?)),
    };
    if let Some(d) = a.duration_s {
        cfg.duration_s = d;
    }
    cfg.window_s = a.window_s;
    cfg.onset_window_s = a.onset_window_s;
    cfg.budget_evals = a.budget;
    if a.reidentify {
        cfg.reidentify = Some(OnlineConfig {
            window_s: a.reid_window_s,
            forgetting: a.forgetting,
            min_change: a.reid_min_change,
            ..OnlineConfig::default()
        });
    } else if a.model_log.is_some() {
        bail!("--model-log needs --reidentify");
    }
    check_reidentify(&cfg)?;
    cfg.validate().map_err(|e| match flag_of(&e.key) {
        Some(flag) => anyhow::anyhow!("{flag}: {}", e.reason),
        None => anyhow::anyhow!("{e}"),
    })?;
    Ok((cfg, runner))
}

/// The command-line flag of a [`TuneConfig`] key set from the command line.
fn flag_of(key: &str) -> Option<&'static str> {
    Some(match key {
        "duration_s" => "--duration-s",
        "window_s" => "--window-s",
        "onset_window_s" => "--onset-window-s",
        "budget_evals" => "--budget",
        _ => return None,
    })
}

/// The re-identification settings of the command line.
fn check_reidentify(cfg: &TuneConfig) -> Result<()> {
    let Some(o) = &cfg.reidentify else {
        return Ok(());
    };
    if !(o.forgetting > 0.0 && o.forgetting <= 1.0) {
        bail!("--forgetting must be in (0, 1], got {}", o.forgetting);
    }
    if !o.window_s.is_finite() || o.window_s < 1.0 || o.window_s > cfg.duration_s {
        bail!(
            "--reid-window-s must be in [1, duration] (segments are 1 s), got {}",
            o.window_s
        );
    }
    if !(o.min_change >= 0.0 && o.min_change < 1.0) {
        bail!("--reid-min-change must be in [0, 1), got {}", o.min_change);
    }
    Ok(())
}

pub fn tune(a: TuneArgs) -> Result<()> {
    let (cfg, runner) = tune_config(&a)?;
    let t0 = Instant::now();
    let report = offline::run(&cfg, &runner)?;
    let wall_s = t0.elapsed().as_secs_f64();
    let mut out = std::io::stdout().lock();
    write_header(&mut out, &cfg, &a.algo, &report, runner.threads(), wall_s)?;
    write_switches(&mut out, &cfg, &report)?;
    write_windows(&mut out, &report)?;
    write_totals(&mut out, &cfg, &report)?;
    write_shadow_fit(&mut out, &cfg, &report)?;
    // Time to improvement, against the linear gains throughout on the same rig and seed.
    let baseline = if cfg.algo.is_some() && !a.no_baseline {
        let base_cfg = TuneConfig {
            algo: None,
            reidentify: None,
            ..cfg.clone()
        };
        Some(offline::run(&base_cfg, &runner)?)
    } else {
        None
    };
    write_recoveries(
        &mut out,
        &report.recoveries(&cfg),
        baseline.as_ref().map(|b| b.recoveries(&cfg)).as_deref(),
    )?;
    if let Some(p) = &a.ledger {
        write_json_lines(p, report.ledger.iter().map(serde_json::to_value))?;
    }
    if let Some(p) = &a.model_log {
        write_json_lines(
            p,
            report
                .model_updates
                .iter()
                .map(|(t_s, u)| Ok(serde_json::json!({ "t_s": t_s, "update": u }))),
        )?;
    }
    if let Some(p) = &a.csv {
        write_windows_csv(p, &report)?;
    }
    Ok(())
}

/// The run's first line: what ran, how long it took.
fn write_header(
    out: &mut impl Write,
    cfg: &TuneConfig,
    algo: &str,
    report: &TuneReport,
    threads: usize,
    wall_s: f64,
) -> Result<()> {
    let c = &report.window_counts;
    writeln!(
        out,
        "scenario {} | algo {} | window {} s (first of motion {}) | {} windows judged, {} skipped, {} restarted | seed {} | {} thread(s) | {:.1} s wall",
        cfg.scenario.name,
        algo,
        cfg.window_s,
        if cfg.onset_window_s > 0.0 && cfg.onset_window_s < cfg.window_s {
            format!("{} s", cfg.onset_window_s)
        } else {
            "whole".into()
        },
        c.judged,
        c.finished - c.judged,
        c.restarted,
        cfg.seed,
        threads,
        wall_s
    )?;
    Ok(())
}

/// The switches and rollbacks (the paper's Table 3).
fn write_switches(out: &mut impl Write, cfg: &TuneConfig, report: &TuneReport) -> Result<()> {
    writeln!(out, "switches (Table 3):")?;
    writeln!(
        out,
        "  {:>7} {:>9} {:>8} {:>8}  {:>12} {:>12}  outcome",
        "t_s", "K1", "K2", "K3", "real_ise", "shadow_ise"
    )?;
    let lin = cfg.switch.linear;
    writeln!(
        out,
        "  {:>7.3} {:>9.3} {:>8.3} {:>8.4}  {:>12} {:>12}  start (linear)",
        0.0, lin.k1, lin.k2, lin.k3, "-", "-"
    )?;
    for e in report.ledger.iter().filter(|e| {
        matches!(
            e.outcome,
            SwitchOutcome::Switched | SwitchOutcome::RolledBack
        )
    }) {
        writeln!(
            out,
            "  {:>7.3} {:>9.3} {:>8.3} {:>8.4}  {:>12.5e} {:>12}  {:?}",
            e.t_s,
            e.to.k1,
            e.to.k2,
            e.to.k3,
            e.real_ise_m2s,
            e.shadow_ise_m2s.map_or("-".into(), |v| format!("{v:.5e}")),
            e.outcome
        )?;
    }
    Ok(())
}

/// Every judged window.
fn write_windows(out: &mut impl Write, report: &TuneReport) -> Result<()> {
    writeln!(out, "windows:")?;
    writeln!(
        out,
        "  {:>3} {:>7} {:>9} {:>8} {:>8}  {:>12} {:>12} {:>12} {:>6}  outcome",
        "w", "t_s", "K1", "K2", "K3", "real_ise", "shadow_ise", "linear_est", "evals"
    )?;
    for w in &report.windows {
        writeln!(
            out,
            "  {:>3} {:>7.3} {:>9.3} {:>8.3} {:>8.4}  {:>12.5e} {:>12} {:>12.5e} {:>6}  {:?}",
            w.window,
            w.t_s,
            w.gains.k1,
            w.gains.k2,
            w.gains.k3,
            w.real_ise_m2s,
            w.shadow_ise_m2s.map_or("-".into(), |v| format!("{v:.5e}")),
            w.linear_ise_est_m2s,
            w.evaluations,
            w.outcome
        )?;
    }
    Ok(())
}

/// The real ISE of each half of the run and the filtration's totals.
fn write_totals(out: &mut impl Write, cfg: &TuneConfig, report: &TuneReport) -> Result<()> {
    let half = cfg.duration_s / 2.0;
    let t = &report.totals;
    writeln!(
        out,
        "real ISE: first half {:.5e}, second half {:.5e} m2s | rejected: diverged {} saturated {} overshoot {} out-of-stroke {} low-margin {} | cut short {} | improvements {}",
        report.real_ise_after(0.0) - report.real_ise_after(half),
        report.real_ise_after(half),
        t.diverged,
        t.saturated,
        t.overshoot,
        t.out_of_stroke,
        t.low_margin,
        t.cut_short,
        t.improvements
    )?;
    Ok(())
}

/// How well the shadow predicts the real loop (its ISE for the gains in the loop against the
/// real ISE over the second half's windows), its open-loop prediction error, the
/// re-identification's updates and a plant fault.
fn write_shadow_fit(out: &mut impl Write, cfg: &TuneConfig, report: &TuneReport) -> Result<()> {
    let half = cfg.duration_s / 2.0;
    let mut errs: Vec<f64> = report
        .windows
        .iter()
        .filter(|w| w.t_s > half && w.real_ise_m2s > 0.0 && w.current_shadow_ise_m2s.is_finite())
        .map(|w| (w.current_shadow_ise_m2s / w.real_ise_m2s - 1.0).abs())
        .collect();
    errs.sort_by(f64::total_cmp);
    let rollbacks = report
        .windows
        .iter()
        .filter(|w| w.outcome == SwitchOutcome::RolledBack)
        .count();
    if let (Some(median), Some(max)) = (errs.get(errs.len() / 2), errs.last()) {
        writeln!(
            out,
            "shadow vs real ISE of the gains in the loop, second half: median |shadow/real - 1| \
             {:.2} %, max {:.2} %, within 15 % in {} of {} windows | rollbacks {rollbacks}",
            100.0 * median,
            100.0 * max,
            errs.iter().filter(|e| **e <= 0.15).count(),
            errs.len()
        )?;
    } else {
        writeln!(
            out,
            "shadow vs real ISE: no judged window in the second half"
        )?;
    }
    // The shadow's open-loop prediction error per window: the first and the last 10 s.
    let rms_x = |lo: f64, hi: f64| -> Vec<f64> {
        let mut v: Vec<f64> = report
            .windows
            .iter()
            .filter(|w| w.t_s > lo && w.t_s <= hi && w.shadow_rms[0].is_finite())
            .map(|w| w.shadow_rms[0])
            .collect();
        v.sort_by(f64::total_cmp);
        v
    };
    let end_s = report.windows.last().map_or(0.0, |w| w.t_s);
    let (first, last) = (rms_x(0.0, 10.0), rms_x(end_s - 10.0, end_s));
    if let (Some(f), Some(l)) = (first.get(first.len() / 2), last.get(last.len() / 2)) {
        writeln!(
            out,
            "shadow prediction RMS of x per window, median: first 10 s {:.3e} m, last 10 s \
             {:.3e} m ({:.2}×)",
            f,
            l,
            l / f
        )?;
    }
    if cfg.reidentify.is_some() {
        let swaps = report
            .model_updates
            .iter()
            .filter(|(_, u)| u.swapped)
            .count();
        writeln!(
            out,
            "re-identification: {} updates, {} swaps of the shadow's parameters",
            report.model_updates.len(),
            swaps
        )?;
    }
    if let Some(f) = report.fault {
        writeln!(out, "plant fault: {f}")?;
    }
    Ok(())
}

/// Writes `values` to `path`, one JSON value per line.
fn write_json_lines(
    path: &Path,
    values: impl Iterator<Item = serde_json::Result<serde_json::Value>>,
) -> Result<()> {
    let mut w = BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    for v in values {
        serde_json::to_writer(&mut w, &v?)?;
        writeln!(w)?;
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))
}

/// The per-window CSV of `--csv`.
fn write_windows_csv(path: &Path, report: &TuneReport) -> Result<()> {
    let mut w = BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    writeln!(
        w,
        "window,t_s,k1,k2,k3,real_ise,shadow_ise,switched,current_shadow_ise,shadow_rms_x,\
         shadow_rms_p1,shadow_rms_p2,model_version"
    )?;
    for r in &report.windows {
        writeln!(
            w,
            "{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.window,
            r.t_s,
            r.gains.k1,
            r.gains.k2,
            r.gains.k3,
            r.real_ise_m2s,
            r.shadow_ise_m2s.map_or(String::new(), |v| v.to_string()),
            u8::from(r.outcome == SwitchOutcome::Switched),
            r.current_shadow_ise_m2s,
            r.shadow_rms[0],
            r.shadow_rms[1],
            r.shadow_rms[2],
            r.model_version
        )?;
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))
}

/// The time-to-improvement table: each disturbance, the tuned run's figures and, when
/// given, the linear gains' on the same rig.
fn write_recoveries(
    out: &mut impl Write,
    tuned: &[Recovery],
    linear: Option<&[Recovery]>,
) -> Result<()> {
    writeln!(
        out,
        "time to improvement (real ISE per window within ±{:.0} % of its settled value after \
         the disturbance, and staying there; settled: median of the segment's last half):",
        100.0 * improvement::BAND
    )?;
    writeln!(
        out,
        "  {:>7} {:>22} {:>12}  {:>22} {:>12}  {:>7}  disturbance",
        "at_s", "tuned", "settled_ise", "gains A", "settled_ise", "tuned/A"
    )?;
    let ise = |r: &Recovery| r.settled_ise_m2s.map_or("-".into(), |v| format!("{v:.5e}"));
    for (i, r) in tuned.iter().enumerate() {
        // Both runs group the same scenario's disturbances: one row each, in one order.
        let base = linear.and_then(|l| l.get(i)).filter(|b| b.at_s == r.at_s);
        let ratio = match (r.settled_ise_m2s, base.and_then(|b| b.settled_ise_m2s)) {
            (Some(t), Some(b)) if b > 0.0 => format!("{:.3}", t / b),
            _ => "-".into(),
        };
        writeln!(
            out,
            "  {:>7.3} {:>22} {:>12}  {:>22} {:>12}  {:>7}  {}",
            r.at_s,
            r.time_text(),
            ise(r),
            base.map_or("-".into(), Recovery::time_text),
            base.map_or("-".into(), ise),
            ratio,
            r.what
        )?;
    }
    Ok(())
}

fn window_and_shadow(
    c: &TunerCommon,
    w: &crate::WindowArgs,
) -> Result<(
    TuneConfig,
    TunerConfig,
    ThreadedRunner,
    teleop_robot::tuning::window::WindowData,
    Shadow,
)> {
    let (cfg, tuner, runner) = base_config(c)?;
    if w.window_start_s + w.window_s > cfg.scenario.duration_s + 1e-9 {
        bail!(
            "window [{}, {}] s lies past the scenario's {} s",
            w.window_start_s,
            w.window_start_s + w.window_s,
            cfg.scenario.duration_s
        );
    }
    let window = offline::record_window(&cfg, w.window_start_s, w.window_s)?;
    let nominal = teleop_robot::hydraulics::HydraulicModel::new(cfg.shadow_params().clone());
    let filtration: FiltrationConfig = cfg.filtration;
    Ok((cfg, tuner, runner, window, Shadow::new(nominal, filtration)))
}

pub fn evaluate(a: EvaluateArgs) -> Result<()> {
    let (_, _, _, window, shadow) = window_and_shadow(&a.common, &a.window)?;
    let rest = RestLoops::for_window(shadow.model(), &window, shadow.filtration().max_sensitivity);
    let stdin = std::io::stdin().lock();
    let mut out = BufWriter::new(std::io::stdout().lock());
    let mut bad = 0usize;
    for (i, line) in stdin.lines().enumerate() {
        let line = line.context("reading stdin")?;
        let text = line.trim();
        if text.is_empty() || text.starts_with('#') {
            continue;
        }
        match text.parse::<Gains>() {
            Ok(g) => {
                let e = shadow.judge(rest.as_ref(), &window, g, f64::INFINITY);
                let cost = e.cost();
                if a.explain {
                    let why = e.rejection.map_or("accepted", |r| r.name());
                    writeln!(out, "{cost:e},{why}")?;
                } else {
                    writeln!(out, "{cost:e}")?;
                }
            }
            Err(err) => {
                bad += 1;
                writeln!(out, "error: line {}: {err}", i + 1)?;
            }
        }
    }
    out.flush()?;
    if bad > 0 {
        bail!("{bad} bad line(s)");
    }
    Ok(())
}

pub fn optimize(a: OptimizeArgs) -> Result<()> {
    let (cfg, tuner, runner, window, shadow) = window_and_shadow(&a.common, &a.window)?;
    if a.budget == 0 {
        bail!("--budget must be at least 1");
    }
    let algo = parse_algo(&a.algo)?;
    let bounds = Bounds::new(cfg.bounds.lo.to_vec(), cfg.bounds.hi.to_vec())?;
    let mut cost = ShadowCost::new(&shadow, &window, &runner, Filtration::new());
    let mut opt = tuner.algo_params(algo).build()?;
    let t0 = Instant::now();
    let r = opt.run(&mut cost, &bounds, a.budget, a.common.seed)?;
    let wall_s = t0.elapsed().as_secs_f64();
    let mut out = std::io::stdout().lock();
    let c = cost.filtration().counts();
    writeln!(
        out,
        "algo {} | scenario {} | window [{}, {}] s | {:.2} s wall | cache hits {} | rejected {} (diverged {} saturated {} overshoot {} out-of-stroke {} low-margin {}) | cut short {}",
        algo,
        cfg.scenario.name,
        a.window.window_start_s,
        a.window.window_start_s + a.window.window_s,
        wall_s,
        r.cache_hits,
        c.rejected(),
        c.diverged,
        c.saturated,
        c.overshoot,
        c.out_of_stroke,
        c.low_margin,
        c.cut_short
    )?;
    for (evals, best) in cost.filtration().improvements() {
        writeln!(out, "improvement at eval {evals}: ise={best:e}")?;
    }
    let [k1, k2, k3] = [0, 1, 2].map(|i| r.best_x.get(i).copied().unwrap_or(f64::NAN));
    writeln!(
        out,
        "best k1={k1} k2={k2} k3={k3} ise={:e} evals={}",
        r.best_cost, r.evaluations
    )?;
    // The best's loop at rest over the window, whether or not the filtration bounds it.
    let worst = RestLoops::for_window(shadow.model(), &window, DEFAULT_MAX_SENSITIVITY)
        .and_then(|l| l.worst(&Gains { k1, k2, k3 }));
    if let Some(m) = worst {
        writeln!(
            out,
            "best's loop at rest: {} (spectral radius {:.6}), sensitivity peak {:.3} at {:.1} rad/s",
            if m.stable { "stable" } else { "unstable" },
            m.spectral_radius,
            m.peak_sensitivity,
            m.peak_rad_s
        )?;
    }
    Ok(())
}
