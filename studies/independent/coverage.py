#!/usr/bin/env python3
"""Coverage of the fits in OUT/seed*/fit{1,2}/fit.json against known truths.

usage: coverage.py OUT TARGET=TRUTH [TARGET=TRUTH ...]
Per pass: for each target, the number of 95 % intervals (the fit's ci95) holding the
truth, the mean and the sd of the errors in reported sds (z = (estimate - truth) / sd),
then the pooled count; and the mean reduced chi-square.
"""
import json
import statistics as st
import sys
from pathlib import Path

out = Path(sys.argv[1])
truth = dict((k, float(v)) for k, v in (a.split("=") for a in sys.argv[2:]))
for fit in ("fit1", "fit2"):
    runs = [json.loads(f.read_text()) for f in sorted(out.glob(f"seed*/{fit}/fit.json"))]
    if not runs:
        continue
    print(f"{fit}: {len(runs)} fits")
    pooled = total = 0
    for target, t in truth.items():
        z, hold = [], 0
        for r in runs:
            p = next(p for p in r["parameters"] if p["target"] == target)
            z.append((p["estimate"] - t) / p["sd"])
            hold += p["ci95"][0] <= t <= p["ci95"][1]
        pooled += hold
        total += len(runs)
        sd = st.stdev(z) if len(z) > 1 else float("nan")
        print(f"  {target:<32} {hold}/{len(runs)} hold, mean z {st.mean(z):+.3f}, sd z {sd:.3f}")
    print(f"  pooled {pooled}/{total}; reduced chi-square mean "
          f"{st.mean(r['reduced_chi_square'] for r in runs):.3f} "
          f"({min(r['reduced_chi_square'] for r in runs):.2f}-{max(r['reduced_chi_square'] for r in runs):.2f})")
