# SPDX-License-Identifier: Apache-2.0
"""Independent reference simulators (SciPy on Pinocchio ABA, and MuJoCo) for verification.

* :func:`simulate_aba` -- ``scipy.integrate.solve_ivp`` (DOP853/Radau) on ``pinocchio.aba``.
* :class:`MujocoRobot`, :func:`simulate_mujoco` -- MuJoCo RK4 on the same stripped URDF.
* :class:`JointForceLaw` -- the joint force law (springs, dampers, PD actuators, torques)
  both apply; see :mod:`dynamic_predictor.reference.forces` for its exact definition.

Nothing here imports ROS.
"""

from .aba import AbaDynamics, SimResult, simulate_aba
from .forces import JointForceLaw, Sinusoid, per_joint
from .mujoco_sim import MujocoRobot, simulate_mujoco
from .cases import ReferenceCase, case_names, get_case, load_reference_data
from .urdf_tools import (ROBOTS, actuated_joints, chain_urdf, is_floating, load_pinocchio,
                         robot_urdf, robots_dir, rr_manipulator_urdf, strip_urdf)

__all__ = [
    'AbaDynamics', 'JointForceLaw', 'MujocoRobot', 'ROBOTS', 'ReferenceCase', 'SimResult',
    'Sinusoid', 'case_names', 'get_case', 'load_reference_data',
    'actuated_joints', 'chain_urdf', 'is_floating', 'load_pinocchio', 'per_joint', 'robot_urdf',
    'robots_dir', 'rr_manipulator_urdf', 'simulate_aba', 'simulate_mujoco', 'strip_urdf',
]
