//! The model replayed open loop over an experiment: the recorded valve command (through the
//! model's command path, see [`valve_input`]), supply pressure (smoothed, see
//! [`supply_input`]) and load drive it from the measured initial state, and its outputs are
//! compared with the measured ones sample by sample.

use super::Replayed;
use super::data::ExperimentData;
use crate::hydraulics::batch::{self, BatchInputs, BatchModel, BatchState, LANES, VectorKernel};
use crate::hydraulics::{
    CommandPath, FreeSpace, HydraulicModel, HydraulicParams, HydraulicState, Inputs,
};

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

/// The state the replay starts from: the data's own [`ExperimentData::initial_state`] when it
/// has one (a window cut from operation). Otherwise every experiment starts standing still: velocity and
/// spool rate 0; position, pressures and spool each the value at the first sample of a
/// straight line fitted over the experiment's opening rest (`rest_s` in its header; the first
/// sample alone when it has none), since with σ0 as small as the plant's a 20 kPa error in the
/// initial pressures moves the piston by micrometres, and the pressures still creep during the
/// rest (a mean would lag them). The bristle deflection, which no sensor sees, is the one that
/// holds the piston still: at rest the friction σ0·z carries the net pressure force, so
/// z = (p1·A1 − p2·A2)/σ0 under `model`'s parameters.
///
/// An experiment whose header says `start = rest` began standing at rest in the balance of
/// its supply, as `teleop-robot experiment` starts its rigs: the replay starts from the
/// model's [`HydraulicModel::rest_state_at_supply`] at the first position and the supply
/// input's first value, so the first samples' sensor noise does not enter the start.
pub fn initial_state(model: &HydraulicModel, d: &ExperimentData) -> HydraulicState {
    if let Some(s) = d.initial_state {
        return HydraulicState(s.into());
    }
    if starts_at_rest(d) {
        let x0 = line_start(&d.x_m, rest_samples(d));
        let ps0 = supply_input(d)
            .first()
            .copied()
            .unwrap_or(model.params().supply.ps_pa);
        return model.rest_state_at_supply(x0, ps0);
    }
    let n = rest_samples(d);
    let mean = |v: &[f64]| line_start(v, n);
    let (p1, p2) = (mean(&d.p1_pa), mean(&d.p2_pa));
    let c = &model.params().cylinder;
    let sigma0 = model.params().friction.sigma0_n_per_m;
    let z = if model.friction().enabled() && sigma0 > 0.0 {
        (p1 * c.a1_m2 - p2 * c.a2_m2) / sigma0
    } else {
        0.0
    };
    HydraulicState::new(mean(&d.us_v), 0.0, mean(&d.x_m), 0.0, p1, p2, z)
}

/// Whether `d`'s header says it started at rest in the balance of its supply (`start = rest`).
pub fn starts_at_rest(d: &ExperimentData) -> bool {
    d.meta.get("start").is_some_and(|v| v == "rest")
}

/// Whether `d`'s header says its supply was held at one setting throughout (`supply = held`).
pub fn supply_held(d: &ExperimentData) -> bool {
    d.meta.get("supply").is_some_and(|v| v == "held")
}

/// Samples of the opening rest (`rest_s` in the header), at least 1.
fn rest_samples(d: &ExperimentData) -> usize {
    let rest_s: f64 = d
        .meta
        .get("rest_s")
        .and_then(|v| v.parse().ok())
        .filter(|v: &f64| v.is_finite() && *v > 0.0)
        .unwrap_or(0.0);
    ((rest_s / d.dt_s).floor() as usize).clamp(1, d.len().max(1))
}

/// The least-squares line over the first `n` samples of `v`, evaluated at sample 0.
fn line_start(v: &[f64], n: usize) -> f64 {
    let k = n.min(v.len());
    if k == 0 {
        return 0.0;
    }
    if k < 3 {
        return v[0];
    }
    let kf = k as f64;
    let t_mean = (kf - 1.0) / 2.0;
    let y_mean = v[..k].iter().sum::<f64>() / kf;
    let (mut sty, mut stt) = (0.0, 0.0);
    for (i, y) in v[..k].iter().enumerate() {
        let dt = i as f64 - t_mean;
        sty += dt * (y - y_mean);
        stt += dt * dt;
    }
    y_mean - (sty / stt) * t_mean
}

/// Half-width of the centred moving average the supply pressure enters through \[samples\].
pub const SUPPLY_SMOOTHING_HALF_WIDTH: usize = 50;

/// The supply pressure as the model's input: the measured one smoothed by a centred moving
/// average of 2·[`SUPPLY_SMOOTHING_HALF_WIDTH`] + 1 samples (0.1 s at 1 kHz), shorter at the
/// ends. The supply is a slow input measured with noise; fed raw, its noise would drive the
/// valve flow and so enter the position as a random walk the model cannot explain (errors in
/// the variables), biasing the flow coefficient and narrowing the intervals.
///
/// An experiment whose header says `supply = held` ran at one supply setting: its supply is
/// one unknown constant, best estimated by the mean of all its readings, so the input is that
/// mean throughout (the moving average would leave a tenth of the sensor's noise, correlated
/// over 0.1 s, to drive the flows).
pub fn supply_input(d: &ExperimentData) -> Vec<f64> {
    let n = d.ps_pa.len();
    if supply_held(d) && n > 0 {
        let mean = d.ps_pa.iter().sum::<f64>() / n as f64;
        return vec![mean; n];
    }
    centred_mean(&d.ps_pa, SUPPLY_SMOOTHING_HALF_WIDTH)
}

/// The mean of `v` over `k − half ..= k + half` at each k, the window cut at the ends.
pub fn centred_mean(v: &[f64], half: usize) -> Vec<f64> {
    let n = v.len();
    let mut prefix = Vec::with_capacity(n + 1);
    prefix.push(0.0);
    let mut acc = 0.0;
    for x in v {
        acc += x;
        prefix.push(acc);
    }
    (0..n)
        .map(|k| {
            let lo = k.saturating_sub(half);
            let hi = (k + half + 1).min(n);
            (prefix[hi] - prefix[lo]) / (hi - lo) as f64
        })
        .collect()
}

/// The voltage the valve received at each sample: the recorded commands (what the controller
/// wrote) through `model`'s command path (plant file `[drive]`: D/A steps, the amplifier's
/// range, the delay, the slew), started from rest and run over the commands written before
/// the first sample ([`ExperimentData::u_before_v`]; none for a file). The path is not
/// identified: the loop's delay and the amplifier are known from the controller and the data
/// sheet.
pub fn valve_input(model: &HydraulicModel, d: &ExperimentData) -> Vec<f64> {
    let p = model.params();
    let mut path = CommandPath::new(p.drive, p.valve.u_max_v);
    for &u in &d.u_before_v {
        path.apply(u, d.dt_s);
    }
    path.apply_all(&d.u_v, d.dt_s)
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
    let mut s = initial_state(model, d);
    let ps = supply_input(d);
    let u = valve_input(model, d);
    for (k, ((u_v, ps_pa), load_mass_kg)) in u.iter().zip(&ps).zip(&d.load_kg).enumerate() {
        visit(k, &s);
        let inp = Inputs {
            u_v: *u_v,
            ps_pa: *ps_pa,
            load_mass_kg: *load_mass_kg,
        };
        model.advance(&mut s, &inp, &FreeSpace, d.dt_s);
        if !s.is_finite() {
            return false;
        }
    }
    true
}

/// The likelihood's sums of squared residuals per channel ([`CHANNELS`] order), or `None`
/// when the model went non-finite. The position's residuals enter about their mean: each
/// experiment's position offset (the transducer's zero, and the few micrometres the piston
/// moves before the noisily measured initial pressures settle) is a nuisance profiled out, so
/// that it cannot pull the parameters.
pub fn sums_of_squares(model: &HydraulicModel, d: &ExperimentData) -> Option<[f64; N_CHANNELS]> {
    let (mut ss, x_sum) = sums(model, d)?;
    ss[0] = (ss[0] - x_sum * x_sum / d.len().max(1) as f64).max(0.0);
    Some(ss)
}

/// [`sums_of_squares`] of up to [`LANES`] models over one experiment in one pass, the models
/// integrated side by side ([`crate::hydraulics::batch`]): entry i is bit-identical to
/// `sums_of_squares(&models[i], d)`. The models must share their options and substeps (every
/// `model_for` of one experiment does), and their command path (`[drive]`, never
/// identified); `None` for every entry otherwise.
pub fn sums_of_squares_lanes(models: &[HydraulicModel], d: &ExperimentData) -> Vec<Replayed> {
    let refs: Vec<&HydraulicModel> = models.iter().collect();
    let Ok(bm) = BatchModel::<LANES>::new(&refs) else {
        return vec![None; models.len()];
    };
    let drive = |m: &HydraulicModel| (m.params().drive, m.params().valve.u_max_v);
    if models.windows(2).any(|w| drive(&w[0]) != drive(&w[1])) {
        return vec![None; models.len()];
    }
    let mut start: BatchState<LANES> = [[0.0; LANES]; 7];
    for lane in 0..LANES {
        let m = &models[lane.min(models.len() - 1)];
        let s0 = initial_state(m, d);
        for (row, v) in start.iter_mut().zip(s0.0.iter()) {
            row[lane] = *v;
        }
    }
    let ps = supply_input(d);
    let u = valve_input(&models[0], d);
    let out = batch::run_vectorised(LaneReplay {
        model: &bm,
        start,
        d,
        u_v: &u,
        ps_pa: &ps,
    });
    let n = d.len().max(1) as f64;
    (0..models.len())
        .map(|i| {
            let ss = out.ss.map(|c| c[i]);
            let x_sum = out.x_sum[i];
            (out.ok[i] && ss.iter().all(|v| v.is_finite()) && x_sum.is_finite()).then(|| {
                let mut ss = ss;
                ss[0] = (ss[0] - x_sum * x_sum / n).max(0.0);
                ss
            })
        })
        .collect()
}

/// The replay of [`sums_of_squares_lanes`], compiled for the vector unit.
struct LaneReplay<'a> {
    model: &'a BatchModel<LANES>,
    start: BatchState<LANES>,
    d: &'a ExperimentData,
    u_v: &'a [f64],
    ps_pa: &'a [f64],
}

/// Per lane: the sums of squares per channel, the sum of the position residuals, and whether
/// the state stayed finite.
struct LaneSums {
    ss: [[f64; LANES]; N_CHANNELS],
    x_sum: [f64; LANES],
    ok: [bool; LANES],
}

impl VectorKernel for LaneReplay<'_> {
    type Output = LaneSums;

    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lane loops by index, as in `batch`
    fn run(self) -> LaneSums {
        use crate::hydraulics::model::ix;
        let d = self.d;
        let mut s = self.start;
        let mut out = LaneSums {
            ss: [[0.0; LANES]; N_CHANNELS],
            x_sum: [0.0; LANES],
            ok: [true; LANES],
        };
        let rows = [ix::X, ix::P1, ix::P2, ix::US];
        for (k, ((u_v, ps_pa), load_kg)) in
            self.u_v.iter().zip(self.ps_pa).zip(&d.load_kg).enumerate()
        {
            let measured = [d.x_m[k], d.p1_pa[k], d.p2_pa[k], d.us_v[k]];
            for i in 0..LANES {
                out.x_sum[i] += s[ix::X][i] - measured[0];
            }
            for c in 0..N_CHANNELS {
                for i in 0..LANES {
                    let r = s[rows[c]][i] - measured[c];
                    out.ss[c][i] += r * r;
                }
            }
            let inp = BatchInputs::<LANES>::splat(*u_v, *ps_pa, *load_kg);
            self.model.advance(&mut s, &inp, d.dt_s);
            let finite = batch::finite_lanes(&s);
            for i in 0..LANES {
                out.ok[i] &= finite[i];
            }
        }
        out
    }
}

/// The plain sums of squared residuals per channel and the sum of the position residuals, or
/// `None` when the model went non-finite.
fn sums(model: &HydraulicModel, d: &ExperimentData) -> Option<([f64; N_CHANNELS], f64)> {
    let mut ss = [0.0; N_CHANNELS];
    let mut x_sum = 0.0;
    let ok = replay(model, d, |k, s| {
        let r = [
            s.x_m() - d.x_m[k],
            s.p1_pa() - d.p1_pa[k],
            s.p2_pa() - d.p2_pa[k],
            s.us_v() - d.us_v[k],
        ];
        x_sum += r[0];
        for (a, r) in ss.iter_mut().zip(r) {
            *a += r * r;
        }
    });
    (ok && ss.iter().all(|v| v.is_finite()) && x_sum.is_finite()).then_some((ss, x_sum))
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

/// Root-mean-square prediction error per channel ([`CHANNELS`] order), the position's
/// offset included; infinite when the model went non-finite.
pub fn rms_errors(model: &HydraulicModel, d: &ExperimentData) -> [f64; N_CHANNELS] {
    match sums(model, d) {
        Some((ss, _)) => ss.map(|v| (v / d.len().max(1) as f64).sqrt()),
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

    /// The batched replay gives every lane exactly the scalar replay's sums, a diverging lane
    /// included, with fewer models than lanes.
    #[test]
    fn lanes_replay_exactly_as_the_scalar_replay() {
        let nominal = HydraulicParams::default();
        let settings = ExperimentSettings {
            duration_s: 1.5,
            ..ExperimentSettings::default()
        };
        let rig_cfg = RigConfig::default();
        let spec = &EXPERIMENTS[1];
        let mut rig = experiment::emulated_rig(spec, &settings, &nominal, &rig_cfg, 3);
        let d = experiment::run(spec, &settings, &mut rig, nominal.supply.pt_pa, 3).unwrap();
        let mut params = Vec::new();
        for f in [1.0, 1.25, 0.8] {
            let mut p = nominal.clone();
            p.cylinder.mass_kg *= f;
            p.valve.cs_m3_per_s_v_sqrt_pa /= f;
            params.push(p);
        }
        // A lane that blows up: no damping of the spool and an absurd gain.
        let mut wild = nominal.clone();
        wild.valve.zeta = -5.0;
        params.push(wild);
        for n in [3, 4] {
            let models: Vec<HydraulicModel> =
                params[..n].iter().map(|p| model_for(p, &d, 2)).collect();
            let lanes = sums_of_squares_lanes(&models, &d);
            let scalar: Vec<Replayed> = models.iter().map(|m| sums_of_squares(m, &d)).collect();
            assert_eq!(lanes, scalar);
            assert!(scalar[..3].iter().all(Option::is_some));
        }
        assert_eq!(sums_of_squares(&model_for(&params[3], &d, 2), &d), None);
    }

    /// A held supply enters as the mean of its readings; otherwise as their centred moving
    /// average.
    #[test]
    fn a_held_supply_is_its_mean() {
        let mut d = ExperimentData {
            ps_pa: vec![1.0, 2.0, 3.0, 6.0],
            ..ExperimentData::default()
        };
        assert_eq!(supply_input(&d), vec![3.0; 4]);
        d.meta.insert("supply".into(), "held".into());
        assert_eq!(supply_input(&d), vec![3.0; 4]);
        d.ps_pa = vec![0.0; 200];
        d.ps_pa[100] = 101.0;
        d.meta.remove("supply");
        let avg = supply_input(&d);
        assert_eq!(avg[100], 1.0);
        assert_eq!(avg[0], 0.0);
        d.meta.insert("supply".into(), "held".into());
        assert!(
            supply_input(&d)
                .iter()
                .all(|v| (*v - 101.0 / 200.0).abs() < 1e-12)
        );
    }

    /// With perfect sensors, an experiment that starts at rest at a held supply replays
    /// through the true model to rounding (the same integrator as the rig's); without those
    /// two header lines the start is estimated from the first samples and the replay is
    /// within a micrometre and a kilopascal; the nominal model is millimetres and megapascals
    /// off.
    #[test]
    fn the_true_model_replays_an_ideal_rig_exactly_from_rest_and_the_nominal_does_not() {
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
        assert!(starts_at_rest(&d) && supply_held(&d));
        let exact = rms_errors(&model_for(&truth, &d, 10), &d);
        assert!(exact[0] < 1e-12, "{exact:?}");
        assert!(exact[1] < 1e-3 && exact[2] < 1e-3, "{exact:?}");
        assert!(exact[3] < 1e-12, "{exact:?}");
        let mut estimated = d.clone();
        estimated.meta.remove("start");
        estimated.meta.remove("supply");
        let near = rms_errors(&model_for(&truth, &estimated, 10), &estimated);
        assert!(near[0] < 1e-6 && near[1] > exact[1], "{near:?} {exact:?}");
        assert!(near[1] < 1e3 && near[2] < 1e3, "{near:?}");
        let off = rms_errors(&model_for(&nominal, &d, 10), &d);
        assert!(off[0] > 1e-3, "{off:?}");
        assert!(off[1] > 1e4, "{off:?}");
    }
}
