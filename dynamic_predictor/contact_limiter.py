# SPDX-License-Identifier: Apache-2.0
"""Contact step limiter: a priori sub-steps of fixed HOP steps near foot touch-down / lift-off.

Why. The contact law (:mod:`dynamic_predictor.model.contact`) is analytic, but its softplus
``log(1 + exp(x))`` and sigmoid of ``x = delta / eps`` have complex singularities at
``x = +-i pi (2k + 1)``. Along a trajectory ``x(t) ~ x0 + (xdot) t`` the contact force's
Taylor series in time -- what the HOP step (patent US 9,260,147) solves with -- therefore
converges only within

    r_n = eps * sqrt(x0^2 + pi^2) / |d delta / dt|

of the step start. A step of size ``h`` truncates the series at order ``N`` with an error
~ ``(h / r_n)^(N + 1)``: deep in contact or far in the air ``r_n`` is large, but a foot
crossing the smoothing zone (``x ~ 0``) at touch-down speed ``v`` has ``r_n = eps pi / v``
(0.36 ms for eps = 0.1 mm at 0.87 m/s): a fixed step of 0.25-1 ms is near or beyond the radius
and its result is inaccurate (or Newton fails), however many Newton iterations it takes.

The regularised friction ``v_t / sqrt(|v_t|^2 + v_eps^2)`` likewise has singularities at
``|v_t|^2 = -v_eps^2``, radius ``r_t ~ sqrt(|v_t|^2 + v_eps^2) / |d v_t / dt|``; it matters only
while the point carries load (friction is ``mu k s``, ``s`` the smoothed penetration).

What. Before each fixed step of the output grid, :meth:`ContactStepLimiter.substeps` estimates
from the step-start state (contact point positions, velocities and -- from the previous step's
polynomial, when there is one -- accelerations, by plain Pinocchio forward kinematics) the
smallest radius over the contact points for the coming interval and returns the number of equal
sub-steps ``2**k`` with ``h / 2**k <= RHO * r`` (``k <= MAX_LEVEL``). For the normal radius the
penetration is extrapolated over the interval (quadratically when the acceleration is known,
over ``INTERVAL_MARGIN * h``): a foot that reaches the smoothing zone within the interval gets
the radius at the smallest ``|x|`` it reaches, with the largest ``|d delta/dt|`` of the interval.
Both engines call the same function from the same state, so they take the same sub-steps.

The sub-steps are ordinary fixed HOP steps of ``h / 2**k`` (start data by Eq. 18, dense output
per sub-step, exactly like the split-on-failure fallback of
:meth:`dynamic_predictor.core.HOPSolver.step`); the grid of fixed steps stays the same.
"""

import numpy as np

__all__ = ['ContactStepLimiter', 'RHO', 'MAX_LEVEL']

RHO = 0.25          # sub-step / radius ratio: (RHO)^(N+1) <= 1e-6 for N >= 9 (p2q3: 6e-5 per
#   unit radius; measured accuracy in test/test_contact_fixed_step.py)
MAX_LEVEL = 6       # at most 2**6 = 64 sub-steps per fixed step (1 ms -> 15.6 us)
INTERVAL_MARGIN = 1.5   # extrapolate the penetration over this x h (unmodelled jerk)
POLE = np.pi        # |Im x| of the softplus / sigmoid singularities nearest the real axis
FRICTION_ACTIVE_X = -8.0  # friction radius counted only where x may exceed this over the
#   interval (softplus(-8) = 3.4e-4: friction below 7e-4 N at k eps = 2 N, mu 0.8)


class ContactStepLimiter:
    """Sub-step counts for fixed steps of a model with contact (see the module docstring).

    ``model``: a :class:`~dynamic_predictor.model.RobotModel` with ``contact`` set. The
    Pinocchio data and frame ids are cached; :attr:`last` holds the radii of the last call
    (``normal``, ``friction`` in seconds, ``limit``: which one limited).
    """

    def __init__(self, model, rho=RHO, max_level=MAX_LEVEL, friction=True):
        import pinocchio as pin
        if model.contact is None:
            raise ValueError('the contact step limiter needs a model with contact')
        self.model = model
        self.rho = float(rho)
        self.max_level = int(max_level)
        self.friction = bool(friction)
        self._pin = pin
        self._data = model.pin_model.createData()
        self._version = None
        self.last = None
        self._setup()

    def _setup(self):
        m = self.model
        c = m.contact
        pm = m.pin_model
        self._fids = [pm.getFrameId(pt.frame) for pt in c.points]
        self._off = [np.asarray(pt.offset, dtype=float) for pt in c.points]
        self._n = np.asarray(c.normal, dtype=float)
        self._height = float(c.height)
        self._eps = c.params.smoothing
        self._veps = c.params.slip_velocity
        self._version = getattr(m, 'contact_version', 0)

    def point_states(self, q, v, a=None):
        """World positions, velocities and (if ``a``) classical accelerations, each (m, 3)."""
        if getattr(self.model, 'contact_version', 0) != self._version:
            self._setup()
        pin = self._pin
        pm, data = self.model.pin_model, self._data
        if a is None:
            pin.forwardKinematics(pm, data, q, v)
        else:
            pin.forwardKinematics(pm, data, q, v, a)
        m = len(self._fids)
        p = np.empty((m, 3))
        pd = np.empty((m, 3))
        pdd = None if a is None else np.empty((m, 3))
        local = pin.ReferenceFrame.LOCAL
        for i, (fid, off) in enumerate(zip(self._fids, self._off)):
            oMf = pin.updateFramePlacement(pm, data, fid)
            R = oMf.rotation
            vf = pin.getFrameVelocity(pm, data, fid, local)
            w, lin = vf.angular, vf.linear
            p[i] = oMf.translation + R @ off
            vo = lin + _cross(w, off)
            pd[i] = R @ vo
            if a is not None:
                af = pin.getFrameAcceleration(pm, data, fid, local)
                # classical acceleration of the offset point, in the frame then the world
                acc = af.linear + _cross(af.angular, off) + _cross(w, vo)
                pdd[i] = R @ acc
        return p, pd, pdd

    def radii(self, q, v, a, h):
        """Smallest normal and friction series radii (s) over the points for ``[0, h]``."""
        p, pd, pdd = self.point_states(q, v, a)
        n = self._n
        eps = self._eps
        T = INTERVAL_MARGIN * h      # extrapolation interval
        delta = self._height - p @ n
        ddelta = -(pd @ n)
        dd2 = np.zeros_like(delta) if pdd is None else -(pdd @ n)
        r_n = np.inf
        r_t = np.inf
        for i in range(len(delta)):
            x_lo, x_hi, rate = _range_over(delta[i], ddelta[i], dd2[i], T)
            x_lo, x_hi = x_lo / eps, x_hi / eps
            x_min = 0.0 if x_lo <= 0.0 <= x_hi else min(abs(x_lo), abs(x_hi))
            if rate > 0.0:
                r_n = min(r_n, eps * np.hypot(x_min, POLE) / rate)
            if self.friction and pdd is not None and x_hi > FRICTION_ACTIVE_X:
                vt = pd[i] - (pd[i] @ n) * n
                at = pdd[i] - (pdd[i] @ n) * n
                at_norm = float(np.linalg.norm(at))
                if at_norm > 0.0:
                    # smallest |v_t| reached over the interval (linear in time)
                    vt_min = _min_norm_linear(vt, at, T)
                    r_t = min(r_t, np.hypot(vt_min, self._veps) / at_norm)
        return r_n, r_t

    def substeps(self, q, v, a, h, interval=None):
        """Return the number of equal sub-steps (a power of two) of a fixed step ``h``.

        ``interval`` (>= h): the radii are the smallest over ``[0, interval]`` (default
        ``h``): a caller asking for a whole input segment of several fixed steps at once.
        """
        r_n, r_t = self.radii(q, v, a, h if interval is None else max(h, interval))
        r = min(r_n, r_t)
        level = 0
        while level < self.max_level and h / 2 ** level > self.rho * r:
            level += 1
        self.last = dict(normal=r_n, friction=r_t, limit='normal' if r_n <= r_t else 'friction',
                         level=level)
        return 2 ** level


def _cross(a, b):
    """Cross product of two 3-vectors (``np.cross`` costs ~20 us per call)."""
    return np.array((a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]))


def _range_over(d0, d1, d2, T):
    """Range ``(lo, hi)`` of ``d0 + d1 s + d2 s^2 / 2`` over ``s`` in ``[0, T]`` and max |rate|."""
    vals = [d0, d0 + d1 * T + 0.5 * d2 * T * T]
    if d2 != 0.0:
        s = -d1 / d2
        if 0.0 < s < T:
            vals.append(d0 + d1 * s + 0.5 * d2 * s * s)
    rate = max(abs(d1), abs(d1 + d2 * T))
    return min(vals), max(vals), rate


def _min_norm_linear(v0, a, T):
    """Smallest ``|v0 + a s|`` over ``s`` in ``[0, T]``."""
    aa = float(a @ a)
    s = 0.0 if aa == 0.0 else min(max(-float(v0 @ a) / aa, 0.0), T)
    return float(np.linalg.norm(v0 + a * s))
