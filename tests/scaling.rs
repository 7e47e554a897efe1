//! Metamorphic test of the striker-speed scaling symmetry (docs/model.md, "Scaling
//! symmetry"): two independent solves at V and 2V agree after rescaling.

use beadfit::scaling::{
    scaling_obstacles, speed_scaling_applies, ReferenceMotion, ScalingError, StrikeSet,
};
use beadfit::setup::Setup;
use beadfit::simulate::{simulate, SimulationSettings};

/// Ten beads: chrome steel with a PTFE impurity at n = 5 and a larger steel bead at
/// n = 8 (mixed materials, radii and per-pair alpha), against a stainless-steel wall.
fn mixed_chain(velocity: f64, extra: &str) -> Setup {
    let toml = format!(
        r#"
name = "mixed"
[[material]]
name = "chrome_steel"
density = 7780.0
youngs_modulus = 210e9
poisson_ratio = 0.28
[[material]]
name = "ptfe"
density = 2151.0
youngs_modulus = 856.4e6
poisson_ratio = 0.46
[[material]]
name = "stainless_steel"
density = 8000.0
youngs_modulus = 193e9
poisson_ratio = 0.30
[[damping]]
pair = ["chrome_steel", "chrome_steel"]
alpha = 0.05
[[damping]]
pair = ["chrome_steel", "ptfe"]
alpha = 0.118
[chain]
beads = 10
radius = 9.525e-3
material = "chrome_steel"
{extra}
[[chain.bead]]
index = 5
material = "ptfe"
[[chain.bead]]
index = 8
radius = 1.2e-2
[striker]
velocity = {velocity}
[wall]
material = "stainless_steel"
[simulation]
rtol = 1e-13
atol = 1e-13
"#
    );
    Setup::from_toml_str(&toml, "mixed.toml").unwrap()
}

fn settings(duration: f64, interval: f64) -> SimulationSettings {
    SimulationSettings {
        duration,
        output_interval: interval,
        ..mixed_chain(1.0, "").spec().simulation
    }
}

fn max_abs(v: impl IntoIterator<Item = f64>) -> f64 {
    v.into_iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// Largest differences, relative to the largest value of each quantity over the run,
/// between `direct` (a solve at `v`) and `motion` (a rescaled solve) at `direct`'s
/// sample times: (displacement, velocity, total force, elastic force).
fn differences(
    motion: &beadfit::scaling::StrikeMotion<'_>,
    direct: &beadfit::simulate::Trajectory,
) -> [f64; 4] {
    let n = direct.n;
    let times = &direct.time;
    let (mut du, mut dv, mut df, mut de) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for i in 0..n {
        let u = motion.displacement_series(i + 1, times).unwrap();
        du = du.max(max_abs(
            u.iter()
                .zip(direct.column(&direct.displacement, i))
                .map(|(a, b)| a - b),
        ));
        let f = motion.force_series(i + 1, times).unwrap();
        df = df.max(max_abs(
            f.iter()
                .zip(direct.column(&direct.force, i))
                .map(|(a, b)| a - b),
        ));
        let fe = motion.elastic_force_series(i + 1, times).unwrap();
        de = de.max(max_abs(
            fe.iter()
                .zip(direct.column(&direct.elastic_force, i))
                .map(|(a, b)| a - b),
        ));
    }
    let (mut u, mut w) = (vec![0.0; n], vec![0.0; n]);
    for (j, &t) in times.iter().enumerate() {
        motion.state(t, &mut u, &mut w).unwrap();
        dv = dv.max(max_abs(
            w.iter()
                .zip(&direct.velocity[j * n..(j + 1) * n])
                .map(|(a, b)| a - b),
        ));
    }
    let f_scale = max_abs(direct.force.iter().copied());
    [
        du / max_abs(direct.displacement.iter().copied()),
        dv / max_abs(direct.velocity.iter().copied()),
        df / f_scale,
        de / f_scale,
    ]
}

#[test]
fn solves_at_v_and_2v_agree_after_rescaling() {
    let (v, v2) = (1.0, 2.0);
    let slow = beadfit::chain::Chain::from_setup(&mixed_chain(v, "")).unwrap();
    let fast = beadfit::chain::Chain::from_setup(&mixed_chain(v2, "")).unwrap();
    assert!(speed_scaling_applies(&slow));
    // The independent solve at 2V, sampled every 0.25 us over 0.8 ms.
    let h2 = 2.5e-7;
    let direct = simulate(&fast, &settings(0.8e-3, h2)).unwrap();
    let n = fast.len();
    // The wave has crossed the impurity and reached the wall in this span.
    let wall = direct.column(&direct.force, n - 1);
    assert!(
        max_abs(wall.iter().copied()) > 1.0,
        "the wave reaches the wall"
    );

    // 1. The symmetry itself: a reference at V stored every 2^(1/5) h2, so that the fast
    // solve's sample times map onto its samples (no interpolation).
    let on_grid = ReferenceMotion::simulate(&slow, &settings(1.0e-3, h2 * 2f64.powf(0.2))).unwrap();
    let at_2v = on_grid.at_speed(v2).unwrap();
    assert!(at_2v.duration() >= 0.8e-3);
    let d = differences(&at_2v, &direct);
    eprintln!("on the grid: relative differences u, v, F, F_elastic {d:?}");
    for (what, r) in ["u", "v", "F", "F_elastic"].iter().zip(d) {
        assert!(r < 1e-9, "{what}: relative difference {r:e}");
    }

    // 2. At arbitrary frame times: a reference stored every 0.1 us, read between its
    // samples by quintic Hermite interpolation. Displacements and forces agree to 1e-9;
    // velocities, the interpolant's slope, to 1e-8 (the Tsuji force has t^(1/4) cusps
    // at every contact's onset and separation, where the slope converges slowly).
    let reference = ReferenceMotion::simulate(&slow, &settings(1.0e-3, 1.0e-7)).unwrap();
    let at_2v = reference.at_speed(v2).unwrap();
    let d = differences(&at_2v, &direct);
    eprintln!("between samples: relative differences u, v, F, F_elastic {d:?}");
    for ((what, r), tol) in ["u", "v", "F", "F_elastic"]
        .iter()
        .zip(d)
        .zip([1e-9, 1e-8, 1e-9, 1e-9])
    {
        assert!(r < tol, "{what}: relative difference {r:e}");
    }

    // The exponents themselves: the peak force scales as s^(6/5), the time of the
    // striker's first-contact peak as s^(-1/5).
    let slow_direct = simulate(&slow, &settings(0.8e-3, 2.5e-7)).unwrap();
    let f1_slow = max_abs(slow_direct.column(&slow_direct.force, 0));
    let f1_fast = max_abs(direct.column(&direct.force, 0));
    let ratio = f1_fast / f1_slow / 2f64.powf(1.2);
    assert!(
        (ratio - 1.0).abs() < 1e-5,
        "peak force ratio / 2^(6/5) = {ratio}"
    );

    // The trigger: the same threshold fires sooner on the faster strike, at the time
    // the direct solve gives (a view of the fast solve at its own speed).
    let fast_ref =
        ReferenceMotion::from_trajectory(&fast, &simulate(&fast, &settings(1e-4, 2.5e-8)).unwrap())
            .unwrap();
    // Contact 1's force alone (a disc at the striker-side face) at every threshold; the
    // default reading (the mean with contact 2) where it is not within the first few
    // nanoseconds, where contact 2's tiny precursor overlap is all interpolation error.
    let contact_1 = beadfit::setup::Sensor {
        disc_fraction: 0.0,
        ..Default::default()
    };
    let cases = [
        (contact_1, 5.0),
        (contact_1, 50.0),
        (contact_1, 500.0),
        (beadfit::setup::Sensor::default(), 50.0),
        (beadfit::setup::Sensor::default(), 500.0),
    ];
    for (sensor, threshold) in cases {
        let t_rescaled = at_2v.first_reaching(sensor, threshold).unwrap().unwrap();
        let t_direct = fast_ref
            .at_speed(v2)
            .unwrap()
            .first_reaching(sensor, threshold)
            .unwrap()
            .unwrap();
        let t_slow = reference
            .at_speed(v)
            .unwrap()
            .first_reaching(sensor, threshold)
            .unwrap()
            .unwrap();
        assert!(t_rescaled < t_slow, "a faster strike triggers sooner");
        let rel = (t_rescaled - t_direct).abs() / t_direct;
        assert!(
            rel < 1e-7,
            "trigger at {threshold} N: {t_rescaled:e} vs {t_direct:e}"
        );
    }
    assert_eq!(
        at_2v
            .first_reaching(beadfit::setup::Sensor::default(), 0.0)
            .unwrap(),
        Some(0.0)
    );
    assert!(at_2v
        .first_reaching(beadfit::setup::Sensor::default(), -1.0)
        .is_err());
    assert!(at_2v
        .first_reaching(
            beadfit::setup::Sensor {
                bead: n + 1,
                ..Default::default()
            },
            1.0
        )
        .is_err());
}

#[test]
fn rescaled_traces_carry_the_recording_clock() {
    let chain = beadfit::chain::Chain::from_setup(&mixed_chain(1.0, "")).unwrap();
    let reference = ReferenceMotion::simulate(&chain, &settings(2e-4, 1e-7)).unwrap();
    let m = reference.at_speed(1.2).unwrap();
    let origin = 3.5e-6;
    let times: Vec<f64> = (0..10).map(|k| origin + k as f64 * 9e-6).collect();
    let traces = m.traces(&[2, 3], &times, origin, 0.0).unwrap();
    assert_eq!(traces.time_s()[0], 0.0);
    let u2 = m.displacement_series(2, &times).unwrap();
    assert_eq!(traces.bead(2).unwrap()[4], Some(u2[4]));
    // Beyond the span: an error, not an extrapolation.
    assert!(matches!(
        m.displacement_series(2, &[1.0]),
        Err(ScalingError::OutOfRange { .. })
    ));
    // Before impact: the striker in free flight, the rest at rest.
    let (mut u, mut v) = (vec![0.0; 10], vec![0.0; 10]);
    m.state(-1e-6, &mut u, &mut v).unwrap();
    assert!((u[0] + 1.2e-6).abs() < 1e-18 && v[0] == 1.2 && u[1] == 0.0);
}

#[test]
fn precompression_breaks_the_symmetry_and_falls_back_to_one_solve_per_strike() {
    let chain =
        beadfit::chain::Chain::from_setup(&mixed_chain(1.0, "precompression = 5.0")).unwrap();
    assert!(!speed_scaling_applies(&chain));
    let obstacles = scaling_obstacles(&chain);
    assert!(!obstacles.is_empty());
    // A reference serves its own speed only.
    let reference = ReferenceMotion::simulate(&chain, &settings(1e-4, 1e-7)).unwrap();
    assert!(!reference.is_scalable());
    let err = reference.at_speed(2.0).unwrap_err().to_string();
    assert!(err.contains("precompression 5 N"), "{err}");
    // Its own speed: the stored solve, forces included (rest overlaps added back).
    let direct = simulate(&chain, &settings(1e-4, 1e-7)).unwrap();
    let own = reference.at_speed(1.0).unwrap();
    let f = own.force_series(3, &direct.time[..50]).unwrap();
    for (a, b) in f.iter().zip(direct.column(&direct.force, 2)) {
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{a} vs {b}");
    }
    // A set of strikes: one solve per distinct speed, and it says so.
    let set = StrikeSet::new(&chain, &settings(1e-4, 1e-7), &[1.0, 1.2, 1.0]).unwrap();
    assert!(!set.is_rescaled());
    assert_eq!(set.solves(), 2);
    assert!(
        set.describe()
            .contains("one solve per distinct strike speed"),
        "{}",
        set.describe()
    );
    assert_eq!(set.motion(1.2).unwrap().velocity(), 1.2);
    assert!(set.motion(1.1).is_err());
}

#[test]
fn one_solve_serves_a_set_of_strikes() {
    let chain = beadfit::chain::Chain::from_setup(&mixed_chain(1.0, "")).unwrap();
    let speeds = [1.3, 1.49, 1.62, 1.41];
    let span = 2e-4;
    let set = StrikeSet::new(&chain, &settings(span, 1e-7), &speeds).unwrap();
    assert!(set.is_rescaled() && set.solves() == 1);
    assert!(set.describe().contains("rescaled"), "{}", set.describe());
    let times: Vec<f64> = (0..200).map(|j| j as f64 * 1e-6).collect();
    for &v in &speeds {
        let m = set.motion(v).unwrap();
        // Every strike is known over the whole span (the reference is the fastest).
        assert!(
            m.duration() >= span * (1.0 - 1e-12),
            "{v}: {}",
            m.duration()
        );
        // And agrees with its own solve.
        let mut c = chain.clone();
        c.striker_velocity = v;
        let own = ReferenceMotion::simulate(&c, &settings(span, 1e-7)).unwrap();
        let a = m.displacement_series(4, &times).unwrap();
        let b = own
            .at_speed(v)
            .unwrap()
            .displacement_series(4, &times)
            .unwrap();
        let scale = max_abs(b.iter().copied());
        let d = max_abs(a.iter().zip(&b).map(|(x, y)| x - y));
        assert!(d < 1e-9 * scale, "{v}: {d:e} of {scale:e}");
    }
    assert!(StrikeSet::new(&chain, &settings(span, 1e-7), &[]).is_err());
    assert!(StrikeSet::new(&chain, &settings(span, 1e-7), &[1.0, -1.0]).is_err());
}
