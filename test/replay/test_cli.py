# SPDX-License-Identifier: Apache-2.0
"""Smoke tests of the ``dynamic-predictor`` command line, run as subprocesses."""

import json
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
import yaml

from dynamic_predictor.replay.writer import (BagWriter, float64_multi_array_msg, joint_state_msg,
                                              joint_trajectory_msg)

ROOT = Path(__file__).resolve().parents[2]
EXE = Path(sys.executable).parent / 'dynamic-predictor'
CONFIGS = sorted((ROOT / 'config').glob('replay*.yaml'))
BUNDLED = sorted(p for p in (ROOT / 'bags').glob('*') if p.is_dir() or p.suffix == '.mcap')


def run(*args, timeout=300):
    cmd = [str(EXE)] if EXE.exists() else [sys.executable, '-m', 'dynamic_predictor.cli']
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.fixture(scope='module')
def ur5_bag(tmp_path_factory):
    """A small UR5 bag: joint states with effort, JointTrajectory commands (any motion)."""
    from dynamic_predictor.model import RobotModel

    names = RobotModel.from_config('ur5').joint_names
    path = tmp_path_factory.mktemp('bags') / 'ur5'
    with BagWriter(path, {'/joint_states': 'sensor_msgs/msg/JointState',
                          '/dynamic_predictor/command':
                          'trajectory_msgs/msg/JointTrajectory'}) as w:
        for k in range(60):
            t = 10 ** 9 + k * 2_000_000
            s = k * 0.002
            q = 0.2 * np.sin(s + np.arange(6))
            v = 0.2 * np.cos(s + np.arange(6))
            w.write('/joint_states', t, joint_state_msg(w.store, t, names, q, v, np.ones(6)))
            w.write('/dynamic_predictor/command', t,
                    joint_trajectory_msg(w.store, t, names, [(0.0, q, v, (), ())]))
    return path


def test_help():
    r = run('--help')
    assert r.returncode == 0 and 'replay' in r.stdout and 'demo' in r.stdout
    r = run('replay', '--help')
    assert r.returncode == 0
    for opt in ('--config', '--out', '--plot', '--force', '--every', '--horizon',
                '--torque-source', '--joint-states-topic', '--command-topic', '--odom-topic',
                '--quiet'):
        assert opt in r.stdout, opt


def test_replay_out_force_and_plot(ur5_bag, tmp_path):
    out = tmp_path / 'out'
    cfg = ROOT / 'config' / 'replay_dop853.yaml'
    r = run('replay', ur5_bag, '--config', cfg, '--horizon', '0.006', '--out', out)
    assert r.returncode == 0, r.stderr
    assert 'one-step predictions 59' in r.stdout
    d = json.loads((out / 'summary.json').read_text())
    assert d['complete'] and d['counts']['samples'] == 60
    assert d['method']['name'] == 'dop853' and d['config']['horizon'] == 0.006
    assert (out / 'predictions' / 'metadata.yaml').is_file()
    assert d['outputs']['predicted_messages']['/dynamic_predictor/predicted_joint_states'] == 59
    # refused without --force, nothing touched
    stamp = (out / 'summary.json').stat().st_mtime_ns
    r = run('replay', ur5_bag, '--config', cfg, '--out', out)
    assert r.returncode == 1 and 'use --force' in r.stderr
    assert (out / 'summary.json').stat().st_mtime_ns == stamp
    # --force and --plot: PNG figures
    r = run('replay', ur5_bag, '--config', cfg, '--horizon', '0.006', '--every', '5',
            '--torque-source', 'effort', '--out', out, '--force', '--plot', '--quiet')
    assert r.returncode == 0, r.stderr
    assert r.stdout == ''  # --quiet
    d = json.loads((out / 'summary.json').read_text())
    assert d['torque_source'] == 'effort' and d['counts']['predictions_one_step'] == 12
    pngs = sorted((out / 'plots').glob('*.png'))
    assert [p.name for p in pngs] == ['error_vs_horizon.png', 'traces_horizon.png',
                                      'traces_one_step.png']
    for p in pngs:
        assert p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and p.stat().st_size > 5000


def test_replay_errors(ur5_bag, tmp_path):
    cfg = ROOT / 'config' / 'replay_dop853.yaml'
    r = run('replay', ur5_bag, '--config', cfg, '--joint-states-topic', '/js')
    assert r.returncode == 1
    assert '/js' in r.stderr and '/joint_states [sensor_msgs/msg/JointState]' in r.stderr
    r = run('replay', ur5_bag, '--config', cfg, '--robot', 'double_pendulum')
    assert r.returncode == 1 and "missing ['joint1', 'joint2']" in r.stderr
    r = run('replay', tmp_path / 'nothing', '--config', cfg)
    assert r.returncode == 1 and 'no such file' in r.stderr
    r = run('replay', ur5_bag, '--config', cfg, '--method', 'euler')
    assert r.returncode == 1 and 'unknown method' in r.stderr


def test_truncated_bag_exit_code_and_summary(ur5_bag, tmp_path):
    from dynamic_predictor.model import RobotModel

    names = RobotModel.from_config('ur5').joint_names
    bag = tmp_path / 'long'
    with BagWriter(bag, {'/joint_states': 'sensor_msgs/msg/JointState'}) as w:
        for k in range(12_000):  # ~2 chunks of 1 MiB
            t = 10 ** 9 + k * 1_000_000
            w.write('/joint_states', t, joint_state_msg(w.store, t, names, np.zeros(6),
                                                        np.zeros(6)))
    data = next(bag.glob('*.mcap')).read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:int(0.8 * len(data))])
    out = tmp_path / 'out'
    r = run('replay', cut, '--config', ROOT / 'config' / 'replay_dop853.yaml',
            '--torque-source', 'zero', '--every', '1000', '--horizon', '0.002', '--out', out)
    assert r.returncode == 3, r.stderr
    assert 'damaged' in r.stderr
    d = json.loads((out / 'summary.json').read_text())
    assert d['complete'] is False and d['error'] and d['counts']['samples'] > 0
    assert any('damaged' in w for w in d['warnings'])


def _bag_for(config):
    """The bundled bag a config names in its first comment line, else the UR5 bag."""
    text = config.read_text().splitlines()[0]
    for bag in BUNDLED:
        if f'bags/{bag.name}' in text:
            return bag
    return next((b for b in BUNDLED if 'ur5' in b.name), None)


@pytest.mark.parametrize('config', CONFIGS, ids=[c.name for c in CONFIGS])
def test_every_config_runs(config, ur5_bag, tmp_path):
    bag = _bag_for(config) or ur5_bag
    out = tmp_path / 'out'
    r = run('replay', bag, '--config', config, '--max-samples', '200', '--every', '20',
            '--horizon', '0.005', '--out', out, '--quiet')
    assert r.returncode == 0, r.stderr
    d = json.loads((out / 'summary.json').read_text())
    method = yaml.safe_load(config.read_text())['method']['name']
    assert d['method']['name'] == method
    # the predictor that ran is the one the config names (a missing one is an error, exit 1)
    expected = ('dynamic_predictor.predictor.predictor.Predictor(' if method == 'hop'
                else 'ScipyPredictor(')
    assert expected in d['predictor'], d['predictor']
    assert d['complete'] and d['counts']['samples'] == 200
    assert d['counts']['predictions_one_step'] + d['counts']['failed_one_step'] == 10
    assert d['one_step']['position']['count'] == d['counts']['predictions_one_step']


def test_demo_subcommand_passes_arguments():
    r = run('demo', '--help')
    assert r.returncode == 0 and 'usage: dynamic-predictor demo' in r.stdout


def test_progress_bar_only_on_a_tty():
    import io

    from dynamic_predictor.replay.outputs import ProgressBar

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, pipe = Tty(), io.StringIO()
    for stream in (tty, pipe):
        bar = ProgressBar(stream=stream, min_interval=0.0)
        for k in range(11):
            bar(k / 10, 100 * k)
        bar(1.0, 1000)  # a second 100 % is not drawn again
    text = tty.getvalue()
    assert '100.0%' in text and ' 50.0%' in text and text.count('\n') == 1
    assert pipe.getvalue() == ''


# ------------------------------------------------------------------ robot, commands and base
# pose the way real robots record them (MuJoCo recordings with held inputs, replay_cases.py);
# the SciPy DOP853 baseline reproduces them to the reference level (~1e-14 rad, ~1e-11 rad/s
# per step; bounds with >= 10x margin)
POS_REF, VEL_REF = 1e-12, 2e-10


@pytest.fixture
def dop_config(tmp_path):
    """The default configuration with DOP853 at rtol = atol = 1e-12 (the reference level)."""
    cfg = yaml.safe_load((ROOT / 'config' / 'replay.yaml').read_text())
    cfg['method'] = {'name': 'dop853', 'rtol': 1e-12, 'atol': 1e-12}
    path = tmp_path / 'dop853_tight.yaml'
    path.write_text(yaml.safe_dump(cfg))
    return path


def _summary(out):
    return json.loads((out / 'summary.json').read_text())


def test_robot_from_robot_description(tmp_path, dop_config):
    """No --robot, no bundled robot with these joints: the URDF of /robot_description."""
    from replay_cases import ns, TWO_LINK_URDF, two_link_run

    from dynamic_predictor.replay.writer import string_msg

    urdf = tmp_path / 'arm.urdf'
    urdf.write_text(TWO_LINK_URDF)
    t, q, v, tau = two_link_run(urdf)
    names = ['shoulder_hinge', 'elbow_hinge']
    bag = tmp_path / 'arm_bag'
    with BagWriter(bag, {'/robot_description': 'std_msgs/msg/String',
                         '/joint_states': 'sensor_msgs/msg/JointState'}) as w:
        w.write('/robot_description', ns(0.0), string_msg(w.store, TWO_LINK_URDF))
        for k in range(len(t)):
            w.write('/joint_states', ns(t[k]), joint_state_msg(w.store, ns(t[k]), names, q[k],
                                                               v[k], tau[k]))
    out = tmp_path / 'out'
    r = run('replay', bag, '--config', dop_config, '--torque-source', 'effort', '--horizon',
            '0.005', '--horizon-every', '10', '--out', out)
    assert r.returncode == 0, r.stderr
    assert 'two_link_test_arm from /robot_description' in r.stdout
    d = _summary(out)
    assert d['robot'] == 'two_link_test_arm' and d['robot_source']['source'] == 'robot_description'
    assert d['coordinates'] == names and d['counts']['samples'] == len(t)
    assert max(d['one_step']['position']['max_abs']) < POS_REF
    assert max(d['one_step']['velocity']['max_abs']) < VEL_REF
    # without /robot_description: no robot, and the message names the joints and the robots
    plain = tmp_path / 'plain'
    with BagWriter(plain, {'/joint_states': 'sensor_msgs/msg/JointState'}) as w:
        for k in range(5):
            w.write('/joint_states', ns(t[k]), joint_state_msg(w.store, ns(t[k]), names, q[k],
                                                               v[k], tau[k]))
    r = run('replay', plain, '--config', dop_config)
    assert r.returncode == 1
    assert "['shoulder_hinge', 'elbow_hinge']" in r.stderr and 'ur5:' in r.stderr
    assert 'solo12:' in r.stderr and '--robot' in r.stderr


def _effort_command_bag(path, run, names, order):
    """UR5 joint states at 1 kHz; efforts as Float64MultiArray commands of a forward effort
    controller (joint order ``order``) at 500 Hz, which the plant held for 2 ms."""
    from replay_cases import ns

    t, q, v, tau = run
    with BagWriter(path, {'/joint_states': 'sensor_msgs/msg/JointState',
                          '/effort_controller/commands': 'std_msgs/msg/Float64MultiArray'}
                   ) as w:
        idx = [names.index(j) for j in order]
        for k in range(len(t)):
            if k % 2 == 0:
                w.write('/effort_controller/commands', ns(t[k]),
                        float64_multi_array_msg(w.store, tau[k][idx]))
            w.write('/joint_states', ns(t[k]), joint_state_msg(w.store, ns(t[k]), names, q[k],
                                                               v[k]))
    return path


def test_float64_multi_array_effort_commands(tmp_path, dop_config):
    from replay_cases import simulate_held, torque_at

    from dynamic_predictor.model import RobotModel
    from dynamic_predictor.reference import MujocoRobot, robot_urdf

    model = RobotModel.from_config('ur5')
    names = model.joint_names
    robot = MujocoRobot(robot_urdf('ur5'), False, joint_names=names)
    t = np.arange(61) * 1e-3
    held = np.array([torque_at(t[k - k % 2], 6) for k in range(len(t))])  # 500 Hz, held
    q, v = simulate_held(robot, np.full(6, 0.2), np.full(6, -0.1), t, held)
    order = names[::-1]  # the controller's joint order: not the model's
    bag = _effort_command_bag(tmp_path / 'fwd', (t, q, v, held), names, order)
    params = tmp_path / 'controllers.yaml'
    params.write_text(yaml.safe_dump({
        'controller_manager': {'ros__parameters': {
            'update_rate': 500,
            'effort_controller': {'type': 'effort_controllers/JointGroupEffortController'}}},
        'effort_controller': {'ros__parameters': {'joints': order}}}))
    base = ('replay', bag, '--robot', 'ur5', '--config', dop_config, '--command-topic',
            '/effort_controller/commands', '--horizon', '0.004', '--horizon-every', '5')
    results = {}
    for key, extra in (('joints', ('--command-joints', ','.join(order))),
                       ('yaml', ('--controllers', params)),
                       ('model order', ('--command-joints', 'model'))):
        out = tmp_path / key.replace(' ', '_')
        r = run(*base, *extra, '--out', out, '--quiet')
        assert r.returncode == 0, r.stderr
        results[key] = d = _summary(out)
        assert d['counts']['commands'] == 31 and d['counts']['samples'] == 61
    for key in ('joints', 'yaml'):
        d = results[key]
        assert d['inputs']['commands'] == 'joint torques (Float64MultiArray)'
        assert d['inputs']['command_joints'] == order
        assert max(d['one_step']['position']['max_abs']) < POS_REF
        assert max(d['one_step']['velocity']['max_abs']) < VEL_REF
        assert max(d['horizon'][-1]['velocity']['max_abs']) < 4 * VEL_REF  # 4 ms, 2 commands
    assert results['joints']['one_step'] == results['yaml']['one_step']
    # the efforts applied to the wrong joints: far off
    wrong = max(results['model order']['one_step']['velocity']['max_abs'])
    assert wrong > 1e3 * max(results['joints']['one_step']['velocity']['max_abs'])
    # without the joint order: the clear error
    r = run(*base)
    assert r.returncode == 1 and '--command-joints' in r.stderr and '--controllers' in r.stderr


def test_floating_base_from_tf(tmp_path, dop_config):
    """/tf odom -> base_link as the floating base's pose, the twist derived from consecutive
    transforms; the same recording with nav_msgs/Odometry (the exact twist) for comparison."""
    from replay_cases import ns, solo12_run

    from dynamic_predictor.model import RobotModel
    from dynamic_predictor.replay.writer import odometry_msg, tf_message_msg, transform_stamped

    t, q, v, tau = solo12_run(80)
    names = RobotModel.from_config('solo12').joint_names
    bags = {}
    for kind in ('tf', 'odom'):
        path = bags[kind] = tmp_path / kind
        base = {'tf': ('/tf', 'tf2_msgs/msg/TFMessage'), 'odom': ('/odom',
                                                                 'nav_msgs/msg/Odometry')}
        with BagWriter(path, {'/joint_states': 'sensor_msgs/msg/JointState',
                              base[kind][0]: base[kind][1]}) as w:
            for k in range(len(t)):
                stamp = ns(t[k])
                if kind == 'tf':
                    others = transform_stamped(w.store, stamp, 'base_link', 'FL_SHOULDER',
                                               [0.1, 0.1, 0, 0, 0, 0, 1])
                    w.write('/tf', stamp, tf_message_msg(w.store, [
                        others, transform_stamped(w.store, stamp, 'odom', 'base_link',
                                                  q[k, :7])]))
                else:
                    w.write('/odom', stamp, odometry_msg(w.store, stamp, q[k, :7], v[k, :6]))
                w.write('/joint_states', stamp, joint_state_msg(w.store, stamp, names,
                                                                q[k, 7:], v[k, 6:], tau[k]))
    out = {}
    for kind, path in bags.items():
        out[kind] = tmp_path / f'out_{kind}'
        r = run('replay', path, '--config', dop_config, '--torque-source', 'effort',
                '--horizon', '0.001', '--out', out[kind], '--quiet')
        assert r.returncode == 0, r.stderr
    d, ref = _summary(out['tf']), _summary(out['odom'])
    assert d['robot_source']['name'] == 'solo12'  # the bundled robot with these joints
    assert 'base_link' in d['inputs']['base_pose'] and 'SE(3)' in d['inputs']['base_pose']
    assert d['counts']['tf_base_poses'] == len(t)
    # the first and the last pose have no twist (a central difference needs both neighbours)
    assert d['counts']['unsynced_samples'] == 2 and d['counts']['samples'] == len(t) - 2
    assert max(ref['one_step']['position']['max_abs']) < POS_REF
    # with the exact twist the velocities agree to the reference level; with the derived one
    # to its O(h^2) error, which the recorded and the predicted twist both carry: at 1 kHz
    # on this motion at most 4.3e-4 m/s (halving h: / 4, test_replay_inputs.py); measured
    # one-step velocity errors 1.0e-4 (base) and 1.9e-5 (joints), position 4.3e-7 (the
    # start twist's error times the 1 ms step)
    vel = np.array(d['one_step']['velocity']['max_abs'])
    assert vel[:6].max() < 5e-4 and vel[6:].max() < 1e-4
    assert max(d['one_step']['position']['max_abs']) < 1e-3 * 5e-4 * 2
    assert max(ref['one_step']['velocity']['max_abs']) < 5 * VEL_REF


def test_no_usable_sample_exits_1_with_the_reason(tmp_path):
    """Joint states without velocities: nothing to predict from -- said, summary written."""
    from dynamic_predictor.model import RobotModel

    names = RobotModel.from_config('ur5').joint_names
    bag = tmp_path / 'no_velocity'
    with BagWriter(bag, {'/joint_states': 'sensor_msgs/msg/JointState'}) as w:
        for k in range(50):
            t = 10 ** 9 + k * 1_000_000
            w.write('/joint_states', t, joint_state_msg(w.store, t, names, np.zeros(6)))
    out = tmp_path / 'out'
    r = run('replay', bag, '--torque-source', 'zero', '--out', out)
    assert r.returncode == 1
    assert 'no usable joint-state sample' in r.stderr and '50 no velocities' in r.stderr
    assert 'NOT USABLE' in r.stdout and 'robot ur5' in r.stdout  # (the robot: from the names)
    d = _summary(out)
    assert d['usable'] is False and d['counts']['invalid_samples'] == 50
    assert d['reason'] in d['warnings']
