# SPDX-License-Identifier: Apache-2.0
"""Second-order form and the integral-derivative pairing (patent Sec. 2.3) on a stiff chain."""
import numpy as np
import pytest
from scipy.linalg import expm

from dynamic_predictor.core import HOPSolver, JetFirstOrderModel, JetSecondOrderModel, solve_ivp

N_MASS = 4
MASS = np.array([1.0, 2.0, 1.5, 1.0])
SPRING = np.array([10.0, 1e6, 20.0, 1e5])  # to the left neighbour (first to ground)
DAMPER = np.array([0.1, 1e6, 0.2, 1e5])


def chain(k):
    K = np.zeros((N_MASS, N_MASS))
    for i in range(N_MASS):
        K[i, i] += k[i]
        if i > 0:
            K[i - 1, i - 1] += k[i]
            K[i, i - 1] -= k[i]
            K[i - 1, i] -= k[i]
    return K


M, K, C = np.diag(MASS), chain(SPRING), chain(DAMPER)
A = np.block([[np.zeros((N_MASS, N_MASS)), np.eye(N_MASS)],
              [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
Y0 = np.array([0.1, 0.0, -0.05, 0.02, 0.0, 0.5, 0.0, 0.0])
T = 2.0


def residual(t, y, v, a):
    return M @ a + C @ v + K @ y


def test_chain_is_stiff():
    lam = np.abs(np.linalg.eigvals(A))
    assert lam.max() / lam.min() >= 1e6


@pytest.mark.parametrize('g', [1, 2])
def test_pairing_same_answer_half_unknowns(g):
    exact = expm(A * T) @ Y0
    res = {}
    for pairing in (True, False):
        r = solve_ivp(residual, (0, T), Y0, p=2, q=3, integrals=g, step=0.025, form='second',
                      pairing=pairing, rtol=1e-13, atol=1e-15)
        assert r.success, r.message
        res[pairing] = r
        # order-5 method, h = 0.025 on the slow modes: measured 3.5e-8 (g = 1) and 2e-9
        # (g = 2); the bounds leave a 3-5x margin
        assert np.abs(r.y[:, -1] - exact).max() < (1e-7 if g == 1 else 1e-8)
    # Same discrete solution: the paired solution satisfies the unpaired equations exactly
    # (kinematic residual ~1e-13).  The two Newton solves agree up to rounding amplified by
    # the condition number of the (larger) unpaired Newton matrix, measured here.
    conds = {}
    for pairing, r in res.items():
        s = r.solver
        start, guess = s._start_and_guess(0.025)
        _, J = s._system(0.0, 0.025, *start)(guess, True)
        conds[pairing] = np.linalg.cond(J)
        assert J.shape == ((3 if pairing else 6) * N_MASS,) * 2  # Newton unknowns
    tol = 4 * conds[False] * np.finfo(float).eps * np.abs(Y0).max()
    np.testing.assert_allclose(res[True].y, res[False].y, rtol=0, atol=tol)
    # pairing halves the unknowns and (measured) conditions the Newton matrix ~100x better
    assert conds[True] * 10 < conds[False]
    s_pair = res[True].solver.method
    s_free = res[False].solver.method
    assert s_free.n_unknowns_per_dof == 2 * s_pair.n_unknowns_per_dof == 2 * 3


def test_pairing_converges_at_order_p_plus_q():
    exact = expm(A * T) @ Y0
    errs = []
    hs = [0.1, 0.05, 0.025]
    for h in hs:
        r = solve_ivp(residual, (0, T), Y0, p=2, q=3, integrals=2, step=h, form='second',
                      rtol=1e-13, atol=1e-15)
        errs.append(np.abs(r.y[:, -1] - exact).max())
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert abs(slope - 5) <= 0.3, (slope, errs)  # order p + q, +-0.3 as above


@pytest.mark.parametrize('g', [0, 2])
def test_unpaired_second_order_equals_first_order_hop(g):
    # Without pairing, the second-order step solves the first-order HOP equations of the
    # implicit system [y' - v, M a + C v + K y]; for constant M these are M^-1-equivalent to
    # the explicit first-order system y' = A y.  Moderately stiff chain so g = 0 keeps
    # full precision.
    Km = chain(np.array([10.0, 1e3, 20.0, 1e2]))
    Cm = chain(np.array([0.1, 10.0, 0.2, 1.0]))
    Am = np.block([[np.zeros((N_MASS, N_MASS)), np.eye(N_MASS)],
                   [-np.linalg.solve(M, Km), -np.linalg.solve(M, Cm)]])
    r2 = solve_ivp(lambda t, y, v, a: M @ a + Cm @ v + Km @ y, (0, 0.5), Y0, p=2, q=3,
                   integrals=g, step=0.01, form='second', pairing=False, rtol=1e-13, atol=1e-15)
    r1 = solve_ivp(lambda t, y: Am @ y, (0, 0.5), Y0, p=2, q=3, integrals=g, step=0.01,
                   rtol=1e-13, atol=1e-15)
    # identical equations up to the Newton tolerance (1e-13 relative)
    np.testing.assert_allclose(r2.y, r1.y, rtol=0, atol=1e-11)


def test_inverse_procedure_start_derivatives():
    # the state's Taylor coefficients at t0 that zero the residual coefficients are the
    # exact ones: y^(k)(0) = (A^k y0) (closed form of the linear system)
    model = JetSecondOrderModel(residual, N_MASS)
    h = 0.01
    s = HOPSolver(model, 0.0, Y0, 1.0, p=4, q=5, integrals=0, step=h)
    Yf, Vf = s._start.rescaled(h)
    from math import factorial
    for k in range(5):
        d = np.linalg.matrix_power(A, k) @ Y0 * h ** k / factorial(k)
        # scaled coefficients up to ~(1.5e6 h)^k / k!; 1e-12 relative to the largest
        np.testing.assert_allclose(Yf[k], d[:N_MASS], rtol=1e-12, atol=1e-12 * np.abs(d).max())
        np.testing.assert_allclose(Vf[k], d[N_MASS:], rtol=1e-12, atol=1e-12 * np.abs(d).max())
    # first-order form: order-recursive Taylor coefficients
    s1 = HOPSolver(JetFirstOrderModel(lambda t, y: A @ y, 8), 0.0, Y0, 1.0, p=3, q=4,
                   step=h)
    Y1, _ = s1._start.rescaled(h)
    for k in range(4):
        d = np.linalg.matrix_power(A, k) @ Y0 * h ** k / factorial(k)
        np.testing.assert_allclose(Y1[k], d, rtol=1e-12, atol=1e-12 * np.abs(d).max())


@pytest.mark.parametrize('kind,pairing,g', [('first', True, 0), ('first', True, 2),
                                            ('second', True, 0), ('second', True, 2),
                                            ('second', False, 0), ('second', False, 1)])
def test_newton_jacobian_is_exact(kind, pairing, g):
    # nonlinear residuals; compare the assembled Newton matrix with central differences
    def f1(t, y):
        return [y[1] * y[0] - np.sin(1.0) * t, -y[0] ** 3 + y[1]]

    def f2(t, y, v, a):
        return [(2 + y[0] ** 2) * a[0] + v[0] * v[1] + y[1], a[1] + y[0] * y[1] - t * v[0]]
    if kind == 'first':
        model = JetFirstOrderModel(f1, 2)
        y0 = [0.7, -0.3]
    else:
        model = JetSecondOrderModel(f2, 2)
        y0 = [0.7, -0.3, 0.2, 0.4]
    s = HOPSolver(model, 0.1, y0, 1.0, p=2, q=3, integrals=g, step=0.2, pairing=pairing)
    start, guess = s._start_and_guess(0.2)
    fun = s._system(0.1, 0.2, *start)
    x = guess + np.random.default_rng(1).normal(scale=0.1, size=guess.size)
    _, J = fun(x, True)
    Jfd = np.zeros_like(J)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = 1e-6
        Jfd[:, i] = (fun(x + e, False)[0] - fun(x - e, False)[0]) / 2e-6
    # central differences: error ~ 1e-12 * |f'''| + 1e-16 / 1e-6 * |f| -> 1e-8 absolute
    np.testing.assert_allclose(J, Jfd, rtol=0, atol=1e-7 * max(1.0, np.abs(J).max()))
