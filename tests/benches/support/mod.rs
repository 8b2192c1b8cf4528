//! What the benches share: the workspace root, the release binaries they run (built first),
//! the command line's `--seconds`, and children killed and reaped on drop.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The release binary `name`.
pub fn bin(name: &str) -> PathBuf {
    let target =
        std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| root().join("target"), PathBuf::from);
    target.join("release").join(name)
}

/// Builds the binaries of `packages` (release); panics if the build fails.
pub fn build_release_bins(packages: &[&str]) {
    let mut build = Command::new(env!("CARGO"));
    // Cargo's per-crate variables would make build scripts (ring's) rerun: see the harness.
    for (k, _) in std::env::vars_os() {
        if let Some(k) = k.to_str()
            && teleop_tests::harness::is_per_crate_cargo_var(k)
        {
            build.env_remove(k);
        }
    }
    build.args(["build", "--release"]);
    for p in packages {
        build.args(["-p", p]);
    }
    let status = build
        .arg("--bins")
        .current_dir(root())
        .status()
        .expect("cargo build");
    assert!(status.success(), "build failed");
}

/// `--seconds S` of the bench's command line, else `default_s`.
pub fn seconds_arg(default_s: f64) -> f64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(default_s)
}

/// A child process, killed and reaped when dropped.
pub struct Reaper(pub Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
