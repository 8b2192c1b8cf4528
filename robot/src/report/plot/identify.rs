//! The identification's figures: chain traces, the most correlated pairs' joint draws, and
//! posterior-predictive bands against the measured x, p1 and p2 of each experiment.

use std::path::{Path, PathBuf};

use super::draw::{Kind, Panel, Series, render, render_grid};
use super::{C_BAD, C_GREY, C_OTHER, C_REAL, C_REF, C_SHADOW};
use crate::identify::ExperimentData;
use crate::identify::predictive::Band;
use crate::identify::run::Identification;
use crate::report::ReportError;

const CHAIN_COLOURS: [plotters::style::RGBColor; 4] = [C_REAL, C_SHADOW, C_OTHER, C_BAD];

/// At most `n` evenly spaced points of `v`, as (index, value).
fn thin(v: &[f64], n: usize) -> Vec<(f64, f64)> {
    let step = v.len().div_ceil(n.max(1)).max(1);
    v.iter()
        .enumerate()
        .step_by(step)
        .map(|(i, y)| (i as f64, *y))
        .collect()
}

/// traces.png: per parameter, every chain's ln(value / MAP) in percent after burn-in (up to
/// four chains drawn; the ensemble's first four walkers).
pub fn traces(id: &Identification, path: &Path) -> Result<(), ReportError> {
    let mut panels = Vec::new();
    for (j, p) in id.params.iter().enumerate() {
        let mut series = Vec::new();
        let map_ln = p.map.ln();
        for (c, tr) in id
            .chains
            .parameter_traces(j)
            .unwrap_or_default()
            .iter()
            .take(4)
            .enumerate()
        {
            let pct: Vec<f64> = tr.iter().map(|t| 100.0 * (t - map_ln)).collect();
            series.push(Series::new(
                format!("chain {c}"),
                CHAIN_COLOURS[c % CHAIN_COLOURS.len()],
                Kind::Line,
                thin(&pct, 1500),
            ));
        }
        panels.push(Panel {
            title: format!("{} (R-hat {:.3}, ESS {:.0})", p.key, p.rhat, p.ess_bulk),
            x_label: "iteration after burn-in".into(),
            y_label: "% from identified".into(),
            series,
            ..Panel::default()
        });
    }
    render_grid(path, &panels, 4, 700, 360)
}

/// pairs.png: the joint draws of the (up to) nine most correlated pairs, in percent from the
/// identified point.
pub fn pairs(id: &Identification, path: &Path) -> Result<(), ReportError> {
    let mut ranked: Vec<(usize, usize, f64)> = Vec::new();
    let d = id.params.len();
    for i in 0..d {
        for j in i + 1..d {
            ranked.push((i, j, id.correlation[(i, j)]));
        }
    }
    ranked.sort_by(|a, b| b.2.abs().total_cmp(&a.2.abs()));
    let mut panels = Vec::new();
    for &(i, j, r) in ranked.iter().take(9) {
        let (ti, tj) = (
            id.draws.parameter_traces(i).unwrap_or_default(),
            id.draws.parameter_traces(j).unwrap_or_default(),
        );
        let (mi, mj) = (id.params[i].map.ln(), id.params[j].map.ln());
        let pts: Vec<(f64, f64)> = ti
            .iter()
            .flatten()
            .zip(tj.iter().flatten())
            .map(|(a, b)| (100.0 * (a - mi), 100.0 * (b - mj)))
            .collect();
        let step = pts.len().div_ceil(3000).max(1);
        panels.push(Panel {
            title: format!("ρ = {r:+.3}"),
            x_label: format!("{} [% from identified]", id.params[i].key),
            y_label: format!("{} [%]", id.params[j].key),
            series: vec![Series::new(
                "draws",
                C_REAL,
                Kind::Dots,
                pts.into_iter().step_by(step).collect(),
            )],
            ..Panel::default()
        });
    }
    render_grid(path, &panels, 3, 640, 520)
}

/// `predictive_<experiment>.png`: x, p1 and p2 measured, the 95 % posterior-predictive band,
/// the identified and the nominal prediction.
pub fn predictive(
    band: &Band,
    d: &ExperimentData,
    held_out: bool,
    dir: &Path,
) -> Result<PathBuf, ReportError> {
    let path = dir.join(format!("predictive_{}.png", band.experiment));
    let t = &d.t_s;
    let pts = |v: &[f64], scale: f64| -> Vec<(f64, f64)> {
        t.iter().zip(v).map(|(a, b)| (*a, b * scale)).collect()
    };
    let mut panels = Vec::new();
    for (c, (name, unit, scale, meas)) in [
        ("x", "mm", 1e3, &d.x_m),
        ("p1", "MPa", 1e-6, &d.p1_pa),
        ("p2", "MPa", 1e-6, &d.p2_pa),
    ]
    .into_iter()
    .enumerate()
    {
        let ident = match c {
            0 => &band.identified.x_m,
            1 => &band.identified.p1_pa,
            _ => &band.identified.p2_pa,
        };
        let nom = match c {
            0 => &band.nominal.x_m,
            1 => &band.nominal.p1_pa,
            _ => &band.nominal.p2_pa,
        };
        panels.push(Panel {
            title: format!(
                "{}{}: {name}",
                band.experiment,
                if held_out { " (held out)" } else { "" }
            ),
            x_label: "t [s]".into(),
            y_label: format!("{name} [{unit}]"),
            series: vec![
                Series::new("measured", C_GREY, Kind::Line, pts(meas, scale)),
                Series::new("nominal model", C_BAD, Kind::Line, pts(nom, scale)),
                Series::new("95 % band", C_SHADOW, Kind::Line, pts(&band.lo[c], scale)),
                Series::new("", C_SHADOW, Kind::Line, pts(&band.hi[c], scale)),
                Series::new("identified model", C_REF, Kind::Line, pts(ident, scale)),
            ],
            ..Panel::default()
        });
    }
    render(&path, &panels)?;
    Ok(path)
}
