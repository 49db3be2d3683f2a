# SPDX-License-Identifier: Apache-2.0
"""RobotModel: loading, bundled configs, compliance/actuator terms and charts."""

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor.model import RobotModel, config_dir, example_robot_data_dir

BUNDLED = {
    # name: (nq, nv, floating_base)
    "rr_manipulator": (2, 2, False),
    "double_pendulum": (2, 2, False),
    "ur5": (6, 6, False),
    "solo12": (19, 18, True),
    "go2": (19, 18, True),
    "talos": (39, 38, True),
}

# RR manipulator parameters stated in config/robots/rr_manipulator.urdf
M1, M2, R1, R2, J1, J2, G = 0.5, 6.25, 1.0, 0.8, 1.0, 1.0, 9.81


@pytest.mark.parametrize("name", sorted(BUNDLED))
def test_bundled_configs_load(name):
    model = RobotModel.from_config(name)
    nq, nv, ff = BUNDLED[name]
    assert (model.nq, model.nv, model.floating_base) == (nq, nv, ff)
    assert isinstance(model.pin_model, pin.Model)
    assert len(model.joint_names) == nv - (6 if ff else 0)
    assert model.joint_names == [model.pin_model.names[j.joint_id] for j in model.joints]
    assert (config_dir() / f"{name}.yaml").is_file()


def test_example_robot_data_dir_found():
    d = example_robot_data_dir()
    assert (d / "solo_description" / "robots" / "solo12.urdf").is_file()


def test_from_urdf_xml_string_equals_path():
    path = example_robot_data_dir() / "ur_description" / "urdf" / "ur5_robot.urdf"
    a = RobotModel.from_urdf(str(path))
    b = RobotModel.from_urdf(Path(path).read_text())
    rng = np.random.default_rng(0)
    q, v, acc = a.random_state(rng)
    ta = pin.rnea(a.pin_model, a.pin_model.createData(), q, v, acc)
    tb = pin.rnea(b.pin_model, b.pin_model.createData(), q, v, acc)
    # same model parsed twice: bitwise-identical arithmetic expected
    assert np.array_equal(ta, tb)


def test_gravity_argument():
    path = example_robot_data_dir() / "ur_description" / "urdf" / "ur5_robot.urdf"
    m = RobotModel.from_urdf(str(path), gravity=(0.0, 0.0, 0.0))
    q = pin.neutral(m.pin_model)
    tau = pin.rnea(m.pin_model, m.pin_model.createData(), q, np.zeros(6), np.zeros(6))
    assert np.all(tau == 0.0)  # no gravity, no motion: exactly zero torque
    assert np.array_equal(m.gravity, np.zeros(3))


def _rr_closed_form(q, qd, qdd):
    """Machado & Galhano (1994) Eq. (6): T = J(q) qdd + C(q, qd) + G(q)."""
    C2, S2 = np.cos(q[1]), np.sin(q[1])
    C1, C12 = np.cos(q[0]), np.cos(q[0] + q[1])
    J = np.array([[(M1 + M2) * R1**2 + M2 * R2**2 + 2 * M2 * R1 * R2 * C2 + J1,
                   M2 * R2**2 + M2 * R1 * R2 * C2],
                  [M2 * R2**2 + M2 * R1 * R2 * C2, M2 * R2**2 + J2]])
    C = np.array([-M2 * R1 * R2 * S2 * qd[1] ** 2 - 2 * M2 * R1 * R2 * S2 * qd[0] * qd[1],
                  M2 * R1 * R2 * S2 * qd[0] ** 2])
    Gv = np.array([G * (M1 * R1 * C1 + M2 * R1 * C1 + M2 * R2 * C12), G * M2 * R2 * C12])
    return J @ qdd + C + Gv


def test_rr_manipulator_matches_eq6():
    model = RobotModel.from_config("rr_manipulator")
    data = model.pin_model.createData()
    rng = np.random.default_rng(1)
    for _ in range(20):
        q, qd, qdd = rng.uniform(-3, 3, 2), rng.normal(size=2), rng.normal(size=2)
        tau = pin.rnea(model.pin_model, data, q, qd, qdd)
        ref = _rr_closed_form(q, qd, qdd)
        # two evaluations of the same O(50 N m) expression: a few ulps of the largest term
        assert np.max(np.abs(tau - ref)) <= 1e-13 * max(1.0, np.max(np.abs(ref)))


def test_effort_limits_from_urdf_and_config():
    go2 = RobotModel.from_config("go2")
    assert go2.effort_limit[go2.joint("FL_calf_joint").idx_v] == pytest.approx(45.43)
    assert np.all(np.isinf(go2.effort_limit[:6]))  # unactuated base
    solo = RobotModel.from_config("solo12")
    assert np.all(solo.effort_limit[6:] == 2.7)
    ur5 = RobotModel.from_config("ur5")
    assert ur5.effort_limit[0] == 150.0 and ur5.effort_limit[5] == 28.0


def test_residual_point_value_signs():
    """E = RNEA + k (q - q_rest) + d v - [tau_ff + kp (q_des - q) + kd (v_des - v)] - tau_ext."""
    model = RobotModel.from_config("ur5")
    model.set_joint_spring("elbow_joint", stiffness=1e6, damping=30.0, rest_position=0.2)
    model.set_actuator("wrist_1_joint", kp=50.0, kd=3.0, effort_limit=10.0)
    rng = np.random.default_rng(2)
    q, v, a = model.random_state(rng)
    q_des, v_des, tau_ff, tau_ext = (rng.normal(size=6) for _ in range(4))
    E = model.residual(q, v, a, q_des=q_des, v_des=v_des, tau_ff=tau_ff, tau_ext=tau_ext)
    tau = pin.rnea(model.pin_model, model.pin_model.createData(), q, v, a)
    k = np.zeros(6)
    k[2] = 1e6
    d = np.zeros(6)
    d[2] = 30.0
    kp = np.zeros(6)
    kp[3] = 50.0
    kd = np.zeros(6)
    kd[3] = 3.0
    rest = np.zeros(6)
    rest[2] = 0.2
    ref = tau + k * (q - rest) + d * v - (tau_ff + kp * (q_des - q) + kd * (v_des - v)) - tau_ext
    # same formula evaluated twice; the 1e6 spring makes the torque O(1e6): round-off 1e-16 rel
    assert np.max(np.abs(E - ref)) <= 1e-12 * np.max(np.abs(ref))
    tau_act = model.actuator_torque(q, v, q_des, v_des, tau_ff)
    expected3 = tau_ff[3] + 50.0 * (q_des[3] - q[3]) + 3.0 * (v_des[3] - v[3])
    assert tau_act[3] == pytest.approx(expected3, rel=1e-14, abs=1e-14)  # same formula
    sat = model.saturated(np.array([0, 0, 0, 11.0, 0, 0]))
    assert sat.tolist() == [False, False, False, True, False, False]


def test_unknown_joint_and_bad_values_raise():
    model = RobotModel.from_config("rr_manipulator")
    with pytest.raises(KeyError):
        model.set_joint_spring("nope", stiffness=1.0)
    with pytest.raises(ValueError):
        model.set_joint_spring("joint1", stiffness=-1.0)
    with pytest.raises(ValueError):
        RobotModel(model.pin_model, floating_base=True)


def test_applied_torque_coefficients():
    model = RobotModel.from_config("rr_manipulator")
    model.set_joint_spring("joint2", stiffness=10.0, rest_position=0.5)
    model.set_actuator("joint1", kp=4.0, kd=2.0)
    q_des = np.array([[1.0, 0.0], [0.5, 0.0]])
    v_des = np.array([[0.5, 0.0]])
    tau_ff = np.array([[0.1, 0.2], [0.0, 0.0], [0.3, 0.4]])
    B = model.applied_torque_coefficients(3, tau_ff=tau_ff, q_des=q_des, v_des=v_des)
    expected = np.array([[0.1 + 4.0 + 1.0, 0.2 + 5.0], [2.0, 0.0], [0.3, 0.4], [0.0, 0.0]])
    assert np.allclose(B, expected, rtol=0, atol=1e-15)  # exact small-integer arithmetic


def test_config_springs_and_actuators(tmp_path):
    cfg = tmp_path / "rr.yaml"
    cfg.write_text(
        f"urdf: {config_dir() / 'rr_manipulator.urdf'}\n"
        "armature: {joint1: 0.5}\n"
        "springs: {joint2: {stiffness: 1.0e6, damping: 2.0, rest_position: 0.1}}\n"
        "actuators:\n  default: {kp: 3.0, kd: 1.0}\n  joint2: {kp: 7.0, effort_limit: 5.0}\n"
    )
    m = RobotModel.from_config(str(cfg))
    assert m.stiffness.tolist() == [0.0, 1e6] and m.damping.tolist() == [0.0, 2.0]
    assert m.kp.tolist() == [3.0, 7.0] and m.kd.tolist() == [1.0, 1.0]
    assert m.effort_limit[1] == 5.0 and m.armature[0] == 0.5


@pytest.mark.parametrize("name", ["ur5", "solo12"])
def test_chart_round_trip_and_start_identity(name):
    model = RobotModel.from_config(name)
    rng = np.random.default_rng(4)
    q0, v, a = model.random_state(rng)
    x0, xd0, xdd0 = model.pin_to_chart(q0, q0, v, a)
    assert np.max(np.abs(x0)) <= 1e-15  # the chart is centred on q0
    assert np.max(np.abs(xd0 - v)) <= 1e-14  # J(0) = I: chart velocity = Pinocchio velocity
    x = 0.3 * rng.normal(size=model.nv)
    xd, xdd = rng.normal(size=model.nv), rng.normal(size=model.nv)
    q, vv, aa = model.chart_to_pin(q0, x, xd, xdd)
    x2, xd2, xdd2 = model.pin_to_chart(q0, q, vv, aa)
    # a handful of trigonometric evaluations and 3x3 solves: 1e-12 absolute
    assert np.max(np.abs(x2 - x)) <= 1e-12
    assert np.max(np.abs(xd2 - xd)) <= 1e-12
    assert np.max(np.abs(xdd2 - xdd)) <= 1e-12


def test_freeflyer_chart_is_consistent_with_pinocchio_kinematics():
    """Along x(t) with x_dot = v, Pinocchio's v and a equal finite differences on the manifold."""
    model = RobotModel.from_config("solo12")
    pm = model.pin_model
    rng = np.random.default_rng(6)
    q0, _, _ = model.random_state(rng)
    c = rng.normal(size=(3, model.nv))

    def x_of(t):
        return c[0] * t + c[1] * t**2 + c[2] * t**3

    def xd_of(t):
        return c[0] + 2 * c[1] * t + 3 * c[2] * t**2

    def xdd_of(t):
        return 2 * c[1] + 6 * c[2] * t

    t, h = 0.2, 1e-4
    q, v, a = model.chart_to_pin(q0, x_of(t), xd_of(t), xdd_of(t))
    qp = model.chart_to_pin(q0, x_of(t + h))[0]
    qm = model.chart_to_pin(q0, x_of(t - h))[0]
    v_fd = (pin.difference(pm, qm, qp)) / (2 * h)
    vp = model.chart_to_pin(q0, x_of(t + h), xd_of(t + h))[1]
    vm = model.chart_to_pin(q0, x_of(t - h), xd_of(t - h))[1]
    a_fd = (vp - vm) / (2 * h)
    # central differences, h = 1e-4: truncation ~h^2 |x'''| ~ 1e-7, round-off ~1e-12
    assert np.max(np.abs(v_fd - v)) <= 1e-6 * max(1.0, np.max(np.abs(v)))
    assert np.max(np.abs(a_fd - a)) <= 1e-6 * max(1.0, np.max(np.abs(a)))
    J = model.chart_velocity_jacobian(x_of(t))
    assert np.max(np.abs(J @ xd_of(t) - v)) <= 1e-14 * max(1.0, np.max(np.abs(v)))


# ----------------------------------------------------------------------------------------
# joints outside the aligned-axis family
# ----------------------------------------------------------------------------------------
_LINKS = (
    '<link name="base"/>'
    '<link name="l1"><inertial><origin xyz="0.1 0.2 0.3"/><mass value="1.2"/>'
    '<inertia ixx="0.02" iyy="0.03" izz="0.04" ixy="0.001" ixz="0" iyz="0.002"/></inertial></link>'
    '<link name="l2"><inertial><origin xyz="0.3 0 0.1"/><mass value="0.7"/>'
    '<inertia ixx="0.01" iyy="0.02" izz="0.015" ixy="0" ixz="0.001" iyz="0"/></inertial></link>')
_LIMIT = '<limit lower="-100" upper="100" effort="10" velocity="100"/>'


def _tilted_urdf(first_kind, mimic=""):
    lim = "" if first_kind == "continuous" else _LIMIT
    return (f'<robot name="tilted">{_LINKS}'
            f'<joint name="j1" type="{first_kind}"><parent link="base"/><child link="l1"/>'
            f'<axis xyz="0 0.6 0.8"/>{lim}</joint>'
            '<joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>'
            f'<origin xyz="0.2 0.1 0.4"/><axis xyz="0.48 0.6 0.64"/>{_LIMIT}{mimic}</joint>'
            '</robot>')


def test_tilted_continuous_joint_predicts_like_its_revolute_twin():
    """A continuous joint on a tilted axis (Pinocchio's unbounded unaligned revolute).

    Reference: the same URDF with the joint revolute (wide limits: identical dynamics, angle
    coordinates) integrated by SciPy DOP853 at 1e-12 on ``pin.aba``. The free motion carries
    the continuous joint past +pi, so the (cos, sin) chart wraps during the run.
    """
    from dynamic_predictor.predictor import Predictor
    from dynamic_predictor.reference.aba import simulate_aba

    cont = RobotModel.from_urdf(_tilted_urdf("continuous"))
    twin = RobotModel.from_urdf(_tilted_urdf("revolute"))
    assert (cont.nq, cont.nv) == (3, 2) and [j.kind for j in cont.joints] == ["continuous",
                                                                             "revolute"]
    th0, v0 = np.array([0.4, -0.7]), np.array([1.5, -2.0])
    times = np.linspace(0.0, 1.0, 11)
    ref = simulate_aba(twin.pin_model, th0, v0, times)
    assert ref.success and ref.q[-1, 0] > np.pi       # the continuous angle wraps
    traj = Predictor(cont).predict(np.array([np.cos(th0[0]), np.sin(th0[0]), th0[1]]), v0, 1.0)
    assert traj.success
    q, v = traj.at(times)
    eq, ev = traj.error_at(times)
    angle = np.stack([np.arctan2(q[:, 1], q[:, 0]), q[:, 2]], axis=1)
    dq = (angle - ref.q + np.pi) % (2 * np.pi) - np.pi
    true_q = np.abs(dq).max(axis=1)
    true_v = np.abs(v - ref.v).max(axis=1)
    # default tolerances rtol 1e-6 / atol 1e-8 over 1 s of free motion: measured 9e-9 in q
    assert true_q.max() < 1e-6 and true_v.max() < 1e-5
    # the estimate is calibrated here too (the reference's own error is ~1e-12)
    judged = true_q > 1e-10
    assert judged.any() and np.all(true_q[judged] <= 3.0 * eq[judged])
    assert np.all(true_v[judged] <= 3.0 * ev[judged])


def test_mimic_joints_are_refused(tmp_path):
    xml = _tilted_urdf("revolute", mimic='<mimic joint="j1" multiplier="2" offset="0"/>')
    with pytest.raises(ValueError, match="'j2' mimics 'j1'"):
        RobotModel.from_urdf(xml)
    path = tmp_path / "mimic.urdf"
    path.write_text(xml)
    with pytest.raises(ValueError, match="mimic joints are not supported"):
        RobotModel.from_urdf(str(path))
    # a Pinocchio model parsed with its mimic support is refused as well
    with pytest.raises(ValueError, match="'j2' is a mimic joint"):
        RobotModel(pin.buildModelFromXML(xml, mimic=True))


def test_model_without_moving_joints_gets_a_clear_error():
    from dynamic_predictor.predictor import Predictor

    xml = ('<robot name="statue"><link name="base"/><link name="arm"><inertial><mass value="1"/>'
           '<inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>'
           '<joint name="weld" type="fixed"><parent link="base"/><child link="arm"/></joint>'
           '</robot>')
    model = RobotModel.from_urdf(xml)
    assert model.nv == 0
    with pytest.raises(ValueError, match="no moving joint"):
        Predictor(model)
