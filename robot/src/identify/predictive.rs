//! Posterior-predictive bands: the model replayed from posterior draws, with each channel's
//! measurement noise, against the measured data; and the prediction errors of the nominal and
//! the identified plant.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::data::ExperimentData;
use super::output::PredictionLine;
use super::posterior::Posterior;
use super::replay::{self, N_CHANNELS, Prediction};
use super::run::Identification;
use crate::hydraulics::HydraulicParams;
use crate::parallel::MapInto;
use crate::stats;

/// A 95 % band per channel and the point predictions, for one experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    /// The experiment's name.
    pub experiment: String,
    /// 2.5 % per channel and sample.
    pub lo: [Vec<f64>; N_CHANNELS],
    /// 97.5 % per channel and sample.
    pub hi: [Vec<f64>; N_CHANNELS],
    /// The identified plant's prediction.
    pub identified: Prediction,
    /// The starting (nominal) plant's prediction.
    pub nominal: Prediction,
}

fn channel(p: &Prediction, c: usize) -> &[f64] {
    match c {
        0 => &p.x_m,
        1 => &p.p1_pa,
        2 => &p.p2_pa,
        _ => &p.us_v,
    }
}

fn measured(d: &ExperimentData, c: usize) -> &[f64] {
    match c {
        0 => &d.x_m,
        1 => &d.p1_pa,
        2 => &d.p2_pa,
        _ => &d.us_v,
    }
}

/// The band of `d` from `n_draws` draws spread evenly over the chains, each replay plus
/// N(0, σ_c²) noise, with the plant file's own integrator (as the shadow runs it).
pub fn band(
    id: &Identification,
    post: &Posterior<'_>,
    nominal: &HydraulicParams,
    d: &ExperimentData,
    n_draws: usize,
    seed: u64,
) -> Band {
    let substeps = nominal.integrator.substeps;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let chains = id.draws.n_chains().max(1);
    let per_chain = id.draws.n_draws();
    let n = d.len();
    let pick = |k: usize| {
        let c = k % chains;
        let i = if per_chain == 0 {
            0
        } else {
            (k / chains * per_chain * chains / n_draws.max(1)) % per_chain
        };
        id.draws.draw(c, i)
    };
    // The replays on the posterior's runner (in parallel where it is threaded), each one's
    // channels end to end; the noise is then added in draw order, so the band does not
    // depend on the threads.
    let mut replays: Vec<Option<Vec<f64>>> = vec![None; n_draws];
    post.runner().map_into(&mut replays, &|k| {
        let theta = pick(k)?;
        let p = replay::predict(&replay::model_for(&post.params(theta), d, substeps), d);
        Some(
            (0..N_CHANNELS)
                .flat_map(|ch| channel(&p, ch).iter().copied())
                .collect(),
        )
    });
    let mut samples: Vec<[Vec<f64>; N_CHANNELS]> = Vec::with_capacity(n_draws);
    for flat in replays.into_iter().flatten() {
        let mut noisy: [Vec<f64>; N_CHANNELS] = Default::default();
        for (ch, out) in noisy.iter_mut().enumerate() {
            *out = flat[ch * n..(ch + 1) * n]
                .iter()
                .map(|v| {
                    let e: f64 = rng.sample(StandardNormal);
                    v + id.sigma[ch] * e
                })
                .collect();
        }
        samples.push(noisy);
    }
    let mut lo: [Vec<f64>; N_CHANNELS] = Default::default();
    let mut hi: [Vec<f64>; N_CHANNELS] = Default::default();
    let mut col = Vec::with_capacity(samples.len());
    for ch in 0..N_CHANNELS {
        lo[ch] = Vec::with_capacity(n);
        hi[ch] = Vec::with_capacity(n);
        for t in 0..n {
            col.clear();
            col.extend(samples.iter().map(|s| s[ch][t]).filter(|v| v.is_finite()));
            stats::sort(&mut col);
            lo[ch].push(stats::quantile_of_sorted(&col, 0.025));
            hi[ch].push(stats::quantile_of_sorted(&col, 0.975));
        }
    }
    Band {
        experiment: d.name.clone(),
        lo,
        hi,
        identified: replay::predict(&replay::model_for(&id.identified, d, substeps), d),
        nominal: replay::predict(&replay::model_for(nominal, d, substeps), d),
    }
}

/// The prediction errors and band coverage of `d`.
pub fn prediction_line(
    band: &Band,
    d: &ExperimentData,
    identified: &HydraulicParams,
    nominal: &HydraulicParams,
    held_out: bool,
) -> PredictionLine {
    let substeps = nominal.integrator.substeps;
    let mut coverage = [0.0; N_CHANNELS];
    for (ch, cov) in coverage.iter_mut().enumerate() {
        let y = measured(d, ch);
        let inside = y
            .iter()
            .enumerate()
            .filter(|(t, v)| band.lo[ch][*t] <= **v && **v <= band.hi[ch][*t])
            .count();
        *cov = inside as f64 / y.len().max(1) as f64;
    }
    PredictionLine {
        experiment: d.name.clone(),
        held_out,
        nominal_rms: replay::rms_errors(&replay::model_for(nominal, d, substeps), d),
        identified_rms: replay::rms_errors(&replay::model_for(identified, d, substeps), d),
        band_coverage: coverage,
    }
}
