# SPDX-License-Identifier: Apache-2.0
"""Recordings for the replay tests: MuJoCo runs with held inputs, so the truth is known.

Every run integrates each sample interval ``[t_k, t_k+1)`` with the input of sample ``k``
held (the replay's zero-order hold), by MuJoCo RK4 with Richardson extrapolation
(``SIM_DT`` and ``2 SIM_DT``) from the state the previous interval ended in. The SciPy
DOP853 baseline then reproduces a one-step prediction to the reference's accuracy
(test_replay_correctness.py: ~1e-14 rad, ~1e-11 rad/s for a 1-2 ms step), so errors above
that level are the replay's doing.
"""

import functools

import numpy as np

from dynamic_predictor.model import RobotModel
from dynamic_predictor.reference import MujocoRobot, robot_urdf, simulate_mujoco

SIM_DT = 2.5e-5       # s, MuJoCo RK4 step (Richardson with 2 SIM_DT: sample times are
GRID = 2 * SIM_DT     # multiples of GRID)
T0_NS = 1_767_225_600 * 10 ** 9  # 2026-01-01: float seconds would resolve only ~0.2 us
# A two-link arm no bundled robot config describes (its joints are named like none of them):
# the robot of the /robot_description tests.
TWO_LINK_URDF = '''<?xml version="1.0"?>
<robot name="two_link_test_arm">
  <link name="base_plate"/>
  <link name="upper">
    <inertial><origin xyz="0.15 0 0"/><mass value="1.2"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.011" iyz="0" izz="0.011"/></inertial>
  </link>
  <link name="lower">
    <inertial><origin xyz="0.12 0 0"/><mass value="0.7"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.004"/></inertial>
  </link>
  <joint name="shoulder_hinge" type="revolute">
    <parent link="base_plate"/><child link="upper"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 1 0"/><limit effort="50" lower="-3" upper="3" velocity="10"/>
  </joint>
  <joint name="elbow_hinge" type="revolute">
    <parent link="upper"/><child link="lower"/><origin xyz="0.3 0 0"/>
    <axis xyz="0 1 0"/><limit effort="50" lower="-3" upper="3" velocity="10"/>
  </joint>
</robot>
'''


def torque_at(t, n, scale=2.0):
    """Smooth joint torques (N m), the inputs sampled and held."""
    ph = np.arange(n)
    return scale * np.sin(5.0 * t + ph) + 0.5 * scale * np.cos(13.0 * t + 2 * ph)


def sample_times(n, dt=1e-3, jitter=0.0, seed=0):
    """``n`` sample times from 0, intervals ``dt`` (+- ``jitter`` relative, uniform), on the
    simulation grid."""
    rng = np.random.default_rng(seed)
    steps = dt * (1.0 + jitter * rng.uniform(-1.0, 1.0, n - 1))
    steps = np.maximum(np.round(steps / GRID), 1) * GRID
    return np.concatenate([[0.0], np.cumsum(steps)])


def simulate_held(robot, q0, v0, times, torques):
    """Run ``robot`` (MujocoRobot) over ``times`` with ``torques[k]`` held on each interval.

    Returns ``(q, v)`` at the sample times (Pinocchio conventions).
    """
    n = len(times)
    q = np.empty((n, len(q0)))
    v = np.empty((n, len(v0)))
    q[0], v[0] = q0, v0
    for k in range(n - 1):
        r = simulate_mujoco(robot, q[k], v[k], [times[k], times[k + 1]], dt=SIM_DT,
                            richardson=True, torque=torques[k])
        assert r.success, r.message
        q[k + 1], v[k + 1] = r.q[-1], r.v[-1]
    return q, v


@functools.lru_cache(maxsize=None)
def ur5_run(n=200, jitter=0.0, seed=0):
    """UR5 (fixed base, gravity) under smooth torques held per sample: ``(t, q, v, tau)``."""
    model = RobotModel.from_config('ur5')
    robot = MujocoRobot(robot_urdf('ur5'), False, joint_names=model.joint_names)
    t = sample_times(n, jitter=jitter, seed=seed)
    rng = np.random.default_rng(seed + 1)
    tau = np.array([torque_at(x, 6) for x in t])
    q, v = simulate_held(robot, rng.uniform(-0.5, 0.5, 6), rng.uniform(-0.5, 0.5, 6), t, tau)
    return t, q, v, tau


@functools.lru_cache(maxsize=None)
def two_link_run(path, n=120):
    """The two-link arm of :data:`TWO_LINK_URDF` (written to ``path``) under held torques."""
    model = RobotModel.from_urdf(TWO_LINK_URDF)
    robot = MujocoRobot(path, False, joint_names=model.joint_names)
    t = sample_times(n)
    tau = np.array([torque_at(x, 2, scale=1.0) for x in t])
    q, v = simulate_held(robot, np.array([0.3, -0.6]), np.array([0.5, -0.2]), t, tau)
    return t, q, v, tau


@functools.lru_cache(maxsize=None)
def solo12_run(n=80):
    """Free-floating Solo-12 (no contact) under torques held per sample: ``(t, q, v, tau)``."""
    model = RobotModel.from_config('solo12')
    robot = MujocoRobot(robot_urdf('solo12'), True, joint_names=model.joint_names)
    t = sample_times(n)
    rng = np.random.default_rng(5)
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    q0 = np.concatenate([[0.1, -0.2, 0.5], quat, rng.uniform(-0.5, 0.5, 12)])
    v0 = np.concatenate([rng.uniform(-0.3, 0.3, 6), rng.uniform(-1, 1, 12)])
    tau = np.array([torque_at(x, 12, scale=0.2) for x in t])
    q, v = simulate_held(robot, q0, v0, t, tau)
    return t, q, v, tau


def ns(t):
    """Absolute stamp (int ns) of a run time."""
    return T0_NS + int(round(t * 1e9))
