# SPDX-License-Identifier: Apache-2.0
"""Smoke tests of the ``dynamic-predictor`` command line, run as subprocesses."""

import json
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
import yaml

from dynamic_predictor.replay.bagio import BagWriter, joint_state_msg, joint_trajectory_msg

ROOT = Path(__file__).resolve().parents[1]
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
    assert d['method']['name'] == yaml.safe_load(config.read_text())['method']['name']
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
