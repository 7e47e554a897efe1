//! Shared harness: reference densities with known moments, a runner, and Monte Carlo error
//! checks whose standard errors come from the ESS the diagnostics estimate.

use std::ops::ControlFlow;

use crate::sample::diagnostics::{ess_mean, mean, sd, Series};
use crate::sample::{
    ColumnNames, Evaluation, Initialization, LogDensity, LogDensityError, MemoryStorage, RunConfig,
    RunReport, Sampler,
};

/// Zero-mean bivariate normal with unit variances and correlation `rho`.
pub(super) struct CorrelatedGaussian {
    pub rho: f64,
}

impl LogDensity for CorrelatedGaussian {
    fn dim(&self) -> usize {
        2
    }
    fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
        let r = self.rho;
        let q = (x[0] * x[0] - 2.0 * r * x[0] * x[1] + x[1] * x[1]) / (1.0 - r * r);
        Ok((-0.5 * q).into())
    }
}

/// Haario et al. (1999/2001) twisted Gaussian: with `y1 = x1`, `y2 = x2 + b (x1^2 - 100)`,
/// `(y1, y2) ~ N(0, diag(100, 1))`. So `E x1 = 0`, `var x1 = 100`, `E x2 = 0` and
/// `var x2 = 1 + b^2 var(y1^2) = 1 + 2 b^2 100^2` (= 19 for `b = 0.03`).
pub(super) struct Banana {
    pub b: f64,
}

impl Banana {
    pub fn var_x2(&self) -> f64 {
        1.0 + 2.0 * self.b * self.b * 1.0e4
    }
}

impl LogDensity for Banana {
    fn dim(&self) -> usize {
        2
    }
    fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
        let y2 = x[1] + self.b * (x[0] * x[0] - 100.0);
        Ok((-0.5 * (x[0] * x[0] / 100.0 + y2 * y2)).into())
    }
}

/// Runs a sampler into memory and returns the storage and the report.
pub(super) fn run_memory<D: LogDensity>(
    density: &D,
    config: RunConfig,
    init: &Initialization<'_>,
    names: ColumnNames,
) -> (MemoryStorage, RunReport) {
    let mut sampler = Sampler::new(density, config, init).expect("sampler");
    let mut storage = MemoryStorage::new(names);
    let report = sampler
        .run(&mut storage, |_| ControlFlow::Continue(()))
        .expect("run");
    (storage, report)
}

/// Names `x0, x1, ...`.
pub(super) fn names(dim: usize) -> ColumnNames {
    ColumnNames::new((0..dim).map(|i| format!("x{i}")), Vec::<String>::new())
}

/// Estimate of `E[g]` from a series of `g` values, with its Monte Carlo standard error
/// `sd / sqrt(ess_mean)`.
pub(super) struct McEstimate {
    pub estimate: f64,
    pub mcse: f64,
    pub ess: f64,
}

pub(super) fn mc_estimate(values: &[f64], like: &Series<'_>) -> McEstimate {
    let s = Series::new(values, like.chains(), like.walkers(), like.steps()).unwrap();
    let ess = ess_mean(&s);
    McEstimate {
        estimate: mean(values),
        mcse: sd(values) / ess.sqrt(),
        ess,
    }
}

/// Asserts `|estimate - truth| <= k * mcse` and returns the standardized error.
pub(super) fn assert_within(what: &str, e: &McEstimate, truth: f64, k: f64) -> f64 {
    let z = (e.estimate - truth) / e.mcse;
    assert!(
        z.abs() <= k,
        "{what}: estimate {} vs truth {truth}: {z:.2} MC standard errors (mcse {}, ess {:.0})",
        e.estimate,
        e.mcse,
        e.ess
    );
    z
}
