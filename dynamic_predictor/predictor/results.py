# SPDX-License-Identifier: Apache-2.0
"""What a prediction returns: :class:`Trajectory`, :class:`StepResult`, :class:`StepBatch`.

Every result carries its error estimate. ``error_q`` is the estimated max-norm error of the
configuration over ``pinocchio.difference`` coordinates (rad or m), ``error_v`` that of the
velocity (rad/s or m/s), from the engine's global estimate: the local error of every step
(the companion method's difference, :mod:`dynamic_predictor.predictor.engine`) carried
through the linearised map of every later step. It is an estimate of the actual error, not a
bound; the test suite and ``benchmarks/bench_calibration.py`` measure how well it tracks the
error against independent references.
"""

from dataclasses import dataclass

import numpy as np

__all__ = ['Trajectory', 'StepResult', 'StepBatch', 'Feedforward', 'PredictionError']


class PredictionError(RuntimeError):
    """A prediction failed (diverged Newton solve, invalid input); the message says why."""


def _horner(coeffs, tau):
    """``sum_k coeffs[k] tau**k`` for each row: coeffs (N, K, m), tau (N,) -> (N, m)."""
    out = coeffs[:, -1].copy()
    for k in range(coeffs.shape[1] - 2, -1, -1):
        out = out * tau[:, None] + coeffs[:, k]
    return out


class Trajectory:
    """A prediction: samples, dense output, error estimates and what the solve cost.

    ``t`` (n,): the output times (fixed steps: the grid ``t0 + k step``; adaptive: the step
    ends); ``q`` (n, nq), ``v``, ``a`` (n, nv) in Pinocchio conventions (accelerations from the
    dynamics at each predicted state, ABA); ``tau`` (n, nv) the joint torque the model
    applied (actuators and external, springs excluded); ``error_q``, ``error_v`` (n,) the
    estimated errors (module docstring). ``success`` is False when a solve failed: the arrays
    then end at the last accepted output and ``message`` says what happened. ``info``: work
    counters (steps, sub-steps, rejected steps, Newton iterations, residual and Jacobian
    evaluations, LU decompositions, failed solves, restarts at input breaks, attempts that
    failed the residual series' tail test), ``max_error_norm`` (largest accepted local
    error in units of the tolerance), ``max_root_distance`` (largest distance of an accepted
    Newton root from the step's explicit prediction -- the previous polynomial continued, or
    the start's Taylor data -- in Newton's scaled units), ``estimate_seconds`` (CPU of the
    error estimate's own work: the companion's residual and Newton matrix, the start
    sensitivities and the propagation) and ``solve_time`` (s).
    """

    def __init__(self, res, model, pieces, info):
        self.t = res['t']
        self.q, self.v, self.a, self.tau = res['q'], res['v'], res['a'], res['tau']
        self.error_q, self.error_v = res['error_q'], res['error_v']
        self.success = bool(res['ok'])
        self.message = res['message']
        self.info = info
        self._model = model
        self._pieces = pieces
        from .engine import ESTIMATE_FLOOR
        self._floor = ESTIMATE_FLOOR
        # largest estimates up to each output (the outputs carry the floor already; the
        # floor's reference is the unfloored value, at most 1/floor above the floored one)
        self._max_q = np.maximum.accumulate(self.error_q) if self.error_q.size else self.error_q
        self._max_v = np.maximum.accumulate(self.error_v) if self.error_v.size else self.error_v
        self._steps = (res['step_t0'], res['step_h'], res['step_centre'], res['step_coeffs'],
                       res['step_error0'], res['step_local_error'], res['error_end'])

    @property
    def t_end(self):
        """Last time covered by the prediction."""
        return float(self.t[-1])

    def final_state(self):
        """Return ``(t, q, v)`` at the end of the prediction."""
        return float(self.t[-1]), self.q[-1].copy(), self.v[-1].copy()

    def _locate(self, times):
        times = np.atleast_1d(np.asarray(times, dtype=float))
        if times.ndim != 1:
            raise ValueError('times must be a 1-D array')
        lo, hi = float(self.t[0]), float(self.t[-1])
        span = max(abs(hi), 1.0) * 1e-12
        if np.any(times < lo - span) or np.any(times > hi + span):
            raise ValueError(f'times outside the predicted span [{lo}, {hi}]')
        t0s, hs = self._steps[0], self._steps[1]
        which = np.clip(np.searchsorted(t0s, times, side='right') - 1, 0, max(len(t0s) - 1, 0))
        tau = np.clip((times - t0s[which]) / hs[which], 0.0, 1.0) if len(t0s) else times * 0
        return times, which, tau

    def at(self, times, acceleration=False):
        """Dense output: ``(q, v)`` -- or ``(q, v, a)`` -- with one row per time (1-D).

        Between step ends the state is the step's Hermite polynomial (for ``g = p`` of lower
        order than the step ends, patent Sec. 2.2; its error is in :meth:`error_at`);
        accelerations there are the polynomial's derivative.
        """
        times, which, tau = self._locate(times)
        m = self._model
        n = m.nv
        if not len(self._steps[0]):
            q = np.repeat(self.q[:1], times.size, axis=0)
            v = np.repeat(self.v[:1], times.size, axis=0)
            a = np.repeat(self.a[:1], times.size, axis=0)
            return (q, v, a) if acceleration else (q, v)
        coeffs = self._steps[3][which]                        # (N, D+1, 2n)
        yv = _horner(coeffs, tau)
        k = np.arange(1, coeffs.shape[1])
        dcoeffs = coeffs[:, 1:] * k[None, :, None]
        dyv = _horner(dcoeffs, tau) / self._steps[1][which][:, None]
        q, v, a = m.chart_to_pin_batch(self._steps[2][which], yv[:, :n], yv[:, n:], dyv[:, n:])
        return (q, v, a) if acceleration else (q, v)

    def error_at(self, times):
        """Estimated errors ``(error_q, error_v)`` at ``times``, each of shape (len(times),).

        Inside step ``k`` at ``tau = (t - t_k) / h_k``: the global error at its start carried
        linearly to its end, plus the local error of the step's polynomial at ``tau``
        (base minus companion, the dense output's own error).
        """
        times, which, tau = self._locate(times)
        n = self._model.nv
        if not len(self._steps[0]):
            return np.zeros(times.size), np.zeros(times.size)
        _, _, _, _, e0, lerr, e_end = self._steps
        t0s, hs = self._steps[0], self._steps[1]
        e1 = np.vstack([e0[1:], e_end[None]])[which]
        l_tau = _horner(lerr[which], tau)
        l_one = lerr[which].sum(axis=1)
        e = (1.0 - tau)[:, None] * e0[which] + tau[:, None] * (e1 - l_one) + l_tau
        if self._model.floating_base:
            # chart velocity perturbation -> difference of base velocities (base frame)
            _, v = self.at(times)
            th = e[:, 3:6]
            e = e.copy()
            e[:, n:n + 3] += np.cross(v[:, :3], th)
            e[:, n + 3] += th[:, 2] * v[:, 4]
            e[:, n + 4] -= th[:, 2] * v[:, 3]
            e[:, n + 5] += th[:, 1] * v[:, 3]
        eq, ev = np.max(np.abs(e[:, :n]), axis=1), np.max(np.abs(e[:, n:]), axis=1)
        # the engine's floor (ESTIMATE_FLOOR of the largest estimate so far; engine.py): here
        # from the outputs up to the end of each time's step
        floor = self._floor
        i_end = np.searchsorted(self.t, t0s[which] + hs[which] - 1e-12 * np.maximum(
            1.0, np.abs(self.t[-1])), side='left')
        i_end = np.clip(i_end, 0, self.t.size - 1)
        return (np.maximum(eq, floor * self._max_q[i_end]),
                np.maximum(ev, floor * self._max_v[i_end]))

    def applied_torque(self, t, q, v):
        """Joint torque (nv) the model applies at time ``t`` in state ``(q, v)``."""
        return self._pieces.applied_torque(t, self._model.joint_angles_batch(
            np.asarray(q, dtype=float)[None])[0], np.asarray(v, dtype=float))


@dataclass
class StepResult:
    """One step ahead (:meth:`Predictor.predict_step`).

    ``t`` end time; ``q`` (nq), ``v``, ``a``, ``tau`` (nv) at the end (NaN when ``success`` is
    False, ``message`` then says why); ``error_q``, ``error_v`` the estimated errors (module
    docstring); ``info`` the work counters. ``error_vector`` (2 nv): the signed error
    estimate in the chart centred on the end state, what ``predict_step(error0=...)`` of the
    next step of a chain continues.
    """

    t: float
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    success: bool
    message: str
    info: dict
    error_q: float
    error_v: float
    error_vector: np.ndarray


@dataclass
class StepBatch:
    """Result of :meth:`Predictor.predict_steps` (N rows).

    ``t`` (N) end times; ``q`` (N, nq), ``v``, ``a``, ``tau`` (N, nv) end states,
    accelerations and applied torques (NaN where ``success`` is False, ``message`` then says
    why); ``error_q``, ``error_v`` (N) estimated errors; ``info`` per-row arrays of the work
    counters and ``solve_time`` (s).
    """

    COUNTERS = ('steps', 'split_steps', 'rejected_steps', 'newton_iterations',
                'residual_evaluations', 'jacobian_evaluations', 'lu_decompositions',
                'failed_solves', 'restarts', 'tail_rejections')

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    success: np.ndarray
    message: list
    info: dict
    error_q: np.ndarray
    error_v: np.ndarray

    @classmethod
    def empty(cls, N, nq, nv):
        """Return a batch of N failed rows (NaN states and errors, zero counters)."""
        info = {key: np.zeros(N, dtype=int) for key in cls.COUNTERS}
        info['solve_time'] = np.zeros(N)
        return cls(np.zeros(N), np.full((N, nq), np.nan), np.full((N, nv), np.nan),
                   np.full((N, nv), np.nan), np.full((N, nv), np.nan),
                   np.zeros(N, dtype=bool), [''] * N, info, np.full(N, np.nan),
                   np.full(N, np.nan))

    def __len__(self):
        return self.t.size


@dataclass
class Feedforward:
    """Feed-forward torque over ``[t0, t0 + dt]`` that the predictor says reaches a target.

    ``coefficients`` (degree+1, n_act): ``tau(t) = sum_k coefficients[k] (t - t0)**k`` on the
    actuated joints (``model.joint_names`` order); ``tau0`` is its value at ``t0`` (what an
    effort controller sends now). ``mismatch_q`` / ``mismatch_v``: predicted end state minus
    target (rad or m, rad/s or m/s) after the solve.
    """

    coefficients: np.ndarray
    t0: float
    dt: float
    success: bool
    message: str
    mismatch_q: np.ndarray
    mismatch_v: np.ndarray
    iterations: int

    @property
    def tau0(self):
        """Torque at ``t0``."""
        return self.coefficients[0].copy()

    def __call__(self, t):
        """Torque on the actuated joints at time ``t``."""
        s = np.asarray(t, dtype=float) - self.t0
        return np.polynomial.polynomial.polyval(s, self.coefficients)
