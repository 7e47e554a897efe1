#!/usr/bin/env python3
"""The spread of fitted parameters and sds over bootstrap seeds (studies/reseeding/run.sh).

For each pass and parameter: the estimates' range in units of the mean sd, and the sds'
range relative to their mean. usage: spread.py OUT
"""
import json
import sys
from pathlib import Path

out = Path(sys.argv[1])
for fit in ("fit1", "fit2"):
    runs = []
    for d in sorted(out.glob("seed*")):
        f = d / fit / "fit.json"
        if f.exists():
            runs.append(json.loads(f.read_text()))
    if not runs:
        continue
    print(f"{fit}: {len(runs)} seeds")
    nuisance = []
    for i, p in enumerate(runs[0]["parameters"]):
        est = [r["parameters"][i]["estimate"] for r in runs]
        sd = [r["parameters"][i]["sd"] for r in runs]
        msd = sum(sd) / len(sd)
        mest = sum(est) / len(est)
        worst = max(abs(e - mest) for e in est) / msd
        if p["target"].startswith("recording."):
            # Per-recording nuisances: only the worst is printed.
            nuisance.append((worst, max(abs(s - msd) for s in sd) / msd, p["target"]))
            continue
        print(
            f"  {p['target']:<34} estimate range {(max(est) - min(est)) / msd:.3f} sd "
            f"(largest from the mean {worst:.3f} sd); sd range "
            f"{100 * (max(sd) - min(sd)) / msd:.1f} % (largest from the mean "
            f"{100 * max(abs(s - msd) for s in sd) / msd:.1f} %)"
        )
    if nuisance:
        w = max(nuisance)
        s = max(nuisance, key=lambda x: x[1])
        print(f"  {len(nuisance)} per-recording nuisances: largest estimate from the mean "
              f"{w[0]:.3f} sd ({w[2]}), largest sd from the mean {100 * s[1]:.1f} % ({s[2]})")
    print("  reduced chi-square", ", ".join(f"{r['reduced_chi_square']:.3f}" for r in runs))
