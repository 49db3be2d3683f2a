# SPDX-License-Identifier: Apache-2.0
"""Hard cases kept out of the calibration matrix: a stiff pendulum and a light wrist.

* ``stiff_double_pendulum``: example-robot-data's double pendulum with undamped joint springs
  whose fast mode is 4.2e3 rad/s (slow one 6.1e2 rad/s), released 0.05 rad from rest. At
  1-5 ms steps the fast mode is far from resolved (h omega = 4-21).
* ``tiago_light_wrist``: TIAGo's arm without hand (``tiago_no_hand.urdf``), whose last link
  has 4e-6 kg m^2 about its joint axis: a smooth 1 N m-scale torque spins it up to ~4e4 rad/s.
  Its two wheels are continuous joints.

Each case has a twin Pinocchio model with every continuous joint made revolute (wide limits,
same dynamics, one angle per joint) for references that need ``nq == nv``
(:func:`dynamic_predictor.reference.aba.simulate_aba`); :func:`angles` maps a configuration of
the case's model to the twin's angles. ``scripts/make_heldout_references.py`` integrates the
twins with SciPy DOP853 and Radau into ``test/data/heldout_<name>.npz``.
"""

from dataclasses import dataclass
import re

import numpy as np

from .forces import Sinusoid

__all__ = ['HeldoutCase', 'heldout_case', 'HELDOUT_CASES', 'angles']

HELDOUT_CASES = ('stiff_double_pendulum', 'tiago_light_wrist')


@dataclass
class HeldoutCase:
    """A held-out case: the model to predict, its revolute twin, start and inputs."""

    name: str
    model: object            # dynamic_predictor RobotModel, springs set
    twin: object             # pinocchio.Model with nq == nv
    q0: np.ndarray           # start configuration of ``model`` (Pinocchio)
    v0: np.ndarray
    duration: float
    springs: dict | None     # for simulate_aba (k, d, q_rest per joint) or None
    torque: Sinusoid | None  # joint torque (model.joint_names order) or None

    def torque_nv(self):
        """Return the torque as a callable ``t -> (nv,)`` for ``Predictor.predict`` (or None)."""
        if self.torque is None:
            return None
        return lambda t, f=self.torque: np.asarray(f(t), dtype=float)


def _revolute_twin(xml):
    """Return the URDF with every continuous joint revolute (limits beyond any motion)."""
    def repl(match):
        return (match.group(0).replace('type="continuous"', 'type="revolute"')
                + '<limit lower="-1e9" upper="1e9" effort="1e3" velocity="1e9"/>')
    return re.sub(r'<joint\s+name="[^"]*"\s+type="continuous"\s*>', repl, xml)


def angles(model, q):
    """Joint angles (nv,) of a configuration of ``model`` (continuous joints: atan2)."""
    q = np.asarray(q, dtype=float)
    th = np.empty(model.nv)
    for j in model.joints:
        if j.kind == 'continuous':
            th[j.idx_v] = np.arctan2(q[j.idx_q + 1], q[j.idx_q])
        else:
            th[j.idx_v] = q[j.idx_q]
    return th


def _from_angles(model, th):
    q = np.empty(model.nq)
    for j in model.joints:
        if j.kind == 'continuous':
            q[j.idx_q:j.idx_q + 2] = np.cos(th[j.idx_v]), np.sin(th[j.idx_v])
        else:
            q[j.idx_q] = th[j.idx_v]
    return q


def heldout_case(name):
    """Return the :class:`HeldoutCase` ``name`` (one of :data:`HELDOUT_CASES`)."""
    import pinocchio as pin

    from dynamic_predictor.model import RobotModel, example_robot_data_dir

    if name == 'stiff_double_pendulum':
        path = example_robot_data_dir() / 'double_pendulum_description' / 'urdf' / \
            'double_pendulum.urdf'
        model = RobotModel.from_urdf(str(path))
        q0 = np.array([0.3, -0.2])
        # k such that the fast mode of M(q0)^-1 K is 4.2e3 rad/s (the slow one is 6.1e2)
        k = 7.1e3
        rest = q0 + 0.05
        for i, joint in enumerate(model.joint_names):
            model.set_joint_spring(joint, stiffness=k, damping=0.0, rest_position=rest[i])
        n = model.nv
        return HeldoutCase(name, model, model.pin_model, q0, np.zeros(n), 0.5,
                           dict(k=np.full(n, k), d=np.zeros(n), q_rest=rest), None)
    if name == 'tiago_light_wrist':
        path = example_robot_data_dir() / 'tiago_description' / 'robots' / 'tiago_no_hand.urdf'
        xml = path.read_text()
        model = RobotModel.from_urdf(xml)
        twin = pin.buildModelFromXML(_revolute_twin(xml))
        n = model.nv
        rng = np.random.default_rng(1)
        th0, v0 = rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n)
        torque = Sinusoid.random(n, 1.0, seed=3)
        return HeldoutCase(name, model, twin, _from_angles(model, th0), v0, 0.4, None, torque)
    raise KeyError(f'unknown held-out case {name!r}; known: {HELDOUT_CASES}')
