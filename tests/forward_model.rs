//! Acceptance tests of the forward model on the reference setups (issue: forward model).

use approx::assert_relative_eq;
use beadfit::chain::Chain;
use beadfit::integrate::rk::DenseOutput;
use beadfit::integrate::IntegratorKind;
use beadfit::observe::{contact_observations, nesterenko_speed, wave_speed, ContactObservation};
use beadfit::setup::Setup;
use beadfit::simulate::{
    resolve_integrator, simulate, simulate_forces, SimulationSettings, Trajectory,
    AUTO_RKN64_MAX_ALPHA, AUTO_RKN64_TOLERANCE_FACTOR,
};

fn reference(name: &str) -> Setup {
    let path = format!("{}/data/setups/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Setup::from_path(path).expect("reference setup is valid")
}

fn observations(setup: &Setup, tr: &Trajectory) -> Vec<ContactObservation> {
    let forces: Vec<Vec<f64>> = (0..tr.n).map(|k| tr.column(&tr.elastic_force, k)).collect();
    contact_observations(0.0, tr.interval, &forces, &setup.spec().observables)
}

#[test]
fn undamped_steel_chain_conserves_energy_to_1e_8() {
    let mut setup = reference("steel_chain");
    setup
        .set("damping.chrome_steel.chrome_steel.alpha", 0.0)
        .unwrap();
    let chain = Chain::from_setup(&setup).unwrap();
    let tr = simulate(&chain, &setup.spec().simulation).unwrap();
    let err = tr.max_relative_balance_error();
    assert!(err < 1e-8, "|K+P-E0|/E0 = {err:e}");
    assert!(tr
        .energy
        .iter()
        .all(|e| e.dissipated.abs() < 1e-12 * tr.initial_energy));
}

#[test]
fn damped_chains_balance_energy_to_1e_6() {
    for name in ["steel_chain", "ptfe_chain", "steel_ptfe_impurity"] {
        let setup = reference(name);
        let chain = Chain::from_setup(&setup).unwrap();
        let tr = simulate(&chain, &setup.spec().simulation).unwrap();
        let err = tr.max_relative_balance_error();
        assert!(err < 1e-6, "{name}: |K+P+D-E0|/E0 = {err:e}");
        // Damping really dissipates: D grows and ends well above the error.
        let d_end = tr.energy.last().unwrap().dissipated;
        assert!(d_end > 1e3 * err * tr.initial_energy, "{name}: D = {d_end}");
    }
}

#[test]
fn kuwabara_kono_chain_balances_energy_with_both_adaptive_integrators() {
    // The same bookkeeping for the rate-dependent law: D(t) integrates
    // gamma A delta^(1/2) rate^2; undamped (gamma = 0) it is the Hertz chain.
    let setup = reference("ptfe_chain_kuwabara_kono");
    let mut elastic = setup.clone();
    elastic.set("damping.ptfe.ptfe.gamma", 0.0).unwrap();
    let chain = Chain::from_setup(&elastic).unwrap();
    let tr = simulate(&chain, &elastic.spec().simulation).unwrap();
    let err = tr.max_relative_balance_error();
    assert!(err < 1e-8, "undamped: |K+P-E0|/E0 = {err:e}");
    let chain = Chain::from_setup(&setup).unwrap();
    for integrator in [IntegratorKind::Dop853, IntegratorKind::Rkn43] {
        let s = SimulationSettings {
            integrator,
            ..setup.spec().simulation
        };
        let tr = simulate(&chain, &s).unwrap();
        let err = tr.max_relative_balance_error();
        assert!(err < 1e-6, "{integrator:?}: |K+P+D-E0|/E0 = {err:e}");
        let d_end = tr.energy.last().unwrap().dissipated;
        assert!(d_end > 1e3 * err * tr.initial_energy, "D = {d_end}");
    }
}

#[test]
fn standard_linear_solid_chain_balances_energy_with_both_runge_kutta_methods() {
    // The bookkeeping of a law with internal state: D(t) integrates
    // (F - A g) d(delta)/dt = r A (g - w) d(delta)/dt with w integrated beside the
    // motion; with r = 0 it is the elastic Hertz chain.
    let setup = reference("ptfe_chain_sls");
    let mut elastic = setup.clone();
    elastic.set("damping.ptfe.ptfe.ratio", 0.0).unwrap();
    let chain = Chain::from_setup(&elastic).unwrap();
    let tr = simulate(&chain, &elastic.spec().simulation).unwrap();
    let err = tr.max_relative_balance_error();
    assert!(err < 1e-8, "undamped: |K+P-E0|/E0 = {err:e}");
    let chain = Chain::from_setup(&setup).unwrap();
    for integrator in [IntegratorKind::Dop853, IntegratorKind::Dopri5] {
        let s = SimulationSettings {
            integrator,
            ..setup.spec().simulation
        };
        let tr = simulate(&chain, &s).unwrap();
        let err = tr.max_relative_balance_error();
        println!("{integrator:?}: |K+P+D-E0|/E0 = {err:e}");
        assert!(err < 1e-6, "{integrator:?}: |K+P+D-E0|/E0 = {err:e}");
        let d_end = tr.energy.last().unwrap().dissipated;
        assert!(d_end > 1e3 * err * tr.initial_energy, "D = {d_end}");
        assert_eq!(tr.internal.len(), tr.len() * chain.len());
    }
    // The Nyström and Verlet methods do not integrate w: refused at run time, and a
    // setup that asks for them is refused when read.
    for integrator in [
        IntegratorKind::Verlet,
        IntegratorKind::Rkn4,
        IntegratorKind::Rkn43,
        IntegratorKind::Rkn64,
    ] {
        let s = SimulationSettings {
            integrator,
            ..setup.spec().simulation
        };
        let err = simulate(&chain, &s).unwrap_err().to_string();
        assert!(err.contains("dop853 or dopri5"), "{err}");
    }
    // rkn64 needs a momentum form, which a clipped Tsuji law has not: refused when read.
    let steel = format!(
        "{}/data/setups/steel_chain.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&steel).unwrap().replace(
        "[simulation]",
        "[simulation]\nintegrator = \"rkn64\"\nclip_tensile = true",
    );
    let err = Setup::from_toml_str(&text, "clipped_rkn64.toml")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("clipped_rkn64.toml")
            && err.contains("simulation.integrator")
            && err.contains("clip_tensile"),
        "{err}"
    );
    let path = format!(
        "{}/data/setups/ptfe_chain_sls.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("[simulation]", "[simulation]\nintegrator = \"rkn4\"");
    let err = Setup::from_toml_str(&text, "sls_rkn4.toml")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("sls_rkn4.toml")
            && err.contains("simulation.integrator")
            && err.contains("rkn4"),
        "{err}"
    );
}

#[test]
fn a_slowly_relaxing_solid_chain_is_the_hertz_chain_of_its_instantaneous_modulus() {
    // tau -> infinity: w stays ~ (1/tau) int g dt, so F = (1 + r) A g: the elastic chain
    // of modulus (1 + r) E (the wave does not reach the wall, whose combined modulus
    // differs, in these 4 ms). The observed force is eq. 4's A delta^(3/2) with the
    // setup's (relaxed) modulus, so the solid's peaks are 1 / (1 + r) = 1/2 of the
    // stiffer chain's for the same overlaps; peaks and arrival times at contacts 5 and
    // 20 agree to a relative 1e-4 and 10 ns (measured: 6 and 145 ps).
    let mut sls = reference("ptfe_chain_sls");
    sls.set("damping.ptfe.ptfe.tau", 1.0e3).unwrap();
    let mut hertz = reference("ptfe_chain");
    hertz.set("damping.ptfe.ptfe.alpha", 0.0).unwrap();
    hertz.set("material.ptfe.youngs_modulus", 1.4e9).unwrap();
    let run = |setup: &Setup| {
        let chain = Chain::from_setup(setup).unwrap();
        let mut s = setup.spec().simulation;
        s.duration = 4.0e-3;
        let tr = simulate(&chain, &s).unwrap();
        observations(setup, &tr)
    };
    let (a, b) = (run(&sls), run(&hertz));
    for k in [4, 19] {
        println!(
            "contact {}: peak {} vs {} N at {} vs {} s",
            k + 1,
            a[k].peak_force,
            b[k].peak_force,
            a[k].arrival_time,
            b[k].arrival_time
        );
        assert_relative_eq!(2.0 * a[k].peak_force, b[k].peak_force, max_relative = 1e-4);
        assert_eq!((a[k].contact, b[k].contact), (k + 1, k + 1));
        assert!((a[k].arrival_time - b[k].arrival_time).abs() < 1e-8);
    }
}

#[test]
fn kuwabara_kono_damping_is_weaker_than_tsuji_s_ahead_and_grows_with_speed() {
    // Same e at 1.29 m/s, but the chain's pulses are softer than a two-body collision:
    // smaller overlaps make Kuwabara-Kono's damping (weight delta^(1/2) against
    // delta^(1/4)) relatively weaker, so far down the chain the pulse has decayed less;
    // and a faster strike (larger overlaps) damps relatively more.
    let kk = reference("ptfe_chain_kuwabara_kono");
    let ts = reference("ptfe_chain");
    let peak_at = |setup: &Setup, contact: usize| {
        let chain = Chain::from_setup(setup).unwrap();
        let tr = simulate(&chain, &setup.spec().simulation).unwrap();
        observations(setup, &tr)[contact].peak_force
    };
    let (kk_far, ts_far) = (peak_at(&kk, 30), peak_at(&ts, 30));
    println!("peak at contact 31: Kuwabara-Kono {kk_far} N, Tsuji {ts_far} N");
    assert!(kk_far > 1.05 * ts_far, "KK {kk_far} N vs Tsuji {ts_far} N");
    // The decay from contact 6 to 31 at two speeds: the same for Tsuji's law (the
    // speed scaling multiplies both peaks by s^(6/5); measured 3e-5 apart, the peaks'
    // sampling every 5 us), smaller at the faster strike for Kuwabara-Kono's (measured:
    // 2 % at s = 2.25).
    let decay = |setup: &Setup, v: f64| {
        let mut s = setup.clone();
        s.set("striker.velocity", v).unwrap();
        peak_at(&s, 30) / peak_at(&s, 5)
    };
    let (ts_slow, ts_fast) = (decay(&ts, 0.8), decay(&ts, 1.8));
    assert!(
        (ts_fast / ts_slow - 1.0).abs() < 1e-3,
        "{ts_slow} vs {ts_fast}"
    );
    let (slow, fast) = (decay(&kk, 0.8), decay(&kk, 1.8));
    println!("peak ratio contact 31 / contact 6: {slow} at 0.8 m/s, {fast} at 1.8 m/s");
    assert!(
        fast < slow * 0.99,
        "decay 6->31: {slow} at 0.8 m/s, {fast} at 1.8 m/s"
    );
}

#[test]
fn rkn43_balances_energy_on_the_damped_reference_chains() {
    // At the setups' own tolerance (rtol = atol = 1e-10, as for DOP853 above); D is
    // integrated with the method's own weights.
    for name in ["steel_chain", "ptfe_chain", "steel_ptfe_impurity"] {
        let setup = reference(name);
        let chain = Chain::from_setup(&setup).unwrap();
        let s = SimulationSettings {
            integrator: IntegratorKind::Rkn43,
            ..setup.spec().simulation
        };
        let tr = simulate(&chain, &s).unwrap();
        let err = tr.max_relative_balance_error();
        println!("{name} rkn43: |K+P+D-E0|/E0 = {err:e}, {:?}", tr.stats);
        assert!(err < 1e-6, "{name}: |K+P+D-E0|/E0 = {err:e}");
        let d_end = tr.energy.last().unwrap().dissipated;
        assert!(d_end > 1e3 * err * tr.initial_energy, "{name}: D = {d_end}");
    }
}

#[test]
fn rkn64_balances_energy_on_the_chains_auto_gives_it() {
    // At the setups' own tolerance (rtol = atol = 1e-10, as for DOP853 above); D by
    // Simpson's rule on the dissipated power (integrate::rkn64). Undamped steel to 1e-8.
    // On the strongly damped PTFE chain, where `auto` takes DOP853, it is 1.6e-6
    // (studies/integrator/README.md).
    let mut undamped = reference("steel_chain");
    undamped
        .set("damping.chrome_steel.chrome_steel.alpha", 0.0)
        .unwrap();
    for (name, setup, bound) in [
        ("undamped steel_chain", undamped, 1e-8),
        ("steel_chain", reference("steel_chain"), 1e-6),
    ] {
        let chain = Chain::from_setup(&setup).unwrap();
        let auto = SimulationSettings {
            integrator: IntegratorKind::Auto,
            ..setup.spec().simulation
        };
        assert_eq!(
            resolve_integrator(&chain, &auto).integrator,
            IntegratorKind::Rkn64,
            "{name}"
        );
        let s = SimulationSettings {
            integrator: IntegratorKind::Rkn64,
            ..setup.spec().simulation
        };
        let tr = simulate(&chain, &s).unwrap();
        assert_eq!(tr.integrator, "rkn64");
        let err = tr.max_relative_balance_error();
        println!("{name} rkn64: |K+P+D-E0|/E0 = {err:e}, {:?}", tr.stats);
        assert!(err < bound, "{name}: |K+P+D-E0|/E0 = {err:e}");
        if bound == 1e-6 {
            let d_end = tr.energy.last().unwrap().dissipated;
            assert!(d_end > 1e3 * err * tr.initial_energy, "{name}: D = {d_end}");
        }
    }
}

#[test]
fn auto_takes_rkn64_only_on_lightly_damped_unclipped_tsuji_chains() {
    let resolved = |setup: &Setup| {
        let chain = Chain::from_setup(setup).unwrap();
        let s = SimulationSettings {
            integrator: IntegratorKind::Auto,
            ..setup.spec().simulation
        };
        let r = resolve_integrator(&chain, &s);
        (r.integrator, r.rtol / s.rtol, r.atol / s.atol)
    };
    let steel = reference("steel_chain");
    let (kind, rf, af) = resolved(&steel);
    assert_eq!(kind, IntegratorKind::Rkn64);
    assert_eq!(
        (rf, af),
        (AUTO_RKN64_TOLERANCE_FACTOR, AUTO_RKN64_TOLERANCE_FACTOR)
    );
    for name in [
        "ptfe_chain",
        "steel_ptfe_impurity",
        "ptfe_chain_kuwabara_kono",
        "ptfe_chain_sls",
    ] {
        let (kind, rf, _) = resolved(&reference(name));
        assert_eq!((kind, rf), (IntegratorKind::Dop853, 1.0), "{name}");
    }
    // A file's setup decides from its largest alpha, the wall's included.
    let read_with = |alpha: f64, wall: Option<f64>| {
        let mut spec = steel.spec().clone();
        spec.dampings[0].alpha = Some(alpha);
        spec.wall.alpha = wall;
        spec.simulation.forward_auto_choice = None;
        Setup::from_spec(spec, steel.path()).unwrap()
    };
    let a = AUTO_RKN64_MAX_ALPHA;
    assert_eq!(resolved(&read_with(a, None)).0, IntegratorKind::Rkn64);
    assert_eq!(
        resolved(&read_with(a * 1.05, None)).0,
        IntegratorKind::Dop853
    );
    assert_eq!(
        resolved(&read_with(0.01, Some(a * 1.05))).0,
        IntegratorKind::Dop853
    );
    // and keeps the choice through parameter changes: a fit never switches method.
    let mut moved = steel.clone();
    moved
        .set("damping.chrome_steel.chrome_steel.alpha", 0.3)
        .unwrap();
    assert_eq!(resolved(&moved).0, IntegratorKind::Rkn64);
    let mut impurity = reference("steel_ptfe_impurity");
    impurity
        .set("damping.chrome_steel.ptfe.alpha", 0.01)
        .unwrap();
    assert_eq!(resolved(&impurity).0, IntegratorKind::Dop853);
    // A clipped law has no momentum form.
    let mut spec = steel.spec().clone();
    spec.simulation.clip_tensile = true;
    spec.simulation.forward_auto_choice = None;
    let clipped = Setup::from_spec(spec, steel.path()).unwrap();
    assert_eq!(resolved(&clipped).0, IntegratorKind::Dop853);
    // Settings without a setup's choice decide from the system.
    let chain = Chain::from_setup(&impurity).unwrap();
    let free = SimulationSettings {
        integrator: IntegratorKind::Auto,
        forward_auto_choice: None,
        ..impurity.spec().simulation
    };
    assert_eq!(
        resolve_integrator(&chain, &free).integrator,
        IntegratorKind::Rkn64
    );
    // An explicit integrator is kept.
    let chain = Chain::from_setup(&steel).unwrap();
    let dop = SimulationSettings {
        integrator: IntegratorKind::Dop853,
        ..steel.spec().simulation
    };
    assert_eq!(resolve_integrator(&chain, &dop), dop);
}

#[test]
fn the_default_forward_model_meets_the_accuracy_on_the_references_and_other_chains() {
    // The forward model's default configuration (`forward_integrator = "auto"` at the
    // default `forward_tolerance`), sampled at the camera rate to the end of each bench
    // case, against the converged reference of `beadfit bench` (DOP853 at 1e-13):
    // arrivals within 10 ns, peak forces within 1e-4. Besides the three reference setups,
    // two chains `auto` gives the RKN 6(4) pair and no threshold was read from: a
    // nylon-like uniform chain (E = 3 GPa, 1140 kg/m^3, alpha = 0.02, struck at 0.7
    // m/s) and the impurity chain with its steel-PTFE alpha lowered to 0.015.
    use beadfit::bench::{
        default_configuration, observation_errors, reference_settings, run_observables,
        IMPURITY_DURATION, PTFE_DURATION, STEEL_DURATION,
    };
    let steel = reference("steel_chain");
    let mut nylon = steel.spec().clone();
    for m in nylon
        .materials
        .iter_mut()
        .filter(|m| m.name == "chrome_steel")
    {
        m.density = 1140.0;
        m.youngs_modulus = 3.0e9;
        m.poisson_ratio = 0.40;
    }
    nylon.dampings[0].alpha = Some(0.02);
    nylon.striker.velocity = 0.7;
    nylon.simulation.forward_auto_choice = None;
    let nylon = Setup::from_spec(nylon, steel.path()).unwrap();
    let impurity = reference("steel_ptfe_impurity");
    let mut light = impurity.spec().clone();
    for d in light.dampings.iter_mut().filter(|d| d.alpha == Some(0.118)) {
        d.alpha = Some(0.015);
    }
    light.simulation.forward_auto_choice = None;
    let light = Setup::from_spec(light, impurity.path()).unwrap();
    for (name, setup, duration, method) in [
        ("steel", steel, STEEL_DURATION, "rkn64"),
        ("ptfe", reference("ptfe_chain"), PTFE_DURATION, "dop853"),
        (
            "impurity",
            reference("steel_ptfe_impurity"),
            IMPURITY_DURATION,
            "dop853",
        ),
        ("nylon-like", nylon, 3.0 * STEEL_DURATION, "rkn64"),
        ("light impurity", light, IMPURITY_DURATION, "rkn64"),
    ] {
        let chain = Chain::from_setup(&setup).unwrap();
        let obs = setup.spec().observables;
        let base = SimulationSettings {
            duration,
            ..default_configuration(&setup)
        };
        assert_eq!(base.integrator, IntegratorKind::Auto);
        assert_eq!(resolve_integrator(&chain, &base).integrator.name(), method);
        let (reference, _) = run_observables(&chain, &reference_settings(&base), &obs).unwrap();
        let (o, evals) = run_observables(&chain, &base, &obs).unwrap();
        assert!(reference.len() >= 20, "{name}: {} pulses", reference.len());
        assert_eq!(o.len(), reference.len(), "{name}");
        let (dt, df) = observation_errors(&o, &reference);
        println!("{name} ({method}): arrival {dt:e} s, peak {df:e}, {evals} evaluations");
        assert!(dt < 10e-9, "{name}: arrival times differ by {dt:e} s");
        assert!(df < 1e-4, "{name}: peak forces differ by {df:e}");
    }
}

#[test]
fn rkn64_meets_the_forward_accuracy_on_the_steel_chain_with_fewer_evaluations() {
    // The lightly damped steel chain (alpha = 0.01) at the forward model's sampling,
    // against `beadfit bench`'s converged reference: at rtol = atol = 3e-5 arrivals
    // within 10 ns and peak forces within 1e-4 with fewer force evaluations than
    // DOP853 at the default 1e-6 (measured: 0.42 ns, 6.9e-6, 1,360 against 1,927).
    use beadfit::bench::{
        observation_errors, reference_settings, rkn64_at, run_observables, STEEL_DURATION,
    };
    use beadfit::forward::{forward_settings, Sampling};
    let setup = reference("steel_chain");
    let chain = Chain::from_setup(&setup).unwrap();
    let obs = setup.spec().observables;
    let base = SimulationSettings {
        duration: STEEL_DURATION,
        ..forward_settings(&setup.spec().simulation, &Sampling::default())
    };
    let (reference, _) = run_observables(&chain, &reference_settings(&base), &obs).unwrap();
    let (o, evals) = run_observables(&chain, &rkn64_at(&base, 3e-5), &obs).unwrap();
    let dop853 = SimulationSettings {
        integrator: IntegratorKind::Dop853,
        ..base
    };
    let (_, dop853_evals) = run_observables(&chain, &dop853, &obs).unwrap();
    assert_eq!(o.len(), reference.len());
    let (dt, df) = observation_errors(&o, &reference);
    println!(
        "steel rkn64: arrival {dt:e} s, peak {df:e}, {evals} evaluations (dop853 {dop853_evals})"
    );
    assert!(dt < 10e-9, "arrival times differ by {dt:e} s");
    assert!(df < 1e-4, "peak forces differ by {df:e}");
    assert!(
        evals < dop853_evals,
        "{evals} evaluations against {dop853_evals}"
    );
}

#[test]
fn verlet_and_dop853_agree_on_arrivals_and_peaks_and_verlet_is_converged() {
    let setup = reference("steel_chain");
    let chain = Chain::from_setup(&setup).unwrap();
    // To the end of the incident wave's windows at the wall (its pulse peaks at 1.24 ms).
    let base = SimulationSettings {
        duration: 1.4e-3,
        ..setup.spec().simulation
    };
    let adaptive = simulate(&chain, &base).unwrap();
    let verlet = |h: f64| {
        let s = SimulationSettings {
            integrator: IntegratorKind::Verlet,
            verlet_step: h,
            ..base
        };
        simulate(&chain, &s).unwrap()
    };
    let v1 = verlet(base.verlet_step);
    let v2 = verlet(base.verlet_step / 2.0);
    let oa = observations(&setup, &adaptive);
    let o1 = observations(&setup, &v1);
    let o2 = observations(&setup, &v2);
    assert!(oa.len() >= 45, "pulses found at {} contacts", oa.len());
    assert_eq!(oa.len(), o1.len());
    assert_eq!(oa.len(), o2.len());
    let (mut dt_max, mut df_max, mut dth_max, mut dfh_max) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for ((a, b), c) in oa.iter().zip(&o1).zip(&o2) {
        assert_eq!(a.contact, b.contact);
        dt_max = dt_max.max((a.arrival_time - b.arrival_time).abs());
        df_max = df_max.max(((a.peak_force - b.peak_force) / a.peak_force).abs());
        dth_max = dth_max.max((b.arrival_time - c.arrival_time).abs());
        dfh_max = dfh_max.max(((b.peak_force - c.peak_force) / b.peak_force).abs());
    }
    println!("verlet vs dop853: arrival {dt_max:e} s, peak {df_max:e}; halving: {dth_max:e} s, {dfh_max:e}");
    assert!(dt_max < 10e-9, "arrival times differ by {dt_max:e} s");
    assert!(df_max < 1e-4, "peak forces differ by {df_max:e}");
    assert!(
        dth_max < 10e-9,
        "halving the Verlet step moves arrivals by {dth_max:e} s"
    );
    assert!(
        dfh_max < 1e-4,
        "halving the Verlet step moves peaks by {dfh_max:e}"
    );
}

#[test]
fn rkn4_at_its_default_step_meets_the_forward_accuracy_on_the_steel_reference() {
    // The forward model's camera sampling (111,111 frames/s) to the end of the incident
    // wave; the default `rkn_step` gives 3 steps per frame there. Against the converged
    // reference of `beadfit bench`: arrivals within 10 ns, peak forces within 1e-4.
    use beadfit::bench::{observation_errors, reference_settings, run_observables};
    use beadfit::forward::{forward_settings, Sampling};
    let setup = reference("steel_chain");
    let chain = Chain::from_setup(&setup).unwrap();
    let obs = setup.spec().observables;
    let base = SimulationSettings {
        duration: 1.4e-3,
        ..forward_settings(&setup.spec().simulation, &Sampling::default())
    };
    let rkn = SimulationSettings {
        integrator: IntegratorKind::Rkn4,
        ..base
    };
    let (reference, _) = run_observables(&chain, &reference_settings(&base), &obs).unwrap();
    let (o, evals) = run_observables(&chain, &rkn, &obs).unwrap();
    assert!(reference.len() >= 45, "{} pulses", reference.len());
    assert_eq!(o.len(), reference.len());
    let (dt, df) = observation_errors(&o, &reference);
    println!("rkn4: arrival {dt:e} s, peak {df:e}, {evals} force evaluations");
    assert!(dt < 10e-9, "arrival times differ by {dt:e} s");
    assert!(df < 1e-4, "peak forces differ by {df:e}");
    // 3 steps of 4 evaluations per frame over the 155 frames of 1.4 ms.
    assert_eq!(evals, 155 * 3 * 4);
}

#[test]
fn rkn43_meets_the_forward_accuracy_on_the_three_reference_setups() {
    // The forward model's camera sampling to the end of each bench case (steel 1.2 ms,
    // PTFE 9 ms, impurity 2 ms), against the converged reference of `beadfit bench`
    // (DOP853 at 1e-13): arrivals within 10 ns, peak forces within 1e-4, at
    // rtol = atol = 3e-7 (at 1e-6 the PTFE arrivals miss by 26 ns: `beadfit bench`).
    use beadfit::bench::{
        observation_errors, reference_settings, rkn43_at, run_observables, IMPURITY_DURATION,
        PTFE_DURATION, STEEL_DURATION,
    };
    use beadfit::forward::{forward_settings, Sampling};
    for (name, duration) in [
        ("steel_chain", STEEL_DURATION),
        ("ptfe_chain", PTFE_DURATION),
        ("steel_ptfe_impurity", IMPURITY_DURATION),
    ] {
        let setup = reference(name);
        let chain = Chain::from_setup(&setup).unwrap();
        let obs = setup.spec().observables;
        let base = SimulationSettings {
            duration,
            ..forward_settings(&setup.spec().simulation, &Sampling::default())
        };
        let (reference, _) = run_observables(&chain, &reference_settings(&base), &obs).unwrap();
        let (o, evals) = run_observables(&chain, &rkn43_at(&base, 3e-7), &obs).unwrap();
        assert!(reference.len() >= 20, "{name}: {} pulses", reference.len());
        assert_eq!(o.len(), reference.len(), "{name}");
        let (dt, df) = observation_errors(&o, &reference);
        println!("{name} rkn43: arrival {dt:e} s, peak {df:e}, {evals} force evaluations");
        assert!(dt < 10e-9, "{name}: arrival times differ by {dt:e} s");
        assert!(df < 1e-4, "{name}: peak forces differ by {df:e}");
    }
}

#[test]
fn dopri5_agrees_with_dop853() {
    let setup = reference("steel_chain");
    let chain = Chain::from_setup(&setup).unwrap();
    let base = SimulationSettings {
        duration: 1.2e-3,
        ..setup.spec().simulation
    };
    let a = simulate(&chain, &base).unwrap();
    let b = simulate(
        &chain,
        &SimulationSettings {
            integrator: IntegratorKind::Dopri5,
            ..base
        },
    )
    .unwrap();
    for (x, y) in observations(&setup, &a)
        .iter()
        .zip(&observations(&setup, &b))
    {
        assert!((x.arrival_time - y.arrival_time).abs() < 1e-9);
        assert_relative_eq!(x.peak_force, y.peak_force, max_relative = 1e-6);
    }
}

#[test]
fn steel_wave_speed_is_within_2_percent_of_nesterenko() {
    let setup = reference("steel_chain");
    let chain = Chain::from_setup(&setup).unwrap();
    let tr = simulate(&chain, &setup.spec().simulation).unwrap();
    let obs = observations(&setup, &tr);
    let fit = wave_speed(
        &obs,
        &chain.contact_position,
        setup.spec().observables.wave_speed_range(tr.n),
    )
    .unwrap();
    let formula = nesterenko_speed(
        chain.radius[0],
        chain.hertz[0],
        chain.mass[0],
        0.682 * chain.striker_velocity,
    );
    println!("wave speed {} m/s, Nesterenko {} m/s", fit.speed, formula);
    // docs/model.md: the formula gives 743 m/s for the steel chain.
    assert!((formula - 743.0).abs() < 1.0, "formula {formula}");
    assert!(
        ((fit.speed - formula) / formula).abs() < 0.02,
        "{} vs {}",
        fit.speed,
        formula
    );
}

#[test]
fn undamped_steel_wave_speed_matches_nesterenko_closely() {
    // The long-wave formula describes the ideal (undamped) chain: there it must hold
    // much more tightly than the 2 % of the damped reference.
    let mut setup = reference("steel_chain");
    setup
        .set("damping.chrome_steel.chrome_steel.alpha", 0.0)
        .unwrap();
    let chain = Chain::from_setup(&setup).unwrap();
    let tr = simulate(&chain, &setup.spec().simulation).unwrap();
    let obs = observations(&setup, &tr);
    let fit = wave_speed(&obs, &chain.contact_position, [10, 40]).unwrap();
    let formula = nesterenko_speed(
        chain.radius[0],
        chain.hertz[0],
        chain.mass[0],
        0.682 * chain.striker_velocity,
    );
    println!(
        "undamped wave speed {} m/s, Nesterenko {} m/s",
        fit.speed, formula
    );
    assert!(
        ((fit.speed - formula) / formula).abs() < 0.01,
        "{} vs {}",
        fit.speed,
        formula
    );
}

#[test]
fn two_free_beads_conserve_momentum() {
    let text = r#"
name = "pair"
[[material]]
name = "steel"
density = 7780.0
youngs_modulus = 210e9
poisson_ratio = 0.28
[[damping]]
pair = ["steel", "steel"]
alpha = 0.3
[chain]
beads = 2
radius = 9.525e-3
material = "steel"
[striker]
velocity = 1.49
[wall]
present = false
[simulation]
duration = 2.0e-4
output_interval = 1.0e-7
"#;
    let setup = Setup::from_toml_str(text, "pair.toml").unwrap();
    let chain = Chain::from_setup(&setup).unwrap();
    for integrator in [
        IntegratorKind::Dop853,
        IntegratorKind::Dopri5,
        IntegratorKind::Verlet,
        IntegratorKind::Rkn4,
        IntegratorKind::Rkn43,
        IntegratorKind::Rkn64,
    ] {
        let s = SimulationSettings {
            integrator,
            ..setup.spec().simulation
        };
        let tr = simulate(&chain, &s).unwrap();
        let p0 = chain.mass[0] * chain.striker_velocity;
        let mut worst = 0.0f64;
        for j in 0..tr.len() {
            let p = chain.mass[0] * tr.velocity[2 * j] + chain.mass[1] * tr.velocity[2 * j + 1];
            worst = worst.max(((p - p0) / p0).abs());
        }
        assert!(
            worst < 1e-12,
            "{integrator:?}: relative momentum drift {worst:e}"
        );
        // The collision happened: the striker ends slower than the target.
        let last = tr.len() - 1;
        assert!(tr.velocity[2 * last] < tr.velocity[2 * last + 1]);
    }
}

#[test]
fn ptfe_reference_reproduces_the_papers_scales() {
    // docs/model.md: lead-bead peak displacement about 260-280 um; flight time to the wall
    // about 7.4-8 ms; strong force decay along the chain.
    let setup = reference("ptfe_chain");
    let chain = Chain::from_setup(&setup).unwrap();
    let tr = simulate(&chain, &setup.spec().simulation).unwrap();
    let u2: Vec<f64> = tr.column(&tr.displacement, 1);
    let u2max = u2.iter().copied().fold(0.0, f64::max);
    assert!(u2max > 255e-6 && u2max < 285e-6, "bead 2 peak {u2max:e} m");
    let obs = observations(&setup, &tr);
    let wall = obs
        .iter()
        .find(|o| o.contact == 46)
        .expect("pulse reaches contact 46");
    assert!(
        wall.arrival_time > 7.2e-3 && wall.arrival_time < 8.0e-3,
        "{}",
        wall.arrival_time
    );
    let f2 = obs.iter().find(|o| o.contact == 2).unwrap().peak_force;
    let f40 = obs.iter().find(|o| o.contact == 40).unwrap().peak_force;
    assert!(f40 < 0.25 * f2, "decay {f2} -> {f40}");
}

#[test]
fn impurity_reference_reproduces_the_papers_peaks() {
    // docs/model.md: bead 22 peaks near 310-330 um, bead 23 near 185-200 um.
    let setup = reference("steel_ptfe_impurity");
    let chain = Chain::from_setup(&setup).unwrap();
    assert_relative_eq!(chain.hertz[21] / chain.hertz[0], 0.0095, epsilon = 3e-4);
    let tr = simulate(&chain, &setup.spec().simulation).unwrap();
    let peak = |i: usize| {
        tr.column(&tr.displacement, i)
            .into_iter()
            .fold(0.0, f64::max)
    };
    let (p22, p23) = (peak(21), peak(22));
    println!("bead 22 {p22:e} m, bead 23 {p23:e} m");
    // "Within a few %" of the paper's ranges (docs/model.md): 5 % margins.
    assert!(
        p22 > 0.95 * 310e-6 && p22 < 1.05 * 330e-6,
        "bead 22 {p22:e}"
    );
    assert!(
        p23 > 0.95 * 185e-6 && p23 < 1.05 * 200e-6,
        "bead 23 {p23:e}"
    );
}

/// The chain without its active window: every bead integrated at every step.
struct Unwindowed<'a>(&'a beadfit::chain::Chain);

impl beadfit::integrate::MechanicalSystem for Unwindowed<'_> {
    fn dof(&self) -> usize {
        self.0.len()
    }
    fn accelerations(&self, t: f64, u: &[f64], v: &[f64], a: &mut [f64]) -> f64 {
        self.0.accelerations(t, u, v, a)
    }
    fn scales(&self) -> beadfit::integrate::Scales {
        self.0.scales()
    }
    fn energy(&self, u: &[f64], v: &[f64]) -> f64 {
        self.0.energy(u, v)
    }
}

fn displacements<S: beadfit::integrate::MechanicalSystem>(
    sys: &S,
    settings: &SimulationSettings,
    problem: &beadfit::integrate::Problem,
) -> Vec<f64> {
    let mut out = Vec::new();
    beadfit::simulate::run_integrator(
        sys,
        settings,
        problem,
        &mut |_t: f64, u: &[f64], _v: &[f64], _d: f64| {
            out.extend_from_slice(u);
            std::ops::ControlFlow::Continue(())
        },
    )
    .unwrap();
    out
}

#[test]
fn the_active_window_changes_nothing() {
    use beadfit::integrate::MechanicalSystem;
    for name in ["steel_chain", "steel_ptfe_impurity"] {
        let setup = reference(name);
        let chain = Chain::from_setup(&setup).unwrap();
        for integrator in [
            IntegratorKind::Dop853,
            IntegratorKind::Verlet,
            IntegratorKind::Rkn4,
            IntegratorKind::Rkn43,
        ] {
            let settings = SimulationSettings {
                duration: 0.6e-3,
                integrator,
                ..setup.spec().simulation
            };
            let u0 = chain.initial_displacement();
            let v0 = chain.initial_velocity();
            let problem = beadfit::integrate::Problem {
                u0: &u0,
                v0: &v0,
                z0: &[],
                t_end: settings.duration,
                interval: settings.output_interval,
            };
            let windowed = displacements(&chain, &settings, &problem);
            let full = displacements(&Unwindowed(&chain), &settings, &problem);
            assert_eq!(windowed.len(), full.len());
            let scale = chain.scales().length;
            let worst = windowed
                .iter()
                .zip(&full)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
                / scale;
            assert!(worst < 1e-9, "{name} {integrator:?}: windowed and full runs differ by {worst:e} of the impact overlap");
        }
    }
}

#[test]
fn the_force_record_stores_only_the_moving_part_and_equals_the_full_trajectory() {
    // A 200-bead steel chain over 0.6 ms: the wave reaches about 25 beads. The record's
    // observer reads no velocities (the dense outputs then compute displacements only),
    // the trajectory's does: each method's displacements must be the same bits.
    use beadfit::simulate::{simulate_forces_for, RecordOptions};
    let steel = reference("steel_chain");
    let mut spec = steel.spec().clone();
    spec.chain.beads = 200;
    spec.simulation.duration = 0.6e-3;
    spec.simulation.output_interval = 9e-6;
    let bits = |x: Vec<f64>| x.into_iter().map(f64::to_bits).collect::<Vec<_>>();
    for (integrator, dense) in [
        (IntegratorKind::Dop853, DenseOutput::Method),
        (IntegratorKind::Dop853, DenseOutput::Hermite),
        (IntegratorKind::Dopri5, DenseOutput::Method),
        (IntegratorKind::Rkn64, DenseOutput::Method),
    ] {
        let mut spec = spec.clone();
        spec.simulation.integrator = integrator;
        spec.simulation.dense_output = dense;
        let setup = Setup::from_spec(spec, steel.path()).unwrap();
        let chain = Chain::from_setup(&setup).unwrap();
        let settings = setup.spec().simulation;
        let tr = simulate(&chain, &settings).unwrap();
        let rec = simulate_forces(&chain, &settings).unwrap();
        assert_eq!(rec.samples(), tr.len());
        assert!(
            rec.reached() > 10 && rec.reached() < 60,
            "{}",
            rec.reached()
        );
        // The same integration and the same arithmetic: bit-identical series, including
        // the contacts and beads past the stored window.
        for k in 0..chain.len() {
            assert_eq!(
                bits(rec.force_series(k)),
                bits(tr.column(&tr.elastic_force, k)),
                "{integrator:?} {dense:?}: contact {k}"
            );
            assert_eq!(
                bits(rec.displacement_series(k).unwrap()),
                bits(tr.column(&tr.displacement, k)),
                "{integrator:?} {dense:?}: bead {k}"
            );
        }
        // Without displacements: the same forces, and no displacement series. Its
        // buffers are the dropped records' (this thread has made several): reused
        // memory, none of their values.
        let lean = simulate_forces_for(
            &chain,
            &settings,
            None,
            RecordOptions {
                displacements: false,
            },
        )
        .unwrap();
        assert!(!lean.has_displacements() && lean.displacement_series(0).is_none());
        for k in 0..chain.len() {
            assert_eq!(bits(lean.force_series(k)), bits(rec.force_series(k)));
        }
        // All columns in one pass (and in blocks of samples): the same series, past the
        // window too.
        let columns = rec.force_series_all(chain.len());
        assert_eq!(columns.len(), chain.len());
        for k in 0..chain.len() {
            assert_eq!(bits(columns.column(k).to_vec()), bits(rec.force_series(k)));
        }
    }
}

#[test]
fn a_force_record_on_reused_buffers_is_the_one_made_on_new_ones() {
    // A long PTFE record, dropped, then a short steel one on its buffers, against the
    // steel record made first on a thread of its own (new buffers).
    let record = |name: &str| {
        let setup = reference(name);
        let chain = Chain::from_setup(&setup).unwrap();
        simulate_forces(&chain, &setup.spec().simulation).unwrap()
    };
    let fresh = std::thread::spawn(move || {
        let rec = record("steel_chain");
        (0..rec.n)
            .map(|k| (rec.force_series(k), rec.displacement_series(k).unwrap()))
            .collect::<Vec<_>>()
    })
    .join()
    .unwrap();
    drop(record("ptfe_chain"));
    let reused = record("steel_chain");
    for (k, (f, u)) in fresh.iter().enumerate() {
        assert_eq!(&reused.force_series(k), f, "contact {k}");
        assert_eq!(&reused.displacement_series(k).unwrap(), u, "bead {k}");
    }
}

#[test]
fn early_stop_ends_the_run_once_the_needed_pulses_are_final_with_the_same_pulses() {
    // Steel over the setup's 2 ms at the camera rate. The first six contacts open after
    // their pulse (by 0.23 ms): a run that needs only them stops there. The pulse rule is
    // local, so a run that needs every contact stops too, once the wall's pulse window is
    // recorded, with the full run's pulses.
    use beadfit::forward::{forward_settings, Sampling};
    use beadfit::simulate::{simulate_forces_for, PulseNeeds, RecordOptions};
    let setup = reference("steel_chain");
    let chain = Chain::from_setup(&setup).unwrap();
    let obs = setup.spec().observables;
    let settings = forward_settings(&setup.spec().simulation, &Sampling::default());
    let pulses = |rec: &beadfit::simulate::ForceRecord, contacts: usize| {
        let forces: Vec<Vec<f64>> = (0..contacts).map(|k| rec.force_series(k)).collect();
        contact_observations(0.0, rec.interval, &forces, &obs)
    };
    let needs = |contacts: std::ops::Range<usize>| PulseNeeds {
        contacts: contacts.collect(),
        observables: obs,
    };
    let full = simulate_forces(&chain, &settings).unwrap();
    let early = simulate_forces_for(
        &chain,
        &settings,
        Some(&needs(0..6)),
        RecordOptions::default(),
    )
    .unwrap();
    assert!(!full.stats.stopped_early);
    assert!(early.stats.stopped_early);
    assert!(
        early.samples() * 5 < full.samples(),
        "stopped at sample {} of {}",
        early.samples(),
        full.samples()
    );
    let (a, b) = (pulses(&early, 6), pulses(&full, 6));
    assert_eq!(b.len(), 6);
    // Identical, not merely close: the stop rule guarantees the same samples decide.
    assert_eq!(a, b);
    let all = simulate_forces_for(
        &chain,
        &settings,
        Some(&needs(0..chain.len())),
        RecordOptions::default(),
    )
    .unwrap();
    assert!(all.stats.stopped_early);
    assert!(all.samples() < full.samples());
    assert_eq!(pulses(&all, chain.len()).len(), chain.len());
    assert_eq!(pulses(&all, chain.len()), pulses(&full, chain.len()));
}

#[test]
fn early_stop_predictions_equal_the_full_runs_on_the_studies() {
    use beadfit::calibrate::study::Study;
    use beadfit::forward::ForwardModel;
    for name in ["ptfe_chain", "steel_chain", "steel_ptfe_impurity"] {
        let path = format!("{}/studies/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        let study = Study::from_path(path).unwrap();
        let model = |early_stop: bool| {
            let mut spec = study.setup.spec().clone();
            spec.simulation.forward_early_stop = early_stop;
            ForwardModel::new(
                Setup::from_spec(spec, study.setup.path()).unwrap(),
                study.targets(),
                &study.observations,
                study.spec.sampling,
            )
            .unwrap()
        };
        let (early, full) = (model(true), model(false));
        let mut x = study.starts();
        for _ in 0..2 {
            let (a, b) = (early.predict(&x).unwrap(), full.predict(&x).unwrap());
            assert_eq!(a, b, "{name} at {x:?}");
            // Another point: 10 % off in every parameter.
            x.iter_mut().for_each(|v| *v *= 1.1);
        }
    }
}

#[test]
fn speed_dependent_properties_are_power_laws_of_the_strike_s_speed() {
    let text = std::fs::read_to_string(format!(
        "{}/data/setups/ptfe_chain.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
        + "\n[speed_dependence]\nreference_speed = 1.29\nexponents = { \"material.ptfe.youngs_modulus\" = 0.2, \"damping.ptfe.ptfe.alpha\" = -0.5 }\n";
    let setup = Setup::from_toml_str(&text, "ptfe_speed.toml").unwrap();
    let plain = reference("ptfe_chain");
    let at = |s: &Setup, v: f64| {
        let mut s = s.clone();
        s.set("striker.velocity", v).unwrap();
        Chain::from_setup(&s).unwrap()
    };
    // At V_ref the setup's values; at 2 V_ref, A (identical beads: A ~ E) and alpha
    // change by 2^0.2 and 2^-0.5; the wall contact's A by less (E* mixes the wall's).
    let (base, fast) = (at(&setup, 1.29), at(&setup, 2.58));
    assert_eq!(base.hertz, at(&plain, 1.29).hertz);
    assert_relative_eq!(
        fast.hertz[0] / base.hertz[0],
        2f64.powf(0.2),
        max_relative = 1e-12
    );
    assert_relative_eq!(
        fast.alpha[0] / base.alpha[0],
        2f64.powf(-0.5),
        max_relative = 1e-12
    );
    let wall = fast.hertz[46] / base.hertz[46];
    assert!(wall > 1.0 && wall < 2f64.powf(0.2), "{wall}");
    assert!(fast.speed_dependent && !at(&plain, 2.58).speed_dependent);
    // The exponent is a target; a field that may not depend on speed is refused.
    assert_eq!(
        setup.get("speed_exponent.damping.ptfe.ptfe.alpha").unwrap(),
        -0.5
    );
    let bad = text.replace(
        "\"damping.ptfe.ptfe.alpha\" = -0.5",
        "\"material.ptfe.density\" = 1.0",
    );
    let err = Setup::from_toml_str(&bad, "ptfe_speed.toml")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("material.ptfe.density") && err.contains("ptfe_speed.toml"),
        "{err}"
    );
    let bad = text.replace("= -0.5", "= 40.0");
    let err = Setup::from_toml_str(&bad, "ptfe_speed.toml")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("damping.ptfe.ptfe.alpha") && err.contains("4e1"),
        "{err}"
    );
}
