//! Bacterial-foraging machinery shared by BF-PSO and BFO: colony, chemotaxis (tumble + swim),
//! reproduction and elimination–dispersal.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::cache::{Evaluator, Halt};
use super::score::Score;
use super::space::{Space, moved, mutate};

/// One bacterium. Coordinates are normalised (unit cube, see `space`).
#[derive(Debug, Clone)]
pub(super) struct Bacterium {
    /// Position.
    pub(super) z: Vec<f64>,
    /// PSO velocity (BF-PSO only; empty for plain BFO).
    pub(super) v: Vec<f64>,
    /// Exact score at `z`.
    pub(super) cost: Score,
    /// J_health: sum of `cost` at the end of each chemotactic step of this generation
    /// (violations and costs summed apart, compared by Deb's rules).
    pub(super) health: Score,
    /// Personal best position (BF-PSO).
    pub(super) pbest_z: Vec<f64>,
    /// Score at `pbest_z`.
    pub(super) pbest_cost: Score,
}

/// `s` bacteria drawn uniformly in the box, evaluated in one batch. With `v_max`, velocities are
/// drawn uniformly in `[-v_max, v_max]^d`; without, they are empty.
pub(super) fn init_colony(
    s: usize,
    v_max: Option<f64>,
    space: &Space,
    rng: &mut ChaCha8Rng,
    ev: &mut Evaluator<'_>,
) -> Result<Vec<Bacterium>, Halt> {
    let mut zs = Vec::with_capacity(s);
    let mut vs = Vec::with_capacity(s);
    for i in 0..s {
        zs.push(space.initial_point(i, rng));
        vs.push(v_max.map_or_else(Vec::new, |vm| space.random_velocity(rng, vm)));
    }
    let costs = ev.eval_exact(&space.to_real_all(&zs))?;
    Ok(zs
        .into_iter()
        .zip(vs)
        .zip(costs)
        .map(|((z, v), cost)| Bacterium {
            pbest_z: z.clone(),
            z,
            v,
            cost,
            health: Score::ZERO,
            pbest_cost: cost,
        })
        .collect())
}

/// One chemotactic step of the whole colony.
///
/// Tumble: every bacterium moves by `step` along its unit direction `dirs[i]` (then each
/// coordinate mutates with probability `p_mut`); the tumble is always taken, and all tumbles are
/// one exact batch. Swim: a bacterium whose tumble improved on its previous cost keeps moving by
/// `step` along the same direction, up to `ns` times, while the cost improves; each swim step is
/// one batch of the bacteria still swimming, with the bacterium's current cost as cut-off. A swim
/// step that does not improve is discarded (the bacterium stays at its last, better position), so
/// a cut-short value is never held as a bacterium's cost. Finally J_health += cost. "Improves"
/// and "better" are Deb's rules ([`Score`]): a smaller violation improves an infeasible
/// bacterium, so the colony walks into the feasible region.
#[allow(clippy::too_many_arguments)] // the step really depends on all of these
pub(super) fn chemotactic_step(
    colony: &mut [Bacterium],
    dirs: &[Vec<f64>],
    step: f64,
    ns: usize,
    p_mut: f64,
    space: &Space,
    rng: &mut ChaCha8Rng,
    ev: &mut Evaluator<'_>,
) -> Result<(), Halt> {
    let mut targets: Vec<Vec<f64>> = colony
        .iter()
        .zip(dirs)
        .map(|(b, d)| moved(&b.z, d, step))
        .collect();
    if p_mut > 0.0 {
        for t in &mut targets {
            mutate(t, p_mut, rng);
        }
    }
    let costs = ev.eval_exact(&space.to_real_all(&targets))?;
    let mut swimming = vec![false; colony.len()];
    for ((b, t), (c, swim)) in colony
        .iter_mut()
        .zip(targets)
        .zip(costs.into_iter().zip(&mut swimming))
    {
        *swim = c.better_than(&b.cost);
        b.z = t;
        b.cost = c;
    }

    for _ in 0..ns {
        let idx: Vec<usize> = (0..colony.len()).filter(|&i| swimming[i]).collect();
        if idx.is_empty() {
            break;
        }
        let cands: Vec<Vec<f64>> = idx
            .iter()
            .map(|&i| moved(&colony[i].z, &dirs[i], step))
            .collect();
        let cutoffs: Vec<f64> = idx.iter().map(|&i| colony[i].cost.cutoff()).collect();
        let costs = ev.eval(&space.to_real_all(&cands), &cutoffs)?;
        for ((&i, cand), c) in idx.iter().zip(cands).zip(costs) {
            let b = &mut colony[i];
            if c.better_than(&b.cost) {
                b.z = cand;
                b.cost = c;
            } else {
                swimming[i] = false;
            }
        }
    }

    for b in colony.iter_mut() {
        b.health += b.cost;
    }
    Ok(())
}

/// Reproduction: sort by J_health by Deb's rules (stable, so ties keep colony order); the healthier
/// half splits (each copy keeps position, velocity and personal best), the other half dies.
/// J_health restarts at zero. `colony.len()` is even (validated), so the size is unchanged.
pub(super) fn reproduce(colony: &mut Vec<Bacterium>) {
    colony.sort_by(|a, b| a.health.rank_cmp(&b.health));
    let half = colony.len() / 2;
    colony.truncate(half);
    colony.extend_from_within(..);
    for b in colony.iter_mut() {
        b.health = Score::ZERO;
    }
}

/// Elimination–dispersal: each bacterium, with probability `ped`, is re-drawn uniformly inside
/// the box (velocity re-drawn too when `v_max` is given; personal best reset to the new
/// position). The dispersed bacteria are evaluated in one exact batch.
pub(super) fn disperse(
    colony: &mut [Bacterium],
    ped: f64,
    v_max: Option<f64>,
    space: &Space,
    rng: &mut ChaCha8Rng,
    ev: &mut Evaluator<'_>,
) -> Result<(), Halt> {
    let mut idx = Vec::new();
    for (i, b) in colony.iter_mut().enumerate() {
        if rng.random::<f64>() < ped {
            b.z = space.random_point(rng);
            if let Some(vm) = v_max {
                b.v = space.random_velocity(rng, vm);
            }
            idx.push(i);
        }
    }
    let reals = space.to_real_all(idx.iter().map(|&i| &colony[i].z));
    let costs = ev.eval_exact(&reals)?;
    for (&i, c) in idx.iter().zip(costs) {
        let b = &mut colony[i];
        b.cost = c;
        b.pbest_z = b.z.clone();
        b.pbest_cost = c;
    }
    Ok(())
}
