# SPDX-License-Identifier: Apache-2.0
"""Reference 1: SciPy ``solve_ivp`` (DOP853 / Radau) on Pinocchio's articulated-body algorithm.

This is what a careful Python user would write: ``a = pin.aba(model, data, q, v, tau)`` with
``tau`` from the joint force law of :mod:`.forces`, integrated by ``scipy.integrate.solve_ivp``
at ``rtol = atol = 1e-12``.

State and manifold
------------------
States are in Pinocchio conventions: ``q`` (``nq``), ``v`` (``nv``), ``a = dv/dt``. For a fixed
base ``dq/dt = v``. For a free-flyer base (``q = [p, x, y, z, w, joints]``, ``v = [v_lin, w_b,
joints]`` with the base linear and angular velocity in the *base* frame) the integrated ODE is
the exact kinematic equation on the embedding R^3 x R^4::

    dp/dt    = R(quat) v_lin
    dquat/dt = 1/2 quat (x) (w_b, 0)          (Hamilton product, body-frame angular velocity)

Its exact flow keeps ``|quat|`` constant, so the quaternion leaves the unit sphere only by the
integration error (reported as ``quat_norm_error``; ~1e-13 at rtol 1e-12). The dynamics are
always evaluated at the normalized quaternion, and returned ``q`` are normalized.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from .forces import JointForceLaw
from .urdf_tools import actuated_joints, is_floating


@dataclass
class SimResult:
    """A reference trajectory in Pinocchio conventions.

    ``t`` (N,), ``q`` (N, nq), ``v`` (N, nv), ``a`` (N, nv): state and acceleration at ``t``.
    ``tau`` (N, n_joints): total joint torque of the force law at the samples;
    ``tau_actuator`` (N, n_joints): its PD-actuator part ``tau_ff + kp (q_des - q) + kd (v_des -
    v)``. ``joint_names``: actuated joint order of ``tau``. ``nfev``: right-hand-side (or, for
    MuJoCo, ``mj_forward``-stage) evaluations; ``wall_time`` in seconds. ``quat_norm_error``:
    max ``| |quat| - 1 |`` before normalization (floating base only, else 0). ``error_estimate``:
    a per-sample estimate of the max abs state error when available (Richardson), else None.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    tau_actuator: np.ndarray
    joint_names: list
    success: bool
    nfev: int
    wall_time: float
    message: str = ''
    method: str = ''
    quat_norm_error: float = 0.0
    error_estimate: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def quat_derivative(quat_xyzw: np.ndarray, omega_body: np.ndarray) -> np.ndarray:
    """Return ``d quat / dt = 1/2 quat (x) (omega, 0)`` for a quaternion ``[x, y, z, w]``."""
    u = quat_xyzw[:3]
    w = quat_xyzw[3]
    out = np.empty(4)
    out[:3] = 0.5 * (w * omega_body + np.cross(u, omega_body))
    out[3] = -0.5 * np.dot(u, omega_body)
    return out


def quat_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """Return the rotation matrix of a unit quaternion ``[x, y, z, w]``."""
    x, y, z, w = quat_xyzw
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


class AbaDynamics:
    """Right-hand side ``y = [q, v] -> [dq/dt, dv/dt]`` of a Pinocchio model plus force law."""

    def __init__(self, model, law: JointForceLaw):
        import pinocchio as pin

        self._pin = pin
        self.model = model
        self.data = model.createData()
        self.law = law
        self.floating = is_floating(model)
        names, self.iq, self.iv = actuated_joints(model)
        if list(names) != list(law.joint_names):
            raise ValueError('force law joint names differ from the model actuated joints')
        self.nq, self.nv = model.nq, model.nv
        self.nfev = 0

    def normalized(self, q: np.ndarray) -> np.ndarray:
        """Return ``q`` with the base quaternion normalized (copy)."""
        q = np.array(q, dtype=float)
        if self.floating:
            q[3:7] /= np.linalg.norm(q[3:7])
        return q

    def generalized_force(self, t: float, q: np.ndarray, v: np.ndarray):
        """Return ``(tau (nv), tau_joints, tau_actuator_joints)`` at time t (q normalized)."""
        qj, vj = q[self.iq], v[self.iv]
        tau_j, wrench = self.law(t, qj, vj)
        tau = np.zeros(self.nv)
        tau[self.iv] = tau_j
        if wrench is not None:
            if not self.floating:
                raise ValueError('a base wrench was given for a fixed-base model')
            tau[:6] += wrench
        return tau, tau_j, self.law.actuator_torque(t, qj, vj)

    def acceleration(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Return ``a = aba(q, v, tau(t, q, v))`` (q normalized by the caller)."""
        tau, _, _ = self.generalized_force(t, q, v)
        return self._pin.aba(self.model, self.data, q, v, tau)

    def __call__(self, t: float, y: np.ndarray) -> np.ndarray:
        """Return ``dy/dt`` for ``y = [q, v]`` (the ``solve_ivp`` right-hand side)."""
        self.nfev += 1
        q_raw, v = y[:self.nq], y[self.nq:]
        q = self.normalized(q_raw)
        dy = np.empty_like(y)
        dq = dy[:self.nq]
        dq[self.iq] = v[self.iv]
        if self.floating:
            quat = q[3:7]
            dq[0:3] = quat_to_matrix(quat) @ v[0:3]
            # raw quaternion: the exact flow then preserves |quat| (see module docstring)
            dq[3:7] = quat_derivative(q_raw[3:7], v[3:6])
        dy[self.nq:] = self.acceleration(t, q, v)
        return dy


def simulate_aba(model, q0, v0, t_eval, torque=None, springs=None, actuator=None,
                 method: str = 'DOP853', rtol: float = 1e-12, atol: float = 1e-12,
                 max_step: float = np.inf, first_step: float | None = None) -> SimResult:
    """Integrate a ``pinocchio.Model`` under the joint force law with ``scipy.solve_ivp``.

    ``q0`` (nq), ``v0`` (nv) in Pinocchio conventions; ``t_eval`` increasing sample times, the
    integration spans ``[t_eval[0], t_eval[-1]]``. ``torque``, ``springs``, ``actuator`` as in
    :class:`.forces.JointForceLaw` (joint order of :func:`.urdf_tools.actuated_joints`).
    ``method`` is any ``solve_ivp`` method (``'DOP853'``, ``'Radau'``, ...). The model's own
    ``gravity`` is used. Returns a :class:`SimResult`; ``success`` mirrors ``solve_ivp``.
    """
    t_eval = np.asarray(t_eval, dtype=float)
    names, _, _ = actuated_joints(model)
    law = JointForceLaw(names, torque=torque, springs=springs, actuator=actuator)
    dyn = AbaDynamics(model, law)
    y0 = np.concatenate([np.asarray(q0, float), np.asarray(v0, float)])
    if y0.shape != (model.nq + model.nv,):
        raise ValueError('q0/v0 have the wrong size for the model')
    kwargs = {}
    if first_step is not None:
        kwargs['first_step'] = first_step
    start = time.perf_counter()
    sol = solve_ivp(dyn, (t_eval[0], t_eval[-1]), y0, method=method, t_eval=t_eval,
                    rtol=rtol, atol=atol, max_step=max_step, **kwargs)
    wall = time.perf_counter() - start
    nfev = dyn.nfev
    y = sol.y.T
    n = len(sol.t)
    q = y[:, :model.nq].copy()
    v = y[:, model.nq:].copy()
    quat_err = 0.0
    if dyn.floating and n:
        norms = np.linalg.norm(q[:, 3:7], axis=1)
        quat_err = float(np.max(np.abs(norms - 1.0)))
        q[:, 3:7] /= norms[:, None]
    a = np.empty((n, model.nv))
    tau = np.empty((n, law.n))
    tau_act = np.empty((n, law.n))
    for i in range(n):
        _, tau[i], tau_act[i] = dyn.generalized_force(sol.t[i], q[i], v[i])
        a[i] = dyn.acceleration(sol.t[i], q[i], v[i])
    return SimResult(t=sol.t, q=q, v=v, a=a, tau=tau, tau_actuator=tau_act, joint_names=names,
                     success=bool(sol.success), nfev=nfev, wall_time=wall,
                     message=str(sol.message), method=method, quat_norm_error=quat_err,
                     extra={'njev': getattr(sol, 'njev', 0), 'nlu': getattr(sol, 'nlu', 0)})
