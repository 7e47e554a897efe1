#!/usr/bin/env python3
"""The rate-dependence report (reports/rate_dependence): the shipped three-speed dataset's
fits by the three models and the repeated virtual experiments of run.sh, as tables and
figures (SVG, display units).

usage: report.py SHIPPED_FITS EXPERIMENTS REPORT_DIR
  SHIPPED_FITS  folder with fit_<model>/fit.json of the shipped dataset
                (`beadfit fit studies/rate_dependence/ptfe_three_speeds_<model>.toml
                --out SHIPPED_FITS/fit_<model>`)
  EXPERIMENTS   run.sh's OUT (kuwabara_kono-* and tsuji-* folders, summary_*.csv)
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

MODELS = ["tsuji", "tsuji_speed", "kuwabara_kono"]
LABEL = {"tsuji": "Tsuji", "tsuji_speed": "Tsuji, E(V) and alpha(V)",
         "kuwabara_kono": "Kuwabara-Kono"}
SPEEDS = {"v1": "0.8 m/s", "v2": "1.29 m/s", "v3": "1.8 m/s"}

shipped, experiments, report = (Path(a) for a in sys.argv[1:4])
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


fits = {m: json.loads((shipped / f"fit_{m}" / "fit.json").read_text()) for m in MODELS}
truth = dict((k, v) for k, v in json.loads(
    Path("data/reference/ptfe_three_speeds/truth.json").read_text())["parameters"])
E_TRUE = truth["material.ptfe.youngs_modulus"]

md = ["# Is Hertz-Tsuji right for this bead? PTFE struck at three speeds", ""]
md += [
    "Made by `studies/rate_dependence/report.py` from the fits of the shipped dataset "
    "(data/reference/ptfe_three_speeds: a Kuwabara-Kono truth, every third interface "
    "filmed at 0.8, 1.29 and 1.8 m/s, 48 recordings) and from the repeated virtual "
    "experiments of `studies/rate_dependence/run.sh` (studies/rate_dependence/README.md "
    "says how, and what each model is). Fits only: the posteriors (predictive checks, "
    "PSIS-LOO, `beadfit compare`) of these studies were not sampled for this report.",
    "",
    "## The shipped dataset",
    "",
    "| model | E (MPa), 95 % | error | damping | chi-square / dof | p | misfit |",
    "|---|---|---|---|---|---|---|",
]
for m in MODELS:
    f = fits[m]
    e = param(f, "material.ptfe.youngs_modulus")
    damping = []
    for target, name, unit, scale in [
        ("damping.ptfe.ptfe.alpha", "alpha", "", 1.0),
        ("damping.ptfe.ptfe.gamma", "gamma", " us", 1e6),
        ("speed_exponent.damping.ptfe.ptfe.alpha", "b_alpha", "", 1.0),
        ("speed_exponent.material.ptfe.youngs_modulus", "b_E", "", 1.0),
    ]:
        p = param(f, target)
        if p:
            damping.append(f"{name} {p['estimate'] * scale:.4g}{unit} "
                           f"[{p['ci95'][0] * scale:.4g}, {p['ci95'][1] * scale:.4g}]")
    md.append(
        f"| {LABEL[m]} | {e['estimate'] / 1e6:.2f} [{e['ci95'][0] / 1e6:.2f}, "
        f"{e['ci95'][1] / 1e6:.2f}] | {(e['estimate'] - E_TRUE) / e['sd']:+.1f} sd | "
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
for truth_law in ["kuwabara_kono", "tsuji"]:
    path = experiments / f"summary_{truth_law}.csv"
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

fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
for ax, truth_law in zip(axes, ["kuwabara_kono", "tsuji"]):
    rows = tables.get(truth_law, [])
    for i, m in enumerate(MODELS):
        ys = [num(r, f"{m}.chi2") / num(r, f"{m}.dof") for r in rows
              if not math.isnan(num(r, f"{m}.chi2"))]
        ax.plot([i + (j % 7 - 3) * 0.03 for j in range(len(ys))], ys, "o", ms=4)
    ax.set_xticks(range(len(MODELS)), [LABEL[m] for m in MODELS], fontsize=8)
    ax.set_yscale("log")
    ax.axhline(1.0, color="grey", lw=0.8)
    ax.set_title(f"truth: {truth_law}")
axes[0].set_ylabel("chi-square / dof")
md += [f"![reduced chi-square]({save(fig, 'reduced_chi_square.svg')})", "",
       "Each experiment's chi-square per degree of freedom, by model and truth.", ""]

fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
for ax, name in zip(axes, ["b_alpha", "b_E"]):
    for k, truth_law in enumerate(["kuwabara_kono", "tsuji"]):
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
atomic_write(report / "report.md", "\n".join(md) + "\n")
print(f"wrote {report / 'report.md'}")
