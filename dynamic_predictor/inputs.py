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

from dataclasses import dataclass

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
