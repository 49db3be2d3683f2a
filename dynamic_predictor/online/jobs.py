# SPDX-License-Identifier: Apache-2.0
"""What the online predictor passes around: jobs, stored commands, results."""

from dataclasses import dataclass, field

import numpy as np


@dataclass
class OnlineResult:
    """One prediction: output points and what produced them.

    ``stamp_ns``: the input's stamp; ``stamps_ns`` (m,) the output points' stamps
    (``stamp_ns + k output_step``, exact integers); ``times`` the same instants on the
    predictor's time axis (seconds relative to the job's reference, :class:`PredictionJob`).
    """

    stamp_ns: int
    stamps_ns: np.ndarray      # (m,) int64
    times: np.ndarray          # (m,) float, predictor time axis
    q: np.ndarray              # (m, nq) Pinocchio positions
    v: np.ndarray              # (m, nv)
    a: np.ndarray              # (m, nv) accelerations at the output points
    tau: np.ndarray            # (m, nv) joint torque the model applied
    joint_q: np.ndarray        # (m, n_joints) in model.joint_names order
    joint_v: np.ndarray
    joint_a: np.ndarray
    joint_tau: np.ndarray
    source: str                # torque source used
    feedforward: np.ndarray | None
    solve_time: float
    info: dict = field(default_factory=dict)
    complete: bool = True      # False: the first output point only, the horizon still to come
    error_q: np.ndarray | None = None   # (m,) estimated position error at the output points
    error_v: np.ndarray | None = None   # (m,) estimated velocity error
    error_vector: np.ndarray | None = None  # signed estimate at the last point (chains on)


@dataclass
class PredictionJob:
    """A validated state and the inputs to predict with (:meth:`OnlinePredictor.prepare`).

    ``stamp_ns``: the state's stamp; ``t0``: the same instant on the predictor's time axis,
    seconds after ``ref_ns`` (the stamp of the command in effect, else ``stamp_ns``: then 0).
    ``commanded``: a command is stored (applying or not: stale or stamped ahead); what the
    feed-forward output publishes for a state without one applying depends on it.
    """

    stamp_ns: int
    ref_ns: int
    t0: float
    q: np.ndarray              # Pinocchio configuration (nq)
    v: np.ndarray              # Pinocchio velocity (nv)
    q_joints: np.ndarray       # measured joint positions and rates (model joint order)
    v_joints: np.ndarray
    source: str                # torque source: 'command', 'effort' or 'zero'
    torque: object             # TorqueSchedule or None
    command: object            # CommandSchedule or None
    commanded: bool = False


@dataclass
class StoredCommand:
    """A validated command and when it is in effect.

    ``key_ns``: from when it applies (a JointCommand: its stamp; a trajectory: its receipt,
    as joint_trajectory_controller takes a trajectory over when it receives it); ``command``:
    a :class:`CommandSchedule` (JointCommand set points) or a
    :class:`~dynamic_predictor.inputs.CommandSpline` (a trajectory,
    :func:`dynamic_predictor.trajectory_command.trajectory_command`) on the time axis of
    seconds after ``ref_ns``, built once for every state it serves; ``end_ns``: its last set
    point, held after it; stale ``timeout_ns`` after that (None: never, held until replaced).
    """

    key_ns: int
    ref_ns: int
    end_ns: int
    timeout_ns: int | None
    command: object


@dataclass
class RequestResult:
    """A prediction over a horizon for one request (:meth:`OnlinePredictor.predict_request`)."""

    stamps_ns: np.ndarray      # (m,) int64 stamps of the points
    q: np.ndarray              # (m, nq) Pinocchio positions (the base first for a free flyer)
    v: np.ndarray              # (m, nv)
    joint_q: np.ndarray        # (m, n_joints)
    joint_v: np.ndarray
    joint_a: np.ndarray
    joint_tau: np.ndarray
    error_q: np.ndarray        # (m,) estimated position error per point (the engine's)
    error_v: np.ndarray        # (m,) estimated velocity error per point
    message: str
