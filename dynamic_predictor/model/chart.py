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
]


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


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
