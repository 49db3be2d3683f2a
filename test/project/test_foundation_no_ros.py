# SPDX-License-Identifier: Apache-2.0
"""The numerical layers import no ROS: checked in a subprocess where ROS cannot be imported."""

import subprocess
import textwrap

from conftest import child_env, PYTHON, ROOT

# Every module of these packages (and these modules) is imported with ROS blocked; the
# trajectory-command semantics and the inputs are shared by the node and the replay.
NUMERICAL_PACKAGES = ['dynamic_predictor.core', 'dynamic_predictor.model',
                      'dynamic_predictor.predictor', 'dynamic_predictor.msgs',
                      'dynamic_predictor.online', 'dynamic_predictor.reference',
                      'dynamic_predictor.inputs', 'dynamic_predictor.trajectory_command']
BLOCKED = ['rclpy', 'rcl_interfaces', 'rosidl_runtime_py', 'builtin_interfaces', 'std_msgs',
           'sensor_msgs', 'trajectory_msgs', 'nav_msgs', 'diagnostic_msgs', 'geometry_msgs',
           'dynamic_predictor_interfaces', 'rosbags', 'mcap_ros2']

SCRIPT = textwrap.dedent('''
    import importlib, importlib.abc, pkgutil, sys
    BLOCKED = set({blocked!r})

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split('.')[0] in BLOCKED:
                raise ImportError('blocked ROS module: ' + name)
            return None

    sys.meta_path.insert(0, Block())
    # The blocker works: the ROS layer cannot be imported here.
    try:
        import dynamic_predictor.ros.node  # noqa
    except ImportError as err:
        assert 'blocked ROS module' in str(err), err
    else:
        raise SystemExit('ROS layer imported although rclpy is blocked')
    import dynamic_predictor
    imported = []
    for pkg_name in {packages!r}:
        pkg = importlib.import_module(pkg_name)
        imported.append(pkg_name)
        for info in pkgutil.walk_packages(getattr(pkg, '__path__', []), pkg_name + '.'):
            importlib.import_module(info.name)
            imported.append(info.name)
    leaked = sorted(m for m in sys.modules if m.split('.')[0] in BLOCKED)
    assert not leaked, leaked
    print('\\n'.join(imported))
''')


def test_numerical_layers_import_without_ros():
    script = SCRIPT.format(blocked=BLOCKED, packages=NUMERICAL_PACKAGES)
    out = subprocess.run([PYTHON, '-c', script], cwd=ROOT, env=child_env(),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    imported = out.stdout.split()
    for pkg in NUMERICAL_PACKAGES:
        assert pkg in imported
