//! The model replayed open loop over an experiment: the recorded valve command, supply
//! pressure and load drive it from the measured initial state, and its outputs are compared
//! with the measured ones sample by sample.

use super::data::ExperimentData;
use crate::hydraulics::{FreeSpace, HydraulicModel, HydraulicParams, HydraulicState, Inputs};

/// The measured channels the likelihood compares, in this order.
pub const CHANNELS: [&str; 4] = ["x_m", "p1_pa", "p2_pa", "us_v"];

/// Number of measured channels.
pub const N_CHANNELS: usize = CHANNELS.len();

/// The model's prediction of every measured channel, one entry per sample.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Prediction {
    /// Position \[m\].
    pub x_m: Vec<f64>,
    /// Chamber 1 pressure \[Pa\].
    pub p1_pa: Vec<f64>,
    /// Chamber 2 pressure \[Pa\].
    pub p2_pa: Vec<f64>,
    /// Spool signal \[V\].
    pub us_v: Vec<f64>,
}

/// The state the replay starts from: position, pressures and spool as measured at the first
/// sample, at rest (velocity, spool rate and bristle deflection 0: every experiment starts
/// standing still).
pub fn initial_state(d: &ExperimentData) -> HydraulicState {
    HydraulicState::new(
        d.us_v.first().copied().unwrap_or(0.0),
        0.0,
        d.x_m.first().copied().unwrap_or(0.0),
        0.0,
        d.p1_pa.first().copied().unwrap_or(0.0),
        d.p2_pa.first().copied().unwrap_or(0.0),
        0.0,
    )
}

/// The model for `params` with the experiment's tank pressure.
pub fn model_for(params: &HydraulicParams, d: &ExperimentData, substeps: u32) -> HydraulicModel {
    let mut p = params.clone();
    if let Some(&pt) = d.pt_pa.first() {
        p.supply.pt_pa = pt;
    }
    p.integrator.substeps = substeps.max(1);
    HydraulicModel::new(p)
}

/// Replays `d` through `model`, calling `visit(k, state)` with the predicted state at every
/// sample k (before the command of sample k is applied). Stops early, returning `false`, if
/// the state stops being finite.
pub fn replay(
    model: &HydraulicModel,
    d: &ExperimentData,
    mut visit: impl FnMut(usize, &HydraulicState),
) -> bool {
    let mut s = initial_state(d);
    for k in 0..d.len() {
        visit(k, &s);
        let inp = Inputs {
            u_v: d.u_v[k],
            ps_pa: d.ps_pa[k],
            load_mass_kg: d.load_kg[k],
        };
        model.advance(&mut s, &inp, &FreeSpace, d.dt_s);
        if !s.is_finite() {
            return false;
        }
    }
    true
}

/// The sums of squared residuals per channel ([`CHANNELS`] order), or `None` when the model
/// went non-finite.
pub fn sums_of_squares(model: &HydraulicModel, d: &ExperimentData) -> Option<[f64; N_CHANNELS]> {
    let mut ss = [0.0; N_CHANNELS];
    let ok = replay(model, d, |k, s| {
        let r = [
            s.x_m() - d.x_m[k],
            s.p1_pa() - d.p1_pa[k],
            s.p2_pa() - d.p2_pa[k],
            s.us_v() - d.us_v[k],
        ];
        for (a, r) in ss.iter_mut().zip(r) {
            *a += r * r;
        }
    });
    (ok && ss.iter().all(|v| v.is_finite())).then_some(ss)
}

/// The whole predicted trajectory (for plots and prediction errors); non-finite samples after
/// a blow-up are NaN.
pub fn predict(model: &HydraulicModel, d: &ExperimentData) -> Prediction {
    let n = d.len();
    let mut p = Prediction {
        x_m: vec![f64::NAN; n],
        p1_pa: vec![f64::NAN; n],
        p2_pa: vec![f64::NAN; n],
        us_v: vec![f64::NAN; n],
    };
    replay(model, d, |k, s| {
        p.x_m[k] = s.x_m();
        p.p1_pa[k] = s.p1_pa();
        p.p2_pa[k] = s.p2_pa();
        p.us_v[k] = s.us_v();
    });
    p
}

/// Root-mean-square prediction error per channel ([`CHANNELS`] order); infinite when the
/// model went non-finite.
pub fn rms_errors(model: &HydraulicModel, d: &ExperimentData) -> [f64; N_CHANNELS] {
    match sums_of_squares(model, d) {
        Some(ss) => ss.map(|v| (v / d.len().max(1) as f64).sqrt()),
        None => [f64::INFINITY; N_CHANNELS],
    }
}

/// The residual series of one channel (for its autocorrelation).
pub fn residuals(model: &HydraulicModel, d: &ExperimentData, channel: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(d.len());
    replay(model, d, |k, s| {
        let r = match channel {
            0 => s.x_m() - d.x_m[k],
            1 => s.p1_pa() - d.p1_pa[k],
            2 => s.p2_pa() - d.p2_pa[k],
            _ => s.us_v() - d.us_v[k],
        };
        out.push(r);
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::identify::experiment::{self, EXPERIMENTS, ExperimentSettings};
    use crate::plant::{RigConfig, SensorParams};

    #[test]
    fn the_true_model_replays_an_ideal_rig_exactly_and_the_nominal_does_not() {
        let nominal = HydraulicParams::default();
        let settings = ExperimentSettings::default();
        let mut rig_cfg: RigConfig = teleop_common::config::parse_toml(
            "[relative]\n\"valve.cs_m3_per_s_v_sqrt_pa\" = 0.2\n\"cylinder.mass_kg\" = 0.3\n",
            "rig",
        )
        .unwrap();
        rig_cfg.sensors = SensorParams::ideal();
        let spec = &EXPERIMENTS[0];
        let mut rig = experiment::emulated_rig(spec, &settings, &nominal, &rig_cfg, 1);
        let truth = rig.model().params().clone();
        let d = experiment::run(spec, &settings, &mut rig, nominal.supply.pt_pa, 1).unwrap();
        let exact = rms_errors(&model_for(&truth, &d, 10), &d);
        let off = rms_errors(&model_for(&nominal, &d, 10), &d);
        assert!(exact[0] < 1e-9, "{exact:?}");
        assert!(exact[1] < 1e-3, "{exact:?}");
        assert!(off[0] > 1e-3, "{off:?}");
        assert!(off[1] > 1e4, "{off:?}");
    }
}
