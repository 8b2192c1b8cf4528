//! `teleop-robot paper`: the paper's experiments with a progress bar per experiment.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use teleop_common::config::Validate;
use teleop_robot::paper::{self, PaperConfig, Progress};

use crate::PlantFiles;

#[derive(Debug, Args)]
pub struct PaperArgs {
    /// Directory for paper.md and its figures (created if missing).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    files: PlantFiles,
    /// Seed of every run.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Evaluations of each optimiser in the search-behaviour experiment.
    #[arg(long, default_value_t = 1000)]
    search_budget: usize,
    /// A live run of both stations (`deploy/demo.sh --out DIR`) to report beside the offline
    /// contact: the operator's summary, with the passivity observer's energy. Repeatable.
    #[arg(long)]
    live: Vec<PathBuf>,
}

/// One bar per experiment on stderr.
struct Bars {
    style: ProgressStyle,
    bar: Option<ProgressBar>,
}

impl Progress for Bars {
    fn begin(&mut self, experiment: &str, steps: u64) {
        let bar = ProgressBar::new(steps);
        bar.set_style(self.style.clone());
        bar.set_prefix(experiment.to_owned());
        bar.enable_steady_tick(std::time::Duration::from_millis(200));
        self.bar = Some(bar);
    }

    fn step(&mut self, what: &str) {
        if let Some(b) = &self.bar {
            b.set_message(format!("{what} done"));
            b.inc(1);
        }
    }

    fn end(&mut self, summary: &str) {
        if let Some(b) = self.bar.take() {
            b.finish_with_message(summary.to_owned());
        }
    }
}

pub fn paper(a: PaperArgs) -> Result<()> {
    let (params, rig, identified, tuner, runner) = crate::tune::load_files(&a.files)?;
    // The search-behaviour experiment searches the live tuner's box.
    let search_box = tuner.bounds;
    let cfg = PaperConfig {
        params,
        identified,
        rig,
        tuner,
        seed: a.seed,
        search_budget: a.search_budget,
        search_box,
    };
    // The files were checked as they loaded: what can fail here is a flag, named as one.
    if let Err(e) = cfg.validate() {
        bail!("--{} {}", e.key.replace('_', "-"), e.reason);
    }
    let style =
        ProgressStyle::with_template("{prefix:<34} [{bar:24}] {pos}/{len} {elapsed:>4} {msg}")
            .map_err(|e| anyhow::anyhow!("progress bar template: {e}"))?
            .progress_chars("=> ");
    let live = a
        .live
        .iter()
        .map(|d| paper::read_live(d))
        .collect::<Result<Vec<_>, _>>()
        .context("reading the live runs")?;
    let mut bars = Bars { style, bar: None };
    let mut results = paper::run(&cfg, &runner, &mut bars).context("running the experiments")?;
    results.live = live;
    let files = paper::write(&results, &a.out).context("writing the report")?;
    for f in &files {
        println!("{}", f.display());
    }
    eprintln!(
        "paper: {} files in {} ({:.0} s)",
        files.len(),
        a.out.display(),
        results.wall_s
    );
    Ok(())
}
