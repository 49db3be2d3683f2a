# SPDX-License-Identifier: Apache-2.0
"""ROS 2 layer of dynamic_predictor: thin nodes over the numerical core (imports rclpy)."""
