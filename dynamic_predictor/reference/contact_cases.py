# SPDX-License-Identifier: Apache-2.0
"""Foot-ground contact scenarios: robot, initial state, command schedule, duration.

:func:`get_contact_case` returns a :class:`ContactCase`; the predictor, both references
(:mod:`.contact_reference`) and the bags (``scripts/make_bags.py``) all take the same
:class:`~dynamic_predictor.inputs.CommandSchedule` from it: zero-order-hold command samples
at the rate a real joint controller sends them (``q_des``, ``v_des``, ``tau_ff`` and the
robot config's ``kp``, ``kd``; sample ``k`` is in effect on ``[t_k, t_k+1)``). The plant of
the references applies exactly these held samples, so nothing is lost between what was
commanded, what the plant applied and what the predictor is given.

Cases
-----
``solo12_stand``
    Solo-12 (``config/robots/solo12_ground.yaml``) released with the base level and the
    lowest foot point ``STAND_CLEARANCE`` above the ground, at rest; the PD holds the
    standing pose with a gravity-compensating feed-forward (static 4-foot load share). It
    drops (the legs extending under the feed-forward), touches down on all four feet after
    ~7 ms at ~0.37 m/s and comes to rest within ~0.3 s; after that only a slow creep of
    the feet is left (regularised friction cannot hold a tangential load statically; ~1e-3
    rad/s at 2 s). 2 s, 1 kHz commands.
``solo12_trot``
    The same robot, released ``TROT_CLEARANCE`` above the ground, stands until
    ``TROT_START``, then trots in place: diagonal pairs (FL, HR) and (FR, HL) alternately
    lift their feet for half of each ``TROT_PERIOD`` (knee flexion with the hip following,
    ``HFE += s A sin^2(pi u)``, ``KFE -= 2 s A sin^2(pi u)``, ``s`` = +1 front / -1 hind,
    ``u`` the swing fraction, which keeps the foot under the hip), two gait cycles with
    stance/swing transitions. ``v_des`` is the exact derivative of ``q_des`` at the sample
    time. 1 kHz commands.
``go2_trot``
    The Go2 released ``TROT_CLEARANCE`` above the ground, trotting in place like
    ``solo12_trot`` (diagonal pairs (FL, RR) and (FR, RL); thigh ``+= A sin^2(pi u)``, calf
    ``-= 2 A sin^2(pi u)`` on every leg, the legs of the Go2 all bending the same way;
    ``GO2_TROT_LIFT``), 500 Hz commands.
``go2_stand``
    Unitree Go2 (``config/robots/go2_ground.yaml``) released ``STAND_CLEARANCE`` above the
    ground and standing for 1 s under PD with gravity feed-forward (touch-down ~5 ms; still
    swaying slowly, ~1e-2 m/s, at 1 s). 500 Hz commands (the rate of Go2's low-level
    command interface).

Nothing here integrates; the gravity feed-forward uses plain Pinocchio
(``computeGeneralizedGravity`` and the contact-point Jacobians).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dynamic_predictor.inputs import CommandSchedule

__all__ = ['ContactCase', 'contact_case_names', 'get_contact_case', 'gravity_feedforward',
           'standing_state']

# ---------------------------------------------------------------------------- parameters
#: Solo-12 standing pose (HAA, HFE, KFE per leg FL FR HL HR), rad
SOLO12_STAND = (0.0, 0.8, -1.6, 0.0, 0.8, -1.6, 0.0, -0.8, 1.6, 0.0, -0.8, 1.6)
#: Go2 standing pose (hip, thigh, calf per leg FL FR RL RR), rad
GO2_STAND = (0.0, 0.9, -1.8) * 4
#: height of the lowest contact point above the ground at release, m. The legs also
#: extend under the feed-forward (no ground reaction yet): solo12 touches down after ~7 ms
#: with the feet at ~0.37 m/s (2 mm) / ~5 ms, 0.31 m/s (1 mm)
STAND_CLEARANCE = 2.0e-3
TROT_CLEARANCE = 1.0e-3
SOLO12_COMMAND_RATE = 1000.0   # Hz (ODRI Solo-12 joint control loop)
GO2_COMMAND_RATE = 500.0       # Hz (Go2 low-level command rate)
STAND_DURATION = 2.0           # s, solo12_stand
GO2_STAND_DURATION = 1.0       # s, go2_stand
TROT_START = 0.3               # s, standing before the first swing
TROT_PERIOD = 0.4              # s, one gait cycle (each diagonal pair swings for half of it)
TROT_CYCLES = 2
TROT_LIFT = 0.25               # rad, hip flexion amplitude A of a swing (foot lift ~5 cm)
#: diagonal pairs: legs (by prefix) swinging in the first / second half of a cycle
TROT_PAIRS = (('FL', 'HR'), ('FR', 'HL'))
GO2_TROT_PAIRS = (('FL', 'RR'), ('FR', 'RL'))
GO2_TROT_LIFT = 0.3            # rad, thigh amplitude of a Go2 swing (foot lift ~6 cm)
#: per robot: (hip-flexion joint, knee joint) name patterns of leg L, and the bending sign of
#: a leg (+1: flexion raises the thigh joint angle and lowers the knee's)
SOLO12_LEG_JOINTS = ('{leg}_HFE', '{leg}_KFE')
GO2_LEG_JOINTS = ('{leg}_thigh_joint', '{leg}_calf_joint')


def solo12_leg_sign(leg):
    """Front legs of Solo-12 bend forward (+1), hind legs backward (-1)."""
    return 1.0 if leg.startswith('F') else -1.0


def same_leg_sign(leg):
    """All legs bend the same way (Go2)."""
    return 1.0


@dataclass
class ContactCase:
    """One contact scenario; build models and run both references with its methods."""

    name: str
    robot_config: str
    q0: np.ndarray
    v0: np.ndarray
    command: CommandSchedule
    duration: float
    description: str = ''
    params: dict = field(default_factory=dict)

    def robot_model(self):
        """Return a fresh :class:`~dynamic_predictor.model.RobotModel` of ``robot_config``."""
        from dynamic_predictor.model import RobotModel

        return RobotModel.from_config(self.robot_config)

    def mujoco_robot(self, model=None):
        """Return a :class:`.contact_reference.MujocoContactRobot` (same URDF and contact)."""
        from .contact_reference import MujocoContactRobot

        model = self.robot_model() if model is None else model
        return MujocoContactRobot(model.source, model.contact, model.floating_base,
                                  gravity=tuple(model.gravity), joint_names=model.joint_names)

    def t_eval(self, rate: float = 100.0, duration: float | None = None) -> np.ndarray:
        """Sample times ``k / rate`` over ``[0, duration]`` (default: the case's)."""
        duration = self.duration if duration is None else duration
        return np.arange(int(round(duration * rate)) + 1) / rate

    def run_aba(self, t_eval=None, method: str = 'DOP853', rtol: float = 1e-11,
                atol: float = 1e-11, model=None, q0=None, v0=None):
        """Run reference A (:func:`.contact_reference.simulate_aba_contact`) on the case."""
        from .contact_reference import simulate_aba_contact

        model = self.robot_model() if model is None else model
        t_eval = self.t_eval() if t_eval is None else t_eval
        return simulate_aba_contact(model, self.q0 if q0 is None else q0,
                                    self.v0 if v0 is None else v0, self.command, t_eval,
                                    method=method, rtol=rtol, atol=atol)

    def run_mujoco(self, t_eval=None, dt: float = 1e-5, richardson: bool = False,
                   model=None, robot=None, q0=None, v0=None):
        """Run reference B (:func:`.contact_reference.simulate_mujoco_contact`) on the case."""
        from .contact_reference import simulate_mujoco_contact

        model = self.robot_model() if model is None else model
        robot = self.mujoco_robot(model) if robot is None else robot
        t_eval = self.t_eval() if t_eval is None else t_eval
        return simulate_mujoco_contact(robot, model, self.q0 if q0 is None else q0,
                                       self.v0 if v0 is None else v0, self.command, t_eval,
                                       dt=dt, richardson=richardson)


# ---------------------------------------------------------------------------- helpers
def standing_state(model, q_joints, clearance: float):
    """Return ``(q0, v0)``: a standing state at rest with a given foot clearance.

    Base level at the origin, joints at ``q_joints``, the lowest contact point ``clearance``
    above the ground plane (negative: below); zero velocity.
    """
    from dynamic_predictor.model.contact import contact_point_states

    pm = model.pin_model
    q = np.zeros(pm.nq)
    q[6] = 1.0
    q[[j.idx_q for j in model.joints]] = q_joints
    v = np.zeros(pm.nv)
    p, _ = contact_point_states(model, q, v)
    c = model.contact
    n = np.asarray(c.normal)
    if abs(n[2]) < 1e-12:
        raise ValueError('standing_state needs a ground normal with a z component')
    gap = float(np.min(p @ n - c.height))  # signed distance of the lowest point
    q[2] += (clearance - gap) / n[2]
    return q, v


def gravity_feedforward(model, q):
    """Joint torques holding the robot at rest at ``q`` with its weight shared by the feet.

    ``tau = g(q) - sum_i J_i^T f_i`` on the actuated joints, ``f_i = m g / n_feet`` along the
    ground normal (plain Pinocchio; a feed-forward, not an exact equilibrium: the base
    moments balance only if the centre of mass is above the feet's centroid).
    """
    import pinocchio as pin

    pm = model.pin_model
    data = pm.createData()
    grav = pin.computeGeneralizedGravity(pm, data, q)
    mass = pin.computeTotalMass(pm)
    c = model.contact
    f = mass * np.linalg.norm(pm.gravity.linear) / len(c.points) * np.asarray(c.normal)
    pin.computeJointJacobians(pm, data, q)
    pin.updateFramePlacements(pm, data)
    jtf = np.zeros(pm.nv)
    for pt in c.points:
        fid = pm.getFrameId(pt.frame)
        jac = pin.getFrameJacobian(pm, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        r = data.oMf[fid].rotation @ np.asarray(pt.offset, dtype=float)
        jp = jac[:3] + np.cross(jac[3:].T, r).T  # v_p = v_o + w x r = v_o - r x w
        jtf += jp.T @ f
    iv = [j.idx_v for j in model.joints]
    return (grav - jtf)[iv]


def _schedule(model, times, q_des, v_des, tau_ff):
    n = len(model.joints)
    iv = [j.idx_v for j in model.joints]
    m = len(times)
    return CommandSchedule(times, q_des, v_des, np.broadcast_to(tau_ff, (m, n)),
                           np.broadcast_to(model.kp[iv], (m, n)),
                           np.broadcast_to(model.kd[iv], (m, n)))


def _command_times(duration, rate):
    return np.arange(int(round(duration * rate))) / rate


def _stand_case(name, config, pose, clearance, duration, rate):
    from dynamic_predictor.model import RobotModel

    model = RobotModel.from_config(config)
    q0, v0 = standing_state(model, pose, clearance)
    tau_ff = gravity_feedforward(model, q0)
    times = _command_times(duration, rate)
    n = len(model.joints)
    q_des = np.broadcast_to(np.asarray(pose, float), (len(times), n))
    cmd = _schedule(model, times, q_des, np.zeros((len(times), n)), tau_ff)
    return ContactCase(name=name, robot_config=config, q0=q0, v0=v0, command=cmd,
                       duration=duration,
                       description=f'{config}: released {clearance * 1e3:g} mm above the '
                                   f'ground at rest, PD standing with gravity feed-forward',
                       params=dict(pose=list(pose), clearance=clearance, command_rate=rate,
                                   tau_ff=tau_ff.tolist()))


def trot_setpoints(model, t, pose=SOLO12_STAND, start=TROT_START, period=TROT_PERIOD,
                   cycles=TROT_CYCLES, lift=TROT_LIFT, pairs=TROT_PAIRS,
                   leg_joints=SOLO12_LEG_JOINTS, leg_sign=solo12_leg_sign):
    """Trot-in-place set points ``(q_des, v_des)`` at times ``t`` (shape (len(t), n)).

    Leg ``L`` of pair ``p`` swings while the gait phase ``(t - start) / period - p / 2``
    modulo 1 is in ``[0, 1/2)``, swing fraction ``u = 2 * that``; ``v_des`` is the exact
    time derivative. Standing before ``start`` and after ``cycles`` cycles.
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    names = model.joint_names
    q_des = np.tile(np.asarray(pose, float), (len(t), 1))
    v_des = np.zeros_like(q_des)
    end = start + cycles * period
    for p_idx, pair in enumerate(pairs):
        phase = (t - start) / period - 0.5 * p_idx
        frac = np.mod(phase, 1.0)
        swing = (t >= start) & (t < end) & (phase >= 0.0) & (frac < 0.5)
        u = np.where(swing, 2.0 * frac, 0.0)
        bump = np.where(swing, np.sin(np.pi * u) ** 2, 0.0)
        # d/dt sin^2(pi u) = pi sin(2 pi u) du/dt, du/dt = 2 / period
        dbump = np.where(swing, np.pi * np.sin(2.0 * np.pi * u) * 2.0 / period, 0.0)
        for leg in pair:
            sign = leg_sign(leg)
            hfe = names.index(leg_joints[0].format(leg=leg))
            kfe = names.index(leg_joints[1].format(leg=leg))
            q_des[:, hfe] += sign * lift * bump
            q_des[:, kfe] -= 2.0 * sign * lift * bump
            v_des[:, hfe] += sign * lift * dbump
            v_des[:, kfe] -= 2.0 * sign * lift * dbump
    return q_des, v_des


def _trot_case(name='solo12_trot', config='solo12_ground', pose=SOLO12_STAND,
               rate=SOLO12_COMMAND_RATE, lift=TROT_LIFT, pairs=TROT_PAIRS,
               leg_joints=SOLO12_LEG_JOINTS, leg_sign=solo12_leg_sign):
    from dynamic_predictor.model import RobotModel

    model = RobotModel.from_config(config)
    q0, v0 = standing_state(model, pose, TROT_CLEARANCE)
    tau_ff = gravity_feedforward(model, q0)
    duration = TROT_START + TROT_CYCLES * TROT_PERIOD
    times = _command_times(duration, rate)
    q_des, v_des = trot_setpoints(model, times, pose=pose, lift=lift, pairs=pairs,
                                  leg_joints=leg_joints, leg_sign=leg_sign)
    cmd = _schedule(model, times, q_des, v_des, tau_ff)
    return ContactCase(
        name=name, robot_config=config, q0=q0, v0=v0, command=cmd,
        duration=duration,
        description=(f'{config}: released {TROT_CLEARANCE * 1e3:g} mm above the ground, '
                     f'stands until {TROT_START} s, then {TROT_CYCLES} trot-in-place cycles '
                     f'of {TROT_PERIOD} s (diagonal pairs {pairs})'),
        params=dict(pose=list(pose), clearance=TROT_CLEARANCE,
                    command_rate=rate, start=TROT_START, period=TROT_PERIOD,
                    cycles=TROT_CYCLES, lift=lift, pairs=[list(p) for p in pairs],
                    tau_ff=tau_ff.tolist()))


_CASES = {
    'solo12_stand': lambda: _stand_case('solo12_stand', 'solo12_ground', SOLO12_STAND,
                                        STAND_CLEARANCE, STAND_DURATION, SOLO12_COMMAND_RATE),
    'solo12_trot': _trot_case,
    'go2_stand': lambda: _stand_case('go2_stand', 'go2_ground', GO2_STAND, STAND_CLEARANCE,
                                     GO2_STAND_DURATION, GO2_COMMAND_RATE),
    'go2_trot': lambda: _trot_case('go2_trot', 'go2_ground', GO2_STAND, GO2_COMMAND_RATE,
                                   GO2_TROT_LIFT, GO2_TROT_PAIRS, GO2_LEG_JOINTS,
                                   same_leg_sign),
}


def contact_case_names() -> list[str]:
    """Names of the contact cases."""
    return list(_CASES)


def get_contact_case(name: str) -> ContactCase:
    """Return the contact case ``name`` (module docstring; :func:`contact_case_names`)."""
    try:
        return _CASES[name]()
    except KeyError:
        raise KeyError(f'unknown contact case {name!r}; known: {contact_case_names()}') \
            from None
