# SPDX-License-Identifier: Apache-2.0
"""The ROS packaging is real: manifests parse; colcon builds both packages and runs the node."""

import os
import pathlib
import re
import signal
import subprocess
import time

from catkin_pkg.package import parse_package
import pytest

from conftest import ROOT

VENV = pathlib.Path(os.environ.get('VIRTUAL_ENV') or pathlib.Path(os.sys.executable).parents[1])
NODE_DEPENDS = {'rclpy', 'sensor_msgs', 'std_msgs', 'trajectory_msgs', 'nav_msgs',
                'diagnostic_msgs', 'dynamic_predictor_interfaces', 'pinocchio'}


def test_manifests_declare_dependencies_and_versions_agree():
    pkg = parse_package(ROOT / 'package.xml')
    assert pkg.package_format == 3
    assert pkg.name == 'dynamic_predictor'
    assert pkg.get_build_type() == 'ament_python'
    declared = {d.name for d in pkg.exec_depends + pkg.build_depends + pkg.build_export_depends}
    assert NODE_DEPENDS <= declared, NODE_DEPENDS - declared
    setup_version = re.search(r"version='([^']+)'", (ROOT / 'setup.py').read_text()).group(1)
    assert pkg.version == setup_version
    ifaces = parse_package(ROOT / 'dynamic_predictor_interfaces' / 'package.xml')
    assert ifaces.get_build_type() == 'ament_cmake'
    assert 'rosidl_interface_packages' in {g.name for g in ifaces.member_of_groups}


@pytest.mark.slow
def test_colcon_build_and_run_node_from_install_space(tmp_path, ros_domain_id):
    ws = tmp_path / 'ws'
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV),
               PATH=f"{VENV / 'bin'}{os.pathsep}{os.environ['PATH']}")
    build = subprocess.run(
        ['colcon', '--log-base', str(ws / 'log'), 'build',
         '--build-base', str(ws / 'build'), '--install-base', str(ws / 'install'),
         '--base-paths', str(ROOT), str(ROOT / 'dynamic_predictor_interfaces')],
        cwd=ws.parent, env=env, capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout[-4000:] + build.stderr[-4000:]
    assert 'Summary: 2 packages finished' in build.stdout
    install = ws / 'install'
    node_script = install / 'dynamic_predictor' / 'lib' / 'dynamic_predictor' / \
        'dynamic_predictor_node'
    assert node_script.exists()
    assert (install / 'dynamic_predictor' / 'share' / 'dynamic_predictor' / 'package.xml').exists()
    assert (install / 'dynamic_predictor' / 'share' / 'dynamic_predictor' / 'config'
            / 'dynamic_predictor.yaml').exists()

    # In the sourced install space the package comes from the install space, not the source tree
    # (run outside the source tree: `python -c` puts the working directory first on sys.path).
    sourced = f'set +u; source {install / "setup.bash"}; '
    which = subprocess.run(
        ['bash', '-c', sourced + 'python -c "import dynamic_predictor, '
         'dynamic_predictor_interfaces; print(dynamic_predictor.__file__)"'],
        env=env, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert which.returncode == 0, which.stderr[-3000:]
    assert str(install) in which.stdout, which.stdout

    params = install / 'dynamic_predictor' / 'share' / 'dynamic_predictor' / 'config' / \
        'dynamic_predictor.yaml'
    node = subprocess.Popen(
        ['bash', '-c', sourced + f'exec {node_script} --ros-args --params-file {params}'],
        env=dict(env, ROS_DOMAIN_ID=str(ros_domain_id)), cwd=tmp_path,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        deadline = time.monotonic() + 60.0   # start-up: imports + model load, a few seconds here
        while time.monotonic() < deadline:
            line = node.stdout.readline()
            if not line:
                break
            lines.append(line)
            if 'listening on' in line:
                break
        assert any('listening on' in x for x in lines), ''.join(lines)
        node.send_signal(signal.SIGINT)
        node.wait(timeout=30)
    finally:
        if node.poll() is None:
            node.kill()
    assert node.returncode == 0, ''.join(lines) + node.stdout.read()
