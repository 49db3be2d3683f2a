# SPDX-License-Identifier: Apache-2.0
"""Newton-Raphson on a generic residual callback (Eq. 42 of US 9,260,147).

Solves ``Phi(x) = 0`` by ``J dx + Phi = 0`` with an LU factorisation (LAPACK
``getrf``/``getrs`` through :func:`scipy.linalg.lu_factor` / ``lu_solve``).
Two modes:

* ``full=True``: exact Newton, the Jacobian is re-evaluated and re-factored at
  every iterate.
* ``full=False`` (simplified Newton): one factorisation, supplied by the caller
  or computed at ``x0``, is reused for all iterations; the convergence rate
  ``theta_k = |dx_k| / |dx_{k-1}|`` is monitored and the iteration is abandoned
  as soon as it diverges (``theta >= 1``) or cannot reach the tolerance within
  the iteration limit, as in [1]_ (Sec. IV.8, Eq. 8.10-8.11) and SciPy's Radau.

References
----------
.. [1] E. Hairer, G. Wanner, "Solving Ordinary Differential Equations II",
       2nd ed., Springer, 1996.
"""
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lu_factor, lu_solve

__all__ = ['NEWTON_MAXITER', 'NEWTON_MAX_RATE', 'NEWTON_FIRST_UPDATE_FACTOR', 'NewtonResult',
           'newton_solve', 'rms_norm', 'EPS']

EPS = np.finfo(float).eps
NEWTON_MAXITER = 7  # maximum number of Newton iterations per solve
NEWTON_MAX_RATE = 0.9  # a contraction rate above this is treated as divergence
NEWTON_FIRST_UPDATE_FACTOR = 1e-3  # converged at once when the first update is below this x tol


def rms_norm(x):
    """Root-mean-square norm."""
    x = np.asarray(x)
    return float(np.linalg.norm(x) / max(x.size, 1) ** 0.5)


@dataclass
class NewtonResult:
    """Outcome of :func:`newton_solve` (work counters included)."""

    converged: bool
    x: np.ndarray
    n_iter: int
    rate: float
    lu: object
    n_res: int
    n_jac: int
    n_lu: int
    message: str


def newton_solve(residual, x0, scale, tol, lu=None, full=False, max_iter=NEWTON_MAXITER,
                 rel_scale=0.0):
    """Solve ``residual(x) = 0`` by (simplified) Newton iteration.

    Parameters
    ----------
    residual : callable
        ``residual(x, jac)`` returns ``(phi, J)``: the residual vector and, if
        ``jac`` is true, its exact Jacobian (else ``None``).
    x0 : ndarray, shape (m,)
        Initial guess.
    scale : ndarray, shape (m,)
        Positive scale; convergence is measured by the RMS norm of ``dx/scale``.
    tol : float
        Tolerance on the (estimated) scaled distance to the solution.
    lu : tuple, optional
        A factorisation from :func:`scipy.linalg.lu_factor` to reuse
        (simplified mode only).  If ``None`` the Jacobian at ``x0`` is used.
    full : bool
        Exact Newton (re-factor at every iterate) instead of simplified.
    max_iter : int
        Iteration limit.
    rel_scale : float
        The scale used is ``scale + rel_scale * |x|`` (for unknowns whose
        magnitude is not known in advance, e.g. polynomial coefficients).

    Returns
    -------
    NewtonResult
    """
    x = np.array(x0, dtype=float)
    n_res = n_jac = n_lu = 0
    dx_norm_old = None
    rate = None
    converged = False
    message = 'iteration limit reached'
    k = 0
    for k in range(max_iter):
        want_jac = full or lu is None
        phi, J = residual(x, want_jac)
        n_res += 1
        if want_jac:
            n_jac += 1
        if not np.all(np.isfinite(phi)):
            message = 'non-finite residual'
            break
        if want_jac:
            if not np.all(np.isfinite(J)):
                message = 'non-finite Jacobian'
                break
            lu = lu_factor(J, check_finite=False)
            n_lu += 1
        dx = -lu_solve(lu, phi, check_finite=False)
        if not np.all(np.isfinite(dx)):
            message = 'singular Newton matrix'
            break
        x += dx
        dx_norm = rms_norm(dx / (scale + rel_scale * np.abs(x)))
        if dx_norm == 0.0:
            converged = True
            break
        if dx_norm_old is not None:
            rate = dx_norm / dx_norm_old
        if not full and rate is not None and (
                rate >= NEWTON_MAX_RATE
                or rate ** (max_iter - k) / (1 - rate) * dx_norm > tol):
            message = f'slow or divergent convergence (rate {rate:.3g})'
            break
        if rate is not None and rate < 1 and rate / (1 - rate) * dx_norm < tol:
            converged = True
            break
        if rate is None and dx_norm < tol * NEWTON_FIRST_UPDATE_FACTOR:
            # first correction already negligible (e.g. linear problem with exact LU)
            converged = True
            break
        dx_norm_old = dx_norm
    if converged:
        message = 'converged'
    return NewtonResult(converged, x, k + 1, np.nan if rate is None else rate, lu,
                        n_res, n_jac, n_lu, message)
