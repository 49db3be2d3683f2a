# SPDX-License-Identifier: Apache-2.0
"""Reference 2: MuJoCo (a second, independent physics engine) on the same stripped URDF.

Model: the URDF stripped by :func:`.urdf_tools.strip_urdf` is loaded with
``mujoco.MjSpec.from_string``; for a floating base a free joint is added to the root body before
compiling; ``fusestatic`` is on; every joint gets zero armature, frictionloss, damping and
stiffness and no limits; contacts, constraints, equality, limits, frictionloss, passive
springs/dampers and autoreset are disabled (a diverging run must fail, not silently restart).
The integrator is MuJoCo's classic RK4 at a fixed ``dt``.

Forces: the joint force law of :mod:`.forces` is evaluated in ``mjcb_control``, which MuJoCo
calls at every RK4 stage with the stage time ``d.time`` and stage state; it writes
``qfrc_applied``. So a smooth time-varying torque is seen at the stage times and the method
stays 4th order (setting ``qfrc_applied`` once per step would make it 1st order). The callback
is global MuJoCo state: it is installed only while :func:`simulate_mujoco` runs and the
previous callback is restored afterwards, also on errors.

Conventions (converted here; the rest of the project sees only Pinocchio conventions):
MuJoCo free joint ``qpos = [p, w, x, y, z]``, ``qvel = [p_dot (world), w_b (body)]``;
Pinocchio ``q = [p, x, y, z, w]``, ``v = [R^T p_dot, w_b]``; accelerations
``a_pin_lin = R^T a_mj_lin - w_b x v_pin_lin``; base force ``f_mj_lin = R f_pin_lin``.
Joints are mapped by name, never by index.

Accuracy: RK4 error is O(dt^4). With ``richardson=True`` the run is repeated at ``2 dt`` and
``y = y_dt + (y_dt - y_2dt) / 15`` is returned (at least 5th order for smooth problems: the
error fell 31-32x per halving of dt on a forced oscillator); the max abs correction per sample
is returned as ``error_estimate`` (an estimate of the error of the plain ``dt`` run).
"""

from __future__ import annotations

import contextlib
import os
import time
import warnings
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from .aba import SimResult, quat_to_matrix
from .forces import JointForceLaw, per_joint
from .urdf_tools import strip_urdf

_AUTO_BOUND_INERTIA = 1e-14  # kg m^2 (> mjMINVAL = 1e-15), see MujocoRobot
_DISABLE = (mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
            | mujoco.mjtDisableBit.mjDSBL_LIMIT | mujoco.mjtDisableBit.mjDSBL_EQUALITY
            | mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS | mujoco.mjtDisableBit.mjDSBL_AUTORESET
            | mujoco.mjtDisableBit.mjDSBL_SPRING | mujoco.mjtDisableBit.mjDSBL_DAMPER)


@contextlib.contextmanager
def _mujoco_warnings_to_python():
    """Route MuJoCo warnings to Python ``warnings`` (else MuJoCo writes MUJOCO_LOG.TXT)."""
    prev = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: warnings.warn(f'MuJoCo: {msg}', RuntimeWarning,
                                                          stacklevel=2))
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(prev)


def _without_limits(xml: str) -> str:
    """Drop joint position/effort limits (MuJoCo turns lower = upper = 0 into a limit)."""
    root = ET.fromstring(xml)
    for limit in root.iter('limit'):
        for key in ('lower', 'upper', 'effort'):
            limit.attrib.pop(key, None)
    return ET.tostring(root, encoding='unicode')


class MujocoRobot:
    """A URDF compiled into MuJoCo, with conversions to and from Pinocchio conventions.

    ``MujocoRobot(urdf, floating_base=False, gravity=(0, 0, -9.81), joint_names=None,
    armature=None, bound_inertia=None)``: ``urdf`` is a path or an XML string;
    ``joint_names`` fixes the actuated-joint order of the Pinocchio-convention vectors
    (default: Pinocchio's order for the same URDF, from ``pinocchio.buildModelFromXML``).
    ``armature``: per-joint rotor inertia added to the diagonal of the mass matrix (scalar,
    sequence in MuJoCo joint order, or dict by joint name; default 0) -- the counterpart of
    ``pinocchio.Model.armature``, which ``pin.aba`` honours. ``bound_inertia``: MuJoCo's
    ``boundinertia`` (lower bound on principal inertias); none by default, but if MuJoCo
    rejects zero inertias (point masses, valid in Pinocchio) the model is rebuilt with 1e-14
    kg m^2 and a warning (relative effect ~1e-14 on such models). Attributes: ``model``,
    ``data``, ``nq``, ``nv`` (Pinocchio sizes), ``joint_names``, ``floating``,
    ``bound_inertia``.
    """

    def __init__(self, urdf: str | os.PathLike, floating_base: bool = False,
                 gravity=(0.0, 0.0, -9.81), joint_names=None, armature=None,
                 bound_inertia: float | None = None):
        xml = strip_urdf(urdf)
        self.floating = bool(floating_base)
        self.bound_inertia = bound_inertia
        try:
            self.spec, self.model = self._compile(xml, armature, bound_inertia)
        except ValueError as err:
            if bound_inertia is not None or 'mjMINVAL' not in str(err):
                raise
            # point masses (zero rotational inertia, valid in Pinocchio) are rejected by
            # MuJoCo: bound the principal inertias from below by a negligible value
            self.bound_inertia = _AUTO_BOUND_INERTIA
            warnings.warn(f'MuJoCo rejected zero inertias; using boundinertia = '
                          f'{_AUTO_BOUND_INERTIA} kg m^2', RuntimeWarning, stacklevel=2)
            self.spec, self.model = self._compile(xml, armature, _AUTO_BOUND_INERTIA)
        m = self.model
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        m.opt.disableflags |= int(_DISABLE)
        m.opt.gravity[:] = np.asarray(gravity, dtype=float)
        self.data = mujoco.MjData(m)

        mj_names = []
        free = []
        for j in range(m.njnt):
            jtype = int(m.jnt_type[j])
            if jtype == int(mujoco.mjtJoint.mjJNT_FREE):
                free.append(j)
            elif jtype in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                mj_names.append(m.joint(j).name)
            else:
                raise ValueError(f'unsupported MuJoCo joint type {jtype} ({m.joint(j).name})')
        if len(free) != int(self.floating):
            raise ValueError('free joints in the MuJoCo model do not match floating_base')
        if joint_names is None:
            import pinocchio as pin

            from .urdf_tools import actuated_joints
            pm = pin.buildModelFromXML(xml)
            joint_names, _, _ = actuated_joints(pm)
        joint_names = list(joint_names)
        if sorted(joint_names) != sorted(mj_names):
            raise ValueError(f'joint names differ: {joint_names} vs MuJoCo {mj_names}')
        self.joint_names = joint_names
        self.qadr = np.array([m.joint(n).qposadr[0] for n in joint_names], dtype=int)
        self.vadr = np.array([m.joint(n).dofadr[0] for n in joint_names], dtype=int)
        if self.floating:
            self.free_qadr = int(m.jnt_qposadr[free[0]])
            self.free_vadr = int(m.jnt_dofadr[free[0]])
        nb = 7 if self.floating else 0
        self.nq = nb + len(joint_names)
        self.nv = (6 if self.floating else 0) + len(joint_names)
        if m.nq != self.nq or m.nv != self.nv:
            raise ValueError('MuJoCo model has extra degrees of freedom')

    def _compile(self, xml, armature, bound_inertia):
        with _mujoco_warnings_to_python():
            spec = mujoco.MjSpec.from_string(_without_limits(xml))
        spec.compiler.fusestatic = True
        spec.compiler.discardvisual = True
        if bound_inertia is not None:
            spec.compiler.boundinertia = float(bound_inertia)
        if self.floating:
            spec.worldbody.first_body().add_freejoint()
        hinge_names = [j.name for j in spec.joints if j.type != mujoco.mjtJoint.mjJNT_FREE]
        arm = dict(zip(hinge_names, per_joint(armature, hinge_names)))
        for jnt in spec.joints:
            jnt.armature = arm.get(jnt.name, 0.0)
            jnt.frictionloss = 0.0
            jnt.damping = np.zeros_like(np.asarray(jnt.damping, dtype=float))
            jnt.stiffness = np.zeros_like(np.asarray(jnt.stiffness, dtype=float))
            jnt.limited = mujoco.mjtLimited.mjLIMITED_FALSE
            jnt.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
        with _mujoco_warnings_to_python():
            model = spec.compile()
        return spec, model

    # ---- conversions -------------------------------------------------------------------
    def to_mujoco(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return MuJoCo ``(qpos, qvel)`` for a Pinocchio-convention state ``(q, v)``."""
        q = np.asarray(q, float)
        v = np.asarray(v, float)
        qpos = np.zeros(self.model.nq)
        qvel = np.zeros(self.model.nv)
        nb, nvb = (7, 6) if self.floating else (0, 0)
        qpos[self.qadr] = q[nb:]
        qvel[self.vadr] = v[nvb:]
        if self.floating:
            a, b = self.free_qadr, self.free_vadr
            quat = q[3:7] / np.linalg.norm(q[3:7])
            qpos[a:a + 3] = q[0:3]
            qpos[a + 3] = quat[3]
            qpos[a + 4:a + 7] = quat[0:3]
            qvel[b:b + 3] = quat_to_matrix(quat) @ v[0:3]
            qvel[b + 3:b + 6] = v[3:6]
        return qpos, qvel

    def from_mujoco(self, qpos, qvel, qacc=None):
        """Return Pinocchio ``(q, v)`` or ``(q, v, a)`` from MuJoCo ``qpos, qvel[, qacc]``."""
        qpos = np.asarray(qpos, float)
        qvel = np.asarray(qvel, float)
        q = np.zeros(self.nq)
        v = np.zeros(self.nv)
        nb, nvb = (7, 6) if self.floating else (0, 0)
        q[nb:] = qpos[self.qadr]
        v[nvb:] = qvel[self.vadr]
        a = None
        if qacc is not None:
            qacc = np.asarray(qacc, float)
            a = np.zeros(self.nv)
            a[nvb:] = qacc[self.vadr]
        if self.floating:
            i, b = self.free_qadr, self.free_vadr
            quat = np.array([qpos[i + 4], qpos[i + 5], qpos[i + 6], qpos[i + 3]])
            quat /= np.linalg.norm(quat)
            rot = quat_to_matrix(quat)
            q[0:3] = qpos[i:i + 3]
            q[3:7] = quat
            v[0:3] = rot.T @ qvel[b:b + 3]
            v[3:6] = qvel[b + 3:b + 6]
            if a is not None:
                a[0:3] = rot.T @ qacc[b:b + 3] - np.cross(v[3:6], v[0:3])
                a[3:6] = qacc[b + 3:b + 6]
        return (q, v) if a is None else (q, v, a)

    def generalized_force_to_mujoco(self, tau: np.ndarray, qpos: np.ndarray) -> np.ndarray:
        """Map a Pinocchio generalized force (nv) to MuJoCo ``qfrc`` at MuJoCo ``qpos``."""
        tau = np.asarray(tau, float)
        out = np.zeros(self.model.nv)
        if self.floating:
            i, b = self.free_qadr, self.free_vadr
            quat = np.array([qpos[i + 4], qpos[i + 5], qpos[i + 6], qpos[i + 3]])
            rot = quat_to_matrix(quat / np.linalg.norm(quat))
            out[b:b + 3] = rot @ tau[0:3]
            out[b + 3:b + 6] = tau[3:6]
            out[self.vadr] = tau[6:]
        else:
            out[self.vadr] = tau
        return out

    def forward(self, q, v, tau) -> np.ndarray:
        """Return the Pinocchio-convention acceleration of ``mj_forward`` at ``(q, v, tau)``.

        ``tau`` is a Pinocchio generalized force (nv). No control callback is used.
        """
        m, d = self.model, self.data
        qpos, qvel = self.to_mujoco(q, v)
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.qfrc_applied[:] = self.generalized_force_to_mujoco(tau, qpos)
        prev = mujoco.get_mjcb_control()
        mujoco.set_mjcb_control(None)
        try:
            mujoco.mj_forward(m, d)
        finally:
            mujoco.set_mjcb_control(prev)
        return self.from_mujoco(d.qpos, d.qvel, d.qacc)[2]


def _run(robot: MujocoRobot, law: JointForceLaw, q0, v0, steps: np.ndarray, t0: float,
         dt: float):
    """Run RK4 from (q0, v0) at t0 and record the state after ``steps[i]`` steps."""
    m, d = robot.model, robot.data
    m.opt.timestep = dt
    mujoco.mj_resetData(m, d)
    qpos, qvel = robot.to_mujoco(q0, v0)
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    qadr, vadr = robot.qadr, robot.vadr
    n_stage = [0]

    def control(model, data):
        n_stage[0] += 1
        tau_j, wrench = law(data.time, data.qpos[qadr], data.qvel[vadr])
        qfrc = data.qfrc_applied
        qfrc[:] = 0.0
        qfrc[vadr] = tau_j
        if wrench is not None:
            full = np.zeros(robot.nv)
            full[:6] = wrench
            qfrc[:] += robot.generalized_force_to_mujoco(full, data.qpos)

    n = len(steps)
    qs = np.empty((n, robot.nq))
    vs = np.empty((n, robot.nv))
    acc = np.empty((n, robot.nv))
    qs[:] = vs[:] = acc[:] = np.nan
    ok = True
    prev = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(control)
    try:
        with _mujoco_warnings_to_python():
            k = 0
            for i, target in enumerate(steps):
                while k < target:
                    d.time = t0 + k * dt  # exact stage times, no accumulated round-off
                    mujoco.mj_step(m, d)
                    k += 1
                d.time = t0 + k * dt
                mujoco.mj_forward(m, d)
                if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qacc))
                        and np.max(np.abs(d.qvel)) < 1e10):
                    ok = False  # diverged (autoreset is disabled): stop, rest stays NaN
                    break
                qs[i], vs[i], acc[i] = robot.from_mujoco(d.qpos, d.qvel, d.qacc)
    finally:
        mujoco.set_mjcb_control(prev)
    return qs, vs, acc, ok, n_stage[0]


def simulate_mujoco(robot: MujocoRobot, q0, v0, t_eval, dt: float = 1e-4, torque=None,
                    springs=None, actuator=None, richardson: bool = False) -> SimResult:
    """Integrate a :class:`MujocoRobot` with MuJoCo RK4 under the joint force law.

    ``q0``, ``v0`` in Pinocchio conventions (``robot.joint_names`` order); ``t_eval`` sample
    times, each ``t_eval[0] + k dt`` for an integer k (``2 dt`` with ``richardson``).
    ``torque``, ``springs``, ``actuator`` as in :class:`.forces.JointForceLaw`. Returns a
    :class:`SimResult` in Pinocchio conventions; ``nfev`` counts force-law evaluations
    (4 RK4 stages per step plus one per sample).
    """
    t_eval = np.asarray(t_eval, dtype=float)
    t0 = float(t_eval[0])
    law = JointForceLaw(robot.joint_names, torque=torque, springs=springs, actuator=actuator)
    unit = 2 * dt if richardson else dt
    k = np.rint((t_eval - t0) / unit)
    if np.any(np.abs(k * unit - (t_eval - t0)) > 1e-9 * unit + 1e-12 * np.abs(t_eval)):
        raise ValueError('t_eval must be t_eval[0] + integer multiples of dt (2 dt with '
                         'richardson)')
    if np.any(np.diff(k) < 0):
        raise ValueError('t_eval must be non-decreasing')
    k = k.astype(np.int64)
    start = time.perf_counter()
    steps = k * 2 if richardson else k
    q, v, a, ok, nfev = _run(robot, law, q0, v0, steps, t0, dt)
    err = None
    if richardson:
        q2, v2, a2, ok2, nfev2 = _run(robot, law, q0, v0, k, t0, 2 * dt)
        ok = ok and ok2
        nfev += nfev2
        if robot.floating:  # align quaternion signs before extrapolating
            flip = np.sum(q[:, 3:7] * q2[:, 3:7], axis=1) < 0
            q2[flip, 3:7] *= -1
        dq, dv = (q - q2) / 15.0, (v - v2) / 15.0
        err = np.maximum(np.max(np.abs(dq), axis=1), np.max(np.abs(dv), axis=1))
        q, v, a = q + dq, v + dv, a + (a - a2) / 15.0
        if robot.floating:
            q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1)[:, None]
    wall = time.perf_counter() - start
    nb, nvb = (7, 6) if robot.floating else (0, 0)
    tau = np.empty((len(t_eval), law.n))
    tau_act = np.empty((len(t_eval), law.n))
    for i, t in enumerate(t_eval):
        tau[i] = law.joint_torque(t, q[i, nb:], v[i, nvb:])
        tau_act[i] = law.actuator_torque(t, q[i, nb:], v[i, nvb:])
    return SimResult(t=t_eval.copy(), q=q, v=v, a=a, tau=tau, tau_actuator=tau_act,
                     joint_names=list(robot.joint_names), success=bool(ok), nfev=nfev,
                     wall_time=wall, message='' if ok else 'non-finite state',
                     method='mujoco-rk4' + ('-richardson' if richardson else ''),
                     error_estimate=err, extra={'dt': dt})
