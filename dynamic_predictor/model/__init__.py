# SPDX-License-Identifier: Apache-2.0
"""Robot models and the compiled Taylor-mode dynamics kernel (no ROS imports here)."""

from .kernel import Partials, TaylorKernel, dense_sensitivities, kernel_available
from .robot_model import RobotModel, config_dir, example_robot_data_dir

__all__ = [
    "RobotModel",
    "TaylorKernel",
    "Partials",
    "dense_sensitivities",
    "kernel_available",
    "config_dir",
    "example_robot_data_dir",
]
