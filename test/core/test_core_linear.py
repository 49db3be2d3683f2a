# SPDX-License-Identifier: Apache-2.0
"""One HOP step on y' = lambda y returns R_{p,q}(lambda h) y0 (patent Eqs. 10, 14, 24)."""
import numpy as np
import pytest

from dynamic_predictor.core import HOPSolver, JetFirstOrderModel, pade_value

EPS = np.finfo(float).eps
REAL = [-1e6, -1e3, -1.0, -1e-3]
IMAG = [1e-3j, 1j, 10j, -0.5 + 3j]


def one_step(A, y0, p, q, g):
    model = JetFirstOrderModel(lambda t, y: A @ y, len(y0))
    s = HOPSolver(model, 0.0, y0, 1.0, p=p, q=q, integrals=g, step=1.0, rtol=1e-13,
                  atol=1e-14)
    s.step()
    assert s.status == 'finished', s.message
    return s.y, s.segments[-1].coeffs


def real_form(lam):
    """2x2 real matrix with eigenvalues lam, conj(lam); y = [Re, Im] of the complex mode."""
    a, b = lam.real, lam.imag
    return np.array([[a, -b], [b, a]])


@pytest.mark.parametrize('p', [1, 2, 3, 4])
@pytest.mark.parametrize('dq', [0, 1, 2])
@pytest.mark.parametrize('g_is_p', [False, True])
def test_one_step_is_pade(p, dq, g_is_p):
    q = p + dq
    g = p if g_is_p else 0
    for lam in REAL + IMAG:
        lam = complex(lam)
        if lam.imag == 0:
            A = np.array([[lam.real]])
            y0 = np.array([1.0])
            R = pade_value(p, q, lam.real)
            want = np.array([R])
        else:
            A = real_form(lam)
            y0 = np.array([1.0, 0.0])
            R = pade_value(p, q, lam)
            want = np.array([R.real, R.imag])
        y, coeffs = one_step(A, y0, p, q, g)
        err = np.max(np.abs(y - want))
        # 1e-12 relative to R; plus the rounding of summing the Hermite polynomial's
        # coefficients into Y(h): 64 eps times the largest coefficient (for g = p these
        # are O(|y0|); for g = 0 they grow like (lambda h)^p / p! - the precision loss of
        # the multi-derivative method that the patent describes and g = p avoids).
        floor = 64 * EPS * np.abs(coeffs).max()
        assert err <= 1e-12 * abs(R) + floor, (lam, err, abs(R), floor)
        if g_is_p:
            # multi-integral: coefficients stay O(|y0|) for every lambda h - binomial-size
            # in p + q (measured <= 1050 for p + q = 10) - while g = 0 reaches
            # (1e6)^4 / 4! ~ 4e22 here
            assert np.abs(coeffs).max() <= 10 * 2.0 ** (p + q)


@pytest.mark.parametrize('p,q', [(1, 2), (2, 3), (3, 4), (2, 2)])
def test_linear_system_several_eigenvalues(p, q):
    rng = np.random.default_rng(p + q)
    lam = np.array([-1.0, -100.0, -1e4, -0.1 + 2j, -0.1 - 2j, -3e5])
    V = rng.normal(size=(6, 6)) + 0j
    V[:, 4] = V[:, 3].conj()  # conjugate pair -> real A
    A = (V @ np.diag(lam) @ np.linalg.inv(V)).real
    y0 = rng.normal(size=6)
    h = 0.05
    want = (V @ np.diag(pade_value(p, q, lam * h)) @ np.linalg.solve(V, y0)).real
    model = JetFirstOrderModel(lambda t, y: A @ y, 6)
    s = HOPSolver(model, 0.0, y0, h, p=p, q=q, integrals=p, step=h, rtol=1e-13, atol=1e-14)
    s.step()
    assert s.status == 'finished'
    # 1e-12 relative, amplified by the eigenvector condition number (rounding in A itself)
    tol = 1e-12 * np.linalg.cond(V) * np.abs(y0).max()
    np.testing.assert_allclose(s.y, want, rtol=0, atol=tol)
