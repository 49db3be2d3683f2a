# SPDX-License-Identifier: Apache-2.0
"""The SciPy baseline predictor (dynamic_predictor.baseline.ScipyPredictor)."""

import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor.baseline import ScipyPredictor
from dynamic_predictor.inputs import CommandSchedule, TorqueSchedule
from dynamic_predictor.model import RobotModel
from dynamic_predictor.reference import (MujocoRobot, load_pinocchio, robot_urdf,
                                         simulate_aba, simulate_mujoco)


def test_interface_and_piecewise_inputs_match_the_reference():
    """A torque jumping inside the horizon: one prediction == the reference run per piece."""
    m = RobotModel.from_config('ur5')
    rng = np.random.default_rng(4)
    q0, v0, _ = m.random_state(rng, scale_v=0.5)
    tau_a, tau_b = rng.normal(size=6), rng.normal(size=6)
    sched = TorqueSchedule([0.0, 0.013], [tau_a, tau_b])
    pred = ScipyPredictor(m, rtol=1e-12, atol=1e-12)
    traj = pred.predict(q0, v0, 0.03, t0=0.0, torque=sched)
    assert traj.success and traj.info['segments'] == 2
    assert traj.t[0] == 0.0 and traj.t[-1] == pytest.approx(0.03, abs=1e-15)
    assert np.any(np.isclose(traj.t, 0.013, rtol=0, atol=1e-15))  # a step ends at the jump
    n = len(traj.t)
    assert traj.q.shape == (n, 6) and traj.v.shape == traj.a.shape == traj.tau.shape == (n, 6)
    # tau is the applied torque: tau_a before the jump, tau_b after
    assert np.allclose(traj.tau[traj.t < 0.013 - 1e-12], tau_a)
    assert np.allclose(traj.tau[traj.t > 0.013 + 1e-12], tau_b)
    # the reference (simulate_aba, DOP853 at 1e-12) restarted at the jump
    pm = load_pinocchio(robot_urdf('ur5'), False)
    r1 = simulate_aba(pm, q0, v0, [0.0, 0.005, 0.013], torque=tau_a)
    r2 = simulate_aba(pm, r1.q[-1], r1.v[-1], [0.013, 0.02, 0.03], torque=tau_b)
    q, v = traj.at([0.005, 0.013, 0.02, 0.03])
    ref_q = np.vstack([r1.q[1:], r2.q[1:]])
    ref_v = np.vstack([r1.v[1:], r2.v[1:]])
    # same dynamics and integrator at 1e-12; dense output (7th order) vs step ends: 1e-11
    assert np.abs(q - ref_q).max() < 1e-11
    assert np.abs(v - ref_v).max() < 1e-10
    # a = aba(q, v, tau): consistent with the reference's accelerations at the end
    assert np.abs(traj.a[-1] - r2.a[-1]).max() < 1e-8
    with pytest.raises(ValueError, match='outside'):
        traj.at([0.031])


def test_actuator_command_and_passive_joint_law():
    """PD command + springs/dampers == the reference force law (independent code)."""
    m = RobotModel.from_config('double_pendulum')
    names = m.joint_names
    k, d, q_rest = np.array([30.0, 20.0]), np.array([0.1, 0.2]), np.array([0.1, -0.2])
    for j, name in enumerate(names):
        m.set_joint_spring(name, stiffness=k[j], damping=d[j], rest_position=q_rest[j])
    q0, v0 = np.array([0.3, -0.4]), np.array([0.5, 0.2])
    q_des, v_des, ff = np.array([0.2, 0.1]), np.array([0.0, 0.3]), np.array([0.01, -0.02])
    kp, kd = np.array([2.0, 1.5]), np.array([0.05, 0.02])
    cmd = CommandSchedule.hold(q_des, v_des, ff, kp, kd)
    traj = ScipyPredictor(m, rtol=1e-12, atol=1e-12).predict(q0, v0, 0.2, command=cmd)
    ref = simulate_aba(load_pinocchio(robot_urdf('double_pendulum'), False), q0, v0,
                       [0.0, 0.2], springs=dict(k=k, d=d, q_rest=q_rest),
                       actuator=dict(kp=kp, kd=kd, q_des=q_des, v_des=v_des, tau_ff=ff))
    assert np.abs(traj.q[-1] - ref.q[-1]).max() < 1e-11  # both DOP853 at 1e-12
    assert np.abs(traj.v[-1] - ref.v[-1]).max() < 1e-10
    assert np.allclose(traj.tau[-1], ref.tau_actuator[-1], rtol=1e-9, atol=1e-12)


def test_floating_base_on_the_manifold_against_mujoco():
    m = RobotModel.from_config('solo12')
    rng = np.random.default_rng(5)
    q0, v0, _ = m.random_state(rng, scale_v=0.5)
    tau = np.zeros(18)
    tau[6:] = 0.05 * rng.normal(size=12)
    traj = ScipyPredictor(m, rtol=1e-12, atol=1e-12).predict(
        q0, v0, 0.1, torque=TorqueSchedule.constant(tau))
    assert traj.success
    assert np.abs(np.linalg.norm(traj.q[:, 3:7], axis=1) - 1).max() < 1e-15  # normalized
    robot = MujocoRobot(robot_urdf('solo12'), True, joint_names=m.joint_names)
    ref = simulate_mujoco(robot, q0, v0, [0.0, 0.05, 0.1], dt=2.5e-5, torque=tau[6:],
                          richardson=True)
    q, v = traj.at([0.05, 0.1])
    dq = [pin.difference(m.pin_model, ref.q[i + 1], q[i]) for i in range(2)]
    # MuJoCo RK4 + Richardson at 2.5e-5 s over 0.1 s: ~1e-11 (light legs, fast joints)
    assert np.abs(dq).max() < 1e-9
    assert np.abs(v - ref.v[1:]).max() < 1e-8


def test_radau_and_failure_reporting():
    m = RobotModel.from_config('double_pendulum')
    q0, v0 = np.array([0.3, -0.4]), np.array([0.5, 0.2])
    dop = ScipyPredictor(m, rtol=1e-10, atol=1e-10).predict(q0, v0, 0.05)
    rad = ScipyPredictor(m, method='Radau', rtol=1e-10, atol=1e-10).predict(q0, v0, 0.05)
    assert rad.success and rad.info['njev'] > 0
    assert np.abs(rad.q[-1] - dop.q[-1]).max() < 1e-8  # both at 1e-10, 50 ms
    # a torque that makes the state non-finite: success False, the message says why
    bad = ScipyPredictor(m).predict(q0, v0, 0.01, torque=lambda t: np.full(2, np.nan))
    assert not bad.success and 'failed' in bad.message
    with pytest.raises(ValueError):
        ScipyPredictor(m).predict(q0, v0, 0.0)
