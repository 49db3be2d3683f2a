# SPDX-License-Identifier: Apache-2.0
"""Smooth compliant point contact with a ground plane: the law every engine in the project uses.

This module is the single definition of the contact law. The compiled Taylor kernel
implements the same formulas in power-series arithmetic; the independent references (SciPy on
``pinocchio.aba`` and MuJoCo's passive-force callback) call :func:`contact_forces` below.

The law
-------
A contact point ``p`` (world frame) with velocity ``pdot`` meets the plane ``n . x = height``
(unit normal ``n`` pointing out of the ground). With

    delta  = height - n . p                  penetration (positive below the plane)
    ddelta = -n . pdot                       penetration rate
    x      = delta / eps
    s      = eps * softplus(x) = eps * log(1 + exp(x))    smoothed penetration (> 0)
    w      = sigmoid(x) = 1 / (1 + exp(-x))                smooth contact indicator (= ds/ddelta)
    v_t    = pdot - (n . pdot) n                            tangential (slip) velocity

the force on the robot at ``p`` is

    f_n = k s + c w ddelta                                  normal force (may be slightly
                                                            negative when separating fast)
    f_t = -mu k s v_t / sqrt(v_t . v_t + v_eps^2)           regularised Coulomb friction
    f   = f_n n + f_t

Every term is an analytic function of ``(p, pdot)``: no branch enters the Taylor series (an
implementation may pick between algebraically identical formulas of softplus by the sign of
the value, which changes rounding only). Far above the ground (``x << 0``) the force decays
like ``exp(x)``; deep in contact it tends to the linear spring-damper ``k delta + c ddelta``
plus friction bounded by ``mu k delta``. Friction uses the elastic part ``k s`` of the normal
force, which is positive, so it never pushes the foot along its slip direction.

Parameters (``ContactParameters``): ``stiffness`` k [N/m] (1e4-1e6), ``damping`` c [N s/m],
``smoothing`` eps [m] (well below the static penetration ``m g / (n_feet k)``),
``friction`` mu [-], ``slip_velocity`` v_eps [m/s] (the regularisation of Coulomb friction:
below it friction acts as a viscous damper of coefficient ``mu k s / v_eps``).

Configuration (robot YAML, see ``config/robots/README.md``)::

    contact:
      ground: {height: 0.0, normal: [0.0, 0.0, 1.0]}
      law: {stiffness: 2.0e4, damping: 40.0, smoothing: 1.0e-4, friction: 0.8,
            slip_velocity: 0.01}
      points:                      # frames of the Pinocchio model, offset in the frame
        - {frame: FL_FOOT, offset: [0.0, 0.0, 0.0]}

References: K. H. Hunt, F. R. E. Crossley, J. Appl. Mech. 42(2), 1975 (compliant contact);
M. A. Sherman, A. Seth, S. L. Delp, Procedia IUTAM 2, 2011 (smooth contact and regularised
friction in multibody simulation); P. Milenkovic, US 9,260,147, walking machine with
ground-contacting feet.
"""

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "ContactModel",
    "ContactParameters",
    "ContactPoint",
    "contact_forces",
    "contact_generalized_force",
    "contact_point_states",
    "softplus",
    "sigmoid",
]


def softplus(x):
    """``log(1 + exp(x))`` without overflow (elementwise)."""
    x = np.asarray(x, dtype=float)
    return np.maximum(x, 0.0) + np.log1p(np.exp(-np.abs(x)))


def sigmoid(x):
    """``1 / (1 + exp(-x))`` without overflow (elementwise)."""
    x = np.asarray(x, dtype=float)
    e = np.exp(-np.abs(x))
    return np.where(x >= 0.0, 1.0 / (1.0 + e), e / (1.0 + e))


@dataclass(frozen=True)
class ContactParameters:
    """Parameters of the smooth compliant law (units in the module docstring)."""

    stiffness: float = 2.0e4
    damping: float = 40.0
    smoothing: float = 1.0e-4
    friction: float = 0.8
    slip_velocity: float = 0.01

    def __post_init__(self):
        """Validate: stiffness, smoothing and slip velocity positive, others non-negative."""
        for name in ("stiffness", "smoothing", "slip_velocity"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"contact {name} must be positive and finite, got {val!r}")
        for name in ("damping", "friction"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val >= 0):
                raise ValueError(f"contact {name} must be non-negative and finite, got {val!r}")


@dataclass(frozen=True)
class ContactPoint:
    """A contact point: a frame of the Pinocchio model and an offset expressed in that frame."""

    frame: str
    offset: tuple = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ContactModel:
    """Contact points, a ground plane and the law's parameters."""

    points: tuple
    params: ContactParameters = field(default_factory=ContactParameters)
    height: float = 0.0
    normal: tuple = (0.0, 0.0, 1.0)

    def __post_init__(self):
        """Normalise and validate the ground normal and the points."""
        n = np.asarray(self.normal, dtype=float).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-12:
            raise ValueError(f"ground normal must be a non-zero 3-vector, got {self.normal!r}")
        object.__setattr__(self, "normal", tuple(float(c) for c in n / np.linalg.norm(n)))
        if not np.isfinite(self.height):
            raise ValueError("ground height must be finite")
        if len(self.points) == 0:
            raise ValueError("contact needs at least one point")
        for pt in self.points:
            off = np.asarray(pt.offset, dtype=float)
            if off.shape != (3,) or not np.all(np.isfinite(off)):
                raise ValueError(f"contact point {pt.frame!r}: offset must be a finite 3-vector")

    @classmethod
    def from_spec(cls, spec):
        """Build from the ``contact`` mapping of a robot config (schema in the docstring)."""
        if not isinstance(spec, dict):
            raise ValueError("contact: expected a mapping with 'points', 'law' and 'ground'")
        unknown = set(spec) - {"points", "law", "ground"}
        if unknown:
            raise ValueError(f"contact: unknown keys {sorted(unknown)}")
        ground = spec.get("ground") or {}
        law = spec.get("law") or {}
        bad = set(law) - set(ContactParameters.__dataclass_fields__)
        if bad:
            raise ValueError(f"contact.law: unknown keys {sorted(bad)}")
        points = []
        for item in spec.get("points") or []:
            if isinstance(item, str):
                item = {"frame": item}
            if "frame" not in item:
                raise ValueError(f"contact point {item!r} needs a 'frame'")
            points.append(ContactPoint(str(item["frame"]),
                                       tuple(float(c) for c in item.get("offset", (0, 0, 0)))))
        return cls(
            points=tuple(points),
            params=ContactParameters(**{k: float(v) for k, v in law.items()}),
            height=float(ground.get("height", 0.0)),
            normal=tuple(float(c) for c in ground.get("normal", (0.0, 0.0, 1.0))),
        )

    @property
    def frames(self):
        """Frame names of the contact points, in order."""
        return [pt.frame for pt in self.points]

    def forces(self, p, pdot):
        """World-frame forces on the robot at points ``p`` with velocities ``pdot`` (m, 3)."""
        return contact_forces(p, pdot, self.params, self.height, self.normal)


def contact_forces(p, pdot, params, height=0.0, normal=(0.0, 0.0, 1.0)):
    """Evaluate the contact law of the module docstring, vectorised over points.

    ``p``, ``pdot``: world positions and velocities of the contact points, shape (m, 3) or
    (3,). Returns the world-frame forces on the robot, same shape.
    """
    p = np.asarray(p, dtype=float)
    pdot = np.asarray(pdot, dtype=float)
    n = np.asarray(normal, dtype=float)
    eps = params.smoothing
    delta = height - p @ n
    ddelta = -(pdot @ n)
    x = delta / eps
    s = eps * softplus(x)
    w = sigmoid(x)
    fn = params.stiffness * s + params.damping * w * ddelta
    vn = pdot @ n
    vt = pdot - vn[..., None] * n
    slip = np.sqrt(np.sum(vt * vt, axis=-1) + params.slip_velocity ** 2)
    ft = -(params.friction * params.stiffness * s / slip)[..., None] * vt
    return fn[..., None] * n + ft


def contact_point_states(model, q, v):
    """World positions and velocities of the contact points of a :class:`RobotModel`.

    Plain Pinocchio (``forwardKinematics`` and frame placements): an implementation independent
    of the compiled kernel. Returns ``p, pdot`` of shape (m, 3).
    """
    import pinocchio as pin

    contact = model.contact
    pm = model.pin_model
    data = pm.createData()
    pin.forwardKinematics(pm, data, q, v)
    pin.updateFramePlacements(pm, data)
    p = np.zeros((len(contact.points), 3))
    pdot = np.zeros_like(p)
    for i, pt in enumerate(contact.points):
        fid = pm.getFrameId(pt.frame)
        oMf = data.oMf[fid]
        off = np.asarray(pt.offset, dtype=float)
        p[i] = oMf.translation + oMf.rotation @ off
        vf = pin.getFrameVelocity(pm, data, fid, pin.ReferenceFrame.LOCAL)
        pdot[i] = oMf.rotation @ (vf.linear + np.cross(vf.angular, off))
    return p, pdot


def contact_generalized_force(model, q, v):
    """Generalized force ``sum_i J_i(q)^T f_i`` of the contact forces (nv), plain Pinocchio.

    ``J_i`` is the world-aligned translational Jacobian of contact point ``i``; the forces come
    from :func:`contact_forces`. Zero when the model has no contact.
    """
    import pinocchio as pin

    contact = model.contact
    pm = model.pin_model
    if contact is None:
        return np.zeros(pm.nv)
    p, pdot = contact_point_states(model, q, v)
    f = contact.forces(p, pdot)
    data = pm.createData()
    pin.computeJointJacobians(pm, data, q)
    pin.updateFramePlacements(pm, data)
    tau = np.zeros(pm.nv)
    for i, pt in enumerate(contact.points):
        fid = pm.getFrameId(pt.frame)
        J = pin.getFrameJacobian(pm, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        # the point is offset from the frame origin: v_p = v_o + omega x (R off)
        r = data.oMf[fid].rotation @ np.asarray(pt.offset, dtype=float)
        Jp = J[:3] - _skew(r) @ J[3:]
        tau += Jp.T @ f[i]
    return tau


def _skew(r):
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
