"""Bias and coverage of the fitted parameters over many virtual experiments (run.sh).

usage: python3 bias.py OUT CONFIG HALF_WIDTH

For each parameter: the mean error (estimate - truth) in units of the shipped study's
posterior sd (so 0.5 means half an sd of what a user reports), its standard error, the
scatter, and how often the fit's 95 % interval scaled by sqrt(max(1, reduced chi-square))
-- narrowed to 90 % -- contains the truth. Standard library only.
"""
import glob
import json
import math
import statistics as st
import sys

out, config, h = sys.argv[1], sys.argv[2], sys.argv[3]
# Posterior sds of the shipped reports (reports/<config>/report.md), the unit of the bias.
POSTERIOR_SD = {
    "ptfe_chain": {"material.ptfe.youngs_modulus": 0.57e6,
                   "damping.ptfe.ptfe.alpha": 1.28e-3, "striker.velocity": 2.9e-3},
    "steel_chain": {"material.chrome_steel.youngs_modulus": 150e6,
                    "damping.chrome_steel.chrome_steel.alpha": 1.55e-4,
                    "striker.velocity": 2.28e-3},
}[config]
err = {k: [] for k in POSTERIOR_SD}
cover = {k: 0 for k in POSTERIOR_SD}
chi = []
for f in sorted(glob.glob(f"{out}/{config}-*/fit_h{h}/fit.json")):
    fit = json.load(open(f))
    truth = json.load(open(f.rsplit("/", 2)[0] + "/truth.json"))
    true = dict(truth["parameters"])
    true["striker.velocity"] = truth["striker_velocity"]
    scale = math.sqrt(max(1.0, fit["reduced_chi_square"]))
    chi.append(fit["reduced_chi_square"])
    for p in fit["parameters"]:
        e = p["estimate"] - true[p["target"]]
        err[p["target"]].append(e / POSTERIOR_SD[p["target"]])
        cover[p["target"]] += abs(e) < 1.645 * p["sd"] * scale
n = len(chi)
print(f"{config}, crossing_fit_half_width = {h}: {n} virtual experiments; "
      f"reduced chi-square median {st.median(chi):.2f}, max {max(chi):.1f}")
print(f"{'parameter':<42} {'bias/sd':>8} {'+-':>5} {'scatter':>8} {'90% cover':>10}")
for k, e in err.items():
    print(f"{k:<42} {st.mean(e):>+8.2f} {st.stdev(e) / math.sqrt(n):>5.2f} "
          f"{st.stdev(e):>8.2f} {cover[k]:>5d}/{n}")
