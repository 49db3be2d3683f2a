# SPDX-License-Identifier: Apache-2.0
"""The contact bags (bags/solo12_stand_pd, bags/solo12_trot_pd; scripts/make_bags.py) are
consistent with their scenario and readable by the replay harness.

Checked: topics, counts and rates; the commands are exactly the scenario's zero-order-hold
samples; effort is the actuator torque of the command in effect at the sample; the recorded
states match the committed contact references (test/data/contact_reference_<case>.npz); the
replay reader and the replay loop accept the bags with config/replay_solo12_contact.yaml.
The replay's *accuracy* is not tested here: it needs the contact terms of the kernel.
"""

import json
import pathlib

import numpy as np
import pytest

from dynamic_predictor.reference.contact_cases import get_contact_case

ROOT = pathlib.Path(__file__).resolve().parents[2]
BAGS = ROOT / 'bags'
DATA = ROOT / 'test' / 'data'
CONFIG = ROOT / 'config' / 'replay_solo12_contact.yaml'
NAMES = {'solo12_stand_pd': 'solo12_stand', 'solo12_trot_pd': 'solo12_trot'}
START_NS = 1_767_225_600 * 10**9  # scripts/make_bags.py START_NS


def _read(path):
    from dynamic_predictor.replay.reader import BagSource

    src = BagSource(path)
    out = {}
    for topic, _, log_ns, msg in src.messages(['/joint_states', '/dynamic_predictor/command',
                                              '/odom']):
        out.setdefault(topic, []).append((log_ns, msg))
    assert src.complete, src.error
    return out


@pytest.fixture(scope='module', params=sorted(NAMES))
def bag(request):
    name = request.param
    meta = json.loads((BAGS / f'{name}.json').read_text())
    return name, meta, _read(BAGS / name)


def test_bag_topics_and_rates(bag):
    name, meta, msgs = bag
    size = sum(f.stat().st_size for f in (BAGS / name).iterdir())
    assert size <= 5 * 2 ** 20
    case = get_contact_case(NAMES[name])
    n_js = int(round(case.duration * 1000)) + 1
    assert {k: len(v) for k, v in msgs.items()} == {
        '/joint_states': n_js, '/dynamic_predictor/command': n_js - 1, '/odom': n_js}
    stamps = np.array([s for s, _ in msgs['/joint_states']])
    assert stamps[0] == START_NS and np.all(np.diff(stamps) == 1_000_000)
    model = case.robot_model()
    assert list(msgs['/joint_states'][0][1].name) == model.joint_names
    assert meta['robot'] == 'solo12_ground' and meta['noise'] is False


def test_commands_are_the_scenario_samples_and_effort_is_what_was_applied(bag):
    name, _, msgs = bag
    cmd = get_contact_case(NAMES[name]).command
    stamps = np.array([s for s, _ in msgs['/dynamic_predictor/command']])
    np.testing.assert_array_equal(stamps, START_NS + np.rint(cmd.times * 1e9).astype(np.int64))
    pts = [m.points[0] for _, m in msgs['/dynamic_predictor/command']]
    # the scenario regenerated here (to round-off: tau_ff comes from Pinocchio, q_des from sin)
    np.testing.assert_allclose([p.positions for p in pts], cmd.q_des, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose([p.velocities for p in pts], cmd.v_des, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose([p.effort for p in pts], cmd.tau_ff, rtol=1e-12, atol=1e-14)
    js = [m for _, m in msgs['/joint_states']]
    q = np.array([m.position for m in js])
    v = np.array([m.velocity for m in js])
    eff = np.array([m.effort for m in js])
    k = np.minimum(np.arange(len(js)), len(cmd.times) - 1)  # command in effect at sample i
    qd, vd, ff = (np.array(x)[k] for x in ([p.positions for p in pts],
                                            [p.velocities for p in pts],
                                            [p.effort for p in pts]))
    expected = ff + cmd.kp[k] * (qd - q) + cmd.kd[k] * (vd - v)
    np.testing.assert_allclose(eff, expected, rtol=0, atol=1e-13)  # same formula, round-off


def test_bag_states_match_the_committed_references(bag):
    """The bag (MuJoCo, plain dt = 1e-5) vs the committed Richardson reference at 100 Hz.

    The bag's run is the plain dt run inside the reference's Richardson extrapolation, so
    per sample they differ by exactly the stored correction ``mj_err`` (max over q and v):
    bounded by it, with 1e-13 for the quaternion re-normalization and round-off.
    """
    name, _, msgs = bag
    ref = np.load(DATA / f'contact_reference_{NAMES[name]}.npz')
    every = 10  # 1 kHz bag samples vs 100 Hz reference samples
    js = [m for _, m in msgs['/joint_states']][::every]
    odom = [m for _, m in msgs['/odom']][::every]
    q = np.array([m.position for m in js])
    base = np.array([[o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z,
                      o.pose.pose.orientation.x, o.pose.pose.orientation.y,
                      o.pose.pose.orientation.z, o.pose.pose.orientation.w] for o in odom])
    twist = np.array([[o.twist.twist.linear.x, o.twist.twist.linear.y, o.twist.twist.linear.z,
                       o.twist.twist.angular.x, o.twist.twist.angular.y,
                       o.twist.twist.angular.z] for o in odom])
    bound = ref['mj_err'] + 1e-13
    assert np.all(np.max(np.abs(q - ref['mj_q'][:, 7:]), axis=1) <= bound)
    assert np.all(np.max(np.abs(base - ref['mj_q'][:, :7]), axis=1) <= bound)
    assert np.all(np.max(np.abs(twist - ref['mj_v'][:, :6]), axis=1) <= bound)


def test_replay_harness_reads_the_contact_bags():
    """The replay loop runs over the bag with the contact replay config (first 30 samples).

    A SciPy predictor stands in for HOP (whose kernel lacks contact terms before the
    contact-kernel merge); only the reading is tested, not the prediction errors.
    """
    from dynamic_predictor.replay import replay
    from dynamic_predictor.replay.config import load_config, load_robot

    cfg = load_config(CONFIG, max_samples=30)
    model = load_robot(cfg)
    assert model.contact is not None and model.name == 'solo12_ground'
    meta = json.loads((BAGS / 'solo12_trot_pd.json').read_text())
    assert meta['contact']['points'] == [[p.frame, list(p.offset)]
                                         for p in model.contact.points]
    assert meta['kp'] == model.kp[6:].tolist() and meta['kd'] == model.kd[6:].tolist()
    result = replay(BAGS / 'solo12_trot_pd', cfg.replace(method={'name': 'dop853'}))
    assert result.complete, result.error
    counts = result.counts
    assert counts['samples'] == counts['commands'] == counts['odometry'] == 30
    assert counts['invalid_commands'] == counts['unsynced_samples'] == 0
