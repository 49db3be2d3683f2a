# SPDX-License-Identifier: Apache-2.0
"""Robot model: a Pinocchio model plus joint compliance and an actuator model.

The equation of motion in the residual form used by the predictor is

    E(t) = RNEA(q, v, v_dot) + k (q - q_rest) + d v - tau_act(t) - tau_ext(t) = 0,
    tau_act(t) = tau_ff(t) + kp (q_des(t) - q) + kd (v_des(t) - v),

per joint (``RNEA`` includes Pinocchio's ``armature``). ``k``/``d`` are passive joint springs
and dampers, ``kp``/``kd`` the actuator's PD gains, ``q_des``/``v_des``/``tau_ff`` the commanded
set-points (polynomials in t over a step) and ``tau_ext`` any other applied joint torque. The
base of a floating-base robot carries no spring or actuator.

Effort limits: saturation ``|tau_act| <= effort_limit`` is not analytic, so it never enters
the Taylor series; :meth:`RobotModel.actuator_torque` and :meth:`RobotModel.saturated`
report it, and the caller (the predictor) decides (clip the command and re-solve, or shorten
the step).
"""

from dataclasses import dataclass
import os
from pathlib import Path
import sys
import sysconfig

import numpy as np
import pinocchio as pin

from . import chart as _chart
from .contact import ContactModel, contact_generalized_force

__all__ = ["RobotModel", "example_robot_data_dir", "config_dir", "JointInfo"]

REVOLUTE_JOINTS = {
    "JointModelRX": (1.0, 0.0, 0.0),
    "JointModelRY": (0.0, 1.0, 0.0),
    "JointModelRZ": (0.0, 0.0, 1.0),
    "JointModelRevoluteUnaligned": None,
}
CONTINUOUS_JOINTS = {
    "JointModelRUBX": (1.0, 0.0, 0.0),
    "JointModelRUBY": (0.0, 1.0, 0.0),
    "JointModelRUBZ": (0.0, 0.0, 1.0),
    "JointModelRevoluteUnboundedUnaligned": None,
}
PRISMATIC_JOINTS = {
    "JointModelPX": (1.0, 0.0, 0.0),
    "JointModelPY": (0.0, 1.0, 0.0),
    "JointModelPZ": (0.0, 0.0, 1.0),
    "JointModelPrismaticUnaligned": None,
}
FREEFLYER = "JointModelFreeFlyer"
# Chart-joint kinds in the kernel (must match kernel/taylor_rnea.hpp)
KIND_REVOLUTE = 0
KIND_PRISMATIC = 1


def _site_packages_candidates():
    paths = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    return [Path(p) for p in dict.fromkeys(paths)]


def example_robot_data_dir():
    """Return the ``robots`` directory of example-robot-data.

    Looked up, in order, in ``$EXAMPLE_ROBOT_DATA_DIR``; under every prefix of
    ``$AMENT_PREFIX_PATH`` and ``$CMAKE_PREFIX_PATH`` (``<prefix>/share/example-robot-data/
    robots``: where the ROS package ``ros-<distro>-example-robot-data`` and a CMake install put
    it); in pip's ``<site-packages>/cmeel.prefix/share/example-robot-data/robots`` (the
    ``example-robot-data`` wheel, which ships only the data: its Python loader module is a
    separate package that pins an older data release, so robots are loaded by path).
    """
    env = os.environ.get("EXAMPLE_ROBOT_DATA_DIR")
    if env:
        return Path(env)
    share = Path("share") / "example-robot-data" / "robots"
    prefixes = [Path(p) for var in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH")
                for p in os.environ.get(var, "").split(os.pathsep) if p]
    candidates = [p / share for p in prefixes]
    candidates += [sp / "cmeel.prefix" / share for sp in _site_packages_candidates()]
    for d in candidates:
        if d.is_dir():
            return d
    raise FileNotFoundError(
        "example-robot-data robots directory not found: looked in "
        + ", ".join(str(d) for d in candidates)
        + " (install ros-<distro>-example-robot-data or the example-robot-data wheel, or set "
        "EXAMPLE_ROBOT_DATA_DIR)")


CONFIG_DIR_ENV = "DYNAMIC_PREDICTOR_ROBOTS_DIR"


def config_dir():
    """Return the directory of the bundled robot configs.

    In order: ``$DYNAMIC_PREDICTOR_ROBOTS_DIR``; ``config/robots`` of the source tree; the
    installed ``<prefix>/share/dynamic_predictor/config/robots`` (colcon / pip data files),
    searched upwards from this file and under ``sys.prefix``.
    """
    env = os.environ.get(CONFIG_DIR_ENV)
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    candidates = [here.parents[2] / "config" / "robots"]
    share = Path("share") / "dynamic_predictor" / "config" / "robots"
    candidates += [parent / share for parent in here.parents]
    candidates.append(Path(sys.prefix) / share)
    for c in candidates:
        if (c / "rr_manipulator.yaml").is_file():
            return c
    raise FileNotFoundError(f"bundled robot configs not found (set ${CONFIG_DIR_ENV})")


def _refuse_mimic_joints(xml, source):
    """Raise ``ValueError`` when a moving joint of the URDF has a ``<mimic>`` tag.

    A mimic joint is a holonomic coupling ``q_j = multiplier * q_i + offset``; Pinocchio's
    URDF parser turns it into an independent joint unless asked otherwise, and the predictor
    has no mimic constraint -- predicting such a model as if the joint were free would be
    silently wrong.
    """
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise ValueError(f"{source}: not a valid URDF ({exc})") from None
    # (a <mimic> tag on a fixed joint, as in some grippers' URDFs, couples nothing)
    mimics = [(j.get("name"), j.find("mimic").get("joint")) for j in root.iter("joint")
              if j.find("mimic") is not None and j.get("type") != "fixed"]
    if mimics:
        listed = ", ".join(f"{a!r} mimics {b!r}" for a, b in mimics)
        raise ValueError(f"{source}: mimic joints are not supported ({listed}); the predictor "
                         "has no mimic constraint. Make the mimic joints fixed, or drop their "
                         "<mimic> tags to predict them as independent joints")


@dataclass
class JointInfo:
    """Per-joint data of a non-base 1-DOF joint."""

    name: str
    joint_id: int  # Pinocchio joint index
    idx_q: int
    idx_v: int
    kind: str  # "revolute", "continuous" or "prismatic"


class RobotModel:
    """A Pinocchio model with springs, dampers, armature and a PD actuator per joint.

    Build with :meth:`from_urdf` or :meth:`from_config`. Supported joints: revolute
    (including continuous and unaligned axes), prismatic, and a free-flyer root
    (``floating_base=True``).
    """

    def __init__(self, pin_model, floating_base=False, name=None, source=None):
        """Wrap an existing ``pinocchio.Model`` (use the ``from_*`` constructors instead)."""
        self.pin_model = pin_model
        self.floating_base = bool(floating_base)
        self.name = name or pin_model.name
        self.source = source
        self.joints = []
        for jid in range(1, pin_model.njoints):
            jm = pin_model.joints[jid]
            sn = jm.shortname()
            if sn == FREEFLYER:
                if jid != 1 or pin_model.parents[jid] != 0:
                    raise ValueError("a free-flyer is only supported as the root joint")
                continue
            if sn in REVOLUTE_JOINTS:
                kind = "revolute"
            elif sn in CONTINUOUS_JOINTS:
                kind = "continuous"
            elif sn in PRISMATIC_JOINTS:
                kind = "prismatic"
            elif "Mimic" in sn:
                raise ValueError(f"joint {pin_model.names[jid]!r} is a mimic joint: not supported "
                                 "(the predictor has no mimic constraint)")
            else:
                raise ValueError(f"joint {pin_model.names[jid]!r}: unsupported type {sn}")
            self.joints.append(JointInfo(pin_model.names[jid], jid, jm.idx_q, jm.idx_v, kind))
        has_free_flyer = pin_model.njoints > 1 and pin_model.joints[1].shortname() == FREEFLYER
        if self.floating_base != has_free_flyer:
            raise ValueError("floating_base flag does not match the model's root joint")
        nv = pin_model.nv
        self._by_name = {j.name: j for j in self.joints}
        self.stiffness = np.zeros(nv)
        self.damping = np.zeros(nv)
        self.rest_position = np.zeros(nv)
        self.kp = np.zeros(nv)
        self.kd = np.zeros(nv)
        self.effort_limit = np.full(nv, np.inf)
        lim = np.asarray(pin_model.effortLimit, dtype=float)
        for j in self.joints:
            if lim.size == nv and np.isfinite(lim[j.idx_v]) and lim[j.idx_v] < 1e300:
                self.effort_limit[j.idx_v] = lim[j.idx_v]
        self._data = pin_model.createData()
        # bumped whenever inertial data held by compiled kernels changes (armature)
        self.inertial_version = 0
        # index arrays of the chart conversions (joints are fixed after construction)
        lin = [j for j in self.joints if j.kind != "continuous"]
        cont = [j for j in self.joints if j.kind == "continuous"]
        self._lin_q = np.array([j.idx_q for j in lin], dtype=int)
        self._lin_v = np.array([j.idx_v for j in lin], dtype=int)
        self._cont_q = np.array([j.idx_q for j in cont], dtype=int)
        self._cont_v = np.array([j.idx_v for j in cont], dtype=int)
        # foot-ground contact (None: no contact); see dynamic_predictor/model/contact.py
        self.contact = None
        self.contact_version = 0

    # ----------------------------------------------------------------------------------
    # construction
    # ----------------------------------------------------------------------------------
    @classmethod
    def from_urdf(cls, path_or_xml, floating_base=False, gravity=(0.0, 0.0, -9.81), name=None):
        """Build from a URDF file path or a URDF XML string.

        ``floating_base=True`` adds a Pinocchio free-flyer root joint. ``gravity`` is the
        gravity vector in the world frame (m/s^2).
        """
        text = str(path_or_xml)
        is_xml = text.lstrip().startswith("<")
        _refuse_mimic_joints(text if is_xml else Path(text).read_text(), text if not is_xml
                             else "<xml>")
        root = pin.JointModelFreeFlyer() if floating_base else None
        if is_xml:
            model = (pin.buildModelFromXML(text, root) if root is not None
                     else pin.buildModelFromXML(text))
            source = "<xml>"
        else:
            model = (pin.buildModelFromUrdf(text, root) if root is not None
                     else pin.buildModelFromUrdf(text))
            source = text
        model.gravity = pin.Motion(np.asarray(gravity, dtype=float), np.zeros(3))
        return cls(model, floating_base=floating_base, name=name, source=source)

    @classmethod
    def from_config(cls, name_or_path):
        """Build a bundled robot (``config/robots/<name>.yaml``) or one from a YAML file.

        The schema is documented in ``config/robots/README.md``.
        """
        import yaml

        p = Path(name_or_path)
        if not p.suffix:
            p = config_dir() / f"{name_or_path}.yaml"
        with open(p) as fh:
            cfg = yaml.safe_load(fh)
        if "urdf" in cfg:
            urdf = (p.parent / cfg["urdf"]).resolve()
        elif "example_robot_data" in cfg:
            urdf = example_robot_data_dir() / cfg["example_robot_data"]
        else:
            raise ValueError(f"{p}: needs 'urdf' or 'example_robot_data'")
        model = cls.from_urdf(
            str(urdf),
            floating_base=bool(cfg.get("floating_base", False)),
            gravity=tuple(cfg.get("gravity", (0.0, 0.0, -9.81))),
            name=cfg.get("name", p.stem),
        )
        model.config = cfg
        model.apply_parameters(cfg)
        return model

    def apply_parameters(self, spec):
        """Apply the ``armature``, ``springs`` and ``actuators`` sections of a config mapping.

        Same schema as the robot YAML (``config/robots/README.md``): ``armature: {joint:
        value}``, ``springs: {joint: {stiffness, damping, rest_position}}``, ``actuators:
        {default: {kp, kd, effort_limit}, joint: {...}}``, ``contact: {points, law, ground}``
        (:meth:`ContactModel.from_spec`); other keys are ignored.
        """
        for jname, val in (spec.get("armature") or {}).items():
            self.set_armature(jname, float(val))
        for jname, joint_spec in (spec.get("springs") or {}).items():
            self.set_joint_spring(jname, **{k: float(v) for k, v in joint_spec.items()})
        if spec.get("contact") is not None:
            self.set_contact(ContactModel.from_spec(spec["contact"]))
        act = spec.get("actuators") or {}
        default = act.get("default") or {}
        for j in self.joints:
            joint_spec = dict(default)
            joint_spec.update(act.get(j.name) or {})
            if joint_spec:
                self.set_actuator(j.name, **{k: float(v) for k, v in joint_spec.items()})

    # ----------------------------------------------------------------------------------
    # properties
    # ----------------------------------------------------------------------------------
    @property
    def nq(self):
        """Number of configuration variables (Pinocchio ``q``)."""
        return self.pin_model.nq

    @property
    def nv(self):
        """Number of velocity variables (Pinocchio ``v``; equals the chart dimension)."""
        return self.pin_model.nv

    @property
    def joint_names(self):
        """Names of the non-base 1-DOF joints, in velocity order."""
        return [j.name for j in self.joints]

    @property
    def gravity(self):
        """Gravity vector in the world frame."""
        return np.array(self.pin_model.gravity.linear)

    @property
    def armature(self):
        """Rotor inertias (Pinocchio ``armature``), per velocity index."""
        return np.array(self.pin_model.armature)

    def joint(self, name):
        """Return the :class:`JointInfo` of joint ``name``."""
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no joint {name!r}; joints: {self.joint_names}") from None

    # ----------------------------------------------------------------------------------
    # compliance and actuators
    # ----------------------------------------------------------------------------------
    def set_joint_spring(self, name, stiffness=0.0, damping=0.0, rest_position=0.0):
        """Set a linear spring (N m/rad or N/m) and damper on joint ``name``.

        Torque on the joint: ``-stiffness (q - rest_position) - damping v``. Stiff values
        (1e6 N m/rad) are fine: the term is linear and enters the series exactly.
        """
        j = self.joint(name)
        if stiffness < 0 or damping < 0:
            raise ValueError("stiffness and damping must be non-negative")
        self.stiffness[j.idx_v] = stiffness
        self.damping[j.idx_v] = damping
        self.rest_position[j.idx_v] = rest_position

    def set_actuator(self, name, kp=None, kd=None, effort_limit=None):
        """Set the PD gains and/or effort limit of the actuator of joint ``name``."""
        j = self.joint(name)
        if kp is not None:
            self.kp[j.idx_v] = kp
        if kd is not None:
            self.kd[j.idx_v] = kd
        if effort_limit is not None:
            if effort_limit <= 0:
                raise ValueError("effort_limit must be positive")
            self.effort_limit[j.idx_v] = effort_limit

    def check_predictable(self):
        """Raise ``ValueError`` with the reason when the model cannot be predicted.

        A model needs at least one moving joint (a fixed-base URDF whose joints are all
        fixed has nothing to predict).
        """
        if self.nv == 0:
            raise ValueError(f'robot {self.name!r} has no moving joint: nothing to predict '
                             '(all joints of the URDF are fixed)')

    def set_contact(self, contact):
        """Set (or with ``None`` remove) the foot-ground :class:`~.contact.ContactModel`.

        Every contact point must name a frame of the Pinocchio model; a compiled kernel
        built from this model picks the change up at its next call (``contact_version``).
        """
        if contact is not None:
            if not isinstance(contact, ContactModel):
                raise TypeError("contact must be a ContactModel or None")
            missing = [f for f in contact.frames if not self.pin_model.existFrame(f)]
            if missing:
                raise ValueError(f"contact frames not in the model: {missing}")
        self.contact = contact
        self.contact_version += 1

    def set_armature(self, name, value):
        """Set the rotor inertia (Pinocchio armature) of joint ``name``."""
        j = self.joint(name)
        self.pin_model.armature[j.idx_v] = value
        self._data = self.pin_model.createData()
        self.inertial_version += 1

    @property
    def feedback_stiffness(self):
        """Total state-proportional stiffness ``k + kp`` per velocity index."""
        return self.stiffness + self.kp

    @property
    def feedback_damping(self):
        """Total velocity-proportional damping ``d + kd`` per velocity index."""
        return self.damping + self.kd

    def _joint_angles(self, q):
        """Joint coordinate per velocity index (0 for base rows)."""
        th = np.zeros(self.nv)
        for j in self.joints:
            if j.kind == "continuous":
                th[j.idx_v] = np.arctan2(q[j.idx_q + 1], q[j.idx_q])
            else:
                th[j.idx_v] = q[j.idx_q]
        return th

    def joint_angles_batch(self, Q):
        """:meth:`_joint_angles` of each row of ``Q`` (N, nq) -> (N, nv)."""
        Q = np.asarray(Q, dtype=float)
        th = np.zeros((Q.shape[0], self.nv))
        th[:, self._lin_v] = Q[:, self._lin_q]
        if self._cont_q.size:
            th[:, self._cont_v] = np.arctan2(Q[:, self._cont_q + 1], Q[:, self._cont_q])
        return th

    def applied_torque_coefficients(self, order, tau_ff=None, q_des=None, v_des=None,
                                    tau_ext=None):
        """Series ``B[0..order]`` of the state-independent applied torque (shape (K+1, nv)).

        ``B = tau_ff + kp q_des + kd v_des + k q_rest + tau_ext`` where every argument is an
        array of polynomial coefficients in t of shape (m, nv) (fewer rows than ``order+1``
        means zero higher coefficients; a 1-D array is a constant). The residual is then
        ``E = RNEA + (k + kp) q + (d + kd) v - B``.
        """
        K1 = order + 1
        B = np.zeros((K1, self.nv))

        def add(coeffs, gain=None):
            if coeffs is None:
                return
            c = np.atleast_2d(np.asarray(coeffs, dtype=float))
            if c.shape[1] != self.nv:
                raise ValueError(f"coefficients must have {self.nv} columns")
            m = min(K1, c.shape[0])
            B[:m] += c[:m] if gain is None else gain * c[:m]

        add(tau_ff)
        add(q_des, self.kp)
        add(v_des, self.kd)
        add(tau_ext)
        B[0] += self.stiffness * self.rest_position
        return B

    def actuator_torque(self, q, v, q_des=None, v_des=None, tau_ff=None):
        """Unsaturated actuator torque ``tau_ff + kp (q_des - q) + kd (v_des - v)`` (nv)."""
        th = self._joint_angles(q)
        tau = np.zeros(self.nv) if tau_ff is None else np.array(tau_ff, dtype=float)
        if q_des is not None:
            tau += self.kp * (np.asarray(q_des) - th)
        if v_des is not None:
            tau += self.kd * (np.asarray(v_des) - v)
        elif np.any(self.kd):
            tau -= self.kd * v
        if q_des is None and np.any(self.kp):
            tau -= self.kp * th
        return tau

    def saturated(self, tau_act):
        """Boolean mask of joints whose actuator torque exceeds the effort limit."""
        return np.abs(tau_act) > self.effort_limit

    def passive_torque(self, q, v):
        """Spring and damper torque ``-k (q - q_rest) - d v`` (nv)."""
        return -self.stiffness * (self._joint_angles(q) - self.rest_position) - self.damping * v

    def residual(self, q, v, a, q_des=None, v_des=None, tau_ff=None, tau_ext=None):
        """Point value of the residual E = RNEA - passive - actuator - external - contact (nv).

        The contact term is :func:`~.contact.contact_generalized_force` (plain Pinocchio) when
        ``self.contact`` is set.
        """
        tau = pin.rnea(self.pin_model, self._data, q, v, a).copy()
        if self.contact is not None:
            tau -= contact_generalized_force(self, q, v)
        tau -= self.passive_torque(q, v)
        tau -= self.actuator_torque(q, v, q_des, v_des, tau_ff)
        if tau_ext is not None:
            tau -= tau_ext
        return tau

    # ----------------------------------------------------------------------------------
    # charts (see chart.py)
    # ----------------------------------------------------------------------------------
    def chart_to_pin(self, q0, x, x_dot=None, x_ddot=None):
        """Map chart (x, x_dot, x_ddot) around ``q0`` to Pinocchio (q, v, a)."""
        q = np.array(q0, dtype=float)
        v = None if x_dot is None else np.array(x_dot, dtype=float)
        a = None if x_ddot is None else np.array(x_ddot, dtype=float)
        q[self._lin_q] += x[self._lin_v]
        if self._cont_q.size:
            c = self._cont_q
            th = np.arctan2(q0[c + 1], q0[c]) + x[self._cont_v]
            q[c], q[c + 1] = np.cos(th), np.sin(th)
        if self.floating_base:
            qb, vb, ab = _chart.base_chart_to_pin(
                q0[:7], x[:6], None if x_dot is None else x_dot[:6],
                None if x_ddot is None or x_dot is None else x_ddot[:6])
            q[:7] = qb
            if v is not None:
                v[:6] = vb
            if a is not None:
                a[:6] = ab
        return q, v, a

    def chart_to_pin_batch(self, Q0, X, XD, XDD):
        """:meth:`chart_to_pin` of N rows: ``Q0`` (N, nq), ``X``, ``XD``, ``XDD`` (N, nv)."""
        Q = np.array(Q0, dtype=float)
        V = np.array(XD, dtype=float)
        A = np.array(XDD, dtype=float)
        Q[:, self._lin_q] += X[:, self._lin_v]
        if self._cont_q.size:
            c = self._cont_q
            th = np.arctan2(Q0[:, c + 1], Q0[:, c]) + X[:, self._cont_v]
            Q[:, c], Q[:, c + 1] = np.cos(th), np.sin(th)
        if self.floating_base:
            Q[:, :7], V[:, :6], A[:, :6] = _chart.base_chart_to_pin_batch(
                np.asarray(Q0, dtype=float)[:, :7], X[:, :6], XD[:, :6], XDD[:, :6])
        return Q, V, A

    def chart_velocity_jacobian(self, x):
        """Return ``J(x)`` with Pinocchio ``v = J(x) x_dot`` (nv, nv); identity at x = 0.

        The chart residual is ``J(x)^T`` times Pinocchio's generalized force (power
        equivalence); for a fixed base ``J`` is the identity.
        """
        J = np.eye(self.nv)
        if self.floating_base:
            J[0:3, 0:3] = _chart.euler_xyz(x[3:6]).T
            J[3:6, 3:6] = _chart.angular_jacobian(x[3:6])
        return J

    def pin_to_chart(self, q0, q, v=None, a=None):
        """Map Pinocchio (q, v, a) to chart (x, x_dot, x_ddot) around ``q0``."""
        x = np.zeros(self.nv)
        xd = None if v is None else np.array(v, dtype=float)
        xdd = None if a is None else np.array(a, dtype=float)
        q = np.asarray(q, dtype=float)
        q0 = np.asarray(q0, dtype=float)
        x[self._lin_v] = q[self._lin_q] - q0[self._lin_q]
        if self._cont_q.size:
            c = self._cont_q
            d = np.arctan2(q[c + 1], q[c]) - np.arctan2(q0[c + 1], q0[c])
            x[self._cont_v] = (d + np.pi) % (2 * np.pi) - np.pi
        if self.floating_base:
            xb, xdb, xddb = _chart.base_pin_to_chart(
                q0[:7], q[:7], None if v is None else v[:6],
                None if a is None or v is None else a[:6])
            x[:6] = xb
            if xd is not None:
                xd[:6] = xdb
            if xdd is not None:
                xdd[:6] = xddb
        return x, xd, xdd

    # ----------------------------------------------------------------------------------
    # helpers
    # ----------------------------------------------------------------------------------
    def random_state(self, rng, scale_v=1.0, scale_a=1.0):
        """Random (q, v, a) within joint limits where finite (for tests and benchmarks)."""
        m = self.pin_model
        lo = np.where(np.isfinite(m.lowerPositionLimit), m.lowerPositionLimit, -np.pi)
        hi = np.where(np.isfinite(m.upperPositionLimit), m.upperPositionLimit, np.pi)
        lo = np.maximum(lo, -np.pi)
        hi = np.minimum(hi, np.pi)
        q = pin.neutral(m)
        for j in self.joints:
            i = j.idx_q
            if j.kind == "continuous":
                th = rng.uniform(-np.pi, np.pi)
                q[i], q[i + 1] = np.cos(th), np.sin(th)
            else:
                q[i] = rng.uniform(lo[i], hi[i]) if hi[i] > lo[i] else rng.uniform(-1, 1)
        if self.floating_base:
            q[:3] = rng.normal(size=3)
            quat = rng.normal(size=4)
            q[3:7] = quat / np.linalg.norm(quat)
        v = scale_v * rng.normal(size=self.nv)
        a = scale_a * rng.normal(size=self.nv)
        return q, v, a
