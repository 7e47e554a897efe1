#!/usr/bin/env python3
"""Coverage of camera_campaign.sh's fits: E, alpha and every strike's speed.

usage: camera_coverage.py OUT
For each pass (fit1, fit2): per material, the 95 % intervals of E and alpha holding the
truth, the errors' mean and sd in reported sds; the pooled count; the share of strike
speeds whose 95 % interval holds the campaign's speed.
"""
import json
import statistics as st
import sys
from pathlib import Path

out = Path(sys.argv[1])
for fit in ("fit1", "fit2"):
    rows = {}
    speeds = [0, 0]
    for d in sorted(p for p in out.iterdir() if p.is_dir()):
        f = d / fit / "fit.json"
        cj = d / "campaign" / "campaign.json"
        if not (f.exists() and cj.exists()):
            continue
        r, c = json.loads(f.read_text()), json.loads(cj.read_text())
        mat = d.name.rsplit("-", 1)[0]
        for p in r["parameters"]:
            t = p["target"]
            if t.endswith("youngs_modulus"):
                truth, key = c["youngs_pa"], "E"
            elif t.startswith("damping."):
                truth, key = c["alpha"], "alpha"
            elif t.startswith("recording.") and t.endswith("striker_velocity"):
                rec = t.split(".")[1]
                v = next(x["V_m_s"] for x in c["recordings"] if x["dir"] == rec)
                speeds[0] += p["ci95"][0] <= v <= p["ci95"][1]
                speeds[1] += 1
                continue
            else:
                continue
            z = (p["estimate"] - truth) / p["sd"]
            rows.setdefault((mat, key), []).append((z, p["ci95"][0] <= truth <= p["ci95"][1]))
    if not rows:
        continue
    print(f"{fit}:")
    pooled = total = 0
    for (mat, key), v in sorted(rows.items()):
        z = [x[0] for x in v]
        hold = sum(x[1] for x in v)
        pooled += hold
        total += len(v)
        sd = st.stdev(z) if len(z) > 1 else float("nan")
        print(f"  {mat:<6} {key:<6} {hold}/{len(v)} hold, mean z {st.mean(z):+.3f}, sd z {sd:.3f}, "
              f"z: {' '.join(f'{x:+.2f}' for x in z)}")
    print(f"  pooled E and alpha {pooled}/{total}; strike speeds covered {speeds[0]}/{speeds[1]}")
