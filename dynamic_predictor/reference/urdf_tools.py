# SPDX-License-Identifier: Apache-2.0
"""URDF helpers for the references: locate example-robot-data URDFs, strip them, load them.

The ``example-robot-data`` wheel ships only data (``import example_robot_data`` does not work):
its URDFs live under ``<site-packages>/cmeel.prefix/share/example-robot-data/robots``.
:func:`strip_urdf` removes ``visual``, ``collision``, ``transmission`` and ``gazebo`` elements
and every joint ``dynamics`` element (damping/friction), so that Pinocchio and MuJoCo read the
same bare kinematic tree with the same inertias.
"""

from __future__ import annotations

import os
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

#: Robots used by the project's reference checks: name -> path below the ``robots`` directory.
ROBOTS = {
    'ur5': 'ur_description/urdf/ur5_robot.urdf',
    'solo12': 'solo_description/robots/solo12.urdf',
    'double_pendulum': 'double_pendulum_description/urdf/double_pendulum.urdf',
}

_STRIP_TAGS = ('visual', 'collision', 'transmission', 'gazebo', 'dynamics')


def robots_dir() -> Path:
    """Return the example-robot-data ``robots`` directory (``$EXAMPLE_ROBOT_DATA_DIR`` wins)."""
    env = os.environ.get('EXAMPLE_ROBOT_DATA_DIR')
    candidates = [Path(env)] if env else []
    for entry in sys.path:
        candidates.append(Path(entry) / 'cmeel.prefix' / 'share' / 'example-robot-data' / 'robots')
    try:
        import pinocchio
        # .../cmeel.prefix/lib/python3.X/site-packages/pinocchio -> .../cmeel.prefix
        prefix = Path(pinocchio.__file__).resolve().parents[4]
        candidates.append(prefix / 'share' / 'example-robot-data' / 'robots')
    except Exception:  # pragma: no cover - only a fallback
        pass
    for cand in candidates:
        if cand.is_dir():
            return cand
    raise FileNotFoundError('example-robot-data robots directory not found; install the '
                            '`example-robot-data` wheel or set EXAMPLE_ROBOT_DATA_DIR')


def robot_urdf(name: str) -> Path:
    """Return the URDF path of a robot in :data:`ROBOTS` (e.g. ``'ur5'``, ``'solo12'``)."""
    try:
        rel = ROBOTS[name]
    except KeyError:
        raise KeyError(f'unknown robot {name!r}; known: {sorted(ROBOTS)}') from None
    return robots_dir() / rel


def _read_urdf_text(urdf: str | os.PathLike) -> str:
    text = str(urdf)
    if text.lstrip().startswith('<'):
        return text
    return Path(urdf).read_text()


def strip_urdf(urdf: str | os.PathLike) -> str:
    """Return the URDF (a path or an XML string) as a string without geometry and extras.

    Removed: ``visual``, ``collision``, ``transmission``, ``gazebo`` and joint ``dynamics``
    elements, anywhere in the tree. Links, inertials, joints, axes, origins and limits stay.
    """
    root = ET.fromstring(_read_urdf_text(urdf))
    for parent in list(root.iter()):
        for child in list(parent):
            if child.tag in _STRIP_TAGS:
                parent.remove(child)
    return ET.tostring(root, encoding='unicode')


def load_pinocchio(urdf: str | os.PathLike, floating_base: bool = False):
    """Build a ``pinocchio.Model`` from a URDF path or string (stripped first).

    With ``floating_base`` the root link gets a ``JointModelFreeFlyer`` named ``root_joint``.
    The model keeps Pinocchio's default gravity (0, 0, -9.81) m/s^2.
    """
    import pinocchio as pin

    xml = strip_urdf(urdf)
    if floating_base:
        return pin.buildModelFromXML(xml, pin.JointModelFreeFlyer())
    return pin.buildModelFromXML(xml)


def is_floating(model) -> bool:
    """Return True if the first joint of a ``pinocchio.Model`` is a free flyer."""
    return model.njoints > 1 and model.joints[1].shortname() == 'JointModelFreeFlyer'


def actuated_joints(model) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Return ``(names, idx_q, idx_v)`` of the actuated 1-DoF joints of a ``pinocchio.Model``.

    Actuated joints are all joints except the universe and a free-flyer root, in Pinocchio's
    order. Raises ``ValueError`` for joints with ``nq != 1`` or ``nv != 1`` (e.g. continuous
    joints), which the references do not support.
    """
    names, iq, iv = [], [], []
    start = 2 if is_floating(model) else 1
    for j in range(start, model.njoints):
        jm = model.joints[j]
        if jm.nq != 1 or jm.nv != 1:
            raise ValueError(f'joint {model.names[j]!r} ({jm.shortname()}) is not 1-DoF with '
                             'nq = nv = 1; unsupported by the references')
        names.append(model.names[j])
        iq.append(jm.idx_q)
        iv.append(jm.idx_v)
    return names, np.array(iq, dtype=int), np.array(iv, dtype=int)


def chain_urdf(name: str, joints: list[dict]) -> str:
    """Return a serial-chain URDF string built from a list of joint/link descriptions.

    Each entry of ``joints`` is a dict with keys ``type`` (``'revolute'`` or ``'prismatic'``),
    ``axis`` (3-vector), ``origin`` (xyz of the joint in the parent link frame), ``mass``,
    ``com`` (xyz in the child link frame) and ``inertia`` (``ixx iyy izz`` or a 6-vector
    ``ixx ixy ixz iyy iyz izz`` about the COM). The root link ``base_link`` is massless. Use it
    for small test systems (RR manipulator, spring-mass joint) that have closed forms.
    """
    def vec(x):
        return ' '.join(repr(float(c)) for c in x)

    parts = [f'<robot name="{name}">', '<link name="base_link"/>']
    parent = 'base_link'
    for i, jd in enumerate(joints, start=1):
        inertia = list(jd.get('inertia', (1e-3, 1e-3, 1e-3)))
        if len(inertia) == 3:
            inertia = [inertia[0], 0.0, 0.0, inertia[1], 0.0, inertia[2]]
        ixx, ixy, ixz, iyy, iyz, izz = (repr(float(c)) for c in inertia)
        child = f'link{i}'
        parts.append(
            f'<link name="{child}"><inertial><origin xyz="{vec(jd.get("com", (0, 0, 0)))}" '
            f'rpy="0 0 0"/><mass value="{float(jd["mass"])!r}"/><inertia ixx="{ixx}" '
            f'ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/></inertial></link>')
        parts.append(
            f'<joint name="joint{i}" type="{jd.get("type", "revolute")}">'
            f'<origin xyz="{vec(jd.get("origin", (0, 0, 0)))}" rpy="0 0 0"/>'
            f'<parent link="{parent}"/><child link="{child}"/>'
            f'<axis xyz="{vec(jd.get("axis", (0, 0, 1)))}"/>'
            f'<limit lower="-1e3" upper="1e3" effort="1e6" velocity="1e6"/></joint>')
        parent = child
    parts.append('</robot>')
    return '\n'.join(parts)


def rr_manipulator_urdf(l1: float = 0.5, l2: float = 0.4, m1: float = 1.0, m2: float = 0.8,
                        axis=(0.0, 1.0, 0.0)) -> str:
    """Return a planar RR manipulator URDF: two rods along z with point-like inertias.

    Link i is a uniform rod of length ``li`` and mass ``mi`` (COM at ``li / 2``, inertia
    ``mi li^2 / 12`` about the transverse axes, 1e-6 about its own axis); both joints rotate
    about ``axis``. Gravity (Pinocchio/MuJoCo default, -z) acts in the plane of motion.
    """
    def rod(m, length):
        i_t = m * length ** 2 / 12.0
        return (i_t, i_t, 1e-6)

    return chain_urdf('rr_manipulator', [
        dict(type='revolute', axis=axis, origin=(0, 0, 0), mass=m1, com=(0, 0, l1 / 2),
             inertia=rod(m1, l1)),
        dict(type='revolute', axis=axis, origin=(0, 0, l1), mass=m2, com=(0, 0, l2 / 2),
             inertia=rod(m2, l2)),
    ])
