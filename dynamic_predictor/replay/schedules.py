# SPDX-License-Identifier: Apache-2.0
"""The recorded inputs of a prediction: command entries and the input objects they make.

:class:`Inputs` keeps the command entries in effect inside the replay's window (a constant
command tuple ``(q_des, v_des, tau_ff, kp, kd)``, an effort vector, or a
:class:`~dynamic_predictor.inputs.CommandSpline` of a trajectory, each in effect from its time
until the next) and turns those in effect over ``[t0, t_end)`` into the inputs of a
prediction: a :class:`~dynamic_predictor.inputs.CommandSchedule` /
:class:`~dynamic_predictor.inputs.TorqueSchedule` (zero-order hold), piecewise-linear
:class:`~dynamic_predictor.inputs.PiecewisePolynomial` signals (``hold: first_order``), or one
CommandSpline spliced from a trajectory's spline and the entries around it.
"""

from bisect import bisect_right
from collections import deque
import math

import numpy as np

from dynamic_predictor.inputs import (CommandSchedule, CommandSpline, PiecewisePolynomial,
                                      TorqueSchedule)

from .intake import EPS_T, JOINT_TRAJECTORY

__all__ = ['Inputs', 'Unrepresentable', 'SplineInputs', 'constant_pieces', 'held_entries']


class Unrepresentable(Exception):
    """Inputs of one prediction that no input object describes (the prediction is skipped)."""


def _linear(times, values, after):
    """Return the first-order hold through ``(times, values)`` and then ``after``.

    A piecewise-linear signal; ``after``: ``(t, value)``, or None: the last value held.
    """
    T = [float(x) for x in times]
    V = [np.asarray(v, dtype=float) for v in values]
    if after is not None and after[0] > T[-1] + EPS_T:
        T.append(float(after[0]))
        V.append(np.asarray(after[1], dtype=float))
    keep_t, keep_v = [T[0]], [V[0]]
    for t, v in zip(T[1:], V[1:]):  # (equal times: the later value is the one in effect)
        if t <= keep_t[-1] + EPS_T:
            keep_v[-1] = v
        else:
            keep_t.append(t)
            keep_v.append(v)
    if len(keep_t) == 1:
        return PiecewisePolynomial.constant(keep_v[0], keep_t[0])
    breaks = np.array(keep_t)
    vals = np.array(keep_v)
    slopes = np.diff(vals, axis=0) / np.diff(breaks)[:, None]
    return PiecewisePolynomial(breaks, np.stack([vals[:-1], slopes], axis=1))


def constant_pieces(spline):
    """Return True when every set point of a CommandSpline is piecewise constant."""
    return all(pp is None or pp.degree == 0 for pp in spline.signals())


def held_entries(tc, origin_ns, t, n):
    """Return the pieces of a piecewise-constant TrajectoryCommand from ``t`` on.

    Command entries ``(time, (q_des, v_des, tau_ff, kp, kd))`` on the replay's axis (seconds
    since ``origin_ns``): the piece in effect at ``t``, then one entry per later break.
    """
    cmd = tc.command
    pps = cmd.signals()
    offset = (tc.start_ns - origin_ns) * 1e-9
    breaks = pps[0].breaks
    if not all(pp is None or pp.breaks is breaks or np.array_equal(pp.breaks, breaks)
               for pp in pps[1:]):  # (the pieces of all set points at the union of breaks)
        breaks = np.unique(np.concatenate([pp.breaks for pp in pps if pp is not None]))
    edges = breaks.tolist()
    zero = np.zeros(n)
    local = t - offset
    first = bisect_right(edges, local) - 1
    out = []
    for i in range(first, len(edges)):
        if i == first:
            x, when = local, t
        else:
            x = edges[i]
            if x <= local + EPS_T:
                continue
            when = x + offset
        vals = []
        for pp in pps:
            if pp is None:
                vals.append(zero)
            elif pp.breaks is breaks:
                vals.append(pp.outside[0] if i < 0 else pp.outside[1]
                            if i >= len(edges) - 1 else pp.coeffs[i, 0])
            else:
                vals.append(pp(x))
        out.append((when, (vals[0], vals[1], vals[2], cmd.kp, cmd.kd)))
    return out


class SplineInputs:
    """Inputs over a prediction that include a spline.

    ``parts``: the entries ``(t, spec)`` in effect, in time order (a spec is a command tuple
    or a CommandSpline).
    """

    __slots__ = ('parts',)

    def __init__(self, parts):
        self.parts = parts


def _splice(parts):
    """One CommandSpline of command parts ``(t_from, spec)``, each in effect until the next.

    A constant part is one constant piece; a spline part its pieces from ``t_from`` on
    (Taylor coefficients at each piece's start: exact for polynomials). Returns None when
    the parts' gains differ (a CommandSpline has fixed gains).
    """
    gains = [(p[1].kp, p[1].kd) if isinstance(p[1], CommandSpline) else (p[1][3], p[1][4])
             for p in parts]
    if any(not (np.array_equal(g[0], gains[0][0]) and np.array_equal(g[1], gains[0][1]))
           for g in gains):
        return None
    degree = max((pp.degree for _, spec in parts if isinstance(spec, CommandSpline)
                  for pp in spec.signals() if pp is not None), default=0)
    n = len(np.atleast_1d(gains[0][0]))
    signals = []
    for i in range(3):
        breaks, coeffs = [], []
        for k, (a, spec) in enumerate(parts):
            b = parts[k + 1][0] if k + 1 < len(parts) else math.inf
            if b <= a + EPS_T:
                continue
            if isinstance(spec, CommandSpline):
                pp = spec.signals()[i]
                if pp is None:
                    pts = [a]
                else:
                    pts = [a] + [x for x in pp.breaks if a + EPS_T < x < b - EPS_T]
                for x in pts:
                    breaks.append(x)
                    coeffs.append(np.zeros((degree + 1, n)) if pp is None
                                  else pp.taylor(x, degree))
            else:
                breaks.append(a)
                c = np.zeros((degree + 1, n))
                c[0] = spec[i]
                coeffs.append(c)
        last = parts[-1][1]
        end = breaks[-1] + 1.0
        if isinstance(last, CommandSpline) and last.signals()[i] is not None:
            end = max(end, float(last.signals()[i].breaks[-1]))
        breaks.append(end)
        signals.append(PiecewisePolynomial(np.array(breaks), np.array(coeffs)))
    return CommandSpline(signals[0], signals[1], signals[2], gains[0][0], gains[0][1])




class Inputs:
    """The command entries in effect inside the replay's window, and the inputs they make.

    ``window``: the replay's deque of samples (their efforts are the inputs of
    ``torque_source: effort``); ``counts``: the replay's counters (``unrepresentable_inputs``,
    ``hold_fallbacks``). ``kind``: ``'actuator'`` (set points) | ``'effort'``
    (Float64MultiArray) | None (none read); ``msgtype``: JointTrajectory when trajectories
    were read. Calling it, ``inputs(t0, t_end, t_at=None)`` returns ``(torque, command)``.
    """

    def __init__(self, config, model, window, counts):
        self.cfg = config
        self.nv = model.nv
        self.act_v = np.array([j.idx_v for j in model.joints], dtype=int)
        self.window = window
        self.counts = counts
        self.entries = deque()
        self.serial = 0
        self.kind = None
        self.msgtype = None
        self.cache = {}  # (first, last serial, snap time, after) -> schedule
        self.zero_command = tuple(np.zeros(len(model.joints)) for _ in range(5))

    def replace_from(self, t):
        """Drop the entries from ``t`` on (a command takes over at its time)."""
        while self.entries and self.entries[-1][0] >= t:
            self.entries.pop()

    def add(self, t, cmd):
        """Add an entry in effect from ``t``."""
        # (a constant command tuple, an effort vector, or a CommandSpline in effect from t)
        # entries carry a serial number: the schedule cache of __call__ is keyed by them
        self.serial += 1
        self.entries.append((t, cmd, self.serial))


    def rows(self, t0, t_end, t_at=None):
        """Return the inputs in effect over ``[t0, t_end)``, or None.

        ``(key, times, rows, after)``: ``times[0] = t0``; torque source ``effort``: ``rows``
        are joint torques (nv) held from each sample; ``command``: actuator commands
        ``(q_des, v_des, tau_ff, kp, kd)`` or effort commands (nv), the last one at or before
        ``t0`` (zeros -- actuator off -- when the first one comes later), then those inside;
        ``key`` names the commands (None for efforts). ``after``: the first input at or
        after ``t_end`` as ``(t, row)`` (the end of a first-order hold's last piece; None:
        none known), and the first row's own time replaces ``t0`` for a first-order hold.
        ``t_at``: inputs within 1 ns of it are put at ``t_at`` (a one step's end: the input
        starting there is in effect at the end, whatever the rounding of its time).
        """
        foh = self.cfg.hold == 'first_order'
        if self.cfg.torque_source == 'effort':
            times, rows, after = [], [], None
            for s in self.window:
                full = s.effort_full
                if full is None:  # (one array per sample: batches recognise it)
                    full = s.effort_full = np.zeros(self.nv)
                    full[self.act_v] = s.effort
                if s.t >= t_end - EPS_T:
                    after = (s.t, full)
                    break
                times.append(s.t)
                rows.append(full)
            return None, times, rows, after
        cmds = self.entries
        while len(cmds) >= 2 and cmds[1][0] <= t0 + EPS_T:
            cmds.popleft()
        if not cmds:
            return None
        # the commands in effect over [t0, t_end): the last one at or before t0, then those
        # inside; they are consecutive entries of the deque, named by their serial numbers
        first = last = None
        after = None
        for t, cmd, serial in cmds:
            if t >= t_end - EPS_T:
                after = (t, cmd)
                break
            if first is None or t <= t0 + EPS_T:
                first = serial
            last = serial
        if first is None:
            return None
        zero = self.zero_command if self.kind == 'actuator' else np.zeros(self.nv)
        rows, times = [], []
        snapped = None
        spline = False
        for t, cmd, serial in cmds:
            if serial > last:
                break
            if serial < first:
                continue
            spline = spline or isinstance(cmd, CommandSpline)
            if t <= t0 + EPS_T:
                rows, times = [cmd], [t if foh else t0]
            else:
                if not rows:  # first command inside the interval: actuator off before it
                    rows.append(zero)
                    times.append(t0)
                if t_at is not None and abs(t - t_at) <= EPS_T:
                    t = snapped = t_at
                rows.append(cmd)
                times.append(t)
        if spline:  # (a trajectory's spline among them: no zero-order hold)
            return (first, last, None, 'spline'), times, rows, SplineInputs(
                list(zip([max(x, t0) for x in times], rows)))
        key = (first, last, snapped, None if after is None or not foh else after[0])
        return key, times, rows, after

    def schedule(self, sel):
        """Return ``(torque, command)`` inputs of :meth:`rows`' selection."""
        _, times, rows, after = sel
        if isinstance(after, SplineInputs):
            command = _splice(after.parts)
            if command is None:  # (actuator off, then a trajectory: gains change inside)
                self.counts['unrepresentable_inputs'] += 1
                raise Unrepresentable
            return None, command
        effort = self.cfg.torque_source == 'effort' or self.kind == 'effort'
        if self.cfg.hold == 'first_order' and self.msgtype != JOINT_TRAJECTORY:
            if effort:
                return _linear(times, rows, after), None
            cols = list(zip(*rows))
            kp, kd = np.array(cols[3]), np.array(cols[4])
            if after is not None:
                kp = np.vstack([kp, after[1][3]])
                kd = np.vstack([kd, after[1][4]])
            if np.all(kp == kp[0]) and np.all(kd == kd[0]):  # (a spline has fixed gains)
                a = None if after is None else (after[0], after[1][:3])

                def signal(i):
                    return _linear(times, cols[i], None if a is None else (a[0], a[1][i]))

                return None, CommandSpline(signal(0), signal(1), signal(2), kp[0], kd[0])
            self.counts['hold_fallbacks'] += 1  # gains change inside: held commands
        if effort:
            return TorqueSchedule(times, rows), None
        cols = list(zip(*rows))
        return None, CommandSchedule(times, *[np.array(c) for c in cols])

    def __call__(self, t0, t_end, t_at=None):
        """Return the ``(torque, command)`` inputs over ``[t0, t_end)`` (cached by entries)."""
        if self.cfg.torque_source == 'zero':
            return None, None
        sel = self.rows(t0, t_end, t_at)
        if sel is None:
            return None, None
        key = sel[0]
        cache = self.cache
        if key is not None and key in cache:
            # the same commands as at an earlier prediction: its schedule, whose first time
            # is that prediction's start (earlier) -- the same inputs at every t >= t0
            return cache[key]
        inputs = self.schedule(sel)
        if key is not None:
            if len(cache) >= 4:  # (one step and horizon alternate: a few are enough)
                del cache[next(iter(cache))]
            cache[key] = inputs
        return inputs

