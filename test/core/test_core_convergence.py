# SPDX-License-Identifier: Apache-2.0
"""Order of convergence p + q on a nonlinear problem with a closed-form solution."""
import numpy as np
import pytest

from dynamic_predictor.core import cos, solve_ivp

T = 2.0


def rhs(t, y):
    return [-0.5 * y[0] ** 2, y[1] * cos(t), -0.5 * t * y[2] ** 2]


def exact(t):
    return np.array([1 / (1 + t / 2), np.exp(np.sin(t)), 1 / (1 + t ** 2 / 4)])


# step counts chosen so the errors stay between ~1e-2 and ~1e-11 (asymptotic, above round-off)
CASES = {(1, 1): [10, 20, 40, 80], (1, 2): [10, 20, 40, 80], (2, 2): [8, 16, 32, 64],
         (2, 3): [8, 16, 32, 64]}


@pytest.mark.parametrize('p,q', list(CASES))
@pytest.mark.parametrize('g_is_p', [False, True])
def test_global_error_slope(p, q, g_is_p):
    g = p if g_is_p else 0
    hs, errs = [], []
    for n in CASES[(p, q)]:
        r = solve_ivp(rhs, (0, T), [1.0, 1.0, 1.0], p=p, q=q, integrals=g, step=T / n,
                      rtol=1e-14, atol=1e-15, newton='full')
        assert r.success
        hs.append(T / n)
        errs.append(np.abs(r.y - exact(r.t)).max())  # state Y only (all it carries)
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    # the observed order within +-0.3 of p + q: the spread of a least-squares slope over
    # this range of steps (measured 0.02-0.15) with margin
    assert abs(slope - (p + q)) <= 0.3, (slope, errs)


def test_truncation_order_matters():
    # N = p + q leaves E[p+q+1] out: measured larger error than the default N = p + q + 1
    # (the reason for the default).  Both converge; the default is at least 2x better here.
    kw = dict(p=2, q=3, integrals=0, step=T / 8, rtol=1e-14, atol=1e-15, newton='full')
    e_short = np.abs(solve_ivp(rhs, (0, T), [1.0] * 3, N=5, **kw).y[:, -1] - exact(T)).max()
    e_def = np.abs(solve_ivp(rhs, (0, T), [1.0] * 3, **kw).y[:, -1] - exact(T)).max()
    assert e_def * 2 < e_short


def test_dense_output_matches_closed_form():
    r = solve_ivp(rhs, (0, T), [1.0, 1.0, 1.0], p=2, q=3, integrals=2, step=T / 32,
                  rtol=1e-14, atol=1e-15)
    tt = np.linspace(0, T, 301)
    # the Hermite polynomial of degree q = 3 (g = p) interpolates with error O(h^4) ~ 1e-6
    # inside steps; at step ends it is the step result (error 1e-9 above)
    np.testing.assert_allclose(r.sol(tt), exact(tt), atol=1e-5)
    np.testing.assert_allclose(r.sol(r.t), r.y, atol=1e-14)  # the dense output passes
    # through the step results (evaluation at tau = 1 sums the coefficients)
