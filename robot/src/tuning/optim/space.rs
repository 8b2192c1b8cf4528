//! The normalised search space shared by the algorithms.
//!
//! Every algorithm moves in the unit cube `[0, 1]^d`; a coordinate `z` maps to the real value
//! `lo + z * (hi - lo)`. Step sizes and velocity limits given "as a fraction of the range" are
//! therefore plain numbers here, and a unit direction weighs every dimension by its own range
//! (K1 spans hundreds, K3 tenths: a raw Euclidean unit vector would only ever move K1).

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::problem::Bounds;

/// Norm below which a velocity counts as zero (normalised units).
const ZERO_VELOCITY_NORM: f64 = 1e-12;

/// Affine map between the unit cube and the bounds.
#[derive(Debug, Clone)]
pub(super) struct Space {
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// Warm starts, normalised and clamped to the cube: the first members of a population.
    starts: Vec<Vec<f64>>,
}

impl Space {
    /// Space of validated bounds (`lo < hi`, all finite).
    pub(super) fn new(bounds: &Bounds) -> Self {
        Self {
            lo: bounds.lo.clone(),
            hi: bounds.hi.clone(),
            starts: Vec::new(),
        }
    }

    /// The same space with warm starts (real coordinates, of the space's dimension; others
    /// are ignored), clamped into the bounds.
    pub(super) fn with_starts(mut self, starts: &[Vec<f64>]) -> Self {
        self.starts = starts
            .iter()
            .filter(|x| x.len() == self.dim())
            .map(|x| {
                x.iter()
                    .zip(self.lo.iter().zip(&self.hi))
                    .map(|(&xi, (&lo, &hi))| clamp_real((xi - lo) / (hi - lo), 0.0, 1.0))
                    .collect()
            })
            .collect();
        self
    }

    /// Member `i` of an initial population: warm start `i` if there is one, else a point
    /// drawn uniformly. The draw is made either way, so that the members after the warm
    /// starts are those of a run without them.
    pub(super) fn initial_point(&self, i: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
        let drawn = self.random_point(rng);
        self.starts.get(i).cloned().unwrap_or(drawn)
    }

    /// Number of dimensions.
    pub(super) fn dim(&self) -> usize {
        self.lo.len()
    }

    /// Real coordinates of the normalised point `z`, clamped to the bounds.
    pub(super) fn to_real(&self, z: &[f64]) -> Vec<f64> {
        z.iter()
            .zip(self.lo.iter().zip(&self.hi))
            .map(|(&zi, (&lo, &hi))| clamp_real(lo + zi * (hi - lo), lo, hi))
            .collect()
    }

    /// Real coordinates of many normalised points.
    pub(super) fn to_real_all<'a, I>(&self, zs: I) -> Vec<Vec<f64>>
    where
        I: IntoIterator<Item = &'a Vec<f64>>,
    {
        zs.into_iter().map(|z| self.to_real(z)).collect()
    }

    /// A point drawn uniformly in the unit cube (so uniformly inside the bounds).
    pub(super) fn random_point(&self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        (0..self.dim()).map(|_| rng.random::<f64>()).collect()
    }

    /// A velocity drawn uniformly in `[-v_max, v_max]^d` (normalised units).
    pub(super) fn random_velocity(&self, rng: &mut ChaCha8Rng, v_max: f64) -> Vec<f64> {
        (0..self.dim())
            .map(|_| v_max * (2.0 * rng.random::<f64>() - 1.0))
            .collect()
    }
}

/// Clamp a real coordinate to `[lo, hi]` (`lo < hi` finite); NaN maps to the midpoint.
pub(super) fn clamp_real(x: f64, lo: f64, hi: f64) -> f64 {
    if x.is_nan() {
        0.5 * (lo + hi)
    } else {
        x.clamp(lo, hi)
    }
}

/// Clamp a normalised point into the unit cube in place.
pub(super) fn clamp_unit(z: &mut [f64]) {
    for zi in z {
        *zi = clamp_real(*zi, 0.0, 1.0);
    }
}

/// `z + step * dir`, clamped into the unit cube.
pub(super) fn moved(z: &[f64], dir: &[f64], step: f64) -> Vec<f64> {
    let mut out: Vec<f64> = z.iter().zip(dir).map(|(a, d)| a + step * d).collect();
    clamp_unit(&mut out);
    out
}

/// Euclidean norm.
fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// A standard normal draw (Box–Muller, cosine branch only).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    // 1 - U is in (0, 1], so the logarithm is finite.
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A direction drawn uniformly on the unit sphere of dimension `dim` (`dim >= 1`).
pub(super) fn random_unit_vector(rng: &mut ChaCha8Rng, dim: usize) -> Vec<f64> {
    // A normal vector of norm ~0 has probability ~0; retry a few times, then fall back to an axis.
    for _ in 0..16 {
        let g: Vec<f64> = (0..dim).map(|_| standard_normal(rng)).collect();
        let n = norm(&g);
        if n > ZERO_VELOCITY_NORM {
            return g.into_iter().map(|x| x / n).collect();
        }
    }
    let mut axis = vec![0.0; dim];
    if let Some(first) = axis.first_mut() {
        *first = 1.0;
    }
    axis
}

/// The unit vector of `v`, or a random unit direction if `v` is (nearly) zero.
pub(super) fn unit_or_random(v: &[f64], rng: &mut ChaCha8Rng) -> Vec<f64> {
    let n = norm(v);
    if n.is_finite() && n > ZERO_VELOCITY_NORM {
        v.iter().map(|x| x / n).collect()
    } else {
        random_unit_vector(rng, v.len())
    }
}

/// Paper step 5: each coordinate is, with probability `p_mut`, re-drawn uniformly in `[0, 1)`.
pub(super) fn mutate(z: &mut [f64], p_mut: f64, rng: &mut ChaCha8Rng) {
    for zi in z {
        if rng.random::<f64>() < p_mut {
            *zi = rng.random::<f64>();
        }
    }
}

/// Linear interpolation from `start` (progress 0) to `end` (progress 1).
pub(super) fn lerp(start: f64, end: f64, progress: f64) -> f64 {
    let t = progress.clamp(0.0, 1.0);
    start + (end - start) * t
}
