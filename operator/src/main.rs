//! `teleop-operator`: the operator station's command line.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use teleop_common::config;
use teleop_common::link::session::SessionConfig;
use teleop_operator::runtime::{self, OperatorRun};
use teleop_operator::script::{Deadman, Script};
use teleop_operator::station::OperatorConfig;

/// The operator station of the ITER welding/machining teleoperation system: reads the
/// setpoint source at 1 kHz, sends position setpoints to the robot over Zenoh, renders the
/// robot's contact force back (35:1, bounded to the device limit), measures the link.
#[derive(Debug, Parser)]
#[command(name = "teleop-operator", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run the station (headless: JSON lines on stdout, logs on stderr). The haptic device
    /// layer and the terminal UI arrive with the operator issue; until then the setpoint comes
    /// from a script. Stops on Ctrl-C / SIGTERM or after --duration-s.
    Run(Box<RunArgs>),
    /// List the built-in setpoint scripts.
    Scripts,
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
    /// Setpoint script: hold | sine | contact-slow | contact-fast, or a TOML file.
    #[arg(long, default_value = "sine")]
    script: String,
    /// When the scripted motion starts [s].
    #[arg(long, default_value_t = 1.5)]
    start_s: f64,
    /// Deadman: press at this time [s] (the robot arms on a release→press edge), `held`
    /// (pressed throughout: never arms) or `never`.
    #[arg(long, default_value = "0.7")]
    deadman: String,
    /// Stop after this long [s]; runs until Ctrl-C when absent.
    #[arg(long)]
    duration_s: Option<f64>,
    /// Operator session id (non-zero); random when absent.
    #[arg(long)]
    session_id: Option<u64>,
    /// Headless: no terminal UI (the only mode until the UI lands).
    #[arg(long)]
    headless: bool,
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let r = match cli.command {
        Cmd::Scripts => {
            for n in Script::BUILTIN {
                println!("{n}");
            }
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

fn run(a: RunArgs) -> Result<()> {
    let mut cfg: OperatorConfig = match &a.config {
        Some(p) => config::load_toml(p)?,
        None => OperatorConfig::default(),
    };
    if let Some(r) = a.rig_name {
        cfg.rig = r;
    }
    config::Validate::validate(&cfg)
        .map_err(|e| anyhow::anyhow!("station settings: `{}` {}", e.key, e.reason))?;
    if !a.start_s.is_finite() || a.start_s < 0.0 {
        bail!("--start-s must be >= 0, got {}", a.start_s);
    }
    let script = match Script::builtin(&a.script, a.start_s) {
        Some(s) => s,
        None => {
            #[derive(serde::Deserialize)]
            #[serde(deny_unknown_fields)]
            struct File {
                script: Script,
            }
            let p = PathBuf::from(&a.script);
            if !p.is_file() {
                bail!(
                    "no script named {:?} (built-in: {:?}) and no such file",
                    a.script,
                    Script::BUILTIN
                );
            }
            let text =
                std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
            let f: File =
                toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
            f.script
        }
    };
    let deadman = match a.deadman.as_str() {
        "held" => Deadman::HeldThroughout,
        "never" => Deadman::Never,
        t => match t.parse::<f64>() {
            Ok(v) if v.is_finite() && v >= 0.0 => Deadman::PressAt(v),
            _ => bail!("--deadman must be a time in seconds, `held` or `never`, got {t:?}"),
        },
    };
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
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the signal handler")?;
    }
    runtime::run(OperatorRun {
        config: cfg,
        session: SessionConfig {
            file: a.zenoh,
            listen: a.listen,
            connect: a.connect,
            overrides: Vec::new(),
        },
        script,
        deadman,
        session_id,
        duration_s: a.duration_s,
        stop,
    })?;
    Ok(())
}
