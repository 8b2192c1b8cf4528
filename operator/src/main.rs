//! `teleop-operator`: the operator station's command line.

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use teleop_common::config;
use teleop_common::link::session::SessionConfig;
use teleop_common::shutdown::StopRequests;
use teleop_operator::device::HapticDevice;
use teleop_operator::device::hd::HdDevice;
use teleop_operator::device::sim::{Intent, SimPhantom};
use teleop_operator::runtime::{self, OperatorRun};
use teleop_operator::script::Deadman;
use teleop_operator::station::{DeviceKind, OperatorConfig};

/// The operator station of the ITER welding/machining teleoperation system: reads the haptic
/// device (a simulated PHANTOM Premium 1.5, or a real one through OpenHaptics) at 1 kHz,
/// sends position setpoints to the robot over Zenoh, renders the robot's contact force back
/// into the hand (35:1, bounded to the device limit, passivity-controlled), measures the link.
#[derive(Debug, Parser)]
#[command(name = "teleop-operator", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run the station: the terminal UI (keys: a arm, s stop, q quit) or, with --headless,
    /// JSON lines on stdout and logs on stderr. Stops on q, Ctrl-C / SIGTERM or after
    /// --duration-s: its last command releases the deadman (the robot makes a controlled
    /// stop, OperatorStop), the force in the hand goes to zero, the terminal is restored and
    /// the station exits within `exit_ms` (500 ms) of the request.
    Run(Box<RunArgs>),
    /// List the simulated hand's built-in intents.
    Intents,
}

#[derive(Debug, Args)]
struct RunArgs {
    /// Operator station file (TOML; see deploy/config/operator.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Zenoh configuration (JSON5; see deploy/zenoh/).
    #[arg(long)]
    zenoh: Option<PathBuf>,
    /// Connect to this endpoint (repeatable), replacing the Zenoh file's, e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    connect: Vec<String>,
    /// Listen on this endpoint (repeatable), replacing the Zenoh file's.
    #[arg(long)]
    listen: Vec<String>,
    /// Rig name (overrides the station file).
    #[arg(long)]
    rig_name: Option<String>,
    /// Haptic device (overrides the station file's device.kind).
    #[arg(long, value_enum)]
    device: Option<DeviceArg>,
    /// OpenHaptics: the libHD library to load (overrides device.openhaptics.library).
    #[arg(long)]
    hd_library: Option<PathBuf>,
    /// Simulated device: what the operator's hand does: hold | sine | contact-slow |
    /// contact-fast, or an intent file (TOML; `teleop-operator intents` shows the format).
    #[arg(long, alias = "script", default_value = "sine")]
    intent: String,
    /// Simulated device: when the intent's motion starts [s].
    #[arg(long, default_value_t = 1.5)]
    start_s: f64,
    /// Simulated device: the stylus (deadman) button is pressed at this time [s] (the robot
    /// arms on a release→press edge), `held` (pressed throughout: never arms) or `never`.
    /// Default: the intent's (0.8 s before the motion for the built-ins).
    #[arg(long)]
    deadman: Option<String>,
    /// Turn the passivity controller off (for comparisons only).
    #[arg(long)]
    no_passivity: bool,
    /// Stop after this long [s]; runs until q / Ctrl-C when absent.
    #[arg(long)]
    duration_s: Option<f64>,
    /// Operator session id (non-zero); random when absent.
    #[arg(long)]
    session_id: Option<u64>,
    /// No terminal UI: JSON lines on stdout (status, link and safety events, a summary at
    /// the end), logs on stderr; the operator's enable is on from the start.
    #[arg(long)]
    headless: bool,
    /// With the UI: start with the operator's enable on, so the deadman alone arms the robot
    /// (as --headless does); for demos and scripted intents. Without it, press a to arm.
    #[arg(long)]
    enabled: bool,
    /// With the UI: where the logs go (the screen belongs to the UI).
    #[arg(long, default_value = "teleop-operator.log")]
    log_file: PathBuf,
    /// Write one CSV row per tick (device, setpoint, robot, forces, passivity) to this file.
    #[arg(long)]
    trace_csv: Option<PathBuf>,
    /// Record the station's streams and events (commands, received robot states, link
    /// reports, events, the per-tick trace) into this MCAP file (Foxglove reads it;
    /// `teleop-robot export` turns it into CSV). Flushed every second.
    #[arg(long)]
    record: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum DeviceArg {
    /// The simulated PHANTOM Premium 1.5 with a model of the operator's hand.
    Simulated,
    /// A real device through OpenHaptics (libHD).
    Openhaptics,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let r = match cli.command {
        Cmd::Intents => {
            init_logs(None);
            for n in Intent::BUILTIN {
                println!("{n}");
            }
            println!(
                "\nIntent file format (--intent FILE):\n{}",
                Intent::EXAMPLE_TOML
            );
            Ok(())
        }
        Cmd::Run(a) => run(*a),
    };
    match r {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Logs (level from RUST_LOG, default info) to stderr, or to a file while the UI owns the
/// terminal.
fn init_logs(file: Option<std::fs::File>) {
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    match file {
        Some(f) => tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_ansi(false)
            .with_writer(std::sync::Mutex::new(f))
            .init(),
        None => tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_writer(std::io::stderr)
            .init(),
    }
}

fn run(a: RunArgs) -> Result<()> {
    init_station_logs(&a)?;
    let cfg = station_config(&a)?;
    if !a.start_s.is_finite() || a.start_s < 0.0 {
        bail!("--start-s must be >= 0, got {}", a.start_s);
    }
    if let Some(d) = a.duration_s
        && (!d.is_finite() || d <= 0.0)
    {
        bail!("--duration-s must be > 0, got {d}");
    }
    let session_id = match a.session_id {
        Some(0) => bail!("--session-id must be non-zero"),
        Some(id) => id,
        None => rand::random::<u64>().max(1),
    };
    let device = open_device(&cfg, &a)?;
    tracing::info!(device = device.name(), "haptic device ready");
    let requests = StopRequests::new();
    requests
        .install_signals()
        .context("installing the signal handler")?;
    runtime::run(OperatorRun {
        config: cfg,
        session: SessionConfig {
            file: a.zenoh,
            listen: a.listen,
            connect: a.connect,
            overrides: Vec::new(),
        },
        device,
        session_id,
        duration_s: a.duration_s,
        requests,
        ui: !a.headless,
        enabled_at_start: a.enabled,
        trace_csv: a.trace_csv,
        record: a.record,
    })?;
    Ok(())
}

/// Logs to stderr when headless; with the UI, to the log file (after checking that stdout is
/// a terminal the UI can own).
fn init_station_logs(a: &RunArgs) -> Result<()> {
    if a.headless {
        init_logs(None);
        return Ok(());
    }
    if !std::io::stdout().is_terminal() {
        bail!("the terminal UI needs a terminal on stdout; use --headless");
    }
    let f = std::fs::File::create(&a.log_file)
        .with_context(|| format!("creating the log file {}", a.log_file.display()))?;
    init_logs(Some(f));
    Ok(())
}

/// The station file (or the defaults) with the command line's overrides, checked.
fn station_config(a: &RunArgs) -> Result<OperatorConfig> {
    let mut cfg: OperatorConfig = match &a.config {
        Some(p) => config::load_toml(p)?,
        None => OperatorConfig::default(),
    };
    if let Some(r) = &a.rig_name {
        cfg.rig.clone_from(r);
    }
    if let Some(d) = a.device {
        cfg.device.kind = match d {
            DeviceArg::Simulated => DeviceKind::Simulated,
            DeviceArg::Openhaptics => DeviceKind::Openhaptics,
        };
    }
    if let Some(l) = &a.hd_library {
        cfg.device.openhaptics.library = Some(l.clone());
    }
    if a.no_passivity {
        cfg.passivity.enabled = false;
    }
    // The simulated hand moves along the mapped axis.
    cfg.device.simulated.axis = cfg.mapping.axis;
    config::check(&cfg, "station settings")?;
    Ok(cfg)
}

/// The station's haptic device: the simulated PHANTOM with its intent, or libHD.
fn open_device(cfg: &OperatorConfig, a: &RunArgs) -> Result<Box<dyn HapticDevice>> {
    Ok(match cfg.device.kind {
        DeviceKind::Simulated => {
            let mut intent = simulated_intent(a)?;
            if let Some(d) = &a.deadman {
                intent.deadman = deadman_arg(d)?;
            }
            Box::new(SimPhantom::new(cfg.device.simulated.clone(), intent)?)
        }
        DeviceKind::Openhaptics => {
            if a.deadman.is_some() {
                bail!(
                    "--deadman is for the simulated device; the real stylus button is the deadman"
                );
            }
            Box::new(HdDevice::open(&cfg.device.openhaptics)?)
        }
    })
}

/// The simulated hand's intent: a built-in by name, or an intent file.
fn simulated_intent(a: &RunArgs) -> Result<Intent> {
    if let Some(i) = Intent::builtin(&a.intent, a.start_s) {
        return Ok(i);
    }
    let p = PathBuf::from(&a.intent);
    if !p.is_file() {
        bail!(
            "no intent named {:?} (built-in: {:?}) and no such file",
            a.intent,
            Intent::BUILTIN
        );
    }
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    Intent::from_toml(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
}

/// `--deadman`: a press time in seconds (checked as an intent file's `deadman_at_s`), `held`
/// or `never`.
fn deadman_arg(arg: &str) -> Result<Deadman> {
    let deadman = match arg {
        "held" => Deadman::HeldThroughout,
        "never" => Deadman::Never,
        t => match t.parse::<f64>() {
            Ok(v) => Deadman::PressAt(v),
            Err(_) => {
                bail!("--deadman must be a time in seconds, `held` or `never`, got {t:?}")
            }
        },
    };
    config::check(&deadman, "--deadman")?;
    Ok(deadman)
}
