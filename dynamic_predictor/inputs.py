# SPDX-License-Identifier: Apache-2.0
"""Inputs over a prediction: applied torques and actuator commands as functions of time.

Both the node (latest input held) and the replay harness (recorded inputs, zero-order hold over
each sample interval) describe what the model applies with these two classes, so that every
predictor sees the same thing. A schedule is piecewise constant between its sample times and
exposes those times as :meth:`breakpoints`: a predictor must not let one Taylor step straddle
a breakpoint (the input is not smooth there).

The actuator model is, per actuated joint,
``tau = tau_ff + kp * (q_des - q) + kd * (v_des - v)``.
No ROS here.
"""

from bisect import bisect_right
from dataclasses import dataclass
import math

import numpy as np


def _as_2d(values, m, name):
    arr = np.atleast_2d(np.asarray(values, dtype=float))
    if arr.shape[0] != m:
        raise ValueError(f'{name}: {arr.shape[0]} rows for {m} sample times')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name}: non-finite values')
    return arr


class _Schedule:
    """Zero-order hold over sample times ``times`` (sorted); before the first: the first value."""

    def _setup(self, times):
        self.times = np.asarray(times, dtype=float).reshape(-1)
        if self.times.size == 0:
            raise ValueError('a schedule needs at least one sample')
        if np.any(np.diff(self.times) < 0.0):
            raise ValueError('schedule times must be non-decreasing')

    def _index(self, t):
        return max(int(np.searchsorted(self.times, t, side='right')) - 1, 0)

    def breakpoints(self, t0, t1):
        """Sample times strictly inside ``(t0, t1)``: where the input may jump."""
        lo = np.searchsorted(self.times, t0, side='right')
        hi = np.searchsorted(self.times, t1, side='left')
        return self.times[lo:hi]


@dataclass(init=False)
class TorqueSchedule(_Schedule):
    """Joint torques held constant from each sample time to the next (shape (m, n))."""

    times: np.ndarray
    values: np.ndarray

    def __init__(self, times, values):
        self._setup(times)
        self.values = _as_2d(values, self.times.size, 'torque')

    @classmethod
    def constant(cls, value, t0=0.0):
        """Return a torque held at ``value`` for all times."""
        return cls([t0], [np.asarray(value, dtype=float)])

    def __call__(self, t):
        """Torque at time ``t``."""
        return self.values[self._index(t)]


@dataclass(init=False)
class CommandSchedule(_Schedule):
    """Actuator commands (q_des, v_des, tau_ff, kp, kd per actuated joint), zero-order hold."""

    times: np.ndarray
    q_des: np.ndarray
    v_des: np.ndarray
    tau_ff: np.ndarray
    kp: np.ndarray
    kd: np.ndarray

    def __init__(self, times, q_des, v_des, tau_ff, kp, kd):
        self._setup(times)
        m = self.times.size
        self.q_des = _as_2d(q_des, m, 'q_des')
        n = self.q_des.shape[1]
        self.v_des = _as_2d(v_des, m, 'v_des')
        self.tau_ff = _as_2d(tau_ff, m, 'tau_ff')
        self.kp = _as_2d(kp, m, 'kp')
        self.kd = _as_2d(kd, m, 'kd')
        for name in ('v_des', 'tau_ff', 'kp', 'kd'):
            if getattr(self, name).shape[1] != n:
                raise ValueError(f'{name}: {getattr(self, name).shape[1]} joints, q_des has {n}')

    @classmethod
    def hold(cls, q_des, v_des, tau_ff, kp, kd, t0=0.0):
        """Return one command held for all times."""
        return cls([t0], [q_des], [v_des], [tau_ff], [kp], [kd])

    def __call__(self, t):
        """Return ``(q_des, v_des, tau_ff, kp, kd)`` in effect at time ``t``."""
        i = self._index(t)
        return self.q_des[i], self.v_des[i], self.tau_ff[i], self.kp[i], self.kd[i]

    def torque(self, t, q, v):
        """Actuator torque for joint positions ``q`` and rates ``v`` (actuated joints) at ``t``."""
        q_des, v_des, tau_ff, kp, kd = self(t)
        return tau_ff + kp * (q_des - q) + kd * (v_des - v)


class FunctionCommand:
    """Smooth actuator command: ``q_des(t)``, ``v_des(t)``, ``tau_ff(t)`` callables, fixed gains.

    Each callable returns an array over the actuated joints (or is None: zero). Callables
    written with the core's jet functions (:mod:`dynamic_predictor.core.jets`) give exact
    Taylor coefficients to the predictor; others are interpolated on each step.
    """

    def __init__(self, q_des=None, v_des=None, tau_ff=None, kp=0.0, kd=0.0, n=None):
        self.q_des_fn, self.v_des_fn, self.tau_ff_fn = q_des, v_des, tau_ff
        if n is None:
            for fn in (q_des, v_des, tau_ff):
                if fn is not None:
                    n = np.asarray(fn(0.0)).size
                    break
        if n is None:
            raise ValueError('give the number of joints n when no signal is given')
        self.n = int(n)
        self.kp = np.broadcast_to(np.asarray(kp, dtype=float), (self.n,)).copy()
        self.kd = np.broadcast_to(np.asarray(kd, dtype=float), (self.n,)).copy()

    def signals(self):
        """Return the ``(q_des, v_des, tau_ff)`` callables (None where absent)."""
        return self.q_des_fn, self.v_des_fn, self.tau_ff_fn

    def __call__(self, t):
        """Return ``(q_des, v_des, tau_ff, kp, kd)`` at time ``t``."""
        zero = np.zeros(self.n)
        vals = [zero if fn is None else np.asarray(fn(t), dtype=float)
                for fn in self.signals()]
        return vals[0], vals[1], vals[2], self.kp, self.kd

    def torque(self, t, q, v):
        """Actuator torque for joint positions ``q`` and rates ``v`` at ``t``."""
        q_des, v_des, tau_ff, kp, kd = self(t)
        return tau_ff + kp * (q_des - q) + kd * (v_des - v)


def _gains(gain, n):
    """One gain per joint (a copy): ``gain`` a scalar or ``n`` values."""
    gain = np.asarray(gain, dtype=float)
    if gain.shape == (n,):
        return gain.copy()
    return np.broadcast_to(gain, (n,)).copy()


def _horner(c, s):
    """``sum_k c[k] s**k`` by Horner's rule; ``s`` a float or a Taylor jet."""
    out = c[-1]
    for k in range(c.shape[0] - 2, -1, -1):
        out = out * s + c[k]
    return out


class PiecewisePolynomial:
    """``n`` signals, each a polynomial on every piece between consecutive breaks.

    ``breaks`` (m+1,) strictly increasing; ``coeffs`` (m, d+1, n) in the power basis of each
    piece's own origin: on ``[breaks[i], breaks[i+1])`` the value is
    ``sum_k coeffs[i, k] (t - breaks[i])**k``. Before ``breaks[0]`` the value at ``breaks[0]``
    is held and after ``breaks[-1]`` the value at ``breaks[-1]`` (``outside``: a pair of (n,)
    values held instead; a derivative is zero there). Right-continuous at every break.
    Evaluation accepts floats and Taylor jets (:class:`dynamic_predictor.core.Jet`, whose
    constant term picks the piece), so a predictor gets exact Taylor coefficients. No ROS.
    """

    def __init__(self, breaks, coeffs, outside=None):
        # (checks as ndarray methods: a trajectory message builds three of these, the replay
        # one per recorded message)
        breaks = np.asarray(breaks, dtype=float).reshape(-1)
        coeffs = np.asarray(coeffs, dtype=float)
        if coeffs.ndim == 2:
            coeffs = coeffs[:, :, None]
        if breaks.size < 2 or coeffs.ndim != 3 or coeffs.shape[0] != breaks.size - 1:
            raise ValueError('need m + 1 breaks and coefficients of shape (m, degree + 1, n)')
        if not (np.isfinite(breaks).all() and np.isfinite(coeffs).all()):
            raise ValueError('breaks and coefficients must be finite')
        if not (breaks[1:] > breaks[:-1]).all():
            raise ValueError('breaks must be strictly increasing')
        self.breaks = breaks
        self.coeffs = coeffs
        if outside is None:
            outside = (coeffs[0, 0], _horner(coeffs[-1], breaks[-1] - breaks[-2]))
        n = coeffs.shape[2]
        lo, hi = (np.asarray(v, dtype=float).reshape(1, -1) for v in outside)
        if lo.shape != (1, n) or hi.shape != (1, n) or not (
                np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise ValueError(f'outside values must be two finite arrays of {n}')
        self._outside = (lo, hi)

    @classmethod
    def _checked(cls, breaks, coeffs, lo, hi):
        """Build from arrays the caller has checked: what ``__init__`` would test holds.

        ``breaks`` (m+1,) float, finite, strictly increasing; ``coeffs`` (m, d+1, n) float,
        finite; ``lo``, ``hi`` (n,) finite (the values held outside). For
        :func:`dynamic_predictor.trajectory_command.trajectory_command`, which validates every
        number of a message before it builds the set points of a held trajectory.
        """
        self = cls.__new__(cls)
        self.breaks, self.coeffs = breaks, coeffs
        self._outside = (lo.reshape(1, -1), hi.reshape(1, -1))
        return self

    @property
    def n(self):
        """Number of signals."""
        return self.coeffs.shape[2]

    @property
    def outside(self):
        """The values held before the first and after the last break, ((n,), (n,))."""
        return self._outside[0][0], self._outside[1][0]

    @property
    def degree(self):
        """Polynomial degree of the pieces."""
        return self.coeffs.shape[1] - 1

    @classmethod
    def constant(cls, value, t0=0.0, t1=None):
        """One value for all times."""
        value = np.asarray(value, dtype=float).reshape(1, 1, -1)
        return cls([t0, t0 + 1.0 if t1 is None else t1], value)

    @classmethod
    def from_ppoly(cls, pp):
        """From ``scipy.interpolate.PPoly`` (e.g. a ``CubicSpline``): same pieces, same values.

        SciPy stores ``c`` (degree + 1, m, ...) highest power first; signals beyond the
        first axis are flattened. SciPy extrapolates outside the breaks, this class holds the
        end values there.
        """
        c = np.asarray(pp.c, dtype=float)
        c = c.reshape(c.shape[0], c.shape[1], -1)[::-1]     # (d+1, m, n), lowest first
        return cls(np.asarray(pp.x, dtype=float), np.transpose(c, (1, 0, 2)))

    def _piece(self, t):
        """``(origin, coefficients)`` of the piece in effect at ``t`` (a float)."""
        i = bisect_right(self.breaks, t)
        if i == 0:
            return self.breaks[0], self._outside[0]
        if i >= self.breaks.size:
            return self.breaks[-1], self._outside[1]
        return self.breaks[i - 1], self.coeffs[i - 1]

    def __call__(self, t):
        """Values at ``t`` (n,), for a float or a Taylor jet."""
        if hasattr(t, 'c'):                          # a jet: one series per signal
            origin, c = self._piece(float(t.c.reshape(t.c.shape[0], -1)[0, 0]))
            s = t - origin
            if s.c.ndim == 1:
                s = type(t)(np.repeat(s.c[:, None], self.n, axis=1))
            return _horner(c, s)
        origin, c = self._piece(float(t))
        return _horner(c, t - origin)

    def derivative(self):
        """Return the time derivative (one degree less, on the same pieces)."""
        d = self.degree
        zero = np.zeros(self.n)
        if d == 0:
            return PiecewisePolynomial(self.breaks, np.zeros_like(self.coeffs), (zero, zero))
        k = np.arange(1, d + 1)[None, :, None]
        return PiecewisePolynomial(self.breaks, self.coeffs[:, 1:] * k, (zero, zero))

    def shifted(self, offset):
        """Return the same signals on a time axis whose origin is ``offset`` s earlier.

        The value at ``t + offset`` of the result is the value at ``t`` of this one (the
        coefficients are local to each piece, so only the breaks move).
        """
        return PiecewisePolynomial(self.breaks + float(offset), self.coeffs, self.outside)

    def breakpoints(self, t0, t1):
        """Return the breaks strictly inside ``(t0, t1)``: where a derivative may jump."""
        lo = np.searchsorted(self.breaks, t0, side='right')
        hi = np.searchsorted(self.breaks, t1, side='left')
        return self.breaks[lo:hi]

    def taylor(self, t, order):
        """Taylor coefficients (order+1, n) at ``t`` of the piece in effect at ``t``."""
        origin, c = self._piece(float(t))
        s = float(t) - origin
        out = np.zeros((order + 1, self.n))
        d = c.shape[0] - 1
        for j in range(min(order, d) + 1):           # j-th Taylor coefficient at origin + s
            acc = np.zeros(self.n)
            for k in range(j, d + 1):
                acc += math.comb(k, j) * c[k] * s ** (k - j)
            out[j] = acc
        return out


class CommandSpline:
    """Actuator command whose set points are polynomials in time (a trajectory command).

    ``q_des``, ``tau_ff``: :class:`PiecewisePolynomial` over the actuated joints (``tau_ff``
    None: zero); ``v_des``: likewise, default the time derivative of ``q_des`` (what a
    trajectory controller tracks); ``kp``, ``kd``: gains, one value per joint (fixed).
    The actuator model is ``tau_ff + kp (q_des - q) + kd (v_des - v)``, as for
    :class:`CommandSchedule`. A predictor must not let a step straddle one of
    :meth:`breakpoints`.
    """

    def __init__(self, q_des, v_des=None, tau_ff=None, kp=0.0, kd=0.0):
        if not isinstance(q_des, PiecewisePolynomial):
            raise TypeError('q_des must be a PiecewisePolynomial')
        self.n = q_des.n
        self.q_des_pp = q_des
        self.v_des_pp = q_des.derivative() if v_des is None else v_des
        self.tau_ff_pp = tau_ff
        for name, pp in (('v_des', self.v_des_pp), ('tau_ff', self.tau_ff_pp)):
            if pp is not None and (not isinstance(pp, PiecewisePolynomial) or pp.n != self.n):
                raise ValueError(f'{name} must be a PiecewisePolynomial over {self.n} joints')
        self.kp = _gains(kp, self.n)
        self.kd = _gains(kd, self.n)
        if not (np.isfinite(self.kp).all() and np.isfinite(self.kd).all()):
            raise ValueError('gains must be finite')

    def signals(self):
        """Return the ``(q_des, v_des, tau_ff)`` callables (None where absent)."""
        return self.q_des_pp, self.v_des_pp, self.tau_ff_pp

    def shifted(self, offset):
        """Return the same command on a time axis whose origin is ``offset`` s earlier."""
        tau = None if self.tau_ff_pp is None else self.tau_ff_pp.shifted(offset)
        return CommandSpline(self.q_des_pp.shifted(offset), self.v_des_pp.shifted(offset), tau,
                             self.kp, self.kd)

    def breakpoints(self, t0, t1):
        """Return the breaks of any set point strictly inside ``(t0, t1)``."""
        pts = [pp.breakpoints(t0, t1) for pp in self.signals() if pp is not None]
        return np.unique(np.concatenate(pts)) if pts else np.zeros(0)

    def __call__(self, t):
        """Return ``(q_des, v_des, tau_ff, kp, kd)`` at time ``t``."""
        tau = np.zeros(self.n) if self.tau_ff_pp is None else self.tau_ff_pp(t)
        return self.q_des_pp(t), self.v_des_pp(t), tau, self.kp, self.kd

    def torque(self, t, q, v):
        """Actuator torque for joint positions ``q`` and rates ``v`` at ``t``."""
        q_des, v_des, tau_ff, kp, kd = self(t)
        return tau_ff + kp * (q_des - q) + kd * (v_des - v)
