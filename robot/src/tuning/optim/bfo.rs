//! Plain bacterial foraging optimisation (Passino 2002; paper section 2.2).

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate};

use super::cache::{Evaluator, Halt};
use super::driver::Search;
use super::error::{check_at_least, check_fraction, check_probability};
use super::forage::{chemotactic_step, disperse, init_colony, reproduce};
use super::space::{Space, random_unit_vector};
use super::{Algo, OptimError};

/// Parameters of [`Bfo`]. Fractions are of each dimension's range (`hi - lo`).
///
/// Deserialises with defaults for missing fields and rejects unknown fields. The defaults mirror
/// [`super::BfPsoParams`] so that the two compare on the same loop structure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BfoParams {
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
    /// C(i): constant tumble/swim step length, as a fraction of the range, in `(0, 1]`.
    pub step_size: f64,
}

impl Default for BfoParams {
    fn default() -> Self {
        Self {
            s: 10,
            nc: 8,
            ns: 4,
            nre: 4,
            ned: 2,
            ped: 0.25,
            step_size: 0.05,
        }
    }
}

impl Validate for BfoParams {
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
        check_fraction("step_size", self.step_size)?;
        Ok(())
    }
}

/// The plain BFO optimiser (no swarming / cell-to-cell attraction term).
#[derive(Debug, Clone)]
pub struct Bfo {
    params: BfoParams,
}

impl Bfo {
    /// A BFO optimiser with validated parameters.
    pub fn new(params: BfoParams) -> Result<Self, OptimError> {
        params.validate()?;
        Ok(Self { params })
    }

    /// The parameters.
    pub fn params(&self) -> &BfoParams {
        &self.params
    }
}

impl Search for Bfo {
    const ALGO: Algo = Algo::Bfo;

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
        let mut colony = init_colony(p.s, None, space, rng, ev)?;
        for ell in 0..p.ned {
            for _k in 0..p.nre {
                for _j in 0..p.nc {
                    let dirs: Vec<Vec<f64>> = colony
                        .iter()
                        .map(|_| random_unit_vector(rng, space.dim()))
                        .collect();
                    chemotactic_step(&mut colony, &dirs, p.step_size, p.ns, 0.0, space, rng, ev)?;
                }
                reproduce(&mut colony);
            }
            // A dispersal after the last loop could not change the result: skip its evaluations.
            if ell + 1 < p.ned {
                disperse(&mut colony, p.ped, None, space, rng, ev)?;
            }
        }
        Ok(())
    }
}
