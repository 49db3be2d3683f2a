# SPDX-License-Identifier: Apache-2.0
"""What the engine applies: the inputs of a prediction as polynomial pieces.

The residual of the robot step is (see :mod:`dynamic_predictor.model.kernel`)

    E = RNEA(q, v, a) + (k + kp) q + (d + kd) v - B(t),
    B = tau_ff + kp q_des + kd v_des + k q_rest + tau_ext,

so every input reaches the engine as the state-independent torque ``B(t)`` and the feedback
terms ``k + kp``, ``d + kd``, constant on each piece between breaks (sample times of a
schedule, breaks of a spline); ``A = B - k q_rest`` is what the actuators and external forces
apply (the output ``tau = A - kp q - kd v``). The model's own gains act where no command
does (``RobotModel.kp``, ``kd`` about a zero set point). Nothing here changes the model.

Input kinds (:mod:`dynamic_predictor.inputs`): ``torque`` -- ``None``, a ``TorqueSchedule``
(zero-order hold), a ``PiecewisePolynomial``, a SciPy ``PPoly``/``CubicSpline``, or any
callable ``torque(t) -> (nv,)``; ``command`` -- ``None``, a ``CommandSchedule``, a
``CommandSpline`` or a ``FunctionCommand``. Pieces carry exact polynomial coefficients; a
callable is evaluated by the engine once per step through :class:`StepSeries` -- on a Taylor
jet when it accepts one (exact coefficients), else interpolated at Chebyshev points of the
step.
"""

from bisect import bisect_left, bisect_right
import math
import numpy as np

from dynamic_predictor.core import Jet
from dynamic_predictor.inputs import (CommandSchedule, CommandSpline, FunctionCommand,
                                      PiecewisePolynomial, TorqueSchedule)

__all__ = ['InputPieces', 'StepSeries', 'encode_inputs', 'BREAK_MERGE', 'MAX_PIECES']

BREAK_MERGE = 1e-12     # breaks closer than this (relative to max(1, |t|)) are one break
MAX_PIECES = 1_000_000  # guard against a schedule with absurdly many samples


class InputPieces:
    """The engine's view of a prediction's inputs.

    Breaks (m+1) and per piece ``B``, ``A`` (m, rows, nv), ``stiffness``, ``damping``, ``kp``,
    ``kd`` (m, nv); ``extra``: a :class:`StepSeries` of the callable inputs, or None. The last
    piece starts at the end of the prediction: the inputs in effect there.
    """

    __slots__ = ('breaks', 'B', 'A', 'stiffness', 'damping', 'kp', 'kd', 'extra')

    def __init__(self, breaks, B, A, stiffness, damping, kp, kd, extra=None):
        self.breaks, self.B, self.A = breaks, B, A
        self.stiffness, self.damping, self.kp, self.kd = stiffness, damping, kp, kd
        self.extra = extra

    def applied_torque(self, t, q_joint, v):
        """Torque the model applies at time ``t`` for joint coordinates ``q_joint`` (nv)."""
        i = max(min(bisect_right(self.breaks, t) - 1, len(self.B) - 1), 0)
        s = t - self.breaks[i]
        tau = np.zeros(self.B.shape[2])
        for k in range(self.A.shape[1] - 1, -1, -1):
            tau = tau * s + self.A[i, k]
        tau -= self.kp[i] * q_joint + self.kd[i] * v
        if self.extra is not None:
            tau += self.extra.value(t)
        return tau


def _series(fun, t0, h, order, n):
    """Taylor coefficients in ``t - t0`` of ``fun`` over ``[t0, t0 + h]``, shape (order+1, n).

    A callable that accepts a jet gives its exact coefficients; otherwise it is interpolated
    at ``order + 1`` Chebyshev points of the step (for a smooth input the interpolation error
    is of the order of its ``order + 1``-th derivative times ``h**(order+1)/(order+1)!``).
    """
    c = np.zeros(order + 1)
    c[0] = t0
    if order >= 1:
        c[1] = 1.0
    try:
        out = fun(Jet(c))
        if isinstance(out, Jet):
            coeffs = np.asarray(out.c, dtype=float)
        else:
            coeffs = np.stack([o.c if isinstance(o, Jet) else
                               np.r_[float(o), np.zeros(order)] for o in out], axis=1)
        if coeffs.shape == (order + 1, n) and np.all(np.isfinite(coeffs)):
            return coeffs
    except (TypeError, ValueError, AttributeError, IndexError):
        pass
    if h <= 0.0 or order == 0:
        return np.asarray(fun(t0), dtype=float).reshape(1, n)[:order + 1]
    m = order + 1
    nodes = 0.5 * h * (1.0 - np.cos(np.pi * (np.arange(m) + 0.5) / m))
    vals = np.array([np.asarray(fun(t0 + s), dtype=float).reshape(n) for s in nodes])
    return np.linalg.solve(np.vander(nodes, m, increasing=True), vals)


class StepSeries:
    """The callable inputs of a prediction, evaluated by the engine once per step.

    ``__call__(t, h, order)`` returns the Taylor coefficients (order+1, nv) of their
    contribution to ``B`` over ``[t, t + h]`` (the same contribution to the applied torque):
    a torque callable, and a ``FunctionCommand``'s ``tau_ff + kp q_des + kd v_des``.
    """

    def __init__(self, nv, act, torque=None, command=None):
        self.nv, self.act = nv, act
        self.torque, self.command = torque, command

    def __call__(self, t, h, order):
        """Return the coefficients (order+1, nv) over ``[t, t + h]``."""
        out = np.zeros((order + 1, self.nv))
        if self.torque is not None:
            out += _series(self.torque, t, h, order, self.nv)
        cmd = self.command
        if cmd is not None:
            na = self.act.size
            for fn, gain in zip(cmd.signals(), (cmd.kp, cmd.kd, None)):
                if fn is not None:
                    s = _series(fn, t, h, order, na)
                    out[:, self.act] += s if gain is None else gain * s
        if not np.all(np.isfinite(out)):
            raise ValueError(f'an input callable returned non-finite values at t={t:.6g}')
        return out

    def value(self, t):
        """Return the contribution at time ``t`` (nv)."""
        return self(t, 0.0, 0)[0]


def _breaks(t0, t1, times_list):
    """Sorted breaks ``t0 < ... < t1`` from the inputs' times strictly inside (t0, t1)."""
    pts = [t0, t1]
    for times in times_list:
        lo = bisect_right(times, t0)
        hi = bisect_left(times, t1)
        pts.extend(times[lo:hi])
    if len(pts) == 2:                   # no input changes inside: one piece (a held input)
        return np.array([t0, t1], dtype=float)
    pts = np.unique(np.asarray(pts, dtype=float))
    keep = [pts[0]]
    for p in pts[1:]:
        if p - keep[-1] > BREAK_MERGE * max(1.0, abs(p)):
            keep.append(p)
    keep[-1] = t1
    if len(keep) - 1 > MAX_PIECES:
        raise ValueError(f'{len(keep) - 1} input pieces over the horizon: too many')
    return np.asarray(keep)


def _right(T):
    """Return ``T`` nudged by the break merge tolerance.

    A sample time within it of a piece start (rounding of sums of steps) counts as reached
    there, as the engine's own break test does.
    """
    return T + BREAK_MERGE * np.maximum(1.0, np.abs(T))


def _held_index(times, T):
    """Index of the sample in effect at each time of ``T`` (zero-order hold)."""
    return np.maximum(np.searchsorted(times, _right(T), side='right') - 1, 0)


def _pp_rows(pp, T, rows):
    """Taylor coefficients (len(T), rows, n) of a PiecewisePolynomial at the times ``T``."""
    d = pp.degree
    # the piece in effect at each time (right-continuous, breaks merged as the engine does),
    # outside the breaks the held values
    i = np.searchsorted(pp.breaks, _right(T), side='right')
    inside = (i > 0) & (i < pp.breaks.size)
    k = np.clip(i - 1, 0, pp.coeffs.shape[0] - 1)
    c = pp.coeffs[k].copy()                                  # (N, d+1, n)
    head, tail = pp.outside
    c[i == 0] = 0.0
    c[i == 0, 0] = head
    c[i >= pp.breaks.size] = 0.0
    c[i >= pp.breaks.size, 0] = tail
    s = np.where(inside, T - pp.breaks[k], 0.0)              # (N,)
    # re-expansion about T: out[j] = sum_k C(k, j) c[k] s^(k - j)
    J = np.arange(rows)[:, None]
    K = np.arange(d + 1)[None, :]
    binom = np.array([[math.comb(kk, jj) if kk >= jj else 0 for kk in range(d + 1)]
                      for jj in range(rows)], dtype=float)
    powers = np.where(K >= J, s[:, None, None] ** np.maximum(K - J, 0), 0.0)  # (N, rows, d+1)
    return np.einsum('jk,njk,nkc->njc', binom, powers, c)


def encode_inputs(model, act, t0, t1, torque=None, command=None):
    """Return the :class:`InputPieces` of ``torque`` and ``command`` over ``[t0, t1]``.

    ``act``: velocity indices of the actuated joints (``model.joint_names`` order). Raises
    ``TypeError``/``ValueError`` for an input of the wrong kind or size.
    """
    nv = model.nv
    na = act.size
    if torque is not None and hasattr(torque, 'c') and hasattr(torque, 'x') \
            and not isinstance(torque, PiecewisePolynomial):
        torque = PiecewisePolynomial.from_ppoly(torque)   # scipy.interpolate.PPoly
    times = []
    callable_torque = None
    if isinstance(torque, TorqueSchedule):
        if torque.values.shape[1] != nv:
            raise ValueError(f'torque has {torque.values.shape[1]} entries, the model {nv}')
        times.append(torque.times)
    elif isinstance(torque, PiecewisePolynomial):
        if torque.n != nv:
            raise ValueError(f'torque has {torque.n} entries, the model {nv}')
        times.append(torque.breaks)
    elif torque is not None:
        if not callable(torque):
            raise TypeError('torque must be None, a TorqueSchedule, a PiecewisePolynomial, a '
                            'SciPy PPoly or a callable')
        callable_torque = torque
    callable_command = None
    if command is not None:
        if isinstance(command, CommandSchedule):
            n_cmd = command.q_des.shape[1]
            times.append(command.times)
        elif isinstance(command, CommandSpline):
            n_cmd = command.n
            for pp in command.signals():
                if pp is not None:
                    times.append(pp.breaks)
        elif isinstance(command, FunctionCommand):
            n_cmd = command.n
            callable_command = command
        else:
            raise TypeError('command must be a CommandSchedule, a CommandSpline or a '
                            'FunctionCommand')
        if n_cmd != na:
            raise ValueError(f'command has {n_cmd} joints, the model {na}')
    breaks = _breaks(t0, t1, times)
    # one more piece from t1 on: what applies at t1 itself (right-continuous inputs, as
    # everywhere else); the engine never steps into it, its outputs at t1 read it
    breaks = np.append(breaks, t1 + max(1.0, t1 - t0))
    T = breaks[:-1]
    m = T.size
    rows = 1
    if isinstance(torque, PiecewisePolynomial):
        rows = max(rows, torque.degree + 1)
    if isinstance(command, CommandSpline):
        rows = max([rows] + [pp.degree + 1 for pp in command.signals() if pp is not None])
    kp = np.empty((m, nv))
    kp[:] = model.kp
    kd = np.empty((m, nv))
    kd[:] = model.kd
    A = np.zeros((m, rows, nv))
    if isinstance(command, CommandSchedule):
        i = _held_index(command.times, T)
        kp[:, act] = command.kp[i]
        kd[:, act] = command.kd[i]
        A[:, 0, act] = (command.tau_ff[i] + command.kp[i] * command.q_des[i]
                        + command.kd[i] * command.v_des[i])
    elif isinstance(command, CommandSpline):
        kp[:, act] = command.kp
        kd[:, act] = command.kd
        q_des, v_des, tau_ff = command.signals()
        A[:, :, act] = command.kp * _pp_rows(q_des, T, rows) + \
            command.kd * _pp_rows(v_des, T, rows)
        if tau_ff is not None:
            A[:, :, act] += _pp_rows(tau_ff, T, rows)
    elif isinstance(command, FunctionCommand):
        kp[:, act] = command.kp
        kd[:, act] = command.kd
    if isinstance(torque, TorqueSchedule):
        A[:, 0] += np.asarray(torque.values, dtype=float)[_held_index(torque.times, T)]
    elif isinstance(torque, PiecewisePolynomial):
        A += _pp_rows(torque, T, rows)
    B = A.copy()
    B[:, 0] += model.stiffness * model.rest_position
    extra = None
    if callable_torque is not None or callable_command is not None:
        extra = StepSeries(nv, act, callable_torque, callable_command)
    if (torque is not None or command is not None) and not (
            np.isfinite(A).all() and np.isfinite(kp).all() and np.isfinite(kd).all()):
        raise ValueError('inputs contain NaN or Inf')
    return InputPieces(breaks, B, A, model.stiffness + kp, model.damping + kd, kp, kd, extra)

