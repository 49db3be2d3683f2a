# SPDX-License-Identifier: Apache-2.0
"""Foot-ground contact inside the compiled Taylor kernel.

The contact law is the one of ``dynamic_predictor/model/contact.py``. Checked here:

1. order 0 against plain Pinocchio: ``pin.rnea`` + springs/PD - ``contact_generalized_force``
   (``RobotModel.residual``) on solo12 and go2 with four feet in contact, in the air and at
   the smoothing transition, random states;
2. every order of the contact term ``-J^T f`` against an independent numpy computation
   (world-frame forward kinematics of the test reference ``test_kernel_taylor_reference``,
   the law written naively with the core's ``Jet`` exp/log/sqrt, generalized force as
   projections of moments on world joint axes), and orders 1-3 of the full residual
   against finite differences in time of the plain-Pinocchio residual along the trajectory;
3. the exact partial series (Dq, Dv) against central differences, and the frozen leading
   blocks against the exact ones;
4. the no-contact path is unchanged (bitwise) and contact changes are picked up.
"""

import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor.core import Jet
from dynamic_predictor.model import RobotModel, TaylorKernel, dense_sensitivities
from dynamic_predictor.model.contact import (
    ContactModel,
    ContactParameters,
    ContactPoint,
    contact_generalized_force,
    contact_point_states,
)
from test_kernel_taylor_reference import _tree, bmatmul, bsin_cos, skew, ucross, umul

FEET = {"solo12": ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"),
        "go2": ("FL_foot", "FR_foot", "RL_foot", "RR_foot")}
# a tilted ground and off-centre points exercise every component of the law
TILTED_NORMAL = (0.15, -0.1, 1.0)
POINT_OFFSET = 0.01  # m, scale of the random offsets of the points in their frames
LAW = dict(stiffness=1.0e5, damping=150.0, friction=0.8, slip_velocity=0.05)


def _place_ground(model, q, v, regime, rng, smoothing=None, frames=None):
    """Contact model whose plane puts the four feet of state (q, v) in ``regime``.

    ``contact``: every point at least 3 eps below the plane; ``air``: every point at least
    3 eps above (force ~ exp(-3) k eps, small but non-zero); ``transition``: eps equal to the
    spread of the point heights about the plane, so every x = delta / eps is O(1).
    """
    frames = FEET[model.name] if frames is None else frames
    pts = tuple(ContactPoint(f, tuple(POINT_OFFSET * rng.normal(size=3))) for f in frames)
    probe = ContactModel(points=pts, normal=TILTED_NORMAL)
    model.set_contact(probe)
    p, _ = contact_point_states(model, q, v)
    h = p @ np.array(probe.normal)
    if regime == "transition":
        height = float(np.mean(h))
        eps = smoothing or max(1e-4, float(np.max(np.abs(h - height))))
    else:
        eps = smoothing or 1e-3
        height = float(np.max(h) + 3 * eps) if regime == "contact" else float(np.min(h) - 3 * eps)
    params = ContactParameters(smoothing=eps, **LAW)
    model.set_contact(ContactModel(points=pts, params=params, height=height,
                                   normal=TILTED_NORMAL))
    return model


def _with_pd(model):
    """Springs/PD on a few joints, as in test_kernel_residual."""
    names = model.joint_names
    model.set_joint_spring(names[0], stiffness=1e3, damping=5.0, rest_position=0.1)
    model.set_actuator(names[-1], kp=200.0, kd=5.0)
    return model


@pytest.mark.parametrize("name", ["solo12", "go2"])
@pytest.mark.parametrize("regime", ["contact", "air", "transition"])
def test_order0_equals_pinocchio_with_contact(name, regime):
    rng = np.random.default_rng(80)
    model = _with_pd(RobotModel.from_config(name))
    kern = TaylorKernel(model)
    worst = 0.0
    for _ in range(5):
        q, v, a = model.random_state(rng)
        _place_ground(model, q, v, regime, rng)
        tau_ff = rng.normal(size=model.nv)
        _, xd, xdd = model.pin_to_chart(q, q, v, a)
        B = model.applied_torque_coefficients(0, tau_ff=tau_ff)
        E = kern.residual(q, np.zeros((1, model.nv)), np.vstack([xd, xdd]), B, order=0)
        ref = model.residual(q, v, a, tau_ff=tau_ff)  # includes -contact_generalized_force
        fc = contact_generalized_force(model, q, v)
        assert np.max(np.abs(fc)) > 1e-6  # the contact term is present in every regime
        worst = max(worst, np.max(np.abs(E[0] - ref)) / np.max(np.abs(ref)))
    # two O(n) recursions of the same quantities; the contact forces reach 1e4 N in contact
    # and enter through a chain of rotations: round-off, measured <= 4e-15
    assert worst <= 1e-13


# ------------------------------------------------------------------------------------------
# independent all-order reference of the contact term
# ------------------------------------------------------------------------------------------

def _jet(series):
    """Scalar Jet from a coefficient array (L,)."""
    return Jet(np.asarray(series, dtype=float))


def _reference_contact_term(model, q0, X, V, K):
    """Series (K+1, nv) of -J^T f along the chart trajectory, independently of the kernel.

    Forward kinematics as in ``test_kernel_taylor_reference.reference_residual`` (world
    rotation matrices, bivariate series in (t, s) with theta = theta0 + x(t) + s v(t), so the
    s-coefficient of a point's position is its velocity); the law with naive formulas on
    Jets (log(1 + exp(x)), 1 / (1 + exp(-x))); generalized force of a point force f at p on
    a chart joint with world axis a through o: a . ((p - o) x f) (revolute) or a . f.
    """
    from dynamic_predictor.model.chart import se3_from_freeflyer

    pm = model.pin_model
    contact = model.contact
    bodies = _tree(pm)
    nv, L, S2 = pm.nv, K + 1, 2
    Xp = np.zeros((L, nv))
    Vp = np.zeros((L, nv))
    Xp[: min(L, len(X))] = X[:L]
    Vp[: min(L, len(V))] = V[:L]
    Rw, pw = [], []
    for b in bodies:
        iv = b["iv"]
        th = np.zeros((S2, L))
        th[0] = Xp[:, iv]
        th[1] = Vp[:, iv]
        if b["iq"] is None:
            th0 = 0.0
        elif b.get("cont"):
            th0 = np.arctan2(q0[b["iq"] + 1], q0[b["iq"]])
        else:
            th0 = q0[b["iq"]]
        th0 += th[0, 0]
        th[0, 0] = 0.0
        if b["parent"] < 0:
            RP = np.zeros((3, 3, S2, L))
            RP[:, :, 0, 0] = np.eye(3)
            pP = np.zeros((3, S2, L))
        else:
            RP, pP = Rw[b["parent"]], pw[b["parent"]]
        Rpl, ppl = b["R"], b["p"]
        if b["ff"]:
            R0, p0 = se3_from_freeflyer(q0[:7])
            M = pm.jointPlacements[1] * pin.SE3(R0, p0)
            Rpl, ppl = np.array(M.rotation), np.array(M.translation)
        RPpl = np.tensordot(RP, Rpl, axes=(1, 0)).transpose(0, 3, 1, 2)
        pos = pP + np.tensordot(RP, ppl, axes=(1, 0))
        if b["kind"] == "R":
            s, c = bsin_cos(th0, th)
            U = skew(b["u"])
            rot = np.zeros((3, 3, S2, L))
            rot[:, :, 0, 0] = np.eye(3)
            one_minus_c = -c.copy()
            one_minus_c[0, 0] += 1.0
            rot += U[:, :, None, None] * s + (U @ U)[:, :, None, None] * one_minus_c
            R = bmatmul(RPpl, rot)
        else:
            R = RPpl
            d = th.copy()
            d[0, 0] += th0
            pos = pos + bmatmul(RPpl, b["u"][:, None, None] * d)
        Rw.append(R)
        pw.append(pos)

    par = contact.params
    n = np.array(contact.normal)
    E = np.zeros((L, nv))
    for pt in contact.points:
        frame = pm.frames[pm.getFrameId(pt.frame)]
        # the chart body of a joint: its velocity index; the free-flyer's is its last chart joint
        ff = 5 if model.floating_base and frame.parentJoint == 1 else 0
        bi = pm.joints[frame.parentJoint].idx_v + ff
        r = frame.placement.translation + frame.placement.rotation @ np.asarray(pt.offset)
        P = pw[bi] + np.tensordot(Rw[bi], r, axes=(1, 0))  # (3, S, L)
        p, pdot = P[:, 0], P[:, 1]
        x = (contact.height - _jet(n @ p)) / par.smoothing
        s = par.smoothing * (1.0 + x.exp()).log()
        w = 1.0 / (1.0 + (-x).exp())
        ddelta = -_jet(n @ pdot)
        fn = par.stiffness * s + par.damping * w * ddelta
        vt = [_jet(pdot[i] - (n @ pdot) * n[i]) for i in range(3)]
        slip = (vt[0] * vt[0] + vt[1] * vt[1] + vt[2] * vt[2] + par.slip_velocity ** 2).sqrt()
        gain = -par.friction * par.stiffness * s / slip
        f = np.stack([(fn * n[i] + gain * vt[i]).c for i in range(3)])  # (3, L)
        a = bi
        while a >= 0:
            axis = np.tensordot(Rw[a][:, :, 0], bodies[a]["u"], axes=(1, 0))  # (3, L)
            if bodies[a]["kind"] == "R":
                tau = umul(axis, ucross(p - pw[a][:, 0], f)).sum(axis=0)
            else:
                tau = umul(axis, f).sum(axis=0)
            E[:, bodies[a]["iv"]] -= tau
            a = bodies[a]["parent"]
    return E


def _random_poly(model, rng, N, scale):
    X = np.zeros((N + 1, model.nv))
    X[1:] = scale * rng.normal(size=(N, model.nv))
    V = scale * rng.normal(size=(N + 1, model.nv))
    return X, V


@pytest.mark.parametrize("name", ["solo12", "go2"])
@pytest.mark.parametrize("regime", ["contact", "air", "transition"])
def test_all_orders_of_contact_term_against_independent_reference(name, regime):
    rng = np.random.default_rng(81)
    model = RobotModel.from_config(name)
    kern = TaylorKernel(model)
    q0, v0, _ = model.random_state(rng, scale_v=0.3)
    N = K = 10
    X, V = _random_poly(model, rng, N, scale=0.3)
    V[0] = v0
    # eps = 2 cm keeps the naive log(1 + exp(x)) of the reference in range and the series'
    # radius of convergence (|x'| ~ |pdot| / eps) moderate, so that high orders stay O(1)
    _place_ground(model, q0, v0, regime, rng, smoothing=0.02)
    Ec, _ = kern.contact_terms(q0, X, V, order=K)
    Er = _reference_contact_term(model, q0, X, V, K)
    E_full = kern.residual(q0, X, V, order=K)
    model_free = RobotModel.from_config(name)
    E_free = TaylorKernel(model_free).residual(q0, X, V, order=K)
    for k in range(K + 1):
        scale = max(1e-300, np.max(np.abs(Er[k])))
        assert scale > 1e-8 * np.max(np.abs(Er[0]))  # high orders not trivially zero
        # both exact; round-off grows with the order through the Cauchy products (about
        # x2.5 per order from 2e-16 at k = 0): measured <= 3.1e-12 relative at k = 9-10
        # (transition regime); 3e-11 leaves a 10x margin
        assert np.max(np.abs(Ec[k] - Er[k])) <= 3e-11 * scale, k
        # the full residual is the contact-free one plus the contact term
        full = max(np.max(np.abs(E_full[k])), scale)
        assert np.max(np.abs(E_full[k] - E_free[k] - Ec[k])) <= 1e-12 * full, k


def _manifold_residual(model, q0, X, V, t):
    """Plain-Pinocchio residual (chart rows) at the state of the chart trajectory at t."""
    N = X.shape[0] - 1
    pw = t ** np.arange(N + 1)
    x = pw @ X
    v = pw[: V.shape[0]] @ V
    a = (np.arange(1, V.shape[0]) * pw[: V.shape[0] - 1]) @ V[1:]
    q, vp, ap = model.chart_to_pin(q0, x, v, a)
    tau = model.residual(q, vp, ap)  # RNEA - springs/PD - contact (no set-points)
    # springs/PD act on chart rows directly: only the RNEA and contact parts are covariant
    lin = -model.passive_torque(q, vp) + model.kp * model._joint_angles(q) + model.kd * vp
    Jt = model.chart_velocity_jacobian(x).T
    return Jt @ (tau - lin) + lin


@pytest.mark.parametrize("name", ["solo12", "go2"])
def test_orders_1_to_3_against_finite_differences_in_time(name):
    rng = np.random.default_rng(82)
    model = _with_pd(RobotModel.from_config(name))
    kern = TaylorKernel(model)
    q0, v0, _ = model.random_state(rng, scale_v=0.3)
    N = 5
    X, V = _random_poly(model, rng, N, scale=0.3)
    V[0] = v0
    _place_ground(model, q0, v0, "transition", rng, smoothing=0.02)
    E = kern.residual(q0, X, V, model.applied_torque_coefficients(3), order=3)  # rest torques
    # exact least-squares polynomial through 2M+1 samples (see test_kernel_residual); the
    # window +-0.0125 s lies well inside the radius of convergence in t (~eps / |pdot| ~
    # 0.05 s). Errors relative to max|E| / (h M)^k, the size a k-th coefficient can have
    # over the window: measured <= 1.6e-15, 7.4e-15, 6.3e-14, 1.3e-13 for k = 0..3 on both
    # robots; the bounds are ~15x that (a wrong contact coefficient is O(1e-3) or more)
    M, h = 5, 2.5e-3
    ts = h * np.arange(-M, M + 1)
    samples = np.array([_manifold_residual(model, q0, X, V, t) for t in ts])
    coef = np.polynomial.polynomial.polyfit(ts, samples, 2 * M)
    tol = {0: 2e-14, 1: 1e-13, 2: 1e-12, 3: 2e-12}
    for k in range(4):
        scale = np.max(np.abs(samples)) / (h * M) ** k
        err = np.max(np.abs(coef[k] - E[k])) / scale
        assert err <= tol[k], (k, err)


# ------------------------------------------------------------------------------------------
# sensitivities
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["solo12", "go2"])
@pytest.mark.parametrize("regime", ["contact", "transition"])
def test_exact_sensitivities_with_contact_against_finite_differences(name, regime):
    rng = np.random.default_rng(83)
    model = _with_pd(RobotModel.from_config(name))
    kern = TaylorKernel(model)
    q0, v0, _ = model.random_state(rng, scale_v=0.3)
    N, K = 3, 4
    X, V = _random_poly(model, rng, N, scale=0.3)
    V[0] = v0
    _place_ground(model, q0, v0, regime, rng, smoothing=0.01)
    E, P = kern.residual_and_partials(q0, X, V, order=K)
    assert np.array_equal(E, kern.residual(q0, X, V, order=K))
    dX, dV = dense_sensitivities(P, N + 1, N + 1)
    # central differences, h = 1e-6 on coefficients of size 0.3. Errors are measured against
    # the largest sensitivity of the same order k (FD noise scales with |E[k]|, not with the
    # entry): round-off eps |E[k]| / h ~ 2e-10 |E[k]|, truncation h^2 |d3E/dX3| with the
    # point moving ~0.2 m per rad against eps = 1 cm: ~1e-12 (0.2 / 0.01)^3 ~ 1e-8 relative;
    # measured ~1e-9. A wrong contact tangent is O(k eps) = O(1e3) here, i.e. O(1e-3) or more.
    hh = 1e-6
    D_all = {"X": dX, "V": dV}
    scale = np.maximum(
        np.max(np.abs(dX), axis=(1, 2, 3)), np.max(np.abs(dV), axis=(1, 2, 3)))
    worst = 0.0
    for which, C in (("X", X), ("V", V)):
        D = D_all[which]
        for j in range(1 if which == "X" else 0, N + 1):
            for i in range(model.nv):
                Cp, Cm = C.copy(), C.copy()
                Cp[j, i] += hh
                Cm[j, i] -= hh
                if which == "X":
                    fd = kern.residual(q0, Cp, V, order=K) - kern.residual(q0, Cm, V, order=K)
                else:
                    fd = kern.residual(q0, X, Cp, order=K) - kern.residual(q0, X, Cm, order=K)
                fd /= 2 * hh
                err = np.max(np.abs(fd - D[:, :, j, i]) / scale[:, None])
                worst = max(worst, err)
    assert worst <= 1e-7, worst


@pytest.mark.parametrize("name", ["solo12", "go2"])
def test_contact_partials_are_the_difference_of_full_partials(name):
    """contact_terms' partials = partials with contact - partials without (round-off)."""
    rng = np.random.default_rng(84)
    model = RobotModel.from_config(name)
    q0, v0, _ = model.random_state(rng, scale_v=0.3)
    X, V = _random_poly(model, rng, 4, scale=0.3)
    V[0] = v0
    _, P0 = TaylorKernel(model).residual_and_partials(q0, X, V, order=4)
    _place_ground(model, q0, v0, "contact", rng)
    kern = TaylorKernel(model)
    _, P1 = kern.residual_and_partials(q0, X, V, order=4)
    _, Pc = kern.contact_terms(q0, X, V, order=4)
    for a, b, c in ((P1.dq, P0.dq, Pc.dq), (P1.dv, P0.dv, Pc.dv)):
        scale = np.max(np.abs(a))
        assert np.max(np.abs(c)) > 1e-3 * scale  # contact blocks are significant
        assert np.max(np.abs(a - b - c)) <= 1e-12 * scale
    assert np.array_equal(P1.da, P0.da)  # the force does not depend on accelerations


@pytest.mark.parametrize("name", ["solo12", "go2"])
def test_frozen_with_contact_equals_exact_leading_blocks(name):
    rng = np.random.default_rng(85)
    model = _with_pd(RobotModel.from_config(name))
    kern = TaylorKernel(model)
    q0, v0, _ = model.random_state(rng, scale_v=0.3)
    X, V = _random_poly(model, rng, 3, scale=0.3)
    V[0] = v0
    _place_ground(model, q0, v0, "transition", rng, smoothing=0.01)
    _, P = kern.residual_and_partials(q0, X, V, order=3)
    dq, dv, da = kern.frozen_partials(q0, V[0], V[1])
    # Pinocchio's analytic derivatives + the kernel's contact-only sweep vs the kernel's full
    # tangents: round-off only; a missing contact block would be O(k) = O(1e5)
    for A, B in ((dq, P.dq[0]), (dv, P.dv[0]), (da, P.da[0])):
        assert np.max(np.abs(A - B)) <= 1e-12 * max(1.0, np.max(np.abs(B)))
    q, v, a = model.chart_to_pin(q0, np.zeros(model.nv), V[0], V[1])
    for A, B in zip(kern.frozen_partials(q, v, a, pinocchio_state=True), (dq, dv, da)):
        assert np.max(np.abs(A - B)) <= 1e-12 * max(1.0, np.max(np.abs(B)))


# ------------------------------------------------------------------------------------------
# the no-contact path and model changes
# ------------------------------------------------------------------------------------------

def test_no_contact_is_bitwise_unchanged_and_changes_are_picked_up():
    rng = np.random.default_rng(86)
    model = RobotModel.from_config("solo12")
    fresh = TaylorKernel(model)
    q0, v0, _ = model.random_state(rng, scale_v=0.3)
    X, V = _random_poly(model, rng, 6, scale=0.3)
    V[0] = v0
    E0, P0 = fresh.residual_and_partials(q0, X, V, order=6)
    kern = TaylorKernel(model)
    _place_ground(model, q0, v0, "contact", rng)
    E1 = kern.residual(q0, X, V, order=6)  # picked up through contact_version
    assert np.max(np.abs(E1 - E0)) > 1.0
    model.set_contact(None)
    E2, P2 = kern.residual_and_partials(q0, X, V, order=6)
    assert np.array_equal(E2, E0)
    for a, b in zip((P2.dq, P2.dv, P2.da), (P0.dq, P0.dv, P0.da)):
        assert np.array_equal(a, b)
    Ec, Pc = kern.contact_terms(q0, X, V, order=6)
    assert not np.any(Ec) and not np.any(Pc.dq) and not np.any(Pc.dv)


def test_contact_on_a_world_frame_is_refused():
    model = RobotModel.from_config("solo12")
    model.set_contact(ContactModel(points=(ContactPoint("universe"),)))
    with pytest.raises(ValueError, match="fixed to the world"):
        TaylorKernel(model)


# ------------------------------------------------------------------------------------------
# general joints: prismatic (at the root and inside the tree) and unaligned axes
# ------------------------------------------------------------------------------------------

def _general_chain():
    """Fixed-base chain P(x) - R(z) - P(unaligned) - R(unaligned) - R(y), points on two links.

    Exercises what the quadrupeds do not: the rigid-translation sweep of a root prismatic
    joint, a prismatic joint inside the tree, unaligned revolute axes (general Rodrigues path).
    """
    from dynamic_predictor.reference.urdf_tools import chain_urdf

    joints = [
        dict(type="prismatic", axis=(1, 0, 0), origin=(0, 0, 0.5), mass=1.0, com=(0, 0, 0)),
        dict(type="revolute", axis=(0, 0, 1), origin=(0.1, 0, 0), mass=0.8, com=(0.1, 0, 0)),
        dict(type="prismatic", axis=(0.3, 0.2, 0.9), origin=(0.2, 0, 0.1), mass=0.5,
             com=(0, 0.05, 0)),
        dict(type="revolute", axis=(1, 1, 0.3), origin=(0, 0.3, 0), mass=0.4,
             com=(0.05, 0, 0.02), inertia=(2e-3, 1e-3, 3e-3, 4e-3, 5e-4, 2e-3)),
        dict(type="revolute", axis=(0, 1, 0), origin=(0.3, 0, 0), mass=0.3, com=(0.1, 0, 0)),
    ]
    model = RobotModel.from_urdf(chain_urdf("general_chain", joints), name="general_chain")
    return model, ("link5", "link3")


def test_general_joints_all_orders_and_sensitivities():
    rng = np.random.default_rng(87)
    model, frames = _general_chain()
    kern = TaylorKernel(model)
    q0, v0, a0 = model.random_state(rng, scale_v=0.5)
    # order 0 against plain Pinocchio
    _place_ground(model, q0, v0, "contact", rng, frames=frames)
    E = kern.residual(q0, np.zeros((1, model.nv)), np.vstack([v0, a0]), order=0)
    ref = model.residual(q0, v0, a0)
    assert np.max(np.abs(E[0] - ref)) <= 1e-13 * np.max(np.abs(ref))  # round-off
    # every order of the contact term against the independent reference
    N = K = 8
    X, V = _random_poly(model, rng, N, scale=0.3)
    V[0] = v0
    _place_ground(model, q0, v0, "transition", rng, smoothing=0.02, frames=frames)
    Ec, Pc = kern.contact_terms(q0, X, V, order=K)
    Er = _reference_contact_term(model, q0, X, V, K)
    for k in range(K + 1):
        scale = np.max(np.abs(Er[k]))
        assert scale > 1e-8 * np.max(np.abs(Er[0]))
        # exact vs exact, round-off only (see the quadruped test)
        assert np.max(np.abs(Ec[k] - Er[k])) <= 3e-11 * scale, k
    # exact partials against central differences of the reference (directional)
    dX, dV = dense_sensitivities(Pc, N + 1, N + 1)
    dirX = np.zeros_like(X)
    dirX[1:] = rng.normal(size=(N, model.nv))
    dirV = rng.normal(size=V.shape)
    hh = 1e-6
    fd = (_reference_contact_term(model, q0, X + hh * dirX, V + hh * dirV, K)
          - _reference_contact_term(model, q0, X - hh * dirX, V - hh * dirV, K)) / (2 * hh)
    lin = np.einsum("kijl,jl->ki", dX, dirX) + np.einsum("kijl,jl->ki", dV, dirV)
    for k in range(K + 1):
        # central differences: truncation h^2 |d3E| ~ 1e-12 (0.3 / 0.02)^3 |E| ~ 3e-9 |E|,
        # round-off eps |E| / h ~ 2e-10 |E|; measured <= 2.6e-10 of each order's scale
        scale = np.max(np.abs(fd[k]))
        assert np.max(np.abs(fd[k] - lin[k])) <= 1e-8 * scale, k
    # frozen blocks with contact = exact leading blocks
    _, P = kern.residual_and_partials(q0, X, V, order=K)
    dq, dv, da = kern.frozen_partials(q0, V[0], V[1])
    for A, B in ((dq, P.dq[0]), (dv, P.dv[0]), (da, P.da[0])):
        assert np.max(np.abs(A - B)) <= 1e-12 * max(1.0, np.max(np.abs(B)))
