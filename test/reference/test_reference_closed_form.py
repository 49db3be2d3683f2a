# SPDX-License-Identifier: Apache-2.0
"""Both references against closed-form solutions and conservation laws.

Closed forms (written from the equations of motion, not from either reference):
* a prismatic spring-mass-damper joint under a sinusoidal force (no gravity),
* a revolute joint about the vertical axis (gravity does no work) with spring + PD actuator
  tracking a sinusoid (linear ODE, exact solution), with the COM off the axis (parallel axis),
* a free-floating axisymmetric rigid body: torque-free precession of the body angular velocity,
  conserved world angular momentum, parabolic free fall of the COM.
Conservation: solo12 free-floating (internal torques and springs only): centroidal angular
momentum constant, linear momentum = m g t; ur5 with gravity and undamped springs: energy.
"""

import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor.reference import (MujocoRobot, Sinusoid, chain_urdf, get_case,
                                         load_pinocchio, simulate_aba, simulate_mujoco)


def linear_oscillator(m, c, k, f0, fs, fc, w, x0, v0, t):
    """Exact solution of m x'' + c x' + k x = f0 + fs sin(w t) + fc cos(w t) (underdamped)."""
    t = np.asarray(t, float)
    # particular solution X sin + Y cos + f0 / k
    mat = np.array([[k - m * w * w, -c * w], [c * w, k - m * w * w]])
    x_s, y_c = np.linalg.solve(mat, [fs, fc])
    xp0, vp0 = y_c + f0 / k, x_s * w
    wn = np.sqrt(k / m)
    zeta = c / (2 * np.sqrt(k * m))
    assert zeta < 1
    wd = wn * np.sqrt(1 - zeta ** 2)
    s = -zeta * wn
    c1 = x0 - xp0
    c2 = (v0 - vp0 - s * c1) / wd
    e = np.exp(s * t)
    x = e * (c1 * np.cos(wd * t) + c2 * np.sin(wd * t)) + x_s * np.sin(w * t) \
        + y_c * np.cos(w * t) + f0 / k
    v = e * ((s * c1 + wd * c2) * np.cos(wd * t) + (s * c2 - wd * c1) * np.sin(wd * t)) \
        + x_s * w * np.cos(w * t) - y_c * w * np.sin(w * t)
    return x, v


SLIDER = chain_urdf('slider', [dict(type='prismatic', axis=(1, 0, 0), mass=2.0,
                                    inertia=(1e-3, 1e-3, 1e-3))])
M, K, D, F, W = 2.0, 50.0, 0.3, 1.5, 3.0
X0, V0 = 0.1, -0.2
T_SL = np.linspace(0.0, 1.0, 11)


def _slider_torque(t):
    return np.array([F * np.sin(W * t)])


def test_slider_scipy_matches_closed_form():
    model = load_pinocchio(SLIDER)
    model.gravity.linear[:] = 0.0
    xe, ve = linear_oscillator(M, D, K, 0.0, F, 0.0, W, X0, V0, T_SL)
    for method in ('DOP853', 'Radau'):
        res = simulate_aba(model, [X0], [V0], T_SL, torque=_slider_torque,
                           springs=dict(k=K, d=D), method=method)
        assert res.success
        # rtol = atol = 1e-12 local tolerance, ~50 steps over 1 s (about one period, no
        # sensitivity growth): measured 5e-13 (DOP853) and 9e-14 (Radau) in x, 3e-12 / 3e-13
        # in v (|v| ~ 1.7): 2e-11 is 4-40x above that and far below any modelling error
        np.testing.assert_allclose(res.q[:, 0], xe, rtol=0, atol=2e-11)
        np.testing.assert_allclose(res.v[:, 0], ve, rtol=0, atol=2e-11)
        # acceleration obeys the ODE at the samples
        a_exact = (F * np.sin(W * T_SL) - K * res.q[:, 0] - D * res.v[:, 0]) / M
        np.testing.assert_allclose(res.a[:, 0], a_exact, rtol=0, atol=1e-12)  # round-off


def test_slider_mujoco_rk4_is_fourth_order_and_richardson_exact():
    robot = MujocoRobot(SLIDER, gravity=(0, 0, 0))
    xe, ve = linear_oscillator(M, D, K, 0.0, F, 0.0, W, X0, V0, T_SL)
    errs = []
    for dt in (4e-3, 2e-3, 1e-3):
        res = simulate_mujoco(robot, [X0], [V0], T_SL, dt=dt, torque=_slider_torque,
                              springs=dict(k=K, d=D))
        assert res.success
        errs.append(max(np.max(np.abs(res.q[:, 0] - xe)), np.max(np.abs(res.v[:, 0] - ve))))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    # RK4 with the torque evaluated at the stage times: error ratio 2^4 = 16 per halving
    # (measured 16.1-16.3); a torque held over the step would give ratio ~2 (first order)
    assert np.all((ratios > 13) & (ratios < 19)), (errs, ratios)
    rich = simulate_mujoco(robot, [X0], [V0], T_SL, dt=1e-3, torque=_slider_torque,
                           springs=dict(k=K, d=D), richardson=True)
    # Richardson of dt = 1e-3 and 2e-3: measured 1e-14 in x (5th order, error ratio 32)
    np.testing.assert_allclose(rich.q[:, 0], xe, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rich.v[:, 0], ve, rtol=0, atol=1e-11)  # |v| ~ 1.7, ~10x x's
    # the error estimate of the plain dt = 1e-3 run is of the right size (within 10x)
    assert errs[-1] / 10 < rich.error_estimate.max() < errs[-1] * 10


# revolute joint about z, COM off-axis by (0.1, 0.05): I = Izz + m (cx^2 + cy^2)
ROTOR_M, ROTOR_IZZ, ROTOR_COM = 1.5, 0.02, (0.1, 0.05, 0.2)
ROTOR = chain_urdf('rotor', [dict(type='revolute', axis=(0, 0, 1), mass=ROTOR_M,
                                  com=ROTOR_COM, inertia=(0.03, 0.04, ROTOR_IZZ))])


def test_spring_plus_pd_revolute_closed_form_both_references():
    inertia = ROTOR_IZZ + ROTOR_M * (ROTOR_COM[0] ** 2 + ROTOR_COM[1] ** 2)
    k, d, q_rest = 30.0, 0.2, 0.3
    kp, kd, c0, amp, w, tau_ff = 10.0, 0.5, 0.1, 0.4, 4.0, 0.05
    q_des = Sinusoid([c0], [amp], [w], [0.0])
    springs = dict(k=k, d=d, q_rest=q_rest)
    actuator = dict(kp=kp, kd=kd, q_des=q_des, v_des=q_des.derivative(), tau_ff=tau_ff)
    q0, v0 = -0.2, 0.7
    t = np.linspace(0.0, 1.0, 21)
    # I th'' + (d + kd) th' + (k + kp) th = k q_rest + kp c0 + tau_ff + kp A sin + kd A w cos
    xe, ve = linear_oscillator(inertia, d + kd, k + kp, k * q_rest + kp * c0 + tau_ff,
                               kp * amp, kd * amp * w, w, q0, v0, t)
    model = load_pinocchio(ROTOR)  # gravity -z: does no work about a vertical axis
    res = simulate_aba(model, [q0], [v0], t, springs=springs, actuator=actuator)
    # as in test_slider_scipy_matches_closed_form, relative to the scale of each signal
    # (|v| reaches 10 rad/s here: measured 2.6e-11 abs = 2.6e-12 relative in v)
    np.testing.assert_allclose(res.q[:, 0], xe, rtol=0, atol=2e-11)
    np.testing.assert_allclose(res.v[:, 0], ve, rtol=0, atol=2e-11 * np.max(np.abs(ve)))
    tau_act = tau_ff + kp * (q_des(t) - res.q[:, 0]) + kd * (amp * w * np.cos(w * t)
                                                             - res.v[:, 0])
    np.testing.assert_allclose(res.tau_actuator[:, 0], tau_act, rtol=0,
                               atol=1e-13)  # same formula, round-off
    robot = MujocoRobot(ROTOR)
    mj = simulate_mujoco(robot, [q0], [v0], t, dt=5e-4, springs=springs, actuator=actuator,
                         richardson=True)
    # plain RK4 errors measured (q, v): dt = 1e-3: 4.9e-9, 1.7e-7; 5e-4: 3.1e-10, 1.0e-8
    # (ratio 16: 4th order). Richardson of 5e-4 / 1e-3 improves ~32x (5th order): expect
    # ~1e-11 in q and ~5e-10 in v (v reaches 10 rad/s); measured 4.6e-12 and 1.6e-10
    np.testing.assert_allclose(mj.q[:, 0], xe, rtol=0, atol=5e-11)
    np.testing.assert_allclose(mj.v[:, 0], ve, rtol=0, atol=2.5e-9)


def _top_urdf(mass, i1, i3):
    return (f'<robot name="top"><link name="body"><inertial><origin xyz="0 0 0" rpy="0 0 0"/>'
            f'<mass value="{mass}"/><inertia ixx="{i1}" ixy="0" ixz="0" iyy="{i1}" iyz="0" '
            f'izz="{i3}"/></inertial></link></robot>')


@pytest.mark.parametrize('engine', ['scipy', 'mujoco'])
def test_free_axisymmetric_body_torque_free(engine):
    i1, i3, mass = 0.3, 0.1, 2.0
    urdf = _top_urdf(mass, i1, i3)
    quat0 = np.array([0.1, -0.3, 0.2, 0.9])
    quat0 /= np.linalg.norm(quat0)
    w0 = np.array([1.2, -0.7, 3.0])  # body frame
    vlin0 = np.array([0.3, -0.1, 0.4])  # body frame (Pinocchio convention)
    q0 = np.concatenate([[0.1, 0.2, 0.3], quat0])
    v0 = np.concatenate([vlin0, w0])
    t = np.linspace(0.0, 1.0, 11)
    g = np.array([0.0, 0.0, -9.81])
    if engine == 'scipy':
        res = simulate_aba(load_pinocchio(urdf, True), q0, v0, t)
        # rtol 1e-12 over ~25 steps; quaternion norm drift is integration error only
        # (measured 2.9e-15)
        assert res.quat_norm_error < 1e-11
        tol = 1e-10  # measured 1.5e-12 (position), 6e-15 (w); ~70x margin on the largest
    else:
        res = simulate_mujoco(MujocoRobot(urdf, True), q0, v0, t, dt=1e-3, richardson=True)
        # Richardson dt = 1e-3 with |w| ~ 3.3 rad/s, (h w)^5 ~ 4e-13 per step; the COM
        # parabola is integrated exactly by RK4; measured 3e-14 (position), 9e-15 (w)
        tol = 1e-11
    assert res.success
    # body angular velocity: w3 constant, (w1, w2) rotates at Omega = (i3 - i1) / i1 * w3
    omega = (i3 - i1) / i1 * w0[2]
    w_perp = w0[0] + 1j * w0[1]
    we = w_perp * np.exp(1j * omega * t)
    np.testing.assert_allclose(res.v[:, 3], we.real, rtol=0, atol=tol)
    np.testing.assert_allclose(res.v[:, 4], we.imag, rtol=0, atol=tol)
    np.testing.assert_allclose(res.v[:, 5], w0[2], rtol=0, atol=tol)
    # world angular momentum R I w is constant (checks the orientation itself)
    inertia = np.diag([i1, i1, i3])
    rot = [pin.XYZQUATToSE3(q[:7]).rotation for q in res.q]
    mom = np.array([r @ inertia @ w for r, w in zip(rot, res.v[:, 3:6])])
    np.testing.assert_allclose(mom, np.broadcast_to(mom[0], mom.shape), rtol=0, atol=tol)
    # COM (= base origin) in free fall: p0 + R0 v0 t + g t^2 / 2
    pdot0 = rot[0] @ vlin0
    pe = q0[:3] + np.outer(t, pdot0) + 0.5 * np.outer(t ** 2, g)
    np.testing.assert_allclose(res.q[:, :3], pe, rtol=0, atol=tol)


@pytest.mark.parametrize('engine', ['scipy', 'mujoco'])
def test_solo12_free_floating_momentum(engine):
    case = get_case('solo12_k1e4')
    model = case.pinocchio_model()
    data = model.createData()
    mass = pin.computeTotalMass(model)
    t = np.linspace(0.0, 0.2, 11)
    # internal torques + stiff springs; gravity (0, 0, -9.81): free fall
    if engine == 'scipy':
        res = case.run_aba(t)
        # Runge-Kutta methods conserve linear invariants exactly; angular momentum drifts
        # only at the tolerance level. Measured 7e-15 (|h_lin| up to 4.7), 2e-16 (angular)
        tol = 1e-11
    else:
        res = case.run_mujoco(t, dt=2e-5)
        # plain RK4 at dt = 2e-5: same reasoning; measured 6e-14 (linear), 5e-15 (angular)
        tol = 1e-11
    assert res.success
    h = [pin.computeCentroidalMomentum(model, data, q, v) for q, v in zip(res.q, res.v)]
    lin = np.array([x.linear for x in h])
    ang = np.array([x.angular for x in h])
    g = model.gravity.linear
    np.testing.assert_allclose(lin, lin[0] + mass * np.outer(t, g), rtol=0, atol=tol)
    np.testing.assert_allclose(ang, np.broadcast_to(ang[0], ang.shape), rtol=0, atol=tol)


@pytest.mark.parametrize('engine', ['scipy', 'mujoco'])
def test_ur5_energy_conserved_with_undamped_springs(engine):
    case = get_case('ur5_k1e4')
    case.torque = None
    case.springs = dict(k=100.0, d=0.0, q_rest=case.springs['q_rest'])
    model = case.pinocchio_model()
    data = model.createData()
    t = np.linspace(0.0, 1.0, 21)
    if engine == 'scipy':
        res = case.run_aba(t)
        tol = 1e-11  # DOP853 rtol 1e-12 over ~300 steps; measured relative drift 1.8e-14
    else:
        res = case.run_mujoco(t, dt=1e-4)
        # RK4 dt = 1e-4 (h w < 0.01 for w ~ 80 rad/s): measured relative drift 1.7e-14
        tol = 1e-11
    assert res.success
    q_rest = case.springs['q_rest']
    energy = []
    for q, v in zip(res.q, res.v):
        kin = pin.computeKineticEnergy(model, data, q, v)
        pot = pin.computePotentialEnergy(model, data, q)
        energy.append(kin + pot + 0.5 * 100.0 * np.sum((q - q_rest) ** 2))
    energy = np.array(energy)
    scale = np.max(np.abs(energy)) + 1.0
    assert np.max(np.abs(energy - energy[0])) / scale < tol


@pytest.mark.parametrize('engine', ['scipy', 'mujoco'])
def test_free_body_base_wrench_in_body_frame(engine):
    """A full-nv torque acts on the base as a body-frame wrench (Pinocchio convention)."""
    mass, i1, i3 = 2.0, 0.3, 0.1
    urdf = _top_urdf(mass, i1, i3)
    quat0 = np.array([0.3, 0.1, -0.2, 0.9])
    quat0 /= np.linalg.norm(quat0)
    q0 = np.concatenate([[0.0, 0.0, 1.0], quat0])
    v0 = np.zeros(6)
    f_body = np.array([1.0, -2.0, 0.5])
    tau_z = 0.03  # body-z torque: rotation about the fixed body axis z, alpha = tau / i3

    def wrench(t):
        return np.concatenate([f_body, [0.0, 0.0, tau_z]])

    t = np.linspace(0.0, 0.5, 6)
    if engine == 'scipy':
        res = simulate_aba(load_pinocchio(urdf, True), q0, v0, t, torque=wrench)
        # rtol = atol = 1e-12 on a smooth motion; measured 1.4e-11 m (position), 1e-15 (rotation)
        tol = 1e-10
    else:
        res = simulate_mujoco(MujocoRobot(urdf, True), q0, v0, t, dt=1e-3, torque=wrench,
                              richardson=True)
        # Richardson dt = 1e-3; the motion is polynomial/slow (|w| < 0.2 rad/s): measured 1.4e-15
        tol = 1e-12
    assert res.success
    # rotation about body z with angle theta = alpha t^2 / 2 (no gyroscopic torque: w || z)
    alpha = tau_z / i3
    theta = 0.5 * alpha * t ** 2
    np.testing.assert_allclose(res.v[:, 5], alpha * t, rtol=0, atol=tol)
    np.testing.assert_allclose(res.v[:, 3:5], 0.0, rtol=0, atol=tol)
    for j in range(len(t)):
        rz = pin.AngleAxis(theta[j], np.array([0.0, 0.0, 1.0])).toRotationMatrix()
        rot = pin.XYZQUATToSE3(res.q[j]).rotation
        np.testing.assert_allclose(rot, pin.Quaternion(quat0).toRotationMatrix() @ rz, rtol=0,
                                   atol=tol)
    # world force R(t) f_body with R(t) = R0 Rz(theta): integrate m p'' = R f + m g exactly by
    # quadrature (Fresnel-type integrals) with scipy.integrate.quad at tight tolerance
    from scipy.integrate import quad
    rot0 = pin.Quaternion(quat0).toRotationMatrix()
    g = np.array([0.0, 0.0, -9.81])

    def world_force(s, k):
        c, sn = np.cos(0.5 * alpha * s * s), np.sin(0.5 * alpha * s * s)
        rz = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        return (rot0 @ rz @ f_body)[k] / mass

    def integrand(s, tj, k):
        return (tj - s) * world_force(s, k)

    for j, tj in enumerate(t):
        # p(t) = p0 + g t^2 / 2 + int_0^t (t - s) F(s) / m ds
        pe = q0[:3] + 0.5 * g * tj ** 2 + np.array(
            [quad(integrand, 0.0, tj, args=(tj, k), epsabs=1e-14, epsrel=1e-14)[0]
             for k in range(3)])
        np.testing.assert_allclose(res.q[j, :3], pe, rtol=0, atol=tol)
