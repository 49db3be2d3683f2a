# SPDX-License-Identifier: Apache-2.0
"""Per-step local charts: Pinocchio (q, v, a) <-> chart (x, x_dot, x_ddot).

Every prediction step works in a chart centred on the step-start configuration ``q0`` in which
the time derivative of the chart coordinates is exactly the chart velocity, so that the HOP
position/velocity pairing (patent US 9,260,147, Detailed Example Sec. 2.3) applies.

* Revolute and prismatic joints: ``x = q - q0`` (continuous joints stored as (cos, sin) in
  Pinocchio use the angle), chart velocity = Pinocchio velocity.
* Free-flyer base: six 1-DOF chart joints, three prismatic along the axes of the step-start
  base frame followed by three revolute X, Y, Z::

      p(x) = p0 + R0 x[0:3],    R(x) = R0 Rx(x[3]) Ry(x[4]) Rz(x[5]).

  Pinocchio's base velocity (linear, angular, both in the base frame) is
  ``v = J(x) x_dot`` with ``J(0) = I``; hence at the step start ``x_dot = v`` exactly while
  ``x_ddot = a - Jdot(0, x_dot) x_dot``. Everything is sin/cos of chart angles: no truncated
  small-angle branch (unlike ``pinocchio::integrate`` under Taylor arithmetic).

Pinocchio free-flyer conventions: ``q = [p, qx, qy, qz, qw]`` and the base velocity in the
base frame.
"""

import math

import numpy as np
import pinocchio as pin

__all__ = [
    "euler_xyz",
    "euler_xyz_from_matrix",
    "angular_jacobian",
    "angular_jacobian_dot",
    "base_chart_to_pin_batch",
]





def _cross(u, w):
    """``u x w`` of two 3-vectors (np.cross costs ~10x more for one pair)."""
    u0, u1, u2 = float(u[0]), float(u[1]), float(u[2])
    w0, w1, w2 = float(w[0]), float(w[1]), float(w[2])
    return np.array([u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0])


def _skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def euler_xyz(angles):
    """Return ``Rx(a) Ry(b) Rz(c)`` for ``angles = (a, b, c)``.

    Written out: it runs in the per-prediction conversions of the node.
    """
    a, b, c = angles[0], angles[1], angles[2]
    ca, sa, cb, sb, cc, sc = (math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(c),
                              math.sin(c))
    return np.array([[cb * cc, -cb * sc, sb],
                     [ca * sc + sa * sb * cc, ca * cc - sa * sb * sc, -sa * cb],
                     [sa * sc - ca * sb * cc, sa * cc + ca * sb * sc, ca * cb]])


def euler_xyz_from_matrix(R):
    """Invert :func:`euler_xyz` (valid for ``|b| < pi/2``, always true within a step)."""
    b = np.arcsin(np.clip(R[0, 2], -1.0, 1.0))
    a = np.arctan2(-R[1, 2], R[2, 2])
    c = np.arctan2(-R[0, 1], R[0, 0])
    return np.array([a, b, c])


def angular_jacobian(angles):
    """Body angular velocity ``omega = Jr(angles) @ angles_dot`` of ``Rx Ry Rz``.

    Columns: ``Rz(c)^T Ry(b)^T e_x``, ``Rz(c)^T e_y``, ``e_z``.
    """
    b, c = float(angles[1]), float(angles[2])
    cb, sb, cc, sc = math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    return np.array([[cb * cc, sc, 0.0], [-cb * sc, cc, 0.0], [sb, 0.0, 1.0]])


def angular_jacobian_dot(angles, rates):
    """Time derivative of :func:`angular_jacobian` along ``angles_dot = rates``."""
    b, c = float(angles[1]), float(angles[2])
    bd, cd = float(rates[1]), float(rates[2])
    cb, sb, cc, sc = math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    return np.array([[-sb * bd * cc - cb * sc * cd, cc * cd, 0.0],
                     [sb * bd * sc - cb * cc * cd, -sc * cd, 0.0],
                     [cb * bd, 0.0, 0.0]])


def se3_from_freeflyer(q7):
    """Return (R, p) of a Pinocchio free-flyer configuration ``[p, qx, qy, qz, qw]``.

    The quaternion is normalised first (rotation matrix of a unit quaternion, written out).
    """
    x, y, z, w = q7[3], q7[4], q7[5], q7[6]
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    R = np.array([[1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
                  [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
                  [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)]])
    return R, np.asarray(q7[:3], dtype=float)


def freeflyer_from_se3(R, p):
    """Return the Pinocchio free-flyer configuration ``[p, qx, qy, qz, qw]`` of (R, p)."""
    quat = pin.Quaternion(R)
    quat.normalize()
    return np.concatenate([p, [quat.x, quat.y, quat.z, quat.w]])


def base_chart_to_pin(q0_7, x6, xd6=None, xdd6=None):
    """Map base chart (x, x_dot, x_ddot) to Pinocchio (q, v, a) of the free-flyer."""
    R0, p0 = se3_from_freeflyer(q0_7)
    Rrel = euler_xyz(x6[3:6])
    q = freeflyer_from_se3(R0 @ Rrel, p0 + R0 @ x6[0:3])
    if xd6 is None:
        return q, None, None
    Jr = angular_jacobian(x6[3:6])
    vlin = Rrel.T @ xd6[0:3]
    omega = Jr @ xd6[3:6]
    v = np.concatenate([vlin, omega])
    if xdd6 is None:
        return q, v, None
    alin = Rrel.T @ xdd6[0:3] - _cross(omega, vlin)
    alpha = Jr @ xdd6[3:6] + angular_jacobian_dot(x6[3:6], xd6[3:6]) @ xd6[3:6]
    return q, v, np.concatenate([alin, alpha])


def base_pin_to_chart(q0_7, q7, v6=None, a6=None):
    """Inverse of :func:`base_chart_to_pin`."""
    R0, p0 = se3_from_freeflyer(q0_7)
    R, p = se3_from_freeflyer(q7)
    Rrel = R0.T @ R
    ang = euler_xyz_from_matrix(Rrel)
    x = np.concatenate([R0.T @ (p - p0), ang])
    if v6 is None:
        return x, None, None
    Jr = angular_jacobian(ang)
    xd_rot = np.linalg.solve(Jr, v6[3:6])
    xd = np.concatenate([Rrel @ v6[0:3], xd_rot])
    if a6 is None:
        return x, xd, None
    xdd_lin = Rrel @ (a6[0:3] + _cross(v6[3:6], v6[0:3]))
    xdd_rot = np.linalg.solve(Jr, a6[3:6] - angular_jacobian_dot(ang, xd_rot) @ xd_rot)
    return x, xd, np.concatenate([xdd_lin, xdd_rot])


# ------------------------------------------------------------------ batches (N rows at once)
def _euler_xyz_batch(angles):
    """:func:`euler_xyz` of each row of ``angles`` (N, 3) -> (N, 3, 3)."""
    ca, cb, cc = np.cos(angles).T
    sa, sb, sc = np.sin(angles).T
    R = np.empty((angles.shape[0], 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cb * cc, -cb * sc, sb
    R[:, 1, 0] = ca * sc + sa * sb * cc
    R[:, 1, 1] = ca * cc - sa * sb * sc
    R[:, 1, 2] = -sa * cb
    R[:, 2, 0] = sa * sc - ca * sb * cc
    R[:, 2, 1] = sa * cc + ca * sb * sc
    R[:, 2, 2] = ca * cb
    return R


def _rotation_batch(q7):
    """Rotation matrices (N, 3, 3) of the (normalised) quaternions ``q7[:, 3:7]``."""
    quat = q7[:, 3:7] / np.linalg.norm(q7[:, 3:7], axis=1)[:, None]
    x, y, z, w = quat.T
    R = np.empty((q7.shape[0], 3, 3))
    R[:, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[:, 0, 1] = 2.0 * (x * y - z * w)
    R[:, 0, 2] = 2.0 * (x * z + y * w)
    R[:, 1, 0] = 2.0 * (x * y + z * w)
    R[:, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[:, 1, 2] = 2.0 * (y * z - x * w)
    R[:, 2, 0] = 2.0 * (x * z - y * w)
    R[:, 2, 1] = 2.0 * (y * z + x * w)
    R[:, 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return R


def _quaternion_batch(R):
    """Return the unit quaternions ``[x, y, z, w]`` (N, 4) of rotation matrices (N, 3, 3).

    The branches of Eigen's ``Quaternion(Matrix3)`` (what :func:`freeflyer_from_se3` calls,
    via ``pin.Quaternion``): trace > 0, else the largest diagonal element, so that the sign
    of each quaternion is the one the single-row conversion gives.
    """
    N = R.shape[0]
    out = np.empty((N, 4))
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    pos = tr > 0.0
    if np.any(pos):
        Rp = R[pos]
        t = np.sqrt(tr[pos] + 1.0)
        f = 0.5 / t
        out[pos, 3] = 0.5 * t
        out[pos, 0] = (Rp[:, 2, 1] - Rp[:, 1, 2]) * f
        out[pos, 1] = (Rp[:, 0, 2] - Rp[:, 2, 0]) * f
        out[pos, 2] = (Rp[:, 1, 0] - Rp[:, 0, 1]) * f
    rest = np.flatnonzero(~pos)
    if rest.size:
        d = R[rest][:, [0, 1, 2], [0, 1, 2]]
        i = np.where(d[:, 1] > d[:, 0], 1, 0)
        i = np.where(d[:, 2] > d[np.arange(rest.size), i], 2, i)
        j = (i + 1) % 3
        k = (j + 1) % 3
        Rr = R[rest]
        r = np.arange(rest.size)
        t = np.sqrt(Rr[r, i, i] - Rr[r, j, j] - Rr[r, k, k] + 1.0)
        f = 0.5 / t
        out[rest, i] = 0.5 * t
        out[rest, 3] = (Rr[r, k, j] - Rr[r, j, k]) * f
        out[rest, j] = (Rr[r, j, i] + Rr[r, i, j]) * f
        out[rest, k] = (Rr[r, k, i] + Rr[r, i, k]) * f
    return out / np.linalg.norm(out, axis=1)[:, None]


def base_chart_to_pin_batch(q0_7, x6, xd6, xdd6):
    """:func:`base_chart_to_pin` of N rows at once: ``(q (N, 7), v (N, 6), a (N, 6))``.

    For the end states of a batch of one-step predictions (``Predictor.predict_steps``);
    agrees with the single-row function to rounding (``test/predictor/test_predict_steps.py``).
    """
    R0 = _rotation_batch(q0_7)
    Rrel = _euler_xyz_batch(x6[:, 3:6])
    q = np.empty((q0_7.shape[0], 7))
    q[:, 0:3] = q0_7[:, 0:3] + np.einsum('nij,nj->ni', R0, x6[:, 0:3])
    q[:, 3:7] = _quaternion_batch(R0 @ Rrel)
    b, c = x6[:, 4], x6[:, 5]
    cb, sb, cc, sc = np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    zero = np.zeros_like(b)
    Jr = np.stack([np.stack([cb * cc, sc, zero], -1), np.stack([-cb * sc, cc, zero], -1),
                   np.stack([sb, zero, zero + 1.0], -1)], 1)
    vlin = np.einsum('nji,nj->ni', Rrel, xd6[:, 0:3])
    omega = np.einsum('nij,nj->ni', Jr, xd6[:, 3:6])
    bd, cd = xd6[:, 4], xd6[:, 5]
    Jd = np.stack([np.stack([-sb * bd * cc - cb * sc * cd, cc * cd, zero], -1),
                   np.stack([sb * bd * sc - cb * cc * cd, -sc * cd, zero], -1),
                   np.stack([cb * bd, zero, zero], -1)], 1)
    alin = np.einsum('nji,nj->ni', Rrel, xdd6[:, 0:3]) - np.cross(omega, vlin)
    alpha = (np.einsum('nij,nj->ni', Jr, xdd6[:, 3:6])
             + np.einsum('nij,nj->ni', Jd, xd6[:, 3:6]))
    return q, np.concatenate([vlin, omega], 1), np.concatenate([alin, alpha], 1)
