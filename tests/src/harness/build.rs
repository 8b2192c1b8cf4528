//! The one release build of both stations per test process, and the paths it gives.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use super::host::{file_tail, scratch_file, wait_deadline};

/// Upper bound for the one build of both binaries.
pub const BUILD_TIMEOUT: Duration = Duration::from_secs(15 * 60);

/// Paths of the built binaries and the workspace root.
#[derive(Debug, Clone)]
pub struct Bins {
    /// Workspace root (the binaries' relative paths, e.g. `deploy/zenoh/...`, start here).
    pub root: PathBuf,
    /// `teleop-robot`.
    pub robot: PathBuf,
    /// `teleop-operator`.
    pub operator: PathBuf,
}

static BINS: OnceLock<Result<Bins, String>> = OnceLock::new();

/// Builds both binaries (release) once per test process and returns their paths.
///
/// Always the same package selection (`-p teleop-robot -p teleop-operator --bins`), so a
/// CI pre-build or an earlier test binary's build is reused.
pub fn bins() -> Result<&'static Bins, String> {
    BINS.get_or_init(build).as_ref().map_err(Clone::clone)
}

fn build() -> Result<Bins, String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .ok_or("CARGO_MANIFEST_DIR has no parent")?
        .to_path_buf();
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(|d| root.join(d))
        .unwrap_or_else(|| root.join("target"));
    let log = scratch_file("cargo-build.stderr")?;
    let t0 = Instant::now();
    let mut cmd = Command::new(env!("CARGO"));
    // Cargo sets per-crate variables (CARGO_PKG_NAME, CARGO_MANIFEST_DIR, ...) for this test
    // process; build scripts that watch them (ring: rerun-if-env-changed) would otherwise
    // rebuild in the nested build and again in the next plain `cargo build`.
    for (key, _) in std::env::vars_os() {
        let Some(k) = key.to_str() else { continue };
        if is_per_crate_cargo_var(k) {
            cmd.env_remove(k);
        }
    }
    let mut child = cmd
        .current_dir(&root)
        .args([
            "build",
            "--release",
            "-p",
            "teleop-robot",
            "-p",
            "teleop-operator",
            "--bins",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(File::create(&log).map_err(|e| format!("creating {}: {e}", log.display()))?)
        .spawn()
        .map_err(|e| format!("starting cargo build: {e}"))?;
    let status = match wait_deadline(&mut child, t0 + BUILD_TIMEOUT) {
        Some(s) => s,
        None => {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!(
                "cargo build timed out after {BUILD_TIMEOUT:?}; stderr:\n{}",
                file_tail(&log, 8000)
            ));
        }
    };
    if !status.success() {
        return Err(format!(
            "cargo build failed ({status}); stderr:\n{}",
            file_tail(&log, 8000)
        ));
    }
    let bins = Bins {
        robot: target.join("release").join("teleop-robot"),
        operator: target.join("release").join("teleop-operator"),
        root,
    };
    for p in [&bins.robot, &bins.operator] {
        if !p.is_file() {
            return Err(format!("built, but {} does not exist", p.display()));
        }
    }
    eprintln!(
        "harness: binaries ready in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    Ok(bins)
}

/// Variables cargo sets for the crate it runs (not user configuration).
pub fn is_per_crate_cargo_var(k: &str) -> bool {
    const PREFIXES: [&str; 5] = [
        "CARGO_PKG_",
        "CARGO_MANIFEST_",
        "CARGO_BIN_",
        "CARGO_CFG_",
        "CARGO_CRATE_",
    ];
    const EXACT: [&str; 5] = [
        "CARGO_PRIMARY_PACKAGE",
        "CARGO_TARGET_TMPDIR",
        "CARGO_RUSTC_CURRENT_DIR",
        "OUT_DIR",
        "CARGO_SBOM_PATH",
    ];
    PREFIXES.iter().any(|p| k.starts_with(p)) || EXACT.contains(&k)
}
