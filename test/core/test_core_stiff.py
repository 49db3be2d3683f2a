# SPDX-License-Identifier: Apache-2.0
"""Stiff benchmarks against SciPy Radau (rtol = atol = 1e-12, test/data/core_stiff_refs.npz).

The references are produced by scripts/make_core_references.py.  Work budgets are about
2x the counts measured when the tests were written (noted per case); an explicit method
would need > 1e6 steps on Van der Pol mu = 1e6, and a HOP step that mishandled stiffness
(e.g. a wrong Jacobian, no L-stability) shows up as many rejected steps / Newton failures.
"""
import pathlib

import numpy as np
import pytest

from dynamic_predictor.core import solve_ivp
from dynamic_predictor.core.testproblems import PROBLEMS

REF = np.load(pathlib.Path(__file__).parents[1] / 'data' / 'core_stiff_refs.npz')
PROBS = {pr.name: pr for pr in PROBLEMS()}

# (problem, p, q, g, tol): budgets (steps, LU decompositions, Newton iterations),
# measured values in the comment
CASES = [
    ('vdp_mu1e+03', 2, 3, 2, 1e-6, (200, 950, 2200)),   # 93, 473, 1101
    ('vdp_mu1e+06', 2, 3, 2, 1e-6, (330, 1800, 4000)),  # 161, 907, 1985
    ('rober', 2, 3, 2, 1e-6, (40, 120, 250)),           # 17, 59, 122
    ('hires', 2, 3, 2, 1e-6, (50, 220, 420)),           # 23, 111, 210
    ('vdp_mu1e+03', 3, 4, 3, 1e-8, (200, 980, 2600)),   # 96, 490, 1275
    ('vdp_mu1e+06', 3, 4, 3, 1e-8, (310, 1700, 4000)),  # 152, 860, 1990
    ('rober', 3, 4, 3, 1e-8, (40, 140, 300)),           # 19, 71, 145
    ('hires', 3, 4, 3, 1e-8, (50, 280, 520)),           # 25, 139, 257
]


@pytest.mark.parametrize('name,p,q,g,tol,budget', CASES)
def test_stiff_problem_against_radau(name, p, q, g, tol, budget):
    pr = PROBS[name]
    scale = pr.atol_scale if pr.atol_scale is not None else np.ones_like(pr.y0)
    r = solve_ivp(pr.fun, pr.t_span, pr.y0, p=p, q=q, integrals=g, rtol=tol, atol=tol * scale)
    assert r.success, r.message
    y_ref = REF[f'{name}_y'][:, -1]
    err = np.abs(r.y[:, -1] - y_ref) / (tol * scale + tol * np.abs(y_ref))
    # global error of a locally controlled method: about tol (measured <= 0.7 tol over all
    # cases); the reference's own error (rtol 1e-12) is negligible.  20x is the bound.
    assert err.max() <= 20, err
    steps, lus, newton = budget
    assert r.nsteps <= steps and r.nlu <= lus and r.nnewton <= newton, r


def test_radau_reference_is_consistent():
    # the stored reference is a solution of the stored problem: ROBER conserves mass
    y = REF['rober_y']
    np.testing.assert_allclose(y.sum(axis=0), 1.0, rtol=1e-11)  # Radau rtol 1e-12
