# SPDX-License-Identifier: Apache-2.0
"""Plausibility bounds of measured and predicted states."""

import math

import numpy as np

from dynamic_predictor.online.config import PLAUSIBLE_POSITION, QUATERNION_NORM_TOL


class StateLimits:
    """Plausibility bounds of a measured joint state (and base state) of a model.

    Positions: the URDF's joint limits (Pinocchio's ``lowerPositionLimit`` /
    ``upperPositionLimit``) widened by ``position_margin``; joints without finite limits
    (continuous joints) within ``+-PLAUSIBLE_POSITION``. Velocities: ``velocity_scale`` times
    the URDF velocity limit, or ``max_velocity`` where the URDF has none. The base: position
    within ``PLAUSIBLE_POSITION``, twist components within ``max_velocity``, a unit
    quaternion. The same checks serve the topic and the service.
    """

    def __init__(self, model, position_margin, velocity_scale, max_velocity):
        pm = model.pin_model
        joints = model.joints
        self.names = list(model.joint_names)
        iq = np.array([j.idx_q for j in joints], dtype=int)
        iv = np.array([j.idx_v for j in joints], dtype=int)
        cont = np.array([j.kind == 'continuous' for j in joints], dtype=bool)
        lo, hi = pm.lowerPositionLimit[iq], pm.upperPositionLimit[iq]
        finite = (~cont & np.isfinite(lo) & np.isfinite(hi) & (hi > lo)
                  & (np.abs(lo) < PLAUSIBLE_POSITION) & (np.abs(hi) < PLAUSIBLE_POSITION))
        self.lower = np.where(finite, lo - position_margin, -PLAUSIBLE_POSITION)
        self.upper = np.where(finite, hi + position_margin, PLAUSIBLE_POSITION)
        vl = pm.velocityLimit[iv]
        has_v = np.isfinite(vl) & (vl > 0)
        self.velocity = np.where(has_v, velocity_scale * vl, max_velocity)
        self.max_velocity = float(max_velocity)
        # the bounds as Python floats: for a dozen joints a loop over them is several times
        # faster than numpy's comparisons and reductions (~2 us against ~15 us here), and a
        # NaN fails every comparison, so the loop checks finiteness too
        self._q_bounds = list(zip(self.lower.tolist(), self.upper.tolist()))
        self._v_bounds = self.velocity.tolist()

    def plausible(self, q, v):
        """Return True when joint positions and velocities are finite and within the bounds."""
        for x, (lo, hi) in zip(q.tolist(), self._q_bounds):
            if not lo <= x <= hi:
                return False
        for x, b in zip(v.tolist(), self._v_bounds):
            if not -b <= x <= b:
                return False
        return True

    def check(self, q, v):
        """Return '' for a plausible joint state (finite arrays, joint order), else the reason."""
        if self.plausible(q, v):
            return ''
        bad = np.flatnonzero(~((q >= self.lower) & (q <= self.upper)))
        if bad.size:
            i = int(bad[0])
            return (f'position of {self.names[i]} {q[i]:.6g} outside '
                    f'[{self.lower[i]:.6g}, {self.upper[i]:.6g}] (joint limits with margin)')
        i = int(np.flatnonzero(~(np.abs(v) <= self.velocity))[0])
        return f'velocity of {self.names[i]} {v[i]:.6g} beyond {self.velocity[i]:.6g}'

    def check_predicted(self, joint_q):
        """Return '' when predicted joint positions (rows) stay within the bounds, else why.

        A prediction that leaves the joint range by more than the margin within its horizon
        is not the robot's motion (a diverged solve that Newton still called converged).
        """
        if joint_q.shape[0] == 1:
            for x, (lo, hi) in zip(joint_q[0].tolist(), self._q_bounds):
                if not lo <= x <= hi:
                    break
            else:
                return ''
        elif (joint_q >= self.lower).all() and (joint_q <= self.upper).all():
            return ''
        k, i = (int(x[0]) for x in np.nonzero((joint_q < self.lower) | (joint_q > self.upper)))
        return (f'predicted position of {self.names[i]} {joint_q[k, i]:.6g} (point {k + 1}) '
                f'outside [{self.lower[i]:.6g}, {self.upper[i]:.6g}]: the solve diverged')

    def base_state(self, pose, twist):
        """Return ``(q_base (7), v_base (6), "")`` of a pose and twist, or ``(None, None, why)``.

        ``pose = [x, y, z, qx, qy, qz, qw]`` (the base in the world frame), ``twist = [vx,
        vy, vz, wx, wy, wz]`` (in the base frame, REP 105 / nav_msgs/Odometry), as Pinocchio's
        free-flyer ``q`` and ``v``. The quaternion must have norm 1 within
        ``QUATERNION_NORM_TOL``; it is normalized.
        """
        try:       # plain floats: a node reads them from the message bytes (~10 us less)
            x, y, z, qx, qy, qz, qw = (float(c) for c in pose)
            twist = [float(c) for c in twist]
        except (TypeError, ValueError):
            return None, None, 'base state: need a pose of 7 and a twist of 6 values'
        if len(twist) != 6:
            return None, None, 'base state: need a pose of 7 and a twist of 6 values'
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if not all(math.isfinite(c) for c in (x, y, z, norm, *twist)):
            return None, None, 'base state: non-finite pose or twist'
        if not abs(norm - 1.0) <= QUATERNION_NORM_TOL:
            return None, None, f'base state: quaternion norm {norm:.6g} is not 1'
        p, w = PLAUSIBLE_POSITION, self.max_velocity
        if not (all(-p <= c <= p for c in (x, y, z)) and all(-w <= c <= w for c in twist)):
            return None, None, (f'base state: position beyond {p:g} m or twist beyond {w:g}')
        return (np.array((x, y, z, qx / norm, qy / norm, qz / norm, qw / norm)),
                np.array(twist), '')
