//! `teleop-robot`: the robot controller's command line.
//!
//! One clap definition of the subcommands and a thin handler each; the longer handlers and
//! their flags have a file of their own (`station_cli`, `simulate_cli`, `identify_cli`,
//! `paper_cli`, `tune`); the work is in the library.

// The flags' doc comments are clap's help text, where `[s]` is a unit, not a link, and
// `<rig>` a placeholder, not a tag.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use teleop_common::config;
use teleop_robot::control::Gains;
use teleop_robot::hydraulics::HydraulicParams;
use teleop_robot::plant::{Scenario, scenario::BUILTIN};

/// The robot controller of the ITER welding/machining teleoperation system: hydraulic servo
/// model, emulated rig, the 1 kHz loop, the tuner and the switch.
#[derive(Debug, Parser)]
#[command(name = "teleop-robot", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a scenario offline, faster than real time, and write one CSV row per 1 ms tick.
    ///
    /// Columns: t_s,ref_m,x_m,v_mps,p1_pa,p2_pa,us_v,u_v,friction_n,fext_n. Row k holds the true
    /// state at t = k ms and the valve command applied from there to the next row. A one-line
    /// summary (ISE, max |e|, final x) goes to stderr.
    Simulate(simulate_cli::SimulateArgs),
    /// List the built-in scenarios.
    Scenarios,
    /// Run the whole intelligent scheme offline in simulated time: the emulated rig as the real
    /// system; state observer, shadow simulator, optimiser, filtration and intelligent switch as
    /// in operation. Prints a Table-3-like list of switches and per-window figures.
    Tune(TuneArgs),
    /// Read gain triples `K1,K2,K3` from stdin, one per line, and print the shadow cost of each
    /// on one scenario window, one per line, in order: the ISE [m²·s], or `inf` when the
    /// filtration rejects it (add `--explain` for the reason). Bad lines print
    /// `error: line N: ...` in their place and make the exit status non-zero.
    Evaluate(EvaluateArgs),
    /// Run the robot station: the 1 kHz servo loop on the emulated rig, the shadow simulator,
    /// the BF-PSO tuner and the intelligent switch, linked to the operator station by Zenoh,
    /// with the safe stop. Machine-readable events (JSON lines) on stdout, logs on stderr.
    /// Ctrl-C, SIGTERM or the end of --duration-s make a controlled stop: an armed piston
    /// stops along the stop profile (ShutdownStop) and holds, the valve is centred once it
    /// stands still (at the latest after [shutdown] max_stop_ms), then the station exits
    /// within [shutdown] exit_ms. A second Ctrl-C/SIGTERM centres the valve at once.
    Run(station_cli::RunArgs),
    /// Run one optimiser on one scenario window with at most N evaluations and print the best
    /// gains (last line: `best k1=… k2=… k3=… ise=… evals=…`).
    Optimize(OptimizeArgs),
    /// Export a recording (MCAP, from either station's `--record`) to CSV: one file per topic,
    /// `t_s` first, nested fields flattened (`gains[0]`, `kind.SafetyTransition.to`). A
    /// recording cut off by a crash is read up to its last complete chunk (said on stderr).
    Export(ExportArgs),
    /// Render recordings (the robot's and/or the operator's `--record` files) into PNG plots
    /// and a text summary in --out: reference vs real vs shadow position, force–position,
    /// force in the hand, ISE per window with the switches, BF-PSO convergence, gains, RTT
    /// histogram, link and safety timeline; summary.txt lists the switches (like the paper's
    /// Table 3), latency percentiles and safety events. Prints the summary.
    Report(ReportArgs),
    /// Qualify this host for the 1 kHz loop: one thread per CPU, pinned to it at the lowest
    /// SCHED_FIFO priority, wakes every --period-ms for --seconds and records how late it
    /// woke, i.e. how long each CPU could not run a real-time thread (a virtual CPU the
    /// hypervisor stalled, whether or not it counts as steal; a long non-preemptible kernel
    /// section). Prints per-CPU percentiles and a verdict; exits 3 if any CPU was unavailable
    /// for longer than --limit-ms (default 20, the robot's stale_ms: a stall that long on the
    /// commands' path stops the robot), 1 on an error, 0 if the host is fit. Run it under the
    /// load the station will carry, as root or with an rtprio limit (without SCHED_FIFO the
    /// figures include normal scheduling).
    CheckHost(CheckHostArgs),
    /// Run the identification experiments (paper §3.1) on the emulated rig and write what its
    /// sensors measured, one CSV per experiment: steps (no load), multisine (150 kg load) and
    /// PRBS (supply at 60 %) for identification, and a chirp (75 kg, supply at 80 %) held out
    /// for validation. The valve input rides on a weak position loop that keeps the piston in
    /// the stroke. Columns: t_s,u_v,ps_pa,pt_pa,load_kg,x_m,p1_pa,p2_pa,us_v,force_n; the
    /// header comments hold the rig's true parameters and drifts.
    Experiment(identify_cli::ExperimentArgs),
    /// Identify the plant's parameters from experiment data by MCMC (paper §3.2): bounded
    /// log-uniform priors from the plant file's [ranges], Gaussian errors per channel (x, p1,
    /// p2, us) with σ integrated out and each channel weighed by its residuals'
    /// autocorrelation time, the MAP by Levenberg–Marquardt, then DRAM chains (or the
    /// affine-invariant ensemble) started around it. Writes the posterior table (MAP, mean,
    /// sd, 95 % interval, R-hat, ESS, autocorrelation time), the correlation matrix, trace,
    /// pair and posterior-predictive plots, and the identified plant file (loadable by
    /// --params/--shadow-params) once the chains have converged (R-hat ≤ 1.01, ESS ≥ 400).
    /// Exits non-zero, naming the parameters, when they have not (without --force).
    Identify(identify_cli::IdentifyArgs),
    /// Read parameter vectors on stdin, one per line (values in the order of `identify
    /// --list-params`, separated by commas or spaces), and print each one's log posterior
    /// (up to a constant; `-inf` outside the priors) over the data, one per line. Bad lines
    /// print `error: line N: ...` in their place and make the exit status non-zero.
    Loglik(identify_cli::LoglikArgs),
    /// Run the paper's experiments on the emulated rig and write one markdown report,
    /// paper.md, with a PNG per figure and a table per result, the paper's value beside ours:
    /// simulator validity (Fig. 9), PSO against BF-PSO in gain space (Figs. 10-12), Table 3 as
    /// the gain sets the switch applied and as rows A-G on our rig, the pressure drop
    /// (Figs. 13-14), the mass disturbance (5.3) and the slow and fast contact with the tuner
    /// on (5.4, 5.4.1). One progress bar per experiment on stderr; the files written on stdout.
    Paper(paper_cli::PaperArgs),
}

/// Where the plant, rig, shadow and tuner settings come from (`tune`, `evaluate`, `optimize`,
/// `paper`).
#[derive(Debug, Args)]
pub(crate) struct PlantFiles {
    /// Plant parameter file (TOML); default: the paper's values.
    #[arg(long)]
    pub(crate) params: Option<PathBuf>,
    /// Emulated-rig file (TOML: offsets, relative, parameters, drift, sensors, force_sensor,
    /// drive; see deploy/rigs/warm-oil.toml); default: built-in offsets and sensors.
    #[arg(long)]
    pub(crate) rig: Option<PathBuf>,
    /// The shadow simulator's plant file (e.g. `identify`'s identified.toml); default: the
    /// --params file (the rig's nominal parameters).
    #[arg(long)]
    pub(crate) shadow_params: Option<PathBuf>,
    /// Tuner file (TOML: [bfpso], [pso], [bfo], [bounds], [filtration], [switch]); default:
    /// deploy/config/tuner.toml's values.
    #[arg(long)]
    pub(crate) tuner: Option<PathBuf>,
    /// Threads for the shadow's batch evaluation (default: one per core).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
}

/// Where the scenario, parameters and tuner settings come from.
#[derive(Debug, Args)]
struct TunerCommon {
    /// Built-in scenario name (see `teleop-robot scenarios`) or path to a scenario TOML file.
    #[arg(long, default_value = "pressure-drop")]
    scenario: String,
    /// Seed of the rig (sensor noise, random loads) and of the searches.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    files: PlantFiles,
}

#[derive(Debug, Args)]
struct TuneArgs {
    #[command(flatten)]
    common: TunerCommon,
    /// Optimiser: bfpso | pso | bfo | none (`none` keeps the linear gains throughout).
    #[arg(long, default_value = "bfpso")]
    algo: String,
    /// Window length T [s] (ISE reset after each window).
    #[arg(long, default_value_t = 2.0)]
    window_s: f64,
    /// Length of the first window after the reference starts to move from rest (within 0.1
    /// mm for 0.3 s, or the run's start) [s]: the first better gains then reach the loop
    /// inside the first window of motion. 0 keeps every window whole.
    #[arg(long, default_value_t = 1.0)]
    onset_window_s: f64,
    /// Most evaluations per window's search.
    #[arg(long, default_value_t = 5000)]
    budget: usize,
    /// Run length [s]; default: the scenario's.
    #[arg(long)]
    duration_s: Option<f64>,
    /// Write the switch ledger here (JSON lines, one decision per line).
    #[arg(long)]
    ledger: Option<PathBuf>,
    /// Write per-window figures here (CSV: window,t_s,k1,k2,k3,real_ise,shadow_ise,switched,
    /// current_shadow_ise,shadow_rms_x,shadow_rms_p1,shadow_rms_p2,model_version: the shadow
    /// ISE of the best candidate and of the gains in the loop, the shadow's open-loop
    /// prediction error over the window, and the swaps of its parameters so far).
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Re-identify the shadow online from the rig's measurements (the posterior carried from
    /// window to window with forgetting; the shadow's parameters swapped when the posterior
    /// has moved beyond its intervals and predicts the last window better).
    #[arg(long)]
    reidentify: bool,
    /// Re-identification window [s] (non-overlapping; one update per window, at the end of
    /// the first tuner window after it fills).
    #[arg(long, default_value_t = 2.0)]
    reid_window_s: f64,
    /// Re-identification forgetting factor λ in (0, 1]: the last posterior's covariance is
    /// divided by it before it becomes the next prior (1 weighs every window alike).
    #[arg(long, default_value_t = 0.05)]
    forgetting: f64,
    /// The smallest relative change of a re-identified parameter that swaps the shadow's.
    #[arg(long, default_value_t = 0.01)]
    reid_min_change: f64,
    /// Write every re-identification update here (JSON lines: time, swap decision, posterior).
    #[arg(long)]
    model_log: Option<PathBuf>,
    /// Skip the second run with the linear gains (A) throughout that the time-to-improvement
    /// table compares against.
    #[arg(long)]
    no_baseline: bool,
}

#[derive(Debug, Args)]
struct WindowArgs {
    /// Start of the window [s] (the linear gains run the rig up to it).
    #[arg(long, default_value_t = 4.0)]
    window_start_s: f64,
    /// Window length [s].
    #[arg(long, default_value_t = 2.0)]
    window_s: f64,
}

#[derive(Debug, Args)]
struct EvaluateArgs {
    #[command(flatten)]
    common: TunerCommon,
    #[command(flatten)]
    window: WindowArgs,
    /// Add the filtration's reason after each cost: `ISE,accepted` or `inf,overshoot`.
    #[arg(long)]
    explain: bool,
}

#[derive(Debug, Args)]
struct OptimizeArgs {
    #[command(flatten)]
    common: TunerCommon,
    #[command(flatten)]
    window: WindowArgs,
    /// Optimiser: bfpso | pso | bfo.
    #[arg(long, default_value = "bfpso")]
    algo: String,
    /// Most evaluations.
    #[arg(long, default_value_t = 1000)]
    budget: usize,
}

mod identify_cli;
mod paper_cli;
mod simulate_cli;
mod station_cli;
mod tune;

fn parse_gains(s: &str) -> Result<Gains, String> {
    s.parse::<Gains>().map_err(|e| e.to_string())
}

#[derive(Debug, Args)]
struct CheckHostArgs {
    /// How long to probe [s].
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// Wake-up period of each CPU's probe thread [ms].
    #[arg(long, default_value_t = 1.0)]
    period_ms: f64,
    /// A CPU unavailable for longer than this makes the host unfit [ms].
    #[arg(long, default_value_t = 20.0)]
    limit_ms: f64,
}

/// `check-host`'s exit status for a host that is not fit (1 is an error, 2 a usage error).
const NOT_FIT: u8 = 3;

fn check_host(a: CheckHostArgs) -> Result<std::process::ExitCode> {
    use teleop_common::cpu_probe::{CpuLateness, CpuProbe, verdict};
    if !(a.seconds.is_finite() && a.seconds > 0.0 && a.seconds <= 86_400.0) {
        bail!("--seconds must be in (0, 86400], got {}", a.seconds);
    }
    if !(a.period_ms.is_finite() && (0.1..=1000.0).contains(&a.period_ms)) {
        bail!("--period-ms must be in [0.1, 1000], got {}", a.period_ms);
    }
    if !(a.limit_ms.is_finite() && a.limit_ms > 0.0) {
        bail!("--limit-ms must be positive, got {}", a.limit_ms);
    }
    let t0 = Instant::now();
    let probe = CpuProbe::start(t0, std::time::Duration::from_secs_f64(a.period_ms * 1e-3))
        .context("starting the probe threads")?;
    eprintln!(
        "probing every CPU for {} s ({} ms grid)...",
        a.seconds, a.period_ms
    );
    std::thread::sleep(std::time::Duration::from_secs_f64(a.seconds));
    let results = probe.stop();
    let mut out = std::io::stdout().lock();
    for r in &results {
        let c = &r.lateness;
        writeln!(
            out,
            "cpu{}: {} wake-ups (SCHED_FIFO {}, pinned {}); late p50 {} us, p99 {} us, p99.9 {} us, max {:.1} ms; later than 5 ms: {}, than {} ms: {}",
            c.cpu,
            c.wakeups(),
            if r.realtime { "yes" } else { "REFUSED" },
            if r.pinned { "yes" } else { "no" },
            c.quantile_us(0.5),
            c.quantile_us(0.99),
            c.quantile_us(0.999),
            c.max_late_s() * 1e3,
            c.count_later_than(0.005),
            a.limit_ms,
            c.count_later_than(a.limit_ms * 1e-3)
        )?;
    }
    let cpus: Vec<&CpuLateness> = results.iter().map(|r| &r.lateness).collect();
    let v = verdict(&cpus, a.limit_ms * 1e-3);
    if v.fit {
        writeln!(
            out,
            "verdict: fit: no CPU was unavailable to real-time threads for more than {} ms in {} s (longest {:.1} ms)",
            a.limit_ms,
            a.seconds,
            v.worst_s * 1e3
        )?;
    } else {
        writeln!(
            out,
            "verdict: NOT FIT: CPUs were unavailable to real-time threads for more than {} ms {} times in {} s (longest {:.1} ms); with stale_ms = {} such a stall on the commands' path stops the robot",
            a.limit_ms,
            v.over_limit,
            a.seconds,
            v.worst_s * 1e3,
            a.limit_ms
        )?;
    }
    if results.iter().any(|r| !r.realtime) {
        writeln!(
            out,
            "note: SCHED_FIFO was refused (needs CAP_SYS_NICE or an rtprio limit): the figures include normal scheduling"
        )?;
    }
    Ok(if v.fit {
        std::process::ExitCode::SUCCESS
    } else {
        std::process::ExitCode::from(NOT_FIT)
    })
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match run(cli.command) {
        Ok(code) => code,
        // The reader of our stdout went away (`… | head`): the output it wanted was written.
        Err(e) if is_broken_pipe(&e) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// Runs one subcommand; its exit status (only `check-host` has one besides success).
fn run(command: Command) -> Result<std::process::ExitCode> {
    let done = match command {
        Command::CheckHost(args) => return check_host(args),
        Command::Scenarios => scenarios(),
        Command::Simulate(args) => simulate_cli::simulate(args),
        Command::Tune(args) => tune::tune(args),
        Command::Run(args) => station_cli::run_station(args),
        Command::Evaluate(args) => tune::evaluate(args),
        Command::Optimize(args) => tune::optimize(args),
        Command::Export(args) => export(args),
        Command::Report(args) => report(args),
        Command::Experiment(args) => identify_cli::experiment(args),
        Command::Identify(args) => identify_cli::identify(args),
        Command::Paper(args) => paper_cli::paper(args),
        Command::Loglik(args) => identify_cli::loglik(args),
    };
    done.map(|()| std::process::ExitCode::SUCCESS)
}

fn scenarios() -> Result<()> {
    let mut out = std::io::stdout().lock();
    for (name, _) in BUILTIN {
        let s = Scenario::load(name)?;
        writeln!(out, "{name:<14} {:>6.1} s  {}", s.duration_s, s.description)?;
    }
    Ok(())
}

#[derive(Debug, Args)]
struct ExportArgs {
    /// The recording (.mcap).
    recording: PathBuf,
    /// Directory for the CSV files (created if missing).
    #[arg(long, default_value = ".")]
    out: PathBuf,
    /// Plant file whose tank pressure the identification runs carry (not measured); default:
    /// deploy/config/plant.toml's values.
    #[arg(long)]
    params: Option<PathBuf>,
    /// The robot loop's period [ms] (the identification runs' sampling period).
    #[arg(long, default_value_t = 1.0)]
    dt_ms: f64,
}

fn export(a: ExportArgs) -> Result<()> {
    use teleop_common::telemetry::{export_csv, read_recording};
    let rec = read_recording(&a.recording)?;
    if rec.info.truncated {
        eprintln!(
            "note: {} was cut off (no footer: the station did not finish it); read {} messages from its complete chunks",
            a.recording.display(),
            rec.messages.len()
        );
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    for p in export_csv(&rec, &a.out)? {
        println!("{}", p.display());
    }
    // A robot recording's states also as identification data (`identify --data`), one file
    // per run of consecutive ticks.
    if rec.info.station.as_deref() == Some("robot") {
        use teleop_robot::identify::{DataRules, recording};
        if !(a.dt_ms.is_finite() && a.dt_ms > 0.0 && a.dt_ms <= 1000.0) {
            bail!("--dt-ms must be in (0, 1000], got {}", a.dt_ms);
        }
        let params: HydraulicParams = match &a.params {
            Some(p) => config::load_toml(p)?,
            None => HydraulicParams::default(),
        };
        let rules = DataRules {
            dt_s: a.dt_ms * 1e-3,
            ..DataRules::default()
        };
        let runs = recording::read_recording(&a.recording, &rules, params.supply.pt_pa);
        match runs {
            Ok(r) => {
                for d in &r.runs {
                    let p = a.out.join(format!("identification_{}.csv", d.name));
                    std::fs::write(&p, d.to_csv())
                        .with_context(|| format!("writing {}", p.display()))?;
                    println!("{}", p.display());
                }
            }
            Err(e) => eprintln!("note: no identification data written: {e}"),
        }
    }
    Ok(())
}

#[derive(Debug, Args)]
struct ReportArgs {
    /// The recordings (.mcap): the robot's, the operator's, or both (told apart by their
    /// metadata).
    #[arg(required = true, num_args = 1..=2)]
    recordings: Vec<PathBuf>,
    /// Directory for the PNGs and summary.txt (created if missing).
    #[arg(long, default_value = "report")]
    out: PathBuf,
}

fn report(a: ReportArgs) -> Result<()> {
    let r = teleop_robot::report::write_report(&a.recordings, &a.out)?;
    print!("{}", r.summary);
    println!();
    for f in &r.files {
        println!("wrote {}", f.display());
    }
    Ok(())
}
