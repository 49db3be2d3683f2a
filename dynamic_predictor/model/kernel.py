# SPDX-License-Identifier: Apache-2.0
"""Taylor coefficients of the inverse-dynamics residual and their exact sensitivities.

Given a step-start configuration ``q0`` and, in the step's chart (see :mod:`.chart`),
polynomial coefficients of the position displacement ``x(t) = sum_j X[j] t^j`` (``X[0] = 0``
normally), of the velocity ``v(t) = sum_j V[j] t^j`` and of the state-independent applied
torque ``B(t)`` (:meth:`RobotModel.applied_torque_coefficients`), :class:`TaylorKernel`
returns the Taylor coefficients ``E[0..K]`` of

    E(t) = RNEA(q(x(t)), v(t), dv/dt(t)) + (k + kp) q(t) + (d + kd) v(t) - B(t),

(``RNEA`` includes the armature; ``q(t)`` is the joint coordinate, ``theta0 + x``), the
generalized force in chart coordinates (patent US 9,260,147, Appendix I: the residual is
"everything but" the applied torques). Positions and velocities are independent polynomials
(in the HOP method ``dx/dt`` differs slightly from ``v``); accelerations are ``dv/dt``.

Sensitivities. Perturbing ``X[j]`` by ``delta e_i`` perturbs ``x(t)`` by ``delta t^j e_i``, so
with the Taylor series ``Dq(t) = dE/dx(t)``, ``Dv(t) = dE/dv(t)`` and ``Ma(t) = dE/da(t)`` (the
mass matrix along the trajectory), exactly

    dE[k]/dX[j] = Dq[k-j],    dE[k]/dV[j] = Dv[k-j] + j Ma[k-j+1]

(block lower-triangular Toeplitz; Appendix I's ``Y[0,k] + delta Y[1,k]`` forward mode). The
kernel computes ``Dq, Dv, Ma`` by forward-mode tangents of the Taylor RNEA, one sweep per
chart coordinate and kind, restricted to the joint's subtree and its ancestors.
The cheap frozen alternative, :meth:`TaylorKernel.frozen_partials`, uses one
``pinocchio.computeRNEADerivatives`` at the step start for the leading blocks only.

Contact. With ``model.contact`` set (:mod:`.contact`), the residual also subtracts
the generalized contact force, ``E(t) = ... - J(x(t))^T f(p(t), pdot(t))``: the kernel
evaluates the contact law on the power series of the contact points' world positions and
velocities (exp, division and square-root recurrences) and its tangent sweeps include the
contact terms exactly (the force depends on x and v, not on a). ``frozen_partials`` adds the
contact leading blocks from the kernel's contact-only sweep at x = 0.
"""

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .robot_model import (
    CONTINUOUS_JOINTS,
    FREEFLYER,
    KIND_PRISMATIC,
    KIND_REVOLUTE,
    PRISMATIC_JOINTS,
    REVOLUTE_JOINTS,
)

try:
    from . import _kernel
except ImportError as exc:  # pragma: no cover - exercised only without a build
    _kernel = None
    _IMPORT_ERROR = exc
else:
    _IMPORT_ERROR = None

__all__ = ["TaylorKernel", "Partials", "dense_sensitivities", "kernel_available"]


def kernel_available():
    """Return True if the compiled extension ``_kernel`` is importable."""
    return _kernel is not None


@dataclass
class Partials:
    """Taylor series of the partial derivatives of E(t), each of shape (K+1, nv, nv).

    ``dq[k][i, j]`` is the k-th coefficient of dE_i/dx_j(t); likewise ``dv`` (velocity) and
    ``da`` (acceleration: the mass matrix series including armature).
    """

    dq: np.ndarray
    dv: np.ndarray
    da: np.ndarray


def dense_sensitivities(partials, n_x, n_v):
    """Assemble dE[k]/dX[j] and dE[k]/dV[j] from :class:`Partials`.

    Returns ``dE_dX`` of shape (K+1, nv, n_x, nv) and ``dE_dV`` of shape (K+1, nv, n_v, nv)
    for X[0..n_x-1] and V[0..n_v-1] (Toeplitz rule in the module docstring).
    """
    K1 = partials.dq.shape[0]

    def toeplitz(series, n, shift):
        # out[k, :, j, :] = series[k - j + shift] where 0 <= k - j + shift < K1, else 0
        d = np.arange(K1)[:, None] - np.arange(n)[None, :] + shift
        ok = (d >= 0) & (d < K1)
        blocks = series[np.clip(d, 0, K1 - 1)] * ok[:, :, None, None]
        return blocks.transpose(0, 2, 1, 3)

    dX = toeplitz(partials.dq, n_x, 0)
    dV = toeplitz(partials.dv, n_v, 0)
    dV += toeplitz(partials.da, n_v, 1) * np.arange(n_v)[None, None, :, None]
    return np.ascontiguousarray(dX), np.ascontiguousarray(dV)


def _joint_axis(jm, kind):
    """Return the unit axis of an unaligned 1-DOF Pinocchio joint, from its motion subspace.

    (Pinocchio's Python bindings expose no ``axis`` for every unaligned joint type, e.g. the
    unbounded one of a URDF ``continuous`` joint with a tilted axis.) The subspace ``S`` of a
    revolute joint is ``(0, axis)``, of a prismatic one ``(axis, 0)``, at any configuration.
    """
    jd = jm.createData()
    q = np.zeros(jm.nq)
    if jm.nq == 2:                      # unbounded revolute stored as (cos, sin)
        q[0] = 1.0
    jm.calc(jd, q)
    S = np.asarray(jd.S, dtype=float).reshape(6)
    ax = S[3:] if kind == KIND_REVOLUTE else S[:3]
    return ax / np.linalg.norm(ax)


class TaylorKernel:
    """Compiled Taylor-mode RNEA of a :class:`RobotModel` (see module docstring).

    Calls on one instance are serialised (the compiled object owns its work arrays; use one
    instance per thread for parallelism). The model's springs, dampers and gains are read at
    every call; armature changes made through :meth:`RobotModel.set_armature` are picked up
    at the next call; the kinematic tree, inertias and gravity are read at construction.
    ``model.contact`` is sent to the compiled kernel at construction and again whenever
    ``model.contact_version`` changes (:meth:`RobotModel.set_contact`).
    """

    def __init__(self, model):
        """Extract the chart tree of ``model`` and build the compiled kernel."""
        if _kernel is None:
            raise ImportError(
                "dynamic_predictor.model._kernel is not built; run scripts/build_kernel.sh"
            ) from _IMPORT_ERROR
        self.model = model
        self._build()

    def _build(self):
        model = self.model
        self._version = model.inertial_version
        pm = model.pin_model
        nv = pm.nv
        parent = np.full(nv, -1, dtype=np.int32)
        kind = np.zeros(nv, dtype=np.int32)
        axis = np.zeros((nv, 3))
        Rp = np.tile(np.eye(3), (nv, 1, 1))
        pp = np.zeros((nv, 3))
        mass = np.zeros(nv)
        com = np.zeros((nv, 3))
        inertia = np.zeros((nv, 3, 3))
        qidx = np.full(nv, -1, dtype=np.int32)
        qkind = np.zeros(nv, dtype=np.int32)  # 0 none (free-flyer chart), 1 scalar, 2 (cos, sin)
        last_body = {0: -1}  # Pinocchio joint -> kernel body carrying its inertia
        ff_placement = None
        for jid in range(1, pm.njoints):
            jm = pm.joints[jid]
            sn = jm.shortname()
            iv = jm.idx_v
            pl = pm.jointPlacements[jid]
            Y = pm.inertias[jid]
            if sn == FREEFLYER:
                for b in range(6):
                    parent[iv + b] = iv + b - 1 if b > 0 else last_body[pm.parents[jid]]
                    kind[iv + b] = KIND_PRISMATIC if b < 3 else KIND_REVOLUTE
                    axis[iv + b, b % 3] = 1.0
                body = iv + 5
                ff_placement = pl
            else:
                if sn in REVOLUTE_JOINTS:
                    k, ax, cont = KIND_REVOLUTE, REVOLUTE_JOINTS[sn], False
                elif sn in CONTINUOUS_JOINTS:
                    k, ax, cont = KIND_REVOLUTE, CONTINUOUS_JOINTS[sn], True
                elif sn in PRISMATIC_JOINTS:
                    k, ax, cont = KIND_PRISMATIC, PRISMATIC_JOINTS[sn], False
                else:
                    raise ValueError(f"unsupported joint type {sn}")
                if ax is None:
                    ax = _joint_axis(jm, k)
                parent[iv] = last_body[pm.parents[jid]]
                kind[iv] = k
                axis[iv] = ax
                Rp[iv] = pl.rotation
                pp[iv] = pl.translation
                body = iv
                qidx[iv] = jm.idx_q
                qkind[iv] = 2 if cont else 1
            last_body[jid] = body
            mass[body] = Y.mass
            com[body] = Y.lever
            inertia[body] = Y.inertia
        self._impl = _kernel.TaylorRnea(
            parent, kind, axis, Rp, pp, mass, com, inertia,
            np.asarray(pm.armature, dtype=float), np.asarray(pm.gravity.linear, dtype=float),
            qidx, qkind, pm.nq,
        )
        if ff_placement is not None:
            self._impl.set_freeflyer(np.array(ff_placement.rotation),
                                     np.array(ff_placement.translation))
        self._data = pm.createData()
        self._zero_b = np.zeros((1, nv))
        self._last_body = last_body
        self._send_contact()

    def _send_contact(self):
        """Pass ``model.contact`` to the compiled kernel (no points: no contact, no cost).

        Each point is carried by the kernel body of its frame's parent joint; its position in
        that body frame is the frame placement composed with the point's offset.
        """
        model = self.model
        self._contact_version = getattr(model, "contact_version", 0)
        contact = model.contact
        pm = model.pin_model
        if contact is None:
            self._impl.set_contacts(np.zeros(0, dtype=np.int32), np.zeros((0, 3)),
                                    np.array([0.0, 0.0, 1.0]), 0.0, 1.0, 0.0, 1.0, 0.0, 1.0)
            return
        body = np.zeros(len(contact.points), dtype=np.int32)
        r = np.zeros((len(contact.points), 3))
        for i, pt in enumerate(contact.points):
            frame = pm.frames[pm.getFrameId(pt.frame)]
            if frame.parentJoint == 0:
                raise ValueError(f"contact point {pt.frame!r} is fixed to the world: it exerts "
                                 "no generalized force; remove it")
            body[i] = self._last_body[frame.parentJoint]
            pl = frame.placement
            r[i] = pl.translation + pl.rotation @ np.asarray(pt.offset, dtype=float)
        law = contact.params
        self._impl.set_contacts(body, r, np.asarray(contact.normal, dtype=float),
                                float(contact.height), law.stiffness, law.damping,
                                law.smoothing, law.friction, law.slip_velocity)

    def _sync(self):
        """Rebuild after armature changes, re-send the contact after contact changes."""
        m = self.model
        if m.inertial_version != self._version:
            self._build()
        elif getattr(m, "contact_version", 0) != self._contact_version:
            self._send_contact()

    # ----------------------------------------------------------------------------------
    def chart_offsets(self, q0):
        """Chart offsets theta0 (joint coordinates at q0; 0 for the free-flyer chart)."""
        return self._impl.chart_offsets(np.asarray(q0, dtype=float))

    def residual(self, q0, X, V, B=None, order=None, stiffness=None, damping=None):
        """Residual coefficients E[0..order], shape (order+1, nv).

        ``X`` (N+1, nv) and ``V`` (M+1, nv) are chart coefficients, ``B`` the applied-torque
        coefficients; ``order`` defaults to ``len(X) - 1``. ``stiffness``, ``damping`` (nv):
        the feedback terms ``k + kp``, ``d + kd`` (default the model's).
        """
        K = len(X) - 1 if order is None else int(order)
        m = self.model
        self._sync()
        return self._impl.residual(
            q0, X, V, K, m.feedback_stiffness if stiffness is None else stiffness,
            m.feedback_damping if damping is None else damping,
            self._zero_b if B is None else B)

    def residual_and_partials(self, q0, X, V, B=None, order=None, stiffness=None,
                              damping=None):
        """Return ``(E, Partials)``: residual coefficients and the exact partial series."""
        K = len(X) - 1 if order is None else int(order)
        m = self.model
        self._sync()
        E, dq, dv, da = self._impl.residual_and_partials(
            q0, X, V, K, m.feedback_stiffness if stiffness is None else stiffness,
            m.feedback_damping if damping is None else damping,
            self._zero_b if B is None else B)
        return E, Partials(dq, dv, da)

    def frozen_partials(self, q0, v0, a0, pinocchio_state=False):
        """Leading blocks (dE/dq, dE/dv, dE/da at t = 0) from one computeRNEADerivatives.

        ``v0 = V[0]`` and ``a0 = V[1]`` are the chart velocity and acceleration at the step
        start (converted here to Pinocchio's (v, a); the accelerations differ for a free-flyer
        base). With ``pinocchio_state=True`` they are Pinocchio's (v, a) at ``q0`` instead.
        Returns Pinocchio's derivatives plus the spring/damper/actuator diagonals, each
        (nv, nv). They equal the chart's ``Dq[0], Dv[0], Ma[0]`` of
        :meth:`residual_and_partials`: for a free-flyer base the base columns get the
        closed-form chart terms (derivatives of ``v = J(x) x_dot``, of
        ``a = J x_ddot + Jdot x_dot`` and of the ``J(x)^T`` in front of the base wrench at
        x = 0); derivation in :func:`_freeflyer_chart_terms_doc`. With contact, the contact
        leading blocks (chart ``Dq[0], Dv[0]`` of ``-J^T f`` at ``q0``, exact) come from the
        kernel's contact-only sweep (:meth:`contact_terms`) and are added.
        """
        m = self.model
        self._sync()
        q0 = np.asarray(q0, dtype=float)
        v0 = np.asarray(v0, dtype=float)
        a0 = np.asarray(a0, dtype=float)
        a_pin = a0
        if m.floating_base:
            # chart -> Pinocchio at x = 0: v = x_dot, a = x_ddot + (-w x u, (bd cd, -ad cd, ad bd))
            u0, u1, u2, w0, w1, w2 = v0[:6]
            c = np.array((u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0,
                          w1 * w2, -w0 * w2, w0 * w1))
            if pinocchio_state:
                a0 = a0.copy()
                a0[0:6] -= c
            else:
                a_pin = a0.copy()
                a_pin[0:6] += c
        # Pinocchio returns views of its data (and, in 4.x, a full symmetric mass matrix)
        dq, dv, da = pin.computeRNEADerivatives(m.pin_model, self._data, q0, v0, a_pin)
        da = np.array(da)
        if m.floating_base:
            dq, dv = _kernel.freeflyer_frozen(dq, dv, da, self._data.tau, v0, a0)
        else:
            dq, dv = np.array(dq), np.array(dv)
        dq.flat[:: m.nv + 1] += m.feedback_stiffness
        dv.flat[:: m.nv + 1] += m.feedback_damping
        if m.contact is not None:
            # at x = 0 the chart velocity is Pinocchio's velocity v0 (both conventions)
            _, cq, cv = self._impl.contact_partials(q0, np.zeros((1, m.nv)), v0[None, :], 0)
            dq += cq[0]
            dv += cv[0]
        return dq, dv, da

    def contact_terms(self, q0, X, V, order=None):
        """Contact terms alone: ``(Ec, Partials)`` with ``Ec`` the series of ``-J^T f``.

        Chart conventions as :meth:`residual_and_partials` (``Ec`` is the contact part of its
        residual, the partials those of ``Ec``; ``da`` is zero: the force does not depend on
        accelerations). Zero when the model has no contact.
        """
        K = len(X) - 1 if order is None else int(order)
        self._sync()
        E, dq, dv = self._impl.contact_partials(np.asarray(q0, dtype=float), X, V, K)
        return E, Partials(dq, dv, np.zeros_like(dq))

    @property
    def work_counters(self):
        """Number of residual sweeps and tangent sweeps run so far."""
        return {"residual_sweeps": self._impl.n_residual_sweeps,
                "tangent_sweeps": self._impl.n_tangent_sweeps}



def _freeflyer_chart_terms_doc():
    """Document the free-flyer chart terms of :meth:`TaylorKernel.frozen_partials`.

    Chart of :mod:`.chart`: ``v6 = J(x) xd6``, ``a6 = J(x) xdd6 + c(x, xd6)`` with
    ``J = diag(Rrel^T, Jr)``, ``c = (-(Jr w) x (Rrel^T u), Jdot_r w)``, ``u = xd[0:3]``,
    ``w = xd[3:6] = (ad, bd, cd)``; the chart residual of the base is ``J^T tau_base``.
    With Pinocchio's partials ``Tq, Tv, Ta`` at the state (q0, v6, a6), at x = 0:

    * ``dE/dxd = Tv + Ta[:, :6] Cv`` with ``Cv = dc/dxd = [[-[w]x, [u]x], [0, Q]]``,
      ``Q = [[0, cd, bd], [-cd, 0, -ad], [bd, ad, 0]]``;
    * ``dE/dth_m = Tq e_m + Tv G_m xd + Ta (G_m xdd + dc/dth_m) + G_m^T tau_base`` for the
      base rotation coordinates, ``G_m = dJ/dth_m = diag(-[e_m]x, dJr/dth_m)``,
      ``dJr/da = 0``, ``dJr/db = [e_z, 0, 0]``, ``dJr/dc = [-e_y, e_x, 0]``,
      ``dc_lin/dth_m = -(dJr/dth_m w) x u + w x (e_m x u)``,
      ``dc_ang/dth = (0; (-ad bd, 0, 0); (-ad cd, -bd cd, 0))``;
    * translations leave everything unchanged (uniform gravity).

    Implemented in C++ (``_kernel.freeflyer_frozen``); verified against the exact tangents
    in test/kernel/test_kernel_sensitivities.py.
    """
