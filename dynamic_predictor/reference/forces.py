# SPDX-License-Identifier: Apache-2.0
"""The joint force law applied on top of the rigid-body dynamics (shared by all references).

Both references (:mod:`.aba` on Pinocchio, :mod:`.mujoco_sim` on MuJoCo) evaluate exactly this
law, at the exact time and state of every integrator stage. The predictor's model implements
the same law independently; the two are compared.

Joint force law
---------------
For the *actuated joints* j (every 1-DoF revolute or prismatic joint of the model; for a
floating base the 6 base DoFs are *not* actuated joints), with joint position q_j, velocity v_j
and time t::

    tau_j = tau_applied_j(t)                                    # open-loop torque
            - k_j (q_j - q_rest_j) - d_j v_j                    # spring and damper
            + tau_ff_j(t) + kp_j (q_des_j(t) - q_j)             # PD actuator
                          + kd_j (v_des_j(t) - v_j)

* All parameters are per actuated joint; absent terms are zero (k = d = kp = kd = 0,
  q_rest = 0, tau_applied = tau_ff = 0, q_des = v_des = 0).
* ``tau_j`` is the generalized force of joint j (N·m for revolute, N for prismatic); it enters
  the equations of motion as ``M(q) a + h(q, v) = tau``.
* Optionally ``tau_applied(t)`` may return a full ``nv`` vector in Pinocchio conventions; its
  first 6 entries are then the base wrench (linear force, torque) expressed in the *base frame*
  and are added to the base DoFs. Springs and actuators never act on the base.
* Continuous (unbounded, nq = 2) joints and other multi-DoF joints are not supported.

Parameters may be given as scalars (same for every joint), sequences in the order of the
actuated joint names, or dicts keyed by joint name (joints not named get the default).
Time-dependent inputs (``torque``, ``q_des``, ``v_des``, ``tau_ff``) are callables of ``t``
returning arrays in joint-name order, or constants.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

def per_joint(value, joint_names: Sequence[str], default: float = 0.0) -> np.ndarray:
    """Return a per-joint parameter as a float array in ``joint_names`` order.

    ``value`` may be ``None`` (all ``default``), a scalar, a sequence of ``len(joint_names)``
    entries, or a mapping from joint name to value (unnamed joints get ``default``; unknown
    names raise ``KeyError``).
    """
    n = len(joint_names)
    if value is None:
        return np.full(n, float(default))
    if isinstance(value, Mapping):
        unknown = set(value) - set(joint_names)
        if unknown:
            raise KeyError(f'unknown joint names: {sorted(unknown)}')
        return np.array([float(value.get(name, default)) for name in joint_names])
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f'expected {n} per-joint values, got shape {arr.shape}')
    return arr.copy()


def _as_signal(value, joint_names: Sequence[str]) -> Callable[[float], np.ndarray] | None:
    """Wrap a constant or a callable of t into a callable returning a joint-order array."""
    if value is None:
        return None
    if callable(value):
        return value
    const = per_joint(value, joint_names)
    return lambda t: const


@dataclass
class Sinusoid:
    """Smooth per-joint signal ``offset + sum_k amp[k] * sin(omega[k] * t + phase[k])``.

    Arrays ``amp``, ``omega`` and ``phase`` have shape ``(K, n)`` (or ``(n,)`` for K = 1);
    ``offset`` has shape ``(n,)``. Call it for the value, use :meth:`derivative` for the
    time derivative (also a :class:`Sinusoid`), e.g. ``q_des = s``, ``v_des = s.derivative()``.
    """

    offset: np.ndarray
    amp: np.ndarray
    omega: np.ndarray
    phase: np.ndarray

    def __post_init__(self):
        self.offset = np.atleast_1d(np.asarray(self.offset, dtype=float))
        self.amp = np.atleast_2d(np.asarray(self.amp, dtype=float))
        self.omega = np.broadcast_to(np.atleast_2d(np.asarray(self.omega, float)),
                                     self.amp.shape).copy()
        self.phase = np.broadcast_to(np.atleast_2d(np.asarray(self.phase, float)),
                                     self.amp.shape).copy()
        self.offset = np.broadcast_to(self.offset, self.amp.shape[1:]).copy()

    def __call__(self, t: float) -> np.ndarray:
        """Return the signal value at time t (shape ``(n,)``)."""
        return self.offset + np.sum(self.amp * np.sin(self.omega * t + self.phase), axis=0)

    def derivative(self) -> Sinusoid:
        """Return the time derivative as a new :class:`Sinusoid`."""
        return Sinusoid(np.zeros_like(self.offset), self.amp * self.omega, self.omega,
                        self.phase + 0.5 * np.pi)

    @classmethod
    def random(cls, n: int, amplitude: float = 1.0, n_terms: int = 3,
               omega_range: tuple[float, float] = (1.0, 10.0), seed: int = 0,
               offset=0.0) -> Sinusoid:
        """Return a reproducible random smooth signal for ``n`` joints.

        Each joint gets ``n_terms`` sines with amplitudes uniform in
        ``[0.5, 1] * amplitude / n_terms``, angular frequencies uniform in ``omega_range``
        (rad/s) and uniform phases, drawn from ``numpy.random.default_rng(seed)``.
        """
        rng = np.random.default_rng(seed)
        amp = rng.uniform(0.5, 1.0, (n_terms, n)) * amplitude / n_terms
        omega = rng.uniform(*omega_range, (n_terms, n))
        phase = rng.uniform(0.0, 2 * np.pi, (n_terms, n))
        return cls(np.broadcast_to(np.asarray(offset, float), (n,)), amp, omega, phase)


class JointForceLaw:
    """Evaluate the joint force law of this module for a list of actuated joints.

    Construct with ``JointForceLaw(joint_names, torque=None, springs=None, actuator=None)``:

    * ``torque``: callable ``t -> array`` (``n_joints`` entries, or ``nv`` entries for a full
      generalized force in Pinocchio conventions, see the module docstring), or a constant.
    * ``springs``: mapping with optional keys ``k``, ``d``, ``q_rest`` (per-joint values).
    * ``actuator``: mapping with optional keys ``kp``, ``kd`` (per-joint values) and
      ``q_des``, ``v_des``, ``tau_ff`` (callables of t or constants).
    """

    def __init__(self, joint_names: Sequence[str], torque=None,
                 springs: Mapping | None = None, actuator: Mapping | None = None):
        self.joint_names = list(joint_names)
        names = self.joint_names
        springs = dict(springs or {})
        actuator = dict(actuator or {})
        for key in set(springs) - {'k', 'd', 'q_rest'}:
            raise KeyError(f'unknown spring parameter {key!r}')
        for key in set(actuator) - {'kp', 'kd', 'q_des', 'v_des', 'tau_ff'}:
            raise KeyError(f'unknown actuator parameter {key!r}')
        self.k = per_joint(springs.get('k'), names)
        self.d = per_joint(springs.get('d'), names)
        self.q_rest = per_joint(springs.get('q_rest'), names)
        self.kp = per_joint(actuator.get('kp'), names)
        self.kd = per_joint(actuator.get('kd'), names)
        self.q_des = _as_signal(actuator.get('q_des'), names)
        self.v_des = _as_signal(actuator.get('v_des'), names)
        self.tau_ff = _as_signal(actuator.get('tau_ff'), names)
        if torque is not None and not callable(torque):
            const = np.asarray(torque, dtype=float)
            self.torque = lambda t: const
        else:
            self.torque = torque
        self.has_actuator = bool(actuator)

    @property
    def n(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    def applied(self, t: float) -> tuple[np.ndarray, np.ndarray | None]:
        """Return ``(tau_applied_joints, base_wrench_or_None)`` of the open-loop torque at t."""
        if self.torque is None:
            return np.zeros(self.n), None
        tau = np.asarray(self.torque(t), dtype=float)
        if tau.shape == (self.n,):
            return tau, None
        if tau.shape == (self.n + 6,):
            return tau[6:], tau[:6]
        raise ValueError(f'torque(t) must have {self.n} or {self.n + 6} entries, got {tau.shape}')

    def spring_torque(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Return ``-k (q - q_rest) - d v``."""
        return -self.k * (q - self.q_rest) - self.d * v

    def actuator_torque(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Return ``tau_ff(t) + kp (q_des(t) - q) + kd (v_des(t) - v)``."""
        out = np.zeros(self.n)
        if self.tau_ff is not None:
            out += self.tau_ff(t)
        qd = self.q_des(t) if self.q_des is not None else 0.0
        vd = self.v_des(t) if self.v_des is not None else 0.0
        out += self.kp * (qd - q) + self.kd * (vd - v)
        return out

    def joint_torque(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Return the total joint torque (applied + spring/damper + actuator), joints only."""
        tau, _ = self.applied(t)
        return tau + self.spring_torque(q, v) + self.actuator_torque(t, q, v)

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray):
        """Return ``(tau_joints, base_wrench_or_None)`` at time t and joint state (q, v)."""
        tau, wrench = self.applied(t)
        return tau + self.spring_torque(q, v) + self.actuator_torque(t, q, v), wrench
