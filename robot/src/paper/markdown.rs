//! `paper.md`: the side-by-side table first, then one section per experiment with its
//! figure and table.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::runs::{
    ContactRun, HAND_LIMIT_N, PaperResults, PointKind, SearchRun, TunedRun, ValidityRun,
};
use crate::tuning::improvement::{Recovery, Verdict};
use crate::tuning::margin::Margins;

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn image(out: &mut String, files: &[PathBuf], stem: &str, alt: &str) {
    if let Some(f) = files.iter().find(|f| file_name(f).starts_with(stem)) {
        let _ = writeln!(out, "\n![{alt}]({})\n", file_name(f));
    }
}

fn e3(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.3e}")
    } else {
        "—".into()
    }
}

/// The recovery after the last disturbance that is not the start of motion (the drop, the
/// fixed load), or the first.
fn main_recovery(r: &[Recovery]) -> Option<&Recovery> {
    r.iter().rev().find(|x| x.at_s > 0.0).or(r.first())
}

fn recovery_text(r: Option<&Recovery>) -> String {
    r.map_or("—".into(), |r| match r.verdict {
        Verdict::Settled => r.time_text(),
        Verdict::NotSettled => "not settled".into(),
        Verdict::TooShort => "too short to settle".into(),
    })
}

fn settled_ratio(run: &TunedRun) -> Option<f64> {
    let a = main_recovery(&run.recoveries)?.settled_ise_m2s?;
    let b = main_recovery(&run.baseline_recoveries)?.settled_ise_m2s?;
    Some(a / b)
}

/// Speed and safety, BF-PSO against PSO, said plainly either way.
fn search_verdict(pso: &SearchRun, bf: &SearchRun) -> String {
    if !pso.best_ise_m2s.is_finite() && !bf.best_ise_m2s.is_finite() {
        return "not comparable: neither found a candidate the filtration passes in this box"
            .to_owned();
    }
    let speed = match (pso.evals_to_1pct, bf.evals_to_1pct) {
        (Some(p), Some(b)) if b < p => format!("agrees on speed ({b} against {p} evaluations)"),
        (Some(p), Some(b)) => format!("differs on speed ({b} against {p} evaluations)"),
        _ => "speed not comparable".to_owned(),
    };
    // Safety per candidate proposed: the two stop after different numbers of evaluations.
    let share = |s: &SearchRun| {
        let n = s.points.len().max(1);
        (
            s.count(PointKind::Rejected),
            n,
            s.count(PointKind::Rejected) as f64 / n as f64,
        )
    };
    let ((rp, np, fp), (rb, nb, fb)) = (share(pso), share(bf));
    let said = format!(
        "BF-PSO proposed {rb} unsafe candidates of {nb} ({:.0} %) against PSO's {rp} of {np} ({:.0} %)",
        100.0 * fb,
        100.0 * fp
    );
    let safety = if fb < fp {
        format!("agrees on safety: {said}")
    } else {
        format!(
            "differs on safety: {said}, so the paper's safety claim does not hold on this window"
        )
    };
    format!("{speed}; {safety}; the filtration stops every unsafe candidate before a loop sees it")
}

fn search_line(s: &SearchRun) -> String {
    format!(
        "{}: best ISE {} after {} evaluations ({} to within 1 % of it), {} rejected",
        s.algo.name(),
        e3(s.best_ise_m2s),
        s.evaluations,
        s.evals_to_1pct.map_or("—".into(), |n| n.to_string()),
        s.count(PointKind::Rejected)
    )
}

/// The markdown report.
pub fn render(r: &PaperResults, files: &[PathBuf]) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "# The paper's experiments on the emulated rig\n\n\
         Written by `teleop-robot paper` in {:.0} s of wall time. Every run is seeded and in \
         simulated time; the rig is the emulated one (its true parameters differ from the \
         nominal ones), the shadow runs the {} parameters.\n",
        r.wall_s,
        if r.identified {
            "identified"
        } else {
            "nominal"
        }
    );
    summary(&mut o, r);
    validity(&mut o, r, files);
    search(&mut o, r, files);
    table3(&mut o, r);
    tuned_section(
        &mut o,
        "Pressure drop (paper 5.2, Figs. 13–14)",
        &r.pressure,
        files,
        "fig13",
    );
    tuned_section(
        &mut o,
        "Mass disturbance (paper 5.3, Fig. 15)",
        &r.mass,
        files,
        "fig15",
    );
    contact(&mut o, r, files);
    o
}

/// The side-by-side table: each result, the paper's figure, ours, and why they differ.
fn summary(o: &mut String, r: &PaperResults) {
    summary_validity_and_search(o, r);
    summary_table3(o, r);
    summary_disturbances(o, r);
    summary_contact(o, r);
}

/// The side-by-side table's head and its simulator-validity and search-behaviour rows.
fn summary_validity_and_search(o: &mut String, r: &PaperResults) {
    let _ = writeln!(
        o,
        "## Side by side\n\n| Result | Paper | Ours | Where they differ, and why |\n|---|---|---|---|"
    );
    let worst = |f: &dyn Fn(&ValidityRun) -> f64| r.validity.iter().map(f).fold(0.0, f64::max);
    let nominal_x = worst(&|v| v.nominal_rms[0]);
    let id_x = r
        .validity
        .iter()
        .filter_map(|v| v.identified_rms.map(|x| x[0]))
        .fold(None, |a: Option<f64>, x| Some(a.map_or(x, |a| a.max(x))));
    let _ = writeln!(
        o,
        "| Simulator validity (Fig. 9) | model and rig overlay in three experiments (no figure given) | worst open-loop position RMS over {} experiments: nominal {:.2} mm{} | our rig's true parameters are offset from the nominal ones on purpose; the paper identified its simulator first |",
        r.validity.len(),
        nominal_x * 1e3,
        id_x.map_or(String::new(), |x| format!(", identified {:.3} mm", x * 1e3))
    );
    let (pso, bf) = (&r.search[0], &r.search[1]);
    let _ = writeln!(
        o,
        "| Search behaviour (Figs. 10–12) | PSO searches widely and meets bad combinations; BF-PSO converges faster and avoids them | rejected candidates PSO {} of {} vs BF-PSO {} of {}; evaluations to within 1 % of the final best: PSO {} vs BF-PSO {} | {} |",
        pso.count(PointKind::Rejected),
        pso.points.len(),
        bf.count(PointKind::Rejected),
        bf.points.len(),
        pso.evals_to_1pct.map_or("—".into(), |n| n.to_string()),
        bf.evals_to_1pct.map_or("—".into(), |n| n.to_string()),
        search_verdict(pso, bf)
    );
}

/// The rows of Table 3: the gain sets applied, and the paper's rows on our rig.
fn summary_table3(o: &mut String, r: &PaperResults) {
    let a_to_last = r
        .pressure
        .after_switches()
        .last()
        .and_then(|s| Some(s.gains_a_ise_m2s? / s.ise_m2s?))
        .map_or("—".into(), |v| format!("{v:.2}×"));
    let _ = writeln!(
        o,
        "| Table 3, gain sets applied | 7 sets A→G, cost 0.02079 → 0.00882 (2.36×) | {} set(s) switched in the pressure-drop run; real ISE of gains A / of the last set, on the same window after its switch: {} | our switch takes a set only when it beats the loop's own gains by 5 % on the same window, and the margin at rest (Ms ≤ 2) bounds the search, so its first sets already lie near that bound and it applies fewer |",
        r.pressure.switch_count(),
        a_to_last
    );
    let falls = r
        .rows
        .windows(2)
        .all(|w| w[1].median_ise_m2s <= w[0].median_ise_m2s);
    let rises: Vec<String> = r
        .rows
        .windows(2)
        .filter(|w| w[1].median_ise_m2s > w[0].median_ise_m2s)
        .map(|w| format!("{}→{}", w[0].label, w[1].label))
        .collect();
    let _ = writeln!(
        o,
        "| Table 3, rows A–G on our rig | cost falls from A to G, G/A = 0.424 | G/A = {:.3}; {} | the rows were found on the paper's rig; ours is another plant, so only the trend can carry over. On our model {} of the 7 rows are unstable at rest (they ring when the operator stops; the tuner's margin rejects them) |",
        r.rows[6].median_ise_m2s / r.rows[0].median_ise_m2s,
        if falls {
            "falls at every row".to_owned()
        } else {
            format!("rises at {}", rises.join(", "))
        },
        r.rows
            .iter()
            .filter(|w| w.at_rest.is_some_and(|m| !m.stable))
            .count()
    );
}

/// The pressure-drop and mass-disturbance rows.
fn summary_disturbances(o: &mut String, r: &PaperResults) {
    let _ = writeln!(
        o,
        "| Pressure drop (5.2) | \"converged almost immediately\" | time to improvement after the drop {}; settled ISE tuned / gains A {} | measured per 2 s window, so the finest figure is one window |",
        recovery_text(main_recovery(&r.pressure.recoveries)),
        settled_ratio(&r.pressure).map_or("—".into(), |v| format!("{v:.3}"))
    );
    let _ = writeln!(
        o,
        "| Mass disturbance (5.3) | adapts in almost 10 s after the mass is fixed | {} after the load is fixed; settled ISE tuned / gains A {} | our load change is a step of a known mass; the paper's was a person stepping on |",
        recovery_text(main_recovery(&r.mass.recoveries)),
        settled_ratio(&r.mass).map_or("—".into(), |v| format!("{v:.3}"))
    );
}

/// The contact rows, offline and live, and the note on what ran where.
fn summary_contact(o: &mut String, r: &PaperResults) {
    for c in &r.contact {
        let _ = writeln!(
            o,
            "| {} with the tuner on (5.4{}) | slider follows the operator, stable, hysteresis in the force–position curve, force in the hand ÷ 35 ≤ 7 N | largest force {:.0} N, in the hand {:.2} N; oscillation in the hand {:.3} N RMS; {} switches, {} rollbacks; the contact absorbed {:.3} J | {} |",
            c.scenario,
            if c.scenario.ends_with("fast") {
                ".1"
            } else {
                ""
            },
            c.max_force_n,
            c.max_hand_n,
            c.oscillation_rms_n,
            c.switches,
            c.rollbacks,
            c.contact_energy_j,
            if c.max_hand_n >= HAND_LIMIT_N {
                "the hand force reached the 7 N limit"
            } else {
                "the hand force stayed under the 7 N limit"
            }
        );
    }
    for l in &r.live {
        let op = &l.operator;
        let _ = writeln!(
            o,
            "| {} live, both stations over Zenoh | the operator feels the contact, stable | largest force in the hand {:.2} N; passivity observer's energy at the end {}; its controller damped {} ticks; tracking RMS {} | {} |",
            l.dir
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
            op.max_force_n,
            op.passivity_energy_j
                .map_or("—".into(), |e| format!("{e:.4} J")),
            op.passivity_active_ticks,
            op.tracking
                .rms_m
                .map_or("—".into(), |m| format!("{:.2} mm", m * 1e3)),
            match (op.passivity_energy_j, op.passivity_active_ticks) {
                (Some(e), _) if e >= 0.0 => "the port stayed passive (energy ≥ 0)",
                (Some(_), 0) => {
                    "the port gave back a little more than it took, within the margin the passivity controller tolerates (energy-bounded, stable): it never damped"
                }
                (Some(_), _) => {
                    "the port gave back more than its tolerated margin: the passivity controller dissipated the excess"
                }
                (None, _) => "no passivity figure in the summary",
            }
        );
    }
    if r.live.is_empty() {
        let _ = writeln!(
            o,
            "\nNot run here: the operator's passivity observer runs at the operator station; `deploy/paper.sh` runs the contact live through both stations (`deploy/demo.sh --intent contact-slow`) and passes it with `--live DIR`. This report computes the robot side of the contact offline.\n"
        );
    } else {
        o.push('\n');
    }
}

fn validity(o: &mut String, r: &PaperResults, files: &[PathBuf]) {
    let _ = writeln!(
        o,
        "## Simulator validity (paper Fig. 9)\n\nThe identification experiments on the rig, the model replayed open loop from the first sample against what the rig's sensors measured.\n\n| Experiment | Held out | x RMS nominal [mm] | p1 RMS nominal [MPa] | p2 RMS nominal [MPa] | x RMS identified [mm] | p1, p2 RMS identified [MPa] |\n|---|---|---|---|---|---|---|"
    );
    for v in &r.validity {
        let id = v.identified_rms;
        let _ = writeln!(
            o,
            "| {} ({}) | {} | {:.3} | {:.4} | {:.4} | {} | {} |",
            v.name,
            v.description,
            if v.held_out { "yes" } else { "no" },
            v.nominal_rms[0] * 1e3,
            v.nominal_rms[1] * 1e-6,
            v.nominal_rms[2] * 1e-6,
            id.map_or("—".into(), |x| format!("{:.4}", x[0] * 1e3)),
            id.map_or("—".into(), |x| format!(
                "{:.4}, {:.4}",
                x[1] * 1e-6,
                x[2] * 1e-6
            )),
        );
    }
    for v in &r.validity {
        image(
            o,
            files,
            &format!("fig9-validity-{}", v.name),
            &format!("validity: {}", v.name),
        );
    }
}

fn search(o: &mut String, r: &PaperResults, files: &[PathBuf]) {
    let (sc, a, b) = &r.search_window;
    let _ = writeln!(
        o,
        "## Search behaviour (paper Figs. 10–12)\n\nPSO and BF-PSO on the shadow's window [{a}, {b}] s of the {sc} scenario, in the tuner's box K1 ∈ [{}, {}], K2 ∈ [{}, {}], K3 ∈ [{}, {}], each with its own stopping rule. The filtration rejects the gains whose loop at rest is unstable or has a sensitivity peak above its bound (most of this box) before they are run, and those that overshoot or diverge after.\n\n| Optimiser | Evaluations | Rejected | Cut short | Best K1, K2, K3 | Best ISE [m²·s] | To within 1 % | Wall [s] |\n|---|---|---|---|---|---|---|---|",
        r.bounds.0[0], r.bounds.1[0], r.bounds.0[1], r.bounds.1[1], r.bounds.0[2], r.bounds.1[2]
    );
    for s in &r.search {
        let best = if s.best_ise_m2s.is_finite() {
            format!("{:.1}, {:.3}, {:.3}", s.best[0], s.best[1], s.best[2])
        } else {
            "none passed".to_owned()
        };
        let _ = writeln!(
            o,
            "| {} | {} | {} | {} | {} | {} | {} | {:.2} |",
            s.algo.name(),
            s.evaluations,
            s.count(PointKind::Rejected),
            s.count(PointKind::CutShort),
            best,
            e3(s.best_ise_m2s),
            s.evals_to_1pct.map_or("—".into(), |n| n.to_string()),
            s.wall_s
        );
    }
    let _ = writeln!(
        o,
        "\n{}\n\n{}",
        search_line(&r.search[0]),
        search_line(&r.search[1])
    );
    image(o, files, "fig10-11", "candidates in gain space");
    image(o, files, "fig12", "convergence");
}

fn table3(o: &mut String, r: &PaperResults) {
    let _ = writeln!(
        o,
        "## Table 3\n\n### The gain sets the switch applied (pressure-drop run)\n\nEach set's real ISE on the first whole window after its switch, and gains A's on the same stretch of the same scenario (the run with gains A throughout).\n\n| At [s] | K1 | K2 | K3 | Real ISE of the next whole window [m²·s] | Gains A on it [m²·s] | A / set |\n|---|---|---|---|---|---|---|"
    );
    for s in r.pressure.after_switches() {
        let _ = writeln!(
            o,
            "| {} | {:.3} | {:.3} | {:.3} | {} | {} | {} |",
            if s.t_s > 0.0 {
                format!("{:.1}", s.t_s)
            } else {
                "0 (gains A)".to_owned()
            },
            s.gains.k1,
            s.gains.k2,
            s.gains.k3,
            s.ise_m2s.map_or("—".into(), e3),
            s.gains_a_ise_m2s.map_or("—".into(), e3),
            s.ise_m2s
                .zip(s.gains_a_ise_m2s)
                .map_or("—".into(), |(b, a)| format!("{:.2}", a / b))
        );
    }
    let _ = writeln!(
        o,
        "\n### The paper's rows on our rig ({} scenario, each row held fixed, median real ISE per 2 s window over the second half; at rest: the row's loop on the shadow's model linearised at rest at mid-stroke, its sensitivity peak Ms, or unstable)\n\n| Row | K1 | K2 | K3 | Paper cost | Paper / A | Ours [m²·s] | Ours / A | At rest |\n|---|---|---|---|---|---|---|---|---|",
        r.rows_scenario
    );
    let (pa, oa) = (r.rows[0].paper_cost, r.rows[0].median_ise_m2s);
    for row in &r.rows {
        let _ = writeln!(
            o,
            "| {} | {:.3} | {:.3} | {:.3} | {:.5} | {:.3} | {} | {:.3} | {} |",
            row.label,
            row.gains.k1,
            row.gains.k2,
            row.gains.k3,
            row.paper_cost,
            row.paper_cost / pa,
            e3(row.median_ise_m2s),
            row.median_ise_m2s / oa,
            rest_text(row.at_rest)
        );
    }
}

/// A loop at rest in a table cell: its sensitivity peak, or that it is unstable.
fn rest_text(m: Option<Margins>) -> String {
    match m {
        Some(m) if m.stable => format!("Ms {:.2}", m.peak_sensitivity),
        Some(m) => format!("unstable (spectral radius {:.4})", m.spectral_radius),
        None => "—".into(),
    }
}

fn tuned_section(o: &mut String, title: &str, run: &TunedRun, files: &[PathBuf], stem: &str) {
    let _ = writeln!(
        o,
        "\n## {title}\n\n`tune --scenario {}` against gains A throughout, same rig and seed ({:.1} s of wall time for both). Time to improvement: from the disturbance until the real ISE per window stays within ±20 % of its settled value.\n\n| Disturbance (at) | Tuned | Settled ISE [m²·s] | Gains A | Settled ISE [m²·s] |\n|---|---|---|---|---|",
        run.scenario, run.wall_s
    );
    for (i, rec) in run.recoveries.iter().enumerate() {
        let base = run.baseline_recoveries.get(i);
        let _ = writeln!(
            o,
            "| {} ({:.1} s) | {} | {} | {} | {} |",
            rec.what,
            rec.at_s,
            recovery_text(Some(rec)),
            rec.settled_ise_m2s.map_or("—".into(), e3),
            recovery_text(base),
            base.and_then(|b| b.settled_ise_m2s).map_or("—".into(), e3)
        );
    }
    let _ = writeln!(
        o,
        "\nSwitches: {}; rollbacks: {}.",
        run.switch_count(),
        run.tuned
            .ledger
            .iter()
            .filter(|e| e.outcome == teleop_common::msg::SwitchOutcome::RolledBack)
            .count()
    );
    image(o, files, stem, title);
}

fn contact(o: &mut String, r: &PaperResults, files: &[PathBuf]) {
    let _ = writeln!(
        o,
        "\n## Contact with the tuner on (paper 5.4, 5.4.1, Figs. 21–22)\n\nThe slider squeezes the test ball and lets go, slowly (about 5 cm in 10 s) and fast (about 10 cm in 1 s), with the intelligent controller switching gains throughout. The force in the hand is the operator station's rendering: the force sensor's reading ÷ 35, at most 7 N. In contact: force above 5 N. Oscillation: the hand force's RMS about its own 50 ms moving average while in contact.\n\n| Run | Largest force [N] | In the hand [N] | At the 7 N limit [s] | Oscillation RMS / max [N] | Tracking RMS in contact [mm] | Energy into the ball [J] | Switches | Rollbacks |\n|---|---|---|---|---|---|---|---|---|"
    );
    for c in &r.contact {
        contact_row(o, c);
    }
    for c in &r.contact {
        image(o, files, &format!("fig21-22-{}", c.scenario), &c.scenario);
    }
}

fn contact_row(o: &mut String, c: &ContactRun) {
    let _ = writeln!(
        o,
        "| {} | {:.1} | {:.3} | {:.3} | {:.4} / {:.4} | {:.3} | {:.4} | {} | {} |",
        c.scenario,
        c.max_force_n,
        c.max_hand_n,
        c.hand_limited_s,
        c.oscillation_rms_n,
        c.oscillation_max_n,
        c.contact_rms_m * 1e3,
        c.contact_energy_j,
        c.switches,
        c.rollbacks
    );
}
