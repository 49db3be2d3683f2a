# SPDX-License-Identifier: Apache-2.0
"""The predictor beside a controller, without ROS: validation, commands, time, counters.

:class:`OnlinePredictor` is what the ROS node runs for every joint-state message, written as
plain Python on arrays so that it is testable without DDS and reusable by other front ends.
For each measured state it

1. validates the input: finite, plausible (:class:`StateLimits`: the URDF's joint limits
   with a margin, a velocity bound), a valid base state for a floating base; its stamp must
   continue the time line (:meth:`OnlinePredictor.prepare`: not far in the future, not
   going backwards; a jump is taken only when the next state confirms it, otherwise it is an
   outlier),
2. picks the torque the model applies (``torque_source``): ``command`` -- the actuator model
   driven by the newest stored command stamped at or before the state (up to
   ``command_tolerance`` after it), as long as it is fresh; ``effort`` -- the joint efforts of
   the state held constant (real robots log measured or estimated torque there); ``zero``;
   ``auto`` -- command if one applies, else effort if the message carries it, else zero,
3. predicts the first output step (and the horizon) and, for a command with a target, the
   feed-forward torque that reaches the target one step ahead,
4. returns the result, or ``None`` with the reason in :attr:`last_error`; counters in
   :attr:`counters` say what happened. A failed or non-finite prediction is never returned.

Time. Stamps are integer nanoseconds (``builtin_interfaces/Time`` as one int) end to end:
predicted stamps are ``stamp + k output_step`` exactly. The predictor's own time axis is float
seconds relative to a reference instant near the state (the stamp of the command in effect,
else the state's own stamp), never epoch seconds, whose rounding (~2e-7 s today) would move
input breakpoints and stamps.
"""

import collections
import math
from operator import attrgetter
import time

import numpy as np
import pinocchio as pin

from dynamic_predictor.inputs import CommandSchedule, CommandSpline, TorqueSchedule
from dynamic_predictor.online.config import (all_finite, COMMAND_HISTORY, COUNTERS, NS_PER_S,
                                             OnlineConfig, SOLVE_TIME_WINDOW, to_ns)
from dynamic_predictor.online.jobs import (OnlineResult, PredictionJob, RequestResult,
                                           StoredCommand)
from dynamic_predictor.online.limits import StateLimits
from dynamic_predictor.predictor import (PredictionError, Predictor, PredictorConfig,
                                        StepResult)
from dynamic_predictor.trajectory_command import CommandHistory


class OnlinePredictor:
    """Turn measured states and commands into predictions (see the module docstring)."""

    def __init__(self, model, predictor_config=None, config=None):
        self.model = model
        self.config = cfg = config or OnlineConfig()
        self.predictor = Predictor(model, predictor_config or PredictorConfig())
        # The horizon after the first step (run_rest, RestOfHorizon) and the feed-forward run
        # on predictors of their own: the one-step predictor's Jacobian/LU caches stay those
        # of the previous first step. (A front end that runs the feed-forward beside the
        # predictions uses ModelProcess: a solve of milliseconds in a thread beside the
        # predictions would hold the GIL they need.)
        self._rest_predictor = None
        self._rest_pin_data = None
        self._ff_predictor = None
        self.iq = np.array([j.idx_q for j in model.joints], dtype=int)
        self.iv = np.array([j.idx_v for j in model.joints], dtype=int)
        self._cont = np.array([j.kind == 'continuous' for j in model.joints], dtype=bool)
        self._any_cont = bool(self._cont.any())
        self.step_ns = to_ns(cfg.output_step)
        self.dt = self.step_ns / NS_PER_S          # the output step the predictor takes
        self._n_out = max(1, int(round(cfg.horizon / cfg.output_step)))
        self._horizon = self._n_out * self.dt
        k = np.arange(1, self._n_out + 1, dtype=np.int64)
        self._grid_ns, self._grid_s = k * self.step_ns, k * self.dt     # output_grid offsets
        self._timeout_ns = to_ns(cfg.command_timeout)
        self._trajectory_timeout_ns = (None if math.isinf(cfg.trajectory_timeout)
                                       else to_ns(cfg.trajectory_timeout))
        self._tolerance_ns = to_ns(cfg.command_tolerance)
        self._future_ns = to_ns(cfg.max_future)
        self._jump_ns = to_ns(cfg.max_stamp_jump)
        self._odom_ns = to_ns(cfg.odom_timeout)
        self._iq_lin = self.iq[~self._cont]          # joints stored as one coordinate
        self._iq_cont = self.iq[self._cont]          # continuous joints: (cos, sin) at c, c+1
        self.limits = StateLimits(model, cfg.position_margin, cfg.velocity_scale,
                                  cfg.max_velocity)
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.last_error = ''
        self._last_ns = None        # stamp of the last state on the time line
        self._jump_ns_pending = None  # a state's stamp that jumped, awaiting confirmation
        self._commands = CommandHistory(COMMAND_HISTORY, key=attrgetter('key_ns'))
        self._odom = None           # (stamp_ns, q_base, v_base)
        self.last_state = None      # (stamp_ns, q_joints, v_joints) of the last valid state
        self._solve_times = collections.deque(maxlen=SOLVE_TIME_WINDOW)
        self._state_errors = collections.deque(maxlen=SOLVE_TIME_WINDOW)  # published states'
        self._newton = 0
        self._rejected = 0

    def adopt_inputs(self, other):
        """Take over the counters, statistics, stored inputs and time line of another one.

        For a reconfiguration (new parameters): the new predictor continues where ``other``
        stopped.
        """
        self.counters = other.counters
        self._solve_times, self._state_errors = other._solve_times, other._state_errors
        self._newton, self._rejected = other._newton, other._rejected
        self._commands, self._odom = other._commands, other._odom
        self._last_ns, self._jump_ns_pending = other._last_ns, other._jump_ns_pending
        self.last_state = other.last_state

    # ------------------------------------------------------------------ inputs
    def fail(self, counter, message):
        """Count a failure under ``counter`` (one of :data:`COUNTERS`), say why; None."""
        self.counters[counter] += 1
        self.last_error = message
        return None

    def set_dropped(self, count):
        """Record the front end's total of joint states dropped before their prediction."""
        self.counters['dropped_joint_states'] = int(count)

    def set_command(self, stamp_ns, q_des, v_des, tau_ff, kp, kd):
        """Store a validated set point (arrays in ``model.joint_names`` order), a JointCommand.

        Applies from ``stamp_ns`` on, stale ``command_timeout`` after it. Commands are kept
        in the order they take effect (:data:`COMMAND_HISTORY` of them, in one
        :class:`~dynamic_predictor.trajectory_command.CommandHistory` with the trajectories);
        a state is predicted with the newest one in effect at its stamp (see
        :class:`OnlineConfig`: ``command_tolerance``).
        """
        self.counters['commands'] += 1
        n = len(self.iv)
        arrays = [np.asarray(x, dtype=float).reshape(1, -1) for x in (q_des, v_des, tau_ff,
                                                                      kp, kd)]
        if any(a.shape != (1, n) for a in arrays) or not all_finite(*arrays):
            return self.fail('invalid_commands', 'command: wrong lengths or non-finite values')
        stamp_ns = int(stamp_ns)
        self._commands.add(StoredCommand(stamp_ns, stamp_ns, stamp_ns, self._timeout_ns,
                                         CommandSchedule(np.zeros(1), *arrays)))
        return True

    def set_trajectory(self, trajectory):
        """Store a trajectory command (a ``trajectory_command.TrajectoryCommand``).

        In effect from its receipt (the trajectory controller's rule: it replaces the active
        command entirely), its last point held after it (stale ``trajectory_timeout`` later).
        """
        self.counters['commands'] += 1
        self._commands.add(StoredCommand(trajectory.receipt_ns, trajectory.start_ns,
                                         trajectory.end_ns, self._trajectory_timeout_ns,
                                         trajectory.command))
        return True

    def invalid_command(self, message):
        """Count a command rejected by the message layer."""
        self.counters['commands'] += 1
        return self.fail('invalid_commands', message)

    def set_odometry(self, stamp_ns, pose, twist):
        """Validate and store the base state (:meth:`StateLimits.base_state`)."""
        self.counters['odometry'] += 1
        q_base, v_base, reason = self.limits.base_state(pose, twist)
        if q_base is None:
            return self.fail('invalid_odometry', f'odometry: {reason}')
        self._odom = (int(stamp_ns), q_base, v_base)
        return True

    def invalid_odometry(self, message):
        """Count an odometry message rejected by the message layer."""
        self.counters['odometry'] += 1
        return self.fail('invalid_odometry', message)

    def invalid_joint_state(self, message):
        """Count a joint state rejected by the message layer."""
        self.counters['joint_states'] += 1
        return self.fail('invalid_joint_states', message)

    # ------------------------------------------------------------------ time
    def reset_time(self, counter='clock_jumps', keep=None):
        """Start a new time line: forget the last stamp and the inputs of the old one.

        ``keep``: ``(lo_ns, hi_ns)``: commands and odometry stamped inside it are kept (they
        belong to the new line); default none. Counted in ``counter``.
        """
        self.counters[counter] += 1
        self._last_ns = self._jump_ns_pending = self.last_state = None
        lo, hi = keep if keep is not None else (1, 0)
        self._commands.keep_between(lo, hi)
        if self._odom is not None and not lo <= self._odom[0] <= hi:
            self._odom = None

    def _check_stamp(self, stamp_ns, now_ns):
        """Place a state's stamp on the time line: None if it continues it, else a failure.

        Further than ``max_future`` ahead of the receiver's clock: rejected. Within
        ``max_stamp_jump`` of the previous stamp: accepted going forward, rejected going
        backwards (out of order). Beyond it, either way: held (``stamp_jumps``, not predicted)
        until the next state says what it was -- one that continues from it confirms a new
        time line (a bag loop, a simulation reset: ``time_resets``, the inputs of the old line
        are dropped), one that continues the old line makes it an isolated outlier
        (``stamp_outliers``).
        """
        if stamp_ns > now_ns + self._future_ns:
            return 'stamp_future', (f'joint state stamp {(stamp_ns - now_ns) / NS_PER_S:.3f} s '
                                    'in the future')
        last = self._last_ns
        if last is None:
            return None
        jump = self._jump_ns
        d = stamp_ns - last
        pending = self._jump_ns_pending
        if -jump <= d <= jump:
            if d < 0:
                return 'stamp_backwards', (f'joint state stamp {d / NS_PER_S:.6f} s before the '
                                           'last one')
            if pending is not None:
                self._jump_ns_pending = None
                self.counters['stamp_outliers'] += 1
            return None
        if pending is not None and 0 <= stamp_ns - pending <= jump:
            self.reset_time('time_resets', keep=(pending - jump, stamp_ns + jump))
            return None
        if pending is not None:
            self.counters['stamp_outliers'] += 1
        self._jump_ns_pending = stamp_ns
        return 'stamp_jumps', (f'joint state stamp {d / NS_PER_S:+.3f} s from the last one: '
                               'held until the next state confirms it')

    # ------------------------------------------------------------------ state
    def _set_joints(self, q, v, q_joints, v_joints):
        """Write joint arrays (model order; continuous joints as angles) into Pinocchio q, v."""
        if self._any_cont:
            cont = self._cont
            q[self._iq_lin] = q_joints[~cont]
            c = self._iq_cont
            q[c], q[c + 1] = np.cos(q_joints[cont]), np.sin(q_joints[cont])
        else:
            q[self.iq] = q_joints
        v[self.iv] = v_joints

    def configuration(self, stamp_ns, q_joints, v_joints):
        """Pinocchio ``(q, v, '')`` from joint arrays (+ the stored base state), or a reason."""
        m = self.model
        q = np.zeros(m.nq)
        v = np.zeros(m.nv)
        self._set_joints(q, v, q_joints, v_joints)
        if m.floating_base:
            if self._odom is None:
                return None, None, 'no odometry received (floating-base robot)'
            t_odom, q_base, v_base = self._odom
            if abs(stamp_ns - t_odom) > self._odom_ns:
                return None, None, (f'odometry is {(stamp_ns - t_odom) / NS_PER_S:.3f} s from '
                                    'the joint state')
            q[:7], v[:6] = q_base, v_base
        return q, v, ''

    def check_joint_state(self, q_joints, v_joints, effort=None):
        """Return '' for a usable measured state (finite, plausible), else (counter, reason)."""
        if self.limits.plausible(q_joints, v_joints) and (effort is None
                                                            or all_finite(effort)):
            return ''
        if not (all_finite(q_joints, v_joints) and (effort is None or all_finite(effort))):
            return 'invalid_joint_states', 'joint state: non-finite values'
        return 'implausible_joint_states', f'joint state: {self.limits.check(q_joints, v_joints)}'

    def _command_for(self, stamp_ns):
        """Return the stored command for a state: ``(command or None, why none applies)``.

        The newest command in effect at ``stamp_ns + command_tolerance``; it applies unless
        it is stale (``stamp_ns - end_ns > timeout_ns``). The commands it replaced are
        forgotten (states move forward).
        """
        cmds = self._commands
        if not cmds:
            return None, ''
        limit = stamp_ns + self._tolerance_ns
        cmd = cmds.at(limit)
        if cmd is None:
            return None, 'commands_ahead'
        cmds.forget_before(limit)
        if cmd.timeout_ns is None or stamp_ns - cmd.end_ns <= cmd.timeout_ns:
            return cmd, ''
        return None, 'stale_commands'

    def _torque_source(self, stamp_ns, effort):
        cfg = self.config
        use_cmd = cfg.torque_source in ('auto', 'command')
        cmd, why = self._command_for(stamp_ns) if use_cmd else (None, '')
        if why:
            self.counters[why] += 1
        if cmd is not None:
            return 'command', cmd
        if cfg.torque_source == 'command':
            return 'zero', None
        if cfg.torque_source in ('auto', 'effort') and effort is not None:
            return 'effort', effort
        return 'zero', None

    # ------------------------------------------------------------------ prediction
    def step(self, stamp_ns, q_joints, v_joints, effort=None, now_ns=None):
        """Predict from one measured state (arrays in ``model.joint_names`` order).

        ``stamp_ns``: the state's stamp; ``now_ns``: the receiver's clock, for the
        future-stamp check (defaults to ``stamp_ns``). Returns :class:`OnlineResult` or None.
        Equivalent to :meth:`prepare`, :meth:`run`, :meth:`finish` and, for a command,
        :meth:`feedforward`; a threaded front end calls these separately so that only
        :meth:`prepare` and :meth:`finish` need its lock. A trajectory with a point beyond
        ``max_error`` makes the result None here (counted, :meth:`accept_trajectory`).
        """
        job = self.prepare(stamp_ns, q_joints, v_joints, effort, now_ns)
        if job is None:
            return None
        result = self.finish(job, self.run(job))
        if result is not None and result.times.shape[0] > 1:
            result = self.accept_trajectory(result)
        if result is not None and job.source == 'command' and self.config.feedforward:
            result.feedforward = self.finish_feedforward(self.feedforward(job))
        return result

    def prepare(self, stamp_ns, q_joints, v_joints, effort=None, now_ns=None):
        """Validate one measured state against the stored inputs; a :class:`PredictionJob`.

        Reads and updates the stored command/odometry/time-line state and the counters (hold
        the front end's lock). Returns None, with the reason in :attr:`last_error`, for an
        invalid input.
        """
        self.counters['joint_states'] += 1
        stamp_ns = int(stamp_ns)
        now_ns = stamp_ns if now_ns is None else int(now_ns)
        q_joints = np.asarray(q_joints, dtype=float)
        v_joints = np.zeros_like(q_joints) if v_joints is None else np.asarray(v_joints, float)
        if effort is not None:
            effort = np.asarray(effort, dtype=float)
        bad = self.check_joint_state(q_joints, v_joints, effort)
        if bad:
            return self.fail(*bad)
        bad = self._check_stamp(stamp_ns, now_ns)
        if bad:
            return self.fail(*bad)
        self._last_ns = stamp_ns
        self.last_state = (stamp_ns, q_joints, v_joints)
        q, v, err = self.configuration(stamp_ns, q_joints, v_joints)
        if q is None:
            return self.fail('missing_odometry', err)
        source, data = self._torque_source(stamp_ns, effort)
        torque = command = None
        ref_ns = stamp_ns
        if source == 'command':
            command, ref_ns = data.command, data.ref_ns
        elif source == 'effort':
            full = np.zeros(self.model.nv)
            full[self.iv] = data
            torque = TorqueSchedule.constant(full)
        return PredictionJob(stamp_ns, ref_ns, (stamp_ns - ref_ns) / NS_PER_S, q, v, q_joints,
                             v_joints, source, torque, command, bool(self._commands))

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
                and abs(self.dt - step) <= 1e-9 * step and self.model.contact is None):
            return False
        t1 = job.t0 + self.dt
        return not any(len(s.breakpoints(job.t0, t1)) for s in (job.torque, job.command)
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
        start = time.perf_counter()
        partial = cfg.trajectory and self._continues(job)
        one_step = partial or not cfg.trajectory
        try:
            if one_step:
                traj = self.predictor.predict_step(job.q, job.v, self.dt, t0=job.t0,
                                                   torque=job.torque, command=job.command)
            else:
                traj = self.predictor.predict(job.q, job.v, self._horizon, t0=job.t0,
                                              torque=job.torque, command=job.command)
        except (ValueError, np.linalg.LinAlgError, PredictionError) as exc:
            return 'failed_predictions', f'prediction: {exc}'
        outcome = self._points(job, traj, 1 if one_step else self._n_out, start)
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

    def output_grid(self, job, n_out=None):
        """``(stamps_ns, times)`` of output points 1 .. ``n_out`` (default: the horizon's)."""
        n = self._n_out if n_out is None else n_out
        return job.stamp_ns + self._grid_ns[:n], job.t0 + self._grid_s[:n]

    def _points(self, job, traj, n_out, start):
        """Output points 1 .. ``n_out`` of a prediction; a result or a failure."""
        stamps, times = self.output_grid(job, n_out)
        if isinstance(traj, StepResult):
            end = step_end(traj)
            if len(end) == 2:
                return end
            q1, v1, a1, tau1, info, eq, ev, err_vec = end
            q_out, v_out, a_out, tau_out = q1[None], v1[None], a1[None], tau1[None]
            err_q, err_v = np.array([eq]), np.array([ev])
        else:
            if not traj.success:
                return 'failed_predictions', f'prediction failed: {traj.message}'
            info = traj.info
            times[-1] = min(times[-1], traj.t_end)
            q_out, v_out, a_out = traj.at(times, acceleration=True)
            tau_out = np.array([traj.applied_torque(t, qq, vv)
                                for t, qq, vv in zip(times, q_out, v_out)])
            err_q, err_v = traj.error_at(times)
            err_vec = None
        elapsed = time.perf_counter() - start
        if not all_finite(q_out, v_out, a_out, tau_out):
            return 'non_finite_predictions', 'prediction produced non-finite values'
        joint_q = self.joint_positions(q_out)
        reason = self.limits.check_predicted(joint_q)
        if reason:
            return 'implausible_predictions', reason
        return OnlineResult(
            stamp_ns=job.stamp_ns, stamps_ns=stamps, times=times, q=q_out, v=v_out, a=a_out,
            tau=tau_out, joint_q=joint_q, joint_v=v_out[:, self.iv],
            joint_a=a_out[:, self.iv], joint_tau=tau_out[:, self.iv], source=job.source,
            feedforward=None, solve_time=elapsed, info=info, error_q=err_q, error_v=err_v,
            error_vector=err_vec)

    def inaccurate(self, error_q, what='prediction', first_point=1):
        """Return '' when every estimate of ``error_q`` is within ``max_error``, else why.

        A NaN estimate (unknown error) is never within it. ``first_point``: the number of
        the point of ``error_q[0]`` in the message.
        """
        limit = self.config.max_error
        if error_q.shape[0] == 1:
            worst = float(error_q[0])
            if worst <= limit:
                return ''
            k = 0
        else:
            if (error_q <= limit).all():
                return ''
            k = int(np.flatnonzero(~(error_q <= limit))[0])
            worst = float(error_q[k])
        return (f'{what}: estimated position error {worst:.3g} at point {k + first_point} '
                f'exceeds max_error {limit:.3g}: not published')

    def finish(self, job, outcome):
        """Record the outcome of :meth:`run_first` (counters, statistics); the result or None.

        The predicted state (the first output point) is published only when its estimate is
        within ``max_error`` (else ``inaccurate_predictions``); the trajectory of a complete
        result is judged on all of its points by :meth:`accept_trajectory`.
        """
        if not isinstance(outcome, OnlineResult):
            return self.fail(*outcome)
        reason = self.inaccurate(outcome.error_q[:1], 'predicted state')
        if reason:
            return self.fail('inaccurate_predictions', reason)
        self.counters['predictions'] += 1
        self._solve_times.append(outcome.solve_time)
        self._state_errors.append(float(outcome.error_q[0]))
        self._newton += outcome.info['newton_iterations']
        self._rejected += outcome.info['rejected_steps']
        return outcome

    def accept_trajectory(self, result):
        """Return a complete result whose every point is within ``max_error``, else None.

        A trajectory with a point beyond it is withheld and counted
        (``inaccurate_predictions``; its predicted state, judged on its own point, may have
        been published).
        """
        reason = self.inaccurate(result.error_q, 'predicted trajectory')
        if reason:
            return self.fail('inaccurate_predictions', reason)
        return result

    def finish_rest(self, first, outcome):
        """Record the outcome of :meth:`run_rest` after :meth:`finish` recorded ``first``.

        The prediction was counted with its first point; a failure of the rest counts as a
        failed prediction, a point beyond ``max_error`` as an inaccurate one
        (:meth:`accept_trajectory`). Returns the complete result or None.
        """
        if not isinstance(outcome, OnlineResult):
            return self.fail(*outcome)
        if self.accept_trajectory(outcome) is None:
            return None
        if self._solve_times:
            self._solve_times[-1] = outcome.solve_time     # both solves of this input
        self._newton += outcome.info['newton_iterations'] - first.info['newton_iterations']
        self._rejected += outcome.info['rejected_steps'] - first.info['rejected_steps']
        return outcome

    # ------------------------------------------------------------------ feed-forward
    def feedforward(self, job):
        """Feed-forward torque of a commanded job, in joint order, as ``feedforward_mode`` says.

        The solve: the τ_ff on top of the job's PD command that takes the joints to the set
        point in effect one output step ahead (:meth:`Predictor.feedforward`, jointly with the
        HOP step). ``tau_ff`` mode returns it; ``total`` adds the PD term at the measured
        state (``kp (q_des - q) + kd (v_des - v)`` at the state's time): the whole torque an
        effort controller applies. Returns the torque or a ``(counter, reason)`` pair; like
        :meth:`run` it touches no shared state (record with :meth:`finish_feedforward`).
        """
        if job.source != 'command':
            raise ValueError('feed-forward needs a job with a command')
        cmd = job.command
        dt = self.dt
        # target: the set-point in effect one output step ahead; the PD part of the command
        # (without its feed-forward) acts over the step
        q_des, v_des, _, _, _ = cmd(job.t0 + dt)
        if isinstance(cmd, CommandSpline):
            pd_only = CommandSpline(cmd.q_des_pp, cmd.v_des_pp, None, cmd.kp, cmd.kd)
        else:
            pd_only = CommandSchedule(cmd.times, cmd.q_des, cmd.v_des,
                                      np.zeros_like(cmd.tau_ff), cmd.kp, cmd.kd)
        if self._ff_predictor is None:     # of its own, as run_rest's
            self._ff_predictor = Predictor(self.model, self.predictor.config)
        try:
            ff = self._ff_predictor.feedforward(job.q, job.v, q_des, v_des, dt, t0=job.t0,
                                                command=pd_only)
        except (ValueError, np.linalg.LinAlgError, PredictionError) as exc:
            return 'feedforward_failures', f'feed-forward: {exc}'
        if not ff.success:
            return 'feedforward_failures', f'feed-forward: {ff.message}'
        tau = np.asarray(ff.tau0, dtype=float)
        if self.config.feedforward_mode == 'total':
            q_now, v_now, _, kp, kd = pd_only(job.t0)
            tau = tau + kp * (q_now - job.q_joints) + kd * (v_now - job.v_joints)
        if not np.all(np.isfinite(tau)):
            return 'non_finite_predictions', 'feed-forward produced non-finite values'
        return tau

    def finish_feedforward(self, outcome):
        """Record the outcome of :meth:`feedforward`; the torque or None."""
        if isinstance(outcome, tuple):
            return self.fail(*outcome)
        self.counters['feedforwards'] += 1
        return outcome

    def stale_feedforward(self):
        """Return the feed-forward of a state whose command is stale or ahead: zero, counted.

        In either mode: an effort controller then applies no torque rather than the last one
        it received (a forward-command controller holds its last value otherwise).
        """
        self.counters['stale_feedforwards'] += 1
        return np.zeros(len(self.iv))

    # ------------------------------------------------------------------ requests
    def request_job(self, stamp_ns, q_joints, v_joints, pose=None, twist=None, command=None):
        """Validate a prediction request: a :class:`PredictionJob` or ``(None, reason)``.

        The state checks of the topic (:meth:`check_joint_state`, the base state of
        :meth:`StateLimits.base_state`, required for a floating base); not the time line's
        (a request stands alone). ``command``: a :class:`StoredCommand` or None (then no
        actuator torque). Touches neither the counters nor the stored inputs.
        """
        q_joints = np.asarray(q_joints, dtype=float)
        v_joints = np.zeros_like(q_joints) if v_joints is None else np.asarray(v_joints, float)
        bad = self.check_joint_state(q_joints, v_joints)
        if bad:
            return None, bad[1]
        m = self.model
        q = np.zeros(m.nq)
        v = np.zeros(m.nv)
        if m.floating_base:
            if pose is None:
                return None, 'a floating-base robot needs the initial base state'
            q_base, v_base, reason = self.limits.base_state(pose, twist)
            if q_base is None:
                return None, reason
            q[:7], v[:6] = q_base, v_base
        self._set_joints(q, v, q_joints, v_joints)
        ref_ns = stamp_ns if command is None else command.ref_ns
        return PredictionJob(int(stamp_ns), int(ref_ns), (stamp_ns - ref_ns) / NS_PER_S, q, v,
                             q_joints, v_joints, 'command' if command else 'zero', None,
                             None if command is None else command.command), ''

    def predict_request(self, job):
        """Predict a request's horizon (``config.horizon``, points every ``output_step``).

        One solve over the horizon; each point carries the engine's error estimate
        (``Trajectory.error_at``), and a point beyond ``max_error`` fails the request.
        Returns :class:`RequestResult` or ``(counter, reason)``.
        """
        try:
            traj = self.predictor.predict(job.q, job.v, self._horizon, t0=job.t0,
                                          command=job.command)
        except (ValueError, np.linalg.LinAlgError, PredictionError) as exc:
            return 'failed_predictions', f'prediction: {exc}'
        if not traj.success:
            return 'failed_predictions', f'prediction failed: {traj.message}'
        stamps, times = self.output_grid(job)
        times[-1] = min(times[-1], traj.t_end)
        q_out, v_out, a_out = traj.at(times, acceleration=True)
        if not all_finite(q_out, v_out, a_out):
            return 'non_finite_predictions', 'prediction produced non-finite values'
        joint_q = self.joint_positions(q_out)
        reason = self.limits.check_predicted(joint_q)
        if reason:
            return 'implausible_predictions', reason
        error_q, error_v = traj.error_at(times)
        reason = self.inaccurate(error_q, 'prediction')
        if reason:
            return 'inaccurate_predictions', reason
        tau = np.array([traj.applied_torque(t, a, b) for t, a, b in zip(times, q_out, v_out)])
        iv = self.iv
        return RequestResult(
            stamps_ns=stamps, q=q_out, v=v_out, joint_q=joint_q,
            joint_v=v_out[:, iv], joint_a=a_out[:, iv], joint_tau=tau[:, iv], error_q=error_q,
            error_v=error_v,
            message=(f'{traj.info["steps"]} steps, {traj.info["newton_iterations"]} Newton '
                     f'iterations, {traj.info["solve_time"] * 1e3:.2f} ms; estimated position '
                     f'error at most {error_q.max():.3g}'))

    def joint_positions(self, q):
        """Joint positions of the rows of ``q`` (model joint order; continuous: angles)."""
        out = q[:, self.iq]          # a copy (fancy indexing)
        if self._any_cont:
            c = self._iq_cont
            out[:, self._cont] = np.arctan2(q[:, c + 1], q[:, c])
        return out

    # ------------------------------------------------------------------ statistics
    def statistics(self):
        """Statistics over the last predictions and work totals.

        Solve times (s) and the estimated position errors of the published predicted states.
        """
        st = np.array(self._solve_times)
        out = dict(self.counters)
        if st.size:
            out.update(solve_time_mean=float(st.mean()), solve_time_p50=float(np.median(st)),
                       solve_time_p99=float(np.quantile(st, 0.99)),
                       solve_time_max=float(st.max()))
        if self._state_errors:      # the estimates of the published predicted states
            err = np.array(self._state_errors)
            out.update(position_error_p50=float(np.median(err)),
                       position_error_max=float(err.max()))
        out.update(newton_iterations=self._newton, rejected_steps=self._rejected)
        return out


def step_end(out):
    """Return the end of a one-step prediction or ``(counter, why)``.

    The one place where the engine's one-step result (:class:`StepResult` of
    :meth:`Predictor.predict_step`) is read: ``(q, v, a, tau, info, error_q, error_v,
    error_vector)``, the last three the step's error estimates (``error_vector`` continues a
    chain of steps, :class:`RestOfHorizon`).
    """
    if not out.success:
        return 'failed_predictions', f'prediction failed: {out.message}'
    return (out.q, out.v, out.a, out.tau, out.info, out.error_q, out.error_v,
            out.error_vector)


class RestOfHorizon:
    """The horizon after the first output point, one output step per :meth:`step`.

    Each step is a one-step prediction (:meth:`Predictor.predict_step`, the compiled fast
    path) from the previous point, on the grid ``t0 + k output_step`` -- the step grid of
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
        self.stamps_ns, self.times = online.output_grid(job)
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
        try:
            out = self.predictor.predict_step(q0, v0, self.online.dt,
                                              t0=float(self.times[k - 1]), torque=job.torque,
                                              command=job.command, error0=self._error_vector)
        except (ValueError, np.linalg.LinAlgError, PredictionError) as exc:
            self.failure = ('failed_predictions', f'prediction: {exc}')
            return
        end = step_end(out)
        if len(end) == 2:
            self.failure = end
            return
        q1, v1, a1, tau1, info, err_q, err_v, self._error_vector = end
        self._errors.append((err_q, err_v))
        if not err_q <= self.online.config.max_error:    # the trajectory is withheld anyway
            self.failure = ('inaccurate_predictions', self.online.inaccurate(
                np.array([err_q]), 'predicted trajectory', first_point=k + 1))
            return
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
        joint_q = online.joint_positions(q)
        reason = online.limits.check_predicted(joint_q)
        if reason:
            return 'implausible_predictions', reason
        return OnlineResult(
            stamp_ns=self.job.stamp_ns, stamps_ns=self.stamps_ns.copy(),
            times=self.times.copy(), q=q, v=v, a=a, tau=tau,
            joint_q=joint_q, joint_v=v[:, online.iv],
            joint_a=a[:, online.iv], joint_tau=tau[:, online.iv], source=self.job.source,
            feedforward=None, solve_time=first.solve_time + self._elapsed, info=info,
            error_q=err_q, error_v=err_v, error_vector=self._error_vector)
