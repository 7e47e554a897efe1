//! Per-recording predictions (docs/model.md, "The experiment's protocol"): the fast frame
//! reader agrees with the general one, the trigger lookup with a direct scan, and one
//! rescaled solve with independent solves at each strike's speed.

use beadfit::dataset::{Observation, ObservationKind, Observations};
use beadfit::forward::{ForwardModel, Sampling};
use beadfit::protocol::{RecordingsModel, RecordingsSettings};
use beadfit::scaling::ReferenceMotion;
use beadfit::setup::Sensor;
use beadfit::setup::Setup;
use beadfit::simulate::SimulationSettings;

/// Twelve PTFE beads against a steel wall, with a steel bead at n = 7 (mixed materials).
fn chain(velocity: f64) -> Setup {
    let toml = format!(
        r#"
name = "protocol_test"
[[material]]
name = "ptfe"
density = 2151.0
youngs_modulus = 856.4e6
poisson_ratio = 0.46
[[material]]
name = "steel"
density = 7780.0
youngs_modulus = 210e9
poisson_ratio = 0.28
[[damping]]
pair = ["ptfe", "ptfe"]
alpha = 0.3
[[damping]]
pair = ["ptfe", "steel"]
alpha = 0.12
[chain]
beads = 12
radius = 9.525e-3
material = "ptfe"
[[chain.bead]]
index = 7
material = "steel"
[striker]
velocity = {velocity}
[wall]
material = "steel"
[simulation]
duration = 3.0e-3
rtol = 1e-10
atol = 1e-10
forward_tolerance = 1e-10
"#
    );
    Setup::from_toml_str(&toml, "protocol_test.toml").unwrap()
}

fn obs(kind: ObservationKind, index: usize) -> Observation {
    Observation {
        kind,
        index,
        value: 0.0,
        sigma: 1.0,
    }
}

/// One recording per interface 2, 5, 9 (beads n and n + 1), each with the arrival and
/// peak force of its contact and both beads' displacement peaks.
fn design(n_beads: usize) -> Observations {
    let mut items = Vec::new();
    for iface in [2usize, 5, 9] {
        let name = format!("interface_{iface:02}");
        items.push((name.clone(), obs(ObservationKind::ArrivalTime, iface)));
        items.push((name.clone(), obs(ObservationKind::PeakForce, iface)));
        items.push((name.clone(), obs(ObservationKind::PeakDisplacement, iface)));
        items.push((name, obs(ObservationKind::PeakDisplacement, iface + 1)));
    }
    Observations::with_recordings(items, n_beads).unwrap()
}

/// Frames at `origin + k dt`, instantaneous.
fn grid(origin: f64, dt: f64, frames: usize) -> beadfit::scaling::FrameGrid {
    beadfit::scaling::FrameGrid {
        origin,
        dt,
        frames,
        exposure: 0.0,
    }
}

#[test]
fn the_fast_frame_reader_equals_the_operator_on_the_general_interpolation() {
    use beadfit::observe::{incident_pulse, peak_parabolic, Series};
    let setup = chain(1.3);
    let c = beadfit::chain::Chain::from_setup(&setup).unwrap();
    let settings = SimulationSettings {
        duration: 3.0e-3,
        output_interval: 1.0 / (8.0 * 111_111.0),
        ..setup.spec().simulation
    };
    let reference = ReferenceMotion::simulate(&c, &settings).unwrap();
    let motion = reference.at_speed(1.6).unwrap();
    let dt = 1.0 / 111_111.0;
    let origin = 3.7e-6;
    let frames = 250;
    let times: Vec<f64> = (0..frames).map(|k| origin + k as f64 * dt).collect();
    let beads = [5usize, 6];
    let ratio = vec![1.0; 12];
    let obs_settings = setup.spec().observables;
    let fast = motion
        .frame_observables(&beads, grid(origin, dt, frames), &obs_settings, &ratio)
        .unwrap();
    // The same operator by hand on the general (every-bead) interpolation: displacements
    // from the first frame, the elastic Hertz force of their overlap (paper eq. 4).
    let from_first = |b: usize| {
        let u = motion.displacement_series(b, &times).unwrap();
        u.iter().map(|x| x - u[0]).collect::<Vec<f64>>()
    };
    let (u5, u6) = (from_first(5), from_first(6));
    let force: Vec<f64> = u5
        .iter()
        .zip(&u6)
        .map(|(a, b)| {
            let d = a - b;
            if d > 0.0 {
                c.hertz[4] * d * d.sqrt()
            } else {
                0.0
            }
        })
        .collect();
    fn series(values: &[f64], dt: f64) -> Series<'_> {
        Series {
            t0: 0.0,
            dt,
            values,
        }
    }
    let pulse = incident_pulse(series(&force, dt), &obs_settings).unwrap();
    let f = fast.contacts[4].unwrap();
    assert!(
        (f.arrival_time - pulse.arrival_time).abs() < 1e-15,
        "{f:?} {pulse:?}"
    );
    assert!((f.peak_force - pulse.peak).abs() < 1e-12 * pulse.peak);
    for (b, u) in [(5, &u5), (6, &u6)] {
        let (p, q) = (
            fast.peaks[b - 1].unwrap(),
            peak_parabolic(series(u, dt)).unwrap(),
        );
        assert!((p.0 - q.0).abs() < 1e-15 && (p.1 - q.1).abs() < 1e-15);
    }
    // On a clock starting at the trigger instead of the first frame: times shift.
    let on_clock = motion
        .observables(&beads, &times, 1.0e-6, &obs_settings, &ratio)
        .unwrap();
    let g = on_clock.contacts[4].unwrap();
    assert!((g.arrival_time - (f.arrival_time + origin - 1.0e-6)).abs() < 1e-15);
    // Bead 5 alone: no contact is seen, its peak still is.
    let one = motion
        .frame_observables(&[5], grid(origin, dt, frames), &obs_settings, &ratio)
        .unwrap();
    assert!(one.contacts.iter().all(Option::is_none));
    assert!(one.peaks[4].is_some());
}

#[test]
fn a_frame_is_the_mean_displacement_over_its_exposure() {
    // Known answer: the mean of the motion over each frame's exposure window, by a
    // fine midpoint sum of the general interpolation (2,000 instants per window).
    let setup = chain(1.3);
    let c = beadfit::chain::Chain::from_setup(&setup).unwrap();
    let settings = SimulationSettings {
        duration: 2.0e-3,
        output_interval: 1.0 / (8.0 * 111_111.0),
        ..setup.spec().simulation
    };
    let reference = ReferenceMotion::simulate(&c, &settings).unwrap();
    let motion = reference.at_speed(1.6).unwrap();
    let (dt, origin, frames, exposure) = (1.0 / 111_111.0, 3.7e-6, 150, 4.5e-6);
    let beads = [5usize, 6];
    let averaged = motion
        .frame_displacements(&beads, origin, dt, frames, exposure)
        .unwrap();
    let instant = motion
        .frame_displacements(&beads, origin, dt, frames, 0.0)
        .unwrap();
    let m = 2000;
    let mut largest_effect: f64 = 0.0;
    for (j, &b) in beads.iter().enumerate() {
        let times: Vec<f64> = (0..frames).map(|k| origin + k as f64 * dt).collect();
        let at = motion.displacement_series(b, &times).unwrap();
        let scale = at.iter().fold(0.0_f64, |a, x| a.max(x.abs()));
        // An instantaneous exposure is the instant itself (to rounding: the fast
        // reader locates frames on its own).
        for (x, y) in instant[j].iter().zip(&at) {
            assert!((x - y).abs() <= 1e-12 * scale, "{x} vs {y}");
        }
        for (k, &t) in times.iter().enumerate() {
            let window: Vec<f64> = (0..m)
                .map(|i| t - 0.5 * exposure + (i as f64 + 0.5) * exposure / m as f64)
                .collect();
            let mean = motion
                .displacement_series(b, &window)
                .unwrap()
                .iter()
                .sum::<f64>()
                / m as f64;
            assert!(
                (averaged[j][k] - mean).abs() <= 1e-6 * scale,
                "bead {b} frame {k}: {} vs {mean}",
                averaged[j][k]
            );
            largest_effect = largest_effect.max((at[k] - mean).abs() / scale);
        }
    }
    // The exposure's effect is ten times the check's tolerance: the check above would
    // tell an exposure ignored from one averaged.
    assert!(largest_effect > 10.0 * 1e-6, "{largest_effect}");
}

#[test]
fn the_trigger_is_the_first_sample_of_a_fine_scan_to_reach_the_threshold() {
    let setup = chain(1.3);
    let c = beadfit::chain::Chain::from_setup(&setup).unwrap();
    let settings = SimulationSettings {
        duration: 1.0e-3,
        output_interval: 1.0 / (8.0 * 111_111.0),
        ..setup.spec().simulation
    };
    let reference = ReferenceMotion::simulate(&c, &settings).unwrap();
    for (v, threshold) in [(1.3, 5.0), (0.9, 20.0), (1.7, 1.0)] {
        let motion = reference.at_speed(v).unwrap();
        let t = motion
            .first_reaching(Sensor::default(), threshold)
            .unwrap()
            .unwrap();
        // A direct scan every 1 ns of the sensor's reading: the mean of the total forces
        // of contacts 1 and 2, the struck bead's two sides.
        let grid: Vec<f64> = (0..400_000).map(|j| j as f64 * 1e-9).collect();
        let f1 = motion.force_series(1, &grid).unwrap();
        let f2 = motion.force_series(2, &grid).unwrap();
        let j = f1
            .iter()
            .zip(&f2)
            .position(|(a, b)| 0.5 * (a + b) >= threshold)
            .unwrap();
        assert!(
            grid[j] - 1e-9 <= t && t <= grid[j] + 1e-15,
            "v {v}, threshold {threshold}: bisection {t}, scan {}",
            grid[j]
        );
    }
}

#[test]
fn one_rescaled_solve_predicts_every_strike_as_its_own_solve_does() {
    let v0 = 1.3;
    let setup = chain(v0);
    let design = design(12);
    let model = RecordingsModel::new(
        setup.clone(),
        vec![],
        &design,
        Sampling::default(),
        RecordingsSettings {
            fastest: Some(2.0 * v0),
            ..RecordingsSettings::default()
        },
    )
    .unwrap();
    let solve = model.solve(&[]).unwrap();
    for v in [v0, 0.8 * v0, 2.0 * v0] {
        // An independent solve at v, sampled from impact by the same-strike model.
        let mut at_v = setup.clone();
        at_v.set("striker.velocity", v).unwrap();
        for plan in model.plans() {
            let rows: Vec<Observation> = plan.requests.iter().map(|&(k, i)| obs(k, i)).collect();
            let single = Observations::new(rows, 12).unwrap();
            let direct = ForwardModel::new(at_v.clone(), vec![], &single, Sampling::default())
                .unwrap()
                .predict(&[])
                .unwrap();
            let rescaled = solve.predict(plan, v, 0.0).unwrap();
            for ((&(kind, index), d), r) in plan.requests.iter().zip(&direct).zip(&rescaled) {
                let tol = match kind {
                    ObservationKind::ArrivalTime => 1e-9,
                    _ => 2e-6 * d.abs(),
                };
                assert!(
                    (d - r).abs() <= tol,
                    "v {v}, {} {index}: direct {d}, rescaled {r}",
                    kind.as_str()
                );
            }
        }
    }
}

#[test]
fn a_later_clock_shifts_recorded_times_and_the_trigger_is_sooner_for_a_faster_strike() {
    let setup = chain(1.3);
    let design = design(12);
    let model = RecordingsModel::new(
        setup,
        vec![],
        &design,
        Sampling::default(),
        RecordingsSettings::default(),
    )
    .unwrap();
    let solve = model.solve(&[]).unwrap();
    let plan = &model.plans()[1];
    let dt = model.frame_interval();
    // A whole number of frames later: the same samples, recorded 3 frames earlier.
    let a = solve.predict(plan, 1.2, 0.0).unwrap();
    let b = solve.predict(plan, 1.2, 3.0 * dt).unwrap();
    assert!((a[0] - 3.0 * dt - b[0]).abs() < 1e-12, "{} {}", a[0], b[0]);
    assert!((a[1] - b[1]).abs() < 1e-12 * a[1]);
    let slow = solve.trigger_delay(1.0, 5.0).unwrap();
    let fast = solve.trigger_delay(1.3, 5.0).unwrap();
    assert!(fast < slow && fast > 0.0, "{fast} {slow}");
    assert_eq!(solve.trigger_delay(1.3, 0.0).unwrap(), 0.0);
    // A threshold above every force of the sensor is refused, not a silent zero.
    assert!(solve.trigger_delay(1.3, 1e9).is_err());
}

/// The chain of [`chain`] with a law or property that breaks the speed scaling.
fn unscalable(velocity: f64, which: &str) -> Setup {
    let base = chain(velocity).to_toml_string();
    let text = match which {
        // Kuwabara-Kono damping with about the same restitution at 1.3 m/s.
        "kuwabara_kono" => base
            .replace("alpha = 0.3", "gamma = 3.3e-5")
            .replace("alpha = 0.12", "gamma = 1.0e-5")
            .replacen("[chain]", "[contact]\nlaw = \"kuwabara_kono\"\n\n[chain]", 1),
        // Tsuji with E and alpha power laws of the speed.
        _ => format!(
            "{base}\n[speed_dependence]\nreference_speed = 1.3\nexponents = {{ \"material.ptfe.youngs_modulus\" = 0.15, \"damping.ptfe.ptfe.alpha\" = 0.25 }}\n"
        ),
    };
    Setup::from_toml_str(&text, "protocol_test.toml").unwrap()
}

#[test]
fn a_lattice_of_solves_predicts_unscalable_strikes_as_their_own_solves_do() {
    let v0 = 1.3;
    let design = design(12);
    for which in ["kuwabara_kono", "speed_dependence"] {
        let setup = unscalable(v0, which);
        let model = RecordingsModel::new(
            setup.clone(),
            vec![],
            &design,
            Sampling::default(),
            RecordingsSettings::default(),
        )
        .unwrap();
        let solve = model.solve(&[]).unwrap();
        assert!(solve.is_lattice());
        let mut worst = [0.0f64; 2];
        // Off the lattice's nodes (spacing 0.1 in ln V from 1.3 m/s).
        for v in [0.83, 1.17, 1.61, 2.3] {
            let mut at_v = setup.clone();
            at_v.set("striker.velocity", v).unwrap();
            for plan in model.plans() {
                let rows: Vec<Observation> =
                    plan.requests.iter().map(|&(k, i)| obs(k, i)).collect();
                let single = Observations::new(rows, 12).unwrap();
                let direct = ForwardModel::new(at_v.clone(), vec![], &single, Sampling::default())
                    .unwrap()
                    .predict(&[])
                    .unwrap();
                let lattice = solve.predict(plan, v, 0.0).unwrap();
                for ((&(kind, index), d), r) in plan.requests.iter().zip(&direct).zip(&lattice) {
                    let (err, tol) = match kind {
                        ObservationKind::ArrivalTime => ((d - r).abs(), 2e-9),
                        // Measured: up to 5e-7 (Kuwabara-Kono), 1.4e-5 (E and alpha
                        // power laws of the speed, exponents 0.15 and 0.25).
                        _ => ((d - r).abs() / d.abs(), 3e-5),
                    };
                    let slot = usize::from(kind != ObservationKind::ArrivalTime);
                    worst[slot] = worst[slot].max(err);
                    if std::env::var("SHOW").is_ok() {
                        println!("{which} v {v} {} {index}: {err:.2e}", kind.as_str());
                        continue;
                    }
                    assert!(
                        err <= tol,
                        "{which}, v {v}, {} {index}: direct {d}, lattice {r}",
                        kind.as_str()
                    );
                }
            }
            // The trigger delay: against a scan of the strike's own solve.
            let direct = ReferenceMotion::simulate(
                &beadfit::chain::Chain::from_setup(&at_v).unwrap(),
                &SimulationSettings {
                    output_interval: 1e-8,
                    duration: 6e-5,
                    ..at_v.spec().simulation
                },
            )
            .unwrap()
            .at_speed(v)
            .unwrap()
            .first_reaching(Sensor::default(), 5.0)
            .unwrap()
            .unwrap();
            let lattice = solve.trigger_delay(v, 5.0).unwrap();
            assert!(
                (direct - lattice).abs() < 2e-9,
                "{which}, v {v}: trigger {direct} vs {lattice}"
            );
        }
        println!(
            "{which}: worst arrival error {:.2e} s, worst relative error {:.2e}, {} solves",
            worst[0],
            worst[1],
            solve.solves()
        );
        // The speed sensitivity against central differences of the prediction (a
        // strike of the continuously sampled motion: the clock at impact).
        let plan = &model.plans()[1];
        let v = 1.45;
        let p = solve.predict(plan, v, 0.0).unwrap();
        let sv = solve.speed_sensitivity(plan, &p, v, 0.0).unwrap();
        let h = 1e-4 * v;
        let (hi, lo) = (
            solve.predict(plan, v + h, 0.0).unwrap(),
            solve.predict(plan, v - h, 0.0).unwrap(),
        );
        for (i, ((a, b), s)) in hi.iter().zip(&lo).zip(&sv).enumerate() {
            let fd = (a - b) / (2.0 * h);
            assert!(
                (fd - s).abs() < 0.02 * fd.abs(),
                "{which}, row {i}: finite difference {fd}, sensitivity {s}"
            );
        }
    }
}
