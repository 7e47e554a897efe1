"""One step of beadfit's RKN 6(4) for the momentum form (`integrator = "rkn64"`),
against the exact solution: local displacement error and the two error estimates.

    python3 rkn64_step_check.py ../../crates/model/src/integrate/rkn64.rs

Needs numpy and scipy. Prints, per step length, the local error of u and the estimates
`h^2 sum BT_j F_j` (the Nystrom pair's) and `WE . (h D0, H_j)` (the damping
quadrature's), on the damped linear oscillator `u'' = -u - 0.6 u'` and on
`u' = w + H(u)` with `H = -0.8 u^2` and no elastic force (README.md, "What limits the
sixth-order pair on PTFE").
"""

import re
import sys

import numpy as np
from scipy.integrate import solve_ivp


def rust_constants(path, names):
    """The `pub const` arrays `names` of a Rust source file, as nested lists."""
    src = open(path).read()

    def const(name):
        m = re.search(r"pub const " + name + r":[^=]*=\s*(\[.*?\]);\n", src, re.S)
        body = m.group(1).replace("_", "")
        body = re.sub(
            r"\[0\.0;\s*(\d+)\]", lambda mm: "[" + ",".join(["0.0"] * int(mm.group(1))) + "]", body
        )
        return eval(body)  # numeric literals only

    return {k: const(k) for k in names}


def constants(path):
    return rust_constants(path, ["C", "A", "B", "BT", "W", "WE"])


def step(k, f, H, dH, u, v, h):
    """One step from (u, v); dH(u, v) = d/dt H. Returns u_new and the two estimates."""
    C, A, B, BT, W, WE = (k[x] for x in ["C", "A", "B", "BT", "W", "WE"])
    F, Hs, D0 = [f(u)], [H(u)], dH(u, v)
    H0 = Hs[0]
    for i in range(1, 5):
        U = (
            u
            + C[i] * h * (v - H0)
            + h * h * sum(A[i][j] * F[j] for j in range(i))
            + h * (h * W[i][0] * D0 + sum(W[i][1 + j] * Hs[j] for j in range(i)))
        )
        F.append(f(U))
        Hs.append(H(U))
    un = (
        u
        + h * (v - H0)
        + h * h * sum(B[j] * F[j] for j in range(5))
        + h * (h * W[5][0] * D0 + sum(W[5][1 + j] * Hs[j] for j in range(5)))
    )
    est_f = h * h * sum(BT[j] * F[j] for j in range(5))
    est_h = h * h * WE[0] * D0 + h * sum(WE[1 + j] * Hs[j] for j in range(5))
    return un, est_f, est_h


def main():
    k = constants(sys.argv[1])
    c = 0.6
    lam = np.roots([1.0, c, 1.0])
    u0, v0 = 1.0, 0.3
    coef = np.linalg.solve(np.array([[1, 1], lam]), [u0, v0])
    print("damped linear oscillator u'' = -u - 0.6 u'")
    for h in [1.0, 0.5, 0.2, 0.1, 0.05]:
        exact = (coef * np.exp(lam * h)).sum().real
        un, ef, eh = step(k, lambda u: -u, lambda u: -c * u, lambda u, v: -c * v, u0, v0, h)
        print(f"  h = {h:5}: error {un - exact: .3e}, estimates {ef: .3e} (pair) {eh: .3e} (damping)")
    kk = 0.8
    w = v0 + kk * u0 * u0
    print("u' = w + H(u), H = -0.8 u^2, no elastic force")
    for h in [0.2, 0.1, 0.05, 0.025]:
        s = solve_ivp(lambda t, y: [w - kk * y[0] ** 2], [0, h], [u0], rtol=1e-13, atol=1e-15, method="DOP853")
        un, ef, eh = step(
            k, lambda u: 0.0 * u, lambda u: -kk * u * u, lambda u, v: -2 * kk * u * v, u0, v0, h
        )
        print(f"  h = {h:5}: error {un - s.y[0, -1]: .3e}, estimate {eh: .3e} (damping)")


if __name__ == "__main__":
    main()
