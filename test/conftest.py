# SPDX-License-Identifier: Apache-2.0
"""Shared fixtures: ROS isolation (own domain id per test, localhost-only discovery)."""

import itertools
import os
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
# Domain ids 1..100 are valid for Fast DDS' default port mapping; start from the CI-given id so
# that two concurrent suites (different ROS_DOMAIN_ID) do not collide.
_BASE_DOMAIN = int(os.environ.get('ROS_DOMAIN_ID', '0'))
_domains = itertools.count()

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


@pytest.fixture
def ros_domain_id():
    """Return a ROS domain id no other test of this run uses."""
    return 1 + (_BASE_DOMAIN + next(_domains) + os.getpid()) % 100


@pytest.fixture
def ros_context(ros_domain_id):
    """Return an initialised rclpy context on the test's own domain; shut down afterwards."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    yield context
    context.try_shutdown()


def child_env(ros_domain_id=None, **extra):
    """Return an environment for a child Python of this venv on the given ROS domain."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if ros_domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(ros_domain_id)
    env['PYTHONPATH'] = str(ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    env.update(extra)
    return env


PYTHON = sys.executable
