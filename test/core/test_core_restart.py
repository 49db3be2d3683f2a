# SPDX-License-Identifier: Apache-2.0
"""HOPSolver.restart: continuing through an input jump equals the closed-form solution."""

import numpy as np
import pytest

from dynamic_predictor.core import HOPSolver, JetSecondOrderModel


@pytest.mark.parametrize('p,q,g', [(2, 3, 0), (2, 3, 2), (1, 2, 1)])
def test_restart_through_a_force_jump_matches_closed_form(p, q, g):
    # y'' + w^2 y = F(t), F = F1 on [0, tb), F2 on [tb, T]: piecewise closed form.
    w, F1, F2, tb, T = 3.0, 1.0, -2.0, 0.37, 1.0
    force = {'value': F1}

    def residual(t, y, v, a):
        return [a[0] + w ** 2 * y[0] - force['value']]

    model = JetSecondOrderModel(residual, 1)
    y0, v0 = 0.2, -0.1
    solver = HOPSolver(model, 0.0, [y0, v0], tb, p=p, q=q, integrals=g, step=0.01,
                       rtol=1e-12, atol=1e-14)
    while solver.status == 'running':
        assert solver.step() is None
    force['value'] = F2
    assert solver.restart(T) is None
    while solver.status == 'running':
        assert solver.step() is None
    assert solver.status == 'finished' and abs(solver.t - T) < 1e-12

    def exact(t, y0, v0, F):
        c = y0 - F / w ** 2
        return (F / w ** 2 + c * np.cos(w * t) + v0 / w * np.sin(w * t),
                -c * w * np.sin(w * t) + v0 * np.cos(w * t))

    yb, vb = exact(tb, y0, v0, F1)
    yT, vT = exact(T - tb, yb, vb, F2)
    # order p + q >= 3 at h = 0.01 with w h = 0.03: errors ~ (w h)^(p+q) ~ 1e-5 .. 1e-8;
    # without the restart (derivatives carried across the jump) g < p would be off by ~1e-3.
    tol = {5: 1e-9, 3: 1e-6}[p + q]
    assert abs(solver.y[0] - yT) < tol and abs(solver.y[1] - vT) < 10 * tol


def test_restart_requires_a_later_bound():
    model = JetSecondOrderModel(lambda t, y, v, a: [a[0] + y[0]], 1)
    solver = HOPSolver(model, 0.0, [1.0, 0.0], 0.1, step=0.05)
    while solver.status == 'running':
        solver.step()
    with pytest.raises(ValueError):
        solver.restart(0.05)
