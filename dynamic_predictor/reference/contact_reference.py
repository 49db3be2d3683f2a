# SPDX-License-Identifier: Apache-2.0
"""Independent references for foot-ground contact: SciPy on ``pin.aba`` and MuJoCo.

Both apply THE contact law of :mod:`dynamic_predictor.model.contact` (:func:`contact_forces`)
plus the PD actuator of :mod:`dynamic_predictor.inputs` driven by a zero-order-hold
:class:`~dynamic_predictor.inputs.CommandSchedule` -- the same inputs the predictor and the
replay harness see::

    M(q) a + h(q, v) = tau_act + sum_i J_i(q)^T f_i(p_i, pdot_i)
    tau_act_j = tau_ff_j + kp_j (q_des_j - q_j) + kd_j (v_des_j - v_j)   (command k held
                                                                         on [t_k, t_k+1))

Reference A -- :func:`simulate_aba_contact`
    ``scipy.integrate.solve_ivp`` (DOP853, Radau, ...) on ``pinocchio.aba`` with the
    generalized contact force of :func:`dynamic_predictor.model.contact.
    contact_generalized_force` (plain Pinocchio). The integration is restarted at every
    command sample time, so that no step straddles a jump of the input.

Reference B -- :class:`MujocoContactRobot`, :func:`simulate_mujoco_contact`
    MuJoCo RK4 on the same URDF (project conventions of :class:`.mujoco_sim.MujocoRobot`:
    contacts, constraints, limits disabled). Each contact point is a MuJoCo *site* placed
    from the URDF itself (the chain of fixed joints from the point's link to the moving body
    MuJoCo keeps; MuJoCo's URDF importer fuses fixed links). In ``mjcb_passive`` -- called
    at every RK4 stage after MuJoCo's own kinematics -- the site positions (``site_xpos``)
    and velocities (``mj_jacSite`` times ``qvel``) go into :func:`contact_forces` and
    ``J^T f`` is added to ``qfrc_passive``. MuJoCo's joint springs and dampers are zero, but
    its spring/damper flags stay enabled (MuJoCo skips the passive callback when both are
    disabled). The PD actuator is applied in ``mjcb_control`` with the command held over the
    current step (chosen by step index, not by the stage time, so that the last RK4 stage of
    a step ending on a command time still uses the held command). Nothing is shared with
    reference A except :func:`contact_forces` -- so the two cross-check the law's
    generalized force (Jacobians, offsets, frames) and the dynamics.

Accuracy: RK4 error is O(dt^4); ``richardson=True`` repeats the run at ``2 dt`` and returns
``y_dt + (y_dt - y_2dt) / 15`` with the per-sample correction as ``error_estimate`` (the
error of the plain ``dt`` run). Command sample times must be multiples of the step (``2 dt``
with Richardson). States are returned in Pinocchio conventions.
"""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
from scipy.integrate import solve_ivp

from dynamic_predictor.model.contact import (contact_forces, contact_generalized_force,
                                             contact_point_states)

from .aba import SimResult, quat_derivative, quat_to_matrix
from .mujoco_sim import MujocoRobot, _mujoco_warnings_to_python

__all__ = ['AbaContactDynamics', 'MujocoContactRobot', 'command_segments',
           'fixed_frame_placement', 'held_index', 'simulate_aba_contact',
           'simulate_mujoco_contact']

#: relative slack when checking that command times are multiples of the step
_GRID_TOL = 1e-9
#: a run whose speeds exceed this (m/s or rad/s) has diverged
_DIVERGED_SPEED = 1e10
_SPRING_DAMPER = int(mujoco.mjtDisableBit.mjDSBL_SPRING | mujoco.mjtDisableBit.mjDSBL_DAMPER)


# ---------------------------------------------------------------------------- URDF frames
def _rpy_matrix(rpy):
    """URDF ``rpy`` (fixed-axis roll, pitch, yaw): ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def fixed_frame_placement(urdf_xml: str, frame: str):
    """Return ``(body_link, R, p)``: ``frame`` in the nearest moving ancestor link.

    ``frame`` is a URDF link name or the name of a fixed joint (whose frame is its child
    link's). Walks up the fixed joints to the first link whose parent joint is not fixed (or
    the root link), composing the joint origins: a point ``x`` in ``frame`` is ``R x + p``
    in ``body_link``. Read from the URDF text only (independent of Pinocchio).
    """
    root = ET.fromstring(urdf_xml)
    parent_joint = {}
    joints = {}
    for jnt in root.iter('joint'):
        child = jnt.find('child').get('link')
        parent_joint[child] = jnt
        joints[jnt.get('name')] = jnt
    links = {lk.get('name') for lk in root.iter('link')}
    if frame in joints and frame not in links:
        jnt = joints[frame]
        if jnt.get('type') != 'fixed':
            raise ValueError(f'frame {frame!r} is a moving joint; give a link name')
        frame = jnt.find('child').get('link')
    if frame not in links:
        raise ValueError(f'frame {frame!r} is neither a link nor a fixed joint of the URDF')
    rot, pos = np.eye(3), np.zeros(3)
    link = frame
    while link in parent_joint and parent_joint[link].get('type') == 'fixed':
        jnt = parent_joint[link]
        origin = jnt.find('origin')
        xyz = np.zeros(3) if origin is None else np.array(
            [float(c) for c in origin.get('xyz', '0 0 0').split()])
        rpy = np.zeros(3) if origin is None else np.array(
            [float(c) for c in origin.get('rpy', '0 0 0').split()])
        r_j = _rpy_matrix(rpy)
        rot, pos = r_j @ rot, r_j @ pos + xyz
        link = jnt.find('parent').get('link')
    return link, rot, pos


def _matrix_to_quat_wxyz(rot):
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot, dtype=float).reshape(9))
    return quat


# ---------------------------------------------------------------------------- commands
def held_index(command, t: float) -> int:
    """Return the index of the command in effect at ``t``: the last with ``times[k] <= t``.

    Before the first sample the first one applies -- the zero-order-hold convention of
    :class:`~dynamic_predictor.inputs.CommandSchedule`.
    """
    return max(int(np.searchsorted(command.times, t, side='right')) - 1, 0)


def command_segments(command, t0: float, t1: float):
    """Return the hold intervals of a CommandSchedule over ``[t0, t1]``.

    A list of ``(a, b, index)``: command ``index`` is in effect on ``[a, b)``
    (:func:`held_index`); the edges are ``t0``, the sample times inside and ``t1``.
    """
    edges = [t0, *command.breakpoints(t0, t1), t1]
    return [(a, b, held_index(command, a)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _actuator_torque(command, k, qj, vj):
    """``tau_ff + kp (q_des - q) + kd (v_des - v)`` of command sample ``k``."""
    return (command.tau_ff[k] + command.kp[k] * (command.q_des[k] - qj)
            + command.kd[k] * (command.v_des[k] - vj))


def _joint_indices(model):
    iq = np.array([j.idx_q for j in model.joints], dtype=int)
    iv = np.array([j.idx_v for j in model.joints], dtype=int)
    return iq, iv


def _check_passive_free(model):
    if np.any(model.stiffness != 0.0) or np.any(model.damping != 0.0):
        raise ValueError('the contact references model no joint springs or dampers; the '
                         'robot config has some')


# ---------------------------------------------------------------------------- reference A
class AbaContactDynamics:
    """Right-hand side ``[q, v] -> [dq/dt, dv/dt]``: ``pin.aba`` with PD and contact forces.

    ``model`` is a :class:`~dynamic_predictor.model.RobotModel` with a contact model;
    ``set_command(k)`` selects the held command sample. Free-flyer kinematics as in
    :mod:`.aba` (exact flow on the embedding, dynamics at the normalized quaternion).
    """

    def __init__(self, model, command):
        import pinocchio as pin

        _check_passive_free(model)
        self._pin = pin
        self.model = model
        self.pm = model.pin_model
        self.data = self.pm.createData()
        self.command = command
        self.iq, self.iv = _joint_indices(model)
        self.floating = model.floating_base
        self.k = 0
        self.nfev = 0

    def normalized(self, q):
        """Return ``q`` with a unit base quaternion (copy)."""
        q = np.array(q, dtype=float)
        if self.floating:
            q[3:7] /= np.linalg.norm(q[3:7])
        return q

    def forces(self, q, v):
        """Return ``(tau (nv), tau_actuator (joints))`` at a normalized state."""
        tau = np.zeros(self.pm.nv)
        tau_act = _actuator_torque(self.command, self.k, q[self.iq], v[self.iv])
        tau[self.iv] = tau_act
        if self.model.contact is not None:
            tau += contact_generalized_force(self.model, q, v)
        return tau, tau_act

    def acceleration(self, q, v):
        """``pin.aba`` at a normalized state under the held command and the contact."""
        tau, _ = self.forces(q, v)
        return self._pin.aba(self.pm, self.data, q, v, tau)

    def __call__(self, t, y):
        """``dy/dt`` (the ``solve_ivp`` right-hand side; time enters only via the command)."""
        self.nfev += 1
        nq = self.pm.nq
        q_raw, v = y[:nq], y[nq:]
        q = self.normalized(q_raw)
        dy = np.empty_like(y)
        dq = dy[:nq]
        dq[self.iq] = v[self.iv]
        if self.floating:
            dq[0:3] = quat_to_matrix(q[3:7]) @ v[0:3]
            dq[3:7] = quat_derivative(q_raw[3:7], v[3:6])
        dy[nq:] = self.acceleration(q, v)
        return dy


def simulate_aba_contact(model, q0, v0, command, t_eval, method: str = 'DOP853',
                         rtol: float = 1e-11, atol: float = 1e-11,
                         max_step: float = np.inf) -> SimResult:
    """Run reference A: ``solve_ivp`` on ``pin.aba`` with PD actuator and contact.

    ``model``: RobotModel with ``contact``; ``command``: CommandSchedule over
    ``model.joint_names``; ``t_eval``: increasing sample times spanning the run. The solver
    restarts at every command time (each hold interval is one ``solve_ivp`` call); sample
    times on a command time take the state at the end of the interval before it (the state
    is continuous). Returns a :class:`SimResult`; ``tau``/``tau_actuator`` hold the actuator
    torque of the command in effect at the sample, ``extra['contact_force']`` the world
    contact forces (N, m, 3).
    """
    t_eval = np.asarray(t_eval, dtype=float)
    dyn = AbaContactDynamics(model, command)
    pm = model.pin_model
    y = np.concatenate([np.asarray(q0, float), np.asarray(v0, float)])
    if y.shape != (pm.nq + pm.nv,):
        raise ValueError('q0/v0 have the wrong size for the model')
    out = np.full((len(t_eval), y.size), np.nan)
    out[0] = y
    ok, message = True, ''
    nseg = 0
    start = time.perf_counter()
    for a, b, k in command_segments(command, t_eval[0], t_eval[-1]):
        dyn.k = k
        inside = t_eval[(t_eval > a) & (t_eval <= b)]
        t_in = np.unique(np.concatenate([inside, [b]]))
        sol = solve_ivp(dyn, (a, b), y, method=method, t_eval=t_in, rtol=rtol, atol=atol,
                        max_step=max_step)
        nseg += 1
        if not sol.success:
            ok, message = False, f'segment [{a}, {b}]: {sol.message}'
            break
        for ti, yi in zip(sol.t, sol.y.T):
            hit = np.nonzero(t_eval == ti)[0]
            out[hit] = yi
        y = sol.y[:, -1]
        if dyn.floating:
            y[3:7] /= np.linalg.norm(y[3:7])  # the flow keeps |quat|; drop rounding drift
    wall = time.perf_counter() - start
    return _finish(model, dyn, command, t_eval, out, ok, message, wall, method,
                   extra=dict(segments=nseg, rtol=rtol, atol=atol))


def _finish(model, dyn, command, t_eval, y, ok, message, wall, method, extra,
            error_estimate=None, nfev=None):
    """Normalize, compute accelerations, torques and contact forces at the samples."""
    pm = model.pin_model
    q = y[:, :pm.nq].copy()
    v = y[:, pm.nq:].copy()
    n = len(t_eval)
    a = np.full((n, pm.nv), np.nan)
    tau_act = np.full((n, len(model.joints)), np.nan)
    force = np.full((n, len(model.contact.points) if model.contact else 0, 3), np.nan)
    quat_err = 0.0
    for i in range(n):
        if not np.all(np.isfinite(q[i])):
            continue
        if model.floating_base:
            norm = np.linalg.norm(q[i, 3:7])
            quat_err = max(quat_err, abs(norm - 1.0))
            q[i, 3:7] /= norm
        dyn.k = held_index(command, t_eval[i])
        _, tau_act[i] = dyn.forces(q[i], v[i])
        a[i] = dyn.acceleration(q[i], v[i])
        if model.contact is not None:
            p, pdot = contact_point_states(model, q[i], v[i])
            force[i] = model.contact.forces(p, pdot)
    extra = dict(extra, contact_force=force)
    return SimResult(t=t_eval.copy(), q=q, v=v, a=a, tau=tau_act, tau_actuator=tau_act,
                     joint_names=list(model.joint_names), success=bool(ok),
                     nfev=dyn.nfev if nfev is None else nfev, wall_time=wall,
                     message=message, method=method, quat_norm_error=quat_err,
                     error_estimate=error_estimate, extra=extra)


# ---------------------------------------------------------------------------- reference B
class MujocoContactRobot(MujocoRobot):
    """A :class:`.mujoco_sim.MujocoRobot` with one site per contact point of a ContactModel.

    ``MujocoContactRobot(urdf, contact, floating_base=True, gravity=..., joint_names=None)``.
    Site ``contact_<i>`` sits at point ``i`` (frame + offset) in the body MuJoCo keeps for the
    point's link (:func:`fixed_frame_placement`). Spring and damper flags are re-enabled (all
    joint stiffness/damping is zero) so that ``mjcb_passive`` runs. With ``contact=None``
    there are no sites and the contact force is zero.
    """

    def __init__(self, urdf, contact, floating_base=True, gravity=(0.0, 0.0, -9.81),
                 joint_names=None, armature=None):
        self.contact = contact
        super().__init__(urdf, floating_base=floating_base, gravity=gravity,
                         joint_names=joint_names, armature=armature)
        m = self.model
        m.opt.disableflags &= ~_SPRING_DAMPER
        self.site_ids = np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f'contact_{i}')
             for i in range(0 if contact is None else len(contact.points))], dtype=int)
        self._jacp = np.zeros((3, m.nv))

    def _compile(self, xml, armature, bound_inertia):
        spec, model = super()._compile(xml, armature, bound_inertia)
        if self.contact is None:
            return spec, model
        for i, pt in enumerate(self.contact.points):
            link, rot, pos = fixed_frame_placement(xml, pt.frame)
            body = spec.body(link)
            if body is None:
                raise ValueError(f'MuJoCo has no body {link!r} for contact frame {pt.frame!r}')
            body.add_site(name=f'contact_{i}',
                          pos=rot @ np.asarray(pt.offset, dtype=float) + pos,
                          quat=_matrix_to_quat_wxyz(rot))
        with _mujoco_warnings_to_python():
            model = spec.compile()
        return spec, model

    def point_states(self, data=None):
        """World positions and velocities (m, 3) of the contact sites, MuJoCo kinematics.

        Needs ``mj_kinematics`` and ``mj_comPos`` done on ``data`` (true inside
        ``mjcb_passive`` and after ``mj_forward``).
        """
        m, d = self.model, (self.data if data is None else data)
        p = d.site_xpos[self.site_ids].copy()
        pdot = np.empty_like(p)
        for i, sid in enumerate(self.site_ids):
            mujoco.mj_jacSite(m, d, self._jacp, None, int(sid))
            pdot[i] = self._jacp @ d.qvel
        return p, pdot

    def contact_qfrc(self, data=None):
        """Return ``(qfrc (MuJoCo nv), forces (m, 3))``: ``sum_i J_i^T f_i`` of the law."""
        m, d = self.model, (self.data if data is None else data)
        qfrc = np.zeros(m.nv)
        if self.contact is None:
            return qfrc, np.zeros((0, 3))
        jacs = np.empty((len(self.site_ids), 3, m.nv))
        for i, sid in enumerate(self.site_ids):
            mujoco.mj_jacSite(m, d, jacs[i], None, int(sid))
        p = d.site_xpos[self.site_ids]
        pdot = jacs @ d.qvel
        f = contact_forces(p, pdot, self.contact.params, self.contact.height,
                           self.contact.normal)
        for i in range(len(self.site_ids)):
            qfrc += jacs[i].T @ f[i]
        return qfrc, f

    def contact_generalized_force(self, q, v):
        """Return the contact generalized force in Pinocchio conventions at ``(q, v)`` (nv).

        For tests against :func:`dynamic_predictor.model.contact.contact_generalized_force`:
        MuJoCo kinematics, then MuJoCo ``qfrc`` mapped back (base force to the base frame).
        """
        m, d = self.model, self.data
        d.qpos[:], d.qvel[:] = self.to_mujoco(q, v)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        qfrc, _ = self.contact_qfrc(d)
        out = np.zeros(self.nv)
        nvb = 6 if self.floating else 0
        out[nvb:] = qfrc[self.vadr]
        if self.floating:
            b = self.free_vadr
            quat = np.asarray(q[3:7], float) / np.linalg.norm(q[3:7])
            out[0:3] = quat_to_matrix(quat).T @ qfrc[b:b + 3]
            out[3:6] = qfrc[b + 3:b + 6]
        return out


def _run_mujoco(robot, command, q0, v0, steps, t0, dt):
    """RK4 from (q0, v0) at t0; the state after ``steps[i]`` steps; command held per step."""
    m, d = robot.model, robot.data
    m.opt.timestep = dt
    mujoco.mj_resetData(m, d)
    d.qpos[:], d.qvel[:] = robot.to_mujoco(q0, v0)
    qadr, vadr = robot.qadr, robot.vadr
    held = [0]
    n_stage = [0]

    def control(model, data):
        n_stage[0] += 1
        data.qfrc_applied[:] = 0.0
        data.qfrc_applied[vadr] = _actuator_torque(command, held[0], data.qpos[qadr],
                                                   data.qvel[vadr])

    def passive(model, data):
        qfrc, _ = robot.contact_qfrc(data)
        data.qfrc_passive[:] += qfrc

    n = len(steps)
    qs = np.full((n, robot.nq), np.nan)
    vs = np.full((n, robot.nv), np.nan)
    acc = np.full((n, robot.nv), np.nan)
    ok = True
    prev_c, prev_p = mujoco.get_mjcb_control(), mujoco.get_mjcb_passive()
    mujoco.set_mjcb_control(control)
    mujoco.set_mjcb_passive(passive)
    try:
        with _mujoco_warnings_to_python():
            k = 0
            for i, target in enumerate(steps):
                while k < target:
                    t = t0 + k * dt  # exact step start, no accumulated round-off
                    d.time = t
                    # the command in effect on [t, t + dt): decided at the step's midpoint
                    held[0] = held_index(command, t + 0.5 * dt)
                    mujoco.mj_step(m, d)
                    k += 1
                t = t0 + k * dt
                d.time = t
                held[0] = held_index(command, t)  # the sample reports the command at t
                mujoco.mj_forward(m, d)
                if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qacc))
                        and np.max(np.abs(d.qvel)) < _DIVERGED_SPEED):
                    ok = False  # autoreset is disabled: stop, the rest stays NaN
                    break
                qs[i], vs[i], acc[i] = robot.from_mujoco(d.qpos, d.qvel, d.qacc)
    finally:
        mujoco.set_mjcb_control(prev_c)
        mujoco.set_mjcb_passive(prev_p)
    return qs, vs, acc, ok, n_stage[0]


def _check_grid(times, t0, unit, what):
    k = np.rint((np.asarray(times, float) - t0) / unit)
    if np.any(np.abs(k * unit - (times - t0)) > _GRID_TOL * unit + 1e-12 * np.abs(times)):
        raise ValueError(f'{what} must be t0 + integer multiples of {unit:g} s')
    return k.astype(np.int64)


def simulate_mujoco_contact(robot: MujocoContactRobot, model, q0, v0, command, t_eval,
                            dt: float = 1e-5, richardson: bool = False) -> SimResult:
    """Run reference B: MuJoCo RK4 with the contact law in ``mjcb_passive``.

    ``robot``: a :class:`MujocoContactRobot` of the same URDF and contact as ``model`` (a
    RobotModel, used only to report torques and contact forces at the samples -- with
    plain Pinocchio kinematics, after the run). ``t_eval`` and the command times inside the
    run must lie on the step grid (``2 dt`` with Richardson). Returns a :class:`SimResult`
    in Pinocchio conventions; ``error_estimate`` with Richardson.
    """
    t_eval = np.asarray(t_eval, dtype=float)
    t0 = float(t_eval[0])
    unit = 2 * dt if richardson else dt
    k = _check_grid(t_eval, t0, unit, 't_eval')
    _check_grid(command.breakpoints(t0, t_eval[-1]), t0, unit, 'command times')
    if np.any(np.diff(k) < 0):
        raise ValueError('t_eval must be non-decreasing')
    if list(robot.joint_names) != list(model.joint_names):
        raise ValueError('MuJoCo robot and model joint orders differ')
    start = time.perf_counter()
    q, v, a, ok, nfev = _run_mujoco(robot, command, q0, v0, k * 2 if richardson else k,
                                    t0, dt)
    err = None
    if richardson:
        q2, v2, a2, ok2, nfev2 = _run_mujoco(robot, command, q0, v0, k, t0, 2 * dt)
        ok, nfev = ok and ok2, nfev + nfev2
        if robot.floating:
            flip = np.sum(q[:, 3:7] * q2[:, 3:7], axis=1) < 0
            q2[flip, 3:7] *= -1
        dq, dv = (q - q2) / 15.0, (v - v2) / 15.0
        err = np.maximum(np.max(np.abs(dq), axis=1), np.max(np.abs(dv), axis=1))
        q, v = q + dq, v + dv
    wall = time.perf_counter() - start
    dyn = AbaContactDynamics(model, command)
    y = np.concatenate([q, v], axis=1)
    res = _finish(model, dyn, command, t_eval, y, ok, '' if ok else 'non-finite state', wall,
                  'mujoco-rk4' + ('-richardson' if richardson else ''),
                  extra=dict(dt=dt), error_estimate=err, nfev=nfev)
    res.extra['mujoco_a'] = a  # MuJoCo's own qacc (plain dt run), Pinocchio conventions
    return res
