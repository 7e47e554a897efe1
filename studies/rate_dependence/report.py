#!/usr/bin/env python3
"""The rate-dependence report (reports/rate_dependence): the shipped three-speed dataset's
fits by the three models and the repeated virtual experiments of run.sh, as tables and
figures (SVG, display units).

usage: report.py SHIPPED_FITS EXPERIMENTS[,EXPERIMENTS...] REPORT_DIR
  SHIPPED_FITS  folder with fit_<model>/fit.json of the shipped dataset
                (`beadfit fit studies/rate_dependence/ptfe_three_speeds_<model>.toml
                --out SHIPPED_FITS/fit_<model>`)
  EXPERIMENTS   run.sh's OUT folders, comma-separated (<truth>-* folders and the
                summary_<truth>.csv of summary.py); where the posteriors were sampled
                (SAMPLE=1), their predictive checks and PSIS-LOO comparison are reported
  REPORT_DIR    where report.md and figures/ go (written through temporary files,
                renamed when complete)

Needs matplotlib (a dependency of ArviZ).
"""
import csv
import json
import math
import os
import sys
from pathlib import Path

import matplotlib

matplotlib.use("svg")
import matplotlib.pyplot as plt  # noqa: E402

MODELS = ["tsuji", "tsuji_speed", "kuwabara_kono", "sls"]
TRUTHS = ["kuwabara_kono", "sls", "tsuji"]
LABEL = {"tsuji": "Tsuji", "tsuji_speed": "Tsuji, E(V) and alpha(V)",
         "kuwabara_kono": "Kuwabara-Kono", "sls": "standard linear solid"}
SPEEDS = {"v1": "0.8 m/s", "v2": "1.29 m/s", "v3": "1.8 m/s"}

shipped, report = Path(sys.argv[1]), Path(sys.argv[3])
experiments = [Path(a) for a in sys.argv[2].split(",")]
figures = report / "figures"
figures.mkdir(parents=True, exist_ok=True)


def atomic_write(path, text):
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text)
    os.replace(tmp, path)


def save(fig, name):
    tmp = figures / (name + ".partial.svg")
    fig.savefig(tmp, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, figures / name)
    return f"figures/{name}"


def param(fit, target):
    return next((p for p in fit["parameters"] if p["target"] == target), None)


fits = {m: json.loads((shipped / f"fit_{m}" / "fit.json").read_text()) for m in MODELS
        if (shipped / f"fit_{m}" / "fit.json").exists()}
truth = dict((k, v) for k, v in json.loads(
    Path("data/reference/ptfe_three_speeds/truth.json").read_text())["parameters"])
E_TRUE = truth["material.ptfe.youngs_modulus"]

md = ["# Is Hertz-Tsuji right for this bead? PTFE struck at three speeds", ""]
md += [
    "Made by `studies/rate_dependence/report.py` from the fits of the shipped dataset "
    "(data/reference/ptfe_three_speeds: a Kuwabara-Kono truth, every third interface "
    "filmed at 0.8, 1.29 and 1.8 m/s, 48 recordings) and from the repeated virtual "
    "experiments of `studies/rate_dependence/run.sh` (studies/rate_dependence/README.md "
    "says how, and what each model is).",
    "",
    "## The shipped dataset",
    "",
    "| model | E (MPa), 95 % | error | damping | chi-square / dof | p | misfit |",
    "|---|---|---|---|---|---|---|",
]
for m in [m for m in MODELS if m in fits]:
    f = fits[m]
    e = param(f, "material.ptfe.youngs_modulus")
    damping = []
    for target, name, unit, scale in [
        ("damping.ptfe.ptfe.alpha", "alpha", "", 1.0),
        ("damping.ptfe.ptfe.gamma", "gamma", " us", 1e6),
        ("damping.ptfe.ptfe.ratio", "ratio", "", 1.0),
        ("damping.ptfe.ptfe.tau", "tau", " us", 1e6),
        ("speed_exponent.damping.ptfe.ptfe.alpha", "b_alpha", "", 1.0),
        ("speed_exponent.material.ptfe.youngs_modulus", "b_E", "", 1.0),
    ]:
        p = param(f, target)
        if p:
            damping.append(f"{name} {p['estimate'] * scale:.4g}{unit} "
                           f"[{p['ci95'][0] * scale:.4g}, {p['ci95'][1] * scale:.4g}]")
    md.append(
        f"| {LABEL[m]} | {e['estimate'] / 1e6:.2f} [{e['ci95'][0] / 1e6:.2f}, "
        f"{e['ci95'][1] / 1e6:.2f}] | "
        # A solid's E is its relaxed modulus: not the truth's Hertz modulus.
        f"{'-' if m == 'sls' else format((e['estimate'] - E_TRUE) / e['sd'], '+.1f') + ' sd'} | "
        f"{'; '.join(damping)} | {f['chi_square']:.1f} / {f['dof']:.1f} | "
        f"{f['chi_square_p_value']:.2g} | {'yes' if f['chi_square_p_value'] < 0.01 else 'no'} |")
md += ["", f"Truth: E = {E_TRUE / 1e6:.2f} MPa, gamma = "
       f"{truth['damping.ptfe.ptfe.gamma'] * 1e6:.2f} us. The misfit flag is the fit's "
       "chi-square test at the 1 % level, with each recording's measured speed taking only "
       "the share of a degree of freedom its data determine.", ""]

# Where Tsuji misfits: each recording's chi-square along the chain, per speed.
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
for ax, m in zip(axes, ["tsuji", "kuwabara_kono"]):
    for g, label in SPEEDS.items():
        rs = [r for r in fits[m]["recordings"] if r["name"].startswith(g + "_")]
        xs = [int(r["name"].rsplit("_", 1)[1]) for r in rs]
        ax.plot(xs, [r["chi_square"] for r in rs], "o-", ms=4, label=label)
    ax.set_title(LABEL[m])
    ax.set_xlabel("filmed interface")
    ax.set_yscale("log")
axes[0].set_ylabel("recording chi-square")
axes[1].legend()
md += [f"![per-recording chi-square]({save(fig, 'recording_chi_square.svg')})", "",
       "Each recording's chi-square at the fit: Tsuji's misfit grows along the chain "
       "(the pulses decay differently), at every speed.", ""]

# Repeated experiments.
md += ["## Repeated virtual experiments", ""]
tables = {}
for truth_law in TRUTHS:
    for folder in experiments:
        path = folder / f"summary_{truth_law}.csv"
        if path.exists():
            with path.open() as fh:
                tables[truth_law] = list(csv.DictReader(fh))


def num(r, k):
    v = r.get(k, "")
    try:
        return float(v)
    except ValueError:
        return math.nan


def flag(r, k):
    return r.get(k, "") == "True"


md += ["| truth | model | experiments | misfit flagged | E covered | damping covered | "
       "b_alpha excludes 0 | b_E excludes 0 | reduced chi-square (median) |",
       "|---|---|---|---|---|---|---|---|---|"]
for truth_law, rows in tables.items():
    for m in MODELS:
        have = [r for r in rows if not math.isnan(num(r, f"{m}.chi2"))]
        if not have:
            continue

        def count(key):
            vals = [r for r in have if r.get(f"{m}.{key}", "") in ("True", "False")]
            return f"{sum(flag(r, f'{m}.{key}') for r in vals)}/{len(vals)}" if vals else "-"

        red = sorted(num(r, f"{m}.chi2") / num(r, f"{m}.dof") for r in have)
        md.append(f"| {truth_law} | {LABEL[m]} | {len(have)} | {count('misfit')} | "
                  f"{count('E_covered')} | {count('damping_covered')} | "
                  f"{count('b_alpha_excludes_0')} | {count('b_E_excludes_0')} | "
                  f"{red[len(red) // 2]:.2f} |")
md.append("")

fig, axes = plt.subplots(1, len(tables), figsize=(5 * len(tables), 3.6), squeeze=False)
for ax, truth_law in zip(axes[0], tables):
    rows = tables.get(truth_law, [])
    for i, m in enumerate(MODELS):
        ys = [num(r, f"{m}.chi2") / num(r, f"{m}.dof") for r in rows
              if not math.isnan(num(r, f"{m}.chi2"))]
        ax.plot([i + (j % 7 - 3) * 0.03 for j in range(len(ys))], ys, "o", ms=4)
    ax.set_xticks(range(len(MODELS)), [LABEL[m] for m in MODELS], fontsize=8)
    ax.set_yscale("log")
    ax.axhline(1.0, color="grey", lw=0.8)
    ax.set_title(f"truth: {truth_law}")
axes[0][0].set_ylabel("chi-square / dof")
md += [f"![reduced chi-square]({save(fig, 'reduced_chi_square.svg')})", "",
       "Each experiment's chi-square per degree of freedom, by model and truth.", ""]

fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
for ax, name in zip(axes, ["b_alpha", "b_E"]):
    for k, truth_law in enumerate(tables):
        rows = [r for r in tables.get(truth_law, [])
                if not math.isnan(num(r, f"tsuji_speed.{name}"))]
        for j, r in enumerate(rows):
            b, sd = num(r, f"tsuji_speed.{name}"), num(r, f"tsuji_speed.{name}_sd")
            ax.errorbar(j + 0.3 * k, b, yerr=1.96 * sd, fmt="o", ms=3,
                        color=f"C{k}", label=truth_law if j == 0 else None)
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.set_title(f"{name} (95 % intervals)")
    ax.set_xlabel("experiment")
axes[0].legend()
md += [f"![speed exponents]({save(fig, 'speed_exponents.svg')})", "",
       "The speed exponents of the Tsuji model with E(V) and alpha(V), per experiment.", ""]
# Posteriors: predictive checks and the leave-one-recording-out comparison.
sampled = {t: [r for r in rows if any(r.get(f"{m}.ppc_misfit", "") for m in MODELS)]
           for t, rows in tables.items()}
if any(sampled.values()):
    md += ["## Posteriors: predictive checks and PSIS-LOO", "",
           "Where run.sh sampled the posteriors (SAMPLE=1; the sampler settings are each "
           "experiment's `<model>.toml`): the posterior predictive checks' misfit flag "
           "(a kind of observation or all of them below 1 % / (kinds + 1)), the posterior "
           "95 % HDI of E, and PSIS-LOO over recordings, `beadfit compare`: how often the "
           "true law's elpd beats the model's by more than 2 standard errors of the "
           "difference, with the median difference in standard errors and the median "
           "number of recordings whose Pareto k exceeds 0.7 (not refitted: LOO_REFIT=0).",
           "",
           "| truth | model | sampled | predictive checks flag a misfit | E HDI covers | "
           "true law better by > 2 se | median elpd difference / se | median high-k |",
           "|---|---|---|---|---|---|---|---|"]
    zs = {}
    for truth_law, rows in sampled.items():
        for m in MODELS:
            have = [r for r in rows if r.get(f"{m}.ppc_misfit", "") in ("True", "False")]
            if not have:
                continue
            flags = sum(flag(r, f"{m}.ppc_misfit") for r in have)
            cov = [r for r in have if r.get(f"{m}.post_E_covered", "") in ("True", "False")]
            covered = (f"{sum(flag(r, f'{m}.post_E_covered') for r in cov)}/{len(cov)}"
                       if cov else "-")
            if m == truth_law:
                better, z = "-", "-"
            else:
                both = [r for r in have if not math.isnan(num(r, f"{m}.elpd_diff"))
                        and not math.isnan(num(r, f"{truth_law}.elpd_diff"))]
                d = [(num(r, f"{m}.elpd_diff") - num(r, f"{truth_law}.elpd_diff"))
                     / num(r, f"{m}.dse") for r in both if num(r, f"{m}.dse") > 0]
                zs[(truth_law, m)] = d
                better = f"{sum(x > 2 for x in d)}/{len(both)}" if both else "-"
                z = f"{sorted(d)[len(d) // 2]:.1f}" if d else "-"
            ks = sorted(num(r, f"{m}.loo_high_k") for r in have)
            md.append(f"| {truth_law} | {LABEL[m]} | {len(have)} | {flags}/{len(have)} | "
                      f"{covered} | {better} | {z} | {ks[len(ks) // 2]:.0f} |")
    md.append("")
    if zs:
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for i, ((truth_law, m), d) in enumerate(sorted(zs.items())):
            ax.plot([i + (j % 7 - 3) * 0.04 for j in range(len(d))], d, "o", ms=4)
        ax.set_xticks(range(len(zs)), [f"{LABEL[m]}\n(truth {t})" for t, m in sorted(zs)],
                      fontsize=8)
        ax.axhline(2.0, color="grey", lw=0.8)
        ax.set_ylabel("elpd(true law) - elpd(model), in se")
        md += [f"![LOO differences]({save(fig, 'loo_differences.svg')})", "",
               "Each experiment's PSIS-LOO difference between the true law and the model, "
               "in standard errors of the difference; above the line (2) the true law is "
               "preferred.", ""]
atomic_write(report / "report.md", "\n".join(md) + "\n")
print(f"wrote {report / 'report.md'}")
