# SPDX-License-Identifier: Apache-2.0
"""Exact algebra of the Hermite-Obreshkov-Pade (HOP) step.

Everything here is a small matrix with rational entries, computed exactly with
:class:`fractions.Fraction` and converted to float once.  Notation follows
US 9,260,147 ("the patent"):

* A step of length ``h`` starts at local time ``s = 0``; polynomials and
  series are stored *scaled*, as coefficients in ``tau = s / h``:
  ``x(s) = sum_k xhat[k] tau**k`` with ``xhat[k] = x[k] h**k``.
* Order ``(p, q)`` and ``g`` integrations (``0 <= g <= p``).  The state
  polynomial has degree ``D = p - g + q``; coefficients ``0..p-g`` are fixed by
  the state and its derivatives at the step start (Eq. 17, or Eq. 5 for
  ``g = p``) and coefficients ``p-g+1..D`` are the ``q`` free parameters.
* End-of-step conditions (Eq. 4 for ``g = 0``, Eq. 6 for ``g > 0``), scaled as
  Eq. 41: ``h**(k-g) E**(k-g)(h) g!/k!`` for ``k = 0..q-1``, where negative
  orders are integrals with zero integration constants.  These are a linear map
  of the scaled residual coefficients ``Ehat[0..N]``: :func:`end_condition_matrix`.

References
----------
.. [1] P. H. Milenkovic, "Dynamic predictor for articulated mechanisms",
       US patent 9,260,147 B2, 2016 (Eqs. 2-6, 16-21, 36, 39-41).
.. [2] E. Hairer, G. Wanner, "Solving Ordinary Differential Equations II",
       2nd ed., Springer, 1996, Sec. IV.3 (Pade approximations to exp).
"""
from fractions import Fraction
from functools import lru_cache
from math import comb, factorial

import numpy as np

__all__ = [
    'pade_coefficients', 'pade_value', 'end_condition_matrix', 'pairing_matrix',
    'pairing_matrix_patent', 'shift_matrix', 'integral_weights', 'error_constant',
]


def _to_float(a):
    return np.array([[float(x) for x in row] for row in a], dtype=float)


@lru_cache(maxsize=None)
def pade_coefficients_exact(p, q):
    """Exact ``(P, Q)`` coefficient tuples of the ``p, q`` Pade approximant of ``e**x``.

    Solves Eq. (20) for ``q_1..q_q`` (exactly, by Gaussian elimination on
    fractions) and then Eq. (21) for ``p_1..p_p``; ``p_0 = q_0 = 1``.
    """
    if p < 0 or q < 0:
        raise ValueError('p and q must be non-negative')

    def inv_fact(m):
        return Fraction(1, factorial(m)) if m >= 0 else Fraction(0)

    # Eq. (20): 0 = 1/(p+k)! + sum_{j=1}^{q} q_j / (p+k-j)!,  k = 1..q
    A = [[inv_fact(p + k - j) for j in range(1, q + 1)] for k in range(1, q + 1)]
    b = [-inv_fact(p + k) for k in range(1, q + 1)]
    qs = _solve_fraction(A, b)
    Q = (Fraction(1),) + tuple(qs)
    # Eq. (21): p_k = 1/k! + sum_{j=1}^{min(k,q)} q_j/(k-j)!
    P = [Fraction(1)]
    for k in range(1, p + 1):
        P.append(inv_fact(k) + sum(Q[j] * inv_fact(k - j) for j in range(1, min(k, q) + 1)))
    return tuple(P), Q


def _solve_fraction(A, b):
    """Solve a small linear system exactly (Gauss-Jordan with pivoting on fractions)."""
    n = len(b)
    M = [list(row) + [rhs] for row, rhs in zip(A, b)]
    for col in range(n):
        piv = next(r for r in range(col, n) if M[r][col] != 0)
        M[col], M[piv] = M[piv], M[col]
        pv = M[col][col]
        M[col] = [x / pv for x in M[col]]
        for r in range(n):
            if r != col and M[r][col] != 0:
                f = M[r][col]
                M[r] = [x - f * y for x, y in zip(M[r], M[col])]
    return [M[r][n] for r in range(n)]


def pade_coefficients(p, q):
    """Float arrays ``(P, Q)``: ``R_{p,q}(x) = sum P[k] x**k / sum Q[k] x**k``."""
    P, Q = pade_coefficients_exact(p, q)
    return np.array([float(x) for x in P]), np.array([float(x) for x in Q])


def pade_value(p, q, z):
    """Evaluate ``R_{p,q}(z)`` (complex ``z`` allowed)."""
    P, Q = pade_coefficients(p, q)
    z = np.asarray(z)
    return np.polyval(P[::-1], z) / np.polyval(Q[::-1], z)


def error_constant(p, q):
    """Error constant ``C`` of ``R_{p,q}``: ``e**x - R(x) = C x**(p+q+1) + ...``.

    ``C = (-1)**q p! q! / ((p+q)! (p+q+1)!)`` ([2]_, Thm. IV.3.4).
    """
    return Fraction((-1) ** q * factorial(p) * factorial(q),
                    factorial(p + q) * factorial(p + q + 1))


def _deriv_factor(m, j):
    """Coefficient of ``tau**(m-j)`` in the ``j``-th derivative of ``tau**m``.

    For ``j < 0`` this is the ``|j|``-fold integral with zero constants:
    ``m! / (m - j)!`` in both cases (zero when ``m < j``).
    """
    if j >= 0:
        if m < j:
            return Fraction(0)
        return Fraction(factorial(m), factorial(m - j))
    return Fraction(factorial(m), factorial(m - j))


@lru_cache(maxsize=None)
def end_condition_matrix_exact(q, g, N):
    """Exact ``L`` with ``cond[k] = sum_m L[k, m] Ehat[m]``, shape ``(q, N+1)``.

    ``cond[k] = h**(k-g) E**(k-g)(h) g!/k!`` (Eq. 41), ``k = 0..q-1``; in the
    scaled coefficients ``Ehat[m] = E[m] h**m`` this is
    ``L[k, m] = m!/(m-k+g)! * g!/k!`` (zero for ``m < k - g``).  For ``g = 0``,
    ``L[k, m] = C(m, k)``.
    """
    L = []
    for k in range(q):
        j = k - g
        L.append([_deriv_factor(m, j) * Fraction(factorial(g), factorial(k))
                  for m in range(N + 1)])
    return tuple(tuple(r) for r in L)


def end_condition_matrix(q, g, N):
    """Float version of :func:`end_condition_matrix_exact`."""
    return _to_float(end_condition_matrix_exact(q, g, N))


@lru_cache(maxsize=None)
def pairing_matrix_exact(p, q, g):
    """Exact pairing map of Sec. 2.3 (Eqs. 36 and 39), shape ``(q, q + 1)``.

    With ``D = p - g + q`` and ``p' = p - g``, the position polynomial's free
    scaled coefficients follow from the velocity's as::

        Yhat[p'+1+i] = h * sum_j M[i, j] * Vhat[p'+j],   i = 0..q-1, j = 0..q

    which is the closed form of ``dY_H/ds = V_H(s) - V[D] kappa d^g/ds^g
    [s**p (s-h)**q]`` with ``kappa = (p+q-g)!/(p+q)!`` (for ``g = 0``:
    ``dY_H/ds - V_H`` is ``V[p+q] s**p (s-h)**q``, which vanishes ``q`` times at
    ``h``; for ``g > 0`` the same holds for the g-th integrals).  Row ``i``
    corresponds to ``k = p'+i`` in Eq. (39):
    ``Y_D[k] = V[k] - gamma_{k,g} C_{q,k-p+g} V[D] (-h)**(D-k)`` and
    ``Y[k+1] = Y_D[k] / (k+1)``.
    """
    pp = p - g
    D = pp + q
    kappa = Fraction(factorial(p + q - g), factorial(p + q))
    # P(tau) = tau**p (tau-1)**q, coefficients; then its g-th derivative.
    P = [Fraction(0)] * (p + q + 1)
    for j in range(q + 1):
        P[p + j] = Fraction(comb(q, j) * (-1) ** (q - j))
    Pg = [P[m + g] * Fraction(factorial(m + g), factorial(m)) for m in range(D + 1)]
    M = [[Fraction(0)] * (q + 1) for _ in range(q)]
    for i in range(q):
        k = pp + i
        M[i][i] += Fraction(1, k + 1)
        M[i][q] -= kappa * Pg[k] / (k + 1)
    return tuple(tuple(r) for r in M)


def pairing_matrix(p, q, g):
    """Float version of :func:`pairing_matrix_exact`."""
    return _to_float(pairing_matrix_exact(p, q, g))


def pairing_matrix_patent(p, q, g):
    """Return the same map written literally from Eq. (39) (Eq. (36) for ``g = 0``).

    Used as an independent cross-check of :func:`pairing_matrix_exact`.
    """
    pp = p - g
    D = pp + q

    def gamma(k):
        if g == 0:
            return Fraction(1)
        num = 1
        den = 1
        for i in range(1, g + 1):
            num *= k + i
            den *= p + q + 1 - i
        return Fraction(num, den)

    M = [[Fraction(0)] * (q + 1) for _ in range(q)]
    for i in range(q):
        k = pp + i
        # Y_D[k] = V[k] - gamma C_{q,k-p+g} V[D] (-h)^{D-k}; scaled: Vhat[D] h^{-D}
        # Yhat[k+1] = h^{k+1} Y_D[k]/(k+1)
        M[i][i] = Fraction(1, k + 1)
        M[i][q] = -gamma(k) * comb(q, k - p + g) * Fraction((-1) ** (D - k), k + 1)
    return _to_float(M)


@lru_cache(maxsize=64)
def _binom_table(K):
    return np.array([[comb(k, j) for k in range(K)] for j in range(K)], dtype=float)


def shift_matrix(K, rho):
    """Matrix ``S`` re-expanding a scaled polynomial about ``tau = 1`` with new scale.

    If ``c`` are coefficients in ``tau`` of a step of length ``h``, then
    ``S @ c`` are the coefficients in ``sigma`` of the same polynomial at
    ``tau = 1 + rho * sigma`` (a step of length ``h' = rho h`` starting at the
    old step end): ``S[j, k] = rho**j C(k, j)``.  Rows ``0..p`` applied to the
    Hermite polynomial give the next step's start data (Eq. 18).
    """
    return (rho ** np.arange(K))[:, None] * _binom_table(K)


@lru_cache(maxsize=64)
def reexpand_matrix(K, a, rho):
    """Return ``S`` with ``S @ c`` the coefficients of ``c(a + rho * sigma)`` in ``sigma``.

    ``S[j, k] = C(k, j) a**(k-j) rho**j``.
    """
    k = np.arange(K)
    powa = np.where(k[None, :] >= k[:, None],
                    float(a) ** np.maximum(k[None, :] - k[:, None], 0), 0.0)
    return (rho ** k)[:, None] * _binom_table(K) * powa


def integral_weights(K):
    """Weights ``w[m] = 1/(m+1)`` so that ``int_0^1 x(tau) dtau = w @ xhat``."""
    return 1.0 / np.arange(1, K + 1)
