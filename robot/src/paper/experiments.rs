//! The experiments themselves: each a function of the configuration and the seed, run in
//! simulated time through the same code as `experiment`, `optimize` and `tune`, reporting
//! through [`Progress`].

use std::time::Instant;

use super::runs::{
    CONTACT_THRESHOLD_N, ContactRun, HAND_LIMIT_N, OSCILLATION_HALF_WIDTH_S, PointKind, RowRun,
    SearchPoint, SearchRun, SearchWindow, TunedRun, ValidityRun, hand_force_n,
};
use super::{PAPER_TABLE3, PaperConfig, PaperError, Progress};
use crate::control::TICK_S;
use crate::hydraulics::HydraulicModel;
use crate::identify::experiment::{self, EXPERIMENTS, ExperimentSettings};
use crate::identify::replay;
use crate::parallel::ParallelMap;
use crate::tuning::cost::ShadowCost;
use crate::tuning::filtration::Filtration;
use crate::tuning::margin::LinearPlant;
use crate::tuning::offline::{self, TuneConfig, TuneReport};
use crate::tuning::optim::{Algo, Bounds, Cost};
use crate::tuning::shadow::Shadow;
use teleop_common::msg::SwitchOutcome;

/// Records every candidate on its way to the cost.
struct Recording<'a> {
    inner: &'a mut dyn Cost,
    points: Vec<SearchPoint>,
}

impl Cost for Recording<'_> {
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    fn evaluate_batch(&mut self, xs: &[Vec<f64>], bounds: &[f64], out: &mut [f64]) {
        self.inner.evaluate_batch(xs, bounds, out);
        for ((x, b), c) in xs.iter().zip(bounds).zip(out.iter()) {
            let kind = if !c.is_finite() {
                PointKind::Rejected
            } else if b.is_finite() && c > b {
                PointKind::CutShort
            } else {
                PointKind::Accepted
            };
            let at = |i: usize| x.get(i).copied().unwrap_or(f64::NAN);
            self.points.push(SearchPoint {
                k: [at(0), at(1), at(2)],
                cost: *c,
                kind,
            });
        }
    }
}

fn channels(p: &replay::Prediction) -> [Vec<f64>; 3] {
    [p.x_m.clone(), p.p1_pa.clone(), p.p2_pa.clone()]
}

pub(super) fn validity(
    cfg: &PaperConfig,
    progress: &mut dyn Progress,
) -> Result<Vec<ValidityRun>, PaperError> {
    progress.begin("simulator validity (Fig. 9)", EXPERIMENTS.len() as u64);
    let settings = ExperimentSettings::default();
    let substeps = cfg.params.integrator.substeps;
    let mut out = Vec::new();
    for spec in &EXPERIMENTS {
        let mut rig = experiment::emulated_rig(spec, &settings, &cfg.params, &cfg.rig, cfg.seed);
        let d = experiment::run(spec, &settings, &mut rig, cfg.params.supply.pt_pa, cfg.seed)?;
        let nominal = replay::model_for(&cfg.params, &d, substeps);
        let identified = cfg
            .identified
            .as_ref()
            .map(|p| replay::model_for(p, &d, substeps));
        let rms3 = |r: [f64; 4]| [r[0], r[1], r[2]];
        out.push(ValidityRun {
            name: spec.name.to_owned(),
            description: spec.description.to_owned(),
            held_out: spec.held_out,
            t_s: d.t_s.clone(),
            measured: [d.x_m.clone(), d.p1_pa.clone(), d.p2_pa.clone()],
            nominal: channels(&replay::predict(&nominal, &d)),
            identified: identified
                .as_ref()
                .map(|m| channels(&replay::predict(m, &d))),
            nominal_rms: rms3(replay::rms_errors(&nominal, &d)),
            identified_rms: identified.as_ref().map(|m| rms3(replay::rms_errors(m, &d))),
        });
        progress.step(spec.name);
    }
    let worst = out
        .iter()
        .map(|v| v.identified_rms.unwrap_or(v.nominal_rms)[0])
        .fold(0.0, f64::max);
    progress.end(&format!("worst position RMS {:.3} mm", worst * 1e3));
    Ok(out)
}

/// The search-behaviour window: the sine's [4, 6] s.
const SEARCH_SCENARIO: &str = "sine";
const SEARCH_WINDOW: (f64, f64) = (4.0, 2.0);

pub(super) fn search(
    cfg: &PaperConfig,
    runner: &dyn ParallelMap,
    progress: &mut dyn Progress,
) -> Result<(SearchWindow, Vec<SearchRun>), PaperError> {
    progress.begin("search behaviour (Figs. 10-12)", 2);
    let tc = cfg.tune_config(SEARCH_SCENARIO)?;
    let window = offline::record_window(&tc, SEARCH_WINDOW.0, SEARCH_WINDOW.1)?;
    let shadow = Shadow::new(
        HydraulicModel::new(tc.shadow_params().clone()),
        tc.filtration,
    );
    let bounds = Bounds::new(cfg.search_box.lo.to_vec(), cfg.search_box.hi.to_vec())?;
    let mut runs = Vec::new();
    for algo in [Algo::Pso, Algo::BfPso] {
        let mut cost = ShadowCost::new(&shadow, &window, runner, Filtration::new());
        let mut rec = Recording {
            inner: &mut cost,
            points: Vec::new(),
        };
        let mut opt = cfg.tuner.algo_params(algo).build()?;
        let t0 = Instant::now();
        let r = opt.run(&mut rec, &bounds, cfg.search_budget, cfg.seed)?;
        let wall_s = t0.elapsed().as_secs_f64();
        let at = |i: usize| r.best_x.get(i).copied().unwrap_or(f64::NAN);
        // Without a vetted candidate there is no best to come within 1 % of.
        let evals_to_1pct = r
            .history
            .iter()
            .find(|(_, c)| r.best_cost.is_finite() && *c <= r.best_cost * 1.01)
            .map(|(n, _)| *n);
        runs.push(SearchRun {
            algo,
            points: rec.points,
            history: r.history.clone(),
            best: [at(0), at(1), at(2)],
            best_ise_m2s: r.best_cost,
            evaluations: r.evaluations,
            evals_to_1pct,
            wall_s,
        });
        progress.step(algo.name());
    }
    progress.end(&format!(
        "rejected: PSO {}, BF-PSO {}",
        runs[0].count(PointKind::Rejected),
        runs[1].count(PointKind::Rejected)
    ));
    Ok((
        (
            SEARCH_SCENARIO.to_owned(),
            SEARCH_WINDOW.0,
            SEARCH_WINDOW.0 + SEARCH_WINDOW.1,
        ),
        runs,
    ))
}

pub(super) fn tuned(
    cfg: &PaperConfig,
    scenario: &str,
    runner: &dyn ParallelMap,
    progress: &mut dyn Progress,
) -> Result<TunedRun, PaperError> {
    progress.begin(scenario, 2);
    let t0 = Instant::now();
    let tc = cfg.tune_config(scenario)?;
    let tuned = offline::run(&tc, runner)?;
    progress.step("tuned");
    let base_cfg = TuneConfig {
        algo: None,
        ..tc.clone()
    };
    let baseline = offline::run(&base_cfg, runner)?;
    progress.step("gains A");
    let recoveries = tuned.recoveries(&tc);
    let baseline_recoveries = baseline.recoveries(&base_cfg);
    let run = TunedRun {
        scenario: scenario.to_owned(),
        tuned,
        baseline,
        recoveries,
        baseline_recoveries,
        wall_s: t0.elapsed().as_secs_f64(),
        window_s: tc.window_s,
    };
    let times: Vec<String> = run.recoveries.iter().map(|r| r.time_text()).collect();
    progress.end(&format!("time to improvement: {}", times.join(", ")));
    Ok(run)
}

/// Median of the real ISE of the windows ending in the second half.
fn second_half_median(r: &TuneReport, duration_s: f64) -> f64 {
    let mut v: Vec<f64> = r
        .windows
        .iter()
        .filter(|w| w.t_s > duration_s / 2.0 + 1e-9)
        .map(|w| w.real_ise_m2s)
        .collect();
    crate::stats::sort(&mut v);
    crate::stats::upper_median_of_sorted(&v)
}

pub(super) fn rows(
    cfg: &PaperConfig,
    scenario: &str,
    runner: &dyn ParallelMap,
    progress: &mut dyn Progress,
) -> Result<Vec<RowRun>, PaperError> {
    progress.begin("Table 3 rows A-G", PAPER_TABLE3.len() as u64);
    let mut out = Vec::new();
    for (label, gains, paper_cost) in PAPER_TABLE3 {
        let mut tc = cfg.tune_config(scenario)?;
        tc.algo = None;
        tc.trace = false;
        tc.switch.linear = gains;
        let r = offline::run(&tc, runner)?;
        let model = HydraulicModel::new(tc.shadow_params().clone());
        let ps_pa = model.params().supply.ps_pa;
        let rest = model.rest_state_at_supply(0.5 * model.params().cylinder.stroke_m, ps_pa);
        let delay = model.params().drive.delay_ticks;
        let at_rest = LinearPlant::at(&model, &rest, 0.0, ps_pa, 0.0, delay, TICK_S)
            .map(|p| p.margins(&gains, &tc.pid));
        out.push(RowRun {
            label,
            gains,
            paper_cost,
            median_ise_m2s: second_half_median(&r, tc.duration_s),
            at_rest,
        });
        progress.step(&label.to_string());
    }
    progress.end(&format!(
        "G/A: ours {:.3}, paper {:.3}",
        out[6].median_ise_m2s / out[0].median_ise_m2s,
        out[6].paper_cost / out[0].paper_cost
    ));
    Ok(out)
}

pub(super) fn contact(
    cfg: &PaperConfig,
    runner: &dyn ParallelMap,
    progress: &mut dyn Progress,
) -> Result<Vec<ContactRun>, PaperError> {
    progress.begin("contact, tuner on (5.4, 5.4.1)", 2);
    let mut out = Vec::new();
    for scenario in ["contact-slow", "contact-fast"] {
        let tc = cfg.tune_config(scenario)?;
        let report = offline::run(&tc, runner)?;
        out.push(contact_figures(scenario, report));
        progress.step(scenario);
    }
    progress.end(&format!(
        "largest hand force {:.2} N (slow), {:.2} N (fast)",
        out[0].max_hand_n, out[1].max_hand_n
    ));
    Ok(out)
}

/// The contact figures of a traced run.
pub fn contact_figures(scenario: &str, report: TuneReport) -> ContactRun {
    let tr = &report.trace;
    let hand: Vec<f64> = tr.iter().map(|t| hand_force_n(t.force_n)).collect();
    let mean = replay::centred_mean(&hand, (OSCILLATION_HALF_WIDTH_S / TICK_S).round() as usize);
    let (mut ss, mut n, mut max_dev, mut e_ss, mut limited) = (0.0, 0usize, 0.0f64, 0.0, 0usize);
    for (k, t) in tr.iter().enumerate() {
        if hand[k].abs() >= HAND_LIMIT_N {
            limited += 1;
        }
        if t.force_n.abs() <= CONTACT_THRESHOLD_N {
            continue;
        }
        let dev = hand[k] - mean[k];
        ss += dev * dev;
        max_dev = max_dev.max(dev.abs());
        let e = t.ref_m - t.x_m;
        e_ss += e * e;
        n += 1;
    }
    let energy: f64 = tr.iter().map(|t| t.force_n * t.v_mps * TICK_S).sum();
    let outcome = |o: SwitchOutcome| report.ledger.iter().filter(|e| e.outcome == o).count();
    ContactRun {
        scenario: scenario.to_owned(),
        max_force_n: tr.iter().map(|t| t.force_n.abs()).fold(0.0, f64::max),
        max_hand_n: hand.iter().map(|h| h.abs()).fold(0.0, f64::max),
        hand_limited_s: limited as f64 * TICK_S,
        oscillation_rms_n: if n > 0 { (ss / n as f64).sqrt() } else { 0.0 },
        oscillation_max_n: max_dev,
        contact_energy_j: energy,
        contact_rms_m: if n > 0 { (e_ss / n as f64).sqrt() } else { 0.0 },
        switches: outcome(SwitchOutcome::Switched),
        rollbacks: outcome(SwitchOutcome::RolledBack),
        report,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tuning::offline::TickTrace;
    use crate::tuning::optim::FnCost;

    fn traced(force_n: impl Fn(usize) -> f64, v_mps: impl Fn(usize) -> f64) -> TuneReport {
        let trace = (0..4000)
            .map(|k| TickTrace {
                t_s: k as f64 * TICK_S,
                ref_m: 0.5,
                x_m: 0.5 - 1e-3,
                v_mps: v_mps(k),
                force_n: force_n(k),
                ps_pa: 14e6,
            })
            .collect();
        TuneReport {
            trace,
            ..TuneReport::default()
        }
    }

    /// A contact whose force rises smoothly to 100 N and carries a 40 Hz ripple of 35 N
    /// (1 N in the hand): the oscillation is the ripple's RMS in the hand; the energy is
    /// ∫F·v dt; the time at the hand's limit is counted.
    #[test]
    fn contact_figures_measure_the_ripple_energy_and_limit() {
        let contact = |k: usize| (1000..3000).contains(&k);
        let mean_n = |k: usize| {
            if !contact(k) {
                return 0.0;
            }
            let ramp = ((k - 1000).min(3000 - k) as f64 / 200.0).min(1.0);
            100.0 * ramp
        };
        let ripple_n = |k: usize| {
            let t_s = k as f64 * TICK_S;
            if contact(k) {
                35.0 * (2.0 * std::f64::consts::PI * 40.0 * t_s).sin()
            } else {
                0.0
            }
        };
        let c = contact_figures(
            "synthetic",
            traced(
                |k| mean_n(k) + ripple_n(k),
                |k| if contact(k) { 0.01 } else { 0.0 },
            ),
        );
        // A sine of amplitude 1 N has RMS 1/√2; the 51 ms average leaves a few % of it.
        let want = 1.0 / 2f64.sqrt();
        assert!(
            (c.oscillation_rms_n - want).abs() < 0.05,
            "{}",
            c.oscillation_rms_n
        );
        assert!(
            c.oscillation_max_n > 0.9 && c.oscillation_max_n < 1.15,
            "{}",
            c.oscillation_max_n
        );
        // ∫ F v dt at 0.01 m/s: the ripple's whole periods cancel, the mean's ramps give
        // 100 N × (2 s − 0.2 s).
        assert!(
            (c.contact_energy_j - 1.8).abs() < 0.01,
            "{}",
            c.contact_energy_j
        );
        assert!((c.contact_rms_m - 1e-3).abs() < 1e-12);
        assert_eq!(c.hand_limited_s, 0.0);
        assert!(
            (c.max_hand_n - 135.0 / 35.0).abs() < 0.01,
            "{}",
            c.max_hand_n
        );

        // 300 N from 3.5 s on: 8.6 N, held at the hand's 7 N for 0.5 s.
        let c = contact_figures(
            "limit",
            traced(|k| if k >= 3500 { 300.0 } else { 0.0 }, |_| 0.0),
        );
        assert!(
            (c.hand_limited_s - 0.5).abs() < 1e-9,
            "{}",
            c.hand_limited_s
        );
        assert_eq!(c.max_hand_n, HAND_LIMIT_N);
        assert_eq!(c.contact_energy_j, 0.0);
    }

    /// Every candidate is recorded with how it fared: rejected (non-finite), cut short
    /// (above a finite cut-off) or accepted.
    #[test]
    fn the_recording_cost_sorts_every_candidate() {
        let mut inner = FnCost::new(3, |x: &[f64]| if x[0] > 1.0 { f64::INFINITY } else { x[1] });
        let mut rec = Recording {
            inner: &mut inner,
            points: Vec::new(),
        };
        let xs = vec![
            vec![0.5, 2.0, 0.0],
            vec![2.0, 0.0, 0.0],
            vec![0.1, 0.3, 0.0],
        ];
        let mut out = vec![0.0; 3];
        rec.evaluate_batch(&xs, &[1.0, f64::INFINITY, f64::INFINITY], &mut out);
        let kinds: Vec<PointKind> = rec.points.iter().map(|p| p.kind).collect();
        assert_eq!(
            kinds,
            [
                PointKind::CutShort,
                PointKind::Rejected,
                PointKind::Accepted
            ]
        );
        assert_eq!(rec.points[2].k, [0.1, 0.3, 0.0]);
    }
}
