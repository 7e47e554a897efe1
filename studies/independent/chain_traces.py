#!/usr/bin/env python3
"""Independent reference traces for a 1D granular chain struck against a wall.

Written from the physics statement in docs/model.md only (Hertz + Tsuji contact law),
without the crate's code, so that its output can be compared with beadfit's.

Model
-----
Beads i = 1..N, bead 1 is the striker moving at V toward a fixed wall; all other
beads are at rest and every contact has zero overlap at t = 0. Contact k (k < N)
joins beads k and k+1, contact N joins bead N and the wall.

    delta_k = u_k - u_{k+1},  delta_N = u_N           (u positive toward the wall)
    A_k     = 4/3 E*_k sqrt(R*_k)
    1/E*    = (1 - nu_a^2)/E_a + (1 - nu_b^2)/E_b
    R*      = R_a R_b / (R_a + R_b)                   (wall: R* = R_N)
    m*_k    = m_a m_b / (m_a + m_b)                   (wall: m*_N = m_N)
    F_k     = A_k delta^(3/2) + alpha sqrt(m*_k A_k) delta^(1/4) d(delta)/dt
              while delta_k > 0 (no clipping), 0 otherwise
    m_i u_i'' = F_{i-1} - F_i                          (F_0 = 0)

The wall is stainless steel, E = 193 GPa, nu = 0.30; the bead-wall alpha is the
bead material's own alpha. Masses are rho * 4/3 pi R^3.

The dissipated energy D = integral of sum_k gamma_k (d delta_k/dt)^2 dt is carried
as an extra ODE state; `--check` verifies K + P + D = 1/2 m_1 V^2.

Output (traces.csv)
-------------------
Header `time_s,bead_<n>,...`, then one row per frame t_j = t0 + j/fps,
j = 0..frames-1, with frames = floor(record * fps) + 1 (so the frames cover
[t0, t0 + record]) unless --frames is given. Each value is a bead's displacement
in metres from its start position, positive toward the wall, written as the
shortest round-trip float (repr). Frames before t = 0 are at rest (0.0). With
--noise, white Gaussian noise of that standard deviation is added to every
displacement sample (pre-impact frames included; the time column is exact).
The random generator (numpy default_rng(seed)) is used first for the column
permutation (--column-order shuffle), then for the noise, drawn row by row in
the written column order.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time

import numpy as np
from scipy.integrate import solve_ivp

WALL_E = 193e9
WALL_NU = 0.30

PRESETS = {
    "ptfe": dict(density=2200.0, youngs=856.4e6, poisson=0.46, alpha=0.30, velocity=1.29),
    "steel": dict(density=7850.0, youngs=193e9, poisson=0.30, alpha=0.01, velocity=1.49),
}


class Chain:
    """A chain of beads against a wall; per-bead arrays, uniform by construction here."""

    def __init__(self, n, radius, density, youngs, poisson, alpha, velocity):
        if n < 1:
            raise ValueError("need at least one bead")
        self.n = n
        self.velocity = float(velocity)
        R = np.full(n, float(radius))
        E = np.full(n, float(youngs))
        nu = np.full(n, float(poisson))
        rho = np.full(n, float(density))
        al = np.full(n, float(alpha))  # pair alpha: uniform chain, same material everywhere
        self.m = rho * 4.0 / 3.0 * math.pi * R**3

        # Contacts 1..N-1 (bead-bead), then contact N (bead-wall).
        inv_e = np.empty(n)
        r_star = np.empty(n)
        m_star = np.empty(n)
        inv_e[:-1] = (1 - nu[:-1] ** 2) / E[:-1] + (1 - nu[1:] ** 2) / E[1:]
        r_star[:-1] = R[:-1] * R[1:] / (R[:-1] + R[1:])
        m_star[:-1] = self.m[:-1] * self.m[1:] / (self.m[:-1] + self.m[1:])
        inv_e[-1] = (1 - nu[-1] ** 2) / E[-1] + (1 - WALL_NU**2) / WALL_E
        r_star[-1] = R[-1]
        m_star[-1] = self.m[-1]
        self.A = 4.0 / 3.0 * (1.0 / inv_e) * np.sqrt(r_star)
        self.m_star = m_star
        self.c = al * np.sqrt(m_star * self.A)  # gamma_k = c_k delta_k^(1/4)
        self.inv_m = 1.0 / self.m

    def y0(self):
        y = np.zeros(2 * self.n + 1)
        y[self.n] = self.velocity
        return y

    def overlaps(self, u, v):
        """delta_k and d(delta_k)/dt for k = 1..N; u, v shaped (N,) or (N, T)."""
        d = np.empty_like(u)
        dd = np.empty_like(v)
        d[:-1] = u[:-1] - u[1:]
        d[-1] = u[-1]
        dd[:-1] = v[:-1] - v[1:]
        dd[-1] = v[-1]
        return d, dd

    def rhs(self, t, y):
        n = self.n
        u = y[:n]
        v = y[n : 2 * n]
        d, dd = self.overlaps(u, v)
        pos = d > 0.0
        dp = np.where(pos, d, 0.0)
        q = np.sqrt(np.sqrt(dp))  # delta^(1/4), 0 where the contact is open
        gamma = self.c * q
        f = np.where(pos, self.A * dp * q * q + gamma * dd, 0.0)
        acc = np.empty(n)
        acc[0] = -f[0]
        acc[1:] = f[:-1] - f[1:]
        acc *= self.inv_m
        out = np.empty_like(y)
        out[:n] = v
        out[n : 2 * n] = acc
        out[2 * n] = np.sum(np.where(pos, gamma * dd * dd, 0.0))
        return out

    def energies(self, y):
        """K, P, D for states y shaped (2N+1, T)."""
        n = self.n
        u = y[:n]
        v = y[n : 2 * n]
        d, _ = self.overlaps(u, v)
        dp = np.where(d > 0.0, d, 0.0)
        K = 0.5 * np.sum(self.m[:, None] * v * v, axis=0)
        P = np.sum(0.4 * self.A[:, None] * dp**2.5, axis=0)
        D = y[2 * n]
        return K, P, D

    def contact_time(self):
        """Shortest Hertz two-body collision time over the contacts at the striker speed."""
        xm = (5.0 * self.m_star * self.velocity**2 / (4.0 * self.A)) ** 0.4
        return float(np.min(2.9432 * xm / self.velocity))


def solve(chain, t_end, t_eval=None, rtol=1e-10, atol=1e-14, step_fraction=0.05):
    max_step = step_fraction * chain.contact_time()
    return solve_ivp(
        chain.rhs,
        (0.0, t_end),
        chain.y0(),
        method="DOP853",
        rtol=rtol,
        atol=atol,
        max_step=max_step,
        t_eval=t_eval,
        dense_output=t_eval is None,
    )


def parse_ranges(text):
    """`1,5,9-12` -> [1, 5, 9, 10, 11, 12] (empty parts skipped)."""
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            a, b = part.split("-", 1)
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def parse_beads(text, n):
    if text is None or text.strip().lower() in ("", "all"):
        return list(range(1, n + 1))
    out = parse_ranges(text)
    for b in out:
        if not 1 <= b <= n:
            raise SystemExit(f"--filmed: bead {b} outside 1..{n}")
    if len(set(out)) != len(out):
        raise SystemExit("--filmed: a bead is listed twice")
    return out


def build_parser():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--material", choices=sorted(PRESETS), default="ptfe",
                   help="parameter preset (default ptfe); explicit flags override it")
    p.add_argument("--beads", type=int, default=47)
    p.add_argument("--radius", type=float, default=9.525e-3, help="bead radius, m")
    p.add_argument("--density", type=float, help="kg/m^3")
    p.add_argument("--youngs", type=float, help="Young's modulus, Pa")
    p.add_argument("--poisson", type=float, help="Poisson ratio")
    p.add_argument("--alpha", type=float, help="Tsuji damping coefficient")
    p.add_argument("--velocity", type=float, help="striker speed, m/s")
    p.add_argument("--fps", type=float, default=111111.0, help="frame rate, 1/s")
    p.add_argument("--record", type=float, default=7e-3, help="record length, s")
    p.add_argument("--frames", type=int, help="number of frames (overrides --record)")
    p.add_argument("--t0", type=float, default=0.0, help="first frame time, s (may be < 0)")
    p.add_argument("--noise", type=float, default=0.0, help="Gaussian noise sd, m")
    p.add_argument("--seed", type=int, default=None, help="numpy default_rng seed")
    p.add_argument("--filmed", default=None, help="comma-separated beads (ranges a-b ok), default all")
    p.add_argument("--column-order", choices=("given", "shuffle"), default="given")
    p.add_argument("--out", default="traces.csv", help="output CSV path")
    p.add_argument("--rtol", type=float, default=1e-10)
    p.add_argument("--atol", type=float, default=1e-14)
    p.add_argument("--step-fraction", type=float, default=0.05,
                   help="max_step as a fraction of the shortest Hertz contact time")
    p.add_argument("--check", action="store_true",
                   help="energy-balance self-check over a short run, then exit")
    p.add_argument("--check-duration", type=float, default=2e-3, help="s")
    p.add_argument("--check-tol", type=float, default=1e-6)
    return p


def chain_from_args(args):
    params = dict(PRESETS[args.material])
    for key in params:
        val = getattr(args, key)
        if val is not None:
            params[key] = val
    return Chain(args.beads, args.radius, **params), params


def run_check(chain, args):
    t0 = time.perf_counter()
    sol = solve(chain, args.check_duration, rtol=args.rtol, atol=args.atol,
                step_fraction=args.step_fraction)
    if not sol.success:
        print(f"integration failed: {sol.message}", file=sys.stderr)
        return 2
    # Check at every accepted step and densely in between.
    ts = np.union1d(sol.t, np.linspace(0.0, args.check_duration, 20001))
    y = sol.sol(ts)
    y[:, np.searchsorted(ts, sol.t)] = sol.y  # exact step states where available
    K, P, D = chain.energies(y)
    total = K + P + D
    e0 = float(0.5 * chain.m[0] * chain.velocity**2)
    rel = np.abs(total - e0) / e0
    i = int(np.argmax(rel))
    dt = time.perf_counter() - t0
    print(f"energy check: N={chain.n}, V={chain.velocity} m/s, t in [0, {args.check_duration}] s, "
          f"{sol.t.size - 1} steps, {sol.nfev} RHS evaluations, {dt:.2f} s")
    print(f"  E0 = 1/2 m1 V^2 = {e0!r} J")
    print(f"  at t_end: K = {float(K[-1])!r}, P = {float(P[-1])!r}, D = {float(D[-1])!r}, "
          f"K+P+D = {float(total[-1])!r} J")
    print(f"  max |K+P+D - E0| / E0 = {rel[i]:.3e} at t = {ts[i]:.6e} s "
          f"(tolerance {args.check_tol:.1e})")
    print(f"  final relative error = {rel[-1]:.3e}")
    if not rel[i] <= args.check_tol:
        print("energy check FAILED", file=sys.stderr)
        return 1
    print("energy check passed")
    return 0


def write_atomic(path, text):
    path = os.path.abspath(path)
    directory = os.path.dirname(path)
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp",
                               dir=directory)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, "w", newline="\n") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def join_negative_values(argv):
    """Turn `--t0 -3e-5` into `--t0=-3e-5`: argparse takes `-3e-5` for an option."""
    out = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a.startswith("--") and "=" not in a and i + 1 < len(argv) and argv[i + 1].startswith("-"):
            try:
                float(argv[i + 1])
            except ValueError:
                pass
            else:
                out.append(f"{a}={argv[i + 1]}")
                i += 2
                continue
        out.append(a)
        i += 1
    return out


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(join_negative_values(argv))
    chain, params = chain_from_args(args)
    if args.check:
        return run_check(chain, args)

    if args.fps <= 0:
        raise SystemExit("--fps must be positive")
    frames = args.frames if args.frames is not None else int(math.floor(args.record * args.fps + 1e-9)) + 1
    if frames < 1:
        raise SystemExit("no frames to write")
    times = np.array([args.t0 + j / args.fps for j in range(frames)])
    filmed = parse_beads(args.filmed, chain.n)
    rng = np.random.default_rng(args.seed)
    if args.column_order == "shuffle":
        filmed = [filmed[i] for i in rng.permutation(len(filmed))]
    idx = np.array(filmed) - 1

    t_start = time.perf_counter()
    disp = np.zeros((frames, len(filmed)))
    after = times >= 0.0
    if np.any(after):
        t_eval = times[after]
        sol = solve(chain, float(t_eval[-1]), t_eval=t_eval, rtol=args.rtol, atol=args.atol,
                    step_fraction=args.step_fraction)
        if not sol.success:
            raise SystemExit(f"integration failed: {sol.message}")
        disp[after] = sol.y[idx].T
    if args.noise > 0.0:
        disp = disp + rng.normal(0.0, args.noise, size=disp.shape)
    elapsed = time.perf_counter() - t_start

    lines = ["time_s," + ",".join(f"bead_{b}" for b in filmed)]
    for j in range(frames):
        lines.append(repr(float(times[j])) + "," + ",".join(repr(float(x)) for x in disp[j]))
    write_atomic(args.out, "\n".join(lines) + "\n")
    print(f"wrote {args.out}: {frames} frames x {len(filmed)} beads, "
          f"{args.material} preset {params}, integration {elapsed:.2f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
