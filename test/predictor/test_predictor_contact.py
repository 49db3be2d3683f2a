# SPDX-License-Identifier: Apache-2.0
"""The Predictor with foot-ground contact, end to end.

* solo12 dropped 1 cm onto the ground, landing and standing under joint PD for 0.5 s: the
  adaptive HOP prediction agrees with SciPy's DOP853 (rtol 1e-10) on ``pinocchio.aba`` with
  ``tau += contact_generalized_force`` (the plain-Pinocchio contact reference);
* standing on stiff ground (1e5 and 1e6 N/m) after a small push: fixed HOP steps of 1, 2 and
  5 ms stay stable and accurate, while explicit RK4 at 5 ms diverges within a few steps.
"""

import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import solve_ivp

from dynamic_predictor.inputs import CommandSchedule
from dynamic_predictor.model import RobotModel
from dynamic_predictor.model.contact import (
    ContactModel,
    ContactParameters,
    ContactPoint,
    contact_generalized_force,
)
from dynamic_predictor.predictor import Predictor, PredictorConfig
from dynamic_predictor.reference.aba import quat_derivative, quat_to_matrix

FEET = ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT")
# crouched stance (HAA, HFE, KFE per leg; hind legs mirrored)
POSTURE = np.array([0.0, 0.8, -1.6] * 2 + [0.0, -0.8, 1.6] * 2)
KP, KD = 5.0, 0.2  # N m/rad, N m s/rad: soft joint PD holding the stance
DROP_HEIGHT = 0.01  # m, lowest foot above the ground at release


def _solo12(params):
    model = RobotModel.from_config("solo12")
    model.set_contact(ContactModel(points=tuple(ContactPoint(f) for f in FEET), params=params))
    return model


def _stance(model, clearance):
    """Stance configuration whose lowest foot is ``clearance`` above the ground (z = 0)."""
    pm = model.pin_model
    q = pin.neutral(pm)
    q[7:] = POSTURE
    data = pm.createData()
    pin.framesForwardKinematics(pm, data, q)
    q[2] = clearance - min(data.oMf[pm.getFrameId(f)].translation[2] for f in FEET)
    return q


def _command():
    n = len(POSTURE)
    return CommandSchedule.hold(POSTURE, np.zeros(n), np.zeros(n), np.full(n, KP),
                                np.full(n, KD))


def _aba_rhs(model):
    """d/dt (q, v) of the free-flyer with joint PD and contact, on pinocchio.aba.

    The quaternion is integrated raw (the exact flow preserves its norm) and normalised for
    the dynamics, as in dynamic_predictor.reference.aba.
    """
    pm = model.pin_model
    data = pm.createData()

    def rhs(_t, y):
        q = y[: pm.nq].copy()
        q[3:7] /= np.linalg.norm(q[3:7])
        v = y[pm.nq:]
        tau = np.zeros(pm.nv)
        tau[6:] = KP * (POSTURE - q[7:]) - KD * v[6:]
        tau += contact_generalized_force(model, q, v)
        dy = np.empty_like(y)
        dy[0:3] = quat_to_matrix(q[3:7]) @ v[:3]
        dy[3:7] = quat_derivative(y[3:7], v[3:6])
        dy[7: pm.nq] = v[6:]
        dy[pm.nq:] = pin.aba(pm, data, q, v, tau)
        return dy

    return rhs


def test_drop_and_stand_agrees_with_scipy_dop853():
    # the law's default parameters: k = 2e4 N/m, c = 40 N s/m, eps = 0.1 mm, mu = 0.8,
    # v_eps = 1 cm/s; impact at ~0.44 m/s, the normal transition lasts ~eps / 0.44 = 0.2 ms
    model = _solo12(ContactParameters())
    pm = model.pin_model
    q0 = _stance(model, DROP_HEIGHT)
    v0 = np.zeros(pm.nv)
    T = 0.5
    ts = np.linspace(0.0, T, 11)
    ref = solve_ivp(_aba_rhs(model), (0.0, T), np.r_[q0, v0], method="DOP853", rtol=1e-10,
                    atol=1e-12, t_eval=ts)
    assert ref.status == 0
    zs = ref.y[2]
    assert zs[-1] < zs[0] - DROP_HEIGHT  # landed (and the legs gave under the load)
    cfg = PredictorConfig(step=None, rtol=1e-9, atol=1e-11)
    traj = Predictor(model, cfg).predict(q0, v0, T, command=_command())
    assert traj.success, traj.message
    q, v = traj.at(ts)
    # measured: 2.2e-9 (q) and 5e-8 (v, peak velocities ~1 m/s); the HOP's local error
    # control at rtol 1e-9 accumulates over ~160 steps through the impact to a few 1e-9 in q
    # (velocities one order more: the impact decelerates at ~1e3 m/s^2 over 0.2 ms);
    # DOP853 at rtol 1e-10 contributes ~1e-10 (it differs from Radau by 2.6e-10 here).
    # The bounds are ~10x the measurement; a wrong contact term would be O(1e-2) or more.
    assert np.max(np.abs(q - ref.y[: pm.nq].T)) <= 2e-8
    assert np.max(np.abs(v - ref.y[pm.nq:].T)) <= 5e-7


def _rk4_diverges(rhs, y0, h, n_steps):
    """True if explicit RK4 with step h leaves every physical bound within n_steps."""
    y = y0.copy()
    for _ in range(n_steps):
        k1 = rhs(0.0, y)
        k2 = rhs(0.0, y + 0.5 * h * k1)
        k3 = rhs(0.0, y + 0.5 * h * k2)
        k4 = rhs(0.0, y + h * k3)
        y = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        if not np.all(np.isfinite(y)) or np.max(np.abs(y)) > RK4_BLOWUP:
            return True
    return False


RK4_BLOWUP = 1e6  # |state| beyond this (m, rad, m/s, rad/s): diverged
STATIC_DEPTH_RATIO = 30.0  # eps = static penetration / 30: deep in contact (x ~ 30)
PUSH = 1e-3  # m/s, downward base velocity added at the start: excites the contact modes


@pytest.mark.parametrize("stiffness", [1e5, 1e6])
def test_stiff_ground_large_fixed_steps_are_stable(stiffness):
    mass = pin.computeTotalMass(RobotModel.from_config("solo12").pin_model)
    static_depth = mass * 9.81 / (len(FEET) * stiffness)
    # v_eps = 0.1 m/s: with 1 cm/s the regularised Coulomb term's own analytic radius
    # (|v_t| ~ i v_eps) is crossed within a 5 ms step by the feet's slip transients and
    # Newton needs smaller steps there (an accuracy limit of the friction model, not a
    # stability one: the viscous friction rate mu k s / (v_eps m_foot) is ~1e3/s either way)
    params = ContactParameters(stiffness=stiffness, damping=40.0,
                               smoothing=static_depth / STATIC_DEPTH_RATIO, friction=0.8,
                               slip_velocity=0.1)
    model = _solo12(params)
    pm = model.pin_model
    cmd = _command()
    # settle on the ground (adaptive steps), then push the base down
    q_init = _stance(model, -static_depth)
    settle = Predictor(model, PredictorConfig(step=None, rtol=1e-8, atol=1e-10)).predict(
        q_init, np.zeros(pm.nv), 0.5, command=cmd)
    assert settle.success, settle.message
    _, q0, v0 = settle.final_state()
    v0 = v0.copy()
    v0[2] -= PUSH
    T = 0.2
    # accurate solution: adaptive HOP at rtol 1e-10 (validated against SciPy by the drop
    # test above)
    ref = Predictor(model, PredictorConfig(step=None, rtol=1e-10, atol=1e-12)).predict(
        q0, v0, T, command=cmd)
    assert ref.success, ref.message
    ts = np.linspace(0.0, T, 21)
    q_ref, v_ref = ref.at(ts)
    for h in (1e-3, 2e-3, 5e-3):
        traj = Predictor(model, PredictorConfig(step=h)).predict(q0, v0, T, command=cmd)
        assert traj.success, (h, traj.message)
        q, v = traj.at(ts)
        # the push's stiff contact oscillation (period 2 pi / omega ~ 1-5 ms, amplitude
        # ~PUSH in velocity) is not resolved by steps of 1-5 ms: the L-stable Pade (2, 3)
        # step damps it instead of blowing up, so the velocity error stays below a fraction
        # of PUSH while the mode lives (measured <= 1.7e-5 = 0.017 PUSH at h = 5 ms); the
        # positions and the final state, after the mode has decayed, are accurate
        # (measured <= 1.1e-7 in q and <= 1.5e-7 in v at t = T)
        err_v = np.max(np.abs(v - v_ref))
        assert np.max(np.abs(q - q_ref)) <= 1e-6, h
        assert err_v <= 0.1 * PUSH, h
        assert np.max(np.abs(v[-1] - v_ref[-1])) <= 2e-6, h
    # explicit RK4 at the largest step diverges (its stability limit |h lambda| < 2.8 is
    # exceeded by the stiff contact modes of this ground)
    assert _rk4_diverges(_aba_rhs(model), np.r_[q0, v0], 5e-3, int(T / 5e-3))
