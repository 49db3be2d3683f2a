# SPDX-License-Identifier: Apache-2.0
"""An independent exact Taylor-series inverse dynamics in numpy, and its own checks.

This is the second, independent exact computation the kernel is checked against. It shares
no code and no formulation with the compiled kernel (kernel/taylor_rnea.cpp):

* the kernel is a body-frame spatial-vector RNEA with sin/cos recurrences and
  forward-mode tangents;
* this reference is a world-frame Newton-Euler computation driven only by forward
  kinematics of rotation matrices (Rodrigues matrix form, sin/cos as nilpotent power series)
  in a *bivariate* truncated series in (t, s): the joint coordinate is
  ``theta(t, s) = theta0 + x(t) + s v(t) + s^2/2 dv/dt(t)``, so that for every t the
  s-derivatives at s = 0 give the body velocity and acceleration belonging to the state
  (q, v, a), exactly as RNEA(q, v, a) defines them. Body angular velocity and acceleration
  come from ``[w] = R_s R^T`` and ``[w_dot] = R_ss R^T - [w]^2``; joint torques are
  projections of subtree wrenches about the joint origin on the joint axis.

It reads only the Pinocchio model (placements, inertias, joint types, gravity, armature).
"""

import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor.model import RobotModel
from dynamic_predictor.model.chart import se3_from_freeflyer

S = 3  # s-orders kept: value, first and second derivative


def bmul(a, b):
    """Truncated product of bivariate series; last two axes are (s-order, t-order)."""
    Ls, Lt = a.shape[-2], a.shape[-1]
    shape = np.broadcast_shapes(a.shape, b.shape)
    out = np.zeros(shape)
    for i in range(Ls):
        for k in range(Lt):
            aik = a[..., i, k]
            if not np.any(aik):
                continue
            out[..., i:, k:] += aik[..., None, None] * b[..., : Ls - i, : Lt - k]
    return out


def bmatmul(A, B):
    """Matrix product of (3,3,S,L) bivariate series with (3,3,S,L) or (3,S,L)."""
    if B.ndim == 4:
        return bmul(A[:, :, None], B[None, :, :]).sum(axis=1)
    return bmul(A, B[None, :, :]).sum(axis=1)


def const_matmul(C, B):
    """Constant (3,3) matrix times a series matrix or vector."""
    return np.tensordot(C, B, axes=(1, 0))


def bsin_cos(theta0, delta):
    """sin and cos of theta0 + delta (delta without constant term), exact in truncation."""
    Ls, Lt = delta.shape
    nil = Ls + Lt  # delta^m vanishes for m >= nil
    sd = np.zeros_like(delta)
    cd = np.zeros_like(delta)
    cd[0, 0] = 1.0
    power = np.zeros_like(delta)
    power[0, 0] = 1.0
    fact = 1.0
    for m in range(1, nil + 1):
        power = bmul(power, delta)
        fact *= m
        if m % 2 == 1:
            sd += (-1) ** ((m - 1) // 2) * power / fact
        else:
            cd += (-1) ** (m // 2) * power / fact
    s0, c0 = np.sin(theta0), np.cos(theta0)
    return s0 * cd + c0 * sd, c0 * cd - s0 * sd


def skew(u):
    """Return the cross-product matrix of a constant 3-vector."""
    return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])


def vee(W):
    """Vector of the skew part of a (3,3,...) array."""
    return 0.5 * np.stack([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])


def umul(a, b):
    """Truncated product of univariate series (last axis = order)."""
    L = a.shape[-1]
    out = np.zeros(np.broadcast_shapes(a.shape, b.shape))
    for k in range(L):
        out[..., k:] += a[..., k, None] * b[..., : L - k]
    return out


def umatmul(A, B):
    """Matrix product of univariate series (3,3,L) x (3,3,L) or (3,L)."""
    if B.ndim == 3:
        return umul(A[:, :, None], B[None, :, :]).sum(axis=1)
    return umul(A, B[None, :, :]).sum(axis=1)


def ucross(a, b):
    """Cross product of univariate 3-vector series (3, L)."""
    return np.stack([
        umul(a[1], b[2]) - umul(a[2], b[1]),
        umul(a[2], b[0]) - umul(a[0], b[2]),
        umul(a[0], b[1]) - umul(a[1], b[0]),
    ])


def _tree(pm):
    """Chart tree straight from a pinocchio.Model: list of dicts, parent-first."""
    bodies = []
    last = {0: -1}
    for jid in range(1, pm.njoints):
        jm = pm.joints[jid]
        sn = jm.shortname()
        pl = pm.jointPlacements[jid]
        Y = pm.inertias[jid]
        iv = jm.idx_v
        if sn == "JointModelFreeFlyer":
            for b in range(6):
                u = np.zeros(3)
                u[b % 3] = 1.0
                bodies.append(dict(parent=len(bodies) - 1 if b else last[pm.parents[jid]],
                                   kind="P" if b < 3 else "R", u=u, R=np.eye(3),
                                   p=np.zeros(3), iv=iv + b, iq=None, m=0.0, c=np.zeros(3),
                                   I=np.zeros((3, 3)), ff=b == 0))
        else:
            ext = jm.extract()
            if hasattr(ext, "axis"):
                u = np.array(ext.axis, dtype=float)
            else:
                u = np.zeros(3)
                u["XYZ".index(sn[-1])] = 1.0
            kind = "P" if "Prismatic" in sn or sn[-2] == "P" else "R"
            cont = "RUB" in sn or "Unbounded" in sn
            bodies.append(dict(parent=last[pm.parents[jid]], kind=kind, u=u,
                               R=np.array(pl.rotation), p=np.array(pl.translation), iv=iv,
                               iq=jm.idx_q, cont=cont, m=0.0, c=np.zeros(3),
                               I=np.zeros((3, 3)), ff=False))
        b = bodies[-1]
        b["m"], b["c"], b["I"] = Y.mass, np.array(Y.lever), np.array(Y.inertia)
        last[jid] = len(bodies) - 1
    return bodies


def reference_residual(pm, q0, X, V, K):
    """RNEA(q(x(t)), v(t), dv/dt(t)) series E[0..K] (chart coordinates), no springs."""
    bodies = _tree(pm)
    nv = pm.nv
    L = K + 1
    Xp = np.zeros((L, nv))
    Vp = np.zeros((L + 1, nv))
    Xp[: min(L, len(X))] = X[:L]
    Vp[: min(L + 1, len(V))] = V[: L + 1]
    Ad = (np.arange(1, L + 1)[:, None] * Vp[1:])  # dv/dt coefficients 0..K
    g = np.array(pm.gravity.linear)
    Rw, pw, cw, Ic_w = [], [], [], []
    omega, omegad, cdd = [], [], []
    for b in bodies:
        iv = b["iv"]
        th = np.zeros((S, L))
        th[0] = Xp[:, iv]
        th[1] = Vp[:L, iv]
        th[2] = 0.5 * Ad[:, iv]
        if b["iq"] is None:
            th0 = 0.0
        elif b.get("cont"):
            th0 = np.arctan2(q0[b["iq"] + 1], q0[b["iq"]])
        else:
            th0 = q0[b["iq"]]
        th0 += th[0, 0]
        th[0, 0] = 0.0
        if b["parent"] < 0:
            RP = np.zeros((3, 3, S, L))
            RP[:, :, 0, 0] = np.eye(3)
            pP = np.zeros((3, S, L))
        else:
            RP, pP = Rw[b["parent"]], pw[b["parent"]]
        Rpl, ppl = b["R"], b["p"]
        if b["ff"]:
            R0, p0 = se3_from_freeflyer(q0[:7])
            M = pm.jointPlacements[1] * pin.SE3(R0, p0)
            Rpl, ppl = np.array(M.rotation), np.array(M.translation)
        RPpl = np.tensordot(RP, Rpl, axes=(1, 0)).transpose(0, 3, 1, 2)  # (3,3,S,L)
        pos = pP + np.tensordot(RP, ppl, axes=(1, 0))
        if b["kind"] == "R":
            s, c = bsin_cos(th0, th)
            U = skew(b["u"])
            rot = np.zeros((3, 3, S, L))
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
        # centre of mass and derivatives in s (state velocity / acceleration)
        com = pos + bmatmul(R, np.broadcast_to(b["c"][:, None, None], (3, S, L)) *
                            _unit_s(S, L))
        R0_, R1_, R2_ = R[:, :, 0], R[:, :, 1], 2.0 * R[:, :, 2]
        R0T = R0_.transpose(1, 0, 2)
        Wm = umatmul(R1_, R0T)
        w = vee(Wm)
        Wd = umatmul(R2_, R0T) - umatmul(Wm, Wm)
        wd = vee(Wd)
        omega.append(w)
        omegad.append(wd)
        cdd.append(2.0 * com[:, 2])
        cw.append(com[:, 0])
        Ic_w.append(umatmul(umatmul(R0_, np.broadcast_to(b["I"][:, :, None], (3, 3, L)) *
                                    _unit(L)), R0T))
    # Newton-Euler wrenches in the world frame
    F, N = [], []
    for bi, b in enumerate(bodies):
        gser = np.zeros((3, L))
        gser[:, 0] = g
        F.append(b["m"] * (cdd[bi] - gser))
        N.append(umatmul(Ic_w[bi], omegad[bi]) +
                 ucross(omega[bi], umatmul(Ic_w[bi], omega[bi])))
    E = np.zeros((L, nv))
    nb = len(bodies)
    children_of = [[c for c in range(nb) if _is_desc(bodies, c, a)] for a in range(nb)]
    for a, b in enumerate(bodies):
        axis_w = umatmul(Rw[a][:, :, 0], np.broadcast_to(b["u"][:, None], (3, L)) * _unit(L))
        origin = pw[a][:, 0]
        Fs = sum(F[c] for c in children_of[a])
        if b["kind"] == "R":
            Ns = sum(N[c] + ucross(cw[c] - origin, F[c]) for c in children_of[a])
            tau = (umul(axis_w, Ns)).sum(axis=0)
        else:
            tau = (umul(axis_w, Fs)).sum(axis=0)
        E[:, b["iv"]] = tau + pm.armature[b["iv"]] * Ad[:, b["iv"]]
    return E


def _unit(L):
    u = np.zeros(L)
    u[0] = 1.0
    return u


def _unit_s(S_, L):
    u = np.zeros((S_, L))
    u[0, 0] = 1.0
    return u


def _is_desc(bodies, c, a):
    while c >= 0:
        if c == a:
            return True
        c = bodies[c]["parent"]
    return False


# -------------------------------------------------------------------------------------------
# self-checks of the reference (so that it is itself trustworthy)
# -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["rr_manipulator", "ur5", "solo12"])
def test_reference_order0_equals_pin_rnea(name):
    model = RobotModel.from_config(name)
    pm = model.pin_model
    rng = np.random.default_rng(3)
    q, v, a = model.random_state(rng)
    _, xd, xdd = model.pin_to_chart(q, q, v, a)
    E = reference_residual(pm, q, np.zeros((1, pm.nv)), np.vstack([xd, xdd]), 0)
    tau = pin.rnea(pm, pm.createData(), q, v, a)
    # round-off of a few hundred flops on O(10) torques: 1e-12 relative is generous
    assert np.max(np.abs(E[0] - tau)) <= 1e-12 * np.max(np.abs(tau))


def test_reference_rr_closed_form_series():
    """RR manipulator: the reference's series equals the closed form of Eq. (6) in time.

    The closed form is sampled at Chebyshev nodes on a short interval and fitted; the
    comparison is restricted to orders 0..3 where such a fit is reliable.
    """
    model = RobotModel.from_config("rr_manipulator")
    m1, m2, r1, r2, J1, J2, g = 0.5, 6.25, 1.0, 0.8, 1.0, 1.0, 9.81
    rng = np.random.default_rng(5)
    X = np.zeros((4, 2))
    X[1:] = rng.normal(size=(3, 2))
    V = rng.normal(size=(4, 2))
    q0 = np.array([0.3, -0.7])
    E = reference_residual(model.pin_model, q0, X, V, 3)

    def closed(t):
        q = q0 + sum(X[j] * t**j for j in range(4))
        qd = sum(V[j] * t**j for j in range(4))
        qdd = sum(j * V[j] * t ** (j - 1) for j in range(1, 4))
        C2, S2 = np.cos(q[1]), np.sin(q[1])
        C1, C12 = np.cos(q[0]), np.cos(q[0] + q[1])
        J = np.array([[(m1 + m2) * r1**2 + m2 * r2**2 + 2 * m2 * r1 * r2 * C2 + J1,
                       m2 * r2**2 + m2 * r1 * r2 * C2],
                      [m2 * r2**2 + m2 * r1 * r2 * C2, m2 * r2**2 + J2]])
        Cv = np.array([-m2 * r1 * r2 * S2 * qd[1] ** 2 - 2 * m2 * r1 * r2 * S2 * qd[0] * qd[1],
                       m2 * r1 * r2 * S2 * qd[0] ** 2])
        G = np.array([g * (m1 * r1 * C1 + m2 * r1 * C1 + m2 * r2 * C12), g * m2 * r2 * C12])
        return J @ qdd + Cv + G

    h = 0.05
    nodes = h * np.cos(np.pi * (np.arange(12) + 0.5) / 12)
    vals = np.array([closed(t) for t in nodes])
    coef = np.polynomial.polynomial.polyfit(nodes, vals, 11)
    # degree-11 fit of an analytic function on |t| <= 0.05: coefficient k is accurate to
    # about eps * |E| / h^k, i.e. ~1e-14 * 20^k relative -> 1e-9 at k = 3 is safe
    for k in range(4):
        scale = max(1.0, np.max(np.abs(E[k])))
        assert np.max(np.abs(coef[k] - E[k])) <= 1e-9 * scale, k
