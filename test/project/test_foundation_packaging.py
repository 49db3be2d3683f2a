# SPDX-License-Identifier: Apache-2.0
"""The ROS packaging is real: manifests parse; colcon builds both packages and runs the node."""

import os
import pathlib
import re
import signal
import subprocess
import sysconfig
import time

from catkin_pkg.package import parse_package
import pytest

from conftest import ROOT

VENV = pathlib.Path(os.environ.get('VIRTUAL_ENV') or pathlib.Path(os.sys.executable).parents[1])
# Python modules that are not ROS packages -> their rosdep keys
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
               'matplotlib': 'python3-matplotlib', 'pinocchio': 'pinocchio'}
# PyPI-only modules of the replay, the fleet replay and the references (no rosdep key;
# package.xml says so)
PIP_ONLY = {'rosbags', 'mcap', 'mcap_ros2', 'lz4', 'zstandard', 'mujoco', 'distributed'}
LAUNCH_FILE = ROOT / 'launch' / 'dynamic_predictor.launch.py'


def _imported_top_modules(paths):
    """Top-level names of the absolute imports in the Python files ``paths``."""
    import ast
    names = set()
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(a.name.split('.')[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split('.')[0])
    return names


def test_manifests_declare_dependencies_and_versions_agree():
    pkg = parse_package(ROOT / 'package.xml')
    assert pkg.package_format == 3
    assert pkg.name == 'dynamic_predictor'
    assert pkg.get_build_type() == 'ament_python'
    declared = {d.name for d in pkg.exec_depends + pkg.build_depends + pkg.build_export_depends}
    # every ROS package the code and the launch file import (a package of the ament index
    # here, or the launch packages a full install has), every rosdep key of the other
    # imports, the bundled robots' URDFs and the kernel's build tools
    ament = {p.name for p in (VENV / 'share' / 'ament_index' / 'resource_index' /
                              'packages').iterdir()}
    imported = _imported_top_modules(list((ROOT / 'dynamic_predictor').rglob('*.py'))
                                     + [LAUNCH_FILE])
    ros = {m for m in imported if m in ament or m in ('launch', 'launch_ros')}
    ros.discard('dynamic_predictor')
    needed = ros | {ROSDEP_KEYS[m] for m in imported if m in ROSDEP_KEYS}
    needed |= {'rcl_interfaces', 'lifecycle_msgs', 'example-robot-data', 'pybind11-dev',
               'cmake'}
    assert needed <= declared, sorted(needed - declared)
    assert {'rclpy', 'sensor_msgs', 'nav_msgs', 'dynamic_predictor_interfaces'} <= ros
    unknown = imported - ament - set(ROSDEP_KEYS) - PIP_ONLY - {'launch', 'launch_ros'}
    import sys
    unknown = {m for m in unknown if m not in sys.stdlib_module_names}
    assert unknown <= {'dynamic_predictor'}, sorted(unknown)
    setup_version = re.search(r"version='([^']+)'", (ROOT / 'setup.py').read_text()).group(1)
    assert pkg.version == setup_version
    ifaces = parse_package(ROOT / 'dynamic_predictor_interfaces' / 'package.xml')
    assert ifaces.get_build_type() == 'ament_cmake'
    assert 'rosidl_interface_packages' in {g.name for g in ifaces.member_of_groups}


def _clone_head(dest):
    """Clone the repository at its committed HEAD into ``dest`` (no untracked files)."""
    head = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=ROOT, capture_output=True,
                          text=True, check=True).stdout.strip()
    subprocess.run(['git', 'clone', '--quiet', '--no-checkout', str(ROOT), str(dest)],
                   check=True, capture_output=True)
    subprocess.run(['git', 'checkout', '--quiet', head], cwd=dest, check=True,
                   capture_output=True)
    return head


def test_launch_file_starts_the_node_with_a_parameters_file():
    """The launch file (parsed: no launch package here) names what the package installs.

    It declares a ``params_file`` argument defaulting to the installed config and hands it to
    the node; its executables are console scripts of setup.py.
    """
    import ast
    tree = ast.parse(LAUNCH_FILE.read_text())
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)]

    def name(call):
        f = call.func
        return f.id if isinstance(f, ast.Name) else getattr(f, 'attr', '')

    def kwargs(call):
        return {k.arg: k.value for k in call.keywords}
    arguments = {c.args[0].value: kwargs(c) for c in calls
                 if name(c) == 'DeclareLaunchArgument'}
    assert {'params_file', 'namespace', 'use_sim_time', 'managed'} <= set(arguments)
    default = ast.unparse(arguments['params_file']['default_value'])
    assert default == 'default_params'
    assert "'config', 'dynamic_predictor.yaml'" in ast.unparse(tree)
    nodes = [kwargs(c) for c in calls if name(c) in ('Node', 'LifecycleNode')]
    assert len(nodes) == 2
    scripts = re.findall(r"'([\w-]+) = dynamic_predictor\.ros\.node:", (ROOT / 'setup.py')
                         .read_text())
    for node in nodes:
        assert node['package'].value == 'dynamic_predictor'
        assert node['executable'].value in scripts, (node['executable'].value, scripts)
        assert ast.unparse(node['parameters']) == 'parameters'
    assign = next(n for n in ast.walk(tree) if isinstance(n, ast.Assign)
                  and getattr(n.targets[0], 'id', '') == 'parameters')
    assert ast.unparse(assign.value) == "[params_file, {'use_sim_time': use_sim_time}]"
    assert "LaunchConfiguration('params_file')" in ast.unparse(tree)
    # the plain node unless managed:=true, the lifecycle variant if it is
    conditions = sorted(ast.unparse(n['condition']) for n in nodes)
    assert conditions == ['IfCondition(managed)', 'UnlessCondition(managed)'], conditions
    # the setup.py data files install it where `ros2 launch dynamic_predictor` looks
    assert "('share/' + package_name + '/launch', glob('launch/*.launch.py'))" in (
        ROOT / 'setup.py').read_text()


def test_bundled_robots_are_found_through_the_ament_prefix(tmp_path, monkeypatch):
    """example-robot-data under an ament prefix (ros-jazzy-example-robot-data's layout).

    The bundled robots are looked up under the ament and CMake prefixes, not only in pip's
    site-packages: a full ROS install with the ROS package
    (``<prefix>/share/example-robot-data/robots``) loads ``ur5``. Here pip's copy is hidden
    and the robots sit under an ament prefix (a lookup in site-packages alone fails), then
    under a CMake prefix; with neither, the lookup raises FileNotFoundError.
    """
    from dynamic_predictor.model import robot_model
    from dynamic_predictor.model import RobotModel
    real = robot_model.example_robot_data_dir()
    prefix = tmp_path / 'opt' / 'ros' / 'jazzy'
    robots = prefix / 'share' / 'example-robot-data' / 'robots'
    robots.mkdir(parents=True)
    (robots / 'ur_description').symlink_to(real / 'ur_description')
    monkeypatch.delenv('EXAMPLE_ROBOT_DATA_DIR', raising=False)
    monkeypatch.setattr(robot_model, '_site_packages_candidates', lambda: [])
    monkeypatch.setenv('CMAKE_PREFIX_PATH', '')
    monkeypatch.setenv('AMENT_PREFIX_PATH', os.pathsep.join([str(tmp_path / 'ws'),
                                                             str(prefix)]))
    assert robot_model.example_robot_data_dir() == robots
    model = RobotModel.from_config('ur5')
    assert model.nv == 6
    monkeypatch.setenv('AMENT_PREFIX_PATH', '')
    monkeypatch.setenv('CMAKE_PREFIX_PATH', str(prefix))
    assert robot_model.example_robot_data_dir() == robots
    monkeypatch.setenv('CMAKE_PREFIX_PATH', '')
    with pytest.raises(FileNotFoundError, match='example-robot-data'):
        robot_model.example_robot_data_dir()


@pytest.mark.slow
def test_colcon_build_of_a_fresh_clone_runs_the_installed_node(tmp_path, ros_context,
                                                                ros_domain_id):
    """colcon build from a fresh clone (no prebuilt kernel), then ~/predict of the installed node.

    The README's colcon build compiles the C++ kernel (without it the installed node exits with
    "_kernel is not built"). A build from the working tree would hide a missing compile step (a
    git-ignored ``.so`` is copied into the install space), so here the clone holds no ``.so``: the
    build must compile ``kernel/*.cpp`` for the interpreter colcon runs, and the installed node,
    started outside the source tree, answers a prediction request. (The clone is of the committed
    HEAD: uncommitted changes are not part of this test.)
    """
    import rclpy
    from dynamic_predictor_interfaces.srv import Predict
    from sensor_msgs.msg import JointState
    src = tmp_path / 'ws' / 'src' / 'dynamic_predictor'
    _clone_head(src)
    assert not list(src.rglob('*.so')), 'the clone holds a built module'
    ws = tmp_path / 'ws'
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV),
               PATH=f"{VENV / 'bin'}{os.pathsep}{os.environ['PATH']}")
    build = subprocess.run(
        ['colcon', 'build', '--base-paths', 'src/dynamic_predictor',
         'src/dynamic_predictor/dynamic_predictor_interfaces'],
        cwd=ws, env=env, capture_output=True, text=True, timeout=900)
    assert build.returncode == 0, build.stdout[-4000:] + build.stderr[-4000:]
    assert 'Summary: 2 packages finished' in build.stdout
    install = ws / 'install'
    share = install / 'dynamic_predictor' / 'share' / 'dynamic_predictor'
    for path in ('package.xml', 'config/dynamic_predictor.yaml',
                 'launch/dynamic_predictor.launch.py'):
        assert (share / path).exists(), path
    suffix = sysconfig.get_config_var('EXT_SUFFIX')
    kernels = list(install.rglob('_kernel*.so'))
    assert [k.name for k in kernels] == ['_kernel' + suffix], kernels
    node_script = install / 'dynamic_predictor' / 'lib' / 'dynamic_predictor' / \
        'dynamic_predictor_node'
    assert node_script.exists()

    # In the sourced install space the package comes from the install space, not the source
    # tree (run outside it: `python -c` puts the working directory first on sys.path).
    sourced = f'set +u; source {install / "setup.bash"}; '
    which = subprocess.run(
        ['bash', '-c', sourced + 'python -c "import dynamic_predictor.model._kernel as k, '
         'dynamic_predictor_interfaces; print(k.__file__)"'],
        env=env, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert which.returncode == 0, which.stderr[-3000:]
    assert str(install) in which.stdout, which.stdout

    node = subprocess.Popen(
        ['bash', '-c', sourced + f'exec {node_script} --ros-args --params-file '
         f'{share / "config" / "dynamic_predictor.yaml"}'],
        env=dict(env, ROS_DOMAIN_ID=str(ros_domain_id)), cwd=tmp_path,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    peer = rclpy.create_node('packaging_client', context=ros_context)
    executor = rclpy.executors.SingleThreadedExecutor(context=ros_context)
    executor.add_node(peer)
    lines = []
    try:
        deadline = time.monotonic() + 60.0   # start-up: imports + model load, seconds here
        while time.monotonic() < deadline:
            line = node.stdout.readline()
            if not line:
                break
            lines.append(line)
            if 'listening on' in line:
                break
        assert any('listening on' in x for x in lines), ''.join(lines)
        client = peer.create_client(Predict, '/dynamic_predictor/predict')
        assert client.wait_for_service(timeout_sec=20.0), 'service not discovered'
        names = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
                 'wrist_2_joint', 'wrist_3_joint']
        request = Predict.Request(horizon=0.05, step=0.01)
        request.initial_state = JointState(name=names, position=[0.2, -1.2, 1.0, -0.4, 0.3, 0.1],
                                           velocity=[0.0] * 6)
        future = client.call_async(request)
        deadline = time.monotonic() + 30.0
        while not future.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert future.done(), 'no answer from the installed node'
        response = future.result()
        assert response.success, response.message
        assert len(response.trajectory.points) == 5
        # gravity pulls the arm: the predicted positions move (a real prediction)
        assert response.trajectory.points[-1].positions[1] != -1.2
        # with the engine's error estimate of every point (the installed interface package)
        estimate = response.error_estimate.position_error
        assert len(estimate) == 5 and 0.0 < max(estimate) < 1e-3, list(estimate)
        node.send_signal(signal.SIGINT)
        node.wait(timeout=30)
    finally:
        executor.shutdown()
        peer.destroy_node()
        if node.poll() is None:
            node.kill()
            node.wait()
    assert node.returncode == 0, ''.join(lines) + node.stdout.read()
