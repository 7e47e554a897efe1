//! Systematics the data cannot reveal: the pixel size's relative error
//! (`observables.displacement_scale`) is exactly a faster striker and a softer bead
//! (docs/model.md, "Scaling symmetry"), so only its prior limits it, and the fit reports
//! how much of each interval it carries.

mod common;

use beadfit::calibrate::fit::run_fit;
use beadfit::calibrate::study::Study;
use beadfit::dataset::{write_observations, Observation, ObservationKind, Observations};
use beadfit::forward::{ForwardModel, Sampling};
use beadfit::setup::Setup;

const E_TRUE: f64 = 2.0e9;
const V_TRUE: f64 = 1.3;

/// Twelve polymer beads against a wall of the same polymer, so that every modulus of
/// the chain scales together (a wall of another material breaks the symmetry there).
fn setup() -> Setup {
    let text = format!(
        r#"
name = "polymer12"
[[material]]
name = "polymer"
density = 1200.0
youngs_modulus = {E_TRUE}
poisson_ratio = 0.4
[[damping]]
pair = ["polymer", "polymer"]
alpha = 0.25
[chain]
beads = 12
radius = 9.525e-3
material = "polymer"
[striker]
velocity = {V_TRUE}
[wall]
material = "polymer"
[simulation]
duration = 2.0e-3
rtol = 1e-10
atol = 1e-10
forward_tolerance = 1e-10
"#
    );
    Setup::from_toml_str(&text, "polymer12.toml").unwrap()
}

/// Arrivals and peak forces of every contact the model measures (near the wall the
/// reflection overtakes the incident pulse), and the lead beads' peak displacements.
fn template(setup: &Setup) -> Observations {
    let all: Vec<usize> = (1..=12).collect();
    let contacts = common::measurable_contacts(setup, &all);
    assert!(contacts.len() >= 9, "measured contacts {contacts:?}");
    let obs = common::virtual_observations(setup, &contacts, &[2, 3]);
    let rows: Vec<Observation> = obs
        .iter()
        .filter(|o| o.kind != ObservationKind::TimeToPeak)
        .copied()
        .collect();
    Observations::new(rows, setup.n_beads()).unwrap()
}

const TARGETS: [&str; 3] = [
    "material.polymer.youngs_modulus",
    "striker.velocity",
    "observables.displacement_scale",
];

/// A camera whose displacements are `c` times the true ones sees exactly what a correct
/// camera sees of a striker `c` times faster on beads of modulus `E / sqrt(c)`: every
/// prediction (arrivals, peak forces from the measured approach with the nominal Hertz
/// constant, peak displacements) agrees to the forward model's accuracy, for `c` 2 %
/// either way; and the scale itself moves forces by `c^(3/2)` and displacements by `c`.
#[test]
fn a_pixel_size_error_is_exactly_a_faster_striker_and_a_softer_bead() {
    let s = setup();
    let obs = template(&s);
    let targets: Vec<String> = TARGETS.iter().map(|t| t.to_string()).collect();
    let model = ForwardModel::new(s.clone(), targets, &obs, Sampling::default()).unwrap();
    let base = model.predict(&[E_TRUE, V_TRUE, 1.0]).unwrap();
    for c in [0.98, 1.02] {
        let scaled = model.predict(&[E_TRUE, V_TRUE, c]).unwrap();
        let equivalent = model
            .predict(&[E_TRUE / c.sqrt(), c * V_TRUE, 1.0])
            .unwrap();
        for ((o, (a, b)), v0) in obs.iter().zip(scaled.iter().zip(&equivalent)).zip(&base) {
            let rel = (a - b).abs() / b.abs();
            assert!(
                rel < 1e-6,
                "c = {c}: {} {}: {a} against {b} (relative {rel:e})",
                o.kind,
                o.index
            );
            let factor = match o.kind {
                ObservationKind::PeakForce => c * c.sqrt(),
                ObservationKind::PeakDisplacement => c,
                _ => 1.0,
            };
            let rel = (a - factor * v0).abs() / v0.abs();
            assert!(
                rel < 1e-12,
                "c = {c}: {} {}: {a} against {v0} x {factor}",
                o.kind,
                o.index
            );
        }
    }
}

fn fit_with(dir: &std::path::Path, scale: &str) -> beadfit::calibrate::fit::FitReport {
    let s = setup();
    std::fs::write(dir.join("setup.toml"), s.to_toml_string()).unwrap();
    // Noise-free data with the sigmas of the reference datasets (arrivals 0.1 us, peak
    // forces 0.4 %): the data alone pin E to about 0.025 %, twenty times below the
    // systematic's reach. (With sigmas at the forward model's accuracy, 10 ns and 1e-4,
    // the fit's finite-difference curvature, taken across the peak operator's
    // piecewise-smooth sample selection, no longer cancels exactly along the
    // degenerate direction and reports E's sd as 0.18 % instead of 0.5 %.)
    let obs = template(&s);
    let rows: Vec<Observation> = obs
        .iter()
        .map(|o| Observation {
            sigma: match o.kind {
                ObservationKind::ArrivalTime => 1e-7,
                ObservationKind::PeakForce => 4e-3 * o.value,
                _ => 1e-7,
            },
            ..*o
        })
        .collect();
    write_observations(
        &dir.join("observations.csv"),
        &Observations::new(rows, s.n_beads()).unwrap(),
    )
    .unwrap();
    let text = format!(
        r#"name = "systematics"
setup = "setup.toml"
observations = "observations.csv"
[[parameter]]
target = "material.polymer.youngs_modulus"
bounds = [5.0e8, 1.0e10]
prior = {{ distribution = "lognormal", median = 3.0e9, sigma = 1.0 }}
[[parameter]]
target = "striker.velocity"
bounds = [0.5, 2.5]
prior = {{ distribution = "normal", mean = 1.3, sd = 0.1 }}
{scale}
[fit]
starts = 1
"#
    );
    std::fs::write(dir.join("study.toml"), text).unwrap();
    run_fit(&Study::from_path(dir.join("study.toml")).unwrap()).unwrap()
}

/// With the pixel scale known to 1 % (a normal prior, a systematic), E's interval is
/// about 0.5 % wide in sd, as the symmetry says (E / sqrt(c)), and nearly all of its
/// variance is the systematic's; the same data with the scale taken as exact claim an
/// sd twenty times smaller. The striker speed takes the scale's 1 % (V / c).
#[test]
fn the_fit_reports_the_share_of_each_interval_a_systematic_carries() {
    let dir = tempfile::tempdir().unwrap();
    let with = fit_with(
        dir.path(),
        "[[parameter]]\ntarget = \"observables.displacement_scale\"\nbounds = [0.9, 1.1]\n\
         prior = { distribution = \"normal\", mean = 1.0, sd = 0.01 }\nsystematic = true\n",
    );
    let without = fit_with(dir.path(), "");
    let get = |f: &beadfit::calibrate::fit::FitReport, t: &str| {
        f.parameters.iter().find(|p| p.target == t).unwrap().clone()
    };
    let e = get(&with, TARGETS[0]);
    let v = get(&with, TARGETS[1]);
    let e0 = get(&without, TARGETS[0]);
    println!(
        "E: sd {:.3e} relative with the scale's prior, {:.3e} without; V: {:.3e}; shares {:?}",
        e.sd / e.estimate,
        e0.sd / e0.estimate,
        v.sd / v.estimate,
        with.systematics
    );
    assert!((e.estimate / E_TRUE - 1.0).abs() < 0.1 * e.sd / E_TRUE);
    assert!(
        (0.0045..0.0055).contains(&(e.sd / e.estimate)),
        "E's relative sd {}",
        e.sd / e.estimate
    );
    assert!(
        (0.009..0.011).contains(&(v.sd / v.estimate)),
        "V's relative sd {}",
        v.sd / v.estimate
    );
    assert!(
        e0.sd < 0.1 * e.sd,
        "without the systematic: {} vs {}",
        e0.sd,
        e.sd
    );
    assert!(without.systematics.is_empty());
    let share = with
        .systematics
        .iter()
        .find(|s| s.target == TARGETS[0])
        .unwrap();
    assert!(share.share > 0.99, "E's share {}", share.share);
    assert_eq!(share.each.len(), 1);
    assert_eq!(share.each[0].0, TARGETS[2]);
    assert!(with.systematics.iter().all(|s| s.target != TARGETS[2]));
}
