//! Choosing recordings under a budget of strikes (`beadfit design`).
//!
//! Each candidate recording `c` (an interface filmed in a strike at a nominal speed)
//! has an information `I_c(x_k)` about the shared parameters at each of `K` points
//! `x_k` drawn from the design prior ([`super::conditional_information`], the phase
//! window as a normal of its variance `dt^2 / 12`: a ranking; the reported sds come
//! from [`super::linear`]).
//! Recordings are independent given the parameters, so a plan that films candidate `c`
//! `n_c` times has the information `sum_c n_c I_c(x_k) + P_0(x_k)` (`P_0` the analysis
//! prior's precision), and its expected posterior covariance is the average over the
//! draws of its inverse (the Bayesian A-criterion, Chaloner & Verdinelli 1995, *Stat.
//! Sci.* 10:273): the criterion of one parameter is its expected posterior
//! variance, D-optimality the average of `-ln det` of the information.
//!
//! **Search.** A greedy forward selection adds, one strike at a time, the candidate
//! that lowers the criterion most, then an exchange pass (Fedorov 1972, *Theory of
//! Optimal Experiments*) swaps a chosen recording for another while that lowers
//! it, until no swap does. Both respect the constraints.
//!
//! **Constraints: a plan that can show the model is wrong.** Under the scale-free
//! physics the unconstrained optimum crowds the budget into a few interfaces at the
//! fastest speed, which can reveal neither a rate-dependent bead nor a misfit along
//! the chain. [`Constraints`] ask for at least `min_speeds` distinct speeds with
//! `per_speed` recordings each, and a recording in each of `sections` equal stretches
//! of the chain's interfaces. The search never takes a step after which the remaining
//! strikes could not meet them.

use nalgebra::DMatrix;
use serde::Serialize;

/// One candidate recording.
#[derive(Debug, Clone)]
pub struct Candidate {
    /// The interface filmed (beads `interface`, `interface + 1`).
    pub interface: usize,
    /// The nominal striker speed, m/s.
    pub speed: f64,
    /// Its expected information at each design draw (`np x np`).
    pub information: Vec<DMatrix<f64>>,
}

/// What a plan is chosen for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Criterion {
    /// The expected posterior variance of one parameter (its index).
    Variance(usize),
    /// The average `-ln det` of the information (D-optimality).
    DOptimal,
}

/// Constraints that keep a plan able to show the model wrong (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Constraints {
    /// Distinct speeds the plan must use. Default 2.
    pub min_speeds: usize,
    /// Recordings at each of those speeds. Default 2.
    pub per_speed: usize,
    /// Equal stretches of the chain's interfaces, each filmed at least once. Default 3.
    pub sections: usize,
    /// Times one candidate may be filmed. Default 4.
    pub max_repeats: usize,
}

impl Default for Constraints {
    fn default() -> Self {
        Constraints {
            min_speeds: 2,
            per_speed: 2,
            sections: 3,
            max_repeats: 4,
        }
    }
}

impl Constraints {
    /// None: only the repeats bound.
    pub fn none(max_repeats: usize) -> Constraints {
        Constraints {
            min_speeds: 0,
            per_speed: 0,
            sections: 0,
            max_repeats,
        }
    }

    /// The fewest strikes that can meet the constraints: `min_speeds x per_speed` and
    /// `sections`, whichever is more.
    pub fn min_strikes(&self) -> usize {
        (self.min_speeds * self.per_speed).max(self.sections)
    }
}

/// The problem: candidates, the analysis prior's precision at each draw, the chain's
/// interfaces, the constraints.
#[derive(Debug, Clone)]
pub struct Problem {
    /// The candidates.
    pub candidates: Vec<Candidate>,
    /// The analysis prior's precision at each draw.
    pub prior_precision: Vec<DMatrix<f64>>,
    /// The chain's interfaces, `1..=interfaces` (for the sections).
    pub interfaces: usize,
    /// The constraints.
    pub constraints: Constraints,
}

/// Why no plan can be chosen.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The budget cannot meet the constraints.
    #[error("a budget of {budget} strikes cannot meet the constraints (at least {needed}: {why})")]
    Budget {
        /// The budget.
        budget: usize,
        /// The fewest strikes that can.
        needed: usize,
        /// Which constraint.
        why: String,
    },
    /// The budget is more than the candidates can take.
    #[error("a budget of {budget} strikes is more than the candidates can take ({why})")]
    TooLarge {
        /// The budget.
        budget: usize,
        /// Why.
        why: String,
    },
    /// The candidates cannot meet the constraints at all.
    #[error("the candidates cannot meet the constraints: {0}")]
    Candidates(String),
}

impl Problem {
    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        self.prior_precision.first().map_or(0, |p| p.nrows())
    }

    /// The section (0-based) of interface `i`.
    fn section(&self, i: usize) -> usize {
        let s = self.constraints.sections.max(1);
        ((i - 1) * s / self.interfaces.max(1)).min(s - 1)
    }

    /// The information of `counts` at draw `k`, prior included.
    pub fn information(&self, counts: &[usize], k: usize) -> DMatrix<f64> {
        let mut total = self.prior_precision[k].clone();
        for (c, &n) in self.candidates.iter().zip(counts) {
            if n > 0 {
                total += &c.information[k] * n as f64;
            }
        }
        total
    }

    /// The expected posterior covariance of `counts`: the average over the draws of the
    /// inverse information (module docs). A draw whose information is singular counts
    /// as infinite variance.
    pub fn expected_covariance(&self, counts: &[usize]) -> DMatrix<f64> {
        let np = self.n_params();
        let draws = self.prior_precision.len();
        let mut total = DMatrix::zeros(np, np);
        for k in 0..draws {
            match self.information(counts, k).cholesky() {
                Some(ch) => total += ch.inverse(),
                None => return DMatrix::from_element(np, np, f64::INFINITY),
            }
        }
        total / draws as f64
    }

    /// The criterion's value of `counts` (lower is better).
    pub fn criterion(&self, counts: &[usize], criterion: Criterion) -> f64 {
        match criterion {
            Criterion::Variance(j) => self.expected_covariance(counts)[(j, j)],
            Criterion::DOptimal => {
                let draws = self.prior_precision.len();
                let mut total = 0.0;
                for k in 0..draws {
                    match self.information(counts, k).cholesky() {
                        Some(ch) => {
                            total -= ch.l().diagonal().iter().map(|d| d.ln()).sum::<f64>() * 2.0
                        }
                        None => return f64::INFINITY,
                    }
                }
                total / draws as f64
            }
        }
    }

    /// Recordings the candidates at `speed` have room for.
    fn room(&self, speed: f64) -> usize {
        self.candidates.iter().filter(|x| x.speed == speed).count() * self.constraints.max_repeats
    }

    /// The speed and section shortfalls of `counts`: recordings the speeds still need,
    /// and sections still unfilmed.
    fn shortfalls(&self, counts: &[usize]) -> (usize, usize) {
        let c = &self.constraints;
        let mut per_speed: Vec<(f64, usize)> = Vec::new();
        let mut sections = vec![false; c.sections];
        for (cand, &n) in self.candidates.iter().zip(counts) {
            if n == 0 {
                continue;
            }
            match per_speed.iter_mut().find(|(v, _)| *v == cand.speed) {
                Some((_, m)) => *m += n,
                None => per_speed.push((cand.speed, n)),
            }
            if c.sections > 0 {
                sections[self.section(cand.interface)] = true;
            }
        }
        // Only a speed with room for `per_speed` recordings can serve.
        per_speed.retain(|(v, _)| self.room(*v) >= c.per_speed);
        per_speed.sort_by_key(|s| std::cmp::Reverse(s.1));
        let speed: usize = (0..c.min_speeds)
            .map(|i| c.per_speed - per_speed.get(i).map_or(0, |s| s.1).min(c.per_speed))
            .sum();
        (speed, sections.iter().filter(|s| !**s).count())
    }

    /// Strikes still needed to meet the constraints after `counts`: 0 when they are met,
    /// else the length of a greedy completion (each step the candidate that removes the
    /// most shortfall; a recording can serve a speed and a section at once), or
    /// `usize::MAX` when none can.
    pub fn deficit(&self, counts: &[usize]) -> usize {
        let (a, b) = self.shortfalls(counts);
        if a + b == 0 {
            return 0;
        }
        let mut counts = counts.to_vec();
        let mut steps = 0;
        let mut left = a + b;
        while left > 0 {
            let mut best: Option<(usize, usize)> = None;
            for c in 0..counts.len() {
                if counts[c] >= self.constraints.max_repeats {
                    continue;
                }
                counts[c] += 1;
                let (x, y) = self.shortfalls(&counts);
                counts[c] -= 1;
                if x + y < left && best.is_none_or(|(v, _)| x + y < v) {
                    best = Some((x + y, c));
                }
            }
            let Some((v, c)) = best else {
                return usize::MAX;
            };
            counts[c] += 1;
            left = v;
            steps += 1;
        }
        steps
    }

    /// Whether `counts` can still meet the constraints within `left` more strikes.
    fn reachable(&self, counts: &[usize], left: usize) -> bool {
        let (a, b) = self.shortfalls(counts);
        if a + b <= left {
            return true;
        }
        if a.max(b) > left {
            return false;
        }
        self.deficit(counts) <= left
    }

    /// Checks that `budget` strikes of these candidates can meet the constraints.
    ///
    /// # Errors
    /// [`PlanError`], saying which constraint fails.
    pub fn check(&self, budget: usize) -> Result<(), PlanError> {
        let c = &self.constraints;
        let mut speeds: Vec<f64> = self.candidates.iter().map(|c| c.speed).collect();
        speeds.sort_by(f64::total_cmp);
        speeds.dedup();
        let roomy = speeds
            .iter()
            .filter(|&&v| self.room(v) >= c.per_speed)
            .count();
        if roomy < c.min_speeds {
            return Err(PlanError::Candidates(format!(
                "min_speeds = {} but {} of the candidates' {} speed(s) have room for per_speed = {} recordings (max_repeats = {} per candidate)",
                c.min_speeds,
                roomy,
                speeds.len(),
                c.per_speed,
                c.max_repeats
            )));
        }
        let total = self.candidates.len() * c.max_repeats;
        if budget > total {
            return Err(PlanError::TooLarge {
                budget,
                why: format!(
                    "at most {total}: {} candidates, max_repeats = {}",
                    self.candidates.len(),
                    c.max_repeats
                ),
            });
        }
        for s in 0..c.sections {
            if !self
                .candidates
                .iter()
                .any(|x| self.section(x.interface) == s)
            {
                return Err(PlanError::Candidates(format!(
                    "sections = {}: no candidate interface in section {} of the chain",
                    c.sections,
                    s + 1
                )));
            }
        }
        let needed = c.min_strikes().max(1);
        if budget < needed {
            return Err(PlanError::Budget {
                budget,
                needed,
                why: format!(
                    "min_speeds = {} x per_speed = {}, sections = {}",
                    c.min_speeds, c.per_speed, c.sections
                ),
            });
        }
        Ok(())
    }

    /// The plan of `budget` strikes chosen for `criterion` (module docs): the number of
    /// recordings of each candidate, and the order the greedy pass took them in.
    ///
    /// # Errors
    /// [`Problem::check`]'s.
    pub fn choose(
        &self,
        budget: usize,
        criterion: Criterion,
    ) -> Result<(Vec<usize>, Vec<usize>), PlanError> {
        self.check(budget)?;
        let m = self.candidates.len();
        let mut counts = vec![0usize; m];
        let mut order = Vec::with_capacity(budget);
        for step in 0..budget {
            let left = budget - step - 1;
            let mut best: Option<((u8, f64), usize)> = None;
            for c in 0..m {
                if counts[c] >= self.constraints.max_repeats {
                    continue;
                }
                counts[c] += 1;
                if self.reachable(&counts, left) {
                    // A regular information first, then the criterion; while the
                    // information is singular (a prior without precision), the largest
                    // trace of the candidate's information.
                    let v = self.criterion(&counts, criterion);
                    let key = if v.is_finite() {
                        (0, v)
                    } else {
                        (1, -self.candidates[c].information[0].trace())
                    };
                    if best.is_none_or(|(b, _)| key.0 < b.0 || (key.0 == b.0 && key.1 < b.1)) {
                        best = Some((key, c));
                    }
                }
                counts[c] -= 1;
            }
            let Some((_, c)) = best else {
                return Err(PlanError::Candidates(
                    "no candidate keeps the constraints reachable".into(),
                ));
            };
            counts[c] += 1;
            order.push(c);
        }
        self.exchange(&mut counts, criterion);
        Ok((counts, order))
    }

    /// Swaps one recording for another while that lowers the criterion and keeps the
    /// constraints (module docs); at most `10 x budget` swaps.
    fn exchange(&self, counts: &mut [usize], criterion: Criterion) {
        let m = counts.len();
        let budget: usize = counts.iter().sum();
        let mut current = self.criterion(counts, criterion);
        for _ in 0..10 * budget.max(1) {
            let mut best: Option<(f64, usize, usize)> = None;
            for out in 0..m {
                if counts[out] == 0 {
                    continue;
                }
                counts[out] -= 1;
                for inn in 0..m {
                    if inn == out || counts[inn] >= self.constraints.max_repeats {
                        continue;
                    }
                    counts[inn] += 1;
                    if self.shortfalls(counts) == (0, 0) {
                        let v = self.criterion(counts, criterion);
                        if v < current - 1e-9 * current.abs() && best.is_none_or(|(b, _, _)| v < b)
                        {
                            best = Some((v, out, inn));
                        }
                    }
                    counts[inn] -= 1;
                }
                counts[out] += 1;
            }
            match best {
                Some((v, out, inn)) => {
                    counts[out] -= 1;
                    counts[inn] += 1;
                    current = v;
                }
                None => return,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rank-one candidates `g g^T` at one draw.
    fn problem(gs: &[(usize, f64, [f64; 2])], constraints: Constraints) -> Problem {
        Problem {
            candidates: gs
                .iter()
                .map(|&(interface, speed, g)| Candidate {
                    interface,
                    speed,
                    information: vec![DMatrix::from_fn(2, 2, |i, j| g[i] * g[j])],
                })
                .collect(),
            prior_precision: vec![DMatrix::identity(2, 2) * 1e-6],
            interfaces: 9,
            constraints,
        }
    }

    #[test]
    fn a_plan_s_covariance_is_the_inverse_of_its_summed_information() {
        let p = problem(
            &[(1, 1.0, [1.0, 0.0]), (5, 1.0, [0.0, 2.0])],
            Constraints::none(4),
        );
        let cov = p.expected_covariance(&[2, 1]);
        // diag(2 + 1e-6, 4 + 1e-6)^-1.
        assert!((cov[(0, 0)] - 1.0 / (2.0 + 1e-6)).abs() < 1e-12);
        assert!((cov[(1, 1)] - 1.0 / (4.0 + 1e-6)).abs() < 1e-12);
        assert!(cov[(0, 1)].abs() < 1e-15);
    }

    #[test]
    fn the_variance_criterion_spends_the_budget_where_the_parameter_is_informed() {
        // Candidate 0 informs parameter 0 only, 1 parameter 1 only, 2 both weakly.
        let p = problem(
            &[
                (1, 1.0, [3.0, 0.0]),
                (5, 1.0, [0.0, 3.0]),
                (9, 1.0, [0.5, 0.5]),
            ],
            Constraints::none(10),
        );
        let (counts, order) = p.choose(6, Criterion::Variance(1)).unwrap();
        assert_eq!(order.len(), 6);
        assert_eq!(counts.iter().sum::<usize>(), 6);
        // Every strike on the candidate that informs parameter 1.
        assert_eq!(counts[1], 6, "{counts:?}");
        // D-optimality balances the two parameters.
        let (d, _) = p.choose(6, Criterion::DOptimal).unwrap();
        assert_eq!((d[0], d[1]), (3, 3), "{d:?}");
    }

    #[test]
    fn constraints_force_speeds_and_sections_the_optimum_would_skip() {
        // The fast speed at the first interface is by far the most informative.
        let mut gs = Vec::new();
        for i in 1..=9 {
            for (v, w) in [(1.0, 1.0), (2.0, 3.0)] {
                let g = if i == 1 {
                    [w * 2.0, w]
                } else {
                    [w * 0.3, w * 0.2]
                };
                gs.push((i, v, g));
            }
        }
        let free = problem(&gs, Constraints::none(20));
        let (counts, _) = free.choose(10, Criterion::DOptimal).unwrap();
        let used = |p: &Problem, counts: &[usize], f: &dyn Fn(&Candidate) -> bool| {
            p.candidates
                .iter()
                .zip(counts)
                .filter(|(c, _)| f(c))
                .map(|(_, n)| n)
                .sum::<usize>()
        };
        assert_eq!(used(&free, &counts, &|c| c.speed == 1.0), 0);
        let constrained = problem(
            &gs,
            Constraints {
                min_speeds: 2,
                per_speed: 2,
                sections: 3,
                max_repeats: 20,
            },
        );
        let (counts, _) = constrained.choose(10, Criterion::DOptimal).unwrap();
        assert_eq!(constrained.deficit(&counts), 0);
        assert!(used(&constrained, &counts, &|c| c.speed == 1.0) >= 2);
        for s in 0..3 {
            assert!(
                used(&constrained, &counts, &|c| constrained.section(c.interface)
                    == s)
                    >= 1,
                "section {s}: {counts:?}"
            );
        }
        // And it costs information: the constrained optimum is worse.
        assert!(
            constrained.criterion(&counts, Criterion::DOptimal)
                > free.criterion(
                    &free.choose(10, Criterion::DOptimal).unwrap().0,
                    Criterion::DOptimal
                )
        );
    }

    #[test]
    fn a_speed_without_room_for_its_share_does_not_count_toward_the_speeds() {
        // Speeds A (two candidates), B (one) and C (two), one strike each: B cannot
        // take two recordings, so the plan is A twice and C twice, whichever is best.
        let gs = [
            (1, 1.0, [1.0, 0.1]),
            (5, 1.0, [0.2, 1.0]),
            (9, 2.0, [5.0, 5.0]),
            (2, 3.0, [1.0, 0.3]),
            (7, 3.0, [0.3, 1.0]),
        ];
        let p = problem(
            &gs,
            Constraints {
                min_speeds: 2,
                per_speed: 2,
                sections: 0,
                max_repeats: 1,
            },
        );
        let (counts, _) = p.choose(4, Criterion::DOptimal).unwrap();
        assert_eq!(counts, vec![1, 1, 0, 1, 1]);
        // Five strikes fit (every candidate once), six do not.
        assert!(p.choose(5, Criterion::DOptimal).is_ok());
        let e = p.choose(6, Criterion::DOptimal).unwrap_err();
        assert!(
            e.to_string().contains("more than the candidates can take"),
            "{e}"
        );
    }

    #[test]
    fn a_budget_or_candidates_that_cannot_meet_the_constraints_are_refused() {
        let gs = [(1, 1.0, [1.0, 0.0]), (5, 1.0, [0.0, 1.0])];
        let p = problem(&gs, Constraints::default());
        let e = p.choose(10, Criterion::DOptimal).unwrap_err();
        assert!(e.to_string().contains("min_speeds = 2"), "{e}");
        let gs = [
            (1, 1.0, [1.0, 0.0]),
            (2, 2.0, [0.0, 1.0]),
            (3, 2.0, [1.0, 1.0]),
        ];
        let p = problem(&gs, Constraints::default());
        let e = p.choose(10, Criterion::DOptimal).unwrap_err();
        assert!(e.to_string().contains("section 2"), "{e}");
        let gs = [
            (1, 1.0, [1.0, 0.0]),
            (5, 2.0, [0.0, 1.0]),
            (9, 2.0, [1.0, 1.0]),
        ];
        let p = problem(&gs, Constraints::default());
        let e = p.choose(3, Criterion::DOptimal).unwrap_err();
        assert!(e.to_string().contains("at least 4"), "{e}");
        assert!(p.choose(4, Criterion::DOptimal).is_ok());
    }
}
