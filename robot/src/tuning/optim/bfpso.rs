//! BF-PSO: bacterial foraging oriented by particle swarm optimisation (Korani et al. 2008).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate};

use super::cache::{Evaluator, Halt};
use super::driver::Search;
use super::error::{check_at_least, check_fraction, check_probability, check_range};
use super::forage::{Bacterium, chemotactic_step, disperse, init_colony, reproduce};
use super::score::{Score, best_index};
use super::space::{Space, lerp, unit_or_random};
use super::{Algo, OptimError};

/// Parameters of [`BfPso`]. Fractions are of each dimension's range (`hi - lo`).
///
/// Deserialises with defaults for missing fields and rejects unknown fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BfPsoParams {
    /// S: number of bacteria (even, >= 2).
    pub s: usize,
    /// Nc: chemotactic steps per reproduction loop (>= 1).
    pub nc: usize,
    /// Ns: maximum swim steps after a tumble (0 = tumble only).
    pub ns: usize,
    /// Nre: reproduction loops per elimination–dispersal loop (>= 1).
    pub nre: usize,
    /// Ned: elimination–dispersal loops (>= 1).
    pub ned: usize,
    /// Ped: probability that a bacterium is dispersed at an elimination–dispersal event.
    pub ped: f64,
    /// C1: cognitive acceleration (towards the personal best), in `[0, 4]`.
    pub c1: f64,
    /// C2: social acceleration (towards the global best), in `[0, 4]`.
    pub c2: f64,
    /// Inertia weight w at the start of the run, in `[0, 1]`.
    pub inertia_w: f64,
    /// Inertia weight at the end of the run (linear in run progress); equal to `inertia_w` for a
    /// constant weight. In `[0, 1]`.
    pub inertia_w_end: f64,
    /// C(i): tumble/swim step length at the start of the run, as a fraction of the range, in
    /// `(0, 1]` (the same for every bacterium).
    pub step_size: f64,
    /// Step length at the end of the run (linear in run progress); equal to `step_size` for the
    /// constant step of Korani et al. In `(0, 1]`.
    pub step_size_end: f64,
    /// Velocity limit per dimension, as a fraction of the range, in `(0, 1]`.
    pub v_max_frac: f64,
    /// Per-coordinate mutation probability of a tumble (paper step 5).
    pub p_mut: f64,
}

impl Default for BfPsoParams {
    fn default() -> Self {
        Self {
            s: 10,
            nc: 8,
            ns: 4,
            nre: 4,
            ned: 2,
            ped: 0.25,
            c1: 1.2,
            c2: 1.2,
            inertia_w: 0.8,
            inertia_w_end: 0.4,
            step_size: 0.05,
            step_size_end: 0.05,
            v_max_frac: 0.2,
            p_mut: 0.02,
        }
    }
}

impl Validate for BfPsoParams {
    /// Every parameter's range; the error names the parameter as the tuner file spells it.
    fn validate(&self) -> Result<(), Invalid> {
        check_at_least("s", self.s, 2)?;
        if !self.s.is_multiple_of(2) {
            return Err(Invalid::new(
                "s",
                format!("must be even (the healthier half splits), got {}", self.s),
            ));
        }
        check_at_least("nc", self.nc, 1)?;
        check_at_least("nre", self.nre, 1)?;
        check_at_least("ned", self.ned, 1)?;
        check_probability("ped", self.ped)?;
        check_range("c1", self.c1, 4.0)?;
        check_range("c2", self.c2, 4.0)?;
        check_range("inertia_w", self.inertia_w, 1.0)?;
        check_range("inertia_w_end", self.inertia_w_end, 1.0)?;
        check_fraction("step_size", self.step_size)?;
        check_fraction("step_size_end", self.step_size_end)?;
        check_fraction("v_max_frac", self.v_max_frac)?;
        check_probability("p_mut", self.p_mut)?;
        Ok(())
    }
}

impl BfPsoParams {
    /// Chemotactic steps of a natural (budget-unlimited) run: `ned * nre * nc`.
    pub fn chemotactic_steps(&self) -> usize {
        self.ned.saturating_mul(self.nre).saturating_mul(self.nc)
    }
}

/// The BF-PSO optimiser (see the module documentation for the algorithm).
#[derive(Debug, Clone)]
pub struct BfPso {
    params: BfPsoParams,
}

impl BfPso {
    /// A BF-PSO optimiser with validated parameters.
    pub fn new(params: BfPsoParams) -> Result<Self, OptimError> {
        params.validate()?;
        Ok(Self { params })
    }

    /// The parameters.
    pub fn params(&self) -> &BfPsoParams {
        &self.params
    }
}

impl Search for BfPso {
    const ALGO: Algo = Algo::BfPso;

    fn check(&self) -> Result<(), Invalid> {
        self.params.validate()
    }

    fn search(
        &self,
        space: &Space,
        rng: &mut ChaCha8Rng,
        ev: &mut Evaluator<'_>,
    ) -> Result<(), Halt> {
        let p = &self.params;
        let total_steps = p.chemotactic_steps().max(1);
        let mut colony = init_colony(p.s, Some(p.v_max_frac), space, rng, ev)?;
        let mut gbest = GlobalBest::of(&colony);
        let mut steps_done = 0usize;
        for ell in 0..p.ned {
            for _k in 0..p.nre {
                for _j in 0..p.nc {
                    let progress =
                        (steps_done as f64 / total_steps as f64).max(ev.budget_fraction());
                    let w = lerp(p.inertia_w, p.inertia_w_end, progress);
                    let step = lerp(p.step_size, p.step_size_end, progress);
                    let dirs: Vec<Vec<f64>> =
                        colony.iter().map(|b| unit_or_random(&b.v, rng)).collect();
                    chemotactic_step(&mut colony, &dirs, step, p.ns, p.p_mut, space, rng, ev)?;
                    for b in &mut colony {
                        if b.cost.better_than(&b.pbest_cost) {
                            b.pbest_cost = b.cost;
                            b.pbest_z.clone_from(&b.z);
                        }
                    }
                    gbest.update(&colony);
                    for b in &mut colony {
                        update_velocity(b, &gbest.z, w, p, rng);
                    }
                    steps_done += 1;
                }
                reproduce(&mut colony);
            }
            // A dispersal after the last loop could not change the result: skip its evaluations.
            if ell + 1 < p.ned {
                disperse(&mut colony, p.ped, Some(p.v_max_frac), space, rng, ev)?;
                gbest.update(&colony);
            }
        }
        Ok(())
    }
}

/// The swarm's best personal best (by Deb's rules, [`Score`]).
struct GlobalBest {
    z: Vec<f64>,
    cost: Score,
}

impl GlobalBest {
    fn of(colony: &[Bacterium]) -> Self {
        let i = best_index(colony.iter().map(|b| b.pbest_cost)).unwrap_or(0);
        match colony.get(i) {
            Some(b) => Self {
                z: b.pbest_z.clone(),
                cost: b.pbest_cost,
            },
            // Only for an empty colony, which validation rules out.
            None => Self {
                z: Vec::new(),
                cost: Score::of_cost(f64::INFINITY),
            },
        }
    }

    fn update(&mut self, colony: &[Bacterium]) {
        let cand = Self::of(colony);
        if cand.cost.better_than(&self.cost) || self.z.is_empty() {
            *self = cand;
        }
    }
}

/// `v <- w v + C1 R1∘(pbest - z) + C2 R2∘(gbest - z)`, R1, R2 fresh uniform `[0, 1)` per
/// coordinate, then clamped to `±v_max_frac`.
fn update_velocity(
    b: &mut Bacterium,
    gbest: &[f64],
    w: f64,
    p: &BfPsoParams,
    rng: &mut ChaCha8Rng,
) {
    for (((vd, &zd), &pd), &gd) in b.v.iter_mut().zip(&b.z).zip(&b.pbest_z).zip(gbest) {
        let r1 = rng.random::<f64>();
        let r2 = rng.random::<f64>();
        *vd = (w * *vd + p.c1 * r1 * (pd - zd) + p.c2 * r2 * (gd - zd))
            .clamp(-p.v_max_frac, p.v_max_frac);
    }
}
