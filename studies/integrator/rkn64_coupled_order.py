"""Order of the RKN 6(4)'s damping coupling, by power series in the step h.

    python3 rkn64_coupled_order.py ../../crates/model/src/integrate/rkn64.rs

Needs numpy and scipy. For random polynomial systems u' = w + H(u), w' = f(u) (two
components, f and H of degree 3), the exact solution and one step of the method are
expanded in powers of h (truncated power-series arithmetic), and the largest coefficient
of the local error in u and v is printed per power of h:

1. the method as it is (its `H` weights `W`, Hermite-Birkhoff quadratures);
2. `W` re-derived by least squares so that the coupled error vanishes through h^4
   (global order 4), the Nystrom weights kept;
3. the same asked through h^5 (its residual: not reachable);
4. stage 1 corrected (one more evaluation per step: the stage recomputed from the
   predicted one, both its integrals to one order more).

With H = 0 the method is of order 6 (local error from h^7), the check of the machinery.
README.md, "What limits the sixth-order pair on PTFE", quotes its output.
"""

import sys

import numpy as np
from scipy.optimize import least_squares

from rkn64_step_check import rust_constants

K = 7  # series order
D = 2  # components


def constants(path):
    k = rust_constants(path, ["C", "A", "B", "BP", "W"])
    a = np.array([r + [0.0] * (5 - len(r)) for r in k["A"]])
    return np.array(k["C"]), a, np.array(k["B"]), np.array(k["BP"]), [np.array(r) for r in k["W"]]


def smul(a, b):
    out = np.zeros(np.broadcast_shapes(a.shape, b.shape))
    for k in range(K + 1):
        out[k] = sum(a[i] * b[k - i] for i in range(k + 1))
    return out


def shift(a, n=1):
    out = np.zeros_like(a)
    out[n:] = a[: K + 1 - n]
    return out


def const_series(x):
    s = np.zeros((K + 1,) + np.shape(x))
    s[0] = x
    return s


MONOS = [(i, j) for i in range(4) for j in range(4) if i + j <= 3]


def make_poly(rng, scale):
    coef = rng.normal(size=(len(MONOS), D)) * scale

    def apply(u):
        one = const_series(1.0)
        powers = []
        for v in range(D):
            p = [one]
            for _ in range(3):
                p.append(smul(p[-1], u[:, v]))
            powers.append(p)
        out = np.zeros((K + 1, D))
        for m, (i, j) in enumerate(MONOS):
            out += smul(powers[0][i], powers[1][j])[:, None] * coef[m][None, :]
        return out

    return apply


def exact(f, h_fn, u0, w0):
    u, w = const_series(u0), const_series(w0)
    for _ in range(K + 2):
        du, dw = w + h_fn(u), f(u)
        un, wn = np.zeros_like(u), np.zeros_like(w)
        un[0], wn[0] = u0, w0
        for k in range(K):
            un[k + 1] = du[k] / (k + 1)
            wn[k + 1] = dw[k] / (k + 1)
        u, w = un, wn
    return u, w + h_fn(u)


def quadrature(nodes, upper):
    """Weights of int_0^upper through H'(0) (first) and the values at `nodes`."""
    n = len(nodes) + 1
    m, rhs = np.zeros((n, n)), np.zeros(n)
    for k in range(n):
        m[k, 0] = k * 0.0 ** (k - 1) if k >= 1 else 0.0
        for j, x in enumerate(nodes):
            m[k, 1 + j] = x**k if k > 0 else 1.0
        rhs[k] = upper ** (k + 1) / (k + 1)
    return np.linalg.solve(m, rhs)


def step(coef, f, h_fn, u0, v0, w, corrected=False):
    c, a, b, bp, _ = coef
    u0s, v0s = const_series(u0), const_series(v0)
    fs, hs = [f(u0s)], [h_fn(u0s)]
    h0 = hs[0]
    d0 = const_series(h_fn(u0s + shift(v0s))[1])
    for i in range(1, 5):
        fpart = shift(sum(a[i][j] * fs[j] for j in range(i)), 2)
        hpart = shift(shift(w[i][0] * d0) + sum(w[i][1 + j] * hs[j] for j in range(i)))
        ui = u0s + c[i] * shift(v0s - h0) + fpart + hpart
        if corrected and i == 1:
            q = quadrature([c[0], c[1]], c[1])
            fp, hp = f(ui), h_fn(ui)
            fpart = shift(c[1] ** 2 * (fs[0] / 3 + fp / 6), 2)
            hpart = shift(shift(q[0] * d0) + q[1] * hs[0] + q[2] * hp)
            ui = u0s + c[1] * shift(v0s - h0) + fpart + hpart
        fs.append(f(ui))
        hs.append(h_fn(ui))
    un = (
        u0s
        + shift(v0s - h0)
        + shift(sum(b[j] * fs[j] for j in range(5)), 2)
        + shift(shift(w[5][0] * d0) + sum(w[5][1 + j] * hs[j] for j in range(5)))
    )
    fs.append(f(un))
    hs.append(h_fn(un))
    vn = v0s + shift(sum(bp[j] * fs[j] for j in range(6))) + hs[5] - h0
    return un, vn


def problems(rng, n, damped=True):
    out = []
    for _ in range(n):
        f = make_poly(rng, 1.0)
        h_fn = make_poly(rng, 0.7) if damped else (lambda u: np.zeros_like(u))
        u0, w0 = rng.normal(size=D), rng.normal(size=D)
        ue, ve = exact(f, h_fn, u0, w0)
        out.append((f, h_fn, u0, w0 + h_fn(const_series(u0))[0], ue, ve))
    return out


def errors(coef, probs, w, corrected=False):
    eu, ev = [], []
    for f, h_fn, u0, v0, ue, ve in probs:
        un, vn = step(coef, f, h_fn, u0, v0, w, corrected)
        eu.append(un - ue)
        ev.append(vn - ve)
    return eu, ev


def show(label, eu, ev):
    print(label)
    print("  u:", " ".join(f"{max(abs(x[k]).max() for x in eu):.1e}" for k in range(K + 1)))
    print("  v:", " ".join(f"{max(abs(x[k]).max() for x in ev):.1e}" for k in range(K + 1)))


IDX = [(i, j) for i in range(1, 6) for j in range(i + 1)]


def unpack(x):
    w = [np.zeros(6) for _ in range(6)]
    for (i, j), v in zip(IDX, x):
        w[i][j] = v
    return w


def fit(coef, probs, w0, kmax, weight_next):
    def res(x):
        eu, ev = errors(coef, probs, unpack(x))
        r = []
        for e in eu + ev:
            r.append(1e5 * e[: kmax + 1].ravel())
            if weight_next:
                r.append(weight_next * e[kmax + 1].ravel())
        return np.concatenate(r)

    x0 = np.array([w0[i][j] for i, j in IDX])
    return least_squares(res, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=600)


def main():
    coef = constants(sys.argv[1])
    rng = np.random.default_rng(1)
    show("H = 0 (order 6: local error from h^7)", *errors(coef, problems(rng, 3, False), coef[4]))
    probs = problems(rng, 4)
    w0 = coef[4]
    print("coefficients of h^0 .. h^%d of the local error, largest over the problems" % K)
    show("1. the method as it is", *errors(coef, probs, w0))
    r4 = fit(coef, probs, w0, 4, 1.0)
    show("2. W re-derived through h^4 (smallest h^5 terms)", *errors(coef, probs, unpack(r4.x)))
    r5 = fit(coef, probs, unpack(r4.x), 5, 0.0)
    eu, ev = errors(coef, probs, unpack(r5.x))
    low = max(max(abs(e[k]).max() for e in eu + ev) for k in range(6))
    print(f"3. W asked through h^5: largest remaining coefficient through h^5 {low:.1e}")
    show("4. stage 1 corrected", *errors(coef, probs, w0, corrected=True))


if __name__ == "__main__":
    main()
