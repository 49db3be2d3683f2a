# SPDX-License-Identifier: Apache-2.0
"""Exact algebra of the HOP step: Pade coefficients, stability, end conditions, pairing."""
from fractions import Fraction
from math import factorial

import numpy as np
import pytest
from numpy.polynomial import polynomial as npoly

from dynamic_predictor.core import hermite


@pytest.mark.parametrize('p', range(0, 7))
@pytest.mark.parametrize('q', range(1, 7))
def test_pade_matches_closed_form_exactly(p, q):
    # Closed form (Hairer & Wanner II, Thm. IV.3.11) - a formula we did not implement:
    # P_k = (p+q-k)! p! / ((p+q)! k! (p-k)!),  Q_k = (-1)^k (p+q-k)! q! / ((p+q)! k! (q-k)!)
    P, Q = hermite.pade_coefficients_exact(p, q)
    s = p + q
    for k in range(p + 1):
        assert P[k] == Fraction(factorial(s - k) * factorial(p),
                                factorial(s) * factorial(k) * factorial(p - k))
    for k in range(q + 1):
        assert Q[k] == Fraction((-1) ** k * factorial(s - k) * factorial(q),
                                factorial(s) * factorial(k) * factorial(q - k))
    # and Q e^x - P = O(x^{p+q+1}) exactly
    e = [Fraction(1, factorial(k)) for k in range(s + 2)]
    prod = [sum(Q[j] * e[k - j] for j in range(min(k, q) + 1)) for k in range(s + 2)]
    for k in range(s + 1):
        assert prod[k] == (P[k] if k <= p else 0)
    assert prod[s + 1] != 0


@pytest.mark.parametrize('p', [1, 2, 3, 4])
@pytest.mark.parametrize('dq', [0, 1, 2])
def test_a_stability_on_left_half_plane(p, dq):
    q = p + dq
    rng = np.random.default_rng(p * 10 + dq)
    # samples: imaginary axis, random points, and a log-polar grid out to |z| = 1e8
    radii = np.logspace(-3, 8, 60)
    angles = np.linspace(np.pi / 2, 3 * np.pi / 2, 41)
    z = (radii[:, None] * np.exp(1j * angles[None, :])).ravel()
    z = np.concatenate([z, -rng.exponential(10, 500) + 1j * rng.normal(0, 30, 500)])
    R = np.abs(hermite.pade_value(p, q, z))
    # |R| <= 1 up to the rounding of evaluating two polynomials (relative 1e-12)
    assert R.max() <= 1 + 1e-12


@pytest.mark.parametrize('p', [1, 2, 3, 4])
@pytest.mark.parametrize('dq', [1, 2])
def test_l_stability(p, dq):
    q = p + dq
    x = np.array([1e4, 1e6, 1e8])
    R = np.abs(hermite.pade_value(p, q, -x))
    # R(-x) ~ |P_p / Q_q| x^(p-q): decreases by 10^(2 dq) per decade pair; -> 0
    ratio = R[1:] / R[:-1]
    np.testing.assert_allclose(ratio, 10.0 ** (-2 * dq), rtol=0.05)  # asymptotic, 5 % slack
    assert R[-1] < 1e-7


def test_diagonal_pade_is_not_l_stable():
    # q = p: |R(-x)| -> 1, the contrast that makes q >= p+1 necessary for L-stability
    for p in range(1, 5):
        assert abs(hermite.pade_value(p, p, -1e8)) > 0.99


@pytest.mark.parametrize('q', [1, 2, 3, 5])
@pytest.mark.parametrize('g', [0, 1, 2, 3])
def test_end_condition_matrix_against_polynomial_calculus(q, g):
    N = 8
    h = 0.37
    rng = np.random.default_rng(q + 10 * g)
    E = rng.normal(size=N + 1)  # unscaled Taylor coefficients of E(s)
    Ehat = E * h ** np.arange(N + 1)
    L = hermite.end_condition_matrix(q, g, N)
    for k in range(q):
        j = k - g
        poly = npoly.polyint(E, m=-j) if j < 0 else npoly.polyder(E, m=j)  # zero constants
        want = h ** j * npoly.polyval(h, poly) * factorial(g) / factorial(k)
        # one polynomial evaluation of degree <= 11 with O(1) terms: 1e-13
        assert L[k] @ Ehat == pytest.approx(want, rel=1e-13, abs=1e-13)


@pytest.mark.parametrize('p', [1, 2, 3, 4])
@pytest.mark.parametrize('dq', [0, 1, 2])
def test_pairing_matrix_equals_patent_eq39(p, dq):
    q = p + dq
    for g in range(p + 1):
        mine = hermite.pairing_matrix(p, q, g)
        lit = hermite.pairing_matrix_patent(p, q, g)
        # both are exact rationals converted to float once
        np.testing.assert_allclose(mine, lit, rtol=1e-15, atol=1e-15)


def test_pairing_eq36_worked_example():
    # Patent Eq. (35), p = 3, q = 4: Y[4] = (V[3] - V[7] h^4)/4, Y[5] = (V[4] + 4 V[7] h^3)/5,
    # Y[6] = (V[5] - 6 V[7] h^2)/6, Y[7] = (V[6] + 4 V[7] h)/7  (scaled: h^k Y[k])
    M = hermite.pairing_matrix_exact(3, 4, 0)
    want = [[Fraction(1, 4), 0, 0, 0, Fraction(-1, 4)],
            [0, Fraction(1, 5), 0, 0, Fraction(4, 5)],
            [0, 0, Fraction(1, 6), 0, Fraction(-6, 6)],
            [0, 0, 0, Fraction(1, 7), Fraction(4, 7)]]
    assert [list(r) for r in M] == want


@pytest.mark.parametrize('p,q,g', [(1, 2, 0), (2, 3, 0), (2, 3, 1), (2, 3, 2), (3, 4, 3),
                                   (3, 3, 1)])
def test_pairing_satisfies_kinematic_end_conditions(p, q, g):
    # Y from V by the pairing map; then dY/dt - V must satisfy the same end conditions.
    h = 0.8
    pp, D = p - g, p - g + q
    rng = np.random.default_rng(p + q + g)
    V = rng.normal(size=D + 1)
    Y = np.zeros(D + 1)
    Y[0] = 0.3
    Y[1:pp + 1] = h * V[:pp] / np.arange(1, pp + 1)
    Y[pp + 1:] = h * hermite.pairing_matrix(p, q, g) @ V[pp:]
    K = np.zeros(D + 2)
    K[:D] = np.arange(1, D + 1) * Y[1:]
    K[:D + 1] -= h * V
    L = hermite.end_condition_matrix(q, g, D + 1)
    # O(1) coefficients: rounding 1e-14
    np.testing.assert_allclose(L @ K, 0, atol=1e-13)
    # and the kinematic residual vanishes at s = 0 to order p - g (start data consistent)
    np.testing.assert_allclose(K[:pp], 0, atol=1e-15)


def test_shift_matrix_reproduces_polynomial():
    rng = np.random.default_rng(3)
    c = rng.normal(size=6)
    rho = 0.7
    S = hermite.shift_matrix(6, rho)
    sigma = np.linspace(0, 1, 7)
    # evaluating the re-expanded polynomial at sigma equals the original at 1 + rho sigma
    np.testing.assert_allclose(npoly.polyval(sigma, S @ c), npoly.polyval(1 + rho * sigma, c),
                               rtol=1e-13)
