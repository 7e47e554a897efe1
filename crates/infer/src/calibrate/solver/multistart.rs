//! Multi-start: the bounded LM fit from several start points, in parallel, keeping the
//! best. The caller draws the starts (from the priors, with its own seeded RNG);
//! [`uniform_starts`] is a helper for the simplest case.

use super::error::SolverError;
use super::problem::{Bounds, ResidualProblem};
use super::settings::SolverSettings;
use super::{fit_bounded, FitOutcome};
use rand::Rng;
use rayon::prelude::*;

/// All fits of a multi-start, in the order of the starts, and the best one.
#[derive(Debug)]
pub struct MultiStartOutcome {
    /// Index (into the starts) of the fit with the lowest `χ²`; ties go to the lower index.
    pub best_index: usize,
    /// A copy of that fit.
    pub best: FitOutcome,
    /// One entry per start, in the order given: the fit, or why it could not be made
    /// (e.g. the simulation failed at that start).
    pub outcomes: Vec<Result<FitOutcome, SolverError>>,
}

/// Runs [`fit_bounded`] from every start (in parallel with rayon; each fit also evaluates
/// its Jacobian columns in parallel) and returns all outcomes in start order plus the best.
///
/// The result does not depend on the number of threads: each fit is deterministic and the
/// outcomes are placed by start index.
///
/// # Errors
/// [`SolverError::NoStarts`] for an empty list; invalid settings or bounds (checked once,
/// before any fit); the first fatal error (by start index) of any fit — a fatal error
/// aborts the whole multi-start, since another start would meet it too;
/// [`SolverError::AllStartsFailed`] if no start produced a fit.
pub fn multi_start<P: ResidualProblem + ?Sized>(
    problem: &P,
    bounds: &Bounds,
    starts: Vec<Vec<f64>>,
    settings: &SolverSettings,
) -> Result<MultiStartOutcome, SolverError> {
    if starts.is_empty() {
        return Err(SolverError::NoStarts);
    }
    settings.validate()?;
    if bounds.len() != problem.n_params() {
        return Err(SolverError::DimensionMismatch {
            what: "bounds",
            expected: problem.n_params(),
            got: bounds.len(),
        });
    }
    let outcomes: Vec<Result<FitOutcome, SolverError>> = starts
        .par_iter()
        .map(|x0| fit_bounded(problem, x0, bounds, settings))
        .collect();

    if let Some(pos) = outcomes
        .iter()
        .position(|o| o.as_ref().is_err_and(SolverError::is_fatal))
    {
        let mut outcomes = outcomes;
        return Err(match outcomes.swap_remove(pos) {
            Err(e) => e,
            Ok(_) => SolverError::Framework {
                message: "inconsistent multi-start bookkeeping".to_string(),
            },
        });
    }

    let mut best: Option<(usize, f64)> = None;
    for (i, o) in outcomes.iter().enumerate() {
        if let Ok(fit) = o {
            if best.is_none_or(|(_, c)| fit.chi_square < c) {
                best = Some((i, fit.chi_square));
            }
        }
    }
    match best {
        Some((best_index, _)) => {
            let best = match &outcomes[best_index] {
                Ok(fit) => fit.clone(),
                Err(_) => {
                    return Err(SolverError::Framework {
                        message: "inconsistent multi-start bookkeeping".to_string(),
                    })
                }
            };
            Ok(MultiStartOutcome {
                best_index,
                best,
                outcomes,
            })
        }
        None => {
            let count = outcomes.len();
            let first = outcomes
                .into_iter()
                .next()
                .and_then(Result::err)
                .unwrap_or(SolverError::NoStarts);
            Err(SolverError::AllStartsFailed {
                count,
                first: Box::new(first),
            })
        }
    }
}

/// Draws `count` starts uniformly in the box, start by start and parameter by parameter
/// (`rng.random_range(lower_j..upper_j)`), so a seeded RNG gives reproducible starts.
///
/// # Errors
/// [`SolverError::InfiniteBound`] if a bound is infinite (or the box too wide for `f64`).
pub fn uniform_starts(
    bounds: &Bounds,
    count: usize,
    rng: &mut impl Rng,
) -> Result<Vec<Vec<f64>>, SolverError> {
    for (index, (&l, &u)) in bounds.lower().iter().zip(bounds.upper()).enumerate() {
        if !(l.is_finite() && u.is_finite() && (u - l).is_finite()) {
            return Err(SolverError::InfiniteBound { index });
        }
    }
    Ok((0..count)
        .map(|_| {
            bounds
                .lower()
                .iter()
                .zip(bounds.upper())
                .map(|(&l, &u)| rng.random_range(l..u))
                .collect()
        })
        .collect())
}
