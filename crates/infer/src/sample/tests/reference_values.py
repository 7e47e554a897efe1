"""Reference values from arviz-stats and emcee for the Rust diagnostics tests.

Data: a 64-bit LCG gives uniforms u = (s >> 11) / 2^53; chain m is the AR(1)
x_t = 0.7 x_{t-1} + (u - 0.5), shifted by 0.05 m. Every operation is one IEEE double
operation, so Rust reproduces the data bit for bit.
"""
import numpy as np
import emcee
from arviz_stats.base import array_stats

MASK = (1 << 64) - 1

def data(seed, chains, n, phi, shift):
    s = seed
    out = np.empty((chains, n))
    for m in range(chains):
        x = 0.0
        for t in range(n):
            s = (s * 6364136223846793005 + 1442695040888963407) & MASK
            u = (s >> 11) / 9007199254740992.0
            x = phi * x + (u - 0.5)
            out[m, t] = x + shift * m
    return out

for (seed, chains, n, phi, shift) in [(12345, 4, 200, 0.7, 0.05), (777, 4, 101, 0.3, 0.5)]:
    a = data(seed, chains, n, phi, shift)
    print(f"case seed={seed} chains={chains} n={n} phi={phi} shift={shift}")
    print("first", repr(a[0, 0]), repr(a[3, n - 1]))
    print("rhat", repr(float(array_stats.rhat(a))))
    print("ess_bulk", repr(float(array_stats.ess(a, method="bulk"))))
    print("ess_tail", repr(float(array_stats.ess(a, method="tail", prob=(0.05, 0.95)))))
    print("ess_mean", repr(float(array_stats.ess(a, method="mean"))))
    print("ess_q05", repr(float(array_stats.ess(a, method="quantile", prob=0.05))))
    # emcee: (n_step, n_walker) with the chains as walkers of one ensemble
    print("tau", repr(float(emcee.autocorr.integrated_time(a.T, c=5, quiet=True)[0])))
    flat = a.ravel()
    print("q05 q50 q95", repr(float(np.quantile(flat, 0.05))), repr(float(np.quantile(flat, 0.5))), repr(float(np.quantile(flat, 0.95))))
    h = array_stats.hdi(flat, 0.95, method="nearest")
    print("hdi95", repr(float(h[0])), repr(float(h[1])))
