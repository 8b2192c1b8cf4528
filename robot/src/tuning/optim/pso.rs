//! Plain global-best PSO with inertia weight (Eberhart & Kennedy; paper section 2.1).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate};

use super::cache::{Evaluator, Halt};
use super::driver::Search;
use super::error::{check_at_least, check_fraction, check_probability, check_range};
use super::score::{Score, best_index};
use super::space::{Space, clamp_real, lerp, mutate};
use super::{Algo, OptimError};

/// Parameters of [`Pso`]. Fractions are of each dimension's range (`hi - lo`).
///
/// Deserialises with defaults for missing fields and rejects unknown fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PsoParams {
    /// N: number of particles (>= 1).
    pub n_particles: usize,
    /// Iteration cap (>= 1); the run normally ends when the budget is spent.
    pub max_iterations: usize,
    /// C1: cognitive acceleration, in `[0, 4]`.
    pub c1: f64,
    /// C2: social acceleration, in `[0, 4]`.
    pub c2: f64,
    /// Inertia weight w at the start of the run, in `[0, 1]`.
    pub inertia_w: f64,
    /// Inertia weight at the end of the run (linear in run progress), in `[0, 1]`.
    pub inertia_w_end: f64,
    /// Velocity limit per dimension, as a fraction of the range, in `(0, 1]`.
    pub v_max_frac: f64,
    /// Per-coordinate mutation probability after each move (paper step 5); 0 for plain PSO.
    pub p_mut: f64,
}

impl Default for PsoParams {
    fn default() -> Self {
        Self {
            n_particles: 20,
            max_iterations: 1000,
            c1: 1.2,
            c2: 1.2,
            inertia_w: 0.8,
            inertia_w_end: 0.4,
            v_max_frac: 0.2,
            p_mut: 0.0,
        }
    }
}

impl Validate for PsoParams {
    /// Every parameter's range; the error names the parameter as the tuner file spells it.
    fn validate(&self) -> Result<(), Invalid> {
        check_at_least("n_particles", self.n_particles, 1)?;
        check_at_least("max_iterations", self.max_iterations, 1)?;
        check_range("c1", self.c1, 4.0)?;
        check_range("c2", self.c2, 4.0)?;
        check_range("inertia_w", self.inertia_w, 1.0)?;
        check_range("inertia_w_end", self.inertia_w_end, 1.0)?;
        check_fraction("v_max_frac", self.v_max_frac)?;
        check_probability("p_mut", self.p_mut)?;
        Ok(())
    }
}

/// The plain PSO optimiser.
#[derive(Debug, Clone)]
pub struct Pso {
    params: PsoParams,
}

struct Particle {
    z: Vec<f64>,
    v: Vec<f64>,
    pbest_z: Vec<f64>,
    /// By Deb's rules ([`Score`]).
    pbest_cost: Score,
}

impl Pso {
    /// A PSO optimiser with validated parameters.
    pub fn new(params: PsoParams) -> Result<Self, OptimError> {
        params.validate()?;
        Ok(Self { params })
    }

    /// The parameters.
    pub fn params(&self) -> &PsoParams {
        &self.params
    }
}

impl Search for Pso {
    const ALGO: Algo = Algo::Pso;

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
        let mut swarm: Vec<Particle> = (0..p.n_particles)
            .map(|i| {
                let z = space.initial_point(i, rng);
                let v = space.random_velocity(rng, p.v_max_frac);
                Particle {
                    pbest_z: z.clone(),
                    z,
                    v,
                    pbest_cost: Score::of_cost(f64::INFINITY),
                }
            })
            .collect();
        let costs = ev.eval_exact(&space.to_real_all(swarm.iter().map(|q| &q.z)))?;
        for (q, c) in swarm.iter_mut().zip(costs) {
            q.pbest_cost = c;
        }
        let mut g = best_index(swarm.iter().map(|q| q.pbest_cost)).unwrap_or(0);
        let mut gbest_z = swarm.get(g).map_or_else(Vec::new, |q| q.pbest_z.clone());

        for iter in 0..p.max_iterations {
            let progress = (iter as f64 / p.max_iterations as f64).max(ev.budget_fraction());
            let w = lerp(p.inertia_w, p.inertia_w_end, progress);
            for q in &mut swarm {
                for (((vd, zd), &pd), &gd) in
                    q.v.iter_mut()
                        .zip(q.z.iter_mut())
                        .zip(&q.pbest_z)
                        .zip(&gbest_z)
                {
                    let r1 = rng.random::<f64>();
                    let r2 = rng.random::<f64>();
                    *vd = (w * *vd + p.c1 * r1 * (pd - *zd) + p.c2 * r2 * (gd - *zd))
                        .clamp(-p.v_max_frac, p.v_max_frac);
                    let next = *zd + *vd;
                    // Absorbing walls: stop at the bound and lose that velocity component.
                    if !(0.0..=1.0).contains(&next) {
                        *vd = 0.0;
                    }
                    *zd = clamp_real(next, 0.0, 1.0);
                }
                if p.p_mut > 0.0 {
                    mutate(&mut q.z, p.p_mut, rng);
                }
            }
            let costs = ev.eval_exact(&space.to_real_all(swarm.iter().map(|q| &q.z)))?;
            for (q, c) in swarm.iter_mut().zip(costs) {
                if c.better_than(&q.pbest_cost) {
                    q.pbest_cost = c;
                    q.pbest_z.clone_from(&q.z);
                }
            }
            g = best_index(swarm.iter().map(|q| q.pbest_cost)).unwrap_or(g);
            if let Some(q) = swarm.get(g) {
                gbest_z.clone_from(&q.pbest_z);
            }
        }
        Ok(())
    }
}
