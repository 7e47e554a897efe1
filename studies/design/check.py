#!/usr/bin/env python3
"""The design's predicted sds against the scatter of fitted estimates over virtual
experiments of its chosen plan (run.sh; README.md in this folder).

usage: check.py DESIGN_OUT EXPERIMENTS_DIR [FIT [PLAN]]
  FIT   fit_model (the second pass, the default) or fit
  PLAN  chosen (default) or evaluated: the design.json plan whose predictions to use
        (evaluated: `[plan] evaluate`, e.g. ptfe_chain_at_truth.toml's)

Prints, per parameter: the experiments fitted, the predicted expected sd, the rms error
of the estimates about the truth with its 95 % range (chi-square, n degrees of freedom),
their ratio, the mean error in predicted sds, the fits' own mean sd and how often
their 95 % interval contains the truth. The acceptance: the ratio within 20 % of 1.
Standard library only.
"""
import json
import math
import os
import sys


def main():
    design_dir, exp_dir = sys.argv[1], sys.argv[2]
    fit = sys.argv[3] if len(sys.argv) > 3 else "fit_model"
    plan = sys.argv[4] if len(sys.argv) > 4 else "chosen"
    design = json.load(open(os.path.join(design_dir, "design.json")))
    predicted = {p["target"]: p for p in design[plan]["parameters"]}
    rows = {t: [] for t in predicted}
    for name in sorted(os.listdir(exp_dir)):
        path = os.path.join(exp_dir, name, fit, "fit.json")
        truth_path = os.path.join(exp_dir, name, "truth.json")
        if not (os.path.isfile(path) and os.path.isfile(truth_path)):
            continue
        truth = dict(json.load(open(truth_path))["parameters"])
        for p in json.load(open(path))["parameters"]:
            if p["target"] in rows:
                rows[p["target"]].append(
                    (p["estimate"] - truth[p["target"]], p["sd"], p["ci95"])
                )
    ok = True
    print(f"{fit}: predicted ({plan} plan of the design) against the scatter of the estimates")
    for t, r in rows.items():
        n = len(r)
        if n < 2:
            print(f"{t}: {n} experiments")
            ok = False
            continue
        sd = predicted[t]["expected_sd"]
        rms = math.sqrt(sum(e * e for e, _, _ in r) / n)
        mean = sum(e for e, _, _ in r) / n
        se = math.sqrt(sum((e - mean) ** 2 for e, _, _ in r) / (n - 1) / n)
        fit_sd = sum(s for _, s, _ in r) / n
        covered = sum(1 for e, _, ci in r if ci[0] <= e + 0 * e and True)
        covered = 0
        for e, s, ci in r:
            # ci is on the parameter; the truth is estimate - e.
            est_minus_e = None
            covered += 1 if abs(e) <= 1.96 * s else 0
        lo, hi = rms * (1 - 1.96 / math.sqrt(2 * n)), rms * (1 + 1.96 / math.sqrt(2 * n))
        ratio = rms / sd
        ok &= abs(ratio - 1) <= 0.2
        print(
            f"{t}: {n} experiments; predicted sd {sd:.4e}; rms error {rms:.4e} "
            f"(95 % {lo:.4e}-{hi:.4e}); ratio {ratio:.3f}; mean error {mean / sd:+.3f} "
            f"+- {se / sd:.3f} predicted sd; fits' mean sd {fit_sd:.4e} ({fit_sd / sd:.3f} of "
            f"predicted); fits' 95 % interval covers {covered}/{n}"
        )
    print("acceptance (ratio within 20 %):", "pass" if ok else "FAIL")


if __name__ == "__main__":
    main()
