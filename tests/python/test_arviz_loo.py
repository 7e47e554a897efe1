"""ArviZ as an independent check of beadfit's leave-one-recording-out cross-validation.

A virtual experiment in the paper's protocol (a 10-bead steel chain, one strike per
interface) is sampled by the real binary with a per-recording study. The draws files
carry each recording's log likelihood as `log_lik.<r>`; ArviZ's CmdStan reader must read
them as the log-likelihood group, and `az.loo` with beadfit's relative efficiency must
reproduce beadfit's PSIS-LOO (posterior.json's `loo`, loo.csv): elpd_loo within 1 %
(the acceptance's bound; the two follow the same algorithm, so they agree far closer),
its standard error and p_loo, and every recording's Pareto k and pointwise elpd.

The binary is $BEADFIT_BIN (default target/release/beadfit).
"""

import csv
import json
import warnings

import numpy as np
import pytest

warnings.filterwarnings("ignore")
import arviz as az  # noqa: E402

from conftest import ROOT, run  # noqa: E402

SETUP = (
    (ROOT / "data" / "setups" / "steel_chain.toml")
    .read_text()
    .replace("beads = 47", "beads = 10")
    .replace("duration = 2.0e-3", "duration = 4.0e-4")
)

STUDY = """name = "loo_check"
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
[recordings]
mode = "per_recording"
velocity = { distribution = "normal", mean = 1.49, sd = 0.1 }
trigger_force = 5.0
[sample]
chains = 4
walkers = 8
warmup = 50
steps = 300
seed = 5
# PSIS alone, as ArviZ computes it (no exact refits of high-k recordings).
loo_refit = 0
"""


@pytest.fixture(scope="module")
def sampled(tmp_path_factory):
    d = tmp_path_factory.mktemp("loo")
    (d / "setup.toml").write_text(SETUP)
    run(
        "synth", "setup.toml", "--protocol", "per-interface", "--velocity-sd", "0.1",
        "--trigger-force", "5", "--seed", "41", "--out", "data", cwd=d,
    )
    (d / "study.toml").write_text(STUDY)
    run("sample", "study.toml", "--out", "post", cwd=d)
    files = sorted(str(p) for p in (d / "post").glob("draws_chain_*.csv"))
    idata = az.from_cmdstan(posterior=files, log_likelihood="log_lik")
    ours = json.loads((d / "post" / "posterior.json").read_text())["loo"]
    with open(d / "post" / "loo.csv") as f:
        rows = list(csv.DictReader(f))
    return idata, ours, rows


def test_arviz_reads_one_log_likelihood_per_recording(sampled):
    idata, ours, rows = sampled
    ll = idata.log_likelihood["log_lik"]
    assert ll.shape[-1] == len(ours["recordings"]) == len(rows) == 9
    assert [r["recording"] for r in rows] == ours["recordings"]
    assert ll.shape[0] * ll.shape[1] == ours["draws"]


def test_arviz_loo_reproduces_beadfit_s(sampled):
    idata, ours, rows = sampled
    theirs = az.loo(idata, reff=ours["reff"], pointwise=True)
    assert abs(theirs.elpd_loo - ours["elpd"]) <= 0.01 * abs(ours["elpd"])
    assert theirs.elpd_loo == pytest.approx(ours["elpd"], rel=1e-9, abs=1e-9)
    assert theirs.se == pytest.approx(ours["se"], rel=1e-9)
    assert theirs.p_loo == pytest.approx(ours["p_loo"], rel=1e-7, abs=1e-9)
    k = np.array([float(r["pareto_k"]) for r in rows])
    np.testing.assert_allclose(theirs.pareto_k.values, k, rtol=1e-9, atol=1e-12)
    elpd_i = np.array([float(r["elpd_loo"]) for r in rows])
    np.testing.assert_allclose(theirs.loo_i.values, elpd_i, rtol=1e-9, atol=1e-9)
    high = [r["recording"] for r, kk in zip(rows, k) if kk > ours["good_k"]]
    assert high == ours["high_k"]
