#!/usr/bin/env python3
"""Independent prototypes of fixed-step and adaptive integrators for the reference chains,
in the usual form and in the momentum form (README.md in this folder).

usage: prototype.py CHAIN METHOD STEPS_OR_TOLERANCES
  CHAIN    steel (47 beads, 1.2 ms, alpha 0.01) or ptfe (47 beads, 9 ms, alpha 0.3)
  METHOD   rkn4 (Abramowitz & Stegun 25.5.20, the usual form), rk4 (classical RK4 on
           y = (u, v)), rk4m (classical RK4 on the momentum form y = (u, w)), prkn (the
           three-stage Nystrom scheme of the momentum form) or prkn43 (the same with its
           embedded error estimate and step control)
  STEPS_OR_TOLERANCES  steps per 9 us frame (fixed-step methods) or tolerances (prkn43),
           comma-separated

Prints, per setting, the force evaluations and the errors against DOP853 at rtol 1e-12
(scipy): the largest error of the time of each contact's largest overlap (parabolic
vertex on the 9 us frames) and the largest relative error of each contact's largest
overlap. Needs numpy and scipy. SI units; docs/model.md's chain (eq. 5, Hertz + Tsuji).
"""
import sys

import numpy as np
from scipy.integrate import solve_ivp

N = 47
CHAINS = {
    # radius, density, E, nu, wall E, wall nu, alpha (bead-bead), wall alpha, V, duration
    "steel": (9.525e-3, 7780.0, 210e9, 0.28, 193e9, 0.3, 0.01, 0.01, 1.49, 1.2e-3),
    "ptfe": (9.525e-3, 2151.0, 856.4e6, 0.46, 193e9, 0.3, 0.3, 0.0, 1.29, 9e-3),
}
FRAME = 9e-6

chain, method = sys.argv[1], sys.argv[2]
settings = [float(x) for x in sys.argv[3].split(",")]
R, rho, E, nu, Ew, nuw, alpha, alpha_w, V0, T = CHAINS[chain]
m = rho * 4 / 3 * np.pi * R**3
A = np.full(N, 4 / 3 * E / (2 * (1 - nu**2)) * np.sqrt(R / 2))
A[-1] = 4 / 3 / ((1 - nu**2) / E + (1 - nuw**2) / Ew) * np.sqrt(R)
mstar = np.full(N, m / 2)
mstar[-1] = m
c = alpha * np.sqrt(mstar * A)
c[-1] = alpha_w * np.sqrt(mstar[-1] * A[-1])


def overlaps(u):
    d = u.copy()
    d[:-1] -= u[1:]
    return np.where(d > 0, d, 0.0)


def on_beads(f):
    """(F_{i-1} - F_i) / m_i from the contact values F_k (contact N-1: the wall)."""
    a = -f / m
    a[1:] += f[:-1] / m
    return a


def parts(u, v=None):
    """Elastic accelerations f(u), the momentum shift H(u) = M^-1 (G_{i-1} - G_i) with
    G = 4/5 c delta^(5/4), and with v the damping accelerations (d/dt of H)."""
    d = overlaps(u)
    f, h = on_beads(A * d**1.5), on_beads(0.8 * c * d**1.25)
    if v is None:
        return f, h
    rate = v.copy()
    rate[:-1] -= v[1:]
    return f, h, on_beads(c * d**0.25 * rate)


def usual(t, y):
    f, _, damp = parts(y[:N], y[N:])
    return np.concatenate([y[N:], f + damp])


def momentum(t, y):
    f, h = parts(y[:N])
    return np.concatenate([y[N:] + h, f])


te = np.arange(0.0, T, FRAME)
y0 = np.zeros(2 * N)
y0[N] = V0
ref = solve_ivp(usual, (0, T), y0, method="DOP853", rtol=1e-12, atol=1e-20, t_eval=te).y[:N]


def peaks(U):
    D = U.copy()
    D[:-1] -= U[1:]
    times = []
    for k in range(N):
        i = int(np.argmax(D[k]))
        a, b, cc = D[k][max(i - 1, 0)], D[k][i], D[k][min(i + 1, len(te) - 1)]
        den = a - 2 * b + cc
        times.append(te[i] + (0.5 * (a - cc) / den * FRAME if 0 < i < len(te) - 1 and den else 0))
    return np.array(times), D.max(axis=1)


def fixed(step, per):
    """Runs `step(u, v, h)` at `per` steps per frame; returns the frames' u and evals."""
    h = FRAME / per
    u, v = y0[:N].copy(), y0[N:].copy()
    out, evals = [u.copy()], 0
    for i in range(1, int(round(T / h)) + 1):
        u, v, e = step(u, v, h)
        evals += e
        if i % per == 0:
            out.append(u.copy())
    return np.array(out[: len(te)]).T, evals


def rkn4(u, v, h):
    def acc(u, v):
        f, _, damp = parts(u, v)
        return f + damp
    a1 = acc(u, v)
    ub = u + h / 2 * v + h * h / 8 * a1
    a2 = acc(ub, v + h / 2 * a1)
    a3 = acc(ub, v + h / 2 * a2)
    a4 = acc(u + h * v + h * h / 2 * a3, v + h * a3)
    return u + h * v + h * h / 6 * (a1 + a2 + a3), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4), 4


def rk4_on(rhs, to_state, from_state):
    def step(u, v, h):
        y = to_state(u, v)
        k1 = rhs(0, y)
        k2 = rhs(0, y + h / 2 * k1)
        k3 = rhs(0, y + h / 2 * k2)
        k4 = rhs(0, y + h * k3)
        return (*from_state(y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)), 4)
    return step


def to_w(u, v):
    return np.concatenate([u, v - parts(u)[1]])


def from_w(y):
    return y[:N], y[N:] + parts(y[:N])[1]


def prkn_step(u, v, h):
    """One step of the momentum-form Nystrom scheme (README.md): returns u, v, the
    stage U3 (a third-order solution for the error estimate) and the v error estimate."""
    f1, h0, d0 = parts(u, v)
    u2 = u + h / 2 * v + h * h / 8 * (f1 + d0)
    f2, h2 = parts(u2)
    u3 = u + h * (v - h0) + h * h / 2 * f2 + h * h2
    f3, h3 = parts(u3)
    un = u + h * (v - h0) + h * h * (f1 + 2 * f2) / 6 + h * (h0 + 4 * h2 + h3) / 6
    vn = v + h * (f1 + 4 * f2 + f3) / 6 + parts(un)[1] - h0
    return un, vn, u3, h / 6 * (f1 - 2 * f2 + f3)


def hermite(u0, v0, a0, u1, v1, a1, h, t):
    t2, t3 = t * t, t**3
    t4, t5 = t3 * t, t3 * t2
    return ((1 - 10 * t3 + 15 * t4 - 6 * t5) * u0 + (t - 6 * t3 + 8 * t4 - 3 * t5) * h * v0
            + 0.5 * (t2 - 3 * t3 + 3 * t4 - t5) * h * h * a0 + (10 * t3 - 15 * t4 + 6 * t5) * u1
            + (-4 * t3 + 7 * t4 - 3 * t5) * h * v1 + 0.5 * (t3 - 2 * t4 + t5) * h * h * a1)


def prkn43(tol):
    length = (5 * mstar[0] * V0**2 / (4 * A[0])) ** 0.4  # impact overlap
    u, v, t = y0[:N].copy(), y0[N:].copy(), 0.0
    out, j, h, evals = [u.copy()], 1, 1e-3 * length / V0, 1
    f, _, d = parts(u, v)
    a = f + d
    while t < T * (1 - 1e-14):
        h = min(h, T - t)
        un, vn, u3, ev = prkn_step(u, v, h)
        evals += 3
        su = tol * (length + np.maximum(abs(u), abs(un)))
        sv = tol * (V0 + np.maximum(abs(v), abs(vn)))
        err = max(np.max(abs(un - u3) / su), np.max(abs(ev) / sv))
        if err <= 1:
            f, _, d = parts(un, vn)
            an = f + d
            while j < len(te) and te[j] <= (t + h) * (1 + 1e-12):
                out.append(hermite(u, v, a, un, vn, an, h, (te[j] - t) / h))
                j += 1
            t, u, v, a = t + h, un, vn, an
            h *= min(5.0, 0.9 * err ** (-1 / 3)) if err > 0 else 5.0
        else:
            h *= max(0.2, 0.9 * err ** (-1 / 3))
    return np.array(out).T, evals


t_ref, d_ref = peaks(ref)
for s in settings:
    if method == "prkn43":
        U, evals = prkn43(s)
        label = f"tol {s:.0e}"
    else:
        step = {"rkn4": rkn4, "rk4": rk4_on(usual, lambda u, v: np.concatenate([u, v]),
                                             lambda y: (y[:N], y[N:])),
                "rk4m": rk4_on(momentum, to_w, from_w),
                "prkn": lambda u, v, h: (*prkn_step(u, v, h)[:2], 3)}[method]
        U, evals = fixed(step, int(s))
        label = f"{int(s)} per frame"
    t1, d1 = peaks(U)
    print(f"{chain} {method} {label}: {evals} evaluations, peak-time error "
          f"{np.abs(t1 - t_ref).max() * 1e9:.2f} ns, peak-overlap error {np.abs(d1 / d_ref - 1).max():.1e}")
