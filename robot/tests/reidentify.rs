//! Online re-identification in simulated time (`tune --reidentify`): on a rig whose oil warms
//! (deploy/rigs/warm-oil.toml: leakages ×2 and viscous friction −30 % over 60 s), the shadow
//! started at the rig's true parameters keeps predicting each window; without
//! re-identification its prediction error grows. On a rig that does not drift, the shadow is
//! left alone and the posterior holds the truth.

#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)] // tests fail loudly

use std::path::Path;

use teleop_robot::hydraulics::HydraulicParams;
use teleop_robot::identify::online::OnlineConfig;
use teleop_robot::parallel::ParallelMap;
use teleop_robot::plant::{RigConfig, Scenario};
use teleop_robot::runtime::ThreadedRunner;
use teleop_robot::tuning::offline::{self, TuneConfig, TuneReport};

fn rig(path: &str) -> RigConfig {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path);
    RigConfig::load(Some(&p), &HydraulicParams::default()).unwrap()
}

/// A 0.5 Hz sine with the linear gains throughout (no search: only the shadow's prediction
/// is under test), the shadow at the rig's true parameters at t = 0.
fn run(rig_cfg: RigConfig, duration_s: f64, reidentify: bool) -> TuneReport {
    let mut cfg = TuneConfig::new(Scenario::load("sine").unwrap());
    cfg.duration_s = duration_s;
    // Windows of one length: the first window's prediction error is the yardstick, and a
    // shorter first window of motion (from rest, barely moving) would set it far lower.
    cfg.onset_window_s = 0.0;
    cfg.algo = None;
    cfg.shadow_params = Some(rig_cfg.true_params(&cfg.params));
    cfg.rig = rig_cfg;
    cfg.reidentify = reidentify.then(OnlineConfig::default);
    let runner = ThreadedRunner::new(1);
    offline::run(&cfg, &runner as &dyn ParallelMap).unwrap()
}

fn x_rms(r: &TuneReport) -> Vec<(f64, f64)> {
    r.windows.iter().map(|w| (w.t_s, w.shadow_rms[0])).collect()
}

#[test]
fn the_shadow_keeps_up_with_warming_oil_and_falls_behind_without() {
    let warm = rig("deploy/rigs/warm-oil.toml");
    let off = run(rig("deploy/rigs/warm-oil.toml"), 40.0, false);
    let on = run(rig("deploy/rigs/warm-oil.toml"), 40.0, true);
    let (x_off, x_on) = (x_rms(&off), x_rms(&on));
    let start = x_off[0].1;
    assert_eq!(
        start, x_on[0].1,
        "the first window is predicted before any update"
    );
    let max_after = |x: &[(f64, f64)], from_s: f64| {
        x.iter()
            .filter(|(t, _)| *t > from_s)
            .map(|(_, v)| *v)
            .fold(0.0, f64::max)
    };
    println!("start {start:.3e} m; without: {x_off:?}");
    println!("with: {x_on:?}");
    assert!(
        max_after(&x_off, 20.0) > 10.0 * start,
        "without re-identification the error should grow: {x_off:?}"
    );
    let mut on_sorted: Vec<f64> = x_on.iter().map(|(_, v)| *v).collect();
    on_sorted.sort_by(f64::total_cmp);
    let median_on = on_sorted[on_sorted.len() / 2];
    // The bar: within 2× of the start in every window.
    assert!(
        median_on < 2.0 * start && max_after(&x_on, 0.0) < 2.0 * start,
        "with re-identification the error should stay within 2× of its start: {x_on:?}"
    );
    let swaps = on.model_updates.iter().filter(|(_, u)| u.swapped).count();
    assert!(swaps >= 5, "{swaps} swaps");
    // The last posterior's internal leakage against the rig's at that time.
    let (t_s, last) = on.model_updates.last().unwrap();
    let li = last
        .posterior
        .iter()
        .find(|p| p.key == "leakage.li_m3_per_s_pa")
        .unwrap();
    let truth = warm
        .true_params_at(&HydraulicParams::default(), *t_s)
        .leakage
        .li_m3_per_s_pa;
    assert!(
        (li.value / truth - 1.0).abs() < 0.1,
        "li {} vs {truth}",
        li.value
    );
}

#[test]
fn a_rig_that_does_not_drift_keeps_its_shadow() {
    let mut cfg = rig("deploy/rigs/warm-oil.toml");
    cfg.drift.clear();
    let truth = cfg.true_params(&HydraulicParams::default());
    let on = run(cfg, 20.0, true);
    assert!(on.model_updates.len() >= 8, "{}", on.model_updates.len());
    let swaps = on.model_updates.iter().filter(|(_, u)| u.swapped).count();
    assert!(swaps <= 2, "{swaps} swaps on a rig that does not drift");
    let (_, last) = on.model_updates.last().unwrap();
    for p in &last.posterior {
        let t = truth.get(&p.key).unwrap();
        assert!(
            (p.value / t - 1.0).abs() < 0.1,
            "{}: {} vs {t} [{}, {}]",
            p.key,
            p.value,
            p.q025,
            p.q975
        );
    }
}
