# SPDX-License-Identifier: Apache-2.0
"""The replay: stream a bag, predict at recorded samples, compare with the recording.

:func:`replay` is a pure function of the bag and the configuration (files are only read; an
optional ``sink`` receives every prediction, e.g. the output-bag writer of the CLI) and returns
a :class:`ReplayResult`, whose :attr:`~ReplayResult.statistics` merge exactly with those of
other replays (:class:`~.stats.ReplayStatistics`).

What is predicted
-----------------
At a sample ``i`` (time ``t_i``, recorded state ``q_i, v_i``) predictions start from the
recorded state: ONE STEP to the next sample ``t_{i+1}`` (at every ``every``-th sample) and a
HORIZON ``H`` ahead (at every ``horizon_every``-th sample). Offline the future inputs are
known, and they are applied as recorded, zero-order held (``hold: zero``) or linear between
consecutive samples (``hold: first_order``, for plants that followed continuous set points):

* ``torque_source: command`` -- the command topic's messages:

  - ``dynamic_predictor_interfaces/JointCommand`` drives the actuator model
    ``tau = tau_ff + kp (q_des - q) + kd (v_des - v)``; each command is in effect from its
    stamp until the next one;
  - ``trajectory_msgs/JointTrajectory`` is executed as ros2_control's
    joint_trajectory_controller does, by the node's own implementation
    (:mod:`dynamic_predictor.trajectory_command`, ``trajectory:`` its mode and the
    controller's parameters): splines from the recorded state at its receipt (the last
    joint-state sample at or before it; at equal stamps the sample comes first), through the
    points, the last one held; it takes over at its receipt (its stamp on the replay's
    clock). The model's gains are the controller's PD. Piecewise-constant set points (mode
    ``hold``, or a single point already due) enter the zero-order hold of the one-step
    batches; splines are polynomial and their one steps run one at a time;
  - ``std_msgs/Float64MultiArray`` (ros2_control's forward effort controllers,
    ``/<controller>/commands``): joint torques in the controller's joint order
    (``command_joints``, or the ``joints`` of the controller in the ``controllers``
    parameters YAML), stamped with the log time (the message has no header);

  before the first command the actuator applies nothing.
* ``torque_source: effort`` -- the recorded ``JointState.effort`` of sample ``k`` is applied
  over ``[t_k, t_{k+1})`` (a :class:`~dynamic_predictor.inputs.TorqueSchedule`); no actuator.
* ``torque_source: zero`` -- no input (springs and dampers of the model still act).

Floating base: the base pose and twist at each joint-state time come from
``nav_msgs/Odometry`` (twist in the child, base, frame: REP 105) or from ``/tf``
(``tf2_msgs/TFMessage``, the transform ``tf_frames.parent`` -> ``tf_frames.child``, default
``odom`` -> the model's root link). A ``/tf`` pose carries no twist: it is derived from
consecutive transforms ``T_{k-1}, T_k, T_{k+1}`` (steps ``h1 = t_k - t_{k-1}``, ``h2 =
t_{k+1} - t_k``) as the derivative at ``t_k`` of ``log6(T_k^-1 T(t))`` (whose derivative at
``t_k`` is exactly the body twist) by the second-order central difference on uneven steps::

    V_k = (h1^2 log6(T_k^-1 T_{k+1}) - h2^2 log6(T_k^-1 T_{k-1})) / (h1 h2 (h1 + h2))

-- linear and angular velocity of the base in the base frame, REP 105 odometry's convention
and Pinocchio's free-flyer velocity; error O(h^2). The first and last transforms have no
twist (samples there are unsynced). Between base samples, poses are interpolated (lerp and
slerp) and twists linearly, over gaps up to ``odom_max_gap``.

Comparisons
-----------
Errors are compared at recorded sample times only. The one step at ``t_{i+1}``; a horizon
prediction at EVERY recorded sample time within ``(t_i, t_i + H]`` (dense output,
``Trajectory.at``), each comparison in the lead bin of its lead ``t_k - t_i``: the bins are
centred (in log) on the ``checkpoints`` (the last one ``H``) and together cover ``(0, H]``
(:func:`~.stats.lead_bin_edges`), so every comparison counts and a bin is empty only when no
recorded sample lies at its leads -- then, and when it holds fewer than ``min_bin_samples``
comparisons, a warning says so. The position error is ``pin.difference(q_recorded,
q_predicted)`` (nv; for a floating base the first six entries are the base displacement in
the recorded base frame), the velocity error ``v_pred - v_rec``. Samples within ``H`` of the
end of the bag get no horizon prediction. When ``H`` equals the sample interval the one-step
prediction is also the horizon prediction (it is not solved twice).

Error estimates: a prediction that carries one (``Trajectory.error_at(times)``, a step
result's or ``StepBatch``'s ``error_q`` / ``error_v``: estimated max-norm errors of q and v)
enters calibration statistics beside its actual error (the same max-norms): per lead bin the
ratio actual / estimated (median, p95, max) and the fraction of comparisons whose actual
error exceeded the estimate, of the comparisons whose actual error is above
``calibration_floor`` (position, velocity); those at or below it are counted
(``below_floor``) but do not judge the estimate -- there the recording cannot resolve the
error (rounding, a simulation's own accuracy, a sensor's resolution), and a ratio would
measure the recording. The estimates enter at one place: :func:`~.accounting.horizon_estimate` and
:func:`~.accounting.step_estimate`.

The applied torque reported at ``t_{i+1}`` (``PredictionRecord.one_step``, the output bag's
effort) is that of the input in effect at ``t_{i+1}`` (a command stamped there counts).

Defective bags
--------------
Messages (of every replayed topic) are put back in stamp order within a window of
``reorder_window`` joint-state samples (a message logged up to that many samples late
takes its place); a joint state later than that is dropped and counted (``out_of_order``),
a command still applied from the time it was read (``late_commands``); a duplicate stamp is
dropped (``duplicate_samples``). A sample followed by a gap longer than ``max(H, 10 x`` the
median of the recent sample intervals``)`` gets no prediction across it (``gaps``). What the
bag reader skipped (messages that did not decode, damaged chunks; :class:`~.reader.BagSource`)
is counted too. Every counter that is not zero is a warning, in ``summary.json`` and on the
console; a bag without any usable sample gives ``usable = False`` and a ``reason``.

One-step predictions
--------------------
With a predictor that has ``predict_steps`` (:class:`~dynamic_predictor.predictor.
Predictor`) the one steps of up to ``STEP_BATCH`` samples are predicted in one call (one call
into C++), in sample order; their errors are taken when the batch returns. Otherwise
``predict_step`` (one compiled step, no Trajectory) or ``predict`` + ``Trajectory.at``. The
numbers are the same (``test/replay/test_replay_one_step.py``); the work counters are those the
predictor reports per row; a one step's solve time is then its row's share of the batch.
With ``overlap`` (the default) a batch is computed in a worker thread while the next samples
are read and decoded (the compiled stepper releases the GIL); every other prediction waits
for it, so the predictor sees the same calls in the same order and the results are the same
bit for bit. ``hold: first_order`` inputs are polynomial, not piecewise constant: their one
steps go through ``predict_step`` one at a time.

Memory
------
Only a window of samples covering ``H`` (plus one sample), the reorder window and the
commands in effect inside it are kept, plus the rows of at most two batches of one steps (one
queued, one in flight); statistics are streaming accumulators (:mod:`.stats`, added in fixed
blocks); the plot traces are a fixed-size buffer (``trace_samples``).
"""

from collections import deque
from concurrent.futures import ThreadPoolExecutor
import math
import time

import numpy as np
import pinocchio as pin

from dynamic_predictor.msgs.conversions import ConfigurationMap

from .accounting import Accounting, horizon_estimate, step_estimate
from .reader import BagSource
from .batches import Deferred, Pending, STEP_BATCH, StepBatchJob
from .config import make_predictor, ReplayConfig
from .intake import (COMMAND_TYPES, EPS_T, Intake, JOINT_STATE, JOINT_TRAJECTORY, ODOMETRY,
                     ReplayInputError, TF_MESSAGE)
from .result import describe_predictor, PredictionRecord, ReplayResult
from .robot import resolve_robot, RobotChoice, RobotNotFound
from .schedules import Inputs, SplineInputs, Unrepresentable

__all__ = ['replay', 'prepare', 'Replayer', 'ReplayInputError']

#: a sample interval longer than this many times the median of the recent ones (and than the
#: horizon) is a gap: no prediction across it
GAP_FACTOR = 10.0
#: recent sample intervals whose median defines a gap
_GAP_HISTORY = 15


# ------------------------------------------------------------------ the replay
class Replayer:
    """One replay of one bag (:func:`replay` builds and runs it)."""

    def __init__(self, source, config, predictor, sink, progress, robot_choice=None):
        self.source = source
        self.cfg = config
        self.pred = predictor
        self.model = predictor.model
        self.sink = sink
        self.progress = progress
        self.robot_choice = robot_choice or RobotChoice('predictor', self.model.name,
                                                        f'robot {self.model.name} (the '
                                                        'predictor\'s model)')
        m = self.model
        self.joints = list(m.joint_names)
        self.nj = len(self.joints)
        self.act_v = np.array([j.idx_v for j in m.joints], dtype=int)
        self.nv = m.nv
        coords = [''] * m.nv
        if m.floating_base:
            coords[:6] = ['base_x', 'base_y', 'base_z', 'base_rx', 'base_ry', 'base_rz']
        for j in m.joints:
            coords[j.idx_v] = j.name
        self.coords = coords
        self.acc = Accounting(m, config, coords, ConfigurationMap(m))
        self.counts = self.acc.counts
        self.window = deque()
        self.inputs = Inputs(config, m, self.window, self.counts)
        self.first_t = None
        self.intervals = deque(maxlen=_GAP_HISTORY)
        self.intake = Intake(config, m, self.acc, self.inputs, self.robot_choice,
                             self.add_sample)
        self._predict_step = getattr(predictor, 'predict_step', None)
        # one steps in batches (a Predictor's predict_steps); rows wait in step_queue. A
        # first-order hold is polynomial: predict_steps would take every row on its own
        self._predict_steps = (getattr(predictor, 'predict_steps', None)
                               if config.hold == 'zero' else None)
        self.step_queue = []
        self.step_queue_kind = None
        # a computed-or-computing batch whose rows are finished when the next one is submitted
        # (or at the end); with a worker thread it runs while the next samples are read
        self.in_flight = None
        self.last_job = None  # the horizon last submitted to the worker
        self.worker = None

    # ------------------------------------------------------------------ predictions
    def add_sample(self, s):
        """Take the next sample into the window (a gap before it marked) and predict."""
        t = s.t
        if self.first_t is None:
            self.first_t = t
        elif self.window:
            prev = self.window[-1]
            if t - prev.t > self.cfg.horizon + EPS_T and t - prev.t > self._gap_limit():
                prev.gap_after = True  # no prediction across it
                self.counts['gaps'] += 1
            else:
                self.intervals.append(t - prev.t)
        self.window.append(s)
        self._process(final=False)

    def _process(self, final):
        H = self.cfg.horizon
        w = self.window
        while len(w) >= 2:
            head = w[0]
            if not final and w[-1].t <= head.t + H + EPS_T:
                return
            try:
                self._predict_at(head, full_horizon=w[-1].t > head.t + H + EPS_T)
            except Unrepresentable:  # (counted where found)
                pass
            w.popleft()
        if final and w:
            w.popleft()

    def _call(self, kind, q0, v0, horizon, t0, torque, command):
        self._quiesce()
        return self._accept(kind, t0, *self._timed_predict(q0, v0, horizon, t0, torque,
                                                           command))

    def _timed_predict(self, q0, v0, horizon, t0, torque, command):
        """Run one ``predict`` call: ``(Trajectory or None, seconds, error text)``."""
        start = time.perf_counter()
        try:
            traj = self.pred.predict(q0, v0, horizon, t0=t0, torque=torque, command=command)
        except Exception as err:  # a predictor crash is a failed solve, counted and reported
            return None, 0.0, f'{type(err).__name__}: {err}'
        return traj, time.perf_counter() - start, ''

    def _accept(self, kind, t0, traj, elapsed, error):
        """Return the Trajectory of a ``predict`` call if it succeeded (accounted), else None."""
        if traj is None:
            self.acc.fail(kind, t0, error)
            return None
        if not traj.success:
            self.acc.fail(kind, t0, str(traj.message))
            return None
        self.acc.account(kind, elapsed, traj.info)
        return traj

    def _horizon(self, head, torque, command):
        """Predict ``head``'s horizon; with the worker thread, in it (a ``Deferred``).

        The worker runs its jobs in the order they were submitted, batches and horizons
        alike: the predictor sees the same calls in the same order as without it.
        """
        if self.worker is None:
            return self._call('horizon', head.q, head.v, self.cfg.horizon, head.t, torque,
                              command)
        fut = self.worker.submit(self._timed_predict, head.q, head.v, self.cfg.horizon,
                                 head.t, torque, command)
        self.last_job = fut
        return Deferred(fut, head.t)

    def _one_step(self, q0, v0, dt, t0, torque, command):
        """Predict one step: ``(q1, v1, tau1, estimate)`` at ``t0 + dt``, or None (failed).

        With a predictor that has ``predict_step`` (the compiled single fixed step, same
        numbers as ``predict``) no :class:`Trajectory` is built when the step is one fixed
        step. ``tau1``: the applied joint torque at ``t0 + dt`` (actuated joints) or None;
        ``estimate``: :func:`step_estimate` / :func:`horizon_estimate` of the result.
        """
        self._quiesce()
        step = self._predict_step
        if step is None:
            traj = self._call('one_step', q0, v0, dt, t0, torque, command)
            return None if traj is None else self._end_state(traj, t0 + dt)
        start = time.perf_counter()
        try:
            out = step(q0, v0, dt, t0=t0, torque=torque, command=command)
        except Exception as err:  # a predictor crash is a failed solve, counted and reported
            self.acc.fail('one_step', t0, f'{type(err).__name__}: {err}')
            return None
        elapsed = time.perf_counter() - start
        if not out.success:
            self.acc.fail('one_step', t0, str(out.message))
            return None
        self.acc.account('one_step', elapsed, out.info)
        # a step result (t, q, v, a, tau, success, message, info, error_q, error_v)
        tau = getattr(out, 'tau', None)
        return (out.q, out.v, None if tau is None else np.asarray(tau)[self.act_v],
                step_estimate(out))

    def _end_state(self, traj, t1):
        q1, v1 = traj.at([t1])
        tau1 = None
        tau = getattr(traj, 'tau', None)
        if tau is not None and len(tau):
            tau1 = np.asarray(tau[-1])[self.act_v]
        est = horizon_estimate(traj, np.array([t1]))
        if est is not None:
            est = (float(est[0][0]), float(est[1][0]))
        return q1[0], v1[0], tau1, est

    def _gap_limit(self):
        iv = sorted(self.intervals)
        typical = 0.5 * (iv[(len(iv) - 1) // 2] + iv[len(iv) // 2]) if iv else 0.0  # median
        return max(self.cfg.horizon, GAP_FACTOR * typical) + EPS_T

    def _predict_at(self, head, full_horizon):
        cfg = self.cfg
        one = head.index % cfg.every == 0
        hz = head.index % cfg.horizon_every == 0
        if not (one or hz):
            return
        w = self.window
        nxt = w[1]
        H = cfg.horizon
        t0 = head.t
        dt = nxt.t - t0
        if head.gap_after:
            return
        targets = []
        if hz and full_horizon:
            t_h = t0 + H + EPS_T
            if len(w) > 2 and w[2].t <= t_h:
                targets = [s for s in list(w)[1:] if s.t <= t_h]
            elif nxt.t <= t_h:
                targets = [nxt]
            # (a horizon shorter than the sample period has nothing to compare)
        elif hz:
            self.counts['horizon_skipped_at_end'] += 1
            hz = False
        same = bool(targets) and abs(H - dt) <= EPS_T  # the horizon is the one step
        if not (one or targets):
            return
        row = Pending(head, nxt, dt, full_horizon, targets, same, one, hz)
        if not (one or same):  # the horizon alone
            torque, command = self.inputs(t0, t0 + H)
            if self._predict_steps is not None:  # (finished in sample order with the batch)
                row.horizon = self._horizon(head, torque, command)
                row.step = False
                self.step_queue.append(row)
            else:
                row.horizon = self._call('horizon', head.q, head.v, H, t0, torque, command)
                self._finish(row, None)
            return
        if self._predict_steps is not None:  # the one step joins the batch
            if not same and targets:
                torque, command = self.inputs(t0, max(t0 + H, nxt.t))
                row.horizon = self._horizon(head, torque, command)
            self._queue_step(row)
            return
        # the one step's inputs, up to and including one that starts at its end (the input
        # in effect there: the applied torque reported at t1)
        torque, command = self.inputs(t0, nxt.t + 2 * EPS_T, t_at=nxt.t)
        res = self._one_step(head.q, head.v, dt, t0, torque, command)
        if targets and (res is None or not same):
            # (one step failed: the horizon of one step is predicted on its own)
            row.same = False
            torque, command = self.inputs(t0, max(t0 + H, nxt.t))
            row.horizon = self._call('horizon', head.q, head.v, H, t0, torque, command)
        self._finish(row, res)

    # -- one-step predictions in batches (Predictor.predict_steps)
    def _queue_step(self, row):
        """Queue ``row``'s one step; a batch runs when full or when the inputs' kind changes."""
        t0 = row.head.t
        if self.cfg.torque_source == 'zero':
            sel = None
        else:
            sel = self.inputs.rows(t0, row.nxt.t + 2 * EPS_T, t_at=row.nxt.t)  # as above
        if sel is not None and isinstance(sel[3], SplineInputs):
            # a trajectory's spline: not piecewise constant, no batch -- this row alone, in
            # sample order after the rows before it
            self._flush_steps()
            self._drain()
            row.step = False
            torque, command = self.inputs.schedule(sel)
            res = self._one_step(row.head.q, row.head.v, row.dt, t0, torque, command)
            self._horizon_of_failed_step(row, res, torque, command)
            self._finish(row, res)
            return
        kind = sel is not None
        if self.step_queue_kind is not None and kind != self.step_queue_kind:
            self._flush_steps()
        self.step_queue_kind = kind
        row.inputs = sel
        self.step_queue.append(row)
        if len(self.step_queue) >= STEP_BATCH:
            self._flush_steps()

    def _flush_steps(self):
        """Predict the queued one steps in one ``predict_steps`` call and finish their rows.

        The rows' inputs are concatenated into one schedule. Consecutive rows (one ends where
        the next starts) whose input at the junction is the same command (or effort) share it;
        where the next row starts with another input than the one the previous row has at its
        end (a command replaced after the previous row was queued), the next row and its
        inputs move to a stretch of the time axis of their own, one longest step later (the
        dynamics depend on time only through the inputs): no row sees another row's input.
        The rows run in sample order, as one step at a time would.
        """
        queued = self.step_queue
        if not queued:
            return
        self.step_queue = []
        self.step_queue_kind = None
        rows = [r for r in queued if r.step]
        if not rows:  # horizons alone: finished in order after the batch in flight
            job = StepBatchJob(queued, None, None, None, None)
            previous, self.in_flight = self.in_flight, job
            if previous is not None:
                self._finish_batch(previous)
            return
        n = len(rows)
        T0 = np.array([r.head.t for r in rows])
        DT = np.array([r.dt for r in rows])
        gap = float(DT.max())
        T0s = np.empty(n)  # the rows' start on the schedule's time axis
        times, vals = [], []
        with_inputs = rows[0].inputs is not None
        for k, r in enumerate(rows):
            share = False
            if k == 0:
                T0s[0] = T0[0]
            elif abs(T0[k] - (T0[k - 1] + DT[k - 1])) <= EPS_T:  # starts at the previous end
                end = T0s[k - 1] + DT[k - 1]
                share = not with_inputs or r.inputs[2][0] is vals[-1]
                T0s[k] = end if share else end + gap
            else:
                T0s[k] = T0[k] + (T0s[k - 1] - T0[k - 1])  # the previous row's shift
            if not with_inputs:
                continue
            t_in, v_in = r.inputs[1], r.inputs[2]
            if not share:
                times.append(T0s[k])
                vals.append(v_in[0])
            shift = T0s[k] - T0[k]
            t_end = T0[k] + DT[k] - EPS_T
            end = T0s[k] + DT[k]
            for t, v in zip(t_in[1:], v_in[1:]):
                times.append(end if t >= t_end else t + shift)  # (at the end: exactly there)
                vals.append(v)
        torque = command = None
        if with_inputs:
            torque, command = self.inputs.schedule((None, times, vals, None))
        Q = np.empty((n, self.model.nq))
        V = np.empty((n, self.nv))
        for k, r in enumerate(rows):
            Q[k] = r.head.q
            V[k] = r.head.v
        job = StepBatchJob(queued, self._predict_steps, (Q, V, DT, T0s),
                            {'torque': torque, 'command': command}, self.worker)
        previous, self.in_flight = self.in_flight, job
        if previous is not None:
            self._finish_batch(previous)

    def _quiesce(self):
        """Wait until the worker's jobs (if any) are computed: the predictor is then free."""
        if self.in_flight is not None:
            self.in_flight.wait()
        if self.last_job is not None:
            self.last_job.result()
            self.last_job = None

    def _drain(self):
        """Finish the batch in flight."""
        job, self.in_flight = self.in_flight, None
        if job is not None:
            self._finish_batch(job)

    def _finish_batch(self, job):
        """Errors, statistics and records of a computed batch's rows, in sample order."""
        batch = job.result()   # None: predict_steps raised -- every row on its own below
        rows = job.rows
        if batch is not None:
            ok = np.asarray(batch.success, dtype=bool)
            self.acc.account_batch(ok, batch.info)
            seconds = batch.info.get('solve_time')
        act = self.act_v
        k = -1
        for r in rows:
            if not r.step:  # a horizon alone (predicted already)
                self._finish(r, None)
                continue
            k += 1
            if batch is None:
                self._quiesce()   # (the next batch may be running: the predictor is shared)
                tq, cm = (None, None) if r.inputs is None else self.inputs.schedule(r.inputs)
                res = self._one_step(r.head.q, r.head.v, r.dt, r.head.t, tq, cm)
                self._horizon_of_failed_step(r, res, tq, cm)
            elif ok[k]:
                if seconds is not None:
                    self.acc.st.time_one.push(float(seconds[k]))
                res = (batch.q[k], batch.v[k], batch.tau[k][act], step_estimate(batch, k))
            else:
                self.acc.fail('one_step', r.head.t, str(batch.message[k]))
                res = None
                if r.same:
                    tq, cm = (None, None) if r.inputs is None else self.inputs.schedule(r.inputs)
                    self._horizon_of_failed_step(r, res, tq, cm)
            self._finish(r, res)

    def _horizon_of_failed_step(self, row, res, torque, command):
        """Predict the horizon on its own when it was the one step and that failed."""
        if row.same and res is None:
            row.same = False  # (the inputs of the one step: those of the horizon, H = dt)
            row.horizon = self._call('horizon', row.head.q, row.head.v, self.cfg.horizon,
                                     row.head.t, torque, command)

    def _finish(self, row, res):
        """Errors, calibration, traces and the sink record of one sample's predictions.

        ``res``: ``(q1, v1, tau1, estimate)`` of the one step, or None (failed or none);
        ``row.horizon``: the horizon's Trajectory (None: failed or none) unless ``row.same``
        (the one step).
        """
        t0 = row.head.t
        if isinstance(row.horizon, Deferred):  # computed in the worker thread
            row.horizon = self._accept('horizon', t0, *row.horizon.future.result())
        one_rec = h_rec = one_errors = None
        if res is not None:
            one_errors = self.acc.one_step(row.nxt, row.dt, res, row.one)
            if row.one:
                one_rec = (row.nxt.t, res[0], res[1], res[2])
        same = row.same and res is not None
        if row.hz and row.targets and (same or row.horizon is not None):
            h_rec = self.acc.horizon(t0, row.targets, None if same else row.horizon, res,
                                     one_errors)
        if self.sink is not None and (one_rec is not None or h_rec is not None):
            self.sink(PredictionRecord(t0, row.head.log_ns, one_rec, h_rec, self.intake.origin_ns))

    # ------------------------------------------------------------------ run
    def run(self):
        """Stream the bag and predict (with the worker thread when ``overlap``)."""
        if self.cfg.overlap and self._predict_steps is not None:
            self.worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix='replay-steps')
        try:
            self._run()
        finally:
            if self.worker is not None:
                self.worker.shutdown(wait=True)
                self.worker = None

    def _wanted(self):
        """Topic -> kind of the topics to read (the base pose: odometry and/or /tf)."""
        cfg = self.cfg
        topics = cfg.topics
        wanted = {topics['joint_states']: 'js'}
        if cfg.torque_source == 'command':
            wanted[topics['command']] = 'cmd'
        if self.intake.odom is not None:
            present = self.source.topics
            base = cfg.base_pose
            if base == 'auto' and present is not None:  # (neither: both reported missing)
                if topics['odom'] in present:
                    base = 'odom'
                elif topics['tf'] in present:
                    base = 'tf'

            if base in ('auto', 'odom'):
                wanted[topics['odom']] = 'odom'
            if base in ('auto', 'tf'):
                wanted[topics['tf']] = 'tf'
                self.intake.tf_child = cfg.tf_frames.get('child') or self._root_link()
        return wanted

    def _root_link(self):
        """Return the model's root link: the frame of its first body (the URDF's)."""
        pm = self.model.pin_model
        root_joint = 1 if self.model.floating_base else 0
        for f in pm.frames:
            if f.type == pin.FrameType.BODY and f.parentJoint == root_joint:
                return f.name
        return 'base_link'

    def _run(self):
        cfg = self.cfg
        src = self.source
        wanted = self._wanted()
        if src.topics is not None:
            self._check_topics(src.topics, wanted)
        span = None
        if src.start_ns is not None and src.end_ns is not None and src.end_ns > src.start_ns:
            span = (src.start_ns, src.end_ns)
        next_report = 0.0
        max_samples = cfg.max_samples
        expected = {'js': (JOINT_STATE,), 'cmd': COMMAND_TYPES, 'odom': (ODOMETRY,),
                    'tf': (TF_MESSAGE,)}
        for topic, msgtype, log_ns, msg in src.messages(wanted):
            self.counts['messages'] += 1
            kind = wanted[topic]
            if msgtype not in expected[kind]:
                raise ReplayInputError(f'{topic} has type {msgtype}, expected '
                                       f'{" or ".join(expected[kind])}')
            self.intake.push(kind, msgtype, msg, log_ns)
            if self.progress is not None and span is not None:
                frac = (log_ns - span[0]) / (span[1] - span[0])
                if frac >= next_report:
                    self.progress(min(frac, 1.0), self.counts['samples'],
                                  (log_ns - span[0]) * 1e-9)
                    next_report = frac + 0.001
            if max_samples is not None and self.counts['samples'] >= max_samples:
                break
        self.intake.flush()
        if src.topics is None:
            self._check_topics(src.topics_seen, wanted, partial=not src.complete)
        self.intake.resolve(final=True)
        self._process(final=True)
        self._flush_steps()
        self._drain()
        if self.progress is not None:
            self.progress(1.0, self.counts['samples'],
                          (span[1] - span[0]) * 1e-9 if span is not None else None)

    def _check_topics(self, present, wanted, partial=False):
        missing = [t for t, kind in wanted.items() if t not in present]
        base = [t for t, kind in wanted.items() if kind in ('odom', 'tf')]
        if len(base) == 2 and any(t in present for t in base):  # (either base source will do)
            missing = [t for t in missing if t not in base]
        if not missing:
            return
        if partial and self.counts['samples']:
            return
        listing = ', '.join(f'{t} [{ty}]' for t, ty in sorted(present.items())) or 'none'
        raise ReplayInputError(f'topics missing from the bag: {missing}; topics present: '
                               f'{listing} (set them with --joint-states-topic / '
                               '--command-topic / --odom-topic / --tf-topic or topics: in the '
                               'config)')

    def result(self, wall, method, bag):
        """Return the :class:`ReplayResult` (``wall``: the replay's wall time)."""
        cfg = self.cfg
        src = self.source
        for key, val in src.report().items():
            if key in self.counts:
                self.counts[key] = val
        st = self.acc.st
        st.counts = dict(self.counts)
        summary = st.summary(cfg.min_bin_samples)
        tr = self.acc.traces(self.joints)
        warnings = []
        if not src.complete:
            warnings.append(f'bag damaged: {src.error} (the rest was replayed; see counts '
                            'and damage_notes)')
        warnings.extend(self.acc.warnings())
        usable = self.counts['samples'] > 0
        reason = '' if usable else self.acc.no_sample_reason(cfg.topics['joint_states'])
        if not usable:
            warnings.append(reason)
        elif self.counts['predictions_horizon']:
            warnings.extend(st.bin_warnings(cfg.min_bin_samples))
        last = self.intake.last_t if self.counts['samples'] else math.nan
        inputs = {'hold': cfg.hold, 'torque_source': cfg.torque_source}
        if cfg.torque_source == 'command':
            inputs['commands'] = {'actuator': 'actuator set points (JointCommand)',
                                  'effort': 'joint torques (Float64MultiArray)',
                                  None: 'none read'}[self.inputs.kind]
            if self.inputs.msgtype == JOINT_TRAJECTORY:
                opts = cfg.trajectory
                inputs['commands'] = (f'actuator set points (JointTrajectory as '
                                      f'joint_trajectory_controller, mode {opts["mode"]})')
                inputs['trajectory'] = dict(opts)
            if self.intake.command_index is not None:
                inputs['command_joints'] = [self.coords[i] for i in self.intake.command_index]
        if self.intake.odom is not None:
            child = self.intake.tf_child
            inputs['base_pose'] = {'odom': f'{cfg.topics["odom"]} (nav_msgs/Odometry)',
                                   'tf': f'{cfg.topics["tf"]} {cfg.tf_frames["parent"]} -> '
                                         f'{child} (twist by central differences on SE(3))',
                                   None: 'none read'}[self.intake.base_kind]
        rc = self.robot_choice
        return ReplayResult(
            robot=self.model.name, method=dict(method), predictor=describe_predictor(self.pred),
            bag=str(bag), topics=dict(cfg.topics), torque_source=cfg.torque_source,
            config=cfg.to_dict(), coordinates=self.coords, statistics=st,
            robot_source={'source': rc.source, 'name': rc.name, 'note': rc.note},
            inputs=inputs, usable=usable, reason=reason,
            complete=src.complete, error=src.error, warnings=warnings,
            counts=dict(self.counts), invalid_reasons=dict(self.acc.invalid_reasons),
            invalid_command_reasons=dict(self.acc.invalid_command_reasons),
            damage_notes=list(src.damage.notes) + list(src.decode_errors),
            one_step=summary['one_step'], horizon=summary['horizon'],
            solve_time=summary['solve_time'], work=summary['work'],
            time_span=(self.first_t if self.first_t is not None else math.nan, last),
            time_origin_ns=self.intake.origin_ns,
            wall_time=wall, traces=tr, failures=self.acc.failures)


def prepare(bag, config=None):
    """Return ``(BagSource, RobotModel, RobotChoice)`` of a replay of ``bag``.

    The robot is that of the configuration, or (``robot: auto``) found in the bag
    (:func:`~.robot.resolve_robot`).

    Raises
    ------
    BagError
        A path that is no bag at all.
    ReplayInputError
        ``robot: auto`` and no robot found (the message lists the bag's joints and the
        bundled robots).
    """
    cfg = config if config is not None else ReplayConfig()
    source = BagSource(bag)
    try:
        model, choice = resolve_robot(cfg, source)
    except RobotNotFound as err:
        raise ReplayInputError(str(err)) from None
    return source, model, choice


def replay(bag, config=None, predictor=None, sink=None, progress=None, robot_choice=None):
    """Replay ``bag`` with ``config`` and return a :class:`ReplayResult`.

    Parameters
    ----------
    bag : path
        A bare ``.mcap`` file or a rosbag2 directory.
    config : ReplayConfig, optional
        Defaults to ``ReplayConfig()``.
    predictor : object, optional
        Any object with the predictor interface (``model``, ``predict``); default: built from
        the robot (:func:`prepare`) and ``config.method`` (:func:`~.config.make_predictor`).
    sink : callable, optional
        Called with every :class:`PredictionRecord` (e.g. an output-bag writer).
    progress : callable, optional
        Called as ``progress(fraction_of_bag_time, samples, bag_seconds)`` now and then.
    robot_choice : RobotChoice, optional
        Where the predictor's robot came from (:func:`prepare`), for the summary.

    Raises
    ------
    ReplayInputError
        Missing topics (the message lists those present), joint names not in the model,
        wrong message types, no robot for ``robot: auto``. A bag without any usable sample is
        *not* an exception: the result has ``usable = False`` and ``reason`` set.
    BagError
        A path that is no bag at all. A bag damaged after its start is *not* an exception:
        what can be read is replayed, the result has ``complete = False`` and ``error`` set.
    """
    cfg = config if config is not None else ReplayConfig()
    if predictor is None:
        source, model, robot_choice = prepare(bag, cfg)
        predictor = make_predictor(model, cfg.method)
    else:
        source = BagSource(bag)
    start = time.perf_counter()
    rep = Replayer(source, cfg, predictor, sink, progress, robot_choice)
    rep.run()
    return rep.result(time.perf_counter() - start, cfg.method, bag)
