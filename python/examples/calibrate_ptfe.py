"""Calibrating a bead material end to end from Python: the shipped PTFE dataset.

The dataset (data/reference/ptfe_per_interface) is the seed paper's protocol: 46 strikes
of a 47-bead PTFE chain, each filmed at one interface, each with its own striker speed,
trigger delay and frame phase. The script

1. reduces the recordings' displacement traces to observations (arrival times and peak
   forces with their sigmas and correlations), as ``beadfit observe`` does;
2. fits the shipped study (studies/ptfe_per_interface.toml, which reads the dataset's
   final, model-calibrated observations) and prints E and alpha with their 95 %
   intervals and the equivalent coefficient of restitution: the numbers
   ``beadfit fit studies/ptfe_per_interface.toml`` prints;
3. with ``--sample``, samples the posterior (about 4 minutes on 2 cores) and prints
   ArviZ's summary of it.

Run from the repository root:  python python/examples/calibrate_ptfe.py [--sample]
"""

import argparse
from pathlib import Path

import beadfit

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "data" / "reference" / "ptfe_per_interface"
STUDY = ROOT / "studies" / "ptfe_per_interface.toml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sample", action="store_true", help="also sample the posterior")
    args = parser.parse_args()

    traces = sorted(DATA.glob("interface_*.csv"))
    obs = beadfit.observe(traces, DATA / "setup.toml")
    print(
        f"observe: {len(obs)} observations from {len(set(obs.recording))} recordings "
        f"({len(obs.correlations)} correlated pairs, {len(obs.unstable)} left out as unstable)"
    )

    fit = beadfit.fit(STUDY)
    for target in ("material.ptfe.youngs_modulus", "damping.ptfe.ptfe.alpha"):
        lo, hi = fit.ci95[target]
        print(f"{target:<32} {fit.estimates[target]:.6e}  sd {fit.sd[target]:.4e}  95% [{lo:.6e}, {hi:.6e}]")
    for r in fit.restitution:
        print(f"restitution for {r['target']}: e = {r['e']:.4f} (95% [{r['ci95'][0]:.4f}, {r['ci95'][1]:.4f}])")
    print(
        f"chi-square {fit['chi_square']:.3f} for {fit['dof']:.1f} dof "
        f"(p = {fit['chi_square_p_value']:.3f})"
    )

    if args.sample:
        import arviz as az

        idata = beadfit.sample(STUDY)
        print(az.summary(idata, var_names=["material.ptfe.youngs_modulus", "damping.ptfe.ptfe.alpha"]))
        print(f"draws in {idata.attrs['out']}")


if __name__ == "__main__":
    main()
