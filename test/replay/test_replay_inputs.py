# SPDX-License-Identifier: Apache-2.0
"""Replay inputs and results: the /tf twist, the first-order hold, ros2_control parameters,
the robot chosen from the bag, and the calibration and merging of the statistics."""

import json

import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor.model import RobotModel
from dynamic_predictor.replay import ReplayConfig, ReplayStatistics, replay
from dynamic_predictor.replay.writer import BagWriter, joint_state_msg
from dynamic_predictor.replay.intake import tf_twist

from replay_cases import GRID, ns, SIM_DT


def _motion(t):
    """An SE(3) motion with changing body twist (translation and rotation both curved)."""
    w = np.array([0.7 * np.sin(3 * t), -0.4 + 0.3 * t, 1.1 * np.cos(2 * t)])
    p = np.array([0.3 * t + 0.2 * t ** 2, np.sin(4 * t), -0.5 * t ** 3])
    return pin.SE3(pin.exp3(w), p)


def _body_twist(t, h=1e-6):
    """The exact body twist of :func:`_motion` (central difference at h = 1e-6 of the log:
    truncation ~1e-13, rounding ~1e-10)."""
    T = _motion(t)
    return (pin.log6(T.inverse() * _motion(t + h)).vector
            - pin.log6(T.inverse() * _motion(t - h)).vector) / (2 * h)


@pytest.mark.parametrize('ratio', [1.0, 0.6])  # even steps, and h1 = 0.6 h2
def test_tf_twist_is_second_order(ratio):
    t1 = 0.37
    errs = []
    for h in (2e-3, 1e-3, 5e-4):
        h1, h2 = ratio * h, h
        V = tf_twist(t1 - h1, _motion(t1 - h1), t1, _motion(t1), t1 + h2, _motion(t1 + h2))
        errs.append(np.abs(V - _body_twist(t1)).max())
    # halving h divides the error by 4: second order on even and uneven steps alike
    # (measured 4.000 +- 0.004; 4e-6 at 1 ms)
    rates = [errs[0] / errs[1], errs[1] / errs[2]]
    print(f'tf twist errors {errs}, rates {rates}')
    assert all(3.6 < r < 4.4 for r in rates)
    assert errs[1] < 1e-5  # at 1 kHz on this motion (|twist| ~ 1)


def _continuous_pd_bag(path, n=41):
    """A UR5 whose PD actuator followed CONTINUOUS set points, commanded by their 500 Hz
    samples (JointCommand messages): what hold: first_order is for."""
    from dynamic_predictor.reference import MujocoRobot, robot_urdf, simulate_mujoco
    from dynamic_predictor.replay.writer import joint_command_msg

    model = RobotModel.from_config('ur5')
    names = model.joint_names
    robot = MujocoRobot(robot_urdf('ur5'), False, joint_names=names)
    ph = np.arange(6)
    kp, kd = 300.0, 15.0

    def q_des(t):
        return 0.3 * np.sin(8.0 * t + ph)

    def v_des(t):
        return 2.4 * np.cos(8.0 * t + ph)

    def tau_ff(t):
        return 0.5 * np.sin(11.0 * t + ph)

    t = np.arange(n) * 1e-3
    r = simulate_mujoco(robot, q_des(0.0), v_des(0.0), t, dt=SIM_DT, richardson=True,
                        actuator=dict(kp=kp, kd=kd, q_des=q_des, v_des=v_des, tau_ff=tau_ff))
    assert r.success and GRID == 2 * SIM_DT
    with BagWriter(path, {'/joint_states': 'sensor_msgs/msg/JointState',
                          '/cmd': 'dynamic_predictor_interfaces/msg/JointCommand'}) as w:
        for k in range(n):
            if k % 2 == 0:
                w.write('/cmd', ns(t[k]), joint_command_msg(
                    w.store, ns(t[k]), names, q_des(t[k]), v_des(t[k]), np.full(6, kp),
                    np.full(6, kd), tau_ff(t[k])))
            w.write('/joint_states', ns(t[k]), joint_state_msg(w.store, ns(t[k]), names,
                                                               r.q[k], r.v[k]))
    return path


def test_first_order_hold_follows_continuous_set_points(tmp_path):
    from dynamic_predictor.baseline import ScipyPredictor

    bag = _continuous_pd_bag(tmp_path / 'cont')
    model = RobotModel.from_config('ur5')
    pred = ScipyPredictor(model, rtol=1e-12, atol=1e-12)
    cfg = ReplayConfig(robot='ur5', method={'name': 'dop853'}, topics={'command': '/cmd'},
                       horizon=0.006, checkpoints=[0.002, 0.006], horizon_every=2,
                       min_bin_samples=1)
    zoh = replay(bag, cfg, predictor=pred)
    foh = replay(bag, cfg.replace(hold='first_order'), predictor=pred)
    assert foh.inputs['hold'] == 'first_order' and zoh.counts == foh.counts
    for res in (zoh, foh):
        assert res.usable and res.counts['hold_fallbacks'] == 0
    ez = max(zoh.horizon[-1]['velocity']['max_abs'])
    ef = max(foh.horizon[-1]['velocity']['max_abs'])
    print(f'6 ms ahead, max |dv|: zero-order hold {ez:.2e}, first-order hold {ef:.2e}')
    # the hold's error is O(h) for the zero-order and O(h^2) for the first-order hold of the
    # 2 ms samples: measured 5.5e-2 vs 1.0e-4 rad/s
    assert ef < ez / 50


def test_controller_parameters_yaml(tmp_path):
    from dynamic_predictor.replay.robot import read_controller_joints

    p = tmp_path / 'c.yaml'
    p.write_text('controller_manager:\n  ros__parameters:\n    update_rate: 1000\n'
                 '    fwd:\n      type: forward_command_controller/ForwardCommandController\n'
                 '    pos:\n      type: position_controllers/JointGroupPositionController\n'
                 'fwd:\n  ros__parameters:\n    joints: [b, a]\n    interface_name: effort\n'
                 'pos:\n  ros__parameters:\n    joints: [a]\n')
    assert read_controller_joints(p, 'fwd') == (['b', 'a'], 'effort')
    assert read_controller_joints(p, 'pos') == (['a'], 'position')
    with pytest.raises(ValueError, match="no joints for controller 'other'"):
        read_controller_joints(p, 'other')


def test_robot_from_joint_names_prefers_the_plain_config(tmp_path):
    from dynamic_predictor.replay import prepare

    names = RobotModel.from_config('solo12').joint_names
    bag = tmp_path / 'b'
    with BagWriter(bag, {'/joint_states': 'sensor_msgs/msg/JointState'}) as w:
        w.write('/joint_states', ns(0.0), joint_state_msg(w.store, ns(0.0), names,
                                                          np.zeros(12), np.zeros(12)))
    _, model, choice = prepare(bag, ReplayConfig())
    assert model.name == 'solo12' and choice.source == 'joint_names'
    assert 'also matching: solo12_ground' in choice.note
    _, model, choice = prepare(bag, ReplayConfig(robot='solo12_ground'))
    assert model.name == 'solo12_ground' and choice.source == 'config'


# ------------------------------------------------------------------ calibration, merging
A = 3.0  # rad/s^2: the bag's joints accelerate uniformly


class EstimatingTestDouble:
    """HARNESS TEST DOUBLE with error estimates: constant-velocity extrapolation (its actual
    error at lead L is A L^2 / 2 in position and A L in velocity, on the bag below) and an
    estimate of ``q_factor`` times the position error and ``v_factor`` times the velocity
    error. It tests the calibration statistics, not a method."""

    def __init__(self, model, q_factor, v_factor):
        self.model = model
        self.qf, self.vf = q_factor, v_factor

    def predict(self, q0, v0, horizon, t0=0.0, torque=None, command=None):
        return _EstimatingTraj(np.array(q0), np.array(v0), t0, horizon, self.qf, self.vf)


class _EstimatingTraj:
    success, message = True, ''

    def __init__(self, q0, v0, t0, h, qf, vf):
        self.q0, self.v0, self.t0, self.qf, self.vf = q0, v0, t0, qf, vf
        self.t = np.array([t0, t0 + h])
        self.info = {'steps': 1}

    def at(self, times):
        times = np.asarray(times, dtype=float)
        return (self.q0 + (times - self.t0)[:, None] * self.v0,
                np.repeat(self.v0[None], times.size, 0))

    def error_at(self, times):
        lead = np.asarray(times, dtype=float) - self.t0
        return self.qf * 0.5 * A * lead ** 2, self.vf * A * lead


def _accelerating_bag(path, n=200, t0=0.0):
    names = RobotModel.from_config('double_pendulum').joint_names
    with BagWriter(path, {'/joint_states': 'sensor_msgs/msg/JointState'}) as w:
        for k in range(n):
            t = t0 + k * 1e-3
            w.write('/joint_states', ns(t), joint_state_msg(
                w.store, ns(t), names, [0.5 * A * t ** 2, 0.0], [A * t, 0.0]))
    return path


def _calibration_replay(bag, qf=4.0, vf=0.5):
    model = RobotModel.from_config('double_pendulum')
    cfg = ReplayConfig(robot='double_pendulum', method={'name': 'test-double'},
                       torque_source='zero', horizon=0.01, checkpoints=[0.002, 0.005],
                       horizon_every=1, min_bin_samples=1)
    return replay(bag, cfg, predictor=EstimatingTestDouble(model, qf, vf))


def test_calibration_statistics_of_known_estimates(tmp_path):
    res = _calibration_replay(_accelerating_bag(tmp_path / 'b'))
    assert res.calibrated
    for h in res.horizon:
        cq, cv = h['calibration']['position'], h['calibration']['velocity']
        assert cq['count'] == cv['count'] == h['count'] > 0 and cq['no_estimate'] == 0
        # actual / estimated = 1 / 4 in position (bounded), 2 in velocity (underestimated);
        # the max is exact, median and p95 within the histogram's resolution (2.3 %); the
        # position errors of the first leads (1e-6 rad) carry the float rounding of q
        # (1e-16 / 1e-6), within 1e-9 relative
        assert cq['ratio_max'] == pytest.approx(0.25, rel=1e-9)
        assert cq['ratio_median'] == pytest.approx(0.25, rel=0.023)
        assert cq['fraction_underestimated'] == 0.0
        assert cv['ratio_max'] == pytest.approx(2.0, rel=1e-9)
        assert cv['ratio_p95'] == pytest.approx(2.0, rel=0.023)
        assert cv['fraction_underestimated'] == 1.0
    # the one step's estimate comes from the Trajectory (error_at at its end)
    one = res.one_step['calibration']['position']
    assert one['count'] == res.counts['predictions_one_step']
    assert one['ratio_max'] == pytest.approx(0.25, rel=1e-9)


def test_calibration_floor_leaves_unresolved_errors_unjudged(tmp_path):
    # position errors 1.5e-6 rad at a lead of 1 ms, 6e-6 at 2 ms, 1.35e-5 at 3 ms: a floor of
    # 1e-5 rad leaves the first two leads unjudged; velocity errors (3e-3 rad/s per ms) all
    # above its floor
    bag = _accelerating_bag(tmp_path / 'b')
    model = RobotModel.from_config('double_pendulum')
    cfg = ReplayConfig(robot='double_pendulum', method={'name': 'test-double'},
                       torque_source='zero', horizon=0.01, checkpoints=[0.002, 0.005],
                       horizon_every=1, min_bin_samples=1,
                       calibration_floor={'position': 1e-5})
    assert cfg.calibration_floor == {'position': 1e-5, 'velocity': 1e-10}
    res = replay(bag, cfg, predictor=EstimatingTestDouble(model, 4.0, 0.5))
    ref = _calibration_replay(bag)
    per_start = [h['count'] // res.counts['predictions_horizon'] for h in res.horizon]
    for h, r, n in zip(res.horizon, ref.horizon, per_start):
        cq, cv = h['calibration']['position'], h['calibration']['velocity']
        assert cq['floor'] == 1e-5 and cv['floor'] == 1e-10
        assert cq['count'] + cq['below_floor'] == h['count'] == r['calibration']['position'][
            'count']
        assert cv['count'] == h['count'] and cv['below_floor'] == 0
        if h['checkpoint'] == 0.002:  # leads 1, 2, 3 ms: two of them below the floor
            assert n == 3 and cq['below_floor'] == 2 * cq['count']
        else:
            assert cq['below_floor'] == 0
        assert cq['ratio_max'] == pytest.approx(0.25, rel=1e-9)
    one = res.one_step['calibration']['position']  # (a lead of 1 ms)
    assert one['count'] == 0 and one['below_floor'] == res.counts['predictions_one_step']
    assert res.calibrated  # (the predictions carried estimates)
    summary = res.to_dict()
    assert summary['config']['calibration_floor'] == {'position': 1e-5, 'velocity': 1e-10}
    with pytest.raises(ValueError, match='calibration floors'):
        res.statistics.merge(ref.statistics)
    with pytest.raises(ValueError, match='calibration_floor'):
        ReplayConfig(calibration_floor={'positon': 1e-5})
    with pytest.raises(ValueError, match='calibration_floor.velocity'):
        ReplayConfig(calibration_floor={'velocity': -1.0})


def test_calibration_figure(tmp_path):
    from dynamic_predictor.replay.outputs import make_plots

    res = _calibration_replay(_accelerating_bag(tmp_path / 'b'))
    paths = make_plots(res, tmp_path / 'plots')
    assert [p.name for p in paths if 'calibration' in p.name] == ['calibration.png']
    png = tmp_path / 'plots' / 'calibration.png'
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 10_000


def test_no_estimate_is_counted_not_invented(tmp_path):
    from test_replay_robustness import ConstantVelocityTestDouble

    model = RobotModel.from_config('double_pendulum')
    cfg = ReplayConfig(robot='double_pendulum', method={'name': 'x'}, torque_source='zero',
                       horizon=0.01, checkpoints=[0.002], horizon_every=1, min_bin_samples=1)
    res = replay(_accelerating_bag(tmp_path / 'b'), cfg,
                 predictor=ConstantVelocityTestDouble(model))
    assert not res.calibrated
    for h in res.horizon:
        c = h['calibration']['position']
        assert c['count'] == 0 and c['no_estimate'] == h['count'] > 0
        assert c['ratio_median'] is None or np.isnan(c['ratio_median'])


def test_statistics_merge_exactly(tmp_path):
    a = _calibration_replay(_accelerating_bag(tmp_path / 'a'))
    b = _calibration_replay(_accelerating_bag(tmp_path / 'b', n=150, t0=0.5), qf=0.5, vf=3.0)
    # through the JSON state (as a fleet of processes would): the same as the objects
    state = json.loads(json.dumps(a.to_dict()['statistics_state']))
    sa = ReplayStatistics.from_state(state)
    assert sa.summary() == a.statistics.summary()
    merged = ReplayStatistics.from_state(state).merge(b.statistics)
    # against one accumulator fed both replays' comparisons: replay the two bags' rows into
    # a fresh statistics object in the other order
    other = ReplayStatistics.from_state(b.to_dict()['statistics_state']).merge(a.statistics)
    m, o = merged.summary(), other.summary()
    for i, h in enumerate(m['horizon']):
        ha, hb = a.horizon[i], b.horizon[i]
        assert h['count'] == ha['count'] + hb['count'] == o['horizon'][i]['count']
        for key in ('max_abs', 'median_abs', 'p95_abs'):  # exact: max and histograms
            assert h['position'][key] == o['horizon'][i]['position'][key]
        np.testing.assert_allclose(h['position']['rmse'], o['horizon'][i]['position']['rmse'],
                                   rtol=1e-14)  # sums in another order
        n = h['count']
        np.testing.assert_allclose(  # the merged rmse is that of all comparisons
            np.square(h['position']['rmse']) * n,
            np.square(ha['position']['rmse']) * ha['count']
            + np.square(hb['position']['rmse']) * hb['count'], rtol=1e-12)
        ca, cb = ha['calibration']['velocity'], hb['calibration']['velocity']
        cm = h['calibration']['velocity']
        assert cm['count'] == ca['count'] + cb['count']
        assert cm['ratio_max'] == max(ca['ratio_max'], cb['ratio_max'])
        assert cm['fraction_underestimated'] == pytest.approx(
            (ca['fraction_underestimated'] * ca['count']
             + cb['fraction_underestimated'] * cb['count']) / cm['count'], rel=1e-12)
    assert merged.counts['samples'] == a.counts['samples'] + b.counts['samples']
    with pytest.raises(ValueError, match='cannot merge'):
        merged.merge(ReplayStatistics(['x'], [0.01], 0.01))


# ------------------------------------------------------------------ JointTrajectory commands
def _trajectory_plant_bag(path, mode):
    """A UR5 whose PD actuator followed JointTrajectory commands as the trajectory controller
    executes them -- the splines of dynamic_predictor.trajectory_command, started from the
    plant's state at each receipt -- and the bag of its joint states and the messages.

    Every 10 ms a message, stamped at its receipt (a sample time), with three points at
    time_from_start 2, 6, 10 ms (positions and velocities: cubic pieces; the first 2 ms a
    start segment from the current state), the last one at rest.
    """
    from dynamic_predictor.reference import MujocoRobot, robot_urdf, simulate_mujoco
    from dynamic_predictor.replay.writer import joint_trajectory_msg
    from dynamic_predictor.trajectory_command import trajectory_command

    model = RobotModel.from_config('ur5')
    names = model.joint_names
    robot = MujocoRobot(robot_urdf('ur5'), False, joint_names=names)
    kp, kd = 300.0, 15.0
    ph = np.arange(6)
    t = np.arange(31) * 1e-3
    q, v = np.empty((31, 6)), np.empty((31, 6))
    q[0], v[0] = 0.1 * np.cos(ph), np.zeros(6)
    msgs = []
    for start in range(0, 30, 10):
        t0 = t[start]
        pts = [(int(round(dt * 1e9)), 0.3 * np.sin(9 * (t0 + dt) + ph),
                (0 if dt == 0.010 else 0.5) * np.cos(9 * (t0 + dt) + ph), (), ())
               for dt in (0.002, 0.006, 0.010)]
        tc = trajectory_command(names, pts, ns(t0), ns(t0), names, q[start], v[start], kp, kd,
                                mode=mode)
        cmd = tc.relative_to(ns(0.0))  # seconds since the first sample, the run's axis
        msgs.append((t0, pts))
        for k in range(start, min(start + 10, 30)):
            # one sample interval at a time (the knots are sample times), with the piece in
            # effect on it as a polynomial in t - t_k: no RK4 stage sees the next piece
            qc, vc = cmd.q_des_pp.taylor(t[k], 5), cmd.v_des_pp.taylor(t[k], 5)

            def poly(c, tk=t[k]):
                return lambda x: sum(cj * (x - tk) ** j for j, cj in enumerate(c))

            # (the start segments accelerate hard: a finer step keeps the reference at
            # 1e-12 rad/s -- at SIM_DT its Richardson estimate was 5e-8, at SIM_DT / 4 2e-10)
            r = simulate_mujoco(robot, q[k], v[k], t[k:k + 2], dt=SIM_DT / 4, richardson=True,
                                actuator=dict(kp=kp, kd=kd, q_des=poly(qc), v_des=poly(vc)))
            assert r.success
            q[k + 1], v[k + 1] = r.q[-1], r.v[-1]
    with BagWriter(path, {'/joint_states': 'sensor_msgs/msg/JointState',
                          '/cmd': 'trajectory_msgs/msg/JointTrajectory'}) as w:
        for k in range(31):
            w.write('/joint_states', ns(t[k]), joint_state_msg(w.store, ns(t[k]), names,
                                                               q[k], v[k]))
            for t0, pts in msgs:
                if t0 == t[k]:  # (after the joint state of its stamp: the state it starts at)
                    w.write('/cmd', ns(t0), joint_trajectory_msg(w.store, ns(t0), names, [
                        (p[0] * 1e-9, p[1], p[2], p[3], p[4]) for p in pts]))
    return path, kp, kd


@pytest.mark.parametrize('mode', ['interpolate', 'hold'])
def test_joint_trajectory_as_the_trajectory_controller_executes_it(tmp_path, mode):
    from dynamic_predictor.baseline import ScipyPredictor

    bag, kp, kd = _trajectory_plant_bag(tmp_path / mode, mode)
    path = tmp_path / 'ur5_pd.yaml'
    path.write_text('name: ur5_pd\nexample_robot_data: ur_description/urdf/ur5_robot.urdf\n'
                    f'floating_base: false\nactuators:\n  default: {{kp: {kp}, kd: {kd}}}\n')
    model = RobotModel.from_config(str(path))
    pred = ScipyPredictor(model, rtol=1e-12, atol=1e-12)
    cfg = ReplayConfig(robot=str(path), method={'name': 'dop853'}, topics={'command': '/cmd'},
                       horizon=0.008, checkpoints=[0.002, 0.008], horizon_every=4,
                       min_bin_samples=1, trajectory={'mode': mode})
    res = replay(bag, cfg, predictor=pred)
    assert res.usable and res.counts['commands'] == 3 and res.counts['invalid_commands'] == 0
    assert f'mode {mode}' in res.inputs['commands']
    one = max(res.one_step['velocity']['max_abs'])
    hz = max(res.horizon[-1]['velocity']['max_abs'])
    print(f'{mode}: max |dv| one step {one:.2e}, 8 ms ahead {hz:.2e}')
    # the same set points as the plant's (one implementation): the reference level (the
    # samples before the first receipt: the actuator was off, as the replay has it)
    assert max(res.one_step['position']['max_abs']) < 1e-12
    assert one < 2e-10 and hz < 1e-9
    # the other mode's set points are not the plant's: far off
    other = 'hold' if mode == 'interpolate' else 'interpolate'
    wrong = replay(bag, cfg.replace(trajectory={'mode': other}), predictor=pred)
    assert max(wrong.one_step['velocity']['max_abs']) > 1e4 * one
