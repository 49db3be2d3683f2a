# SPDX-License-Identifier: Apache-2.0
"""The contact references: configs, MuJoCo sites and callback, scenarios.

Cheap checks (seconds). The committed reference data are tested in
test_contact_reference_data.py, the bags in test_contact_reference_bags.py.
"""

import struct

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor import RobotModel
from dynamic_predictor.model.contact import contact_generalized_force, contact_point_states
from dynamic_predictor.reference import robots_dir
from dynamic_predictor.reference.contact_cases import (GO2_STAND, SOLO12_STAND, TROT_CYCLES,
                                                       TROT_LIFT, TROT_PERIOD, TROT_START,
                                                       contact_case_names, get_contact_case,
                                                       trot_setpoints)
from dynamic_predictor.reference.contact_reference import (MujocoContactRobot,
                                                           command_segments,
                                                           fixed_frame_placement)
from dynamic_predictor.reference.urdf_tools import strip_urdf

# config, standing pose, foot mesh, sphere centre in the foot frame (m), radius (m), and how
# far the mesh's lowest point may be from the contact point: solo12's foot is a wheel of
# radius 0.016 about the frame origin (exact up to the mesh facets, 1e-5 m); go2's hull is
# fitted by a sphere only to 3 mm.
FEET = {
    'solo12_ground': (SOLO12_STAND, 'solo_description/meshes/stl/with_foot/solo_foot.stl',
                      (0.0, 0.0, 0.0), 0.016, 1e-5),
    'go2_ground': (GO2_STAND, 'go2_description/collisions/foot_convex.stl',
                   (-0.0023, 0.0, -0.0003), 0.023, 3e-3),
}


def _stl_vertices(path):
    data = path.read_bytes()
    (n,) = struct.unpack_from('<I', data, 80)
    rec = np.frombuffer(data, dtype=np.dtype([('n', '<3f4'), ('v', '<9f4'), ('a', '<u2')]),
                        count=n, offset=84)
    return rec['v'].reshape(-1, 3).astype(float)


def _standing_q(model, pose):
    q = pin.neutral(model.pin_model)
    q[[j.idx_q for j in model.joints]] = pose
    return q


@pytest.mark.parametrize('config', sorted(FEET))
def test_contact_points_are_the_foot_sphere_bottom_in_the_standing_pose(config):
    pose, mesh, centre, radius, mesh_tol = FEET[config]
    model = RobotModel.from_config(config)
    assert len(model.contact.points) == 4
    assert 1e4 <= model.contact.params.stiffness <= 1e6
    q = _standing_q(model, pose)
    p, _ = contact_point_states(model, q, np.zeros(model.nv))
    pm, data = model.pin_model, model.pin_model.createData()
    pin.framesForwardKinematics(pm, data, q)
    verts = _stl_vertices(robots_dir() / mesh)
    for i, pt in enumerate(model.contact.points):
        oMf = data.oMf[pm.getFrameId(pt.frame)]
        bottom = oMf.translation + oMf.rotation @ np.asarray(centre) - [0.0, 0.0, radius]
        np.testing.assert_allclose(p[i], bottom, atol=1e-8)  # offsets are given to 1e-9 m
        lowest = np.min((verts @ oMf.rotation.T + oMf.translation)[:, 2])
        assert abs(lowest - p[i, 2]) < mesh_tol, (pt.frame, lowest, p[i, 2])


def test_fixed_frame_placement_walks_fixed_joints():
    model = RobotModel.from_config('solo12_ground')
    xml = strip_urdf(model.source)
    link, rot, pos = fixed_frame_placement(xml, 'FL_FOOT')
    assert link == 'FL_LOWER_LEG'
    np.testing.assert_array_equal(rot, np.eye(3))
    np.testing.assert_allclose(pos, [0.0, 0.008, -0.16])  # FL_ANKLE origin in the URDF
    assert fixed_frame_placement(xml, 'FL_ANKLE')[0] == 'FL_LOWER_LEG'
    with pytest.raises(ValueError):
        fixed_frame_placement(xml, 'FL_KFE')


@pytest.mark.parametrize('config', sorted(FEET))
def test_mujoco_contact_force_equals_pinocchio_jacobian_transpose(config):
    """MuJoCo sites + mj_jacSite vs plain Pinocchio: an independent check of sum J^T f."""
    model = RobotModel.from_config(config)
    robot = MujocoContactRobot(model.source, model.contact, True, gravity=model.gravity,
                               joint_names=model.joint_names)
    rng = np.random.default_rng(8)
    for _ in range(5):
        q = pin.randomConfiguration(model.pin_model, -np.ones(model.nq), np.ones(model.nq))
        v = rng.normal(size=model.nv)
        p, _ = contact_point_states(model, q, v)
        q[2] -= p[:, 2].max() + 2e-4  # every foot in contact
        p, pdot = contact_point_states(model, q, v)
        d = robot.data
        d.qpos[:], d.qvel[:] = robot.to_mujoco(q, v)
        mujoco.mj_kinematics(robot.model, d)
        mujoco.mj_comPos(robot.model, d)
        p_mj, pdot_mj = robot.point_states()
        # positions/velocities of order 1: round-off level
        np.testing.assert_allclose(p_mj, p, rtol=0, atol=1e-14)
        np.testing.assert_allclose(pdot_mj, pdot, rtol=0, atol=1e-13)
        ref = contact_generalized_force(model, q, v)
        got = robot.contact_generalized_force(q, v)
        assert np.max(np.abs(got - ref)) < 1e-13 * np.max(np.abs(ref)), (got - ref)


def test_mujoco_passive_force_is_the_contact_only():
    """MuJoCo's own passive forces are zero (springs/dampers zeroed, flags enabled)."""
    model = RobotModel.from_config('solo12_ground')
    robot = MujocoContactRobot(model.source, model.contact, True, gravity=model.gravity,
                               joint_names=model.joint_names)
    m, d = robot.model, robot.data
    flags = int(mujoco.mjtDisableBit.mjDSBL_SPRING | mujoco.mjtDisableBit.mjDSBL_DAMPER)
    assert m.opt.disableflags & flags == 0
    assert m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    d.qpos[:], d.qvel[:] = robot.to_mujoco(_standing_q(model, SOLO12_STAND),
                                           np.random.default_rng(1).normal(size=model.nv))
    prev = mujoco.get_mjcb_passive()
    mujoco.set_mjcb_passive(None)
    try:
        mujoco.mj_forward(m, d)
    finally:
        mujoco.set_mjcb_passive(prev)
    assert np.all(d.qfrc_passive == 0.0)
    assert d.ncon == 0


def test_command_segments_hold_each_sample():
    case = get_contact_case('solo12_trot')
    segs = command_segments(case.command, 0.0, 0.0105)
    assert [k for _, _, k in segs] == list(range(11))
    assert segs[0][:2] == (0.0, 0.001) and segs[-1][1] == 0.0105


@pytest.mark.parametrize('name', contact_case_names())
def test_case_commands(name):
    case = get_contact_case(name)
    model = case.robot_model()
    cmd = case.command
    rate = case.params['command_rate']
    assert len(cmd.times) == round(case.duration * rate)
    np.testing.assert_allclose(np.diff(cmd.times), 1.0 / rate, rtol=1e-9)
    iv = [j.idx_v for j in model.joints]
    np.testing.assert_array_equal(cmd.kp, np.broadcast_to(model.kp[iv], cmd.kp.shape))
    np.testing.assert_array_equal(cmd.kd, np.broadcast_to(model.kd[iv], cmd.kd.shape))
    assert np.all(np.abs(cmd.tau_ff) < model.effort_limit[iv])
    # released above the ground at rest, base level
    p, _ = contact_point_states(model, case.q0, case.v0)
    assert np.all(p[:, 2] > 0.0) and np.min(p[:, 2]) == pytest.approx(
        case.params['clearance'], abs=1e-12)
    np.testing.assert_array_equal(case.q0[3:7], [0.0, 0.0, 0.0, 1.0])
    assert not np.any(case.v0)
    if name.endswith('stand'):
        assert np.all(cmd.q_des == cmd.q_des[0]) and not np.any(cmd.v_des)


def test_trot_setpoints():
    case = get_contact_case('solo12_trot')
    model = case.robot_model()
    names = model.joint_names
    # v_des is the derivative of q_des. Central differences: error h^2 q''' / 6 inside a
    # swing (< 1e-9), but where a swing starts or ends q'' jumps (by 2 pi^2 (2/T)^2 A ~ 60
    # rad/s^2 on KFE) and the error is up to h/2 times that jump: 3e-6 at h = 1e-7.
    t = np.linspace(TROT_START, TROT_START + TROT_CYCLES * TROT_PERIOD, 997)[1:-1]
    h = 1e-7
    qp, _ = trot_setpoints(model, t + h)
    qm, _ = trot_setpoints(model, t - h)
    _, vd = trot_setpoints(model, t)
    np.testing.assert_allclose((qp - qm) / (2 * h), vd, atol=1e-5)
    # pairs swing alternately, never together; feet lift by the hip/knee flexion pattern
    q, _ = trot_setpoints(model, np.linspace(0.0, case.duration, 2201))
    lift = {leg: np.abs(q[:, names.index(f'{leg}_HFE')] - q[0, names.index(f'{leg}_HFE')])
            for leg in ('FL', 'FR', 'HL', 'HR')}
    np.testing.assert_allclose(lift['FL'], lift['HR'], atol=1e-15)
    np.testing.assert_allclose(lift['FR'], lift['HL'], atol=1e-15)
    assert not np.any((lift['FL'] > 1e-9) & (lift['FR'] > 1e-9))
    assert max(lift['FL']) == pytest.approx(TROT_LIFT, rel=1e-4)
    kfe = q[:, names.index('FL_KFE')] - q[0, names.index('FL_KFE')]
    np.testing.assert_allclose(kfe, -2.0 * (q[:, names.index('FL_HFE')] - q[0, 1]),
                               atol=1e-15)
    # the schedule carries the set points at its sample times
    qs, vs = trot_setpoints(model, case.command.times)
    np.testing.assert_array_equal(case.command.q_des, qs)
    np.testing.assert_array_equal(case.command.v_des, vs)


def test_mujoco_and_scipy_agree_over_touch_down():
    """Both references over the first 20 ms of solo12_stand (the feet touch down at ~7 ms).

    MuJoCo RK4 at dt = 1e-5 without Richardson (error ~5e-13 m, ~3e-9 m/s over the
    touch-down, see the convergence test) vs DOP853 at rtol = atol = 1e-11 (~1e-11): the
    bounds 1e-10 m / 1e-7 m/s leave > 30x.
    """
    case = get_contact_case('solo12_stand')
    model = case.robot_model()
    t = case.t_eval(1000.0, duration=0.02)
    mj = case.run_mujoco(t, dt=1e-5, model=model)
    dop = case.run_aba(t, model=model)
    assert mj.success and dop.success
    assert np.max(mj.extra['contact_force'][-1, :, 2]) > 1.0  # in contact at the end
    assert np.max(np.abs(mj.q - dop.q)) < 1e-10
    assert np.max(np.abs(mj.v - dop.v)) < 1e-7


@pytest.mark.parametrize('name', ['solo12_stand', 'go2_stand'])
def test_mujoco_rk4_converges_at_order_4_through_touch_down(name):
    """The Richardson extrapolation of the references assumes RK4's asymptotic regime.

    Over the first 20 ms (touch-down at ~5-7 ms, the contact force rising to 1.4x the weight
    within ~1 ms) the differences of dt = 4e-5, 2e-5, 1e-5 runs shrink by 2^4 = 16 (measured
    17.1 for both robots); 12..22 accepts order 4 and rejects order 3 (8) or 5 (32).
    """
    case = get_contact_case(name)
    model = case.robot_model()
    robot = case.mujoco_robot(model)
    t = case.t_eval(1000.0, duration=0.02)
    runs = [case.run_mujoco(t, dt=dt, model=model, robot=robot) for dt in (4e-5, 2e-5, 1e-5)]
    assert np.max(runs[-1].extra['contact_force'][-1, :, 2]) > 1.0  # touched down
    y = [np.concatenate([r.q, r.v], axis=1) for r in runs]
    ratio = np.max(np.abs(y[0] - y[1])) / np.max(np.abs(y[1] - y[2]))
    assert 12.0 < ratio < 22.0, ratio
