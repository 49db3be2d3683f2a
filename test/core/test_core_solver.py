# SPDX-License-Identifier: Apache-2.0
"""Solver contract: step(), status, counters, failure reporting, Newton modes, dense output."""
import numpy as np
import pytest

from dynamic_predictor.core import HOPSolver, JetFirstOrderModel, ResidualModel, solve_ivp
from dynamic_predictor.core.jets import Jet


def decay(t, y):
    return [-2.0 * y[0] + y[1], -1e4 * (y[1] - np.cos(1.0) * y[0])]


def test_step_contract_and_counters():
    model = JetFirstOrderModel(decay, 2)
    s = HOPSolver(model, 0.0, [1.0, 0.0], 1.0, p=2, q=3, integrals=2, step=0.25)
    assert s.status == 'running'
    counts = []
    while s.status == 'running':
        assert s.step() is None
        counts.append((s.nsteps, s.nfev, s.nlu, s.nnewton))
    assert s.status == 'finished' and s.t == 1.0
    assert [c[0] for c in counts] == [1, 2, 3, 4]
    assert all(b[1] > a[1] for a, b in zip(counts, counts[1:]))  # residual evaluations grow
    with pytest.raises(RuntimeError):
        s.step()


def test_fixed_step_reuses_factorisation():
    # simplified Newton on a linear problem: one LU for the whole fixed-step run
    r = solve_ivp(lambda t, y: [-3.0 * y[0] + y[1], -1e3 * y[1]], (0, 1), [1.0, 1.0], p=2,
                  q=3, integrals=2, step=0.01, rtol=1e-10, atol=1e-12)
    assert r.success and r.nsteps == 100
    assert r.nlu <= 2, r  # first step, maybe the last (shorter) one
    assert r.njev == r.nlu


def test_full_and_simplified_newton_agree():
    kw = dict(p=2, q=3, integrals=1, step=0.05, rtol=1e-12, atol=1e-14)
    a = solve_ivp(decay, (0, 1), [1.0, 0.0], newton='full', **kw)
    b = solve_ivp(decay, (0, 1), [1.0, 0.0], newton='simplified', **kw)
    # both converge to the same root; tolerance = Newton tolerance (1e-12 relative)
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-11)
    assert a.nlu > b.nlu  # exact Newton re-factors at every iterate


class NanAfter(ResidualModel):
    """Residual model that returns NaN once the step starts after t_bad."""

    kind = 'first'
    n = 1

    def __init__(self, t_bad):
        self.t_bad = t_bad
        self.inner = JetFirstOrderModel(lambda t, y: [-y[0]], 1)

    def evaluate(self, t0, h, args, jac):
        out, gens = self.inner.evaluate(t0, h, args, jac)
        if t0 >= self.t_bad:
            out = out * np.nan
        return out, gens


@pytest.mark.parametrize('step', [0.1, None])
def test_failed_newton_is_reported_not_returned(step):
    r = solve_ivp(NanAfter(0.45), (0, 1), [1.0], p=2, q=3, integrals=2, step=step)
    assert not r.success and r.status == -1
    assert 'Newton' in r.message or 'step size' in r.message
    # no state from the failed solve: the run stops at the start of the first step that
    # begins after t_bad (fixed steps: t = 0.5); everything returned is finite
    assert r.t[-1] < 1.0 and np.all(np.isfinite(r.y))
    if step is not None:
        assert r.t[-1] == pytest.approx(0.5, abs=1e-12)
    assert r.nfailed >= 1


def test_second_order_solve_ivp_matches_first_order_reduction():
    # pendulum: E = a + sin(y); first-order reduction [v, -sin(y)]
    from dynamic_predictor.core import sin
    r2 = solve_ivp(lambda t, y, v, a: [a[0] + sin(y[0])], (0, 3), [1.0, 0.0], p=2, q=3,
                   integrals=2, form='second', rtol=1e-10, atol=1e-12)
    r1 = solve_ivp(lambda t, y: [y[1], -sin(y[0])], (0, 3), [1.0, 0.0], p=2, q=3,
                   integrals=2, rtol=1e-10, atol=1e-12)
    from scipy.integrate import solve_ivp as sp_ivp
    ref = sp_ivp(lambda t, y: [y[1], -np.sin(y[0])], (0, 3), [1.0, 0.0], method='DOP853',
                 rtol=1e-13, atol=1e-14)
    assert r1.success and r2.success
    # adaptive with rtol 1e-10: global error a few 1e-10 (measured 3e-10); bound 1e-8
    np.testing.assert_allclose(r2.y[:, -1], ref.y[:, -1], atol=1e-8)
    np.testing.assert_allclose(r1.y[:, -1], ref.y[:, -1], atol=1e-8)
    # dense output: shape (2n, len(t)) and passes through the step values
    tt = np.linspace(0, 3, 7)
    assert r2.sol(tt).shape == (2, 7)
    np.testing.assert_allclose(r2.sol(r2.t[-1]), r2.y[:, -1], atol=1e-13)


def test_jet_model_generators_shape():
    model = JetFirstOrderModel(decay, 2)
    out, gens = model.evaluate(0.0, 0.1, (np.ones((4, 2)),), True)
    assert out.shape == (4, 2) and len(gens) == 1 and gens[0].shape == (4, 2, 2)
    # d out_0 / d y_1 = 1 at order 0, zero at higher orders (linear, constant coefficient)
    np.testing.assert_allclose(gens[0][:, 0, 1], [1.0, 0, 0, 0])
    assert isinstance(model.fun(Jet(np.zeros(3)), Jet(np.ones((3, 2))))[0], Jet)
