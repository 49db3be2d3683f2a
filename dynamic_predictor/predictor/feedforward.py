# SPDX-License-Identifier: Apache-2.0
"""The feed-forward torque that takes the joints to a target (patent claim 1).

Solves S multi-integral HOP steps (``g = p``: the start needs no derivatives) jointly with a
linear actuator torque ``c0 + c1 (t - t0)`` on the actuated joints, so that the predicted end
state of the actuated joints is the target (the patent's model-predictive-control section):
unknowns the velocity free parameters of every sub-step and ``c0, c1``; equations every
sub-step's end conditions (Eq. 41) and the target. The Jacobian is exact (kernel
sensitivity series, chained through the sub-steps); Newton with LU (Eq. 42).
"""

from math import comb

import numpy as np
from scipy.linalg import lu_factor, lu_solve

from dynamic_predictor.core import hop as _hop
from .results import Feedforward

__all__ = ['solve_feedforward', 'FEEDFORWARD_MAXITER', 'FEEDFORWARD_TOL',
           'FEEDFORWARD_MAX_SUBSTEPS']

FEEDFORWARD_MAXITER = 12     # Newton iterations of the joint feed-forward solve
FEEDFORWARD_TOL = 1e-10      # converged when the scaled update is below this
FEEDFORWARD_MAX_SUBSTEPS = 20  # sub-steps of the feed-forward horizon (config.step each)
FEEDFORWARD_DIVERGENCE = 1e3  # an update this many times the previous one is divergence


def _contract_free(h, meth, g0, g1, g2):
    """d(end conditions)/d(velocity free parameters) with pairing, ``(q, n, q, n)``."""
    return (h * np.einsum('rkf,rij->kifj', meth.C_y_pair, g0)
            + np.einsum('rkf,rij->kifj', meth.C_sel, g1)
            + np.einsum('rkf,rij->kifj', meth.C_a, g2) / h)


def _piece_B(pieces, t, h, K):
    """Return ``B`` (K, nv) of the piece in effect at ``t`` and the piece's index.

    The piece's polynomial is re-expanded about ``t``, plus what the input callables add over
    ``[t, t + h]``.
    """
    i = max(min(int(np.searchsorted(pieces.breaks, t, side='right')) - 1, len(pieces.B) - 1), 0)
    s = t - pieces.breaks[i]
    rows = pieces.B.shape[1]
    B = np.zeros((K, pieces.B.shape[2]))
    for j in range(min(rows, K)):
        for k in range(j, rows):
            B[j] += comb(k, j) * s ** (k - j) * pieces.B[i, k]
    if pieces.extra is not None:
        B += pieces.extra(t, h, K - 1)
    return B, i


def solve_feedforward(pred, q0, v0, q_target, v_target, dt, t0, pieces):
    """Feed-forward of :meth:`Predictor.feedforward` (validated arguments)."""
    cfg = pred.config
    m = pred.model
    n = m.nv
    act = pred._act_idx
    na = act.size
    q = cfg.q
    meth = _hop._method(cfg.p, q, cfg.p, 'second', True, None)
    K, D = meth.K, meth.D              # multi-integral: p' = 0, D = q, free rows 1..q
    L, M = meth.L, meth.M
    n_sub = 1 if cfg.step is None else max(1, min(FEEDFORWARD_MAX_SUBSTEPS,
                                                   int(np.ceil(dt / cfg.step - 1e-9))))
    h = dt / n_sub
    hp = h ** np.arange(K)
    nf = q * n                      # unknowns per sub-step
    nz = n_sub * nf + 2 * na
    ic = n_sub * nf                 # first torque unknown
    theta0 = m._joint_angles(q0)[act]
    xdot0 = np.array(v0, dtype=float)   # chart velocity at the centre (chart.py)
    dYend_dV0 = h * M[:, 0].sum()
    dYend_dx = h * M[:, 1:].sum(axis=0)          # (q,)
    subs = []
    for s_ in range(n_sub):
        ts = t0 + s_ * h
        B, i = _piece_B(pieces, ts, h, K)
        subs.append((ts, B, pieces.stiffness[i], pieces.damping[i]))

    def system(z):
        F = np.zeros(nz)
        J = np.zeros((nz, nz))
        Y0 = np.zeros(n)
        V0 = xdot0.copy()
        dY0 = np.zeros((n, nz))
        dV0 = np.zeros((n, nz))
        c = z[ic:].reshape(2, na)
        for s_, (ts, B0, stiff, damp) in enumerate(subs):
            rows = slice(s_ * nf, (s_ + 1) * nf)
            x = z[rows].reshape(q, n)
            V = np.zeros((K, n))
            V[0] = V0
            V[1:D + 1] = x
            Y = np.zeros((K, n))
            Y[0] = Y0
            Y[1:D + 1] = h * (M @ V[:D + 1])
            B = B0.copy()
            B[0, act] += c[0] + c[1] * (ts - t0)
            B[1, act] += c[1]
            E, P = pred.kernel.residual_and_partials(q0, Y / hp[:, None], V / hp[:, None], B,
                                                     order=K - 1, stiffness=stiff,
                                                     damping=damp)
            sc = hp[:, None, None]
            g0, g1, g2 = P.dq * sc, P.dv * sc, P.da * sc
            F[rows] = (L @ (E * hp[:, None])).ravel()
            J4 = _contract_free(h, meth, g0, g1, g2)                 # (q, n, q, n)
            J[rows, rows] = J4.reshape(nf, nf)
            dphi_dY0 = np.einsum('km,mij->kij', L, g0)
            dphi_dV0 = (np.einsum('km,mij->kij', L, g1)
                        + h * np.einsum('f,rkf,rij->kij', M[:, 0], meth.C_sel, g0))
            J[rows] += (np.einsum('kij,jz->kiz', dphi_dY0, dY0)
                        + np.einsum('kij,jz->kiz', dphi_dV0, dV0)).reshape(nf, nz)
            Jc = np.zeros((q, n, 2, na))
            for a, i in enumerate(act):
                Jc[:, i, 0, a] = -L[:, 0]
                Jc[:, i, 1, a] = -(L[:, 0] * (ts - t0) + L[:, 1] * h)
            J[rows, ic:] += Jc.reshape(nf, 2 * na)
            # end of the sub-step (linear in Y0, V0 and x)
            Y_end = Y.sum(axis=0)
            V_end = V.sum(axis=0)
            dY_end = dY0 + dYend_dV0 * dV0
            dV_end = dV0.copy()
            for f in range(q):
                cols = s_ * nf + f * n + np.arange(n)
                dY_end[np.arange(n), cols] += dYend_dx[f]
                dV_end[np.arange(n), cols] += 1.0
            Y0, V0, dY0, dV0 = Y_end, V_end, dY_end, dV_end
        F[ic:ic + na] = Y0[act] - (q_target - theta0)
        F[ic + na:] = V0[act] - v_target
        J[ic:ic + na] = dY0[act]
        J[ic + na:] = dV0[act]
        return F, J, Y0, V0, c

    z = np.zeros(nz)
    ok, msg, iterations = False, 'iteration limit reached', 0
    prev = np.inf
    for _ in range(FEEDFORWARD_MAXITER):
        iterations += 1
        F, J, _, _, _ = system(z)
        if not (np.all(np.isfinite(F)) and np.all(np.isfinite(J))):
            ok, msg = False, 'non-finite residual or Jacobian'
            break
        dz = -lu_solve(lu_factor(J, check_finite=False), F, check_finite=False)
        if not np.all(np.isfinite(dz)):
            ok, msg = False, 'singular feed-forward system'
            break
        size = np.max(np.abs(dz) / (1.0 + np.abs(z)))
        if size > FEEDFORWARD_DIVERGENCE * prev:
            ok, msg = False, 'diverging Newton iteration'
            break
        prev = size
        z += dz
        if size < FEEDFORWARD_TOL:
            ok, msg = True, 'ok'
            break
    _, _, Y_end, V_end, c = system(z)
    return Feedforward(coefficients=c.copy(), t0=t0, dt=dt, success=ok, message=msg,
                       mismatch_q=Y_end[act] - (q_target - theta0),
                       mismatch_v=V_end[act] - v_target, iterations=iterations)
