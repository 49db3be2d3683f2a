# SPDX-License-Identifier: Apache-2.0
"""The predictor beside a controller, without ROS: validation, torque source, counters.

:class:`OnlinePredictor` is what the ROS node runs for every joint-state message, written as
plain Python on arrays so that it is testable without DDS and reusable by other front ends.
For each measured state it

1. validates the input (finite, time stamps moving forward and not far in the future, a
   valid base state for a floating base),
2. picks the torque the model applies (``torque_source``): ``command`` -- the actuator model
   driven by the latest valid command (held over the horizon); ``effort`` -- the joint
   efforts of the latest joint state held constant (real robots log measured or estimated
   torque there); ``zero``; ``auto`` -- command if a valid one is present, else effort if
   the message carries it, else zero,
3. predicts over the horizon and, when a command with a target is present, computes the
   feed-forward torque that reaches the target one step ahead,
4. returns the result, or ``None`` with the reason in :attr:`last_error`; counters in
   :attr:`counters` say what happened. A failed or non-finite prediction is never returned.
"""

import collections
from dataclasses import dataclass, field
import math
import time

import numpy as np
import pinocchio as pin

from dynamic_predictor.inputs import CommandSchedule, TorqueSchedule
from dynamic_predictor.predictor import (PredictionError, Predictor, PredictorConfig,
                                        StepResult)

TORQUE_SOURCES = ('auto', 'command', 'effort', 'zero')
QUATERNION_NORM_TOL = 1e-3   # |q| of an odometry quaternion must be within this of 1
SOLVE_TIME_WINDOW = 1000     # predictions kept for solve-time statistics


def all_finite(*arrays):
    """Return True when every entry of the float ndarrays is finite.

    Fast path: one finite sum of all entries (a NaN or an infinity makes the sum NaN or
    infinite); only a sum that overflows from large finite values needs the element-wise check.
    """
    total = 0.0
    for x in arrays:
        total += x.sum()
    return math.isfinite(total) or all(bool(np.isfinite(x).all()) for x in arrays)


@dataclass
class OnlineConfig:
    """Settings of the online predictor (validated on construction).

    ``horizon`` and ``output_step`` in seconds (output points at ``t0 + k output_step``);
    ``command_timeout``: a command older than this (relative to the state's stamp) is not
    used; ``max_future``: states stamped further than this ahead of the receiver's clock are
    rejected; ``odom_timeout``: the base state may be at most this old for a floating base.
    """

    horizon: float = 0.05
    output_step: float = 0.005
    torque_source: str = 'auto'
    command_timeout: float = 0.1
    max_future: float = 1.0
    odom_timeout: float = 0.1
    feedforward: bool = True
    trajectory: bool = True

    def __post_init__(self):
        for name in ('horizon', 'output_step', 'command_timeout', 'max_future', 'odom_timeout'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be a positive number, got {value!r}')
        if self.output_step > self.horizon:
            raise ValueError('output_step must not exceed the horizon')
        if self.torque_source not in TORQUE_SOURCES:
            raise ValueError(f'torque_source must be one of {TORQUE_SOURCES}')


@dataclass
class OnlineResult:
    """One prediction: output points and what produced them."""

    t0: float
    times: np.ndarray          # (m,) absolute times of the output points
    q: np.ndarray              # (m, nq) Pinocchio positions
    v: np.ndarray              # (m, nv)
    a: np.ndarray              # (m, nv) accelerations at the output points
    tau: np.ndarray            # (m, nv) joint torque the model applied
    joint_q: np.ndarray        # (m, n_joints) in model.joint_names order
    joint_v: np.ndarray
    joint_a: np.ndarray
    joint_tau: np.ndarray
    source: str                # torque source used
    feedforward: np.ndarray | None
    solve_time: float
    info: dict = field(default_factory=dict)
    complete: bool = True      # False: the first output point only, the horizon still to come
    error_q: np.ndarray | None = None   # (m,) estimated position error at the output points
    error_v: np.ndarray | None = None   # (m,) estimated velocity error
    error_vector: np.ndarray | None = None  # signed estimate at the last point (chains on)


@dataclass
class PredictionJob:
    """A validated state and the inputs to predict with (:meth:`OnlinePredictor.prepare`)."""

    stamp: float
    q: np.ndarray              # Pinocchio configuration (nq)
    v: np.ndarray              # Pinocchio velocity (nv)
    source: str                # torque source: 'command', 'effort' or 'zero'
    data: object               # the command tuple or the efforts behind the source
    torque: object             # TorqueSchedule or None
    command: object            # CommandSchedule or None


class OnlinePredictor:
    """Turn measured states and commands into predictions (see the module docstring)."""

    def __init__(self, model, predictor_config=None, config=None):
        self.model = model
        self.config = config or OnlineConfig()
        self.predictor = Predictor(model, predictor_config or PredictorConfig())
        # The horizon after the first step (run_rest, RestOfHorizon) and the feed-forward run
        # on predictors of their own: the one-step predictor's Jacobian/LU caches stay those
        # of the previous first step. (A front end that runs the feed-forward beside the
        # predictions uses FeedforwardProcess: a prediction sets its model's PD gains to its
        # command's while it runs.)
        self._rest_predictor = None
        self._rest_pin_data = None
        self._ff_predictor = None
        self.iq = np.array([j.idx_q for j in model.joints], dtype=int)
        self.iv = np.array([j.idx_v for j in model.joints], dtype=int)
        self._cont = np.array([j.kind == 'continuous' for j in model.joints], dtype=bool)
        self._any_cont = bool(self._cont.any())
        self._n_out = int(round(self.config.horizon / self.config.output_step))
        self._iq_lin = self.iq[~self._cont]          # joints stored as one coordinate
        self._iq_cont = self.iq[self._cont]          # continuous joints: (cos, sin) at c, c+1
        self.counters = dict.fromkeys((
            'joint_states', 'invalid_joint_states', 'stamp_backwards', 'stamp_future',
            'commands', 'invalid_commands', 'stale_commands', 'odometry', 'invalid_odometry',
            'missing_odometry', 'predictions', 'failed_predictions', 'non_finite_predictions',
            'feedforward_failures', 'dropped_joint_states'), 0)
        self.last_error = ''
        self._last_stamp = -math.inf
        self._command = None        # (stamp, offsets, q_des, v_des, tau_ff, kp, kd), (P, n)
        self._odom = None           # (stamp, q_base, v_base)
        self._schedule = None       # (the _command tuple, its CommandSchedule)
        self._solve_times = collections.deque(maxlen=SOLVE_TIME_WINDOW)
        self._newton = 0
        self._rejected = 0

    # ------------------------------------------------------------------ inputs
    def _fail(self, counter, message):
        self.counters[counter] += 1
        self.last_error = message
        return None

    def set_command(self, stamp, q_des, v_des, tau_ff, kp, kd, offsets=None):
        """Store a validated command (arrays in ``model.joint_names`` order).

        One set-point (arrays of the number of joints), or a trajectory of ``P`` set-points
        (arrays (P, n)) taking effect ``offsets`` (P,) seconds after ``stamp``, each held until
        the next (JointTrajectory ``time_from_start``). The latest command replaces any
        earlier one.
        """
        self.counters['commands'] += 1
        n = len(self.iv)
        arrays = [np.asarray(x, dtype=float) for x in (q_des, v_des, tau_ff, kp, kd)]
        if offsets is None:
            offsets = np.zeros(1)
            arrays = [a.reshape(1, -1) if a.ndim == 1 else a for a in arrays]
        offsets = np.asarray(offsets, dtype=float).reshape(-1)
        P = offsets.size
        if P == 0 or any(a.shape != (P, n) for a in arrays) or not all(
                np.all(np.isfinite(a)) for a in arrays):
            return self._fail('invalid_commands', 'command: wrong lengths or non-finite values')
        if not (math.isfinite(stamp) and np.all(np.isfinite(offsets)) and offsets[0] >= 0.0
                and np.all(np.diff(offsets) >= 0.0)):
            return self._fail('invalid_commands', 'command: non-finite stamp or offsets')
        self._command = (float(stamp), offsets, *arrays)
        return True

    def invalid_command(self, message):
        """Count a command rejected by the message layer."""
        self.counters['commands'] += 1
        return self._fail('invalid_commands', message)

    def set_odometry(self, stamp, q_base, v_base, raw_quaternion_norm=1.0):
        """Store the base state (Pinocchio free-flyer q (7) and v (6), base frame)."""
        self.counters['odometry'] += 1
        q_base = np.asarray(q_base, dtype=float)
        v_base = np.asarray(v_base, dtype=float)
        if not all_finite(q_base, v_base):
            return self._fail('invalid_odometry', 'odometry: non-finite pose or twist')
        if not abs(raw_quaternion_norm - 1.0) <= QUATERNION_NORM_TOL:
            return self._fail('invalid_odometry',
                              f'odometry: quaternion norm {raw_quaternion_norm:.6g} is not 1')
        self._odom = (float(stamp), q_base, v_base)
        return True

    def invalid_odometry(self, message):
        """Count an odometry message rejected by the message layer."""
        self.counters['odometry'] += 1
        return self._fail('invalid_odometry', message)

    def invalid_joint_state(self, message):
        """Count a joint state rejected by the message layer."""
        self.counters['joint_states'] += 1
        return self._fail('invalid_joint_states', message)

    # ------------------------------------------------------------------ state
    def configuration(self, stamp, q_joints, v_joints):
        """Pinocchio ``(q, v, '')`` from joint arrays (+ the stored base state), or a reason."""
        m = self.model
        q = np.zeros(m.nq)
        v = np.zeros(m.nv)
        if self._any_cont:
            cont = self._cont
            q[self._iq_lin] = q_joints[~cont]
            c = self._iq_cont
            q[c], q[c + 1] = np.cos(q_joints[cont]), np.sin(q_joints[cont])
        else:
            q[self.iq] = q_joints
        v[self.iv] = v_joints
        if m.floating_base:
            if self._odom is None:
                return None, None, 'no odometry received (floating-base robot)'
            t_odom, q_base, v_base = self._odom
            if abs(stamp - t_odom) > self.config.odom_timeout:
                return None, None, f'odometry is {stamp - t_odom:.3f} s from the joint state'
            q[:7], v[:6] = q_base, v_base
        return q, v, ''

    def _torque_source(self, stamp, effort):
        cfg = self.config
        cmd = self._command
        # a trajectory stays valid for the timeout after its last point takes effect
        fresh = cmd is not None and 0.0 <= stamp - cmd[0] <= cfg.command_timeout + cmd[1][-1]
        if cmd is not None and not fresh and cfg.torque_source in ('auto', 'command'):
            self.counters['stale_commands'] += 1
        if cfg.torque_source in ('auto', 'command') and fresh:
            return 'command', cmd
        if cfg.torque_source == 'command':
            return 'zero', None
        if cfg.torque_source in ('auto', 'effort') and effort is not None:
            return 'effort', effort
        return 'zero', None

    # ------------------------------------------------------------------ prediction
    def step(self, stamp, q_joints, v_joints, effort=None, now=None):
        """Predict from one measured state (arrays in ``model.joint_names`` order).

        ``stamp``: the state's time stamp (s); ``now``: the receiver's clock (s), for the
        future-stamp check (defaults to ``stamp``). Returns :class:`OnlineResult` or None.
        Equivalent to :meth:`prepare`, :meth:`run`, :meth:`finish` and, for a command,
        :meth:`feedforward`; a threaded front end calls these separately so that only
        :meth:`prepare` and :meth:`finish` need its lock.
        """
        job = self.prepare(stamp, q_joints, v_joints, effort, now)
        if job is None:
            return None
        result = self.finish(job, self.run(job))
        if result is not None and job.source == 'command' and self.config.feedforward:
            ff = self.finish_feedforward(self.feedforward(job))
            result.feedforward = ff
        return result

    def prepare(self, stamp, q_joints, v_joints, effort=None, now=None):
        """Validate one measured state against the stored inputs; a :class:`PredictionJob`.

        Reads and updates the stored command/odometry/stamp state and the counters (hold
        the front end's lock). Returns None, with the reason in :attr:`last_error`, for an
        invalid input.
        """
        cfg = self.config
        self.counters['joint_states'] += 1
        now = stamp if now is None else now
        q_joints = np.asarray(q_joints, dtype=float)
        v_joints = np.zeros_like(q_joints) if v_joints is None else np.asarray(v_joints, float)
        if effort is not None:
            effort = np.asarray(effort, dtype=float)
        if not (all_finite(q_joints, v_joints) and (effort is None or all_finite(effort))):
            return self._fail('invalid_joint_states', 'joint state: non-finite values')
        if not math.isfinite(stamp):
            return self._fail('invalid_joint_states', 'joint state: non-finite stamp')
        if stamp < self._last_stamp:
            return self._fail('stamp_backwards',
                              f'joint state stamp {stamp:.6f} before the last one '
                              f'{self._last_stamp:.6f}')
        if stamp > now + cfg.max_future:
            return self._fail('stamp_future',
                              f'joint state stamp {stamp - now:.3f} s in the future')
        q, v, err = self.configuration(stamp, q_joints, v_joints)
        if q is None:
            return self._fail('missing_odometry', err)
        self._last_stamp = stamp
        source, data = self._torque_source(stamp, effort)
        torque = command = None
        if source == 'command':
            if self._schedule is None or self._schedule[0] is not data:
                # one schedule per stored command (it serves every state until the next one)
                t_cmd, offsets, q_des, v_des, tau_ff, kp, kd = data
                self._schedule = (data, CommandSchedule(t_cmd + offsets, q_des, v_des, tau_ff,
                                                        kp, kd))
            command = self._schedule[1]
        elif source == 'effort':
            full = np.zeros(self.model.nv)
            full[self.iv] = data
            torque = TorqueSchedule.constant(full, t0=stamp)
        return PredictionJob(stamp, q, v, source, data, torque, command)

    def run(self, job):
        """Predict for a prepared job; an :class:`OnlineResult` or a ``(counter, reason)`` pair.

        All output points (the horizon, or the first output step without ``trajectory``).
        Touches no shared state but the predictor's own caches: a threaded front end runs
        it outside its lock and hands the outcome to :meth:`finish`. Equivalent to
        :meth:`run_first` followed, for an incomplete result, by :meth:`run_rest`.
        """
        first = self.run_first(job)
        if isinstance(first, OnlineResult) and not first.complete:
            return self.run_rest(job, first)
        return first

    def _continues(self, job):
        """Return True if the horizon can continue from the first output step (same grid).

        With fixed steps equal to the output step and no input breakpoint inside the first
        step, the horizon's first step is the one-step prediction and the rest restarts from
        its end on the same step grid: the first point can be published before the rest is
        solved, and the points equal those of one solve over the horizon to rounding (unless
        Newton fails in a step and the solver splits it: then the two solves may split
        differently, and differ by the method's error). Contact models keep the single solve.
        """
        cfg = self.config
        step = self.predictor.config.step
        if not (cfg.trajectory and self._n_out > 1 and step is not None
                and abs(cfg.output_step - step) <= 1e-9 * step and self.model.contact is None):
            return False
        t1 = job.stamp + cfg.output_step
        return not any(len(s.breakpoints(job.stamp, t1)) for s in (job.torque, job.command)
                       if s is not None)

    def run_first(self, job):
        """Predict what the first output point needs; an :class:`OnlineResult` or a failure.

        Without ``trajectory``, or when the horizon can continue from the first output step
        (:meth:`_continues`), one step (:meth:`Predictor.predict_step`, the compiled fast
        path where it applies) and the result holds the first output point only, with
        ``complete`` False if the horizon is still to be solved (:meth:`run_rest`);
        otherwise the whole horizon in one solve.
        """
        cfg = self.config
        stamp = job.stamp
        start = time.perf_counter()
        partial = cfg.trajectory and self._continues(job)
        one_step = partial or not cfg.trajectory
        try:
            if one_step:
                traj = self.predictor.predict_step(job.q, job.v, cfg.output_step, t0=stamp,
                                                   torque=job.torque, command=job.command)
            else:
                traj = self.predictor.predict(job.q, job.v, cfg.horizon, t0=stamp,
                                              torque=job.torque, command=job.command)
        except (ValueError, np.linalg.LinAlgError, PredictionError) as exc:
            return 'failed_predictions', f'prediction: {exc}'
        outcome = self._points(stamp, traj, 1 if one_step else self._n_out, start, job.source)
        if partial and isinstance(outcome, OnlineResult):
            outcome.complete = False
        return outcome

    def run_rest(self, job, first):
        """Continue an incomplete :meth:`run_first` result over the horizon.

        Returns the result with all output points (the first one as published), the work
        and solve time of both solves, or a ``(counter, reason)`` pair. The steps of
        :class:`RestOfHorizon`, all at once.
        """
        rest = self.rest_of_horizon(job, first)
        while not rest.done:
            rest.step()
        return rest.result()

    def rest_of_horizon(self, job, first):
        """Return the rest of the horizon after ``first`` (:meth:`run_first`), step by step."""
        if self._rest_predictor is None:
            self._rest_predictor = Predictor(self.model, self.predictor.config)
        return RestOfHorizon(self, self._rest_predictor, job, first)

    def _rest_data(self):
        """Pinocchio data of the rest of the horizon's dynamics (RestOfHorizon)."""
        if self._rest_pin_data is None:
            self._rest_pin_data = self.model.pin_model.createData()
        return self._rest_pin_data

    def _points(self, stamp, traj, n_out, start, source, skip=0):
        """Output points ``skip`` .. ``n_out - 1`` of a prediction; a result or a failure."""
        cfg = self.config
        if not traj.success:
            return 'failed_predictions', f'prediction failed: {traj.message}'
        info = traj.info
        if isinstance(traj, StepResult):
            times = np.array([traj.t])
            q_out, v_out, a_out, tau_out = (x[None] for x in (traj.q, traj.v, traj.a, traj.tau))
            err_q, err_v = np.array([traj.error_q]), np.array([traj.error_v])
            err_vec = traj.error_vector
        else:
            times = stamp + cfg.output_step * np.arange(1, n_out + 1)
            times[-1] = min(times[-1], traj.t_end)
            times = times[skip:]
            q_out, v_out, a_out = traj.at(times, acceleration=True)
            tau_out = np.array([traj.applied_torque(t, qq, vv)
                                for t, qq, vv in zip(times, q_out, v_out)])
            err_q, err_v = traj.error_at(times)
            err_vec = None
        elapsed = time.perf_counter() - start
        if not all_finite(q_out, v_out, a_out, tau_out):
            return 'non_finite_predictions', 'prediction produced non-finite values'
        return OnlineResult(
            t0=stamp, times=times, q=q_out, v=v_out, a=a_out, tau=tau_out,
            joint_q=self.joint_positions(q_out), joint_v=v_out[:, self.iv],
            joint_a=a_out[:, self.iv], joint_tau=tau_out[:, self.iv], source=source,
            feedforward=None, solve_time=elapsed, info=info, error_q=err_q, error_v=err_v,
            error_vector=err_vec)

    def finish(self, job, outcome):
        """Record the outcome of :meth:`run` (counters, statistics); the result or None."""
        if not isinstance(outcome, OnlineResult):
            return self._fail(*outcome)
        self.counters['predictions'] += 1
        self._solve_times.append(outcome.solve_time)
        self._newton += outcome.info['newton_iterations']
        self._rejected += outcome.info['rejected_steps']
        return outcome

    def finish_rest(self, first, outcome):
        """Record the outcome of :meth:`run_rest` after :meth:`finish` recorded ``first``.

        The prediction was counted with its first point; a failure of the rest counts as a
        failed prediction. Returns the complete result or None.
        """
        if not isinstance(outcome, OnlineResult):
            return self._fail(*outcome)
        if self._solve_times:
            self._solve_times[-1] = outcome.solve_time     # both solves of this input
        self._newton += outcome.info['newton_iterations'] - first.info['newton_iterations']
        self._rejected += outcome.info['rejected_steps'] - first.info['rejected_steps']
        return outcome

    def feedforward(self, job):
        """Feed-forward on top of the job's PD command reaching its target one step ahead.

        Returns the torque (joint order) or a ``(counter, reason)`` pair; like :meth:`run`
        it touches no shared state (record with :meth:`finish_feedforward`).
        """
        if job.source != 'command':
            raise ValueError('feed-forward needs a job with a command')
        cmd = job.command
        dt = self.config.output_step
        # target: the set-point in effect one output step ahead; the PD part of the command
        # (without its feed-forward) acts over the step
        q_des, v_des, _, _, _ = cmd(job.stamp + dt)
        pd_only = CommandSchedule(cmd.times, cmd.q_des, cmd.v_des, np.zeros_like(cmd.tau_ff),
                                  cmd.kp, cmd.kd)
        if self._ff_predictor is None:     # of its own, as run_rest's
            self._ff_predictor = Predictor(self.model, self.predictor.config)
        ff = self._ff_predictor.feedforward(job.q, job.v, q_des, v_des, dt, t0=job.stamp,
                                            command=pd_only)
        if not ff.success:
            return 'feedforward_failures', f'feed-forward: {ff.message}'
        tau0 = np.asarray(ff.tau0, dtype=float)
        if not np.all(np.isfinite(tau0)):
            return 'non_finite_predictions', 'feed-forward produced non-finite values'
        return tau0

    def finish_feedforward(self, outcome):
        """Record the outcome of :meth:`feedforward`; the torque or None."""
        if isinstance(outcome, tuple):
            return self._fail(*outcome)
        return outcome

    def joint_positions(self, q):
        """Joint positions of the rows of ``q`` (model joint order; continuous: angles)."""
        out = q[:, self.iq]          # a copy (fancy indexing)
        if self._any_cont:
            c = self._iq_cont
            out[:, self._cont] = np.arctan2(q[:, c + 1], q[:, c])
        return out

    # ------------------------------------------------------------------ statistics
    def statistics(self):
        """Solve-time statistics (s) over the last predictions and work totals."""
        st = np.array(self._solve_times)
        out = dict(self.counters)
        if st.size:
            out.update(solve_time_mean=float(st.mean()), solve_time_p50=float(np.median(st)),
                       solve_time_p99=float(np.quantile(st, 0.99)),
                       solve_time_max=float(st.max()))
        out.update(newton_iterations=self._newton, rejected_steps=self._rejected)
        return out


class RestOfHorizon:
    """The horizon after the first output point, one output step per :meth:`step`.

    Each step is a one-step prediction (:meth:`Predictor.predict_step`, the compiled fast
    path) from the previous point, on the grid ``stamp + k output_step`` -- the step grid of
    the first point, whose result starts it (:meth:`OnlinePredictor._continues`). Positions
    and velocities equal those of one solve over the horizon to the Newton tolerance (each
    step starts its Newton iteration afresh). The acceleration at a point is the dynamics
    at its predicted state: Pinocchio's ABA under the applied torque and the joint springs
    and dampers (the horizon has no contact model, see ``_continues``). Against a DOP853
    reference (test_online.py) that is as accurate as the end of the step polynomial and
    ~30x more than the start of the next one, which ``Trajectory.at`` gives at a step
    boundary. A front end can interleave the steps with other work: the node's
    receiver thread predicts newer joint states between them. Touches no shared state but
    the rest predictor's caches (hold the front end's lock for
    :meth:`OnlinePredictor.finish_rest`).
    """

    def __init__(self, online, predictor, job, first):
        self.online, self.predictor, self.job, self.first = online, predictor, job, first
        cfg = online.config
        self.times = job.stamp + cfg.output_step * np.arange(1, online._n_out + 1)
        self.times[0] = first.times[0]
        self._rows = []
        self._append(first.q[0], first.v[0], first.tau[0])
        self._errors = [(first.error_q[0], first.error_v[0])]
        self._error_vector = first.error_vector
        self._info = {k: v for k, v in first.info.items() if isinstance(v, (int, float))}
        self._elapsed = 0.0
        self.failure = None

    @property
    def done(self):
        """True when every point is computed or a step failed."""
        return self.failure is not None or len(self._rows) == len(self.times)

    def step(self):
        """Predict the next output point (or record the failure in :attr:`failure`)."""
        start = time.perf_counter()
        k = len(self._rows)
        q0, v0 = self._rows[-1][0], self._rows[-1][1]
        job = self.job
        # the step is output_step itself: times[k] - times[k-1] carries the rounding of
        # absolute stamps (~2e-7 s near 1.8e9 s), beyond the fast path's step tolerance
        try:
            out = self.predictor.predict_step(q0, v0, self.online.config.output_step,
                                              t0=float(self.times[k - 1]), torque=job.torque,
                                              command=job.command, error0=self._error_vector)
        except (ValueError, np.linalg.LinAlgError, PredictionError) as exc:
            self.failure = ('failed_predictions', f'prediction: {exc}')
            return
        if not out.success:
            self.failure = ('failed_predictions', f'prediction failed: {out.message}')
            return
        info, q1, v1, a1, tau1 = out.info, out.q, out.v, out.a, out.tau
        self._errors.append((out.error_q, out.error_v))
        self._error_vector = out.error_vector
        if not all_finite(q1, v1, a1, tau1):
            self.failure = ('non_finite_predictions', 'prediction produced non-finite values')
            return
        self._append(q1, v1, tau1)
        for key, value in info.items():
            if key in self._info and isinstance(value, (int, float)):
                self._info[key] += value
        self._elapsed += time.perf_counter() - start

    def _append(self, q, v, tau):
        m = self.predictor.model
        a = pin.aba(m.pin_model, self.online._rest_data(), q, v,
                    tau + m.passive_torque(q, v)).copy()
        self._rows.append((q, v, a, tau))

    def result(self):
        """Return the complete :class:`OnlineResult` or the ``(counter, reason)`` pair."""
        if self.failure is not None:
            return self.failure
        if not self.done:
            raise RuntimeError('the rest of the horizon is not computed yet')
        online, first = self.online, self.first
        q, v, a, tau = (np.array(x) for x in zip(*self._rows))
        err_q, err_v = (np.array(x) for x in zip(*self._errors))
        info = dict(first.info)
        info.update(self._info)
        return OnlineResult(
            t0=self.job.stamp, times=self.times.copy(), q=q, v=v, a=a, tau=tau,
            joint_q=online.joint_positions(q), joint_v=v[:, online.iv],
            joint_a=a[:, online.iv], joint_tau=tau[:, online.iv], source=self.job.source,
            feedforward=None, solve_time=first.solve_time + self._elapsed, info=info,
            error_q=err_q, error_v=err_v, error_vector=self._error_vector)


FEEDFORWARD_POLL = 0.1   # s between checks that the feed-forward process is alive
FEEDFORWARD_NICE = 10    # niceness of the feed-forward process


class FeedforwardProcess:
    """:meth:`OnlinePredictor.feedforward` in a process of its own.

    The feed-forward is a Python-heavy solve (milliseconds); in a thread beside a
    latency-critical one (the node's receiver) it holds the GIL for most of that time and
    every hand-over of the GIL delays the other thread. In a process of its own it shares
    nothing but the CPUs. The process (``multiprocessing`` spawn context: no fork of a
    process running DDS threads) is started at the first :meth:`solve`, with a copy of the
    model; each request carries the configurations, so parameter changes apply. One
    request at a time (the caller's thread waits, GIL released, for the answer).
    """

    def __init__(self, model):
        self.model = model
        self._proc = self._conn = None

    def solve(self, predictor_config, config, job):
        """Return what :meth:`OnlinePredictor.feedforward` returns for ``job``.

        A failure of the process itself (it ended, or cannot be started) is returned as a
        ``('feedforward_failures', reason)`` pair; the next call starts a new process.
        """
        try:
            if self._proc is None or not self._proc.is_alive():
                self._start()
            self._conn.send((predictor_config, config, job))
            while not self._conn.poll(FEEDFORWARD_POLL):      # GIL released while it waits
                if not self._proc.is_alive():
                    raise EOFError(f'ended with exit code {self._proc.exitcode}')
            return self._conn.recv()
        except (EOFError, OSError) as exc:
            self.close()
            return 'feedforward_failures', f'feed-forward process: {exc!r}'

    def _start(self):
        import multiprocessing
        ctx = multiprocessing.get_context('spawn')
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_feedforward_server, args=(child, self.model),
                                 name='dynamic_predictor_feedforward', daemon=True)
        self._proc.start()
        child.close()

    def close(self, timeout=5.0):
        """End the process (if started)."""
        proc, conn, self._proc, self._conn = self._proc, self._conn, None, None
        if proc is None:
            return
        try:
            conn.send(None)
        except (OSError, ValueError):
            pass
        proc.join(timeout)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout)
        conn.close()


def _feedforward_server(conn, model):
    """Serve :class:`FeedforwardProcess` requests in its process: requests in, outcomes out."""
    import os
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # the parent ends it (close, or exit)
    try:        # below the predictions beside it (and the controller) for the CPU
        os.nice(FEEDFORWARD_NICE)
    except OSError:
        pass
    online = {}
    while True:
        try:
            item = conn.recv()
        except (EOFError, OSError):
            return
        if item is None:
            return
        predictor_config, config, job = item
        key = repr((predictor_config, config))
        op = online.get(key)
        if op is None:
            op = online[key] = OnlinePredictor(model, predictor_config, config)
        try:
            out = op.feedforward(job)
        except Exception as exc:        # reported to the caller, the process keeps serving
            out = ('feedforward_failures', f'feed-forward: {exc!r}')
        conn.send(out)
