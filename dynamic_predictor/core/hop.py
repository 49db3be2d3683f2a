# SPDX-License-Identifier: Apache-2.0
"""The Hermite-Obreshkov-Pade (HOP) step and solver of US 9,260,147.

Method (patent Eqs. 2-6, 16-18, 36-41)
--------------------------------------
On a step ``[t0, t0 + h]`` the state is a polynomial in ``tau = (t - t0)/h`` of
degree ``D = p - g + q`` (``g`` = number of integrations, ``0 <= g <= p``).
Coefficients ``0..p-g`` are the state and its derivatives at ``t0``; the ``q``
coefficients ``p-g+1..D`` are free.  The residual ``E(t) = dY_H/dt - F(t, Y_H)``
is expanded by the residual model in a Taylor series at ``t0`` to order
``N`` (default ``p + q + 1``; with ``N = p + q`` the neglected coefficient
``E[p+q+1]`` adds a large higher-order error term, measured in the tests), and
the free parameters are adjusted by Newton's method
(:func:`dynamic_predictor.core.newton.newton_solve`) so that the ``q`` scaled end quantities
of Eq. 41 vanish: ``E, E', ..., E^(q-1)`` at ``t0 + h``
for ``g = 0`` (multi-derivative, Eq. 4) or ``E^(-g), ..., E^(q-1-g)`` with zero
integration constants for ``g > 0`` (multi-integral, Eq. 6).  The Jacobian is
exact: it is assembled from the residual model's generator series (see
:mod:`dynamic_predictor.core.models`).

Second-order systems ``E(t, y, v, a) = 0``, ``dy/dt = v`` use two polynomials
``Y_H`` and ``V_H``.  With the integral-derivative pairing (Sec. 2.3) the free
coefficients of ``Y_H`` are the closed-form linear function of those of
``V_H`` given by Eqs. 36/39 (:func:`~dynamic_predictor.core.hermite.pairing_matrix`),
so Newton varies ``q n`` unknowns.  Without pairing both are free and the
kinematic residual ``dY_H/dt - V_H`` obeys the same end conditions
(``2 q n`` unknowns); both give the same solution.

Start data: at the first step by the inverse procedure of Sec. 3 (solve for the
state's Taylor coefficients at ``t0`` so that the residual coefficients vanish,
order by order); afterwards from the Hermite polynomial at the previous step
end (Eq. 18, :func:`~dynamic_predictor.core.hermite.shift_matrix`).

Error control (not in the patent): step doubling / Richardson extrapolation,
[1]_ Sec. II.4: each step of size ``h`` is also taken as two steps of
``h/2``; ``err = (y_{2 x h/2} - y_h) / (2**P - 1)`` with ``P = p + q`` estimates
the error of the accepted two-half-step result.  The step-size update follows
SciPy's ``common.py``/``radau.py`` (safety factor, factor bounds).  It needs no
problem-specific filtering and is valid for every ``g``, at the price of three
Newton solves per accepted step of size ``h``.  ``step=h`` gives fixed steps
with a single solve per step and no estimate.

References
----------
.. [1] E. Hairer, S. P. Norsett, G. Wanner, "Solving Ordinary Differential
       Equations I", 2nd ed., Springer, 1993.
.. [2] P. H. Milenkovic, US patent 9,260,147 B2, 2016.
"""
import functools

import numpy as np
from scipy.linalg import lu_factor, lu_solve

from . import hermite
from .newton import EPS, NEWTON_MAXITER, newton_solve, rms_norm

__all__ = ['HOPMethod', 'HOPSolver', 'HermiteSegment', 'StepFailure']

SAFETY = 0.9  # safety factor of the step-size controller
MIN_FACTOR = 0.2  # minimum step-size decrease after a rejected step
MAX_FACTOR = 5.0  # maximum step-size increase after an accepted step
NEWTON_FAIL_FACTOR = 0.5  # step-size reduction after a failed Newton solve
RECOMPUTE_RATE = 1e-3  # re-evaluate the Jacobian when convergence was slower
ADAPTIVE_REUSE_LU = False  # adaptive default: fresh Jacobian per solve (measured: 20 % fewer
#   Newton iterations, 30 % more LUs, slightly less CPU with jets than reusing across solves)
INITIAL_INVERSE_MAXITER = 20  # Newton iterations for E(t0, y0, v0, a0) = 0
STAGNATION_RATE = 0.5  # start procedure: an update not halving the last one is round-off
FULL_NEWTON_ITER_FACTOR = 2  # last attempt of a solve: exact Newton with this x NEWTON_MAXITER
LU_CACHE_KEEP_FACTORS = (1.0, 0.5, 2.0)  # factorisations kept for steps of these multiples of h
LU_KEY_DIGITS = 12  # factorisations are cached by h rounded to this many significant digits:
#   a step landing on a breakpoint, h = t_bound - t, differs from the fixed step by rounding
FIXED_LAST_STEP_TOL = 1e-9  # fixed steps: a remainder within this x h of h is the last step
FIXED_STEP_MAX_SPLITS = 4  # a fixed step whose Newton solve fails is retried as 2, 4, ... 2**4
#   equal sub-steps (the output grid keeps the fixed step; the sub-steps are dense output)
T_BOUND_TOL = 1e-12  # finished when within this x max(1, |t_bound|) of t_bound
FINISHED_MESSAGE = 'The solver successfully reached the end of the integration interval.'


@functools.lru_cache(maxsize=64)
def _method(p, q, g, kind, pairing, N):
    """Shared :class:`HOPMethod` per configuration (its algebra is read-only after set-up)."""
    return HOPMethod(p, q, g, kind, pairing, N)


def lu_key(h):
    """Key of the factorisation cache for step size ``h`` (``LU_KEY_DIGITS`` digits)."""
    return float(f'{h:.{LU_KEY_DIGITS}g}')


def newton_tolerance(rtol):
    """Newton's convergence tolerance for relative tolerance(s) ``rtol`` (as in SciPy's Radau)."""
    r = float(np.min(np.maximum(np.asarray(rtol, dtype=float), 100 * EPS)))
    return max(10 * EPS / r, min(0.03, r ** 0.5))


class StepFailure(Exception):
    """Raised internally when a Newton solve fails."""


class HOPMethod:
    """Precomputed algebra for one HOP configuration.

    Parameters
    ----------
    p, q : int
        Order of the Pade approximant (``p >= 0``, ``q >= 1``).
    g : int
        Number of integrations, ``0 <= g <= p``.
    kind : {'first', 'second'}
        First-order ``dY/dt = F`` or implicit second-order form.
    pairing : bool
        Integral-derivative pairing (second-order only).
    N : int, optional
        Truncation order of the residual series (default ``p + q + 1``).
    """

    def __init__(self, p, q, g=0, kind='first', pairing=True, N=None):
        if not (p >= 0 and q >= 1 and 0 <= g <= p):
            raise ValueError('need p >= 0, q >= 1 and 0 <= g <= p')
        self.p, self.q, self.g = p, q, g
        self.kind = kind
        self.pairing = bool(pairing) and kind == 'second'
        self.pp = p - g
        self.D = self.pp + q
        self.N = p + q + 1 if N is None else int(N)
        if self.N < self.D:
            raise ValueError('truncation order N must be >= p - g + q')
        self.K = self.N + 1
        K, q, pp = self.K, self.q, self.pp
        self.L = hermite.end_condition_matrix(q, g, self.N)  # (q, K)
        self.free = np.arange(pp + 1, self.D + 1)  # free coefficient indices
        # C[r, k, f] = L[k, free[f] + r]: Toeplitz contraction for generator r
        C = np.zeros((K, q, q))
        for r in range(K):
            for f, col in enumerate(self.free):
                if col + r < K:
                    C[r, :, f] = self.L[:, col + r]
        self.C_sel = C
        # derivative operator R[m] = (m+1) x[m+1]: d cond[k] / d x[free f]
        self.LD = self.L[:, self.free - 1] * self.free[None, :]  # (q, q)
        self.L_free = self.L[:, self.free]  # (q, q)
        if self.pairing:
            self.M = hermite.pairing_matrix(p, q, g)  # (q, q+1)
            # Yhat[free] = h * M @ Vhat[pp:D+1]; dY/dVfree = h * M[:, 1:]
            Ty = np.zeros((K, q))
            Ty[self.free] = self.M[:, 1:]
            self.C_y_pair = np.einsum('rkl,lf->rkf', self._toeplitz_L(), Ty)
        if kind == 'second':
            # Ahat[m] = (m+1) Vhat[m+1] / h: dA[m]/dV[free f] = free_f / h at m = free_f - 1
            Ta = np.zeros((K, q))
            Ta[self.free - 1, np.arange(q)] = self.free
            self.C_a = np.einsum('rkl,lf->rkf', self._toeplitz_L(), Ta)
        self.order = p + q

    def _toeplitz_L(self):
        """``TL[r, k, l] = L[k, l + r]`` (zero beyond ``N``)."""
        K = self.K
        TL = np.zeros((K, self.q, K))
        for r in range(K):
            TL[r, :, :K - r] = self.L[:, r:]
        return TL

    @property
    def n_unknowns_per_dof(self):
        """Newton unknowns per state component pair (``q`` or ``2q``)."""
        return 2 * self.q if (self.kind == 'second' and not self.pairing) else self.q


def _contract(C, G):
    """``J4[k, i, f, j] = sum_r C[r, k, f] G[r, i, j]``."""
    return np.einsum('rkf,rij->kifj', C, G)


class HermiteSegment:
    """Dense output of one step: the Hermite polynomial(s) on ``[t0, t0 + h]``."""

    def __init__(self, t0, h, coeffs):
        self.t0 = t0
        self.h = h
        self.coeffs = coeffs  # (D+1, m) scaled coefficients in tau

    def __call__(self, t):
        """Evaluate at ``t`` (scalar or array); returns shape ``(m,)`` or ``(m, len(t))``."""
        tau = (np.asarray(t, dtype=float) - self.t0) / self.h
        c = self.coeffs
        out = np.zeros(np.shape(tau) + c.shape[1:])
        for k in range(c.shape[0] - 1, -1, -1):
            out = out * tau[..., None] + c[k] if np.ndim(tau) else out * tau + c[k]
        return out.T if np.ndim(tau) else out


class _StepData:
    """Start data of a step: fixed scaled coefficients, for a reference h."""

    def __init__(self, Y, V, h):
        self.Y = Y  # (pp+1, n) scaled with h
        self.V = V  # (pp+1, n) or None
        self.h = h

    def rescaled(self, h):
        rho = h / self.h
        powk = rho ** np.arange(self.Y.shape[0])[:, None]
        return self.Y * powk, None if self.V is None else self.V * powk


class HOPSolver:
    """HOP solver with the OdeSolver-like contract ``step()``.

    Parameters
    ----------
    model : ResidualModel
        See :mod:`dynamic_predictor.core.models`.
    t0 : float
        Initial time.
    y0 : array_like
        Initial state; for ``model.kind == 'second'`` the concatenation
        ``[y0, v0]`` of positions and velocities.
    t_bound : float
        End time (``t_bound > t0``).
    p, q, integrals : int
        Method order and number of integrations ``g``.
    step : float, optional
        Fixed step size; ``None`` selects adaptive steps.
    rtol, atol : float or array_like
        Tolerances for the error estimate and Newton's convergence test.
    pairing : bool
        Integral-derivative pairing for second-order models.
    N : int, optional
        Truncation order of the residual series.
    newton : {'simplified', 'full'}
        Simplified Newton (factorisation reused, rate monitored) or exact Newton.
    first_step, max_step : float, optional
        Adaptive mode only.
    reuse_lu : bool, optional
        Reuse a factorisation across solves with the same ``h`` (simplified
        Newton with convergence monitoring, retried with a fresh Jacobian on
        failure).  Default: true for fixed steps, false for adaptive steps.

    Attributes
    ----------
    t, y : current time and state.
    status : {'running', 'finished', 'failed'}
    message : str
    nfev, njev, nlu, nnewton, nrejected, nsteps, nfailed, nsplit : int
        Residual-model evaluations (all / those with sensitivities), LU
        decompositions, Newton iterations, rejected step attempts, accepted
        steps, Newton solves that did not converge (including attempts with
        a reused factorisation that were then retried with a fresh one), and fixed
        steps that were taken as sub-steps after a failed solve.
    segments : list of HermiteSegment
        Dense output, one Hermite polynomial per (sub-)step.  For ``g > 0`` the
        state polynomial has degree ``p - g + q`` only, so between step ends the
        dense output is of lower order than the step result (Sec. 2.2: the
        multi-integral method gives up continuity of the derivatives).
    """

    def __init__(self, model, t0, y0, t_bound, p=2, q=3, integrals=0, step=None,
                 rtol=1e-6, atol=1e-9, pairing=True, N=None, newton='simplified',
                 first_step=None, max_step=np.inf, reuse_lu=None, lu_cache=None,
                 recompute_rate=RECOMPUTE_RATE):
        self.model = model
        self.recompute_rate = float(recompute_rate)
        self.kind = model.kind
        self.n = model.n
        y0 = np.asarray(y0, dtype=float)
        self.m = 2 * self.n if self.kind == 'second' else self.n
        if y0.shape != (self.m,):
            raise ValueError(f'y0 must have shape ({self.m},)')
        if not t_bound > t0:
            raise ValueError('t_bound must be greater than t0')
        self.method = _method(p, q, integrals, self.kind, bool(pairing), N)
        self.t = float(t0)
        self.y = y0.copy()
        self.t_bound = float(t_bound)
        self.fixed_step = step
        self.rtol = np.maximum(np.asarray(rtol, dtype=float), 100 * EPS)
        self.atol = np.broadcast_to(np.asarray(atol, dtype=float), (self.m,)).copy()
        self.newton_full = newton == 'full'
        # reuse factorisations across solves of equal h (always for fixed steps)
        self.reuse_lu = (ADAPTIVE_REUSE_LU if step is None else True) if reuse_lu is None \
            else bool(reuse_lu)
        if newton not in ('simplified', 'full'):
            raise ValueError("newton must be 'simplified' or 'full'")
        self.newton_tol = newton_tolerance(self.rtol)
        self.max_step = max_step
        self.status = 'running'
        self.message = ''
        self.nfev = self.njev = self.nlu = self.nnewton = 0
        self.nrejected = self.nsteps = self.nfailed = 0
        self.nsplit = 0
        # factorisations by step size; a caller solving many similar problems (a control loop)
        # may share one dict across solvers: simplified Newton still checks convergence and
        # refactors when a reused matrix converges too slowly.
        self._lu_cache = {} if lu_cache is None else lu_cache
        self.segments = []
        self._last_poly = None  # (h, Yhat, Vhat) of the last accepted sub-step
        if step is not None:
            if step <= 0:
                raise ValueError('step must be positive')
            self.h = min(float(step), self.t_bound - self.t)
        else:
            self.h = None
        h_ref = self.h if self.h is not None else (
            first_step if first_step is not None else 1.0)
        try:
            self._start = self._inverse_start(self.t, self.y, h_ref)
        except StepFailure as exc:
            self.status = 'failed'
            self.message = f'inverse procedure at t0 failed: {exc}'
            return
        if self.h is None:
            self.h = first_step if first_step is not None else self._initial_step()
            self.h = min(self.h, self.max_step, self.t_bound - self.t)

    # ------------------------------------------------------------ evaluation
    def _eval(self, t0, h, args, jac):
        self.nfev += 1
        if jac:
            self.njev += 1
        return self.model.evaluate(t0, h, args, jac)

    def _scale(self, y):
        return self.atol + self.rtol * np.abs(y)

    # ------------------------------------------------------------ start data
    def _inverse_start(self, t0, y0, h):
        """Taylor coefficients at ``t0`` that make the residual coefficients vanish (Sec. 3)."""
        meth = self.method
        pp, K, n = meth.pp, meth.K, self.n
        if self.kind == 'first':
            Y = np.zeros((K, n))
            Y[0] = y0
            for k in range(pp):
                F, _ = self._eval(t0, h, (Y,), False)
                Y[k + 1] = h * F[k] / (k + 1)
            return _StepData(Y[:pp + 1].copy(), None, h)
        Y = np.zeros((K, n))
        V = np.zeros((K, n))
        A = np.zeros((K, n))
        Y[0] = y0[:n]
        V[0] = y0[n:]
        if pp == 0:
            return _StepData(Y[:1].copy(), V[:1].copy(), h)
        # order 0: E(t0, y0, v0, a0) = 0, Newton on a0 (exact Jacobian E_a)
        lu = None
        prev = np.inf
        for _ in range(INITIAL_INVERSE_MAXITER):
            E, gens = self._eval(t0, h, (Y, V, A), True)
            lu = lu_factor(gens[2][0], check_finite=False)
            self.nlu += 1
            da = -lu_solve(lu, E[0], check_finite=False)
            if not np.all(np.isfinite(da)):
                raise StepFailure('singular dE/da at t0')
            A[0] += da
            scale = self.atol[n:] + self.rtol * np.abs(A[0]) + EPS
            norm = rms_norm(da / scale)
            # converged, or stagnating below the tolerance scale: the update is round-off
            # (E is nearly linear in a, so a second iteration only sees rounding errors).
            if norm < 1e-3 * self.newton_tol or not np.any(da) or (
                    norm < 1.0 and norm > STAGNATION_RATE * prev):
                break
            prev = norm
        else:
            raise StepFailure('no convergence for a0')
        V[1] = h * A[0]
        Y[1] = h * V[0]
        for k in range(1, pp):
            Y[k + 1] = h * V[k] / (k + 1)
            E, _ = self._eval(t0, h, (Y, V, A), False)
            A[k] = -lu_solve(lu, E[k], check_finite=False)
            V[k + 1] = h * A[k] / (k + 1)
        Y[pp] = h * V[pp - 1] / pp
        return _StepData(Y[:pp + 1].copy(), V[:pp + 1].copy(), h)

    def _initial_step(self):
        """Heuristic first step ([1]_ Sec. II.4, first part): ``0.01 |y0| / |y0'|``."""
        Y, V = self._start.rescaled(1.0)
        if self.kind == 'first':
            y0 = Y[0]
            if Y.shape[0] > 1:
                f0 = Y[1]
            else:
                Yk = np.zeros((self.method.K, self.n))
                Yk[0] = Y[0]
                F, _ = self._eval(self.t, 1.0, (Yk,), False)
                f0 = F[0]
        else:
            y0 = np.concatenate([Y[0], V[0]])
            a0 = V[1] if V.shape[0] > 1 else np.zeros(self.n)
            f0 = np.concatenate([V[0], a0])
        scale = self._scale(y0)
        d0 = rms_norm(y0 / scale)
        d1 = rms_norm(f0 / scale)
        if d0 < 1e-5 or d1 < 1e-5:
            return 1e-6
        return 0.01 * d0 / d1

    # ------------------------------------------------------------ one solve
    def _build(self, h, Yf, Vf, x):
        """Full scaled polynomials from fixed start data and unknowns ``x``."""
        meth = self.method
        K, q, pp, D, n = meth.K, meth.q, meth.pp, meth.D, self.n
        Y = np.zeros((K, n))
        Y[:pp + 1] = Yf
        if self.kind == 'first':
            Y[pp + 1:D + 1] = x.reshape(q, n)
            return Y, None, None
        V = np.zeros((K, n))
        V[:pp + 1] = Vf
        if meth.pairing:
            V[pp + 1:D + 1] = x.reshape(q, n)
            Y[pp + 1:D + 1] = h * (meth.M @ V[pp:D + 1])
        else:
            xx = x.reshape(2 * q, n)
            Y[pp + 1:D + 1] = xx[:q]
            V[pp + 1:D + 1] = xx[q:]
        A = np.zeros((K, n))
        A[:D] = np.arange(1, D + 1)[:, None] * V[1:D + 1] / h
        return Y, V, A

    def _system(self, t0, h, Yf, Vf):
        """Residual callback ``phi(x, jac)`` of the end conditions (Eq. 41)."""
        meth = self.method
        L, K, q, n = meth.L, meth.K, meth.q, self.n
        kfac = np.arange(1, K + 1)[:, None]
        eye = np.eye(n)

        def residual(x, jac):
            Y, V, A = self._build(h, Yf, Vf, x)
            if self.kind == 'first':
                F, gens = self._eval(t0, h, (Y,), jac)
                R = np.zeros((K, n))
                R[:K - 1] = kfac[:K - 1] * Y[1:]
                R -= h * F
                phi = (L @ R).ravel()
                if not jac:
                    return phi, None
                J4 = meth.LD[:, None, :, None] * eye[None, :, None, :] \
                    - h * _contract(meth.C_sel, gens[0])
                return phi, J4.reshape(q * n, q * n)
            E, gens = self._eval(t0, h, (Y, V, A), jac)
            phi_dyn = L @ E
            if meth.pairing:
                phi = phi_dyn.ravel()
                if not jac:
                    return phi, None
                J4 = (h * _contract(meth.C_y_pair, gens[0])
                      + _contract(meth.C_sel, gens[1])
                      + _contract(meth.C_a, gens[2]) / h)
                return phi, J4.reshape(q * n, q * n)
            Rk = np.zeros((K, n))
            Rk[:K - 1] = kfac[:K - 1] * Y[1:]
            Rk -= h * V
            phi = np.concatenate([(L @ Rk).ravel(), phi_dyn.ravel()])
            if not jac:
                return phi, None
            J = np.zeros((2, q, n, 2, q, n))
            J[0, :, :, 0] = (meth.LD[:, None, :, None] * eye[None, :, None, :])
            J[0, :, :, 1] = -h * meth.L_free[:, None, :, None] * eye[None, :, None, :]
            J[1, :, :, 0] = _contract(meth.C_sel, gens[0])
            J[1, :, :, 1] = _contract(meth.C_sel, gens[1]) + _contract(meth.C_a, gens[2]) / h
            return phi, J.reshape(2 * q * n, 2 * q * n)

        return residual

    def _unknown_scale(self, y):
        meth = self.method
        sc = self._scale(y)
        if self.kind == 'first':
            return np.tile(sc, meth.q)
        n = self.n
        if meth.pairing:
            return np.tile(sc[n:], meth.q)
        return np.concatenate([np.tile(sc[:n], meth.q), np.tile(sc[n:], meth.q)])

    def _solve(self, t0, h, start, guess, y_ref):
        """One HOP step from ``start`` (fixed data); returns (Y, V, y_end)."""
        Yf, Vf = start
        residual = self._system(t0, h, Yf, Vf)
        scale = self._unknown_scale(y_ref)
        key = lu_key(h)
        lu = None if (self.newton_full or not self.reuse_lu) else self._lu_cache.get(key)
        # attempts: simplified Newton with the cached factorisation (if any), then
        # with a fresh one, then exact Newton with a doubled iteration limit.
        plan = [] if self.newton_full else ([lu] if lu is not None else []) + [None]
        res = None
        for lu_try in plan:
            res = newton_solve(residual, guess, scale, self.newton_tol, lu=lu_try,
                               full=False, rel_scale=float(np.min(self.rtol)))
            self.nnewton += res.n_iter
            self.nlu += res.n_lu
            if res.converged:
                break
            self.nfailed += 1
        if res is None or not res.converged:
            res = newton_solve(residual, guess, scale, self.newton_tol, full=True,
                               max_iter=FULL_NEWTON_ITER_FACTOR * NEWTON_MAXITER,
                               rel_scale=float(np.min(self.rtol)))
            self.nnewton += res.n_iter
            self.nlu += res.n_lu
            if not res.converged:
                self.nfailed += 1
                raise StepFailure(res.message)
        if not self.newton_full:
            rate = res.rate
            if res.n_iter > 2 and np.isfinite(rate) and rate > self.recompute_rate:
                self._lu_cache.pop(key, None)
            else:
                keep = tuple(lu_key(f * h) for f in LU_CACHE_KEEP_FACTORS)
                for k in [k for k in self._lu_cache if k not in keep]:
                    del self._lu_cache[k]     # in place: the dict may be shared
                self._lu_cache[key] = res.lu
        Y, V, _ = self._build(h, Yf, Vf, res.x)
        D = self.method.D
        Y = Y[:D + 1]
        V = None if V is None else V[:D + 1]
        if V is None:
            y_end = Y.sum(axis=0)
        else:
            y_end = np.concatenate([Y.sum(axis=0), V.sum(axis=0)])
        if not np.all(np.isfinite(y_end)):
            raise StepFailure('non-finite state')
        return Y, V, y_end

    # ------------------------------------------------------------ continuation
    def _next_start(self, h_old, Y, V, h_new):
        """Start data and free-parameter guess for a step of ``h_new`` (Eq. 18)."""
        meth = self.method
        pp, D = meth.pp, meth.D
        S = hermite.shift_matrix(D + 1, h_new / h_old)
        Ys = S @ Y
        if V is None:
            return (Ys[:pp + 1], None), Ys[pp + 1:].ravel()
        Vs = S @ V
        Yf = np.zeros((pp + 1, self.n))
        Yf[0] = Y.sum(axis=0)
        Yf[1:] = h_new * Vs[:pp] / np.arange(1, pp + 1)[:, None]
        if meth.pairing:
            guess = Vs[pp + 1:].ravel()
        else:
            guess = np.concatenate([Ys[pp + 1:].ravel(), Vs[pp + 1:].ravel()])
        return (Yf, Vs[:pp + 1]), guess

    def _sub_guess(self, Y, V, a, rho):
        """Guess for a sub-step from re-expanding a polynomial at ``tau = a + rho sigma``."""
        meth = self.method
        pp = meth.pp
        S = hermite.reexpand_matrix(meth.D + 1, a, rho)
        if V is None:
            return (S @ Y)[pp + 1:].ravel()
        Vs = S @ V
        if meth.pairing:
            return Vs[pp + 1:].ravel()
        return np.concatenate([(S @ Y)[pp + 1:].ravel(), Vs[pp + 1:].ravel()])

    def _start_and_guess(self, h):
        if self._last_poly is None:
            Yf, Vf = self._start.rescaled(h)
            nunk = self.method.n_unknowns_per_dof * self.n
            return (Yf, Vf), np.zeros(nunk)
        h_old, Y, V = self._last_poly
        return self._next_start(h_old, Y, V, h)

    def restart(self, t_bound):
        """Continue from the current state towards a new ``t_bound`` after an input jump.

        The residual model's inputs may change at the current time ``t`` (a zero-order-hold
        command or torque sample). The state's derivatives jump with them, so for ``p - g > 0``
        the start data are recomputed by the inverse procedure (Sec. 3); for the multi-integral
        method (``g = p``) the start data are the state alone and stepping simply continues.
        Factorisations are kept (simplified Newton re-checks convergence). Returns ``None`` or
        a failure message.
        """
        if not t_bound > self.t:
            raise ValueError('t_bound must be greater than the current time')
        if self.status == 'failed':
            raise RuntimeError('attempt to restart a failed solver')
        self.t_bound = float(t_bound)
        self.status = 'running'
        self.message = ''
        if self.fixed_step is not None:
            self.h = min(self.fixed_step, self.t_bound - self.t)
        else:
            self.h = min(self.h, self.max_step, self.t_bound - self.t)
        if self.method.pp > 0:
            try:
                self._start = self._inverse_start(self.t, self.y, self.h)
            except StepFailure as exc:
                self.status = 'failed'
                self.message = f'inverse procedure at t={self.t:.6g} failed: {exc}'
                return self.message
            self._last_poly = None
        return None

    # ------------------------------------------------------------ stepping
    def step(self):
        """Advance one (accepted) step; returns ``None`` or a failure message.

        Fixed steps: a step whose Newton solve fails is retried as 2, 4, ...
        ``2**FIXED_STEP_MAX_SPLITS`` equal sub-steps (counted in :attr:`nsplit`).
        """
        if self.status != 'running':
            raise RuntimeError('attempt to step on a failed or finished solver')
        if self.fixed_step is not None:
            ok, msg = self._step_fixed()
        else:
            ok, msg = self._step_adaptive()
        if not ok:
            self.status = 'failed'
            self.message = msg
            return msg
        if self.t_bound - self.t <= T_BOUND_TOL * max(1.0, abs(self.t_bound)):
            self.status = 'finished'
            self.message = FINISHED_MESSAGE
        return None

    def _accept(self, h, Y, V, y_end):
        self.segments.append(HermiteSegment(
            self.t, h, Y if V is None else np.hstack([Y, V])))
        self._last_poly = (h, Y, V)
        self.t = self.t + h
        self.y = y_end

    def _fixed_h(self):
        h = self.fixed_step
        if self.t_bound - self.t - h <= FIXED_LAST_STEP_TOL * h:
            h = self.t_bound - self.t  # last step lands exactly on t_bound
        return h

    def _step_fixed(self, first_level=0):
        h = self._fixed_h()
        last = h == self.t_bound - self.t
        t_end = self.t + h
        message = None
        for level in range(first_level, FIXED_STEP_MAX_SPLITS + 1):
            exc = self._substeps(h, 2 ** level)
            if exc is None:
                if last:
                    self.t = self.t_bound
                elif level:
                    self.t = t_end   # the sub-steps' sum, rounded like an unsplit step's end
                self.nsteps += 1
                self.nsplit += level > 0
                return True, None
            message = f'Newton solve failed at t={self.t:.6g} (h={h:.3g}'
            message += f', also in {2 ** level} sub-steps): {exc}' if level else f'): {exc}'
        return False, message

    def _substeps(self, h, n_sub):
        """Take ``n_sub`` equal steps of ``h / n_sub``; on failure undo them, return the error."""
        saved = (self.t, self.y, self._last_poly, len(self.segments))
        hs = h / n_sub
        try:
            for _ in range(n_sub):
                start, guess = self._start_and_guess(hs)
                Y, V, y_end = self._solve(self.t, hs, start, guess, self.y)
                self._accept(hs, Y, V, y_end)
        except StepFailure as exc:
            self.t, self.y, self._last_poly = saved[:3]
            del self.segments[saved[3]:]
            return exc
        return None

    def _step_adaptive(self):
        t = self.t
        h = min(self.h, self.max_step)
        if t + 1.01 * h >= self.t_bound:
            h = self.t_bound - t
        min_step = 10 * np.abs(np.nextafter(t, np.inf) - t)
        P = self.method.order
        while True:
            if h < min_step:
                return False, f'required step size below spacing of numbers at t={t:.6g}'
            try:
                start, guess = self._start_and_guess(h)
                Yb, Vb, y_big = self._solve(t, h, start, guess, self.y)
                h2 = 0.5 * h
                start1, _ = self._start_and_guess(h2)
                g1 = self._sub_guess(Yb, Vb, 0.0, 0.5)
                Y1, V1, y1 = self._solve(t, h2, start1, g1, self.y)
                start2, _ = self._next_start(h2, Y1, V1, h2)
                g2 = self._sub_guess(Yb, Vb, 0.5, 0.5)
                Y2, V2, y2 = self._solve(t + h2, h2, start2, g2, y1)
            except StepFailure:
                h *= NEWTON_FAIL_FACTOR
                self.nrejected += 1
                continue
            err = (y2 - y_big) / (2 ** P - 1)
            scale = self.atol + self.rtol * np.maximum(np.abs(self.y), np.abs(y2))
            err_norm = rms_norm(err / scale)
            if err_norm > 1 or not np.isfinite(err_norm):
                fac = MIN_FACTOR if not np.isfinite(err_norm) else max(
                    MIN_FACTOR, SAFETY * err_norm ** (-1 / (P + 1)))
                h *= fac
                self.nrejected += 1
                continue
            break
        self._accept(h2, Y1, V1, y1)
        self._accept(h2, Y2, V2, y2)
        if h == self.t_bound - t:
            self.t = self.t_bound
        self.nsteps += 1
        fac = MAX_FACTOR if err_norm == 0 else min(
            MAX_FACTOR, SAFETY * err_norm ** (-1 / (P + 1)))
        self.h = h * fac
        return True, None
