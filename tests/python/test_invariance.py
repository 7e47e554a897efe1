"""Invariance (metamorphic) tests on traces beadfit did not make: an independently written
chain model (studies/independent/chain_traces.py, scipy's DOP853) gives noise-free PTFE
traces; `beadfit observe` and `beadfit fit` run on them as a lab would run them. Each test
changes one thing that carries no information and checks that the answer does not move.

The binary is $BEADFIT_BIN (default target/release/beadfit).
"""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT, run

SCRIPT = ROOT / "studies" / "independent" / "chain_traces.py"
SETUP = ROOT / "data" / "reference" / "ptfe_chain" / "setup.toml"
FPS = 111111.0
TRUTH = {"E": 856.4e6, "alpha": 0.30, "V": 1.29}

STUDY = """name = "{name}"
setup = "{setup}"
observations = "{observations}"

[[parameter]]
target = "material.ptfe.youngs_modulus"
bounds = [1.0e8, 1.0e10]
prior = {{ distribution = "lognormal", median = 1.0e9, sigma = 1.0 }}

[[parameter]]
target = "damping.ptfe.ptfe.alpha"
bounds = [0.0, 1.0]
prior = {{ distribution = "uniform" }}

[[parameter]]
target = "striker.velocity"
bounds = [0.5, 2.5]
prior = {{ distribution = "normal", mean = 1.29, sd = 0.11 }}
"""


def traces(out, *args):
    """Noise-free traces of the PTFE reference chain (its density) from the independent model."""
    subprocess.run(
        [sys.executable, str(SCRIPT), "--material", "ptfe", "--density", "2151",
         "--fps", str(FPS), "--out", str(out), *args],
        check=True, capture_output=True, text=True,
    )
    return out


def observe(dir, files, name="obs", same_strike=False):
    out = dir / f"{name}.csv"
    args = ["observe", *map(str, files), "--setup", str(SETUP), "--out", str(out)]
    if same_strike:
        args.append("--same-strike")
    run(*args, cwd=dir)
    return out


def fit(dir, observations, name):
    study = dir / f"{name}.toml"
    study.write_text(STUDY.format(name=name, setup=SETUP, observations=observations))
    run("fit", str(study), "--out", str(dir / name), cwd=dir)
    report = json.loads((dir / name / "fit.json").read_text())
    return {p["target"]: p["estimate"] for p in report["parameters"]}, report


def rows(path):
    with open(path) as f:
        return list(csv.reader(f))


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """The 9 ms record (1000 frames from impact) and its fit."""
    d = tmp_path_factory.mktemp("full")
    t = traces(d / "ptfe.csv", "--record", "9e-3")
    obs = observe(d, [t])
    est, report = fit(d, obs, "fit")
    return d, t, obs, est, report


def test_the_noise_free_record_is_fitted_exactly(full):
    _, _, _, est, report = full
    assert report["reduced_chi_square"] < 0.1
    assert abs(est["material.ptfe.youngs_modulus"] / TRUTH["E"] - 1) < 1e-5
    assert abs(est["damping.ptfe.ptfe.alpha"] / TRUTH["alpha"] - 1) < 1e-5
    assert abs(est["striker.velocity"] / TRUTH["V"] - 1) < 1e-5


def test_a_record_cut_from_9_to_7_ms_is_fitted_exactly_too(full, tmp_path):
    # The cut leaves out the pulses it cuts; the model is predicted over the same 778
    # frames, so the fit stays at the truth (before each recording had its own window,
    # E moved by +0.86 %, alpha by -5.6 %, V by -2.6 %, reduced chi-square 284,699).
    _, _, _, est9, _ = full
    t = traces(tmp_path / "ptfe.csv", "--record", "7e-3")
    obs = observe(tmp_path, [t])
    window = rows(tmp_path / "obs.windows.csv")
    first, interval, frames = window[1][1:]
    assert (float(first), int(frames)) == (0.0, 778)
    assert abs(float(interval) * FPS - 1) < 1e-12
    est7, report = fit(tmp_path, obs, "fit")
    assert report["reduced_chi_square"] < 0.1
    for k, v in est9.items():
        truth = {"material.ptfe.youngs_modulus": TRUTH["E"],
                 "damping.ptfe.ptfe.alpha": TRUTH["alpha"],
                 "striker.velocity": TRUTH["V"]}[k]
        assert abs(est7[k] / truth - 1) < 1e-5, (k, est7[k])
        assert abs(est7[k] / v - 1) < 1e-5, (k, est7[k], v)


def test_frames_before_impact_do_not_move_the_fit(full, tmp_path):
    _, _, _, est9, _ = full
    # 20 frames at rest before impact, then the same 1000 frames from impact.
    t = traces(tmp_path / "ptfe.csv", "--t0", repr(-20 / FPS), "--frames", "1020")
    obs = observe(tmp_path, [t])
    est, report = fit(tmp_path, obs, "fit")
    assert report["reduced_chi_square"] < 0.1
    for k, v in est9.items():
        assert abs(est[k] / v - 1) < 1e-6, (k, est[k], v)


def test_bead_columns_in_another_order_give_the_same_observations(full, tmp_path):
    _, _, obs, _, _ = full
    t = traces(tmp_path / "ptfe.csv", "--record", "9e-3", "--column-order", "shuffle",
               "--seed", "3")
    header = rows(t)[0]
    assert header[1:] != sorted(header[1:], key=lambda c: int(c.split("_")[1]))
    shuffled = observe(tmp_path, [t])
    assert shuffled.read_bytes() == obs.read_bytes()
    assert (tmp_path / "obs.correlations.csv").read_bytes() == \
        obs.with_name("obs.correlations.csv").read_bytes()


def test_a_same_strike_file_split_into_per_bead_files_gives_the_same_observations(full, tmp_path):
    _, t, _, _, _ = full
    table = rows(t)
    # Beads 1-20 in one file, 21-47 in another, the same time column in both.
    parts = [(1, 21), (21, 48)]
    files = []
    for i, (a, b) in enumerate(parts):
        path = tmp_path / f"part_{i}.csv"
        with open(path, "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            for row in table:
                w.writerow([row[0], *row[a:b]])
        files.append(path)
    whole = observe(tmp_path, [t], name="whole", same_strike=True)
    split = observe(tmp_path, files, name="split", same_strike=True)
    assert split.read_bytes() == whole.read_bytes()
    assert (tmp_path / "split.correlations.csv").read_bytes() == \
        (tmp_path / "whole.correlations.csv").read_bytes()
    # And the other way round: the files given in the other order.
    again = observe(tmp_path, files[::-1], name="again", same_strike=True)
    assert again.read_bytes() == whole.read_bytes()


def test_a_noisy_record_extended_by_a_millisecond_keeps_its_fit(tmp_path):
    # 0.5 um of white noise on every sample (the paper's resolution): a 12 ms record and
    # its first 11 ms (the same noise on the common frames), arrivals and peak forces of
    # contacts 2-29. The extra millisecond holds none of their pulses; the bootstrap draws
    # the same noise at every common frame (common random numbers), so the fit moves only
    # by what the extra frames tell the noise estimate: within 0.05 of its sd. (Longer
    # records do add observations of other kinds: a bead's peak displacement becomes one
    # once the reflection pulls the bead back from its plateau, which is information the
    # shorter record lacks; and an observation whose replicas jump near the 5 % limit can
    # fall on either side of it.)
    settings = tmp_path / "reduce.toml"
    settings.write_text('[reduce]\nkinds = ["arrival_time_s", "peak_force_n"]\n'
                        "contacts = [" + ", ".join(str(c) for c in range(2, 30)) + "]\n")
    d12, d11 = tmp_path / "r12", tmp_path / "r11"
    d12.mkdir()
    d11.mkdir()
    t12 = traces(d12 / "ptfe.csv", "--record", "12e-3", "--noise", "5e-7", "--seed", "5")
    table = rows(t12)
    with open(d11 / "ptfe.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(table[0])
        w.writerows(r for r in table[1:] if float(r[0]) <= 11e-3 + 1e-12)
    fits, keys = [], []
    for d, t in ((d12, t12), (d11, d11 / "ptfe.csv")):
        out = d / "obs.csv"
        run("observe", str(t), "--setup", str(SETUP), "--settings", str(settings),
            "--out", str(out), cwd=d)
        keys.append([r[:2] for r in rows(out)])
        fits.append(fit(d, out, "fit")[1])
    assert keys[0] == keys[1]
    sd = {p["target"]: p["sd"] for p in fits[0]["parameters"]}
    for a, b in zip(fits[0]["parameters"], fits[1]["parameters"]):
        assert abs(a["estimate"] - b["estimate"]) < 0.05 * sd[a["target"]], (a, b)
        assert abs(b["sd"] / a["sd"] - 1) < 0.05, (a, b)


def test_times_on_the_file_s_own_clock_with_the_trigger_stated_keep_the_fit(full, tmp_path):
    # The same frames written on a clock that starts 2.5 ms before the trigger, as a
    # lab's tracking software might, with the trigger's time stated in the preamble.
    _, t, _, est9, _ = full
    table = rows(t)
    shift = 2.5e-3
    path = tmp_path / "ptfe.csv"
    with open(path, "w", newline="") as f:
        f.write(f"# tracked elsewhere; camera clock\n# trigger_time_s = {shift!r}\n")
        w = csv.writer(f, lineterminator="\n")
        w.writerow(table[0])
        for row in table[1:]:
            w.writerow([repr(float(row[0]) + shift), *row[1:]])
    obs = observe(tmp_path, [path])
    est, report = fit(tmp_path, obs, "fit")
    assert report["reduced_chi_square"] < 0.1
    for k, v in est9.items():
        assert abs(est[k] / v - 1) < 1e-6, (k, est[k], v)
    window = rows(tmp_path / "obs.windows.csv")
    assert abs(float(window[1][1])) < 1e-15
