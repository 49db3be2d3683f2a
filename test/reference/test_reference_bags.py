# SPDX-License-Identifier: Apache-2.0
"""The bundled MCAP bags (bags/, made by scripts/make_bags.py) read back and are consistent.

Read with both rosbags and mcap-ros2-support; check rates, joint names, that effort is the PD
actuator torque of the commanded set point at that instant, that the recorded velocities are
the derivatives of the recorded positions, and that /odom's body-frame twist matches its pose.
"""

import importlib.util
import json
import pathlib

import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor.reference import (actuated_joints, load_pinocchio, robot_urdf,
                                         simulate_aba)

ROOT = pathlib.Path(__file__).resolve().parents[2]
BAGS = ROOT / 'bags'
NAMES = ['ur5_stiff_pd', 'solo12_float_pd']


def _read_rosbags(path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    out = {}
    with Reader(path) as reader:
        for conn, stamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append((stamp, ts.deserialize_cdr(raw, conn.msgtype)))
    return out


@pytest.fixture(scope='module', params=NAMES)
def bag(request):
    name = request.param
    meta = json.loads((BAGS / f'{name}.json').read_text())
    return name, meta, _read_rosbags(BAGS / name)


def test_bag_size_and_topics(bag):
    name, meta, msgs = bag
    size = sum(f.stat().st_size for f in (BAGS / name).iterdir())
    assert size <= 5 * 2 ** 20
    expected = {'/joint_states': 2001, '/dynamic_predictor/command': 1001}
    if meta['floating']:
        expected['/odom'] = 2001
    assert {k: len(v) for k, v in msgs.items()} == expected
    assert meta['noise'] is False  # bundled bags are noise-free by default
    names = actuated_joints(load_pinocchio(robot_urdf(meta['robot']), meta['floating']))[0]
    assert list(msgs['/joint_states'][0][1].name) == names
    assert list(msgs['/dynamic_predictor/command'][0][1].joint_names) == names
    stamps = np.array([s for s, _ in msgs['/joint_states']])
    assert np.all(np.diff(stamps) == 1_000_000)  # exactly 1 kHz
    hdr = msgs['/joint_states'][5][1].header.stamp
    assert hdr.sec * 10 ** 9 + hdr.nanosec == stamps[5]


def test_mcap_ros2_reader_agrees_with_rosbags(bag):
    from mcap_ros2.reader import read_ros2_messages

    name, meta, msgs = bag
    (mcap_file,) = (BAGS / name).glob('*.mcap')
    got = {}
    for m in read_ros2_messages(str(mcap_file)):
        got.setdefault(m.channel.topic, []).append((m.log_time_ns, m.ros_msg))
    assert {k: len(v) for k, v in got.items()} == {k: len(v) for k, v in msgs.items()}
    for (s1, a), (s2, b) in zip(got['/joint_states'], msgs['/joint_states']):
        assert s1 == s2
        np.testing.assert_array_equal(a.position, b.position)  # bit-exact decoding
        np.testing.assert_array_equal(a.effort, b.effort)  # bit-exact decoding


def _arrays(msgs):
    js = msgs['/joint_states']
    q = np.array([m.position for _, m in js])
    v = np.array([m.velocity for _, m in js])
    e = np.array([m.effort for _, m in js])
    return q, v, e


def test_effort_is_pd_torque_of_command(bag):
    name, meta, msgs = bag
    q, v, e = _arrays(msgs)
    stamps = np.array([s for s, _ in msgs['/joint_states']])
    cmds = msgs['/dynamic_predictor/command']
    cmd_stamps = np.array([s for s, _ in cmds])
    # every sample: the actuator torque of the command in effect (the last one stamped at or
    # before it; the plant held each command until the next)
    k = np.searchsorted(cmd_stamps, stamps, side='right') - 1
    assert k.min() == 0
    worst = 0.0
    for i, j in enumerate(k):
        p = cmds[j][1].points[0]
        expect = (np.asarray(p.effort) + meta['kp'] * (np.asarray(p.positions) - q[i])
                  + meta['kd'] * (np.asarray(p.velocities) - v[i]))
        worst = max(worst, np.max(np.abs(expect - e[i])))
    # same formula on the same doubles: round-off only (|effort| up to ~50 N m)
    assert worst < 1e-11


def _bag_script():
    spec = importlib.util.spec_from_file_location('make_bags', ROOT / 'scripts' / 'make_bags.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bag_replays_against_dop853(bag):
    """Restart SciPy DOP853 from a recorded state, the recorded commands held; it must
    reproduce the recorded states."""
    name, meta, msgs = bag
    assert meta['command_hold'].startswith('zero-order hold')
    script = _bag_script()
    cfg = {c['name']: c for c in (script.UR5, script.SOLO12)}[name]
    model = load_pinocchio(robot_urdf(cfg['robot']), cfg['floating'])
    model.gravity.linear[:] = cfg['gravity']
    n = len(cfg['q0'])
    q_des, v_des, tau_ff = script.command_signals(cfg, n)
    # commands are the smooth set points sampled at the message stamps
    start = msgs['/joint_states'][0][0]
    commands = []
    for s, cmd in msgs['/dynamic_predictor/command']:
        t = ((s - start) // 1_000_000) / 1000.0  # the script's sample time k / rate
        p = cmd.points[0]
        commands.append((t, np.asarray(p.positions), np.asarray(p.velocities),
                         np.asarray(p.effort)))
    for t, qd, vd, ff in commands[::50]:
        np.testing.assert_allclose(qd, q_des(t), rtol=0, atol=1e-15)  # same doubles
        np.testing.assert_allclose(vd, v_des(t), rtol=0, atol=1e-15)  # same doubles
        np.testing.assert_allclose(ff, tau_ff(t), rtol=0, atol=1e-15)  # same doubles
    q, v, _ = _arrays(msgs)
    i0, i1 = 1000, 1050  # t = 1.0 .. 1.05 s
    if cfg['floating']:
        odom = [m for _, m in msgs['/odom']]
        base_q = np.array([[m.pose.pose.position.x, m.pose.pose.position.y,
                            m.pose.pose.position.z, m.pose.pose.orientation.x,
                            m.pose.pose.orientation.y, m.pose.pose.orientation.z,
                            m.pose.pose.orientation.w] for m in odom])
        base_v = np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y,
                            m.twist.twist.linear.z, m.twist.twist.angular.x,
                            m.twist.twist.angular.y, m.twist.twist.angular.z] for m in odom])
        q = np.hstack([base_q, q])
        v = np.hstack([base_v, v])
    t = np.arange(i0, i1 + 1) * 1e-3
    held = [c for c in commands if t[0] - 1e-12 <= c[0] < t[-1]]
    assert held[0][0] == t[0]
    springs = dict(k=cfg['spring_k'], d=cfg['spring_d'], q_rest=np.asarray(cfg['q0']))
    rq, rv, _, _ = script._held(lambda **kw: simulate_aba(model, **kw), q[i0], v[i0], t, held,
                                springs=springs, kp=cfg['kp'], kd=cfg['kd'])
    dq = np.max(np.abs(rq - q[i0:i1 + 1]))
    dv = np.max(np.abs(rv - v[i0:i1 + 1]))
    print(f'{name}: 50 ms DOP853 restart, max |dq| {dq:.2e}, max |dv| {dv:.2e}')
    # the bag is MuJoCo RK4 at dt = 1e-5 with each command held; over 2 s it agreed with
    # DOP853 (restarted at every command) to 5.8e-13 / 8.8e-10 (ur5) and 8.7e-13 / 1.7e-9
    # (solo12) (bags/*.json); this 50 ms restart from the recorded doubles measured
    # 7.9e-15 / 9.2e-12 (ur5) and 1.7e-13 / 2.4e-10 (solo12): bounds with >= 40x margin
    assert dq < 1e-10, dq
    assert dv < 1e-8, dv


def test_odometry_twist_is_body_frame_and_matches_pose(bag):
    name, meta, msgs = bag
    if not meta['floating']:
        assert '/odom' not in msgs
        return
    odom = msgs['/odom']
    assert odom[0][1].header.frame_id == 'odom' and odom[0][1].child_frame_id == 'base_link'
    p = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
                  for _, m in odom])
    quat = np.array([[m.pose.pose.orientation.x, m.pose.pose.orientation.y,
                      m.pose.pose.orientation.z, m.pose.pose.orientation.w] for _, m in odom])
    lin = np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z]
                    for _, m in odom])
    ang = np.array([[m.twist.twist.angular.x, m.twist.twist.angular.y,
                     m.twist.twist.angular.z] for _, m in odom])
    rot = [pin.Quaternion(np.array(x)).toRotationMatrix() for x in quat]
    h = 1e-3

    def residuals(body_frame):
        # trapezoid rule on p and on the rotation: residuals O(h^3) for the slow motion; the
        # 1 kHz samples do not resolve the stiff spring modes (~1.5e3-2e3 rad/s) that shake
        # the base, which dominate the residuals (small but not O(h^3))
        pdot = np.array([r @ u for r, u in zip(rot, lin)]) if body_frame else lin
        w = ang if body_frame else np.array([r.T @ u for r, u in zip(rot, ang)])
        rp = np.max(np.abs(np.diff(p, axis=0) - h * 0.5 * (pdot[1:] + pdot[:-1])))
        rw = max(np.max(np.abs(pin.log3(rot[i].T @ rot[i + 1]) / h - 0.5 * (w[i] + w[i + 1])))
                 for i in range(len(rot) - 1))
        return rp, rw, pdot

    rp, rw, pdot = residuals(True)
    rp_world, rw_world, _ = residuals(False)
    # twist in the child frame base_link (REP 105): the body-frame reading is consistent with
    # the pose, a world-frame reading is not (base rotated 0.6 rad at start and spinning)
    assert rp < 0.01 * rp_world and rw < 0.1 * rw_world
    # measured: body frame 8.8e-7 m, 8.7e-3 rad/s; world-frame reading 1.6e-2 m, 0.21 rad/s
    assert rp < 5e-6 and rw < 0.03
    # free fall: the vertical world velocity of the base falls by ~g t (legs move the base
    # relative to the COM by a few cm/s; measured -9.818 m/s^2 mean)
    assert abs((pdot[-1, 2] - pdot[0, 2]) / 2.0 + 9.81) < 0.1
