# SPDX-License-Identifier: Apache-2.0
"""Baseline integrators for ``bench_predictor.py``: fixed-step RK, RKF45, explicit Taylor, SciPy.

Every baseline integrates Pinocchio's articulated-body algorithm (``pin.aba``) under exactly the
joint force law of the reference case (:class:`dynamic_predictor.reference.aba.AbaDynamics`,
the right-hand side SciPy's reference runs use), except the explicit Taylor series, which is
built on the compiled Taylor-mode RNEA kernel (see :class:`TaylorSeries`).

* :func:`fixed_rk`: explicit Runge-Kutta with a fixed step and a Butcher tableau from
  :data:`TABLEAUS` (RK1 Euler, RK2 midpoint, RK3 Kutta, RK4 classical, RK5 = the 5th-order
  Dormand-Prince weights, RK8 = the 12-stage 8th-order part of SciPy's DOP853 tableau).
* :func:`rkf45`: Runge-Kutta-Fehlberg 4(5) with step control as in Machado & Galhano (1994),
  Eq. 14 (sigma = 0.9, failed steps repeated), the 4th-order solution propagated.
* :class:`TaylorSeries`: the "customized" explicit Taylor method of Machado & Galhano (1994)
  Sec. 2.2 on the kernel: at every step the acceleration coefficients follow order by order
  from ``E[k] = 0``, ``A[k] = -M0^{-1} E[k]|_{A[k]=0}``.
* :func:`scipy_run`: ``scipy.integrate.solve_ivp`` (RK45, DOP853, Radau, BDF, LSODA).

All return ``(ok, q_samples)`` at the given sample times (fixed steps divide the sample spacing;
RKF45 shortens a step to land on the next sample time). A run is stopped (``ok`` False) when it
exceeds a CPU budget or produces non-finite values.
"""

import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.integrate._ivp import dop853_coefficients as _dop
from scipy.integrate._ivp.rk import RK45 as _RK45

from dynamic_predictor.reference.aba import AbaDynamics
from dynamic_predictor.reference.forces import JointForceLaw, Sinusoid
from dynamic_predictor.reference.urdf_tools import actuated_joints

__all__ = ['TABLEAUS', 'Budget', 'BudgetExceeded', 'make_rhs', 'fixed_rk', 'rkf45',
           'TaylorSeries', 'scipy_run', 'sinusoid_series', 'JetTorque', 'AbaJacobian']


def _tableau(A, b):
    A = np.asarray(A, dtype=float)
    return A, np.asarray(b, dtype=float), A.sum(axis=1)


TABLEAUS = {
    'RK1': _tableau([[0.0]], [1.0]),
    'RK2': _tableau([[0, 0], [0.5, 0]], [0, 1]),
    'RK3': _tableau([[0, 0, 0], [0.5, 0, 0], [-1, 2, 0]], [1 / 6, 2 / 3, 1 / 6]),
    'RK4': _tableau([[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 1, 0]],
                    [1 / 6, 1 / 3, 1 / 3, 1 / 6]),
    'RK5': _tableau(_RK45.A, _RK45.B),
    'RK8': _tableau(_dop.A[:_dop.N_STAGES, :_dop.N_STAGES], _dop.B),
}
ORDERS = {'RK1': 1, 'RK2': 2, 'RK3': 3, 'RK4': 4, 'RK5': 5, 'RK8': 8}

# Fehlberg 4(5)
_F_A = np.array([
    [0, 0, 0, 0, 0, 0],
    [1 / 4, 0, 0, 0, 0, 0],
    [3 / 32, 9 / 32, 0, 0, 0, 0],
    [1932 / 2197, -7200 / 2197, 7296 / 2197, 0, 0, 0],
    [439 / 216, -8, 3680 / 513, -845 / 4104, 0, 0],
    [-8 / 27, 2, -3544 / 2565, 1859 / 4104, -11 / 40, 0]])
_F_C = _F_A.sum(axis=1)
_F_B4 = np.array([25 / 216, 0, 1408 / 2565, 2197 / 4104, -1 / 5, 0])
_F_B5 = np.array([16 / 135, 0, 6656 / 12825, 28561 / 56430, -9 / 50, 2 / 55])


class BudgetExceeded(RuntimeError):
    """A run used more CPU time than its budget."""


class Budget:
    """CPU-time guard: ``check()`` raises :class:`BudgetExceeded` past ``seconds``."""

    def __init__(self, seconds):
        self.deadline = time.process_time() + seconds

    def check(self):
        if time.process_time() > self.deadline:
            raise BudgetExceeded('CPU budget exceeded')


def make_rhs(case, springs=None):
    """Return the ``AbaDynamics`` right-hand side of a reference case (optionally new springs)."""
    model = case.pinocchio_model()
    names, _, _ = actuated_joints(model)
    law = JointForceLaw(names, torque=case.torque,
                        springs=case.springs if springs is None else springs,
                        actuator=case.actuator)
    return AbaDynamics(model, law)


class _GuardedRhs:
    """``AbaDynamics`` with a CPU budget check every 256 calls (SciPy runs)."""

    def __init__(self, rhs, budget):
        self.rhs, self.budget, self.calls = rhs, budget, 0

    def __call__(self, t, y):
        self.calls += 1
        if not self.calls & 255:
            self.budget.check()
        return self.rhs(t, y)


def _samples_q(rhs, Y):
    q = np.array(Y)[:, :rhs.nq]
    if rhs.floating:
        q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1)[:, None]
    return q


def fixed_rk(rhs, name, y0, t_samples, substeps, budget):
    """Fixed-step explicit RK ``name``; ``substeps`` steps per sample interval.

    ``t_samples`` must be equally spaced. Returns ``(ok, q at t_samples)``.
    """
    A, b, c = TABLEAUS[name]
    s = len(b)
    dt = t_samples[1] - t_samples[0]
    h = dt / substeps
    y = np.array(y0, dtype=float)
    out = [y.copy()]
    K = np.empty((s, y.size))
    try:
        for i in range(len(t_samples) - 1):
            t0 = t_samples[i]
            for j in range(substeps):
                t = t0 + j * h
                for st in range(s):
                    yi = y if st == 0 else y + h * (A[st, :st] @ K[:st])
                    K[st] = rhs(t + c[st] * h, yi)
                y = y + h * (b @ K)
            if not np.all(np.isfinite(y)) or np.max(np.abs(y)) > 1e6:
                return False, None
            out.append(y.copy())
            budget.check()
    except BudgetExceeded:
        return False, None
    return True, _samples_q(rhs, out)


def rkf45(rhs, y0, t_samples, tol, budget, sigma=0.9):
    """Runge-Kutta-Fehlberg 4(5), error per component ``tol (1 + |y|)`` (max norm).

    Step control ``h_new = sigma h (TOL/LTE)^(1/5)`` (clamped to [0.2, 5] h); a failed step
    (LTE > TOL) is repeated with the new step. Steps are shortened to land on the sample
    times. Returns ``(ok, q at t_samples, n_steps, n_failed)``.
    """
    y = np.array(y0, dtype=float)
    out = [y.copy()]
    K = np.empty((6, y.size))
    h = 1e-3
    n_steps = n_failed = 0
    t = float(t_samples[0])
    try:
        for t_next in t_samples[1:]:
            while t < t_next - 1e-14:
                hs = min(h, t_next - t)
                for st in range(6):
                    yi = y if st == 0 else y + hs * (_F_A[st, :st] @ K[:st])
                    K[st] = rhs(t + _F_C[st] * hs, yi)
                y4 = y + hs * (_F_B4 @ K)
                lte = hs * np.abs((_F_B5 - _F_B4) @ K) / (tol * (1.0 + np.abs(y)))
                err = float(np.max(lte))
                if not np.isfinite(err):
                    return False, None, n_steps, n_failed
                fac = 5.0 if err == 0 else min(5.0, max(0.2, sigma * err ** -0.2))
                if err <= 1.0:
                    t += hs
                    y = y4
                    n_steps += 1
                    if hs == h or fac < 1.0:  # a step cut short to hit a sample keeps h
                        h = hs * fac
                else:
                    n_failed += 1
                    h = hs * fac
                if h < 1e-12:
                    return False, None, n_steps, n_failed
                if not n_steps % 64:
                    budget.check()
            t = float(t_next)
            out.append(y.copy())
    except BudgetExceeded:
        return False, None, n_steps, n_failed
    return True, _samples_q(rhs, out), n_steps, n_failed


class AbaJacobian:
    """Analytic Jacobian of ``AbaDynamics`` for a fixed-base robot (``nq == nv``).

    ``d/dy [v, a] = [[0, I], [da/dq, da/dv]]`` with ``pin.computeABADerivatives`` plus the
    joint force law's linear terms through ``M^{-1}``: ``dtau/dq = -(k + kp)``,
    ``dtau/dv = -(d + kd)`` on the actuated joints. Counts its calls in ``njev``.
    """

    def __init__(self, rhs):
        import pinocchio as pin

        if rhs.floating or rhs.nq != rhs.nv:
            raise ValueError('AbaJacobian supports fixed-base robots with nq == nv only')
        self._pin, self.rhs = pin, rhs
        self.data = rhs.model.createData()
        law = rhs.law
        n = rhs.nv
        self.Kq = np.zeros((n, n))
        self.Kv = np.zeros((n, n))
        self.Kq[rhs.iv, rhs.iv] = -(law.k + law.kp)
        self.Kv[rhs.iv, rhs.iv] = -(law.d + law.kd)
        self.njev = 0

    def __call__(self, t, y):
        self.njev += 1
        rhs, n = self.rhs, self.rhs.nv
        q, v = y[:n], y[n:]
        tau, _, _ = rhs.generalized_force(t, q, v)
        dq, dv, minv = self._pin.computeABADerivatives(rhs.model, self.data, q, v, tau)
        minv = np.triu(minv) + np.triu(minv, 1).T
        J = np.zeros((2 * n, 2 * n))
        J[:n, n:] = np.eye(n)
        J[n:, :n] = dq + minv @ self.Kq
        J[n:, n:] = dv + minv @ self.Kv
        return J


def scipy_run(rhs, method, y0, t_samples, rtol, atol, budget, jac=None):
    """``solve_ivp`` on the right-hand side; returns ``(ok, q at t_samples, nfev)``.

    ``jac``: optional analytic Jacobian (implicit methods), e.g. :class:`AbaJacobian`.
    """
    g = _GuardedRhs(rhs, budget)
    kw = {} if jac is None else {'jac': jac}
    try:
        sol = solve_ivp(g, (t_samples[0], t_samples[-1]), y0, method=method, t_eval=t_samples,
                        rtol=rtol, atol=atol, **kw)
    except BudgetExceeded:
        return False, None, g.calls
    if not sol.success or sol.y.shape[1] != len(t_samples):
        return False, None, g.calls
    return True, _samples_q(rhs, sol.y.T), g.calls


def sinusoid_series(s, t0, order):
    """Exact Taylor coefficients in ``t - t0`` of a :class:`Sinusoid`, shape (order+1, n)."""
    n = s.amp.shape[1]
    out = np.zeros((order + 1, n))
    arg = s.omega * t0 + s.phase
    fact = 1.0
    for k in range(order + 1):
        if k:
            fact *= k
        out[k] = np.sum(s.amp * s.omega ** k * np.sin(arg + 0.5 * np.pi * k), axis=0) / fact
    out[0] += s.offset
    return out


class JetTorque:
    """A case's :class:`Sinusoid` torque as a callable ``t -> (nv,)`` that also accepts a jet.

    Called with the predictor's time jet ``Jet([t0, 1, 0, ...])`` it returns the exact Taylor
    coefficients in ``t - t0`` (the predictor's documented fast path for inputs); with a float
    it returns the value. ``idx``: velocity indices of the actuated joints.
    """

    def __init__(self, sinusoid, idx, nv):
        self.s, self.idx, self.nv = sinusoid, np.asarray(idx), int(nv)

    def __call__(self, t):
        from dynamic_predictor.core import Jet

        if isinstance(t, Jet):
            c = np.asarray(t.c, dtype=float)
            if c.ndim != 1 or (c.size > 1 and (c[1] != 1.0 or np.any(c[2:]))):
                raise TypeError('only the time jet t0 + (t - t0) is supported')
            ser = sinusoid_series(self.s, float(c[0]), c.size - 1)
            out = np.zeros((c.size, self.nv))
            out[:, self.idx] = ser
            return Jet(out)
        out = np.zeros(self.nv)
        out[self.idx] = self.s(t)
        return out


class TaylorSeries:
    """Explicit Taylor series method of order ``N`` on the kernel (fixed-base robots).

    Per step from ``(q, v)`` at ``t``: in the chart at ``q`` (``x(0) = 0``), velocity
    coefficients ``V[0] = v`` and, for ``k = 0..N-2`` (``N-1`` with ``velocity_order=N``),
    ``E = kernel.residual(q, X, V, B, order=k)`` with ``V[k+1] = 0`` gives the acceleration
    coefficient ``A[k] = -M0^{-1} E[k]`` (``E[k]`` is affine in ``A[k]`` with matrix
    ``M0 = M(q)``), ``V[k+1] = A[k] / (k+1)``, ``X[k+1] = V[k] / (k+1)``. Position is the
    degree-``N`` polynomial, velocity the degree ``N-1`` one (Machado & Galhano's standard
    ``T_{N,N-1}``) or degree ``N`` (their heuristic ``T_{N,N}``). ``M0`` comes from one
    ``pin.crba`` and a Cholesky factorisation per step.

    Only a case with an open-loop :class:`Sinusoid` torque plus springs is supported (exact
    torque series), which covers the ``free``/``k1e4``/``k1e6`` cases.
    """

    def __init__(self, model, torque, order, velocity_order=None):
        from dynamic_predictor.model import TaylorKernel

        if model.floating_base:
            raise ValueError('TaylorSeries supports fixed-base robots only')
        if torque is not None and not isinstance(torque, Sinusoid):
            raise TypeError('torque must be a Sinusoid (or None)')
        self.model = model
        self.kernel = TaylorKernel(model)
        self.torque = torque
        self.N = int(order)
        self.Nv = self.N - 1 if velocity_order is None else int(velocity_order)
        if not (self.N >= 1 and self.N - 1 <= self.Nv <= self.N):
            raise ValueError('velocity_order must be N-1 or N')
        pm = model.pin_model
        self._pm, self._data = pm, pm.createData()
        self._idx = np.array([j.idx_v for j in model.joints])
        self._iq = np.array([j.idx_q for j in model.joints])
        if any(j.kind == 'continuous' for j in model.joints):
            raise ValueError('continuous joints are not supported')

    def _B(self, t, order):
        tau = None
        if self.torque is not None:
            ser = sinusoid_series(self.torque, t, order)
            tau = np.zeros((order + 1, self.model.nv))
            tau[:, self._idx] = ser
        return self.model.applied_torque_coefficients(order, tau_ext=tau)

    def step(self, t, q, v, h):
        """One Taylor step of size ``h``; returns ``(q, v)`` at ``t + h``."""
        import pinocchio as pin
        from scipy.linalg import cho_factor, cho_solve

        n = self.model.nv
        kmax = self.Nv - 1                     # highest acceleration coefficient needed
        K1 = kmax + 2
        X = np.zeros((K1 + 1, n))
        V = np.zeros((K1 + 1, n))
        V[0] = v
        X[1] = v
        Bfull = self._B(t, max(kmax, 0))
        M0 = pin.crba(self._pm, self._data, q)
        M0 = np.triu(M0) + np.triu(M0, 1).T
        cf = cho_factor(M0, check_finite=False)
        for k in range(kmax + 1):
            E = self.kernel.residual(q, X[:k + 2], V[:k + 2], Bfull[:k + 1], order=k)
            V[k + 1] = -cho_solve(cf, E[k], check_finite=False) / (k + 1)
            X[k + 2] = V[k + 1] / (k + 2)
        hp = h ** np.arange(K1 + 1)
        xh = hp[:self.N + 1] @ X[:self.N + 1]
        vh = hp[:self.Nv + 1] @ V[:self.Nv + 1]
        q_new = q.copy()
        q_new[self._iq] += xh[self._idx]
        return q_new, vh

    def run(self, q0, v0, t_samples, substeps, budget):
        """Integrate over equally spaced ``t_samples``; returns ``(ok, q at t_samples)``."""
        dt = t_samples[1] - t_samples[0]
        h = dt / substeps
        q, v = np.array(q0, float), np.array(v0, float)
        out = [q.copy()]
        try:
            for i in range(len(t_samples) - 1):
                for j in range(substeps):
                    q, v = self.step(t_samples[i] + j * h, q, v, h)
                if not (np.all(np.isfinite(q)) and np.max(np.abs(v)) < 1e6):
                    return False, None
                out.append(q.copy())
                budget.check()
        except BudgetExceeded:
            return False, None
        return True, np.array(out)
