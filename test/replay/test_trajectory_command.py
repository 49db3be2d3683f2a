# SPDX-License-Identifier: Apache-2.0
"""JointTrajectory commands as joint_trajectory_controller executes them, against SciPy."""

import numpy as np
import pytest
from scipy.interpolate import BPoly, CubicHermiteSpline

from dynamic_predictor import Predictor, RobotModel
from dynamic_predictor.inputs import CommandSchedule
from dynamic_predictor.trajectory_command import (
    NS_PER_S, CommandHistory, InvalidTrajectory, TrajectoryPoint as Point, trajectory_command)

S = NS_PER_S
JOINTS = ['j0', 'j1', 'j2']
KP, KD = np.array([100.0, 80.0, 60.0]), np.array([5.0, 4.0, 3.0])
Q_NOW = np.array([0.1, -0.2, 0.3])
V_NOW = np.array([0.5, 0.0, -0.4])
RECEIPT = 7 * S
# Knots at 0.5, 1.25, 2 s after receipt (stamp 0): positions, velocities, accelerations.
TFS = [S // 2, 5 * S // 4, 2 * S]
POS = np.array([[0.4, 0.1, 0.0], [0.9, -0.3, 0.2], [1.0, 0.0, 0.5]])
VEL = np.array([[1.0, -0.5, 0.2], [0.3, 0.2, -0.1], [0.0, 0.0, 0.0]])
ACC = np.array([[0.0, 2.0, -1.0], [-3.0, 0.5, 0.0], [0.0, 0.0, 0.0]])
EFF = np.array([[1.0, 2.0, 3.0], [-1.0, 0.0, 4.0], [0.5, 0.5, 0.5]])
# Horner's rule on the pieces' own power basis vs SciPy's Bernstein/Hermite forms: agreement
# to a few ulps of values O(1) over pieces of O(1) s.
RTOL, ATOL = 1e-12, 1e-12


def make(fields=('positions',), stamp=0, receipt=RECEIPT, **kw):
    data = dict(positions=POS, velocities=VEL, accelerations=ACC, effort=EFF)
    points = [Point(t, **{f: data[f][i] for f in fields}) for i, t in enumerate(TFS)]
    kw.setdefault('names', JOINTS)
    names = kw.pop('names')
    return trajectory_command(names, points, stamp, receipt, JOINTS, Q_NOW, V_NOW, KP, KD,
                              **kw)


def knots():
    """Knot times (s since receipt) and values, the current state first."""
    x = np.r_[0.0, np.array(TFS) / S]
    return x, np.vstack([Q_NOW, POS]), np.vstack([V_NOW, VEL]), np.vstack([np.zeros(3), ACC])


def dense():
    return np.linspace(0.0, 2.0, 401)[:-1]          # inside the pieces (the end is held)


def values(cmd, times):
    out = [cmd.command(t) for t in times]
    return np.array([o[0] for o in out]), np.array([o[1] for o in out]), \
        np.array([o[2] for o in out])


def test_knots_are_hit():
    cmd = make(('positions', 'velocities', 'accelerations'))
    assert cmd.knot_ns == (RECEIPT, RECEIPT + TFS[0], RECEIPT + TFS[1], RECEIPT + TFS[2])
    x, q, v, a = knots()
    acc = cmd.command.v_des_pp.derivative()
    for i, t in enumerate(x):
        q_des, v_des, *_ = cmd.command(t)
        np.testing.assert_allclose(q_des, q[i], rtol=RTOL, atol=ATOL)
        np.testing.assert_allclose(v_des, v[i], rtol=RTOL, atol=ATOL)
        if i < len(x) - 1:                          # the held end has no acceleration
            np.testing.assert_allclose(acc(t), a[i], rtol=1e-11, atol=1e-11)
        if i > 0:                                    # left limit: the piece before reaches it
            np.testing.assert_allclose(cmd.command(t - 1e-12)[0], q[i], atol=1e-11)


def test_linear_with_positions_only_matches_np_interp():
    cmd = make(('positions',))
    x, q, _, _ = knots()
    t = dense()
    q_des, v_des, tau = values(cmd, t)
    for j in range(3):
        np.testing.assert_allclose(q_des[:, j], np.interp(t, x, q[:, j]), rtol=RTOL, atol=ATOL)
        slope = np.diff(q[:, j]) / np.diff(x)
        np.testing.assert_allclose(v_des[:, j], slope[np.searchsorted(x, t, 'right') - 1],
                                   rtol=RTOL, atol=ATOL)
    assert cmd.command.tau_ff_pp is None and np.all(tau == 0.0)


def test_cubic_with_velocities_matches_cubic_hermite_spline():
    cmd = make(('positions', 'velocities'))
    x, q, v, _ = knots()
    ref = CubicHermiteSpline(x, q, v)
    t = dense()
    q_des, v_des, _ = values(cmd, t)
    np.testing.assert_allclose(q_des, ref(t), rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(v_des, ref(t, 1), rtol=RTOL, atol=ATOL)


def test_quintic_with_accelerations_matches_bpoly_from_derivatives():
    cmd = make(('positions', 'velocities', 'accelerations'))
    x, q, v, a = knots()
    t = dense()
    q_des, v_des, _ = values(cmd, t)
    for j in range(3):
        ref = BPoly.from_derivatives(x, np.stack([q[:, j], v[:, j], a[:, j]], axis=1))
        np.testing.assert_allclose(q_des[:, j], ref(t), rtol=RTOL, atol=1e-11)
        np.testing.assert_allclose(v_des[:, j], ref(t, 1), rtol=RTOL, atol=1e-11)


def test_degree_follows_the_fields_both_ends_carry():
    # point 1 without velocities: the pieces into and out of it are linear, the others cubic
    points = [Point(TFS[0], POS[0], VEL[0]), Point(TFS[1], POS[1]),
              Point(TFS[2], POS[2], VEL[2])]
    cmd = trajectory_command(JOINTS, points, 0, RECEIPT, JOINTS, Q_NOW, V_NOW, KP, KD)
    x, q, v, _ = knots()
    cubic = CubicHermiteSpline(x[:2], q[:2], v[:2])
    t0, t1, t2 = np.linspace(0, 0.5, 7)[:-1], np.linspace(0.5, 1.25, 7)[:-1], [1.6]
    np.testing.assert_allclose(values(cmd, t0)[0], cubic(t0), rtol=RTOL, atol=ATOL)
    for t, k in ((t1, 1), (t2, 2)):
        lin = q[k] + np.outer(np.asarray(t) - x[k], (q[k + 1] - q[k]) / (x[k + 1] - x[k]))
        np.testing.assert_allclose(values(cmd, t)[0], lin, rtol=RTOL, atol=ATOL)


def test_start_segment_begins_at_the_current_state():
    for fields in (('positions',), ('positions', 'velocities'),
                   ('positions', 'velocities', 'accelerations')):
        q_des, v_des, *_ = make(fields).command(0.0)
        np.testing.assert_array_equal(q_des, Q_NOW)
        if 'velocities' in fields:
            np.testing.assert_array_equal(v_des, V_NOW)
    # a first point due at receipt has no start segment: it applies at once
    cmd = trajectory_command(JOINTS, [Point(0, POS[0])], 0, RECEIPT, JOINTS, Q_NOW, V_NOW,
                             KP, KD)
    assert cmd.knot_ns == (RECEIPT,)
    np.testing.assert_array_equal(cmd.command(0.0)[0], POS[0])


def test_last_point_is_held_at_rest():
    for fields in (('positions',), ('positions', 'velocities', 'accelerations', 'effort')):
        cmd = make(fields)
        for t in (2.0, 2.5, 100.0):
            q_des, v_des, tau, *_ = cmd.command(t)
            np.testing.assert_array_equal(q_des, POS[-1])
            np.testing.assert_array_equal(v_des, 0.0)
            np.testing.assert_array_equal(tau, EFF[-1] if 'effort' in fields else 0.0)
        assert cmd.command.breakpoints(1.9, 50.0).tolist() == [2.0]


def test_effort_is_linear_feed_forward_from_the_current_effort():
    e_now = np.array([-2.0, 0.0, 1.0])
    cmd = make(('positions', 'velocities', 'effort'), current_effort=e_now)
    x = np.r_[0.0, np.array(TFS) / S]
    e = np.vstack([e_now, EFF])
    t = dense()
    tau = values(cmd, t)[2]
    for j in range(3):
        np.testing.assert_allclose(tau[:, j], np.interp(t, x, e[:, j]), rtol=RTOL, atol=ATOL)
    # without current_effort the ramp starts at 0
    tau0 = make(('positions', 'effort')).command(0.25)[2]
    np.testing.assert_allclose(tau0, 0.5 * EFF[0], rtol=RTOL)


def test_one_point_goal_two_seconds_away_is_not_applied_at_once():
    goal = Q_NOW + 0.9
    cmd = trajectory_command(JOINTS, [Point(2 * S, goal)], 0, RECEIPT, JOINTS, Q_NOW,
                             np.zeros(3), KP, KD)
    q_des = cmd.command(1e-3)[0]
    # linear over 2 s: 1 ms moves the set point 0.9 * 1e-3 / 2 = 4.5e-4 rad
    np.testing.assert_allclose(q_des - Q_NOW, 4.5e-4, rtol=1e-9)
    np.testing.assert_allclose(cmd.command(2.0)[0], goal, rtol=RTOL)
    held = trajectory_command(JOINTS, [Point(2 * S, goal)], 0, RECEIPT, JOINTS, Q_NOW,
                              np.zeros(3), KP, KD, mode='hold')
    np.testing.assert_array_equal(held.command(1e-3)[0], goal)


def test_hold_mode_is_the_zero_order_hold_of_the_points():
    stamp = RECEIPT - S // 4                         # a stamp before the receipt
    cmd = make(('positions', 'velocities', 'effort'), stamp=stamp, mode='hold')
    assert cmd.start_ns == stamp and cmd.knot_ns == tuple(stamp + t for t in TFS)
    ref = CommandSchedule(np.array(TFS) / S, POS, VEL, EFF, np.tile(KP, (3, 1)),
                          np.tile(KD, (3, 1)))
    for t in np.r_[-1.0, np.linspace(0.0, 3.0, 61), np.array(TFS) / S]:
        for got, want in zip(cmd.command(t), ref(t)):
            np.testing.assert_array_equal(got, want)
    # positions only: v_des 0 and no feed-forward
    q_des, v_des, tau, *_ = make(('positions',), mode='hold').command(0.8)
    np.testing.assert_array_equal(q_des, POS[0])         # 0.8 s: point 0 (0.5 s) in effect
    assert np.all(v_des == 0.0) and np.all(tau == 0.0)


def test_stamp_zero_is_the_receipt_and_a_later_stamp_delays_the_points_not_the_takeover():
    now = make(('positions', 'velocities'))
    same = make(('positions', 'velocities'), stamp=RECEIPT)
    assert now.start_ns == same.start_ns == RECEIPT
    for t in dense():
        for a, b in zip(now.command(t), same.command(t)):
            np.testing.assert_array_equal(a, b)
    later = make(('positions',), stamp=RECEIPT + S)
    assert later.knot_ns[0] == RECEIPT and later.knot_ns[1] == RECEIPT + S + TFS[0]
    # time axis from the stamp: the receipt is at -1 s, where the current state is commanded
    np.testing.assert_array_equal(later.command(-1.0)[0], Q_NOW)
    np.testing.assert_allclose(later.command(0.5)[0], POS[0], rtol=RTOL)


def test_stamp_in_the_past_joins_the_message_mid_segment():
    # the first point is due before the receipt: no start segment (the controller samples the
    # message's own pieces), the second point still ahead
    cmd = make(('positions',), stamp=RECEIPT - S)
    assert cmd.knot_ns == tuple(RECEIPT - S + t for t in TFS)
    t = 1.0                                          # the receipt, seconds since the stamp
    lam = (t - 0.5) / 0.75
    np.testing.assert_allclose(cmd.command(t)[0], POS[0] + lam * (POS[1] - POS[0]), rtol=RTOL)


def test_integer_nanosecond_reference_is_exact_near_1_8e18():
    stamp = 1_800_000_000_123_456_789
    receipt = stamp + 3_000_001
    cmd = make(('positions', 'velocities'), stamp=stamp, receipt=receipt)
    state = receipt + 1_234_567
    rel = cmd.relative_to(state)
    want = np.array([(k - state) / S for k in cmd.knot_ns])
    # one rounding of a sum of O(1) s values: <= 1 ulp (2.2e-16 s); epoch float seconds
    # would be off by up to 1.2e-7 s
    np.testing.assert_allclose(rel.q_des_pp.breaks, want, rtol=0, atol=5e-16)
    for k, t in zip(cmd.knot_ns[1:], want[1:]):
        np.testing.assert_allclose(rel(t)[0], cmd.command((k - stamp) / S)[0], rtol=0,
                                   atol=1e-14)
    assert cmd.relative_to(stamp) is cmd.command
    with pytest.raises(ValueError, match='integer nanoseconds'):
        cmd.relative_to(1.8e9)


def test_history_new_message_replaces_the_active_one_at_its_receipt():
    a = make(('positions',), receipt=1 * S)
    b = make(('positions',), stamp=5 * S, receipt=2 * S)     # points far ahead, takes over now
    c = make(('positions',), receipt=3 * S)
    history = CommandHistory()
    history.add(a)
    history.add(c)
    history.add(b)                                   # logged late: inserted in receipt order
    assert history.at(S - 1) is None
    assert history.at(S) is a and history.at(2 * S - 1) is a
    assert history.at(2 * S) is b and history.at(3 * S - 1) is b
    assert history.at(100 * S) is c
    c2 = make(('positions', 'velocities'), receipt=3 * S)
    history.add(c2)
    assert history.at(3 * S) is c2                   # same receipt: the one added later
    with pytest.raises(InvalidTrajectory):           # rejected: the active one stays
        history.add(make(('positions',), names=['j0', 'j1', 'nope']))
    assert history.at(100 * S) is c2 and len(history) == 4
    bounded = CommandHistory(maxlen=2)
    for cmd in (a, b, c):
        bounded.add(cmd)
    assert len(bounded) == 2 and bounded.at(S) is None and bounded.at(2 * S) is b
    bounded.clear()
    assert bounded.at(100 * S) is None
    with pytest.raises(TypeError, match='takes effect'):
        history.add(object())


def test_history_forgets_replaced_commands_and_keys_its_items():
    """What a stream of states needs: the replaced commands forgotten, other items keyed."""
    a, b, c = (make(('positions',), receipt=k * S) for k in (1, 2, 3))
    history = CommandHistory()
    for cmd in (a, b, c):
        history.add(cmd)
    history.forget_before(S - 1)                     # before the first: nothing replaced
    assert len(history) == 3
    history.forget_before(2 * S + 1)                 # b in effect: a replaced
    assert len(history) == 2 and history.at(2 * S) is b and history.at(S) is None
    history.keep_between(3 * S, 4 * S)
    assert len(history) == 1 and history.at(100 * S) is c
    # items of another kind, in effect from their own key (a set point from its stamp)
    keyed = CommandHistory(key=lambda item: item[0])
    for item in ((5 * S, 'x'), (2 * S, 'y')):
        keyed.add(item)
    assert keyed.at(3 * S) == (2 * S, 'y') and keyed.at(5 * S) == (5 * S, 'x')
    with pytest.raises(TypeError, match='integer nanoseconds'):
        keyed.add((2.5, 'z'))


def test_partial_goal_rejected_by_default_else_missing_joints_hold():
    points = [Point(S, [1.0, 2.0], [0.0, 0.0])]
    with pytest.raises(InvalidTrajectory, match=r"\['j1'\] are missing"):
        trajectory_command(['j2', 'j0'], points, 0, RECEIPT, JOINTS, Q_NOW, V_NOW, KP, KD)
    cmd = trajectory_command(['j2', 'j0'], points, 0, RECEIPT, JOINTS, Q_NOW, V_NOW, KP, KD,
                             allow_partial_joints_goal=True)
    q_end, v_end, *_ = cmd.command(1.0)
    np.testing.assert_allclose(q_end, [2.0, Q_NOW[1], 1.0], rtol=RTOL)
    np.testing.assert_array_equal(v_end, 0.0)
    # the missing joint goes from its current velocity to rest at its current position
    ref = CubicHermiteSpline([0.0, 1.0], [Q_NOW[1], Q_NOW[1]], [V_NOW[1], 0.0])
    np.testing.assert_allclose(cmd.command(0.3)[0][1], ref(0.3), rtol=RTOL)


def test_nonzero_end_velocity_rejected_unless_allowed():
    points = [Point(S, POS[0], [0.0, 1e-3, 0.0])]
    with pytest.raises(InvalidTrajectory, match='last point moves'):
        trajectory_command(JOINTS, points, 0, RECEIPT, JOINTS, Q_NOW, V_NOW, KP, KD)
    tiny = [Point(S, POS[0], [0.0, 1e-9, 0.0])]     # below float epsilon: accepted
    trajectory_command(JOINTS, tiny, 0, RECEIPT, JOINTS, Q_NOW, V_NOW, KP, KD)
    cmd = trajectory_command(JOINTS, points, 0, RECEIPT, JOINTS, Q_NOW, V_NOW, KP, KD,
                             allow_nonzero_velocity_at_trajectory_end=True)
    np.testing.assert_array_equal(cmd.command(5.0)[1], [0.0, 1e-3, 0.0])


GOOD = Point(S, [0.0, 0.0, 0.0])


@pytest.mark.parametrize('names, points, stamp, receipt, match', [
    ([], [GOOD], 0, RECEIPT, 'no joint names'),
    (['j0', 'j1', 'j1'], [GOOD], 0, RECEIPT, 'duplicate'),
    (['j0', 'j1', 'x'], [GOOD], 0, RECEIPT, r"\['x'\] are not in the model"),
    (JOINTS, [], 0, RECEIPT, 'no points'),
    (JOINTS, [Point(S)], 0, RECEIPT, '0 positions for 3'),
    (JOINTS, [Point(S, [0.0, 0.0])], 0, RECEIPT, '2 positions for 3'),
    (JOINTS, [Point(S, [0.0] * 3, [0.0])], 0, RECEIPT, '1 velocities for 3'),
    (JOINTS, [Point(S, [0.0] * 3, [0.0] * 3, [0.0] * 4)], 0, RECEIPT, '4 accelerations'),
    (JOINTS, [Point(S, [0.0] * 3, [], [], [1.0])], 0, RECEIPT, '1 effort'),
    (JOINTS, [Point(S, [0.0] * 3, [], [0.0] * 3)], 0, RECEIPT, 'accelerations without'),
    (JOINTS, [Point(S, [0.0, np.nan, 0.0])], 0, RECEIPT, 'non-finite positions'),
    (JOINTS, [Point(S, [0.0] * 3, [np.inf, 0, 0])], 0, RECEIPT, 'non-finite velocities'),
    (JOINTS, [Point(S, [0.0] * 3, [], [], [0, 0, np.nan])], 0, RECEIPT, 'non-finite effort'),
    (JOINTS, [Point(S, [0.0] * 3, [0.0] * 3, [0, np.nan, 0])], 0, RECEIPT,
     'non-finite accelerations'),
    (JOINTS, [Point(S, [[0.0] * 3])], 0, RECEIPT, 'flat sequence'),
    (JOINTS, [Point(S, ['a', 'b', 'c'])], 0, RECEIPT, 'not numbers'),
    (JOINTS, [GOOD, GOOD], 0, RECEIPT, 'not strictly increasing at point 1'),
    (JOINTS, [GOOD, Point(S // 2, [0.0] * 3)], 0, RECEIPT, 'not strictly increasing'),
    (JOINTS, [Point(-1, [0.0] * 3)], 0, RECEIPT, 'negative time_from_start'),
    (JOINTS, [Point(0.5, [0.0] * 3)], 0, RECEIPT, 'integer nanoseconds'),
    (JOINTS, [(S, [0.0] * 3)], 0, RECEIPT, 'point 0 is not'),
    (JOINTS, [GOOD], -5, RECEIPT, 'negative header stamp'),
    (JOINTS, [GOOD], 1.5, RECEIPT, 'integer nanoseconds'),
    (JOINTS, [GOOD], RECEIPT - 2 * S, RECEIPT, 'before its receipt'),
])
def test_bad_messages_are_rejected_with_the_reason(names, points, stamp, receipt, match):
    with pytest.raises(InvalidTrajectory, match=match):
        trajectory_command(names, points, stamp, receipt, JOINTS, Q_NOW, V_NOW, KP, KD)


def test_bad_caller_data_is_a_plain_value_error():
    args = (JOINTS, [GOOD], 0, RECEIPT, JOINTS)
    for kwargs, match in ((dict(mode='spline'), 'mode'), (dict(current_effort=[1.0]), 'shape')):
        with pytest.raises(ValueError, match=match):
            trajectory_command(*args, Q_NOW, V_NOW, KP, KD, **kwargs)
    with pytest.raises(ValueError, match=r'kd: shape \(2,\)'):
        trajectory_command(*args, Q_NOW, V_NOW, 10.0, [1.0, 2.0])
    with pytest.raises(ValueError, match='kp: non-finite'):
        trajectory_command(*args, Q_NOW, V_NOW, np.inf, KD)
    for state, match in (((Q_NOW[:2], V_NOW), 'shape'), (([np.nan, 0, 0], V_NOW), 'non-finite'),
                         ((Q_NOW, V_NOW), 'receipt time')):
        with pytest.raises(ValueError, match=match) as err:
            trajectory_command(*args[:3], 0.5 if match == 'receipt time' else RECEIPT,
                               JOINTS, *state, KP, KD)
        assert not isinstance(err.value, InvalidTrajectory)


@pytest.fixture(scope='module')
def ur5():
    return RobotModel.from_config('ur5')


def test_predictor_runs_on_the_command_and_a_far_goal_starts_gently(ur5):
    names = ur5.joint_names
    q0 = np.array([0.0, -1.2, 1.0, -0.5, 0.3, 0.0])
    goal = q0 + 0.9
    kp, kd = 100.0, 5.0
    receipt = 1_800_000_000_000_000_000
    torques = {}
    for mode in ('interpolate', 'hold'):
        cmd = trajectory_command(names, [Point(2 * S, goal)], 0, receipt, names, q0,
                                 np.zeros(6), kp, kd, mode=mode)
        state_ns = receipt + 250_000                 # the state 0.25 ms after the receipt
        spline = cmd.relative_to(state_ns)
        traj = Predictor(ur5).predict(q0, np.zeros(6), 2e-3, command=spline)
        assert traj.success, traj.message
        times = np.linspace(0.0, 1e-3, 11)         # the first ms of the prediction
        q, v = traj.at(times)
        torques[mode] = np.array([spline.torque(t, qi, vi) for t, qi, vi in zip(times, q, v)])
    hold, interp = np.abs(torques['hold']), np.abs(torques['interpolate'])
    # hold: the whole error at once, kp * 0.9 = 90 N m at the state (q = q0, v = 0); the
    # light wrist joints then move enough in 1 ms to take up to a quarter off
    np.testing.assert_allclose(hold[0], kp * 0.9, rtol=1e-12)
    # interpolate: set point 0.25-1.25 ms into a 2 s ramp (kp * <= 5.6e-4 rad = 0.06 N m)
    # plus kd times the ramp rate 0.45 rad/s (2.25 N m): a few N m, under 5 % of the hold
    assert interp.max() < 0.05 * kp * 0.9, interp.max(axis=0)
