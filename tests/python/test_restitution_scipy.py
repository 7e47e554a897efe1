"""beadfit's restitution against an independent integration with SciPy.

The two-body collision m* delta'' = -A delta^(3/2) - c w(delta) delta' (Tsuji: c = alpha
sqrt(m* A), w = delta^(1/4); Kuwabara-Kono: c = gamma A, w = delta^(1/2)) is integrated by
SciPy's DOP853 with a terminal event at separation, from the setup's own numbers, and
compared with `beadfit restitution --setup ... --json`. The standard linear solid,
F = A g + r A (g - w) with g = delta^(3/2) and w' = (g - w) / tau, is integrated with its
internal variable w as a third state.
"""

import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import ROOT, run


def scipy_restitution(m_star, hertz, c, weight, v0, tau=None):
    def rhs(_t, y):
        d, v = y
        d = max(d, 0.0)
        return [v, -(hertz * d**1.5 + c * weight(d) * v) / m_star]

    def rhs_sls(_t, y):
        d, v, w = y
        g = max(d, 0.0) ** 1.5
        f = hertz * g + c * (g - w) if d > 0.0 else 0.0
        return [v, -f / m_star, (g - w) / tau]

    scale = (m_star * v0 * v0 / hertz) ** 0.4
    t_c = scale / v0

    def separated(t, y):
        return y[0] if t > 1e-3 * t_c else 1.0

    separated.terminal = True
    separated.direction = -1
    if tau is None:
        f, y0, atol = rhs, [0.0, v0], 1e-14 * scale
    else:
        f, y0, atol = rhs_sls, [0.0, v0, 0.0], [1e-14 * scale, 1e-14 * v0, 1e-14 * scale**1.5]
    sol = solve_ivp(f, [0.0, 50 * t_c], y0, method="DOP853",
                    events=separated, rtol=1e-12, atol=atol)
    return -sol.y_events[0][0][1] / v0


@pytest.mark.parametrize("setup,law", [
    ("data/setups/ptfe_chain_kuwabara_kono.toml", "kuwabara_kono"),
    ("data/setups/ptfe_chain_sls.toml", "standard_linear_solid"),
    ("data/setups/ptfe_chain.toml", "tsuji"),
    ("data/setups/steel_ptfe_impurity.toml", "tsuji"),
])
def test_restitution_matches_scipy(setup, law):
    out = run("restitution", "--setup", str(ROOT / setup),
              "--speeds", "0.8,1.29,1.8", "--json", cwd=ROOT)
    report = json.loads(out.stdout)
    assert report["law"] == law
    assert len(report["contacts"]) >= 3
    es = {}
    for row in report["contacts"]:
        m, a, p, v = (row["effective_mass"], row["hertz"], row["parameter"], row["speed"])
        tau = None
        if law == "tsuji":
            c, weight = p * math.sqrt(m * a), lambda d: d**0.25
        elif law == "kuwabara_kono":
            c, weight = p * a, np.sqrt
        else:
            c, weight, tau = row["ratio"] * a, None, p
        e = scipy_restitution(m, a, c, weight, v, tau)
        assert abs(row["e"] - e) < 1e-9, (row, e)
        es.setdefault(tuple(row["contacts"]), []).append(row["e"])
    for series in es.values():
        if law == "tsuji":
            # Scale-free: the same e at every speed.
            assert max(series) - min(series) < 1e-7, series
        else:
            # Falls with the impact speed.
            assert series[0] > series[1] > series[2], series
