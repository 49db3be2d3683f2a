# SPDX-License-Identifier: Apache-2.0
"""Jets: closed-form Taylor coefficients, an FFT (Cauchy integral) reference, AD vs FD."""
import math

import numpy as np
import pytest

from dynamic_predictor.core import jets
from dynamic_predictor.core.jets import Jet

K = 10  # orders 0..9


def line(a, b, K=K, d=None):
    """Jet of a + b tau."""
    c = np.zeros((K,) + np.shape(a))
    c[0] = a
    c[1] = b
    return Jet(c, d)


def fft_taylor(f, a, b, K=K, r=0.5, M=256):
    """Taylor coefficients of tau -> f(a + b tau) from a Cauchy integral on |tau| = r.

    Independent of the jet recurrences; the trapezoidal rule is spectrally accurate
    (aliasing ~ r**M), leaving round-off ~ 1e-16 * max|f| / r**k.
    """
    theta = 2 * np.pi * np.arange(M) / M
    z = r * np.exp(1j * theta)
    vals = f(a + b * z)
    c = np.fft.fft(vals) / M
    return (c[:K] / r ** np.arange(K)).real


def test_xdot_equals_x_squared_has_all_ones():
    # x' = x**2, x(0) = 1 -> x = 1/(1 - t) = sum t**k: order-recursive solve with jets.
    x = Jet(np.zeros(K))
    x.c[0] = 1.0
    for k in range(K - 1):
        x.c[k + 1] = (x * x).c[k] / (k + 1)
    # coefficients are sums of products of ones divided by small integers: exact in binary
    # floating point up to one rounding per operation, hence 1e-15 relative
    np.testing.assert_allclose(x.c, np.ones(K), rtol=1e-15, atol=0)


@pytest.mark.parametrize('a,b', [(0.3, 1.0), (-1.2, 0.7)])
def test_exp_sin_cos_closed_form(a, b):
    k = np.arange(K)
    fact = np.array([math.factorial(i) for i in k], dtype=float)
    x = line(a, b)
    # exp(a + b t) = e^a sum (b t)^k / k!  -- one rounding per recurrence term: 1e-14
    np.testing.assert_allclose(jets.exp(x).c, np.exp(a) * b ** k / fact, rtol=1e-14)
    # sin(a + b t): k-th coefficient sin(a + k pi/2) b^k / k!
    np.testing.assert_allclose(jets.sin(x).c, np.sin(a + k * np.pi / 2) * b ** k / fact,
                               rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(jets.cos(x).c, np.cos(a + k * np.pi / 2) * b ** k / fact,
                               rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize('name,npf', [
    ('exp', np.exp), ('sin', np.sin), ('cos', np.cos), ('log', np.log), ('tanh', np.tanh),
    ('sqrt', np.sqrt)])
def test_functions_against_cauchy_integral(name, npf):
    a, b = 1.3, 0.8  # radius of convergence of log/sqrt about 1.3 is 1.3/0.8 > r = 0.5
    got = getattr(jets, name)(line(a, b)).c
    ref = fft_taylor(npf, a, b)
    # FFT reference: round-off 1e-16 * max|f| / r**k with r = 0.5 -> <= 1e-13 at k = 9
    tol = 2e-13 * 2.0 ** np.arange(K)
    assert np.all(np.abs(got - ref) <= tol), np.abs(got - ref) / tol


def test_arithmetic_against_cauchy_integral():
    a, b = 0.7, 0.9

    def f(x):
        return (x ** 3 - 2.0 / (1.5 + x) + x * jets.exp(-x) + 3.0) / (2.0 + x ** 2) + x ** -2
    got = f(line(a, b)).c
    ref = fft_taylor(f, a, b, r=0.3)
    # r = 0.3 (poles of 1/x^2 at distance 0.78): round-off ~1e-16 max|f| / 0.3**k
    tol = 1e-13 * (1 / 0.3) ** np.arange(K)
    assert np.all(np.abs(got - ref) <= tol), np.abs(got - ref) / tol


def test_same_code_runs_on_floats():
    def f(t, y):
        return [jets.sin(t) * y[0] ** 2 - jets.sqrt(y[1]), jets.tanh(y[0]) / y[1]]
    y = np.array([0.4, 2.0])
    val = f(0.3, y)
    ref = [np.sin(0.3) * 0.16 - np.sqrt(2.0), np.tanh(0.4) / 2.0]
    np.testing.assert_allclose(val, ref, rtol=1e-15)
    # order-0 coefficient of the jet evaluation equals the float evaluation
    yj = Jet(np.vstack([y, np.ones((K - 1, 2))]))
    tj = line(0.3, 1.0)
    out = jets.stack(f(tj, yj))
    np.testing.assert_allclose(out.c[0], ref, rtol=1e-15)


def test_sensitivities_against_finite_differences():
    rng = np.random.default_rng(0)
    n = 3
    base = rng.uniform(0.5, 1.5, size=(K, n)) / (1 + np.arange(K))[:, None]

    def f(y):
        return jets.stack([y[0] * jets.sin(y[1]) + jets.exp(-y[2]) * y[0] ** 2,
                           jets.log(y[0] + 2.0) / (1.0 + y[2] ** 2),
                           jets.tanh(y[1] * y[2]) - jets.sqrt(y[0] + y[1]) + jets.cos(y[2])])
    # directions: each component of each coefficient 0..2 (nd = 9)
    dirs = [(k, j) for k in range(3) for j in range(n)]
    d = np.zeros((K, len(dirs), n))
    for i, (k, j) in enumerate(dirs):
        d[k, i, j] = 1.0
    out = f(Jet(base.copy(), d))
    eps = 1e-6
    for i, (k, j) in enumerate(dirs):
        yp = base.copy()
        ym = base.copy()
        yp[k, j] += eps
        ym[k, j] -= eps
        fd = (f(Jet(yp)).c - f(Jet(ym)).c) / (2 * eps)
        # central difference: truncation eps^2 |f'''| ~ 1e-12, round-off 1e-16/eps ~ 1e-10
        np.testing.assert_allclose(out.d[:, i, :], fd, rtol=0, atol=1e-8)


def test_matmul_and_indexing():
    A = np.array([[1.0, 2.0], [-3.0, 0.5]])
    y = Jet(np.arange(2 * K, dtype=float).reshape(K, 2))
    np.testing.assert_array_equal((A @ y).c, y.c @ A.T)
    np.testing.assert_array_equal(y[1].c, y.c[:, 1])
    # subtraction, reflected ops and integer power
    z = 2.0 - y[0] * 3.0 + y[1] ** 2
    np.testing.assert_allclose(z.c, 2.0 * np.eye(K)[0] - 3 * y.c[:, 0]
                               + np.convolve(y.c[:, 1], y.c[:, 1])[:K])
