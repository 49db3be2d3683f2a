# SPDX-License-Identifier: Apache-2.0
"""Instantaneous checks of the references: pin.aba vs MuJoCo mj_forward, conventions, law."""

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor.reference import (JointForceLaw, MujocoRobot, Sinusoid, actuated_joints,
                                         chain_urdf,
                                         load_pinocchio, per_joint, robot_urdf,
                                         rr_manipulator_urdf, strip_urdf)
from dynamic_predictor.reference.aba import AbaDynamics, quat_derivative, quat_to_matrix

ROBOTS = [('ur5', False), ('solo12', True), ('double_pendulum', False), ('rr', False)]


def _urdf(name):
    return rr_manipulator_urdf() if name == 'rr' else robot_urdf(name)


def _random_state(model, rng):
    q = pin.neutral(model)
    names, iq, iv = actuated_joints(model)
    q[iq] = rng.uniform(-np.pi, np.pi, len(iq))
    if model.nq != model.nv:  # free flyer
        q[:3] = rng.normal(size=3)
        quat = rng.normal(size=4)
        q[3:7] = quat / np.linalg.norm(quat)
    v = rng.normal(size=model.nv) * 2.0
    tau = rng.normal(size=model.nv)
    return q, v, tau


def test_strip_urdf_removes_geometry_and_extras():
    original = robot_urdf('ur5').read_text()
    xml = strip_urdf(robot_urdf('ur5'))
    for tag in ('<visual', '<collision', '<transmission', '<gazebo', '<dynamics'):
        assert tag in original
        assert tag not in xml
    orig_root, new_root = ET.fromstring(original), ET.fromstring(xml)
    for tag in ('link', 'joint', 'link/inertial', 'joint/limit', 'joint/axis'):
        assert len(new_root.findall(tag)) == len(orig_root.findall(tag)) > 0
    assert 'shoulder_pan_joint' in xml


@pytest.mark.parametrize('name,floating', ROBOTS)
def test_aba_matches_mujoco_forward(name, floating):
    model = load_pinocchio(_urdf(name), floating)
    data = model.createData()
    robot = MujocoRobot(_urdf(name), floating, gravity=model.gravity.linear)
    assert robot.nq == model.nq and robot.nv == model.nv
    rng = np.random.default_rng(42)
    worst = 0.0
    for _ in range(20):
        q, v, tau = _random_state(model, rng)
        a_pin = pin.aba(model, data, q, v, tau)
        a_mj = robot.forward(q, v, tau)
        worst = max(worst, np.max(np.abs(a_pin - a_mj)) / np.max(np.abs(a_pin)))
    # two independent O(n) algorithms in double precision; measured 3e-15 .. 1.1e-14 here,
    # 1e-12 leaves margin for ill-conditioned random states while catching any convention bug
    assert worst < 1e-12


def test_state_conversion_round_trip_and_conventions():
    model = load_pinocchio(robot_urdf('solo12'), True)
    robot = MujocoRobot(robot_urdf('solo12'), True)
    rng = np.random.default_rng(0)
    q, v, _ = _random_state(model, rng)
    qpos, qvel = robot.to_mujoco(q, v)
    # MuJoCo quaternion is [w, x, y, z], Pinocchio's [x, y, z, w]
    # (to_mujoco renormalizes the quaternion: equal up to round-off)
    np.testing.assert_allclose(qpos[3:7], q[[6, 3, 4, 5]], rtol=0, atol=1e-15)
    # MuJoCo base linear velocity is in the world frame: R v_body (R from Pinocchio's SE3)
    rot = pin.XYZQUATToSE3(q[:7]).rotation
    np.testing.assert_allclose(qvel[:3], rot @ v[:3], rtol=0, atol=1e-14)  # round-off only
    # joints are mapped by name
    for k, jname in enumerate(robot.joint_names):
        assert qpos[robot.model.joint(jname).qposadr[0]] == q[7 + k]
    q2, v2 = robot.from_mujoco(qpos, qvel)
    np.testing.assert_allclose(q2, q, rtol=0, atol=1e-15)  # round-off of one normalization
    np.testing.assert_allclose(v2, v, rtol=0, atol=1e-14)  # round-off of R then R^T


def test_quaternion_kinematics_against_pinocchio_integrate():
    """dq/dt of the ABA reference equals the derivative of pin.integrate (central differences)."""
    model = load_pinocchio(robot_urdf('solo12'), True)
    rng = np.random.default_rng(3)
    q, v, _ = _random_state(model, rng)
    law = JointForceLaw(actuated_joints(model)[0])
    dyn = AbaDynamics(model, law)
    dq = dyn(0.0, np.concatenate([q, v]))[:model.nq]
    h = 1e-5
    fd = (pin.integrate(model, q, h * v) - pin.integrate(model, q, -h * v)) / (2 * h)
    # central difference: truncation O(h^2 |v|^3) ~ 1e-9 plus round-off 1e-16/h ~ 1e-11
    np.testing.assert_allclose(dq, fd, rtol=0, atol=1e-8)
    # rotation matrix helper vs Pinocchio
    np.testing.assert_allclose(quat_to_matrix(q[3:7]), pin.XYZQUATToSE3(q[:7]).rotation,
                               rtol=0, atol=1e-15)  # round-off only
    # the quaternion ODE is norm preserving: d|quat|^2/dt = 2 quat . dquat = 0
    assert abs(np.dot(q[3:7], quat_derivative(q[3:7], v[3:6]))) < 1e-15  # round-off only


def test_base_wrench_mapping_matches_pinocchio():
    """A full-nv torque (base wrench in the base frame) gives the same acceleration in both."""
    model = load_pinocchio(robot_urdf('solo12'), True)
    data = model.createData()
    robot = MujocoRobot(robot_urdf('solo12'), True)
    rng = np.random.default_rng(5)
    q, v, tau = _random_state(model, rng)
    tau[:6] = rng.normal(size=6) * 5.0
    a_pin = pin.aba(model, data, q, v, tau)
    a_mj = robot.forward(q, v, tau)
    # same reasoning as test_aba_matches_mujoco_forward
    assert np.max(np.abs(a_pin - a_mj)) / np.max(np.abs(a_pin)) < 1e-12


def test_force_law_terms():
    names = ['a', 'b', 'c']
    qd = Sinusoid.random(3, amplitude=0.4, seed=1, offset=[0.1, 0.2, 0.3])
    law = JointForceLaw(
        names, torque=lambda t: np.array([1.0, 2.0, 3.0]) * t,
        springs=dict(k={'b': 10.0}, d=0.5, q_rest=[0.0, 0.1, 0.0]),
        actuator=dict(kp=[1.0, 2.0, 3.0], kd={'c': 4.0}, q_des=qd, v_des=qd.derivative(),
                      tau_ff=0.25))
    t, q, v = 0.7, np.array([0.3, -0.2, 0.5]), np.array([1.0, -2.0, 0.5])
    k = np.array([0.0, 10.0, 0.0])
    d = np.array([0.5, 0.5, 0.5])
    kp = np.array([1.0, 2.0, 3.0])
    kd = np.array([0.0, 0.0, 4.0])
    expect_act = 0.25 + kp * (qd(t) - q) + kd * (qd.derivative()(t) - v)
    expect = np.array([1.0, 2.0, 3.0]) * t - k * (q - [0.0, 0.1, 0.0]) - d * v + expect_act
    tau, wrench = law(t, q, v)
    assert wrench is None
    np.testing.assert_allclose(tau, expect, rtol=1e-15, atol=1e-15)  # same formula, round-off
    np.testing.assert_allclose(law.actuator_torque(t, q, v), expect_act, rtol=1e-15,
                               atol=1e-15)  # same formula, round-off
    # Sinusoid.derivative is the time derivative (central difference, h = 1e-6:
    # truncation ~ h^2 |d3/dt3| ~ 1e-10, round-off ~ 1e-16 / h ~ 1e-10)
    h = 1e-6
    np.testing.assert_allclose(qd.derivative()(t), (qd(t + h) - qd(t - h)) / (2 * h),
                               rtol=0, atol=1e-8)
    with pytest.raises(KeyError):
        per_joint({'zz': 1.0}, names)
    with pytest.raises(ValueError):
        per_joint([1.0, 2.0], names)


def test_callback_removed_after_simulation():
    from dynamic_predictor.reference import simulate_mujoco

    robot = MujocoRobot(robot_urdf('double_pendulum'))
    assert mujoco.get_mjcb_control() is None
    simulate_mujoco(robot, [0.1, 0.2], [0.0, 0.0], [0.0, 0.01], dt=1e-3,
                    torque=lambda t: np.array([0.01, 0.0]))
    assert mujoco.get_mjcb_control() is None

    def bad_torque(t):
        raise RuntimeError('boom')

    with pytest.raises(RuntimeError):
        simulate_mujoco(robot, [0.1, 0.2], [0.0, 0.0], [0.0, 0.01], dt=1e-3, torque=bad_torque)
    assert mujoco.get_mjcb_control() is None


def test_point_masses_and_armature_match():
    """Zero rotational inertias (point masses) and rotor armature, as in Eq. (6)-style models."""
    urdf = chain_urdf('point_rr', [
        dict(type='revolute', axis=(0, -1, 0), origin=(0, 0, 0), mass=0.5, com=(1.0, 0, 0),
             inertia=(0.0, 0.0, 0.0)),
        dict(type='revolute', axis=(0, -1, 0), origin=(1.0, 0, 0), mass=6.25,
             com=(0.8, 0, 0), inertia=(0.0, 0.0, 0.0)),
    ])
    model = load_pinocchio(urdf)
    model.armature[:] = [1.0, 0.5]
    data = model.createData()
    with pytest.warns(RuntimeWarning, match='boundinertia'):
        robot = MujocoRobot(urdf, armature={'joint1': 1.0, 'joint2': 0.5})
    assert robot.bound_inertia == 1e-14
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(20):
        q, v, tau = _random_state(model, rng)
        a_pin = pin.aba(model, data, q, v, tau)
        worst = max(worst, np.max(np.abs(a_pin - robot.forward(q, v, tau)))
                    / np.max(np.abs(a_pin)))
    # the 1e-14 kg m^2 inertia bound vs masses/armature of order 1: measured 1.2e-14
    assert worst < 1e-12
    # and armature really enters: without it the accelerations differ at O(1)
    plain = MujocoRobot(urdf, bound_inertia=1e-14)
    q, v, tau = _random_state(model, rng)
    assert np.max(np.abs(plain.forward(q, v, tau) - pin.aba(model, data, q, v, tau))) > 1e-2
