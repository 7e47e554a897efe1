"""The Python package (python/, PyO3) against the binary: the same numbers and messages.

Needs the package installed in the interpreter that runs pytest (`pip install ./python`)
and the binary ($BEADFIT_BIN, default target/release/beadfit).
"""

import json
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pandas as pd
import pytest

warnings.filterwarnings("ignore", category=FutureWarning)
import arviz as az  # noqa: E402

import beadfit  # noqa: E402
from conftest import BIN, ROOT, run  # noqa: E402

STEEL = ROOT / "data" / "setups" / "steel_chain.toml"
PTFE_DATA = ROOT / "data" / "reference" / "ptfe_per_interface"
PTFE_STUDY = ROOT / "studies" / "ptfe_per_interface.toml"


def read_columns(path):
    """A CSV written by the binary as (first column, array of the others)."""
    table = pd.read_csv(path, comment="#")
    return table.iloc[:, 0].to_numpy(), table.iloc[:, 1:].to_numpy()


def test_simulate_gives_the_binarys_series(tmp_path):
    sim = beadfit.simulate(STEEL)
    run("simulate", str(STEEL), "--out", "sim", cwd=tmp_path)
    t, u = read_columns(tmp_path / "sim" / "displacement.csv")
    _, f = read_columns(tmp_path / "sim" / "force.csv")
    assert sim.displacement.shape == u.shape == (len(sim.time), 47)
    np.testing.assert_allclose(sim.time, t, rtol=1e-15, atol=0)
    np.testing.assert_allclose(sim.displacement, u, rtol=1e-14, atol=1e-300)
    np.testing.assert_allclose(sim.force, f, rtol=1e-14, atol=1e-300)
    summary = json.loads((tmp_path / "sim" / "summary.json").read_text())
    assert sim.summary["wave_speed"] == summary["wave_speed"]
    # The forward model's energy bookkeeping reaches Python intact.
    assert np.abs(sim.energy["balance_error"]).max() < 1e-8 * sim.initial_energy


def test_a_dict_setup_is_the_file_it_spells():
    import tomllib

    as_dict = tomllib.loads(STEEL.read_text())
    a, b = beadfit.simulate(as_dict), beadfit.simulate(STEEL)
    np.testing.assert_array_equal(a.displacement, b.displacement)


def test_bad_input_raises_value_error_with_the_binarys_message(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(STEEL.read_text().replace("beads = 47", "beads = 0"))
    with pytest.raises(ValueError) as err:
        beadfit.simulate(bad)
    out = subprocess.run([str(BIN), "simulate", str(bad), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True)
    assert out.returncode != 0
    assert out.stderr.strip() == f"error: {err.value}"
    assert "beads" in str(err.value) and str(bad) in str(err.value)
    with pytest.raises(ValueError, match="alpha or e"):
        beadfit.restitution()


def test_observe_same_strike_refuses_files_on_different_time_grids_as_the_binary_does(tmp_path):
    # Merged row by row, the files must share one time grid: b.csv starts 4.5 us later.
    for name, t0 in [("a.csv", 0.0), ("b.csv", 4.5e-6)]:
        rows = ["time_s,bead_5,bead_6"] + [f"{t0 + k * 9e-6!r},0,0" for k in range(20)]
        (tmp_path / name).write_text("\n".join(rows) + "\n")
    files = [tmp_path / "a.csv", tmp_path / "b.csv"]
    with pytest.raises(ValueError) as err:
        beadfit.observe(files, STEEL, same_strike=True)
    out = subprocess.run([str(BIN), "observe", *map(str, files), "--same-strike", "--setup",
                          str(STEEL), "--out", str(tmp_path / "o.csv")],
                         capture_output=True, text=True)
    assert out.returncode != 0
    assert out.stderr.strip() == f"error: {err.value}"
    assert "must share one time grid" in str(err.value) and "b.csv" in str(err.value)


def test_observe_from_arrays_equals_observe_from_files():
    files = sorted(PTFE_DATA.glob("interface_*.csv"))[:3]
    from_files = beadfit.observe(files, PTFE_DATA / "setup.toml")
    tables = {}
    for f in files:
        table = pd.read_csv(f)
        tables[f.stem] = {c: table[c].to_numpy() for c in table.columns}
    from_arrays = beadfit.observe(tables, PTFE_DATA / "setup.toml")
    assert from_files.recording == from_arrays.recording == [
        r for r in from_files.recording if r in {f.stem for f in files}
    ]
    np.testing.assert_array_equal(from_files.value, from_arrays.value)
    np.testing.assert_array_equal(from_files.sigma, from_arrays.sigma)
    assert from_files.correlations == from_arrays.correlations


def test_observe_gives_the_binarys_observations(tmp_path):
    files = sorted(PTFE_DATA.glob("interface_*.csv"))[:4]
    obs = beadfit.observe(files, PTFE_DATA / "setup.toml")
    out = run("observe", *map(str, files), "--setup", str(PTFE_DATA / "setup.toml"), "--out",
              "obs.csv", cwd=tmp_path)
    assert obs.noise_summary.startswith("noise: bead sd ")
    assert obs.noise_summary in out.stdout.splitlines()
    theirs = pd.read_csv(tmp_path / "obs.csv")
    assert list(theirs["recording"]) == obs.recording
    assert list(theirs["kind"]) == obs.kind
    np.testing.assert_array_equal(theirs["value"].to_numpy(), obs.value)
    np.testing.assert_array_equal(theirs["sigma"].to_numpy(), obs.sigma)


def test_observe_warns_in_the_binarys_words(tmp_path):
    # A record cut to its first tenth (90 us) ends inside its pulse's window, which is
    # left out: Python lists the warnings the binary prints on standard error, word for
    # word.
    files = sorted(PTFE_DATA.glob("interface_*.csv"))[:3]
    lines = files[1].read_text().splitlines()
    cut = tmp_path / files[1].name
    cut.write_text("\n".join(lines[: len(lines) // 10]) + "\n")
    files[1] = cut
    obs = beadfit.observe(files, PTFE_DATA / "setup.toml")
    out = run("observe", *map(str, files), "--setup", str(PTFE_DATA / "setup.toml"), "--out",
              "obs.csv", cwd=tmp_path)
    printed = [l.removeprefix("warning: ") for l in out.stderr.splitlines()
               if l.startswith("warning: ")]
    assert obs.warnings, "the cut record should leave a pulse out"
    assert obs.warnings == printed


def test_the_example_prints_the_clis_estimates_and_intervals(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "python" / "examples" / "calibrate_ptfe.py")],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    run("fit", str(PTFE_STUDY), "--out", "fit", cwd=tmp_path)
    cli = json.loads((tmp_path / "fit" / "fit.json").read_text())
    ours = beadfit.fit(PTFE_STUDY)
    for p, q in zip(cli["parameters"], ours["parameters"]):
        assert p["target"] == q["target"]
        assert (p["estimate"], p["sd"], p["ci95"]) == (q["estimate"], q["sd"], q["ci95"])
    for target in ("material.ptfe.youngs_modulus", "damping.ptfe.ptfe.alpha"):
        p = next(p for p in cli["parameters"] if p["target"] == target)
        lo, hi = p["ci95"]
        line = f"{target:<32} {p['estimate']:.6e}  sd {p['sd']:.4e}  95% [{lo:.6e}, {hi:.6e}]"
        assert line in out.stdout, (line, out.stdout)
    e = cli["restitution"][0]
    assert f"e = {e['e']:.4f} (95% [{e['ci95'][0]:.4f}, {e['ci95'][1]:.4f}])" in out.stdout


def test_restitution_is_the_binarys():
    out = json.loads(run("restitution", "--alpha", "0.3", "--json", cwd=ROOT).stdout)
    assert beadfit.restitution(alpha=0.3) == out["e"]
    assert abs(beadfit.restitution(e=out["e"]) - 0.3) < 1e-9


STEEL_SMALL = (
    STEEL.read_text()
    .replace("beads = 47", "beads = 10")
    .replace("duration = 2.0e-3", "duration = 4.0e-4")
    .replace("[simulation]", "[simulation]\nrtol = 1e-8\natol = 1e-8")
)

STUDY = """name = "package_check"
setup = "data/setup.toml"
observations = "data/observations.csv"
[[parameter]]
target = "material.chrome_steel.youngs_modulus"
bounds = [5.0e10, 1.0e12]
prior = { distribution = "lognormal", median = 2.0e11, sigma = 0.5 }
[[parameter]]
target = "damping.chrome_steel.chrome_steel.alpha"
bounds = [0.0, 0.5]
prior = { distribution = "uniform" }
[[parameter]]
target = "striker.velocity"
bounds = [0.5, 2.5]
prior = { distribution = "normal", mean = 1.49, sd = 0.1 }
[sample]
chains = 4
warmup = 100
steps = STEPS
seed = 5
"""


@pytest.fixture(scope="module")
def steel_study(tmp_path_factory):
    d = tmp_path_factory.mktemp("package")
    (d / "setup.toml").write_text(STEEL_SMALL)
    run("synth", "setup.toml", "--out", "data", "--seed", "41", cwd=d)
    (d / "study.toml").write_text(STUDY.replace("STEPS", "1000"))
    return d


def test_sample_gives_inference_data_with_one_chain_per_ensemble(steel_study):
    d = steel_study
    idata = beadfit.sample(d / "study.toml", out=d / "post", progress=False)
    post = idata.posterior
    assert post.sizes["chain"] == 4 and post.sizes["draw"] == 16 * 1000
    assert "material.chrome_steel.youngs_modulus" in post.data_vars
    assert {"lp", "acceptance_rate"} <= set(idata.sample_stats.data_vars)
    # The observations the study uses (its default kinds), each the file's value.
    obs = pd.read_csv(d / "data" / "observations.csv")
    value = {(k, i): v for k, i, v in zip(obs["kind"], obs["index"], obs["value"])}
    y = idata.observed_data["y"]
    labels = [str(x).split("/") for x in y["observation"].values]
    assert 0 < len(labels) <= len(obs)
    for (_, kind, index), v in zip(labels, y.values):
        assert value[(kind, int(index))] == v
    assert post["predicted"].shape == (4, 16 * 1000, len(labels))
    # Each prediction sits with its own observation (the data are the model's own).
    z = (post["predicted"].mean(("chain", "draw")).values - y.values) / idata.constant_data["sigma"].values
    assert np.abs(z).max() < 5, z
    # The same numbers as beadfit's summary.csv, read from the package's InferenceData.
    ours = pd.read_csv(d / "post" / "summary.csv").set_index("name")
    names = [n for n in ours.index if n != "lp__" and not n.startswith("predicted.")]
    theirs = az.summary(idata, var_names=names, kind="all", round_to="none", hdi_prob=0.95)
    for n in names:
        a, b = ours.loc[n], theirs.loc[n]
        sd = a["sd"]
        assert abs(a["mean"] - b["mean"]) <= 0.01 * sd, n
        assert abs(a["sd"] - b["sd"]) <= 0.01 * sd, n
        assert abs(a["hdi95_low"] - b["hdi_2.5%"]) <= 0.01 * sd, n
        assert abs(a["hdi95_high"] - b["hdi_97.5%"]) <= 0.01 * sd, n
        assert abs(a["ess_bulk"] / b["ess_bulk"] - 1) <= 0.10, (n, a["ess_bulk"], b["ess_bulk"])
        assert abs(a["ess_tail"] / b["ess_tail"] - 1) <= 0.10, (n, a["ess_tail"], b["ess_tail"])
        assert abs(a["rhat"] - b["r_hat"]) <= 0.005, (n, a["rhat"], b["r_hat"])


def test_progress_reaches_python_and_an_exception_in_it_stops_the_run(steel_study):
    d = steel_study
    (d / "short.toml").write_text(STUDY.replace("STEPS", "200").replace("package_check", "short"))
    seen = []

    def progress(iteration, total, acceptance, failures):
        seen.append((iteration, total))
        if iteration >= total // 2:
            raise RuntimeError("stop here")

    with pytest.raises(RuntimeError, match="stop here"):
        beadfit.sample(d / "short.toml", out=d / "short", progress=progress)
    total = seen[0][1]
    assert total == 300 and 40 <= len(seen) <= 60, seen
    assert all(b[0] > a[0] for a, b in zip(seen, seen[1:]))
    assert (d / "short" / "checkpoint.json").exists()
    # The run continues from its checkpoint to the end, quietly.
    idata = beadfit.sample(d / "short.toml", out=d / "short", resume=True, progress=False)
    assert idata.posterior.sizes["draw"] == 16 * 200


def test_ctrl_c_stops_sampling_with_keyboard_interrupt_and_keeps_the_checkpoint(steel_study):
    d = steel_study
    (d / "long.toml").write_text(STUDY.replace("STEPS", "1000000").replace("package_check", "long"))
    # An interpreter installs Python's Ctrl-C handler only if SIGINT was not ignored when
    # it started, and a job started in the background of a non-interactive shell (as a
    # CI runner may start this suite) inherits SIGINT ignored: install it, as a terminal
    # session has it.
    script = (
        "import signal; signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "import beadfit, sys\n"
        "try:\n"
        f"    beadfit.sample({str(d / 'long.toml')!r}, out={str(d / 'long')!r})\n"
        "except KeyboardInterrupt as e:\n"
        "    print('interrupted:', e); sys.exit(3)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    # Wait for the sampler to run (its draws file under construction), then press Ctrl-C.
    partial = d / "long" / "draws_chain_0.csv.partial"
    deadline = time.time() + 120
    while not partial.exists() and p.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    assert partial.exists(), p.communicate()
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 3, (out, err)
    assert "resume=True" in out
    assert (d / "long" / "checkpoint.json").exists()
    assert not list((d / "long").glob("draws_chain_*.csv"))


def test_observe_at_a_fit_gives_the_binarys_second_pass(tmp_path):
    files = sorted(PTFE_DATA.glob("interface_*.csv"))[:4]
    run("fit", str(PTFE_STUDY), "--out", "fit", cwd=tmp_path)
    obs = beadfit.observe(files, PTFE_DATA / "setup.toml", at=tmp_path / "fit")
    run("observe", *map(str, files), "--setup", str(PTFE_DATA / "setup.toml"), "--out", "obs.csv",
        "--at", "fit", cwd=tmp_path)
    theirs = pd.read_csv(tmp_path / "obs.csv")
    assert list(theirs["recording"]) == obs.recording
    np.testing.assert_array_equal(theirs["value"].to_numpy(), obs.value)
    np.testing.assert_array_equal(theirs["sigma"].to_numpy(), obs.sigma)
    # Calibrated on the model, not the same as the first pass.
    first = beadfit.observe(files, PTFE_DATA / "setup.toml")
    assert not np.array_equal(first.sigma, obs.sigma)


def _small_campaign(d):
    """A 12-bead steel chain filmed by beadfit's camera at interfaces 2, 4 and 6 (one
    strike each), and its campaign file."""
    setup = STEEL.read_text().replace("beads = 47", "beads = 12").replace(
        "duration = 2.0e-3", "duration = 4.0e-4"
    )
    (d / "setup.toml").write_text(setup)
    run("synth", "setup.toml", "--out", "ds", "--protocol", "per-interface",
        "--interfaces", "2,4,6", "--frames", "--seed", "3", "--trigger-force", "5", cwd=d)
    recordings = "".join(
        f'[[recording]]\npath = "ds/frames/interface_{i:02d}"\ninterface = {i}\n\n' for i in (2, 4, 6)
    )
    (d / "campaign.toml").write_text(
        'name = "steel_small"\nsetup = "setup.toml"\n\n' + recordings + """
[[parameter]]
target = "material.chrome_steel.youngs_modulus"
bounds = [5.0e10, 5.0e11]
prior = { distribution = "lognormal", median = 2.1e11, sigma = 1.0 }

[[parameter]]
target = "damping.chrome_steel.chrome_steel.alpha"
bounds = [0.0, 1.0]
prior = { distribution = "uniform" }

[recordings]
velocity = { distribution = "normal", mean = 1.49, sd = 0.102 }
trigger_force = 5.0

[sample]
chains = 2
walkers = 8
warmup = 20
steps = 40
seed = 7
""")
    return d / "campaign.toml"


def test_calibrate_gives_the_binarys_report_and_inference_data(tmp_path):
    campaign = _small_campaign(tmp_path)
    run("calibrate", "campaign.toml", "--out", "cli", cwd=tmp_path)
    r = beadfit.calibrate(campaign, out=tmp_path / "py", progress=False)
    assert [s["stage"] for s in r["stages"]] == [
        "measure/interface_02", "measure/interface_04", "measure/interface_06",
        "observe1", "fit1", "observe2", "study", "checks"]
    assert all("ran" in s["status"] for s in r["stages"]), r["stages"]
    cli = json.loads((tmp_path / "cli" / "report" / "steel_small" / "results.json").read_text())
    ours = r["results"]
    # The same numbers as the binary's run (everything but the wall times).
    for key in ("fit", "fit_chi_square", "summary", "posterior_median"):
        assert json.dumps(ours[key], sort_keys=True) == json.dumps(cli[key], sort_keys=True), key
    post = r["idata"].posterior
    assert post.sizes["chain"] == 2
    assert "material.chrome_steel.youngs_modulus" in post.data_vars
    # Run again: every stage kept.
    again = beadfit.calibrate(campaign, out=tmp_path / "py", progress=False)
    assert all(s["status"] == "up_to_date" for s in again["stages"]), again["stages"]
    assert again["headline"] == r["headline"]
