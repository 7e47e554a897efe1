"""ArviZ as an independent check of beadfit's draws files and diagnostics.

A virtual experiment on a short steel chain is sampled by the real binary; ArviZ's
CmdStan reader (`arviz.from_cmdstan`) must load every column of the draws files, and its
summary must agree with beadfit's summary.csv: means, sds and 95 % HDIs within 1 % of the
posterior sd, bulk and tail ESS within 10 %, R-hat within 0.005.

The binary is $BEADFIT_BIN (default target/release/beadfit, as `cargo test --release`
builds it).
"""

import warnings

import numpy as np
import pandas as pd
import pytest

warnings.filterwarnings("ignore", category=FutureWarning)
import arviz as az  # noqa: E402

from conftest import ROOT, run  # noqa: E402

SETUP = (ROOT / "data" / "setups" / "steel_chain.toml").read_text()
SETUP = (
    SETUP.replace("beads = 47", "beads = 10")
    .replace("duration = 2.0e-3", "duration = 4.0e-4")
    .replace("[simulation]", "[simulation]\nrtol = 1e-8\natol = 1e-8")
)

STUDY = """name = "arviz_check"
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
steps = 1000
seed = 5
"""


@pytest.fixture(scope="module")
def posterior(tmp_path_factory):
    d = tmp_path_factory.mktemp("arviz")
    (d / "setup.toml").write_text(SETUP)
    run("synth", "setup.toml", "--out", "data", "--seed", "41", cwd=d)
    (d / "study.toml").write_text(STUDY)
    run("sample", "study.toml", "--out", "post", cwd=d)
    files = sorted(str(p) for p in (d / "post").glob("draws_chain_*.csv"))
    assert len(files) == 4
    idata = az.from_cmdstan(posterior=files)
    ours = pd.read_csv(d / "post" / "summary.csv").set_index("name")
    return idata, ours, files


def column(name):
    return name.replace(".", "__")


def test_every_column_loads_with_one_chain_per_ensemble(posterior):
    idata, ours, files = posterior
    post = idata.posterior
    assert post.sizes["chain"] == 4
    # 16 walkers x 1000 stored steps per file, walker-major.
    assert post.sizes["draw"] == 16 * 1000
    names = [n for n in ours.index if n != "lp__"]
    for n in names:
        assert column(n) in post.data_vars, n
    assert "lp" in idata.sample_stats


def test_arviz_summary_agrees_with_beadfit(posterior):
    idata, ours, _ = posterior
    names = [n for n in ours.index if n != "lp__"]
    theirs = az.summary(
        idata, var_names=[column(n) for n in names], kind="all", round_to="none", hdi_prob=0.95
    )
    for n in names:
        a, b = ours.loc[n], theirs.loc[column(n)]
        sd = a["sd"]
        assert abs(a["mean"] - b["mean"]) <= 0.01 * sd, n
        assert abs(a["sd"] - b["sd"]) <= 0.01 * sd, n
        assert abs(a["hdi95_low"] - b["hdi_2.5%"]) <= 0.01 * sd, n
        assert abs(a["hdi95_high"] - b["hdi_97.5%"]) <= 0.01 * sd, n
        assert abs(a["ess_bulk"] / b["ess_bulk"] - 1) <= 0.10, (n, a["ess_bulk"], b["ess_bulk"])
        assert abs(a["ess_tail"] / b["ess_tail"] - 1) <= 0.10, (n, a["ess_tail"], b["ess_tail"])
        assert abs(a["rhat"] - b["r_hat"]) <= 0.005, (n, a["rhat"], b["r_hat"])


def test_interleaved_walkers_would_have_inflated_the_ess(posterior):
    # The reason for the walker-major layout: read step-major (walkers interleaved), the
    # same draws look nearly independent to a reader that takes a file for one chain.
    idata, ours, _ = posterior
    n = "material.chrome_steel.youngs_modulus"
    x = idata.posterior[column(n)].values  # chain, draw (walker-major)
    walkers, steps = 16, x.shape[1] // 16
    interleaved = x.reshape(4, walkers, steps).transpose(0, 2, 1).reshape(4, -1)
    inflated = az.ess(az.convert_to_dataset(interleaved), method="bulk")["x"].item()
    assert inflated > 3 * ours.loc[n, "ess_bulk"], (inflated, ours.loc[n, "ess_bulk"])
