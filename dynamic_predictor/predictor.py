# SPDX-License-Identifier: Apache-2.0
"""The robot predictor: the HOP step of :mod:`dynamic_predictor.core` on robot models.

The state of a step is the robot's chart position ``x`` and chart velocity ``v`` (see
:mod:`dynamic_predictor.model.chart`: ``dx/dt = v`` exactly, joint angles and, for a
free-flyer, three translations and three X-Y-Z rotations of the base in the frame of the
chart centre). The ODE residual is the inverse-dynamics torque residual

    E(t) = RNEA(q(x), v, dv/dt) + k (q - q_rest) + d v - tau_act(t) - tau(t)

computed with its Taylor coefficients and their exact sensitivities by the compiled kernel
(:class:`dynamic_predictor.model.TaylorKernel`, patent US 9,260,147 Appendix I). Newton varies
only the velocity free parameters: the position polynomial follows by the pairing formula
(Eqs. 36/39) inside :class:`dynamic_predictor.core.HOPSolver`.

Inputs (:mod:`dynamic_predictor.inputs`) enter the series exactly:

* ``torque``: a :class:`~dynamic_predictor.inputs.TorqueSchedule` (piecewise constant), or any
  callable ``torque(t) -> (nv,)``. A callable written with ordinary arithmetic and the core's
  ``sin``/``cos``/``exp``... is evaluated on a Taylor jet, giving its exact coefficients;
  one that only accepts floats is interpolated at Chebyshev points of each step.
* ``command``: a :class:`~dynamic_predictor.inputs.CommandSchedule` over the actuated joints
  (actuator model ``tau_ff + kp (q_des - q) + kd (v_des - v)``); the gains of the command
  replace the model's while it applies.

Schedules are piecewise constant: a step never straddles one of their sample times; the
solver restarts there (start derivatives by the inverse procedure, patent Sec. 3), because
the state's derivatives jump with the input.

Contact and fixed steps. The contact law (:mod:`dynamic_predictor.model.contact`) is analytic,
but its softplus / sigmoid of ``x = delta / eps`` have complex poles at ``x = +-i pi``: the
Taylor series in time of the contact force converges only within
``r = eps sqrt(x0^2 + pi^2) / |d delta/dt|`` of a step start (``x0`` the start's argument; at
touch-down ``eps pi / v``, 0.36 ms for eps = 0.1 mm at 0.87 m/s), and the regularised friction
within ``sqrt(|v_t|^2 + v_eps^2) / |d v_t/dt|``. A fixed step near or beyond that radius is
inaccurate whether or not Newton converges. With ``config.contact_limit`` (default) every fixed
step of a contact model first asks the contact step limiter
(:mod:`dynamic_predictor.contact_limiter`) for the smallest radius over the contact points in
the coming interval (positions, velocities and the exact step-start acceleration of the
points) and is taken as ``2**k`` equal sub-steps with ``h / 2**k <= RHO r``; both engines take
the same sub-steps (:meth:`Predictor._limited_step`); they are dense output and samples of the
trajectory like the sub-steps of the split-on-failure fallback, and the grid of fixed steps is
unchanged. ``Trajectory.info``: ``contact_limited_steps`` (fixed steps sub-stepped) and
``contact_substeps`` (their sub-steps). Measured (test/test_contact_fixed_step.py): solo12 at
fixed 1 ms, p2q3g2, stand 2.2e-4 -> 2.0e-10 and trot (fails without) 3.9e-7 m/rad; models
without contact take the code path of before, bitwise.
"""

from bisect import bisect_left, bisect_right
from dataclasses import dataclass
import time

import numpy as np

from dynamic_predictor.compiled_stepper import (STEP_LIMIT_MARGIN, CompiledStepper, _fresh_impl,
                                                ineligibility)
from dynamic_predictor.contact_limiter import ContactStepLimiter
from dynamic_predictor.core import HOPSolver, Jet
from dynamic_predictor.core.hop import newton_tolerance, RECOMPUTE_RATE
from dynamic_predictor.core.newton import EPS
from dynamic_predictor.core.models import ResidualModel
from dynamic_predictor.inputs import (CommandSchedule, CommandSpline, FunctionCommand,
                                      TorqueSchedule)

__all__ = ['Predictor', 'PredictorConfig', 'Trajectory', 'PredictionError', 'StepBatch']

MAX_CHART_ANGLE = 1.0      # rad: re-centre the floating-base chart beyond this base rotation
BREAKPOINT_MERGE = 1e-12   # s: breakpoints closer than this to a segment end are merged
MAX_SEGMENTS = 1_000_000   # guard against a schedule with absurdly many samples
FAST_STEP_RTOL = 1e-9      # predict_step: dt up to config.step (1 + this) is one fixed step
LIMITER_SEGMENT_TOL = 1e-9  # a segment longer than (1 + this) x the fixed step holds more steps
ENGINES = ('auto', 'compiled', 'python')  # PredictorConfig.engine
# predict_step: a state whose base quaternion has |norm^2 - 1| below this passes the compiled
# step's own test (norm within 0.95e-6 of 1: inside the 1e-6 of Predictor._check_state by far
# more than rounding); any other goes through _check_state
QUAT_FAST_BAND = 1.9e-6


class PredictionError(RuntimeError):
    """A prediction failed (diverged Newton solve, invalid input); the message says why."""


@dataclass
class PredictorConfig:
    """Method settings of a :class:`Predictor`.

    Parameters
    ----------
    p, q : int
        Orders of the Hermite polynomial / Pade approximant; ``q = p + 1`` or ``p + 2`` is
        A- and L-stable.
    integrals : int or None
        Number of integrations ``g`` (0: multi-derivative, ``p``: multi-integral). The default
        ``None`` means ``p``: the multi-integral method needs no start derivatives and stays
        accurate on stiff joints where the multi-derivative one loses precision (patent
        Sec. 2.2; measured in ``benchmarks/results/predictor.md``).
    step : float or None
        Fixed step size in seconds (control loops); ``None`` selects adaptive steps with
        ``rtol``/``atol``.
    rtol, atol : float
        Tolerances of the adaptive error control and of Newton's convergence test.
    pairing : bool
        Integral-derivative pairing (Newton varies only the velocity free parameters).
    jacobian : {'exact', 'frozen'}
        Newton matrix from the exact sensitivity series (Appendix I), or the frozen one of
        a single ``computeRNEADerivatives`` at the step start (cheaper, converges linearly).
    newton : {'simplified', 'full'}
        Reuse factorisations across steps, or re-factor at every iteration.
    recompute_rate : float
        Simplified Newton drops a cached factorisation when a solve needed more than two
        iterations at a convergence rate above this (SciPy's Radau rule, 1e-3). A
        one-step prediction starts Newton from a zero guess, so its rate reflects the guess
        more than a stale matrix: with a command, solo12's one steps then re-factor at
        every call without taking fewer iterations (measured 5 either way, 520 against
        176 us per prediction with 1e-2); the node uses 1e-2 (``method.recompute_rate``).
        A cached factorisation that does not converge is always replaced.
    engine : {'auto', 'compiled', 'python'}
        Who runs the fixed steps: the compiled stepper
        (:mod:`dynamic_predictor.compiled_stepper`, the same algorithm in C++: tens of
        microseconds per step instead of a millisecond), the Python
        :class:`~dynamic_predictor.core.HOPSolver`, or (``'auto'``) the compiled one whenever
        it can run the prediction: fixed steps, exact Jacobian, pairing, inputs piecewise
        constant (no callable torque or :class:`~dynamic_predictor.inputs.FunctionCommand`), no
        contact model. ``'compiled'`` raises ``ValueError`` when it cannot.
    contact_limit : bool
        Fixed steps on a model with contact: take a step as ``2**k`` equal sub-steps where the
        contact law's series radius is small (touch-down, lift-off; the contact step limiter,
        :mod:`dynamic_predictor.contact_limiter`). ``False`` only to measure what it buys.
    """

    p: int = 2
    q: int = 3
    integrals: int | None = None
    step: float | None = 0.005
    rtol: float = 1e-8
    atol: float = 1e-10
    pairing: bool = True
    jacobian: str = 'exact'
    newton: str = 'simplified'
    engine: str = 'auto'
    contact_limit: bool = True
    recompute_rate: float = RECOMPUTE_RATE

    def __post_init__(self):
        if self.integrals is None:
            self.integrals = self.p
        if not (self.p >= 0 and self.q >= 1 and 0 <= self.integrals <= self.p):
            raise ValueError('need p >= 0, q >= 1 and 0 <= integrals <= p')
        if self.step is not None and not (np.isfinite(self.step) and self.step > 0):
            raise ValueError('step must be positive (or None for adaptive steps)')
        if self.jacobian not in ('exact', 'frozen'):
            raise ValueError("jacobian must be 'exact' or 'frozen'")
        if self.newton not in ('simplified', 'full'):
            raise ValueError("newton must be 'simplified' or 'full'")
        if self.engine not in ENGINES:
            raise ValueError(f'engine must be one of {ENGINES}, got {self.engine!r}')
        if not (np.isfinite(self.recompute_rate) and self.recompute_rate > 0):
            raise ValueError('recompute_rate must be positive')


class Trajectory:
    """A prediction: step-end samples, dense output, and what the solve cost.

    ``t`` (n,), ``q`` (n, nq), ``v`` (n, nv), ``a`` (n, nv) in Pinocchio conventions and
    ``tau`` (n, nv), the joint torque the model applied (actuator plus external). ``success``
    is False when a solve failed; the arrays then end at the last accepted step and
    ``message`` says what happened. ``q``, ``v``, ``a`` and ``tau`` are converted from the
    solver's chart on first access (a control loop often needs only :meth:`at` or
    :meth:`final_state`).
    """

    def __init__(self, t, chart, pieces, model, inputs, q0, v0, success, message, info):
        self.t = np.asarray(t, dtype=float)
        self.success = success
        self.message = message
        self.info = info
        self._chart = chart            # per sample after t0: (x, xd, xdd, q_centre)
        self._pieces = pieces          # per step: (t0, h, scaled [Y|V] coefficients, q_centre)
        self._model = model
        self._inputs = inputs
        self._q0, self._v0 = q0, v0
        self._cache = {}

    @property
    def t_end(self):
        """Last time covered by the prediction."""
        return float(self.t[-1])

    def _convert(self):
        if 'q' not in self._cache:
            m = self._model
            n = len(self.t)
            q = np.empty((n, m.nq))
            v = np.empty((n, m.nv))
            a = np.empty((n, m.nv))
            q[0], v[0] = self._q0, self._v0
            for i, (x, xd, xdd, q_centre) in enumerate(self._chart, start=1):
                q[i], v[i], a[i] = m.chart_to_pin(q_centre, x, xd, xdd)
            if self._pieces:
                t0, h, coeffs, q_centre = self._pieces[0]
                x, xd, xdd = _piece_state(coeffs, h, 0.0, m.nv)
                a[0] = m.chart_to_pin(q_centre, x, xd, xdd)[2]
            else:
                a[0] = np.nan
            self._cache.update(q=q, v=v, a=a)
        return self._cache

    @property
    def q(self):
        """Joint positions at the step ends (n, nq)."""
        return self._convert()['q']

    @property
    def v(self):
        """Joint velocities at the step ends (n, nv)."""
        return self._convert()['v']

    @property
    def a(self):
        """Joint accelerations at the step ends (n, nv)."""
        return self._convert()['a']

    @property
    def tau(self):
        """Joint torque the model applied at the step ends (n, nv)."""
        if 'tau' not in self._cache:
            self._cache['tau'] = np.array([self._inputs.applied_torque(t, q, v)
                                           for t, q, v in zip(self.t, self.q, self.v)])
        return self._cache['tau']

    def final_state(self):
        """Return ``(t, q, v)`` at the end of the prediction."""
        if not self._chart:
            return float(self.t[0]), self._q0.copy(), self._v0.copy()
        x, xd, _, q_centre = self._chart[-1]
        q, v, _ = self._model.chart_to_pin(q_centre, x, xd)
        return float(self.t[-1]), q, v

    def at(self, times, acceleration=False):
        """Dense output: ``(q, v)`` -- or ``(q, v, a)`` -- with one row per time (1-D)."""
        times = np.atleast_1d(np.asarray(times, dtype=float))
        if times.ndim != 1:
            raise ValueError('times must be a 1-D array')
        lo, hi = float(self.t[0]), float(self.t[-1])
        span = max(abs(hi), 1.0) * 1e-12
        if np.any(times < lo - span) or np.any(times > hi + span):
            raise ValueError(f'times outside the predicted span [{lo}, {hi}]')
        model = self._model
        q = np.empty((times.size, model.nq))
        v = np.empty((times.size, model.nv))
        a = np.full((times.size, model.nv), np.nan)
        if not self._pieces:
            q[:], v[:] = self._q0, self._v0
            return (q, v, a) if acceleration else (q, v)
        starts = np.array([p[0] for p in self._pieces])
        which = np.clip(np.searchsorted(starts, times, side='right') - 1, 0, len(starts) - 1)
        n = model.nv
        for i, t in enumerate(times):
            t0, h, coeffs, q_centre = self._pieces[which[i]]
            x, xd, xdd = _piece_state(coeffs, h, min(max((t - t0) / h, 0.0), 1.0), n)
            q[i], v[i], a_i = model.chart_to_pin(q_centre, x, xd,
                                                 xdd if acceleration else None)
            if acceleration:
                a[i] = a_i
        return (q, v, a) if acceleration else (q, v)

    def applied_torque(self, t, q, v):
        """Joint torque (nv) the model applies at time ``t`` in state ``(q, v)``."""
        return self._inputs.applied_torque(t, q, v)


def _record_segments(segments, q_centre, n, ts, chart, pieces):
    """Append solver segments (dense output of accepted (sub-)steps) to a prediction's lists."""
    for seg in segments:
        x, xd, xdd = _piece_state(seg.coeffs, seg.h, 1.0, n)
        pieces.append((seg.t0, seg.h, seg.coeffs, q_centre))
        ts.append(seg.t0 + seg.h)
        chart.append((x, xd, xdd, q_centre))


def _piece_state(coeffs, h, tau, n):
    """Chart position, velocity and acceleration of a step polynomial at scaled time tau."""
    powers = tau ** np.arange(coeffs.shape[0])
    yv = powers @ coeffs
    k = np.arange(1, coeffs.shape[0])
    dyv = ((k * (tau ** (k - 1))) @ coeffs[1:]) / h
    return yv[:n], yv[n:], dyv[n:]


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
    m = order + 1
    nodes = 0.5 * h * (1.0 - np.cos(np.pi * (np.arange(m) + 0.5) / m))
    vals = np.array([np.asarray(fun(t0 + s), dtype=float).reshape(n) for s in nodes])
    return np.linalg.solve(np.vander(nodes, m, increasing=True), vals)


def _piece_index(times, t):
    """``_Schedule._index``: the sample in effect at ``t``.

    ``bisect`` gives ``np.searchsorted``'s answer on sorted times without its cost for one
    scalar.
    """
    return max(bisect_right(times, t) - 1, 0)


def _one_piece(t0, dt, torque, command):
    """``(torque piece, command piece)`` in effect over ``[t0, t0 + dt]``, or ``None``.

    ``None`` unless every input is ``None`` or a schedule (:class:`TorqueSchedule`,
    :class:`CommandSchedule`) without a sample time strictly inside ``(t0, t0 + dt)``
    (``_Schedule.breakpoints``); a piece is the sample index at the mid-time (-1: no input).
    """
    t1 = t0 + dt
    tm = t0 + 0.5 * dt
    out = []
    for s, kind in ((torque, TorqueSchedule), (command, CommandSchedule)):
        if s is None:
            out.append(-1)
            continue
        if not isinstance(s, kind):
            return None
        times = s.times
        if bisect_left(times, t1) > bisect_right(times, t0):
            return None
        out.append(_piece_index(times, tm))
    return out


class _StepInputs:
    """Taylor coefficients (in ``t - t0``) of the state-independent torque ``B`` of a step."""

    def __init__(self, model, torque, command):
        self.model = model
        self.torque = torque
        self.command = command
        self._act_idx = np.array([j.idx_v for j in model.joints], dtype=int)
        self._cache = {}

    def _expand(self, values):
        values = np.atleast_2d(values)
        full = np.zeros((values.shape[0], self.model.nv))
        full[:, self._act_idx] = values
        return full

    def _signal(self, fun, t0, h, order, n):
        if isinstance(fun, TorqueSchedule):
            return np.asarray(fun(t0 + 0.5 * h), dtype=float).reshape(1, n)
        return _series(fun, t0, h, order, n)

    def _piecewise_key(self, t):
        """Key of the input pieces in effect at ``t`` when every input is piecewise constant."""
        key = []
        for s in (self.torque, self.command):
            if s is None:
                key.append(-1)
            elif isinstance(s, (TorqueSchedule, CommandSchedule)):
                key.append(s._index(t))
            else:
                return None
        return tuple(key)

    def coefficients(self, t0, h, order):
        """Coefficients of ``B = tau_ff + kp q_des + kd v_des + k q_rest + tau`` (order+1, nv).

        Piecewise-constant inputs give a constant ``B`` per piece: it is computed once per
        piece (the model's gains and spring parameters are fixed during a prediction).
        """
        key = self._piecewise_key(t0 + 0.5 * h)
        if key is not None:
            cached = self._cache.get(key)
            if cached is None:
                cached = self._cache[key] = self._coefficients(t0, h, 0)
            return cached
        return self._coefficients(t0, h, order)

    def _coefficients(self, t0, h, order):
        nv = self.model.nv
        tau_ext = None if self.torque is None else self._signal(self.torque, t0, h, order, nv)
        cmd = self.command
        if cmd is None:
            return self.model.applied_torque_coefficients(order, tau_ext=tau_ext)
        if isinstance(cmd, CommandSchedule):
            q_des, v_des, tau_ff, _, _ = cmd(t0 + 0.5 * h)
        else:
            na = len(self._act_idx)
            q_des, v_des, tau_ff = (np.zeros((1, na)) if f is None else
                                    _series(f, t0, h, order, na) for f in cmd.signals())
        return self.model.applied_torque_coefficients(
            order, tau_ff=self._expand(tau_ff), q_des=self._expand(q_des),
            v_des=self._expand(v_des), tau_ext=tau_ext)

    def apply_gains(self, t):
        """Set the model's PD gains to those of the command in effect at ``t``."""
        if self.command is None:
            return
        _, _, _, kp, kd = self.command(t)
        self.model.kp[self._act_idx] = kp
        self.model.kd[self._act_idx] = kd

    def applied_torque(self, t, q, v):
        """Joint torque applied at ``t`` in state (q, v): actuator plus external (nv)."""
        tau = np.zeros(self.model.nv)
        if self.command is not None:
            th = self.model._joint_angles(q)[self._act_idx]
            tau[self._act_idx] = self.command.torque(t, th, v[self._act_idx])
        else:
            tau += self.model.actuator_torque(q, v)
        if self.torque is not None:
            tau += np.asarray(self.torque(t), dtype=float)
        return tau


    def constant_rows(self, T):
        """``(B, stiffness, damping)`` (N, nv) of piecewise-constant inputs at the times ``T``.

        Row ``i``: the constant applied torque ``B`` and the feedback terms ``k + kp``,
        ``d + kd`` of the input pieces in effect at ``T[i]`` -- what :meth:`apply_gains` and
        :meth:`coefficients` give there (order 0), for all rows at once
        (:meth:`RobotModel.applied_torque_rows`).
        """
        m = self.model
        N, n = len(T), m.nv
        act = self._act_idx
        kp = np.repeat(m.kp[None], N, 0)
        kd = np.repeat(m.kd[None], N, 0)
        rows = {}
        cmd = self.command
        if cmd is not None:
            i = np.maximum(np.searchsorted(cmd.times, T, side='right') - 1, 0)
            kp[:, act] = cmd.kp[i]
            kd[:, act] = cmd.kd[i]
            for key, vals in (('tau_ff', cmd.tau_ff), ('q_des', cmd.q_des),
                              ('v_des', cmd.v_des)):
                rows[key] = np.zeros((N, n))
                rows[key][:, act] = vals[i]
        if self.torque is not None:
            i = np.maximum(np.searchsorted(self.torque.times, T, side='right') - 1, 0)
            rows['tau_ext'] = np.asarray(self.torque.values, dtype=float)[i]
        return (m.applied_torque_rows(kp, kd, **rows), m.stiffness + kp, m.damping + kd)

    def applied_torque_batch(self, T, Q, V):
        """:meth:`applied_torque` at the rows ``T`` (N), ``Q`` (N, nq), ``V`` (N, nv)."""
        cmd, trq = self.command, self.torque
        if not (isinstance(cmd, CommandSchedule)
                and isinstance(trq, (type(None), TorqueSchedule))):
            return np.array([self.applied_torque(t, q, v) for t, q, v in zip(T, Q, V)])
        act = self._act_idx
        i = np.maximum(np.searchsorted(cmd.times, T, side='right') - 1, 0)
        th = self.model.joint_angles_batch(Q)[:, act]
        tau = np.zeros((len(T), self.model.nv))
        tau[:, act] = (cmd.tau_ff[i] + cmd.kp[i] * (cmd.q_des[i] - th)
                       + cmd.kd[i] * (cmd.v_des[i] - V[:, act]))
        if trq is not None:
            tau += trq.values[np.maximum(np.searchsorted(trq.times, T, side='right') - 1, 0)]
        return tau


class _RobotResidual(ResidualModel):
    """The kernel as a second-order residual model of the core (see its interface)."""

    kind = 'second'

    def __init__(self, kernel, q_centre, inputs, frozen):
        self.kernel = kernel
        self.n = kernel.model.nv
        self.q_centre = q_centre
        self.inputs = inputs
        self.frozen = frozen
        self._hp_key = None

    def _powers(self, h, K):
        if self._hp_key != (h, K):
            hp = h ** np.arange(K)
            self._hp = (hp[:, None], 1.0 / hp[:, None], 1.0 / np.arange(1, K)[:, None],
                        hp[:, None, None])
            self._hp_key = (h, K)
        return self._hp

    def evaluate(self, t0, h, args, jac):
        """Residual coefficients of the step (scaled time), generators if ``jac``."""
        Yh, Vh, Ah = args
        K = Yh.shape[0]
        hp, inv_hp, inv_k, hp3 = self._powers(h, K)
        X = Yh * inv_hp
        A = Ah * inv_hp
        # velocity series whose derivative is the given acceleration series (the core keeps
        # them consistent except in the start procedure, where A leads V).
        V = np.empty_like(X)
        V[0] = Vh[0]
        V[1:] = A[:-1] * inv_k
        B = self.inputs.coefficients(t0, h, K - 1)
        if not jac:
            E = self.kernel.residual(self.q_centre, X, V, B, order=K - 1)
            return E * hp, None
        if self.frozen:
            E = self.kernel.residual(self.q_centre, X, V, B, order=K - 1)
            q, v, a = self.kernel.model.chart_to_pin(self.q_centre, X[0], V[0], A[0])
            dq, dv, da = self.kernel.frozen_partials(q, v, a, pinocchio_state=True)
            gens = tuple(np.concatenate([g[None], np.zeros((K - 1,) + g.shape)])
                         for g in (dq, dv, da))
            return E * hp, gens
        E, P = self.kernel.residual_and_partials(self.q_centre, X, V, B, order=K - 1)
        return E * hp, (P.dq * hp3, P.dv * hp3, P.da * hp3)


class Predictor:
    """Predict robot motion with the HOP method (see the module docstring).

    Parameters
    ----------
    model : RobotModel
        The robot (springs, dampers and actuator gains are read at every call).
    config : PredictorConfig, optional
    """

    def __init__(self, model, config=None):
        from dynamic_predictor.model import TaylorKernel
        self.model = model
        self.config = config or PredictorConfig()
        self.kernel = TaylorKernel(model)
        # Newton factorisations shared by successive predictions (simplified Newton re-checks
        # convergence and refactors a stale one): a control loop predicts similar problems.
        self._lu_cache = {}
        self._act_idx = np.array([j.idx_v for j in model.joints], dtype=int)
        self._stepper = None          # compiled stepper, built at the first prediction using it
        self._limiter = None          # contact step limiter, built at the first one needing it
        self._tol_cache = None        # (rtol, Newton tolerance) of the fast steps
        self._atol_cache = None       # (atol, atol per state entry) of the fast steps
        if self.config.engine == 'compiled':
            reason = ineligibility(self.config)
            if reason is not None:
                raise ValueError(f"engine='compiled' cannot run this configuration: {reason}")

    # ------------------------------------------------------------------ validation
    def _check_state(self, q0, v0):
        m = self.model
        q0 = np.asarray(q0, dtype=float).reshape(-1)
        v0 = np.asarray(v0, dtype=float).reshape(-1)
        if q0.shape != (m.nq,) or v0.shape != (m.nv,):
            raise ValueError(f'q0 must have {m.nq} and v0 {m.nv} entries, got '
                             f'{q0.size} and {v0.size}')
        if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(v0))):
            raise ValueError('q0/v0 contain NaN or Inf')
        if m.floating_base:
            norm = np.linalg.norm(q0[3:7])
            if not abs(norm - 1.0) < 1e-6:
                raise ValueError(f'base quaternion has norm {norm:.6g}, not 1')
        return q0, v0

    def _breakpoints(self, torque, command, t0, t1):
        pts = [t0, t1]
        for s in (torque, command):
            if hasattr(s, 'breakpoints'):
                pts.extend(s.breakpoints(t0, t1))
        pts = np.unique(np.asarray(pts, dtype=float))
        keep = [pts[0]]
        for p in pts[1:]:
            if p - keep[-1] > BREAKPOINT_MERGE * max(1.0, abs(p)):
                keep.append(p)
        keep[-1] = t1
        if len(keep) > MAX_SEGMENTS:
            raise ValueError(f'{len(keep)} input segments over the horizon: too many')
        return np.array(keep)

    # ------------------------------------------------------------------ prediction
    def predict(self, q0, v0, horizon, t0=0.0, torque=None, command=None):
        """Predict the motion over ``[t0, t0 + horizon]`` from ``(q0, v0)``.

        ``torque``: None, a TorqueSchedule or a callable ``t -> (nv,)`` (zero on the base of
        a floating-base robot); ``command``: None or a CommandSchedule over the actuated
        joints (``model.joint_names`` order). Returns a :class:`Trajectory`; a failed solve
        is reported there (``success`` False, arrays truncated), never returned as a state.
        """
        m = self.model
        q0, v0 = self._check_state(q0, v0)
        if not (np.isfinite(horizon) and horizon > 0):
            raise ValueError('horizon must be positive')
        if command is not None:
            if not isinstance(command, (CommandSchedule, FunctionCommand, CommandSpline)):
                raise TypeError('command must be a CommandSchedule, a CommandSpline or a '
                                'FunctionCommand')
            n_cmd = command.q_des.shape[1] if isinstance(command, CommandSchedule) \
                else command.n
            if n_cmd != len(m.joints):
                raise ValueError(f'command has {n_cmd} joints, the model {len(m.joints)}')
        inputs = _StepInputs(m, torque, command)
        stepper = self._compiled_stepper(inputs)
        limiter = self._contact_limiter()
        saved_gains = (m.kp.copy(), m.kd.copy())
        start = time.perf_counter()
        t1 = t0 + horizon
        ts, chart, pieces = [t0], [], []
        work = dict(steps=0, rejected_steps=0, newton_iterations=0, residual_evaluations=0,
                    jacobian_evaluations=0, lu_decompositions=0, failed_solves=0, restarts=0,
                    split_steps=0, contact_limited_steps=0, contact_substeps=0)
        success, message = True, 'ok'
        q_cur, v_cur = q0, v0
        try:
            edges = self._breakpoints(torque, command, t0, t1)
            t_cur, i = t0, 0
            while success and i < len(edges) - 1:
                ok, msg, t_cur, i, q_cur, v_cur = self._run_segments(
                    inputs, edges, i, t_cur, q_cur, v_cur, ts, chart, pieces, work, stepper,
                    limiter)
                if not ok:
                    success, message = False, msg
        finally:
            m.kp[:], m.kd[:] = saved_gains
        work['solve_time'] = time.perf_counter() - start
        return Trajectory(ts, chart, pieces, m, inputs, q0, v0, success, message, work)

    def feedforward(self, q0, v0, q_target, v_target, dt, t0=0.0, torque=None, command=None):
        """Feed-forward torque reaching ``(q_target, v_target)`` at ``t0 + dt``.

        Targets are given for the actuated joints (``model.joint_names``). The horizon is cut
        into sub-steps of ``config.step`` (one step when adaptive), solved jointly with a
        linear torque ``c0 + c1 (t - t0)`` (see :func:`_feedforward`). Returns
        :class:`Feedforward`; check ``success`` and the reported mismatch.
        """
        return _feedforward(self, q0, v0, q_target, v_target, dt, t0, torque, command)

    def predict_step(self, q0, v0, dt, t0=0.0, torque=None, command=None):
        """Predict one step of ``dt``: ``(t0 + dt, q, v, a, tau, info)`` or a :class:`Trajectory`.

        The fast path of a control loop that needs only the state one step ahead: when the
        step can run on the compiled stepper as a single fixed step (``dt <= config.step``,
        multi-integral ``g = p``, inputs constant over the step, no contact model) it does
        so without building a :class:`Trajectory` (the same algorithm and numbers as
        ``predict(q0, v0, dt)``, tens of microseconds less Python). Otherwise -- and when the
        fast step fails in Newton (:meth:`predict` then retries it in sub-steps) -- it returns
        the :class:`Trajectory` of :meth:`predict` (check ``success``). ``tau`` is the torque
        the model applies at the end.

        One C++ call (``HopStepper.run_step``, the GIL released) computes the applied torque
        ``B`` and the feedback terms of the input pieces (kernel/step_inputs.cpp: the
        operations of :meth:`_StepInputs.constant_rows`, bitwise), takes the step, maps its
        end to Pinocchio's ``(q, v, a)`` (kernel/chart_map.cpp, the conventions of
        :meth:`RobotModel.chart_to_pin`) and computes the end torque (those of
        :meth:`_StepInputs.applied_torque`).
        """
        cfg = self.config
        m = self.model
        step = cfg.step
        pieces = None
        if (step is not None and dt <= step * (1.0 + FAST_STEP_RTOL) and cfg.integrals == cfg.p
                and m.contact is None):
            pieces = _one_piece(t0, dt, torque, command)
        stepper = None
        if pieces is not None:
            stepper = self._stepper
            if stepper is None or cfg.engine == 'python' or cfg.jacobian != 'exact' \
                    or not cfg.pairing:
                # first use, or a configuration the compiled stepper may not run: the
                # general rule (which raises for engine='compiled' when it cannot)
                stepper = self._compiled_stepper(None)
        if stepper is None or (command is not None
                               and command.q_des.shape[1] != self._act_idx.size):
            # (a command of another number of joints: predict() says so)
            return self.predict(q0, v0, dt, t0=t0, torque=torque, command=command)
        q = np.asarray(q0, dtype=float).reshape(-1)
        v = np.asarray(v0, dtype=float).reshape(-1)
        if q.shape != (m.nq,) or v.shape != (m.nv,):
            self._check_state(q0, v0)            # raises the shape error
        q0, v0 = q, v
        if not (np.isfinite(dt) and dt > 0):
            self._check_state(q0, v0)            # a bad state is reported first, as before
            raise ValueError('dt must be positive')
        rtol, tol = self._newton_tolerances()
        atol = self._atol_array()
        start = time.perf_counter()
        t1 = float(t0 + dt)
        # the samples in effect at the mid-time (B, gains) and at the end (applied torque)
        cmd = None if command is None else (
            command.q_des, command.v_des, command.tau_ff, command.kp, command.kd, pieces[1],
            _piece_index(command.times, t1))
        trq = None if torque is None else (torque.values, pieces[0],
                                           _piece_index(torque.times, t1))
        args = (_fresh_impl(self.kernel), q0, v0, m.kp, m.kd, m.stiffness, m.damping,
                m.rest_position, cmd, trq, float(t0), t1, float(dt), rtol, atol, tol,
                cfg.newton == 'full', 1 + STEP_LIMIT_MARGIN)
        # run_step first tests the state cheaply (finite, base quaternion norm well within
        # the 1e-6 of _check_state); a state failing that goes through _check_state, which
        # refuses exactly what it always refused (and lets a borderline quaternion through)
        res = stepper._impl.run_step(*args, QUAT_FAST_BAND)
        if res[0] == 'invalid':
            self._check_state(q0, v0)
            res = stepper._impl.run_step(*args)
        status, _, q, v, a, tau, iters, nfev, njev, nlu, nfailed, steps = res
        if status != 'finished' or steps != 1:
            # the whole step failed: predict() retries it in sub-steps and reports the outcome
            return self.predict(q0, v0, dt, t0=t0, torque=torque, command=command)
        info = dict(newton_iterations=iters, residual_evaluations=nfev,
                    jacobian_evaluations=njev, lu_decompositions=nlu, failed_solves=nfailed,
                    steps=steps, rejected_steps=0, restarts=0, split_steps=0,
                    contact_limited_steps=0, contact_substeps=0,
                    solve_time=time.perf_counter() - start)
        return t1, q, v, a, tau, info

    def _atol_array(self):
        """``config.atol`` per state entry (2 nv) for the compiled step (cached per value)."""
        atol = float(self.config.atol)
        cached = self._atol_cache
        if cached is None or cached[0] != atol:
            cached = self._atol_cache = (atol, np.full(2 * self.model.nv, atol))
        return cached[1]

    def predict_steps(self, q0, v0, dt, t0, torque=None, command=None):
        """Many independent one-step predictions: from each row's state, ``dt`` ahead.

        For a replay predicting one step from every recorded sample: the rows that can run
        on the compiled stepper as one fixed step (the conditions of :meth:`predict_step`,
        per row: no input breakpoint inside ``(t0[i], t0[i] + dt)``) run in one call into
        C++ (``HopStepper.run_steps``, the GIL released), with the same start data, guess,
        Newton plan and LU cache as :meth:`predict_step` -- the same numbers to rounding
        (``test/test_predict_steps.py``); the others, and any row whose fast step fails in
        Newton, go through :meth:`predict_step` (which retries in sub-steps).

        Parameters
        ----------
        q0 : (N, nq), v0 : (N, nv)
            Start states (Pinocchio convention).
        dt : float or (N,)
            Step of each row, at most ``config.step``.
        t0 : (N,)
            Start times (the inputs' time axis).

        Returns
        -------
        StepBatch
            End times, states, accelerations, applied torques (NaN in rows that failed),
            ``success`` and ``message`` per row and per-row work counters.
        """
        cfg = self.config
        m = self.model
        q0 = np.array(q0, dtype=float, ndmin=2)
        v0 = np.array(v0, dtype=float, ndmin=2)
        t0 = np.asarray(t0, dtype=float).reshape(-1)
        N = t0.size
        if q0.shape != (N, m.nq) or v0.shape != (N, m.nv):
            raise ValueError(f'q0 must be ({N}, {m.nq}) and v0 ({N}, {m.nv}), got '
                             f'{q0.shape} and {v0.shape}')
        dt = np.broadcast_to(np.asarray(dt, dtype=float), (N,))
        if not np.all(np.isfinite(dt) & (dt > 0)):
            raise ValueError('dt must be positive')
        if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(v0)) and np.all(np.isfinite(t0))):
            raise ValueError('q0/v0/t0 contain NaN or Inf')
        if m.floating_base:
            norm = np.linalg.norm(q0[:, 3:7], axis=1)
            bad = np.flatnonzero(~(np.abs(norm - 1.0) < 1e-6))
            if bad.size:
                raise ValueError(f'base quaternion of row {bad[0]} has norm {norm[bad[0]]:.6g}, '
                                 'not 1')
        out = StepBatch.empty(N, m.nq, m.nv)
        out.t[:] = t0 + dt
        inputs = _StepInputs(m, torque, command)
        fast = np.zeros(N, dtype=bool)
        if (cfg.step is not None and cfg.integrals == cfg.p and m.contact is None
                and isinstance(command, (type(None), CommandSchedule))
                and isinstance(torque, (type(None), TorqueSchedule))):
            fast[:] = dt <= cfg.step * (1.0 + FAST_STEP_RTOL)
            for s in (torque, command):
                if s is not None:   # a sample time strictly inside (t0, t0 + dt)
                    lo = np.searchsorted(s.times, t0, side='right')
                    hi = np.searchsorted(s.times, t0 + dt, side='left')
                    fast &= hi <= lo
        stepper = self._compiled_stepper(inputs) if np.any(fast) else None
        if stepper is None:
            fast[:] = False
        rows = np.flatnonzero(fast)
        if rows.size:
            self._steps_compiled(stepper, inputs, rows, q0, v0, dt, t0, out)
        for i in np.flatnonzero(~out.success):
            # a fast row that failed in Newton goes straight to predict() (its sub-steps):
            # predict_step would first repeat the failed fast step
            self._step_row(i, q0[i], v0[i], dt[i], t0[i], torque, command, out,
                           retry=bool(fast[i]))
        return out

    def _steps_compiled(self, stepper, inputs, rows, q0, v0, dt, t0, out):
        """Rows ``rows`` of :meth:`predict_steps` in one ``run_steps`` call."""
        cfg = self.config
        m = self.model
        n = m.nv
        nr = rows.size
        start = time.perf_counter()
        B, stiff, damp = inputs.constant_rows(t0[rows] + 0.5 * dt[rows])
        rtol, tol = self._newton_tolerances()
        res = stepper._impl.run_steps(
            _fresh_impl(self.kernel), q0[rows], v0[rows], stiff, damp, B, t0[rows], dt[rows],
            rtol, np.full(2 * n, float(cfg.atol)), tol,
            cfg.newton == 'full', 1 + STEP_LIMIT_MARGIN)
        prep = (time.perf_counter() - start - float(np.sum(res['seconds']))) / nr
        ok = res['status'] == 0
        good = rows[ok]
        q, v, a = m.chart_to_pin_batch(q0[good], res['x'][ok], res['x_dot'][ok],
                                       res['x_ddot'][ok])
        out.q[good], out.v[good], out.a[good] = q, v, a
        out.tau[good] = inputs.applied_torque_batch(out.t[good], q, v)
        out.success[good] = True
        for key in StepBatch.COUNTERS:
            out.info[key][rows] = res[key]
        out.info['steps'][good] = 1
        out.info['solve_time'][rows] = res['seconds'] + prep

    def _step_row(self, i, q0, v0, dt, t0, torque, command, out, retry=False):
        """Row ``i`` of :meth:`predict_steps` through :meth:`predict_step` (work added).

        ``retry``: the row's fast step already failed -- through :meth:`predict` instead.
        """
        step = self.predict if retry else self.predict_step
        res = step(q0, v0, dt, t0=t0, torque=torque, command=command)
        if isinstance(res, Trajectory):
            info = res.info
            if res.success:
                out.q[i], out.v[i] = res.q[-1], res.v[-1]
                out.a[i], out.tau[i] = res.a[-1], res.tau[-1]
            else:
                out.message[i] = res.message
        else:
            _, out.q[i], out.v[i], out.a[i], out.tau[i], info = res
        out.success[i] = not isinstance(res, Trajectory) or res.success
        for key in StepBatch.COUNTERS + ('steps',):
            out.info[key][i] += int(info.get(key, 0))
        out.info['solve_time'][i] += info.get('solve_time', 0.0)
        if not out.success[i]:
            out.q[i] = out.v[i] = out.a[i] = out.tau[i] = np.nan

    def _newton_tolerances(self):
        """``(rtol, Newton tolerance)`` of the fast steps (cached per ``config.rtol``)."""
        rtol = max(self.config.rtol, 100 * EPS)
        cached = self._tol_cache
        if cached is None or cached[0] != rtol:
            cached = self._tol_cache = (rtol, newton_tolerance(rtol))
        return cached

    def _compiled_stepper(self, inputs):
        """Return the compiled stepper if this prediction runs on it (``engine``), else None."""
        cfg = self.config
        if cfg.engine == 'python':
            return None
        reason = ineligibility(cfg, self.model, inputs)
        if reason is not None:
            if cfg.engine == 'compiled':
                raise ValueError(f"engine='compiled' cannot run this prediction: {reason}")
            return None
        if self._stepper is None:
            from dynamic_predictor.core.hop import _method
            meth = _method(cfg.p, cfg.q, cfg.integrals, 'second', True, None)
            self._stepper = CompiledStepper(meth, self.model.nv, cfg.recompute_rate)
            self._stepper.set_chart_layout(self.model)
        return self._stepper

    def _contact_limiter(self):
        """Return the contact step limiter (fixed steps on a contact model), else None."""
        m = self.model
        if self.config.step is None or not self.config.contact_limit or m.contact is None:
            return None
        if self._limiter is None or self._limiter.model is not m:
            self._limiter = ContactStepLimiter(m)
        return self._limiter

    def _run_segments(self, inputs, edges, i, t_start, q_start, v_start, ts, chart, pieces,
                      work, stepper=None, limiter=None):
        """Solve from ``t_start`` (in input segment ``i``) in a chart centred at ``q_start``.

        One solver runs through successive input segments, restarted at each breakpoint
        (:meth:`HOPSolver.restart`); it stops early (ok) to re-centre a floating-base chart.
        With a :class:`~dynamic_predictor.compiled_stepper.CompiledStepper` the steps of each
        segment run in C++ (same algorithm; start data, restarts and dense output as here).
        With a contact step ``limiter`` every fixed step goes through :meth:`_limited_step`
        (both engines, one fixed step at a time).
        Returns ``(ok, message, t_reached, segment_index, q, v)``.
        """
        cfg = self.config
        m = self.model
        n = m.nv
        q_centre = q_start.copy()
        xdot0 = np.array(v_start, dtype=float)   # chart velocity at the centre (chart.py)
        residual = _RobotResidual(self.kernel, q_centre, inputs, cfg.jacobian == 'frozen')
        y0 = np.concatenate([np.zeros(n), xdot0])
        tb = edges[i + 1]
        inputs.apply_gains(0.5 * (t_start + tb))
        solver = HOPSolver(residual, t_start, y0, tb, p=cfg.p, q=cfg.q,
                           integrals=cfg.integrals, step=cfg.step, rtol=cfg.rtol,
                           atol=cfg.atol, pairing=cfg.pairing, newton=cfg.newton,
                           first_step=None if cfg.step is not None else min(1e-3, tb - t_start),
                           lu_cache=self._lu_cache if cfg.jacobian == 'exact' else None,
                           recompute_rate=cfg.recompute_rate)
        ok, message = True, 'ok'
        if solver.status == 'failed':
            ok, message = False, solver.message
        n_done = 0
        recentre = False
        while ok:
            if solver.status == 'finished':
                ts[-1] = edges[i + 1]
                i += 1
                if i >= len(edges) - 1:
                    break
                inputs.apply_gains(0.5 * (edges[i] + edges[i + 1]))
                work['restarts'] += 1
                msg = solver.restart(edges[i + 1])
                if msg is not None:
                    ok, message = False, msg
                    break
            if limiter is not None:
                ok, message, recentre = self._limited_step(limiter, stepper, solver, inputs,
                                                           q_centre, ts, chart, pieces, work)
                if not ok or recentre:
                    break
                continue
            if stepper is not None:
                ok, message, recentre = self._compiled_run(stepper, solver, inputs, q_centre,
                                                           ts, chart, pieces)
                if not ok or recentre:
                    break
                continue
            msg = solver.step()
            if msg is not None:
                ok, message = False, msg
                break
            _record_segments(solver.segments[n_done:], q_centre, n, ts, chart, pieces)
            n_done = len(solver.segments)
            if m.floating_base and np.max(np.abs(solver.y[3:6])) > MAX_CHART_ANGLE \
                    and solver.status == 'running':
                recentre = True
                break
        for key, attr in (('steps', 'nsteps'), ('rejected_steps', 'nrejected'),
                          ('newton_iterations', 'nnewton'), ('residual_evaluations', 'nfev'),
                          ('jacobian_evaluations', 'njev'), ('lu_decompositions', 'nlu'),
                          ('failed_solves', 'nfailed'), ('split_steps', 'nsplit')):
            work[key] += getattr(solver, attr)
        if recentre:
            work['recentred'] = work.get('recentred', 0) + 1
        if chart and chart[-1][3] is q_centre:
            x, xd, _, _ = chart[-1]
            q, v, _ = m.chart_to_pin(q_centre, x, xd)
        else:
            q, v = q_start, v_start
        return ok, message, ts[-1], i, q, v

    def _limited_step(self, limiter, stepper, solver, inputs, q_centre, ts, chart, pieces, work):
        """Take the next fixed step of ``solver`` in the sub-steps the contact limiter asks for.

        When the input segment holds several fixed steps the limiter is first asked about the
        rest of the segment: if nothing limits there, those steps run as without the limiter
        (one compiled run; the limiter's cost is paid once per segment). Otherwise (and for
        the last step of a segment) the next fixed step alone is limited.
        The limiter (:mod:`dynamic_predictor.contact_limiter`) sees the step-start state and
        acceleration (exact, from the kernel's order-0 residual: the same on both engines); the
        step is taken as ``n_sub`` fixed sub-steps (:meth:`HOPSolver.substep_window`) by the
        compiled stepper or the Python solver -- the same sub-steps on both. The free-flyer
        chart is re-centred only at the end of the fixed step. Cost (solo12, 4 feet): ~0.55 ms
        per fixed step (order-0 kernel call ~0.11 ms, chart conversion ~0.14 ms, forward
        kinematics and radii ~0.2 ms, one compiled call per fixed step), about that of the
        compiled p2q3 step itself (solo12 stand at 1 ms: 0.90 s -> 2.02 s for 2 s).
        Returns ``(ok, message, recentre)``.
        """
        m = self.model
        n = m.nv
        h = solver._fixed_h()
        x, xd = solver.y[:n], solver.y[n:]
        # the step-start acceleration: the residual at order 0 is linear in it, with the mass
        # matrix as its partial. (The previous step polynomial's end acceleration is cheaper
        # but, for g > 0, of low order: with it trot p2q3g2 at 1 ms limits 62 instead of 148
        # steps and ends 7e-6 off instead of 4e-7.)
        B = inputs.coefficients(solver.t, h, solver.method.K - 1)[:1]
        E, P = self.kernel.residual_and_partials(q_centre, x[None], np.stack([xd, 0 * xd]), B,
                                                 order=0)
        xdd = -np.linalg.solve(P.da[0], E[0])
        q, v, a = m.chart_to_pin(q_centre, x, xd, xdd)
        remaining = solver.t_bound - solver.t
        whole = remaining > h * (1.0 + LIMITER_SEGMENT_TOL)   # more steps in this segment
        n_sub = limiter.substeps(q, v, a, h, interval=remaining if whole else None)
        if n_sub == 1 and whole:
            # nothing limits over the rest of the input segment: its steps run as without
            # the limiter (one compiled run, or the Python steps with their re-centring test)
            if stepper is not None:
                return self._compiled_run(stepper, solver, inputs, q_centre, ts, chart, pieces)
            while solver.status == 'running':
                n_seg = len(solver.segments)
                msg = solver.step()
                if msg is not None:
                    return False, msg, False
                _record_segments(solver.segments[n_seg:], q_centre, n, ts, chart, pieces)
                if m.floating_base and solver.status == 'running' \
                        and np.max(np.abs(solver.y[3:6])) > MAX_CHART_ANGLE:
                    return True, 'ok', True
            return True, 'ok', False
        if n_sub > 1:
            work['contact_limited_steps'] += 1
            work['contact_substeps'] += n_sub
        with solver.substep_window(n_sub):
            while solver.status == 'running':
                if stepper is not None:
                    ok, message, _ = self._compiled_run(stepper, solver, inputs, q_centre, ts,
                                                        chart, pieces, recentre_check=False)
                    if not ok:
                        return False, message, False
                    continue
                n_seg = len(solver.segments)
                msg = solver.step()
                if msg is not None:
                    return False, msg, False
                _record_segments(solver.segments[n_seg:], q_centre, n, ts, chart, pieces)
        if solver.status == 'failed':
            return False, solver.message, False
        recentre = (m.floating_base and solver.status == 'running'
                    and np.max(np.abs(solver.y[3:6])) > MAX_CHART_ANGLE)
        return True, 'ok', bool(recentre)

    def _compiled_run(self, stepper, solver, inputs, q_centre, ts, chart, pieces,
                      recentre_check=True):
        """Advance ``solver`` through its segment on the compiled stepper.

        Appends the accepted steps to ``ts``, ``chart`` and ``pieces`` exactly as the Python
        loop of :meth:`_run_segments` does (``_piece_state`` at tau = 1, vectorised).
        ``recentre_check``: stop early for a free-flyer chart re-centring (else the caller
        checks). Returns ``(ok, message, recentre)``.
        """
        m = self.model
        n = m.nv
        h = min(solver.fixed_step, solver.t_bound - solver.t)
        B = inputs.coefficients(solver.t, h, solver.method.K - 1)
        out = stepper.advance(solver, self.kernel, q_centre, B, m.feedback_stiffness,
                              m.feedback_damping,
                              MAX_CHART_ANGLE if m.floating_base and recentre_check else None,
                              defer_failure=True)
        coeffs, hs, t0s = out['coeffs'], out['h'], out['t0']
        if len(hs):
            k = np.arange(coeffs.shape[1], dtype=float)
            yv = coeffs.sum(axis=1)
            dyv = np.einsum('k,skm->sm', k, coeffs) / hs[:, None]
            for s_, (t0, h_) in enumerate(zip(t0s.tolist(), hs.tolist())):
                pieces.append((t0, h_, coeffs[s_], q_centre))
                ts.append(t0 + h_)
                chart.append((yv[s_, :n], yv[s_, n:], dyv[s_, n:], q_centre))
        if out['status'] == 'failed':
            # the whole step failed: the Python solver retries it in sub-steps (same rule as
            # the Python path), then the compiled stepper continues
            n_seg = len(solver.segments)
            msg = solver.step(split_only=True)
            if msg is not None:
                return False, msg, False
            _record_segments(solver.segments[n_seg:], q_centre, n, ts, chart, pieces)
            recentre = (recentre_check and m.floating_base and solver.status == 'running'
                        and np.max(np.abs(solver.y[3:6])) > MAX_CHART_ANGLE)
            return True, 'ok', bool(recentre)
        return True, 'ok', out['status'] == 'recentre'


FEEDFORWARD_MAXITER = 12     # Newton iterations of the joint feed-forward solve
FEEDFORWARD_TOL = 1e-10      # converged when the scaled update is below this
FEEDFORWARD_MAX_SUBSTEPS = 20  # sub-steps of the feed-forward horizon (config.step each)


@dataclass
class StepBatch:
    """Result of :meth:`Predictor.predict_steps` (N rows).

    ``t`` (N) end times; ``q`` (N, nq), ``v``, ``a``, ``tau`` (N, nv) end states,
    accelerations and applied torques (NaN where ``success`` is False, ``message`` then says
    why); ``info`` per-row arrays: the work counters of ``Trajectory.info``, ``steps`` and
    ``solve_time`` (s; a row's share of the batch's Python set-up included).
    """

    COUNTERS = ('newton_iterations', 'residual_evaluations', 'jacobian_evaluations',
                'lu_decompositions', 'failed_solves')

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    success: np.ndarray
    message: list
    info: dict

    @classmethod
    def empty(cls, N, nq, nv):
        """Return a batch of N failed rows (NaN states, zero counters) to fill in."""
        info = {key: np.zeros(N, dtype=int) for key in cls.COUNTERS + ('steps',)}
        info['solve_time'] = np.zeros(N)
        return cls(np.zeros(N), np.full((N, nq), np.nan), np.full((N, nv), np.nan),
                   np.full((N, nv), np.nan), np.full((N, nv), np.nan),
                   np.zeros(N, dtype=bool), [''] * N, info)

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


def _feedforward_solve(pred, q0, v0, q_target, v_target, dt, t0, torque, command):
    """Solve S multi-integral HOP steps jointly with a linear torque (claim 1; MPC section).

    Unknowns: the velocity free parameters of every sub-step and ``c0, c1`` of the actuator
    torque ``c0 + c1 (t - t0)``; equations: every sub-step's end conditions (Eq. 41) and the
    target. The Jacobian is exact (kernel sensitivity series, chained through the sub-steps).
    """
    from scipy.linalg import lu_factor, lu_solve

    from dynamic_predictor.core import HOPMethod

    cfg = pred.config
    m = pred.model
    n = m.nv
    act = pred._act_idx
    na = act.size
    q = cfg.q
    meth = HOPMethod(cfg.p, q, g=cfg.p, kind='second', pairing=True)
    K, D = meth.K, meth.D              # multi-integral: p' = 0, D = q, free rows 1..q
    L, M = meth.L, meth.M
    n_sub = 1 if cfg.step is None else max(1, min(FEEDFORWARD_MAX_SUBSTEPS,
                                                   int(np.ceil(dt / cfg.step - 1e-9))))
    h = dt / n_sub
    hp = h ** np.arange(K)
    inputs = _StepInputs(m, torque, command)
    saved = (m.kp.copy(), m.kd.copy())
    inputs.apply_gains(t0 + 0.5 * dt)
    nf = q * n                      # unknowns per sub-step
    nz = n_sub * nf + 2 * na
    ic = n_sub * nf                 # first torque unknown
    theta0 = m._joint_angles(q0)[act]
    xdot0 = np.array(v0, dtype=float)   # chart velocity at the centre (chart.py)
    contract = _contract_free
    dYend_dV0 = h * M[:, 0].sum()
    dYend_dx = h * M[:, 1:].sum(axis=0)          # (q,)

    def system(z):
        F = np.zeros(nz)
        J = np.zeros((nz, nz))
        Y0 = np.zeros(n)
        V0 = xdot0.copy()
        dY0 = np.zeros((n, nz))
        dV0 = np.zeros((n, nz))
        c = z[ic:].reshape(2, na)
        for s_ in range(n_sub):
            rows = slice(s_ * nf, (s_ + 1) * nf)
            x = z[rows].reshape(q, n)
            V = np.zeros((K, n))
            V[0] = V0
            V[1:D + 1] = x
            Y = np.zeros((K, n))
            Y[0] = Y0
            Y[1:D + 1] = h * (M @ V[:D + 1])
            ts = t0 + s_ * h
            B = inputs.coefficients(ts, h, K - 1)
            B = np.vstack([B, np.zeros((K - B.shape[0], n))])
            B[0, act] += c[0] + c[1] * (ts - t0)
            B[1, act] += c[1]
            E, P = pred.kernel.residual_and_partials(q0, Y / hp[:, None], V / hp[:, None], B,
                                                     order=K - 1)
            sc = hp[:, None, None]
            g0, g1, g2 = P.dq * sc, P.dv * sc, P.da * sc
            F[rows] = (L @ (E * hp[:, None])).ravel()
            J4 = contract(h, meth, g0, g1, g2)                       # (q, n, q, n)
            J[rows, rows] = J4.reshape(nf, nf)
            dphi_dY0 = np.einsum('km,mij->kij', L, g0)
            dphi_dV0 = (np.einsum('km,mij->kij', L, g1)
                        + h * np.einsum('f,rkf,rij->kij', M[:, 0], meth.C_sel, g0))
            J[rows] += (np.einsum('kij,jz->kiz', dphi_dY0, dY0)
                        + np.einsum('kij,jz->kiz', dphi_dV0, dV0)).reshape(nf, nz)
            Jc = np.zeros((q, n, 2, na))
            for a, i in enumerate(act):
                Jc[:, i, 0, a] = -L[:, 0]
                Jc[:, i, 1, a] = -(L[:, 0] * (ts - t0) + L[:, 1] * h)
            J[rows, ic:] += Jc.reshape(nf, 2 * na)
            # end of the sub-step (linear in Y0, V0 and x)
            Y_end = Y.sum(axis=0)
            V_end = V.sum(axis=0)
            dY_end = dY0 + dYend_dV0 * dV0
            dV_end = dV0.copy()
            for f in range(q):
                cols = s_ * nf + f * n + np.arange(n)
                dY_end[np.arange(n), cols] += dYend_dx[f]
                dV_end[np.arange(n), cols] += 1.0
            Y0, V0, dY0, dV0 = Y_end, V_end, dY_end, dV_end
        F[ic:ic + na] = Y0[act] - (q_target - theta0)
        F[ic + na:] = V0[act] - v_target
        J[ic:ic + na] = dY0[act]
        J[ic + na:] = dV0[act]
        return F, J, Y0, V0, c

    try:
        z = np.zeros(nz)
        ok, msg, iterations = False, 'iteration limit reached', 0
        for _ in range(FEEDFORWARD_MAXITER):
            iterations += 1
            F, J, _, _, _ = system(z)
            if not (np.all(np.isfinite(F)) and np.all(np.isfinite(J))):
                ok, msg = False, 'non-finite residual or Jacobian'
                break
            dz = -lu_solve(lu_factor(J, check_finite=False), F, check_finite=False)
            if not np.all(np.isfinite(dz)):
                ok, msg = False, 'singular feed-forward system'
                break
            z += dz
            if np.max(np.abs(dz) / (1.0 + np.abs(z))) < FEEDFORWARD_TOL:
                ok, msg = True, 'ok'
                break
        _, _, Y_end, V_end, c = system(z)
    finally:
        m.kp[:], m.kd[:] = saved
    return Feedforward(coefficients=c.copy(), t0=t0, dt=dt, success=ok, message=msg,
                       mismatch_q=Y_end[act] - (q_target - theta0),
                       mismatch_v=V_end[act] - v_target, iterations=iterations)


def _contract_free(h, meth, g0, g1, g2):
    """d(end conditions)/d(velocity free parameters) with pairing, ``(q, n, q, n)``."""
    return (h * np.einsum('rkf,rij->kifj', meth.C_y_pair, g0)
            + np.einsum('rkf,rij->kifj', meth.C_sel, g1)
            + np.einsum('rkf,rij->kifj', meth.C_a, g2) / h)


def _feedforward(pred, q0, v0, q_target, v_target, dt, t0=0.0, torque=None, command=None):
    """Feed-forward torque reaching ``(q_target, v_target)`` of the actuated joints at t0+dt.

    Solves one multi-integral HOP step (g = p, so the start needs no derivatives) jointly
    for its free parameters and a linear actuator torque ``c0 + c1 (t - t0)`` on the actuated
    joints (patent claim 1 and its model-predictive-control section): ``q n + 2 n_act``
    unknowns, as many equations (the step's end conditions and the target). ``torque`` and
    ``command`` are applied on top (e.g. a PD command whose feed-forward this completes).
    For a floating base only the actuated joints are targeted. Returns :class:`Feedforward`.
    """
    q0, v0 = pred._check_state(q0, v0)
    na = pred._act_idx.size
    q_target = np.asarray(q_target, dtype=float).reshape(-1)
    v_target = np.asarray(v_target, dtype=float).reshape(-1)
    if q_target.size != na or v_target.size != na:
        raise ValueError(f'targets need {na} entries (actuated joints)')
    if not (np.all(np.isfinite(q_target)) and np.all(np.isfinite(v_target))):
        raise ValueError('targets contain NaN or Inf')
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError('dt must be positive')
    return _feedforward_solve(pred, q0, v0, q_target, v_target, dt, t0, torque, command)

