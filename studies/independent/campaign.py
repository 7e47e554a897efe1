#!/usr/bin/env python3
"""A virtual measurement campaign in the paper's protocol: one strike per recording.

Written from the conventions page (now docs/model.md) ("The experiment's protocol", "What a recording is") and
the paper (Exp. Mech. 2014, "Experimental Approach"), without reading beadfit's code.
The chain is chain_traces.py's independent scipy model (Hertz + Tsuji, steel wall);
the frames come from render_frames.py's independent camera.

Per recording r (r = 1..R, filming interface n_r, i.e. beads n_r and n_r + 1):
- striker speed V_r ~ Normal(V0, sd_V) truncated to V_r > 0 (redrawn), default
  sd_V = 0.07 V0; the chain is solved at V_r (one solve per recording);
- sensor reading S(t) = (1 - mu) F_{b-1}(t) + mu F_b(t), sensor bead b (default 2),
  mu = 0.5, F_k = contact k's total force A delta^1.5 + gamma d(delta)/dt while
  delta > 0, floored at 0 (compressive only); F_0 = 0 (`--sensor-force hertz`:
  the elastic part only). Note: the Tsuji term starts at a finite multiple of
  delta^(1/4) at contact, so with the total force a 2 % threshold fires within
  0.2 us of impact on brass (alpha 0.085) and within a few ns on PTFE/nylon,
  against 2.2 us / 7.8 us for the Hertz part alone;
- the trigger fires at the first t_trig with S(t_trig) = threshold (root of the
  dense solution, brentq to 1e-14 s), the threshold being one number in newtons for
  the whole campaign: `--threshold-n`, or `--threshold-fraction` (0.02) of the peak
  of S at V0 (the maximum of S over [0, 10 contact times] of a solve at V0);
- the frame clock is free-running: frame k (integer) is exposed at true time
  t_trig + phi_r + k / fps after impact, phi_r ~ U[0, 1/fps); the camera labels it
  k / fps (trigger_frame = 0); k = -pre .. post_r - 1 with pre = 20 and
  post_r = floor(record_r fps) + 1, record_r = --record (6 ms) times U[0.9, 1.1)
  with --vary-record;
- before impact (true time < 0) every bead is at rest except the striker, which
  moves at V_r: u_1(t) = V_r t (only interface 1 sees it).

Output (DIR):
- rec_<rr>_interface_<nn>/ : the frames, recording.toml, render.json (render_frames);
- rec_<rr>_interface_<nn>.truth.csv : time_s (as labelled, k / fps), bead_<n>,
  bead_<n+1>: the noise-free displacements in metres, positive toward the wall, at
  the frames' true times (the exposure centres), written with repr;
- campaign.json : material, N, R, E, nu, density, alpha, contact coefficients,
  V0, sd_V, per recording V_r, phi_r, t_trig, record_r, frames, camera seed and
  drawn camera geometry, the threshold in N, sensor bead and mu, render parameters,
  seeds, timings.
The campaign is built in a temporary directory next to DIR, then renamed.

Random draws: numpy.random.default_rng(--seed); for r = 1..R in order: V_r (normal,
redrawn while <= 0), phi_r (uniform), the record factor (uniform, always drawn, used
with --vary-record only), the camera seed (integers in [0, 2^63)). Each recording's
camera then uses default_rng(camera seed) as render_frames.py documents. Results do
not depend on --workers.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import math
import multiprocessing
import shutil
import sys
import tempfile
import time

import numpy as np
from scipy.optimize import brentq, minimize_scalar

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)

import chain_traces as ct  # noqa: E402
import render_frames as rf  # noqa: E402

PRESETS = {
    "brass": dict(density=8500.0, youngs=103.7e9, poisson=0.34, alpha=0.085, velocity=1.0),
    "nylon": dict(density=1140.0, youngs=2.7e9, poisson=0.40, alpha=0.25, velocity=1.2),
}
for _k, _v in ct.PRESETS.items():
    PRESETS[_k] = dict(_v)


# ----------------------------------------------------------------------------- physics

def make_chain(n, radius, mat, velocity):
    return ct.Chain(n, radius, mat["density"], mat["youngs"], mat["poisson"], mat["alpha"], velocity)


def contact_forces(chain, y, ks, kind="total"):
    """Force of contacts ks (1-based, 1..N), floored at 0: kind "total" (Hertz +
    Tsuji, the default) or "hertz" (the elastic part A delta^1.5 only).

    y: states (2N+1,) or (2N+1, T). Returns (len(ks),) or (len(ks), T)."""
    n = chain.n
    u = y[:n]
    v = y[n:2 * n]
    d, dd = chain.overlaps(u, v)
    out = []
    for k in ks:
        if k < 1:
            out.append(np.zeros_like(d[0]))
            continue
        dk = d[k - 1]
        pos = dk > 0
        dp = np.where(pos, dk, 0.0)
        q = np.sqrt(np.sqrt(dp))
        damp = chain.c[k - 1] * q * dd[k - 1] if kind == "total" else 0.0
        f = np.where(pos, chain.A[k - 1] * dp * q * q + damp, 0.0)
        out.append(np.maximum(f, 0.0))
    return np.array(out)


SENSOR_FORCE = {"kind": "total"}  # set once per process from --sensor-force


def sensor_reading(chain, sol, t, bead, mu):
    """S(t) = (1 - mu) F_{b-1} + mu F_b from the dense solution."""
    y = sol.sol(np.atleast_1d(t))
    f = contact_forces(chain, y, [bead - 1, bead], SENSOR_FORCE["kind"])
    s = (1.0 - mu) * f[0] + mu * f[1]
    return s if np.ndim(t) else float(s[0])


def sensor_peak(chain, bead, mu, window_contacts=10.0):
    """Peak of S over [0, window_contacts * contact time] (the first pulse)."""
    tc = chain.contact_time()
    t_end = window_contacts * tc
    sol = ct.solve(chain, t_end)
    if not sol.success:
        raise RuntimeError(f"integration failed: {sol.message}")
    ts = np.linspace(0.0, t_end, 20001)
    s = sensor_reading(chain, sol, ts, bead, mu)
    i = int(np.argmax(s))
    lo, hi = ts[max(i - 1, 0)], ts[min(i + 1, ts.size - 1)]
    res = minimize_scalar(lambda t: -sensor_reading(chain, sol, t, bead, mu), bounds=(lo, hi),
                          method="bounded", options={"xatol": 1e-13})
    peak = max(float(-res.fun), float(s[i]))
    t_peak = float(res.x) if -res.fun >= s[i] else float(ts[i])
    return peak, t_peak


def trigger_time(chain, sol, bead, mu, threshold, t_max):
    """First t in (0, t_max] with S(t) >= threshold: fine scan, then brentq."""
    tc = chain.contact_time()
    dt = tc / 4000.0
    t0 = 0.0
    s0 = sensor_reading(chain, sol, 0.0, bead, mu)
    if s0 >= threshold:
        return 0.0
    while t0 < t_max:
        t1 = min(t0 + 200 * dt, t_max)
        ts = np.linspace(t0, t1, 201)
        s = sensor_reading(chain, sol, ts, bead, mu)
        hit = np.flatnonzero(s >= threshold)
        if hit.size:
            j = int(hit[0])
            a, b = ts[j - 1], ts[j]
            return brentq(lambda t: sensor_reading(chain, sol, t, bead, mu) - threshold, a, b,
                          xtol=1e-14, rtol=4 * np.finfo(float).eps, maxiter=200)
        t0 = t1
    raise RuntimeError(f"sensor never reaches the threshold {threshold} N before {t_max} s")


# ----------------------------------------------------------------------------- one recording

def run_recording(job):
    """Simulate, trigger, render and write one recording (a worker)."""
    t_start = time.perf_counter()
    SENSOR_FORCE["kind"] = job["sensor_force"]
    mat = job["material"]
    V = job["V"]
    fps = job["fps"]
    chain = make_chain(job["beads"], job["radius"], mat, V)
    n_if = job["interface"]
    ks = np.arange(-job["pre"], job["post"], dtype=np.int64)
    half_exp = 0.5 * job["camera"].get("exposure_s", rf.CAMERA_DEFAULTS["exposure_s"])
    t_solve = job["record"] + job["trigger_margin_s"] + 2.0 / fps + half_exp
    sol = ct.solve(chain, t_solve)
    if not sol.success:
        raise RuntimeError(f"recording {job['r']}: integration failed: {sol.message}")
    t_trig = trigger_time(chain, sol, job["sensor_bead"], job["mu"], job["threshold_n"],
                          job["trigger_margin_s"])
    phi = job["phi"]
    t_last = t_trig + phi + (ks[-1]) / fps + half_exp
    if t_last > sol.t[-1]:
        raise RuntimeError(f"recording {job['r']}: solve too short ({sol.t[-1]} < {t_last})")
    iL, iR = n_if - 1, n_if  # 0-based bead indices

    def true_disp(t_true):
        t_true = np.asarray(t_true, float)
        uL = np.zeros_like(t_true)
        uR = np.zeros_like(t_true)
        after = t_true >= 0.0
        if np.any(after):
            y = sol.sol(t_true[after])
            uL[after] = y[iL]
            uR[after] = y[iR]
        before = ~after
        if iL == 0:
            uL[before] = V * t_true[before]  # the striker approaching
        return uL, uR

    def label_disp(t_label):
        return true_disp(t_trig + phi + np.asarray(t_label, float))

    name = f"rec_{job['r']:02d}_interface_{n_if:02d}"
    meta = {"campaign_recording": job["r"], "interface": n_if, "beads": [n_if, n_if + 1],
            "striker_speed_m_s": V, "t_trigger_s": t_trig, "frame_phase_s": phi,
            "true_time_of_frame_k": "t_trigger_s + frame_phase_s + k / frame_rate"}
    info = rf.render_recording(os.path.join(job["dir"], name), ks, 0, fps, label_disp,
                               job["camera"], job["camera_seed"], meta)
    # truth at the frame time stamps (exposure centres)
    t_lab = ks / fps
    uL, uR = true_disp(t_trig + phi + t_lab)
    lines = [f"time_s,bead_{n_if},bead_{n_if + 1}"]
    for t, a, b in zip(t_lab, uL, uR):
        lines.append(f"{float(t)!r},{float(a)!r},{float(b)!r}")
    ct.write_atomic(os.path.join(job["dir"], name + ".truth.csv"), "\n".join(lines) + "\n")
    cam = info["camera"]
    return {
        "r": job["r"], "interface": n_if, "beads": [n_if, n_if + 1], "dir": name,
        "truth": name + ".truth.csv", "V_m_s": V, "phi_s": phi, "t_trigger_s": t_trig,
        "record_s": job["record"], "first_frame": int(ks[0]), "last_frame": int(ks[-1]),
        "frames": int(ks.size), "camera_seed": job["camera_seed"],
        "contact_column_px": cam["contact_column_px"], "contact_row_px": cam["contact_row_px"],
        "gradient_angle_rad": cam["gradient_angle_rad"],
        "vignette_center_px": [cam["vignette_center_x_px"], cam["vignette_center_y_px"]],
        "peak_displacement_m": [float(np.max(uL)), float(np.max(uR))],
        "solver": {"steps": int(sol.t.size - 1), "nfev": int(sol.nfev), "t_end_s": float(sol.t[-1])},
        "seconds": time.perf_counter() - t_start,
    }


# ----------------------------------------------------------------------------- sanity

def sanity(directory, out=sys.stdout):
    """Crude edge estimate from the frames against the truth CSVs (rms, um)."""
    with open(os.path.join(directory, "campaign.json")) as fh:
        camp = json.load(fh)
    p = camp["render"]["pixel_m"] if "pixel_m" in camp["render"] else rf.CAMERA_DEFAULTS["pixel_m"]
    rows = []
    print("recording  interface     frames  rms(bead n)  rms(bead n+1)  rms(approach)  max|err|  "
          "(um; after removing each bead's constant offset; crude estimator of render_frames.py)",
          file=out)
    for rec in camp["recordings"]:
        idx, tt, stack = rf.load_recording(os.path.join(directory, rec["dir"]))
        xl, xr = rf.crude_edges(stack)
        truth = np.loadtxt(os.path.join(directory, rec["truth"]), delimiter=",", skiprows=1, ndmin=2)
        if not np.allclose(truth[:, 0], tt, rtol=0, atol=1e-12):
            raise RuntimeError(f"{rec['dir']}: frame times differ from the truth file")
        ok = np.isfinite(xl) & np.isfinite(xr)  # NaN: a bead has left the field of view
        dl = xl[ok] * p - truth[ok, 1]
        dr = xr[ok] * p - truth[ok, 2]
        dl -= dl.mean()
        dr -= dr.mean()
        da = dl - dr
        rl, rr, ra = (float(np.sqrt(np.mean(d * d))) * 1e6 for d in (dl, dr, da))
        mx = float(max(np.abs(dl).max(), np.abs(dr).max())) * 1e6
        rows.append(dict(r=rec["r"], interface=rec["interface"], frames_used=int(ok.sum()),
                         frames=int(idx.size), rms_left_um=rl, rms_right_um=rr,
                         rms_approach_um=ra, max_abs_um=mx,
                         peak_um=[x * 1e6 for x in rec["peak_displacement_m"]]))
        used = f"{int(ok.sum())}/{idx.size}"
        print(f"{rec['r']:9d}  {rec['interface']:9d}  {used:>9s}  {rl:11.3f}  {rr:13.3f}  "
              f"{ra:13.3f}  {mx:8.3f}   (peaks {rec['peak_displacement_m'][0] * 1e6:.1f} / "
              f"{rec['peak_displacement_m'][1] * 1e6:.1f} um)", file=out)
    return rows


# ----------------------------------------------------------------------------- CLI

def parse_list(text, n_max):
    out = ct.parse_ranges(text)
    for k in out:
        if not 1 <= k <= n_max:
            raise SystemExit(f"--interfaces: {k} outside 1..{n_max}")
    return out


def build_parser():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", help="campaign directory (must not exist unless --overwrite)")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--material", choices=sorted(PRESETS), default="brass")
    p.add_argument("--beads", type=int, default=19)
    p.add_argument("--radius", type=float, default=9.525e-3)
    p.add_argument("--density", type=float)
    p.add_argument("--youngs", type=float)
    p.add_argument("--poisson", type=float)
    p.add_argument("--alpha", type=float)
    p.add_argument("--velocity", type=float, help="mean striker speed V0, m/s")
    p.add_argument("--sd-velocity", type=float, help="striker speed sd, m/s (default 0.07 V0)")
    p.add_argument("--interfaces", help="list, e.g. 1,5,9-12 (default 1..N-1, each once)")
    p.add_argument("--fps", type=float, default=111111.0)
    p.add_argument("--pre", type=int, default=20, help="pre-trigger frames")
    p.add_argument("--record", type=float, default=6e-3, help="record length after the trigger, s")
    p.add_argument("--vary-record", action="store_true", help="record length x U[0.9, 1.1) per recording")
    p.add_argument("--sensor-bead", type=int, default=2)
    p.add_argument("--mu", type=float, default=0.5)
    p.add_argument("--sensor-force", choices=("total", "hertz"), default="total",
                   help="force the sensor reads: total (Hertz + Tsuji, floored at 0) or the "
                        "Hertz part only")
    p.add_argument("--threshold-n", type=float, help="trigger threshold, N (default: fraction of the V0 peak)")
    p.add_argument("--threshold-fraction", type=float, default=0.02)
    p.add_argument("--trigger-margin", type=float, default=5e-4,
                   help="the trigger must fire within this time after impact, s")
    p.add_argument("--workers", type=int, default=2)
    # camera
    p.add_argument("--bits", type=int, choices=(8, 16), default=8)
    p.add_argument("--blur-px", type=float)
    p.add_argument("--read-noise-dn", type=float)
    p.add_argument("--flicker", type=float)
    p.add_argument("--exposure", type=float)
    p.add_argument("--contact-column", type=float, help="fixed for every recording (default: drawn)")
    p.add_argument("--contact-row", type=float, help="fixed for every recording (default: drawn)")
    p.add_argument("--pixel-m", type=float)
    p.add_argument("--no-noise", action="store_true")
    p.add_argument("--sanity", action="store_true", help="after writing, compare crude frame estimates with the truth")
    p.add_argument("--sanity-only", metavar="DIR", help="only run the sanity comparison on DIR")
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    if args.sanity_only:
        sanity(args.sanity_only)
        return 0
    if not args.out:
        raise SystemExit("need --out")
    t_start = time.perf_counter()
    mat = dict(PRESETS[args.material])
    for key in ("density", "youngs", "poisson", "alpha", "velocity"):
        if getattr(args, key) is not None:
            mat[key] = getattr(args, key)
    V0 = mat["velocity"]
    sdV = args.sd_velocity if args.sd_velocity is not None else 0.07 * V0
    N = args.beads
    if N < 2:
        raise SystemExit("--beads must be >= 2")
    if not 1 <= args.sensor_bead <= N:
        raise SystemExit("--sensor-bead outside the chain")
    interfaces = parse_list(args.interfaces, N - 1) if args.interfaces else list(range(1, N))
    fps = args.fps
    camera = {"bits": args.bits, "blur_px": args.blur_px, "read_noise_dn": args.read_noise_dn,
              "flicker": args.flicker, "exposure_s": args.exposure,
              "contact_column_px": args.contact_column, "contact_row_px": args.contact_row,
              "pixel_m": args.pixel_m, "radius_m": args.radius}
    if args.no_noise:
        camera["noise"] = False
    camera = {k: v for k, v in camera.items() if v is not None}

    # threshold, once for the campaign
    SENSOR_FORCE["kind"] = args.sensor_force
    chain0 = make_chain(N, args.radius, mat, V0)
    peak, t_peak = sensor_peak(chain0, args.sensor_bead, args.mu)
    if args.threshold_n is not None:
        thr = float(args.threshold_n)
        thr_src = "given (--threshold-n)"
    else:
        thr = args.threshold_fraction * peak
        thr_src = f"{args.threshold_fraction} x peak of the sensor reading at V0"

    if args.seed is None:  # record one, so that the campaign can be regenerated
        args.seed = int(np.random.default_rng().integers(0, 2**63 - 1))
    rng = np.random.default_rng(args.seed)
    jobs = []
    out = os.path.abspath(args.out)
    parent = os.path.dirname(out)
    os.makedirs(parent, exist_ok=True)
    if os.path.exists(out) and not args.overwrite:
        raise SystemExit(f"{out} exists (use --overwrite)")
    tmp = tempfile.mkdtemp(prefix="." + os.path.basename(out) + ".", suffix=".tmp", dir=parent)
    try:
        for r, n_if in enumerate(interfaces, start=1):
            V = rng.normal(V0, sdV)
            while not V > 0:
                V = rng.normal(V0, sdV)
            phi = rng.uniform(0.0, 1.0 / fps)
            fac = rng.uniform(0.9, 1.1)
            cseed = int(rng.integers(0, 2**63 - 1))
            rec = args.record * (fac if args.vary_record else 1.0)
            post = int(math.floor(rec * fps + 1e-9)) + 1
            jobs.append(dict(r=r, interface=n_if, V=float(V), phi=float(phi), record=rec, post=post,
                             pre=args.pre, fps=fps, beads=N, radius=args.radius, material=mat,
                             sensor_bead=args.sensor_bead, mu=args.mu, threshold_n=thr,
                             sensor_force=args.sensor_force,
                             trigger_margin_s=args.trigger_margin, camera=camera,
                             camera_seed=cseed, dir=tmp))
        if args.workers > 1 and len(jobs) > 1:
            with multiprocessing.get_context("fork").Pool(min(args.workers, len(jobs))) as pool:
                results = pool.map(run_recording, jobs, chunksize=1)
        else:
            results = [run_recording(j) for j in jobs]
        elapsed = time.perf_counter() - t_start
        render_effective, _ = rf.resolve_camera(camera, seed=0)
        for k in ("contact_column_px", "contact_row_px", "gradient_angle_rad",
                  "vignette_center_x_px", "vignette_center_y_px", "seed", "drawn"):
            render_effective.pop(k, None)
        campaign = {
            "generator": "studies/independent/campaign.py",
            "protocol": "one strike per recording; each recording films one interface",
            "material": {"name": args.material, **mat},
            "beads": N, "radius_m": args.radius,
            "youngs_pa": mat["youngs"], "poisson": mat["poisson"], "density_kg_m3": mat["density"],
            "alpha": mat["alpha"], "wall": {"youngs_pa": ct.WALL_E, "poisson": ct.WALL_NU,
                                            "alpha": mat["alpha"]},
            "bead_mass_kg": float(chain0.m[0]),
            "hertz_A_bead_bead": float(chain0.A[0]), "hertz_A_bead_wall": float(chain0.A[-1]),
            "contact_law": "F = A delta^1.5 + alpha sqrt(m* A) delta^0.25 d(delta)/dt for delta > 0, unclipped",
            "V0_m_s": V0, "sd_V_m_s": sdV, "fps": fps, "pre_frames": args.pre,
            "record_s": args.record, "vary_record": bool(args.vary_record),
            "sensor": {"bead": args.sensor_bead, "mu": args.mu, "force": args.sensor_force,
                       "reading": "(1 - mu) F_{b-1} + mu F_b, contact forces floored at 0 "
                                  "(total = Hertz + Tsuji; hertz = A delta^1.5 only)"},
            "threshold_n": thr, "threshold_source": thr_src,
            "sensor_peak_at_V0_n": peak, "sensor_peak_time_at_V0_s": t_peak,
            "render": render_effective, "camera_overrides": camera,
            "seed": args.seed,
            "random_draw_order": "per recording r = 1..R: V_r ~ N(V0, sd_V) redrawn while <= 0; "
                                 "phi_r ~ U[0, 1/fps); record factor ~ U[0.9, 1.1) (used with "
                                 "--vary-record); camera seed ~ integers[0, 2^63 - 1)",
            "frame_time": "frame k of recording r is at t_trigger_s + phi_s + k / fps after impact "
                          "and is labelled k / fps (trigger_frame = 0)",
            "recordings": results,
            "seconds": elapsed, "workers": args.workers,
        }
        with open(os.path.join(tmp, "campaign.json"), "w") as fh:
            json.dump(rf._jsonable(campaign), fh, indent=1)
            fh.write("\n")
        rf.replace_dir(tmp, out, parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    print(f"wrote {out}: {len(results)} recordings ({args.material}, N = {N}, V0 = {V0} m/s, "
          f"threshold {thr:.4g} N), {elapsed:.1f} s with {args.workers} worker(s)", file=sys.stderr)
    for res in results:
        print(f"  rec {res['r']:2d} interface {res['interface']:2d}: V = {res['V_m_s']:.4f} m/s, "
              f"t_trig = {res['t_trigger_s'] * 1e6:.4f} us, phi = {res['phi_s'] * 1e6:.3f} us, "
              f"frames {res['first_frame']}..{res['last_frame']}, column "
              f"{res['contact_column_px']:.2f} px, {res['seconds']:.1f} s", file=sys.stderr)
    if args.sanity:
        sanity(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
