# SPDX-License-Identifier: Apache-2.0
"""Accounting of a replay: counters, failures, solve work and the comparisons.

The comparisons of predictions with the recording enter the statistics (:mod:`.stats`) and
the plot traces here.

:class:`Accounting` is what :class:`~.replayer.Replayer` reports through: every counter of
:data:`COUNTERS` (those of :data:`WARN_COUNTERS` are warnings when not zero), the reasons of
invalid samples and commands, the first :data:`MAX_FAILURES` failures as text, the
predictor's work counters and solve times, and per sample the errors of its one step and
horizon against the recorded samples (with the error estimates, where the predictions carry
them: :func:`horizon_estimate`, :func:`step_estimate` -- the one place they enter).
"""

import re

import numpy as np
import pinocchio as pin

from .stats import ReplayStatistics

__all__ = ['Accounting', 'COUNTERS', 'MAX_FAILURES', 'WARN_COUNTERS', 'horizon_estimate',
           'step_estimate']

#: failures kept as text (the counters count all of them)
MAX_FAILURES = 20

#: counters of a replay, in the order they are reported
COUNTERS = (
    'messages', 'joint_states', 'samples', 'nan_samples', 'invalid_samples', 'out_of_order',
    'duplicate_samples', 'reordered', 'unsynced_samples', 'gaps', 'commands',
    'invalid_commands', 'late_commands', 'out_of_order_commands', 'commands_before_state',
    'unrepresentable_inputs', 'odometry', 'tf_base_poses',
    'tf_without_base', 'late_base_poses', 'predictions_one_step', 'predictions_horizon',
    'failed_one_step', 'failed_horizon', 'horizon_skipped_at_end', 'hold_fallbacks',
    'undecodable_messages', 'unknown_channel_messages', 'damaged_chunks', 'resyncs',
    'skipped_bytes')
#: counters that describe a defect of the bag or the replay (a warning when not zero)
WARN_COUNTERS = (
    'nan_samples', 'invalid_samples', 'out_of_order', 'duplicate_samples', 'reordered',
    'unsynced_samples', 'gaps', 'invalid_commands', 'late_commands', 'out_of_order_commands',
    'commands_before_state', 'unrepresentable_inputs', 'late_base_poses', 'failed_one_step',
    'failed_horizon', 'hold_fallbacks', 'undecodable_messages', 'unknown_channel_messages',
    'damaged_chunks', 'resyncs')


# ------------------------------------------------------------------ error estimates
# The one place where a prediction's error estimate enters the replay: the calibration
# statistics compare it with the actual error. A prediction without one (no ``error_at``,
# no ``error_q`` / ``error_v``) is counted as a comparison without estimate.
def horizon_estimate(traj, times):
    """Return a Trajectory's estimated errors at ``times``, or None without an estimate.

    ``(eq, ev)`` arrays (len(times)): the estimated max-norm errors of q and v
    (``Trajectory.error_at``).
    """
    error_at = getattr(traj, 'error_at', None)
    if error_at is None:
        return None
    eq, ev = error_at(times)
    n = len(times)
    return (np.broadcast_to(np.asarray(eq, dtype=float), (n,)),
            np.broadcast_to(np.asarray(ev, dtype=float), (n,)))


def step_estimate(result, row=None):
    """Return ``(eq, ev)`` of a one-step result (``row`` of a ``StepBatch``), or None."""
    eq, ev = getattr(result, 'error_q', None), getattr(result, 'error_v', None)
    if eq is None or ev is None:
        return None
    if row is not None:
        eq, ev = eq[row], ev[row]
    return float(eq), float(ev)


class Accounting:
    """Counters, failures, work and the error statistics of one replay.

    ``model``: the predictor's RobotModel; ``cmap``: its ConfigurationMap (joint positions of
    a configuration, for the traces); ``coords``: the names of the velocity coordinates.
    """

    def __init__(self, model, config, coords, cmap):
        self.model = model
        self.cmap = cmap
        self.act_v = np.array([j.idx_v for j in model.joints], dtype=int)
        floor = config.calibration_floor
        self.st = ReplayStatistics(coords, list(config.checkpoints), config.horizon,
                                   (floor['position'], floor['velocity']))
        self.horizon_s = config.horizon
        self.counts = dict.fromkeys(COUNTERS, 0)
        self.invalid_reasons = {}
        self.invalid_command_reasons = {}
        self.failures = []
        self.euclidean = model.nq == model.nv  # pin.difference is a subtraction
        n, nj = int(config.trace_samples), len(model.joints)
        self.trace = {'t': np.empty(n), 'q_rec': np.empty((n, nj)),
                      'q_pred': np.empty((n, nj)), 'v_rec': np.empty((n, nj)),
                      'v_pred': np.empty((n, nj)), 't_h': np.empty(n),
                      'qh_rec': np.empty((n, nj)), 'qh_pred': np.empty((n, nj))}
        self.n_trace = 0
        self.n_trace_h = 0

    # -- counters and failures
    def fail(self, kind, t0, message):
        """Count a failed prediction of ``kind`` ('one_step' | 'horizon') started at ``t0``."""
        self.counts['failed_' + kind] += 1
        self.note(kind, t0, message)

    def note(self, kind, t0, message):
        """Keep a failure's text (the first :data:`MAX_FAILURES`)."""
        if len(self.failures) < MAX_FAILURES:
            self.failures.append({'kind': kind, 't0': t0, 'message': message})

    def invalid(self, reason):
        """Count an unusable joint-state sample by ``reason``."""
        self.counts['invalid_samples'] += 1
        self.invalid_reasons[reason] = self.invalid_reasons.get(reason, 0) + 1

    def invalid_command(self, t, text):
        """Count a command the trajectory controller rejects.

        Counted by kind (the text without its numbers), the first ones kept in full.
        """
        self.counts['invalid_commands'] += 1
        reason = re.sub(r'\s*\([^)]*\)|\s*\[[^\]]*\]', '', text.split(': ', 1)[-1])
        self.invalid_command_reasons[reason] = self.invalid_command_reasons.get(reason, 0) + 1
        self.note('command', t, text)

    # -- solve work
    def account(self, kind, elapsed, info):
        """Solve time and the predictor's numeric work counters (``info``) of one prediction."""
        (self.st.time_one if kind == 'one_step' else self.st.time_h).push(elapsed)
        if not info:
            return
        add = self.st.add_work
        for key, val in info.items():
            # timings (solve_time, *_seconds) are not work: they differ between equal solves
            timing = key == 'solve_time' or key.endswith('_seconds')
            if timing or val.__class__ is bool or not isinstance(
                    val, (int, float, np.integer, np.floating)):
                continue
            val = float(val)
            add(kind, key, val, val, 1)

    def account_batch(self, ok, info):
        """Work counters (per-row arrays ``info``) of the successful rows of a batch."""
        good = np.flatnonzero(ok)
        if not good.size:
            return
        for key, arr in info.items():
            if key == 'solve_time' or key.endswith('_seconds'):
                continue
            vals = np.asarray(arr)[good].astype(float)
            self.st.add_work('one_step', key, float(vals.sum()), float(vals.max()),
                             int(vals.size))

    # -- comparisons with the recording
    def errors(self, q_rec, v_rec, q_pred, v_pred):
        """Position error ``pin.difference(q_rec, q_pred)`` (nv) and velocity error."""
        if self.euclidean:
            return q_pred - q_rec, v_pred - v_rec
        return pin.difference(self.model.pin_model, q_rec, q_pred), v_pred - v_rec

    def errors_rows(self, Q_rec, V_rec, Q_pred, V_pred):
        """:meth:`errors` of rows."""
        if self.euclidean:
            return Q_pred - Q_rec, V_pred - V_rec
        pm = self.model.pin_model
        dq = np.array([pin.difference(pm, a, b) for a, b in zip(Q_rec, Q_pred)])
        return dq, V_pred - V_rec

    def one_step(self, nxt, dt, res, counted):
        """Enter a one step's errors at the next sample ``nxt``; return its errors.

        ``res``: ``(q1, v1, tau1, estimate)``; ``counted``: a one-step prediction of the
        configuration (else only the horizon it stands for uses it).
        """
        q1, v1, _, est1 = res
        dq1, dv1 = self.errors(nxt.q, nxt.v, q1, v1)
        if not counted:
            return dq1, dv1
        st = self.st
        self.counts['predictions_one_step'] += 1
        st.one_lead.add_one(0, dt)
        st.one_pos.push(dq1)
        st.one_vel.push(dv1)
        if est1 is not None:
            st.one_cal_q.push(0, np.abs(dq1).max(), est1[0])
            st.one_cal_v.push(0, np.abs(dv1).max(), est1[1])
        else:
            st.one_cal_q.no_estimate[0] += 1
            st.one_cal_v.no_estimate[0] += 1
        k = self.n_trace
        if k < self.trace['t'].shape[0]:
            tr = self.trace
            tr['t'][k] = nxt.t
            tr['q_rec'][k] = self.cmap.joints_q(nxt.q)
            tr['q_pred'][k] = self.cmap.joints_q(q1)
            tr['v_rec'][k] = nxt.v[self.act_v]
            tr['v_pred'][k] = v1[self.act_v]
            self.n_trace += 1
        return dq1, dv1

    def horizon(self, t0, targets, traj, res=None, one_errors=None):
        """Enter a horizon's errors at the recorded ``targets``; return ``(times, q, v)``.

        ``traj``: the horizon's Trajectory; or, when the horizon is the one step (``traj``
        None), its result ``res`` and errors ``one_errors``.
        """
        st = self.st
        self.counts['predictions_horizon'] += 1
        times = np.array([s.t for s in targets])
        leads = times - t0
        if traj is None:  # (any target past t1 lies within 1 ns of t1 = t0 + H)
            q1, v1, _, est1 = res
            qh = np.repeat(q1[None], len(targets), 0)
            vh = np.repeat(v1[None], len(targets), 0)
            est = None if est1 is None else (np.full(len(targets), est1[0]),
                                             np.full(len(targets), est1[1]))
        else:  # within 1 ns of t0 + H
            clipped = np.minimum(times, t0 + self.horizon_s)
            qh, vh = traj.at(clipped)
            est = horizon_estimate(traj, clipped)
        if traj is None and len(targets) == 1:
            dq, dv = one_errors[0][None], one_errors[1][None]
        else:
            Qr = np.array([s.q for s in targets])
            Vr = np.array([s.v for s in targets])
            dq, dv = self.errors_rows(Qr, Vr, qh, vh)
        bins = st.bins(leads)
        st.pos.add_block(bins, dq)
        st.vel.add_block(bins, dv)
        st.lead.add(bins, leads)
        if est is not None:
            st.cal_q.add(bins, np.max(np.abs(dq), axis=1), est[0])
            st.cal_v.add(bins, np.max(np.abs(dv), axis=1), est[1])
        else:
            np.add.at(st.cal_q.no_estimate, bins, 1)
            np.add.at(st.cal_v.no_estimate, bins, 1)
        k = self.n_trace_h
        if k < self.trace['t_h'].shape[0]:
            self.trace['t_h'][k] = times[-1]
            self.trace['qh_rec'][k] = self.cmap.joints_q(targets[-1].q)
            self.trace['qh_pred'][k] = self.cmap.joints_q(qh[-1])
            self.n_trace_h += 1
        return times, qh, vh

    def traces(self, joints):
        """Return the kept one-step and horizon traces (for the plots)."""
        tr = {k: v[:(self.n_trace_h if k in ('t_h', 'qh_rec', 'qh_pred') else self.n_trace)]
              for k, v in self.trace.items()}
        tr['joints'] = joints
        return tr

    def warnings(self):
        """One warning per counter of :data:`WARN_COUNTERS` that is not zero and per reason."""
        out = [f'{key}: {self.counts[key]}' for key in WARN_COUNTERS if self.counts[key]]
        out += [f'invalid samples, {reason}: {n}' for reason, n in self.invalid_reasons.items()]
        out += [f'invalid commands, {reason}: {n}'
                for reason, n in self.invalid_command_reasons.items()]
        return out

    def no_sample_reason(self, topic):
        """Why no joint-state sample on ``topic`` was usable."""
        c = self.counts
        if c['joint_states'] == 0:
            return f'no joint state on {topic} was read'
        parts = [f'{n} {r}' for r, n in sorted(self.invalid_reasons.items(),
                                               key=lambda x: -x[1])]
        for key, text in (('nan_samples', 'with non-finite values'),
                          ('out_of_order', 'out of order beyond the reorder window'),
                          ('duplicate_samples', 'with a duplicate stamp'),
                          ('unsynced_samples', 'without a base pose at their time (odometry '
                                               'or /tf)')):
            if c[key]:
                parts.append(f'{c[key]} {text}')
        detail = '; '.join(parts) if parts else 'none usable'
        need = ''
        if 'no velocities (JointState.velocity empty)' in self.invalid_reasons:
            need = ' -- a prediction starts from the recorded position AND velocity'
        return (f'no usable joint-state sample: of {c["joint_states"]} joint states on '
                f'{topic}: {detail}{need}')
