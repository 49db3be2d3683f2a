# SPDX-License-Identifier: Apache-2.0
"""Baseline predictor: ``scipy.integrate.solve_ivp`` on ``pinocchio.aba`` plus the joint law.

:class:`ScipyPredictor` implements the predictor interface of
:class:`dynamic_predictor.predictor.Predictor` (``predict(q0, v0, horizon, t0, torque,
command)`` returning a trajectory with ``t, q, v, a, tau, at(), success, message, info``) the
way a careful Python user would: an explicit or implicit SciPy integrator on the
articulated-body algorithm. It is the comparison baseline of the replay harness and lets the
harness be tested independently of the HOP predictor.

Model (per velocity index, RobotModel conventions)::

    M(q) a + h(q, v) = tau_applied(t) - k (q - q_rest) - d v
                       + tau_ff + kp (q_des - q) + kd (v_des - v)      (actuated joints)

``tau_applied`` is the ``torque`` callable (nv entries; base entries = base wrench in the base
frame), the actuator terms come from the ``command`` :class:`~dynamic_predictor.inputs.
CommandSchedule` (no command: no actuator torque). The inputs are piecewise constant, so the
integration is restarted at every breakpoint of the schedules inside the horizon (an
integrator step never straddles a jump).

State: Pinocchio ``q`` (nq), ``v`` (nv). The free-flyer base and continuous joints are
integrated on their embedding with the exact kinematics (``dp/dt = R v_lin``, ``dquat/dt =
quat (x) (w_b, 0) / 2``, ``d(cos, sin)/dt = (-sin, cos) w``), whose exact flow stays on the
manifold; the dynamics are evaluated at the normalized configuration and every returned ``q``
is normalized; every segment restarts from a normalized state.
"""

from dataclasses import dataclass, field
import time

import numpy as np
import pinocchio as pin
from scipy.integrate import solve_ivp

__all__ = ['ScipyPredictor', 'ScipyTrajectory']


class _NonFinite(ArithmeticError):
    """The right-hand side became non-finite."""


def _quat_matrix(x, y, z, w):
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


@dataclass
class ScipyTrajectory:
    """A predicted trajectory (the predictor interface's trajectory object).

    ``t`` (n,), ``q`` (n, nq), ``v`` (n, nv), ``a`` (n, nv), ``tau`` (n, nv): samples at the
    integrator's step ends (first row: the initial state); ``tau`` is the torque applied by
    the inputs (``torque`` plus actuator), without the passive springs and dampers.
    :meth:`at` evaluates the dense output anywhere in ``[t0, t0 + horizon]``.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    success: bool
    message: str
    info: dict = field(default_factory=dict)
    _segments: list = field(default_factory=list, repr=False)
    _normalize: object = field(default=None, repr=False)
    _nq: int = 0

    def at(self, times):
        """Return ``(q (m, nq), v (m, nv))`` at ``times`` (dense output of the integrator)."""
        times = np.atleast_1d(np.asarray(times, dtype=float))
        if not self._segments:
            raise ValueError('no dense output (failed prediction)')
        starts = np.array([s[0] for s in self._segments])
        t_lo, t_hi = self._segments[0][0], self._segments[-1][1]
        span = max(abs(t_hi), 1.0) * 1e-12
        if np.any(times < t_lo - span) or np.any(times > t_hi + span):
            raise ValueError(f'times outside the prediction [{t_lo}, {t_hi}]')
        idx = np.clip(np.searchsorted(starts, times, side='right') - 1, 0,
                      len(self._segments) - 1)
        y = np.empty((times.size, self._nq + self.v.shape[1]))
        for k in np.unique(idx):
            sel = idx == k
            _, t1, sol = self._segments[k]
            y[sel] = sol(np.minimum(times[sel], t1)).T
        q = y[:, :self._nq]
        for row in q:
            self._normalize(row)
        return q, y[:, self._nq:]


class ScipyPredictor:
    """``solve_ivp`` (DOP853, Radau, ...) on ``pin.aba`` with the RobotModel joint law.

    ``ScipyPredictor(model, method='DOP853', rtol=1e-10, atol=1e-10, max_step=None)`` where
    ``model`` is a :class:`~dynamic_predictor.model.RobotModel`. See the module docstring for
    the model and the manifold treatment.
    """

    def __init__(self, model, method='DOP853', rtol=1e-10, atol=1e-10, max_step=None):
        self.model = model
        self.method = method
        self.rtol = float(rtol)
        self.atol = float(atol)
        self.max_step = np.inf if max_step is None else float(max_step)
        self._pm = model.pin_model
        self._data = self._pm.createData()
        self.nq, self.nv = model.nq, model.nv
        self.floating = bool(model.floating_base)
        joints = model.joints
        self._rev_q = np.array([j.idx_q for j in joints if j.kind != 'continuous'], dtype=int)
        self._rev_v = np.array([j.idx_v for j in joints if j.kind != 'continuous'], dtype=int)
        self._cont_q = np.array([j.idx_q for j in joints if j.kind == 'continuous'], dtype=int)
        self._cont_v = np.array([j.idx_v for j in joints if j.kind == 'continuous'], dtype=int)
        self._act_v = np.array([j.idx_v for j in joints], dtype=int)
        self._act_q = np.array([j.idx_q for j in joints], dtype=int)
        self._act_cont = np.array([j.kind == 'continuous' for j in joints], dtype=bool)
        self.k = np.asarray(model.stiffness, dtype=float)
        self.d = np.asarray(model.damping, dtype=float)
        self.q_rest = np.asarray(model.rest_position, dtype=float)
        self._passive = bool(np.any(self.k) or np.any(self.d))

    def __repr__(self):
        return (f'ScipyPredictor({self.model.name!r}, method={self.method!r}, '
                f'rtol={self.rtol:g}, atol={self.atol:g})')

    # ---------------------------------------------------------------------------- helpers
    def _normalize(self, q):
        """Normalize the base quaternion and the (cos, sin) pairs of ``q`` in place."""
        if self.floating:
            q[3:7] /= np.linalg.norm(q[3:7])
        for i in self._cont_q:
            n = np.hypot(q[i], q[i + 1])
            q[i] /= n
            q[i + 1] /= n
        return q

    def _joint_angles(self, q):
        """Actuated joint coordinates (model joint order)."""
        th = q[self._act_q].copy()
        if self._act_cont.any():
            c = self._act_q[self._act_cont]
            th[self._act_cont] = np.arctan2(q[c + 1], q[c])
        return th

    def _applied(self, t, q, v, torque, command):
        """Torque applied by the inputs (nv): ``torque(t)`` plus the actuator torque."""
        tau = np.zeros(self.nv)
        if torque is not None:
            tau += np.asarray(torque(t), dtype=float)
        if command is not None:
            th = self._joint_angles(q)
            tau[self._act_v] += command.torque(t, th, v[self._act_v])
        return tau

    def _force(self, t, q, v, torque, command):
        """Total generalized force (nv) of the joint law at (t, q, v), q normalized."""
        tau = self._applied(t, q, v, torque, command)
        if self._passive:
            th_v = np.zeros(self.nv)
            th_v[self._act_v] = self._joint_angles(q)
            tau -= self.k * (th_v - self.q_rest) + self.d * v
        return tau

    def _rhs(self, torque, command, counter):
        nq = self.nq
        rev_q, rev_v = self._rev_q, self._rev_v
        cont_q, cont_v = self._cont_q, self._cont_v
        floating = self.floating

        def f(t, y):
            counter[0] += 1
            q_raw = y[:nq]
            v = y[nq:]
            q = self._normalize(q_raw.copy())
            dy = np.empty_like(y)
            dq = dy[:nq]
            dq[rev_q] = v[rev_v]
            if cont_q.size:
                w = v[cont_v]
                dq[cont_q] = -q_raw[cont_q + 1] * w
                dq[cont_q + 1] = q_raw[cont_q] * w
            if floating:
                x, yq, z, w = q[3:7]
                dq[0:3] = _quat_matrix(x, yq, z, w) @ v[0:3]
                u, ws, om = q_raw[3:6], q_raw[6], v[3:6]
                dq[3:6] = 0.5 * (ws * om + np.cross(u, om))
                dq[6] = -0.5 * np.dot(u, om)
            tau = self._force(t, q, v, torque, command)
            dy[nq:] = pin.aba(self._pm, self._data, q, v, tau)
            if not np.all(np.isfinite(dy)):
                # solve_ivp's step control loops forever on NaN derivatives: stop here
                raise _NonFinite(f'non-finite state derivative at t = {t}')
            return dy

        return f

    # -------------------------------------------------------------------------- interface
    def predict(self, q0, v0, horizon, t0=0.0, torque=None, command=None):
        """Predict the state over ``[t0, t0 + horizon]`` from ``(q0, v0)``.

        ``torque``: None or a callable ``t -> (nv,)`` applied generalized force (e.g. a
        :class:`~dynamic_predictor.inputs.TorqueSchedule` expanded to nv). ``command``: None
        or a :class:`~dynamic_predictor.inputs.CommandSchedule` over the actuated joints.
        Returns a :class:`ScipyTrajectory`; a failed solve has ``success`` False.
        """
        start = time.perf_counter()
        q0 = self._normalize(np.array(q0, dtype=float))
        v0 = np.array(v0, dtype=float)
        if q0.shape != (self.nq,) or v0.shape != (self.nv,):
            raise ValueError(f'q0/v0 must have shapes ({self.nq},)/({self.nv},)')
        t0 = float(t0)
        t_end = t0 + float(horizon)
        if not horizon > 0.0:
            raise ValueError('horizon must be positive')
        cuts = []
        for src in (torque, command):
            bp = getattr(src, 'breakpoints', None)
            if bp is not None:
                cuts.extend(np.asarray(bp(t0, t_end), dtype=float).tolist())
        edges = [t0] + sorted(set(c for c in cuts if t0 < c < t_end)) + [t_end]
        counter = [0]
        f = self._rhs(torque, command, counter)
        ts, ys, segments = [np.array([t0])], [np.concatenate([q0, v0])[None]], []
        y = ys[0][0].copy()
        ok, message, steps, njev, nlu = True, 'ok', 0, 0, 0
        for a, b in zip(edges[:-1], edges[1:]):
            if b - a <= 0.0:
                continue
            try:
                sol = solve_ivp(f, (a, b), y, method=self.method, rtol=self.rtol,
                                atol=self.atol, max_step=self.max_step, dense_output=True)
            except _NonFinite as err:
                ok, message = False, f'solve_ivp failed on [{a}, {b}]: {err}'
                break
            njev += int(getattr(sol, 'njev', 0) or 0)
            nlu += int(getattr(sol, 'nlu', 0) or 0)
            if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
                ok, message = False, f'solve_ivp failed on [{a}, {b}]: {sol.message}'
                break
            steps += len(sol.t) - 1
            segments.append((a, b, sol.sol))
            ts.append(sol.t[1:])
            ys.append(sol.y[:, 1:].T)
            y = sol.y[:, -1].copy()
            y[:self.nq] = self._normalize(y[:self.nq])
        t = np.concatenate(ts)
        Y = np.concatenate(ys)
        q = Y[:, :self.nq].copy()
        v = Y[:, self.nq:].copy()
        for row in q:
            self._normalize(row)
        a_out = np.empty_like(v)
        tau_out = np.empty_like(v)
        for i in range(len(t)):
            tau_out[i] = self._applied(t[i], q[i], v[i], torque, command)
            force = self._force(t[i], q[i], v[i], torque, command)
            a_out[i] = pin.aba(self._pm, self._data, q[i], v[i], force)
        info = {'steps': steps, 'nfev': counter[0], 'njev': njev, 'nlu': nlu,
                'segments': len(segments), 'rejected_steps': None,
                'solve_time': time.perf_counter() - start}
        return ScipyTrajectory(t=t, q=q, v=v, a=a_out, tau=tau_out, success=ok,
                               message=message, info=info, _segments=segments,
                               _normalize=self._normalize, _nq=self.nq)
