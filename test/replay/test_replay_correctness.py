# SPDX-License-Identifier: Apache-2.0
"""Replay correctness: bags recorded from MuJoCo (an independent engine), replayed with the
SciPy DOP853 baseline; the one-step error must sit at the level of the reference's accuracy.

The bags are made here: MuJoCo RK4 with Richardson extrapolation (dt = 2.5e-5 s and 5e-5 s)
integrates each sample interval with the inputs held constant over it -- exactly the
zero-order hold the replay applies -- and the states are written at every sample.

Measured (UR5 under PD, 2 ms one step, DOP853 at rtol = atol = 1e-13): max |dv| = 1.6e-8,
4.8e-10, 1.5e-11 rad/s for MuJoCo steps 1e-4, 5e-5, 2.5e-5 s -- the error falls 32x per
halving of the *reference's* step, i.e. the one-step agreement is limited by the reference.
"""

import numpy as np
import pytest

from dynamic_predictor.baseline import ScipyPredictor
from dynamic_predictor.model import RobotModel
from dynamic_predictor.reference import MujocoRobot, robot_urdf, simulate_mujoco
from dynamic_predictor.replay import ReplayConfig, replay
from dynamic_predictor.replay.writer import (BagWriter, joint_command_msg, joint_state_msg,
                                             joint_trajectory_msg, odometry_msg)

DT = 0.002          # s, sample period of the recorded bags (500 Hz)
SIM_DT = 2.5e-5     # s, MuJoCo RK4 step (Richardson with 2 * SIM_DT)
KP, KD = 200.0, 10.0
# the plant held every trajectory point (with its velocities) until the next
HELD = {'mode': 'hold', 'allow_nonzero_velocity_at_trajectory_end': True}


def ur5_with_gains(tmp_path):
    path = tmp_path / 'ur5_pd.yaml'
    path.write_text('name: ur5_pd\nexample_robot_data: ur_description/urdf/ur5_robot.urdf\n'
                    f'floating_base: false\nactuators:\n  default: {{kp: {KP}, kd: {KD}}}\n')
    return path


def command_at(t, q_ref):
    n = len(q_ref)
    ph = np.arange(n)
    q_des = q_ref + 0.3 * np.sin(3.0 * t + ph)
    v_des = 0.9 * np.cos(3.0 * t + ph)
    tau_ff = 0.3 * np.cos(5.0 * t + ph)
    return q_des, v_des, tau_ff


def record_ur5_pd(tmp_path, n_samples=100, message='trajectory', kp=KP, kd=KD,
                  points_per_message=1):
    """MuJoCo run of the UR5 under a PD command changing at every sample; write the bag.

    ``points_per_message > 1``: JointTrajectory messages every that many samples carrying the
    next set-points at ``time_from_start = 0, DT, ...`` (the plant sees the same commands).
    """
    model = RobotModel.from_config('ur5')
    names = model.joint_names
    robot = MujocoRobot(robot_urdf('ur5'), False, joint_names=names)
    rng = np.random.default_rng(1)
    q = rng.uniform(-0.5, 0.5, 6)
    v = rng.uniform(-0.5, 0.5, 6)
    q_ref = q.copy()
    t0 = 2.0
    path = tmp_path / f'ur5_{message}_{points_per_message}'
    ctype = ('trajectory_msgs/msg/JointTrajectory' if message == 'trajectory'
             else 'dynamic_predictor_interfaces/msg/JointCommand')
    with BagWriter(path, {'/joint_states': 'sensor_msgs/msg/JointState',
                          '/dynamic_predictor/command': ctype}) as w:
        for k in range(n_samples):
            t = t0 + k * DT
            q_des, v_des, tau_ff = command_at(t, q_ref)
            if message == 'trajectory':
                m = points_per_message
                cmd = None if k % m else joint_trajectory_msg(
                    w.store, t, names, [(j * DT, *command_at(t + j * DT, q_ref)[:2], (),
                                         command_at(t + j * DT, q_ref)[2]) for j in range(m)])
            else:
                cmd = joint_command_msg(w.store, t, names, q_des, v_des, np.full(6, kp),
                                        np.full(6, kd), tau_ff)
            ns = int(round(t * 1e9))
            w.write('/joint_states', ns, joint_state_msg(w.store, t, names, q, v))
            if cmd is not None:
                w.write('/dynamic_predictor/command', ns, cmd)
            r = simulate_mujoco(robot, q, v, [t, t + DT], dt=SIM_DT, richardson=True,
                                actuator=dict(kp=kp, kd=kd, q_des=q_des, v_des=v_des,
                                              tau_ff=tau_ff))
            assert r.success
            q, v = r.q[-1], r.v[-1]
    return path


def test_ur5_pd_trajectory_commands_one_step_at_reference_accuracy(tmp_path):
    bag = record_ur5_pd(tmp_path, n_samples=50)
    model = RobotModel.from_config(str(ur5_with_gains(tmp_path)))
    pred = ScipyPredictor(model, rtol=1e-12, atol=1e-12)
    cfg = ReplayConfig(horizon_every=1, min_bin_samples=1, trajectory=HELD,
                       robot=str(ur5_with_gains(tmp_path)), method={'name': 'dop853'},
                       torque_source='command', horizon=0.01,
                       checkpoints=[0.002, 0.006, 0.01])
    res = replay(bag, cfg, predictor=pred)
    assert res.complete and not res.warnings
    assert res.counts['samples'] == 50
    assert res.counts['commands'] == 50
    assert res.counts['predictions_one_step'] == 49
    assert res.counts['predictions_horizon'] == 50 - 6  # the last 5 lack a full horizon
    assert res.counts['failed_one_step'] == res.counts['failed_horizon'] == 0
    one = res.one_step
    pos_max = max(one['position']['max_abs'])
    vel_max = max(one['velocity']['max_abs'])
    print(f'ur5 PD one step (2 ms): max |dq| {pos_max:.2e} rad, max |dv| {vel_max:.2e} rad/s')
    # Reference-limited agreement (module docstring): measured 2.4e-14 rad / 1.9e-11 rad/s;
    # bounds with >= 10x margin. Wrong inputs give errors of 1e-4 and more (zero-input check).
    assert pos_max < 1e-12
    assert vel_max < 2e-10
    # the horizon statistics exist for every checkpoint and grow with the lead
    # every sample within the horizon is compared, in the lead bin of its lead: bins
    # (0, 3.46], (3.46, 7.75], (7.75, 10] ms hold the leads 2 / 4, 6 / 8, 10 ms
    leads = [h['mean_lead'] for h in res.horizon]
    assert leads == pytest.approx([0.002, 0.005, 0.009], abs=1e-9)
    assert [h['count'] for h in res.horizon] == [44, 88, 88]
    assert [h['min_lead'] for h in res.horizon] == pytest.approx([0.002, 0.004, 0.008])
    rms = [max(h['position']['rmse']) for h in res.horizon]
    print('horizon max RMS position error per checkpoint', rms)
    assert rms[-1] < 1e-12  # 10 ms ahead, 5 held commands: measured 4.3e-14, 20x margin
    # the same bag without the inputs is far off: the commands do enter
    res0 = replay(bag, cfg.replace(torque_source='zero', horizon=DT), predictor=pred)
    assert max(res0.one_step['velocity']['max_abs']) > 1e3 * vel_max


def test_multi_point_trajectories_equal_per_sample_commands(tmp_path):
    # the same plant run, commanded once per sample or by 4-point trajectories every 4
    # samples (time_from_start 0, DT, 2 DT, 3 DT): the replay must see identical inputs
    single = record_ur5_pd(tmp_path, n_samples=24)
    multi = record_ur5_pd(tmp_path, n_samples=24, points_per_message=4)
    model = RobotModel.from_config(str(ur5_with_gains(tmp_path)))
    pred = ScipyPredictor(model, rtol=1e-12, atol=1e-12)
    cfg = ReplayConfig(horizon_every=1, min_bin_samples=1, trajectory=HELD,
                       robot=str(ur5_with_gains(tmp_path)), method={'name': 'dop853'},
                       torque_source='command', horizon=0.01, checkpoints=[0.002, 0.01])
    r1, r4 = replay(single, cfg, predictor=pred), replay(multi, cfg, predictor=pred)
    assert r4.counts['commands'] == 6 and r1.counts['commands'] == 24
    for key in ('position', 'velocity'):
        # same inputs and same deterministic solver: equal up to rounding of t + k DT
        np.testing.assert_allclose(r4.one_step[key]['max_abs'], r1.one_step[key]['max_abs'],
                                   rtol=1e-6, atol=1e-15)
        np.testing.assert_allclose(r4.horizon[-1][key]['rmse'], r1.horizon[-1][key]['rmse'],
                                   rtol=1e-6, atol=1e-15)
    assert max(r4.one_step['position']['max_abs']) < 1e-12  # as the single-point bag


def test_ur5_joint_command_messages_with_own_gains(tmp_path):
    # gains in the messages (kp 150, kd 8) differ from the robot config (none): the replay
    # must take them from the messages
    bag = record_ur5_pd(tmp_path, n_samples=40, message='joint_command', kp=150.0, kd=8.0)
    model = RobotModel.from_config('ur5')
    pred = ScipyPredictor(model, rtol=1e-12, atol=1e-12)
    cfg = ReplayConfig(horizon_every=1, min_bin_samples=1, trajectory=HELD,
                       robot='ur5', method={'name': 'dop853'}, horizon=DT)
    res = replay(bag, cfg, predictor=pred)
    assert res.complete and res.counts['commands'] == 40
    pos_max = max(res.one_step['position']['max_abs'])
    vel_max = max(res.one_step['velocity']['max_abs'])
    print(f'ur5 JointCommand one step: max |dq| {pos_max:.2e}, max |dv| {vel_max:.2e}')
    assert pos_max < 1e-12  # measured 9e-15 / 5e-12: the reference level, 10x margin
    assert vel_max < 2e-10


def record_solo12_effort(tmp_path, n_samples=60, odom_late=True):
    """Free-floating Solo-12 in MuJoCo under torques held per sample; JointState + Odometry."""
    model = RobotModel.from_config('solo12')
    names = model.joint_names
    robot = MujocoRobot(robot_urdf('solo12'), True, joint_names=names)
    rng = np.random.default_rng(2)
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    q = np.concatenate([[0.1, -0.2, 0.5], quat, rng.uniform(-0.5, 0.5, 12)])
    v = np.concatenate([rng.uniform(-0.3, 0.3, 6), rng.uniform(-1, 1, 12)])
    path = tmp_path / 'solo12'
    t0 = 5.0
    with BagWriter(path, {'/joint_states': 'sensor_msgs/msg/JointState',
                          '/odom': 'nav_msgs/msg/Odometry'}) as w:
        for k in range(n_samples):
            t = t0 + k * DT
            tau = 0.2 * np.sin(7.0 * t + np.arange(12))
            ns = int(round(t * 1e9))
            js = joint_state_msg(w.store, t, names, q[7:], v[6:], tau)
            od = odometry_msg(w.store, t, q[:7], v[:6])
            # odometry logged after the joint state of the same stamp: the harness must wait
            for topic, msg in ((('/joint_states', js), ('/odom', od)) if odom_late
                               else (('/odom', od), ('/joint_states', js))):
                w.write(topic, ns, msg)
            r = simulate_mujoco(robot, q, v, [t, t + DT], dt=SIM_DT, richardson=True,
                                torque=tau)
            assert r.success
            q, v = r.q[-1], r.v[-1]
    return path


def test_solo12_floating_base_effort_and_odometry(tmp_path):
    bag = record_solo12_effort(tmp_path, n_samples=30)
    model = RobotModel.from_config('solo12')
    pred = ScipyPredictor(model, rtol=1e-12, atol=1e-12)
    cfg = ReplayConfig(horizon_every=1, min_bin_samples=1, trajectory=HELD,
                       robot='solo12', method={'name': 'dop853'}, torque_source='effort',
                       horizon=0.006, checkpoints=[0.002, 0.006])
    res = replay(bag, cfg, predictor=pred)
    assert res.complete and not res.warnings, res.warnings
    assert res.counts['samples'] == 30 and res.counts['unsynced_samples'] == 0
    assert res.coordinates[:6] == ['base_x', 'base_y', 'base_z', 'base_rx', 'base_ry',
                                   'base_rz']
    pos = np.array(res.one_step['position']['max_abs'])
    vel = np.array(res.one_step['velocity']['max_abs'])
    print(f'solo12 one step: base |dq| {pos[:6].max():.2e}, joints |dq| {pos[6:].max():.2e}, '
          f'base |dv| {vel[:6].max():.2e}, joints |dv| {vel[6:].max():.2e}')
    # Measured 1.6e-14 rad / 3.5e-11 rad/s (joints; the base is 1e-15 / 7e-13): >= 10x
    # margin. A twist taken in the world instead of the base frame would give base errors of
    # ~|v| DT = 1e-4.
    assert pos.max() < 1e-12
    assert vel.max() < 5e-10
    print('solo12 6 ms RMS position error', max(res.horizon[-1]['position']['rmse']))
    assert max(res.horizon[-1]['position']['rmse']) < 1e-12  # 6 ms ahead; measured 9.6e-14


def test_zero_order_hold_of_effort_matters(tmp_path):
    # Holding the effort of sample k over [t_k, t_k+1) is what the recorder did; holding the
    # *next* sample's effort instead must be visibly worse -- the hold convention is tested.
    bag = record_solo12_effort(tmp_path, n_samples=20, odom_late=False)
    model = RobotModel.from_config('solo12')

    class ShiftedInputs(ScipyPredictor):
        def predict(self, q0, v0, horizon, t0=0.0, torque=None, command=None):
            return super().predict(q0, v0, horizon, t0=t0, command=command,
                                   torque=lambda t: torque(t + DT))

    # the horizon prediction sees several held efforts (the one-step only one)
    cfg = ReplayConfig(horizon_every=1, min_bin_samples=1, trajectory=HELD,
                       robot='solo12', method={'name': 'dop853'}, torque_source='effort',
                       horizon=3 * DT, checkpoints=[])
    good = replay(bag, cfg, predictor=ScipyPredictor(model, rtol=1e-10, atol=1e-10))
    bad = replay(bag, cfg, predictor=ShiftedInputs(model, rtol=1e-10, atol=1e-10))
    g = max(good.horizon[-1]['velocity']['max_abs'])
    b = max(bad.horizon[-1]['velocity']['max_abs'])
    assert b > 1e3 * g  # ~1e-9 vs the effect of a 2 ms input shift (~1e-4 rad/s)


def test_hop_replay_of_the_bundled_bag_against_mujoco_and_dop853():
    """The HOP replay of ``bags/ur5_stiff_pd`` against two independent references.

    The recording is MuJoCo's (RK4 at 1e-5 s, each 500 Hz command held; it agrees with a
    DOP853 solution of the same run to 5.8e-13 rad, ``bags/ur5_stiff_pd.json``), and SciPy
    DOP853 at rtol = atol = 1e-12 predicts from the same recorded states with the same
    inputs. Both must find the same HOP errors, and HOP's error estimates must bound them
    as the engine's calibration says (actual / estimated <= 3 at p95, <= 10 at most).
    """
    from pathlib import Path

    from dynamic_predictor.replay import load_config, load_robot, make_predictor

    root = Path(__file__).resolve().parents[2]
    bag = root / 'bags' / 'ur5_stiff_pd'
    cfg = load_config(root / 'config' / 'replay_ur5_stiff_pd.yaml', max_samples=120)
    model = load_robot(cfg)
    runs = {}
    for name, pred in (('hop', make_predictor(model, cfg.method)),
                       ('dop853', ScipyPredictor(model, rtol=1e-12, atol=1e-12))):
        records = []
        res = replay(bag, cfg, predictor=pred, sink=records.append)
        assert res.counts['failed_one_step'] == res.counts['failed_horizon'] == 0
        runs[name] = (res, records)
    hop, hop_rec = runs['hop']
    dop, dop_rec = runs['dop853']
    assert hop.counts['predictions_one_step'] == dop.counts['predictions_one_step'] == 119
    assert hop.counts['predictions_horizon'] == dop.counts['predictions_horizon'] > 5
    # the reference agrees with the recording: DOP853 at 1e-12 from the recorded state with
    # the replay's inputs lands on MuJoCo's next sample to its own and the recording's
    # accuracy (1e-11 rad: 10x the per-step error of either)
    assert max(dop.one_step['position']['max_abs']) < 1e-11
    assert max(dop.horizon[-1]['position']['max_abs']) < 1e-11
    # HOP against DOP853, prediction by prediction: the same errors as against the recording
    # (to the references' 1e-11), and errors that the 1 ms steps leave on this stiff plant
    one_hop = np.array([r.one_step[1] for r in hop_rec if r.one_step is not None])
    one_dop = np.array([r.one_step[1] for r in dop_rec if r.one_step is not None])
    d_one = np.abs(one_hop - one_dop).max(axis=0)
    np.testing.assert_allclose(d_one, hop.one_step['position']['max_abs'], rtol=0, atol=1e-11)
    hz_hop = np.concatenate([r.horizon[1] for r in hop_rec if r.horizon is not None])
    hz_dop = np.concatenate([r.horizon[1] for r in dop_rec if r.horizon is not None])
    d_hz = np.abs(hz_hop - hz_dop).max()
    assert abs(d_hz - max(max(h['position']['max_abs']) for h in hop.horizon)) < 1e-11
    assert 1e-11 < d_one.max() < 1e-7  # (HOP's own error: resolved by both references)
    # the estimates: every comparison judged (errors above the 1e-12 floor), bounded as the
    # engine's calibration against SciPy / MuJoCo references claims
    for h in [hop.one_step] + hop.horizon:
        c = h['calibration']['position']
        assert c['no_estimate'] == 0 and c['count'] == h['position']['count'] > 0
        assert c['ratio_p95'] <= 3.0 and c['ratio_max'] <= 10.0
