//! What the optimisers rank candidates by: a cost and a constraint violation, compared by
//! Deb's feasibility rules (Deb 2000, "An efficient constraint handling method for genetic
//! algorithms").

use std::cmp::Ordering;
use std::ops::AddAssign;

/// A candidate's standing: its cost and how far it is from satisfying the cost's graded
/// constraints.
///
/// Compared by Deb's rules, as the pair (violation, cost) in lexicographic order:
/// 1. a candidate of violation 0 beats one of violation above 0;
/// 2. between two of violation above 0, the smaller violation wins (their costs are +∞);
/// 3. between two of violation 0, the lower cost wins.
///
/// A candidate of violation 0 and cost +∞ (rejected for a reason the cost does not grade)
/// therefore ranks behind every finite cost and ahead of every violation. Only a finite cost
/// with violation 0 is *accepted*: it alone may be a run's best.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    /// The cost to minimise; +∞ for a rejected candidate (always, when `violation > 0`).
    pub cost: f64,
    /// How far the candidate is from the feasible region, ≥ 0 (0: no graded constraint is
    /// violated).
    pub violation: f64,
}

impl Score {
    /// The score of J_health before any step: nothing summed.
    pub(super) const ZERO: Score = Score {
        cost: 0.0,
        violation: 0.0,
    };

    /// A candidate that violates no graded constraint, of cost `cost` (NaN: rejected, +∞).
    pub fn of_cost(cost: f64) -> Self {
        Self {
            cost: if cost.is_nan() { f64::INFINITY } else { cost },
            violation: 0.0,
        }
    }

    /// A candidate that violates a graded constraint by `violation` (cost +∞). A violation
    /// that is not above 0 (NaN included) counts as the largest.
    pub fn infeasible(violation: f64) -> Self {
        Self {
            cost: f64::INFINITY,
            violation: if violation > 0.0 {
                violation
            } else {
                f64::INFINITY
            },
        }
    }

    /// Whether this may be a best: a finite cost and no violation.
    pub fn accepted(&self) -> bool {
        self.violation == 0.0 && self.cost.is_finite()
    }

    /// The cost when accepted, else +∞: what a run reports as its best cost.
    pub fn accepted_cost(&self) -> f64 {
        if self.accepted() {
            self.cost
        } else {
            f64::INFINITY
        }
    }

    /// Deb's rules: whether `self` ranks strictly ahead of `other`.
    pub fn better_than(&self, other: &Score) -> bool {
        self.violation < other.violation
            || (self.violation == other.violation && self.cost < other.cost)
    }

    /// Deb's rules as a total order (`f64::total_cmp` on the violation, then the cost), for
    /// sorting.
    pub fn rank_cmp(&self, other: &Score) -> Ordering {
        self.violation
            .total_cmp(&other.violation)
            .then(self.cost.total_cmp(&other.cost))
    }

    /// The cut-off a candidate must come under to beat this one: the cost when the violation
    /// is 0, else +∞ (any candidate of violation 0 beats it, and its exact cost is needed).
    pub fn cutoff(&self) -> f64 {
        if self.violation == 0.0 {
            self.cost
        } else {
            f64::INFINITY
        }
    }
}

impl AddAssign for Score {
    /// Componentwise: J_health sums the violations and the costs of a bacterium's steps, so
    /// the healthier of two is the one that spent less violation, then less cost.
    fn add_assign(&mut self, o: Score) {
        self.cost += o.cost;
        self.violation += o.violation;
    }
}

/// Index of the best score by Deb's rules (the first on ties; `None` for none).
pub(super) fn best_index(scores: impl IntoIterator<Item = Score>) -> Option<usize> {
    let mut best: Option<(usize, Score)> = None;
    for (i, s) in scores.into_iter().enumerate() {
        match best {
            Some((_, b)) if s.rank_cmp(&b).is_ge() => {}
            _ => best = Some((i, s)),
        }
    }
    best.map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok(cost: f64) -> Score {
        Score::of_cost(cost)
    }

    fn bad(violation: f64) -> Score {
        Score::infeasible(violation)
    }

    #[test]
    fn debs_rules_on_hand_made_candidates() {
        // 1. Feasible beats infeasible, however large its cost and small the violation.
        assert!(ok(1e300).better_than(&bad(1e-12)));
        assert!(!bad(1e-12).better_than(&ok(1e300)));
        // 2. Between infeasible ones the smaller violation wins.
        assert!(bad(0.2).better_than(&bad(0.3)));
        assert!(!bad(0.3).better_than(&bad(0.2)));
        assert!(!bad(0.3).better_than(&bad(0.3)));
        // 3. Between feasible ones the lower cost wins.
        assert!(ok(1.0).better_than(&ok(2.0)));
        assert!(!ok(2.0).better_than(&ok(1.0)));
        assert!(!ok(1.0).better_than(&ok(1.0)));
        // A candidate rejected without a graded violation: behind every finite cost, ahead of
        // every violation.
        let rejected = ok(f64::NAN);
        assert_eq!(rejected, ok(f64::INFINITY));
        assert!(ok(1e300).better_than(&rejected));
        assert!(rejected.better_than(&bad(1e-12)));
        // Only a finite cost without violation is accepted.
        assert!(ok(0.5).accepted() && !rejected.accepted() && !bad(0.1).accepted());
        assert_eq!(bad(0.1).accepted_cost(), f64::INFINITY);
        assert_eq!(ok(0.5).accepted_cost(), 0.5);
    }

    #[test]
    fn a_violation_that_is_not_positive_counts_as_the_largest() {
        for v in [0.0, -1.0, f64::NAN] {
            assert_eq!(bad(v).violation, f64::INFINITY, "{v}");
            assert!(bad(1e300).better_than(&bad(v)));
        }
    }

    #[test]
    fn the_order_sorts_and_picks_like_the_rules() {
        let mut v = vec![bad(0.5), ok(3.0), ok(f64::INFINITY), bad(0.1), ok(1.0)];
        assert_eq!(best_index(v.iter().copied()), Some(4));
        v.sort_by(Score::rank_cmp);
        assert_eq!(
            v,
            vec![ok(1.0), ok(3.0), ok(f64::INFINITY), bad(0.1), bad(0.5)]
        );
        for w in v.windows(2) {
            assert!(w[0].better_than(&w[1]));
        }
        // Ties keep the first; nothing for nothing.
        assert_eq!(best_index([bad(0.2), bad(0.2)]), Some(0));
        assert_eq!(best_index([]), None);
    }

    #[test]
    fn the_cutoff_is_the_cost_only_without_violation() {
        assert_eq!(ok(0.25).cutoff(), 0.25);
        assert_eq!(bad(0.25).cutoff(), f64::INFINITY);
        let mut health = Score::ZERO;
        health += ok(1.0);
        health += bad(0.5);
        assert_eq!(health.violation, 0.5);
        assert_eq!(health.cost, f64::INFINITY);
    }
}
