//! `experiment`, `identify` and `loglik` at the process level: the files they write, the
//! data they refuse, a run at the defaults that converges, and an unconverged run that writes
//! no plant file.

#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)] // tests fail loudly

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use wait_timeout::ChildExt;

const BIN: &str = env!("CARGO_BIN_EXE_teleop-robot");

/// Runs the binary with `args` (and `stdin`), at most `limit`.
fn run(args: &[&str], stdin: Option<&str>, limit: Duration) -> Output {
    let mut child = Command::new(BIN)
        .args(args)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn teleop-robot");
    {
        let mut i = child.stdin.take().unwrap();
        if let Some(s) = stdin {
            i.write_all(s.as_bytes()).unwrap();
        }
    }
    if child.wait_timeout(limit).expect("wait").is_none() {
        let _ = child.kill();
        let _ = child.wait();
        panic!("teleop-robot {args:?} did not finish within {limit:?}");
    }
    child.wait_with_output().expect("output")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("teleop-identify-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn experiments(dir: &Path) {
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/rigs/far-off.toml");
    let o = run(
        &[
            "experiment",
            "--out",
            dir.to_str().unwrap(),
            "--rig",
            rig,
            "--duration-s",
            "2",
        ],
        None,
        Duration::from_secs(120),
    );
    assert!(o.status.success(), "{}", text(&o));
    for name in ["steps", "multisine", "prbs", "chirp-holdout"] {
        assert!(dir.join(format!("{name}.csv")).exists(), "{name}");
    }
}

#[test]
fn at_the_defaults_the_chains_converge_and_the_plant_file_is_written() {
    let dir = scratch("defaults");
    experiments(&dir);
    let data: Vec<String> = ["steps", "multisine", "prbs", "chirp-holdout"]
        .iter()
        .map(|n| dir.join(format!("{n}.csv")).display().to_string())
        .collect();
    let out = dir.join("id");
    let mut args = vec!["identify", "--out", out.to_str().unwrap(), "--data"];
    args.extend(data.iter().map(String::as_str));
    let o = run(&args, None, Duration::from_secs(600));
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(out.join("identified.toml").exists(), "{t}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["converged"], true, "{t}");
    // Half the steps are independence steps from the Laplace approximation, and the
    // posterior of 1 kHz data is close enough to it that most are accepted.
    let a = summary["independence_acceptance"].as_f64().unwrap();
    assert!(a > 0.5, "independence acceptance {a}: {t}");
    assert!(t.contains("independence steps accepted"), "{t}");
}

#[test]
#[allow(clippy::too_many_lines)] // a test: the run, then each of its outputs checked in turn
fn an_unconverged_run_says_which_parameters_and_writes_no_plant_file() {
    let dir = scratch("unconverged");
    experiments(&dir);
    let data: Vec<String> = ["steps", "multisine", "prbs", "chirp-holdout"]
        .iter()
        .map(|n| dir.join(format!("{n}.csv")).display().to_string())
        .collect();
    let out = dir.join("id");
    let mut args = vec![
        "identify",
        "--out",
        out.to_str().unwrap(),
        "--iterations",
        "100",
        // The random walk alone, which 400 iterations cannot bring to convergence.
        "--independence-weight",
        "0",
        "--max-iterations",
        "400",
    ];
    args.push("--data");
    args.extend(data.iter().map(String::as_str));
    let o = run(&args, None, Duration::from_secs(600));
    let t = text(&o);
    assert!(!o.status.success(), "{t}");
    assert!(t.contains("have not converged"), "{t}");
    assert!(t.contains("valve.cs_m3_per_s_v_sqrt_pa (R-hat"), "{t}");
    assert!(!out.join("identified.toml").exists());
    for f in [
        "posterior.md",
        "summary.json",
        "correlation.csv",
        "traces.png",
        "pairs.png",
    ] {
        assert!(out.join(f).exists(), "{f}: {t}");
    }
    assert!(out.join("predictive_chirp-holdout.png").exists());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["converged"], false);
    assert_eq!(summary["run"]["held_out"].as_array().unwrap().len(), 1);
    // Not converged after 100, the chains ran on in blocks of 100 up to --max-iterations.
    assert_eq!(summary["run"]["iterations"], 400, "{t}");
    assert!(t.contains("after 400 iterations"), "{t}");

    // A ceiling below the first run is refused before anything runs.
    let bad: Vec<&str> = args
        .iter()
        .map(|a| if *a == "400" { "50" } else { a })
        .collect();
    let o = run(&bad, None, Duration::from_secs(60));
    assert!(!o.status.success());
    assert!(
        text(&o).contains("--max-iterations (50) must be at least --iterations (100)"),
        "{}",
        text(&o)
    );

    // --force writes it anyway, and the file is a plant file the other commands load.
    args.push("--force");
    let o = run(&args, None, Duration::from_secs(600));
    assert!(o.status.success(), "{}", text(&o));
    let toml = out.join("identified.toml");
    assert!(toml.exists());
    let o = run(
        &[
            "simulate",
            "--params",
            toml.to_str().unwrap(),
            "--duration-s",
            "0.5",
        ],
        None,
        Duration::from_secs(60),
    );
    assert!(o.status.success(), "{}", text(&o));

    // loglik reads vectors in --list-params order: the identified point scores above the
    // nominal one, and a bad line is named.
    let keys = run(
        &["identify", "--list-params"],
        None,
        Duration::from_secs(30),
    );
    let keys: Vec<String> = String::from_utf8_lossy(&keys.stdout)
        .lines()
        .map(str::to_owned)
        .collect();
    assert_eq!(keys.len(), 19);
    let identified: toml::Table = toml::from_str(&std::fs::read_to_string(&toml).unwrap()).unwrap();
    let nominal: toml::Table = toml::from_str(include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/config/plant.toml"
    )))
    .unwrap();
    let line = |t: &toml::Table| -> String {
        keys.iter()
            .map(|k| {
                let (s, n) = k.split_once('.').unwrap();
                let v = &t[s][n];
                v.as_float()
                    .unwrap_or_else(|| v.as_integer().unwrap() as f64)
                    .to_string()
            })
            .collect::<Vec<_>>()
            .join(",")
    };
    let input = format!("{}\n{}\n1,2,3\n", line(&identified), line(&nominal));
    let mut args = vec!["loglik", "--data"];
    args.extend(data[..3].iter().map(String::as_str));
    let o = run(&args, Some(&input), Duration::from_secs(120));
    let out_text = String::from_utf8_lossy(&o.stdout).to_string();
    let lines: Vec<&str> = out_text.lines().collect();
    assert_eq!(lines.len(), 3, "{}", text(&o));
    let lp: Vec<f64> = lines[..2].iter().map(|l| l.parse().unwrap()).collect();
    assert!(lp[0] > lp[1], "{lp:?}");
    assert!(
        lines[2].starts_with("error: line 3: 3 values, 19 expected"),
        "{}",
        lines[2]
    );
    assert!(!o.status.success());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_data_is_refused_before_sampling_with_file_line_and_column() {
    let dir = scratch("bad");
    let mut rows = String::from("t_s,u_v,ps_pa,pt_pa,x_m,p1_pa,p2_pa,us_v\n");
    for i in 0..2000 {
        let x = if i == 1500 {
            "nan".to_owned()
        } else {
            "0.5".to_owned()
        };
        rows.push_str(&format!(
            "{},0.1,1.4e7,3e5,{x},5e6,7e6,0.1\n",
            i as f64 * 1e-3
        ));
    }
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, rows).unwrap();
    let out = dir.join("id");
    let o = run(
        &[
            "identify",
            "--data",
            bad.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        None,
        Duration::from_secs(60),
    );
    let t = text(&o);
    assert!(!o.status.success(), "{t}");
    assert!(
        t.contains("bad.csv: line 1502, column `x_m`: `nan` is not a finite number"),
        "{t}"
    );
    assert!(!t.contains("identifying"), "sampling started: {t}");
    let o = run(
        &[
            "identify",
            "--data",
            bad.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--dt-ms",
            "2",
        ],
        None,
        Duration::from_secs(60),
    );
    assert!(
        text(&o).contains("sampling period must be 0.002 s"),
        "{}",
        text(&o)
    );
    let o = run(
        &[
            "experiment",
            "--out",
            dir.to_str().unwrap(),
            "--only",
            "nope",
        ],
        None,
        Duration::from_secs(60),
    );
    assert!(text(&o).contains("no experiment `nope`"), "{}", text(&o));
    let _ = std::fs::remove_dir_all(&dir);
}
