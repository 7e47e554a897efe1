#!/usr/bin/env python3
"""Summary of studies/rate_dependence/run.sh: per virtual experiment, each model's fit
(reduced chi-square, E and the damping parameter against the truth, the speed exponents'
95 % intervals) and, where the posteriors were sampled, the PSIS-LOO comparison.

usage: summary.py OUT TRUTH   (TRUTH: kuwabara_kono, sls or tsuji)
"""
import csv
import json
import math
import sys
from pathlib import Path

out, truth_law = Path(sys.argv[1]), sys.argv[2]
MODELS = ["tsuji", "tsuji_speed", "kuwabara_kono", "sls"]
DAMPING = {"tsuji": "alpha", "tsuji_speed": "alpha", "kuwabara_kono": "gamma", "sls": "tau"}


def fit(d, model):
    try:
        return json.loads((d / f"fit_{model}" / "fit.json").read_text())
    except (OSError, ValueError):
        return None


def param(f, suffix):
    for p in f["parameters"]:
        if p["target"].endswith(suffix):
            return p
    return None


rows = []
for d in sorted(out.glob(f"{truth_law}-*")):
    if not d.is_dir() or not (d / "truth.json").exists():
        continue
    truth = dict((k, v) for k, v in json.loads((d / "truth.json").read_text())["parameters"])
    row = {"experiment": d.name}
    for m in MODELS:
        f = fit(d, m)
        if f is None:
            continue
        row[f"{m}.reduced_chi2"] = f["reduced_chi_square"]
        row[f"{m}.chi2"] = f["chi_square"]
        row[f"{m}.dof"] = f["dof"]
        if "chi_square_p_value" in f:
            row[f"{m}.p_value"] = f["chi_square_p_value"]
            row[f"{m}.misfit"] = f["chi_square_p_value"] < 0.01
        e = param(f, "youngs_modulus")
        # A solid's E is its relaxed modulus: another law's E is an effective one
        # between the relaxed and the instantaneous (1 + r) E, not comparable.
        comparable = truth_law != "sls" or m == "sls"
        if e and comparable and not e["target"].startswith("speed_exponent"):
            t = truth["material.ptfe.youngs_modulus"]
            row[f"{m}.E_z"] = (e["estimate"] - t) / e["sd"]
            row[f"{m}.E_covered"] = e["ci95"][0] <= t <= e["ci95"][1]
        for what, key in [("damping", f"damping.ptfe.ptfe.{DAMPING[m]}"),
                          ("ratio", "damping.ptfe.ptfe.ratio")]:
            p = next((p for p in f["parameters"] if p["target"] == key), None)
            if p and key in truth:
                row[f"{m}.{what}_z"] = (p["estimate"] - truth[key]) / p["sd"]
                row[f"{m}.{what}_covered"] = p["ci95"][0] <= truth[key] <= p["ci95"][1]
        for b in ["material.ptfe.youngs_modulus", "damping.ptfe.ptfe.alpha"]:
            q = next((p for p in f["parameters"] if p["target"] == f"speed_exponent.{b}"), None)
            if q:
                name = "b_E" if "youngs" in b else "b_alpha"
                row[f"{m}.{name}"] = q["estimate"]
                row[f"{m}.{name}_sd"] = q["sd"]
                row[f"{m}.{name}_excludes_0"] = not (q["ci95"][0] <= 0.0 <= q["ci95"][1])
    for m in MODELS:
        try:
            post = json.loads((d / f"post_{m}" / "posterior.json").read_text())
        except (OSError, ValueError):
            continue
        if post.get("ppc"):
            row[f"{m}.ppc_misfit"] = bool(post["ppc"]["misfit"])
            row[f"{m}.ppc_all_p"] = post["ppc"]["all"]["p_value"]
        try:
            with (d / f"post_{m}" / "summary.csv").open() as fh:
                table = {r["name"]: r for r in csv.DictReader(fh)}
        except OSError:
            table = {}
        for what, key in [("E", "material.ptfe.youngs_modulus"),
                          ("damping", f"damping.ptfe.ptfe.{DAMPING[m]}")]:
            if key in table and key in truth and (what != "E" or truth_law != "sls" or m == "sls"):
                r = table[key]
                row[f"{m}.post_{what}_z"] = (float(r["mean"]) - truth[key]) / float(r["sd"])
                row[f"{m}.post_{what}_covered"] = (float(r["hdi95_low"]) <= truth[key]
                                                   <= float(r["hdi95_high"]))
        for b, name in [("material.ptfe.youngs_modulus", "b_E"), ("damping.ptfe.ptfe.alpha", "b_alpha")]:
            r = table.get(f"speed_exponent.{b}")
            if r:
                row[f"{m}.post_{name}_excludes_0"] = not (float(r["hdi95_low"]) <= 0.0
                                                          <= float(r["hdi95_high"]))
        if post.get("loo"):
            row[f"{m}.loo_high_k"] = len(post["loo"]["high_k"])
            row[f"{m}.loo_refit"] = len(post["loo"].get("refit", []))
    comp = d / "compare.csv"
    if comp.exists():
        with comp.open() as fh:
            table = list(csv.DictReader(fh))
        row["loo_best"] = table[0]["model"]
        for r in table:
            row[f"{r['model']}.elpd_diff"] = float(r["elpd_diff"])
            row[f"{r['model']}.dse"] = float(r["dse"])
    rows.append(row)

if not rows:
    sys.exit(f"no experiments of {truth_law} in {out}")
n = len(rows)
print(f"{n} virtual experiments, truth {truth_law}")
for m in MODELS:
    r2 = [r[f"{m}.reduced_chi2"] for r in rows if f"{m}.reduced_chi2" in r]
    if r2:
        print(f"  {m:<14} fits {len(r2):>2}, reduced chi-square median {sorted(r2)[len(r2) // 2]:.2f}"
              f" (range {min(r2):.2f}-{max(r2):.2f})")
    flags = [r[f"{m}.misfit"] for r in rows if f"{m}.misfit" in r]
    if flags:
        print(f"    the fit's chi-square test (p < 0.01) flags a misfit in {sum(flags)}/{len(flags)}")
    flags = [r[f"{m}.ppc_misfit"] for r in rows if f"{m}.ppc_misfit" in r]
    if flags:
        print(f"    the posterior predictive checks flag a misfit in {sum(flags)}/{len(flags)}")
    for what in ["E", "damping"]:
        hits = [r[f"{m}.post_{what}_covered"] for r in rows if f"{m}.post_{what}_covered" in r]
        if hits:
            zs = [r[f"{m}.post_{what}_z"] for r in rows if f"{m}.post_{what}_z" in r]
            print(f"    {what:<8} posterior 95 % HDI covers the truth {sum(hits)}/{len(hits)};"
                  f" mean error {sum(zs) / len(zs):+.2f} sd")
    for name in ["b_E", "b_alpha"]:
        hits = [r[f"{m}.post_{name}_excludes_0"] for r in rows if f"{m}.post_{name}_excludes_0" in r]
        if hits:
            print(f"    {name:<8} posterior 95 % HDI excludes 0 {sum(hits)}/{len(hits)}")
    ks = [r[f"{m}.loo_high_k"] for r in rows if f"{m}.loo_high_k" in r]
    if ks:
        print(f"    PSIS-LOO: recordings with Pareto k > 0.7 (not refitted) median"
              f" {sorted(ks)[len(ks) // 2]}, in {sum(k > 0 for k in ks)}/{len(ks)} experiments")
    for what, flag, say in [("E", "covered", "covers the truth"),
                             ("damping", "covered", "covers the truth"),
                             ("ratio", "covered", "covers the truth"),
                             ("b_E", "excludes_0", "excludes 0"),
                             ("b_alpha", "excludes_0", "excludes 0")]:
        hits = [r[f"{m}.{what}_{flag}"] for r in rows if f"{m}.{what}_{flag}" in r]
        if not hits:
            continue
        if flag == "covered":
            zs = [r[f"{m}.{what}_z"] for r in rows if f"{m}.{what}_z" in r]
            extra = f"mean error {sum(zs) / len(zs):+.2f} sd"
        else:
            est = [r[f"{m}.{what}"] for r in rows if f"{m}.{what}" in r]
            sds = [r[f"{m}.{what}_sd"] for r in rows if f"{m}.{what}_sd" in r]
            extra = f"mean {sum(est) / len(est):+.4f}, mean sd {sum(sds) / len(sds):.4f}"
        print(f"    {what:<8} 95 % interval {say} {sum(hits)}/{len(hits)}; {extra}")
# Chi-square differences of the fits against the true law's.
true_model = truth_law
for m in MODELS:
    if m == true_model:
        continue
    diffs = [r[f"{m}.chi2"] - r[f"{true_model}.chi2"] for r in rows
             if f"{m}.chi2" in r and f"{true_model}.chi2" in r]
    if diffs:
        print(f"  chi-square of {m} minus {true_model}: median {sorted(diffs)[len(diffs) // 2]:.1f},"
              f" > 10 in {sum(d > 10 for d in diffs)}/{len(diffs)}")
loo = [r for r in rows if "loo_best" in r]
if loo:
    for m in MODELS:
        if m == true_model:
            continue
        both = [r for r in loo if f"{m}.elpd_diff" in r and f"{true_model}.elpd_diff" in r]
        if not both:
            continue
        wins = sum(1 for r in both if r[f"{m}.elpd_diff"] - r[f"{true_model}.elpd_diff"]
                   > 2 * max(r.get(f"{m}.dse", math.inf), 1e-300))
        print(f"  LOO prefers {true_model} over {m} by more than 2 se in {wins}/{len(both)}")
keys = sorted({k for r in rows for k in r})
with (out / f"summary_{truth_law}.csv").open("w", newline="") as fh:
    w = csv.DictWriter(fh, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
print(f"wrote {out / f'summary_{truth_law}.csv'}")
