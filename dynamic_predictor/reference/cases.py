# SPDX-License-Identifier: Apache-2.0
"""Named reference cases: robot x {no springs, stiff springs, PD actuators} with smooth torques.

Each :class:`ReferenceCase` fixes everything a comparison needs (URDF, floating base, gravity,
initial state, joint force law parameters, duration), so the predictor tests, the reference
data script and the reference tests all run exactly the same problem::

    case = get_case('ur5_k1e4')
    ref = case.run_aba(t_eval)                     # SciPy DOP853 on pin.aba
    ref = case.run_mujoco(t_eval, dt=1e-5)         # MuJoCo RK4
    model = case.pinocchio_model()                 # the same model for the code under test
    law = case.force_law()                         # the same joint force law

All cases are deterministic (fixed seeds). Gravity is (0, 0, -9.81) m/s^2 for all of them (the
free-floating solo12 is in free fall: no contacts).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .aba import simulate_aba
from .forces import JointForceLaw, Sinusoid, per_joint
from .mujoco_sim import MujocoRobot, simulate_mujoco
from .urdf_tools import actuated_joints, load_pinocchio, robot_urdf, rr_manipulator_urdf

GRAVITY = (0.0, 0.0, -9.81)

# per robot: floating, torque amplitude (N m), spring damping for k = 1e4 and k = 1e6 (N m s/rad),
# PD gains (kp N m/rad, kd N m s/rad), commanded amplitude (rad)
_ROBOT_PARAMS = {
    'rr': dict(floating=False, tau_amp=2.0, d4=0.5, d6=5.0, kp=100.0, kd=5.0, qd_amp=0.3),
    'double_pendulum': dict(floating=False, tau_amp=0.02, d4=0.05, d6=0.5, kp=2.0, kd=0.02,
                            qd_amp=0.3),
    'ur5': dict(floating=False, tau_amp=3.0, d4=1.0, d6=10.0, kp=200.0, kd=10.0, qd_amp=0.3),
    'solo12': dict(floating=True, tau_amp=0.01, d4=0.02, d6=0.2, kp=5.0, kd=0.1, qd_amp=0.3),
}


@dataclass
class ReferenceCase:
    """One reference problem; build models and run both references with its methods."""

    name: str
    robot: str
    floating: bool
    q0: np.ndarray
    v0: np.ndarray
    torque: Sinusoid | None
    springs: dict | None
    actuator: dict | None
    duration: float = 1.0
    gravity: tuple = GRAVITY
    urdf_override: str | None = None
    armature: object = None  # per-joint rotor inertia (scalar, sequence or dict), default 0

    def urdf(self):
        """Return the URDF (path, or XML string for the generated RR manipulator).

        ``urdf_override`` (a path or XML string, e.g. another RR manipulator with the same
        joint count) replaces the built-in one: ``dataclasses.replace(case, urdf_override=p)``.
        """
        if self.urdf_override is not None:
            return self.urdf_override
        return rr_manipulator_urdf() if self.robot == 'rr' else robot_urdf(self.robot)

    def pinocchio_model(self):
        """Return a fresh ``pinocchio.Model`` of the case (stripped URDF, case gravity)."""
        model = load_pinocchio(self.urdf(), self.floating)
        model.gravity.linear[:] = np.asarray(self.gravity, dtype=float)
        if self.armature is not None:
            names, _, iv = actuated_joints(model)
            model.armature[iv] = per_joint(self.armature, names)
        return model

    def joint_names(self) -> list[str]:
        """Return the actuated joint names (Pinocchio order) of the case."""
        return actuated_joints(self.pinocchio_model())[0]

    def force_law(self) -> JointForceLaw:
        """Return the case's :class:`.forces.JointForceLaw`."""
        return JointForceLaw(self.joint_names(), torque=self.torque, springs=self.springs,
                             actuator=self.actuator)

    def mujoco_robot(self) -> MujocoRobot:
        """Return a :class:`.mujoco_sim.MujocoRobot` of the case."""
        names = self.joint_names()
        arm = None if self.armature is None else dict(zip(names,
                                                          per_joint(self.armature, names)))
        return MujocoRobot(self.urdf(), self.floating, gravity=self.gravity, joint_names=names,
                           armature=arm)

    def t_eval(self, n: int = 101) -> np.ndarray:
        """Return ``n`` equally spaced sample times over ``[0, duration]``."""
        return np.linspace(0.0, self.duration, n)

    def run_aba(self, t_eval=None, method: str = 'DOP853', rtol: float = 1e-12,
                atol: float = 1e-12):
        """Run :func:`.aba.simulate_aba` on the case."""
        t_eval = self.t_eval() if t_eval is None else t_eval
        return simulate_aba(self.pinocchio_model(), self.q0, self.v0, t_eval,
                            torque=self.torque, springs=self.springs, actuator=self.actuator,
                            method=method, rtol=rtol, atol=atol)

    def run_mujoco(self, t_eval=None, dt: float = 1e-4, richardson: bool = False, robot=None):
        """Run :func:`.mujoco_sim.simulate_mujoco` on the case."""
        t_eval = self.t_eval() if t_eval is None else t_eval
        robot = self.mujoco_robot() if robot is None else robot
        return simulate_mujoco(robot, self.q0, self.v0, t_eval, dt=dt, torque=self.torque,
                               springs=self.springs, actuator=self.actuator,
                               richardson=richardson)


def _initial_state(robot: str, floating: bool, n: int, seed: int):
    rng = np.random.default_rng(seed)
    qj = rng.uniform(-0.5, 0.5, n)
    vj = rng.uniform(-0.5, 0.5, n)
    if not floating:
        return qj, vj
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    q0 = np.concatenate([[0.0, 0.0, 0.5], quat, qj])
    v0 = np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.5, 0.5, 3), vj])
    return q0, v0


def get_case(name: str) -> ReferenceCase:
    """Return the case ``'<robot>_<variant>'``; see :func:`case_names` for the list.

    Robots: ``rr``, ``double_pendulum``, ``ur5``, ``solo12`` (free-floating). Variants:
    ``free`` (smooth random torque ``Sinusoid.random(n, tau_amp, seed=3)``, no springs),
    ``k1e4`` / ``k1e6`` (the same torque plus springs k = 1e4 / 1e6 N m/rad with rest position
    q_rest = the initial joint positions and light damping), ``pd`` (PD actuator tracking
    ``q_des = q0 + Sinusoid`` with ``v_des`` its exact derivative and a small ``tau_ff``).
    Initial joint positions/velocities are uniform in +-0.5 (seed 1).
    """
    robot, _, variant = name.rpartition('_')
    if robot not in _ROBOT_PARAMS or variant not in ('free', 'k1e4', 'k1e6', 'pd'):
        raise KeyError(f'unknown case {name!r}; known: {case_names()}')
    par = _ROBOT_PARAMS[robot]
    floating = par['floating']
    urdf = rr_manipulator_urdf() if robot == 'rr' else robot_urdf(robot)
    names = actuated_joints(load_pinocchio(urdf, floating))[0]
    n = len(names)
    q0, v0 = _initial_state(robot, floating, n, seed=1)
    qj0 = np.asarray(q0[-n:], float)
    torque = Sinusoid.random(n, amplitude=par['tau_amp'], seed=3)
    springs = actuator = None
    if variant in ('k1e4', 'k1e6'):
        springs = dict(k=1e4 if variant == 'k1e4' else 1e6,
                       d=par['d4'] if variant == 'k1e4' else par['d6'], q_rest=qj0.copy())
    elif variant == 'pd':
        q_des = Sinusoid.random(n, amplitude=par['qd_amp'], omega_range=(1.0, 6.0), seed=5,
                                offset=qj0)
        actuator = dict(kp=par['kp'], kd=par['kd'], q_des=q_des, v_des=q_des.derivative(),
                        tau_ff=Sinusoid.random(n, amplitude=0.1 * par['tau_amp'], seed=7))
        torque = None
    return ReferenceCase(name=name, robot=robot, floating=floating, q0=np.asarray(q0, float),
                         v0=np.asarray(v0, float), torque=torque, springs=springs,
                         actuator=actuator)


def case_names() -> list[str]:
    """Return all case names."""
    return [f'{r}_{v}' for r in _ROBOT_PARAMS for v in ('free', 'k1e4', 'k1e6', 'pd')]


def reference_data_dir():
    """Return the directory of the committed reference data (``<repo>/test/data``)."""
    from pathlib import Path

    return Path(__file__).resolve().parents[2] / 'test' / 'data'


def load_reference_data(name: str, data_dir=None) -> dict:
    """Load ``reference_<name>.npz`` (see ``test/data/reference_README.md``) as a dict.

    Keys: ``t``, ``mj_q``, ``mj_v``, ``mj_a``, ``mj_tau``, ``mj_err`` (MuJoCo RK4 dt = 1e-5,
    Richardson), ``dop_q``, ``dop_v``, ``dop_a`` (SciPy DOP853, rtol = atol = 1e-12) and
    ``meta`` (a dict). Produced by ``scripts/make_reference_data.py``.
    """
    import json
    from pathlib import Path

    path = Path(data_dir or reference_data_dir()) / f'reference_{name}.npz'
    with np.load(path) as f:
        out = {k: f[k] for k in f.files}
    out['meta'] = json.loads(str(out['meta']))
    return out
