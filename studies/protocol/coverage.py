"""Coverage of the per-recording fits of studies/protocol/run.sh (standard library only).

usage: python3 studies/protocol/coverage.py OUT CONFIG [FIT_DIR]   (FIT_DIR: fit, the default, or fit_model)

Per parameter (E, alpha) and pooled over every strike's speed: how often the fit's 95 %
interval contains the truth, the mean error in units of the fit's sd (with its standard
error) and the scatter of those errors; the mean relative sd (the intervals' width);
the mean reduced chi-square.
"""
import glob
import json
import math
import os
import statistics as st
import sys

out, config = sys.argv[1], sys.argv[2]
fit_dir = sys.argv[3] if len(sys.argv) > 3 else "fit"
rows = {}
speeds = []
chi = []
failed = 0
for d in sorted(glob.glob(os.path.join(out, config + "-*"))):
    if not os.path.isdir(d):
        continue
    try:
        fit = json.load(open(os.path.join(d, fit_dir, "fit.json")))
    except FileNotFoundError:
        failed += 1
        continue
    truth = json.load(open(os.path.join(d, "truth.json")))
    true = {name: value for name, value in truth["parameters"]}
    chi.append(fit["reduced_chi_square"])
    for p in fit["parameters"]:
        t = p["target"]
        if t in true and p["sd"] > 0:
            z = (p["estimate"] - true[t]) / p["sd"]
            inside = p["ci95"][0] <= true[t] <= p["ci95"][1]
            rows.setdefault(t, []).append((z, inside, p["sd"] / abs(p["estimate"])))
    strike = {r["name"]: r for r in truth["recordings"]}
    for r in fit["recordings"]:
        v, sd = strike[r["name"]]["striker_velocity"], r["striker_velocity_sd"]
        speeds.append(((r["striker_velocity"] - v) / sd, abs(r["striker_velocity"] - v) <= 1.96 * sd, sd / v))


def line(name, items):
    z = [x[0] for x in items]
    n = len(z)
    cover = sum(x[1] for x in items)
    mean = st.mean(z)
    se = st.pstdev(z) / math.sqrt(n) if n > 1 else float("nan")
    print(f"| {name} | {n} | {cover} ({100 * cover / n:.0f} %) | {mean:+.2f} ± {se:.2f} | {st.pstdev(z):.2f} | {100 * st.mean(x[2] for x in items):.3f} % |")


print(f"{config}: {len(chi)} fits ({failed} failed), mean reduced chi-square {st.mean(chi):.2f}")
print("| quantity | n | 95 % intervals containing the truth | mean error (sd) | scatter (sd) | mean sd (relative) |")
print("|---|---|---|---|---|---|")
for t, items in sorted(rows.items()):
    line(t, items)
if speeds:
    line("every strike's speed", speeds)
