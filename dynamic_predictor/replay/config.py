# SPDX-License-Identifier: Apache-2.0
"""Replay configuration (``config/replay*.yaml``) and the predictor it names.

Schema (all keys optional; defaults in :class:`ReplayConfig`)::

    robot: auto                       # auto: from the bag (/robot_description, else the
                                      # bundled config whose joints the bag names; see
                                      # replay/robot.py) | bundled name | robot YAML | URDF
    floating_base: auto               # auto | true | false (a URDF path, /robot_description)
    model:                            # optional additions to the robot config, same schema
      springs: {joint: {stiffness:, damping:, rest_position:}}   # as config/robots/*.yaml
      actuators: {default: {kp:, kd:}, joint: {kp:, kd:}}
      armature: {joint: value}
    method: {name: hop, p: 2, q: 3, integrals: 0, step: 0.001}
                                      # or {name: dop853 | radau, rtol:, atol:, max_step:}
    topics: {joint_states: /joint_states, command: /dynamic_predictor/command, odom: /odom,
             tf: /tf, robot_description: /robot_description}
    torque_source: command            # command | effort | zero
    command_joints: null              # joint order of std_msgs/Float64MultiArray commands
                                      # (ros2_control forward controllers); 'model': the
                                      # model's joint order
    controllers: null                 # ros2_control parameters YAML: the joints of the
                                      # controller of topics.command (/<controller>/commands)
    base_pose: auto                   # floating base pose: auto (odom topic if in the bag,
                                      # else /tf) | odom | tf
    tf_frames: {parent: odom, child: null}   # the /tf transform of the base (null: the
                                      # model's root link)
    hold: zero                        # recorded inputs between samples: zero (order) hold |
                                      # first_order (linear between consecutive samples; not
                                      # for JointTrajectory, which follows trajectory:)
    trajectory:                       # JointTrajectory commands, as joint_trajectory_controller
      mode: interpolate               # interpolate (its splines) | hold (each point held)
      allow_partial_joints_goal: false               # the controller's parameters
      allow_nonzero_velocity_at_trajectory_end: false
    reorder_window: 5                 # joint-state samples a message may be logged late and
                                      # still be put in stamp order
    horizon: 0.05                     # s, the long prediction
    checkpoints: [0.002, 0.005, 0.01, 0.02, 0.05]   # s, the centres of the lead bins
    every: 1                          # one-step prediction at every k-th sample
    horizon_every: 250                # horizon prediction at every m-th sample
    min_bin_samples: 20               # lead bins with fewer comparisons are flagged
    calibration_floor: {position: 1.0e-12, velocity: 1.0e-10}
                                      # actual errors (max-norm; rad or m, rad/s or m/s) at
                                      # or below these do not judge the error estimate: the
                                      # recording cannot resolve them (counted apart,
                                      # below_floor)
    time_source: header               # header (stamp; 0 -> log time) | log
    odom_max_gap: 0.02                # s, longest base-pose gap interpolated over
    trace_samples: 2000               # one-step traces kept for the plots
    max_samples: null                 # stop after this many joint-state samples
    overlap: true                     # one-step batches computed in a worker thread while
                                      # the next samples are read (same results either way)
"""

from dataclasses import asdict, dataclass, field, fields, replace
import math
from pathlib import Path

__all__ = ['ReplayConfig', 'load_config', 'make_predictor', 'TORQUE_SOURCES', 'HOLDS',
           'BASE_POSES']

TORQUE_SOURCES = ('command', 'effort', 'zero')
HOLDS = ('zero', 'first_order')
BASE_POSES = ('auto', 'odom', 'tf')
_SCIPY = {'dop853': 'DOP853', 'radau': 'Radau', 'rk45': 'RK45', 'bdf': 'BDF', 'lsoda': 'LSODA'}


_TRAJECTORY = {'mode': 'interpolate', 'allow_partial_joints_goal': False,
               'allow_nonzero_velocity_at_trajectory_end': False}
#: actual errors at or below these do not judge an error estimate. Position: where rounding
#: of a prediction and of its reference decide (the floor of the engine's calibration
#: against SciPy/MuJoCo references); velocity: 100x that -- the bundled bags' fastest modes
#: (~100-2000 rad/s) turn a position error into a velocity error that much larger, and
#: rounding of the stiff forces of their plants (springs, ground contact) reaches ~1e-12
#: rad/s over a 20 ms prediction (measured on the contact bags, where a SciPy DOP853
#: reference at rtol 1e-13, the recording and the predictor differ by that much).
_CALIBRATION_FLOOR = {'position': 1e-12, 'velocity': 1e-10}


def _default_topics():
    return {'joint_states': '/joint_states', 'command': '/dynamic_predictor/command',
            'odom': '/odom', 'tf': '/tf', 'robot_description': '/robot_description'}


def _bool_or_auto(value, name):
    if value == 'auto' or isinstance(value, bool):
        return value
    raise ValueError(f"{name} must be true, false or 'auto', got {value!r}")


@dataclass
class ReplayConfig:
    """Everything a replay needs besides the bag (see the module docstring)."""

    robot: str = 'auto'
    floating_base: bool | str = 'auto'
    model: dict = field(default_factory=dict)
    method: dict = field(default_factory=lambda: {'name': 'hop', 'p': 2, 'q': 3,
                                                  'integrals': 0, 'step': 0.001})
    topics: dict = field(default_factory=_default_topics)
    torque_source: str = 'command'
    command_joints: list | str | None = None
    controllers: str | None = None
    base_pose: str = 'auto'
    tf_frames: dict = field(default_factory=lambda: {'parent': 'odom', 'child': None})
    hold: str = 'zero'
    trajectory: dict = field(default_factory=lambda: dict(_TRAJECTORY))
    reorder_window: int = 5
    horizon: float = 0.05
    checkpoints: list = field(default_factory=lambda: [0.002, 0.005, 0.01, 0.02, 0.05])
    every: int = 1
    horizon_every: int = 250
    min_bin_samples: int = 20
    calibration_floor: dict = field(default_factory=lambda: dict(_CALIBRATION_FLOOR))
    time_source: str = 'header'
    odom_max_gap: float = 0.02
    trace_samples: int = 2000
    max_samples: int | None = None
    overlap: bool = True

    def __post_init__(self):
        topics = _default_topics()
        unknown = sorted(set(self.topics or {}) - set(topics))
        if unknown:
            raise ValueError(f'topics: unknown keys {unknown}; known: {sorted(topics)}')
        topics.update(self.topics or {})
        self.topics = topics
        if self.torque_source not in TORQUE_SOURCES:
            raise ValueError(f'torque_source must be one of {TORQUE_SOURCES}, '
                             f'got {self.torque_source!r}')
        if self.time_source not in ('header', 'log'):
            raise ValueError("time_source must be 'header' or 'log'")
        if self.hold not in HOLDS:
            raise ValueError(f'hold must be one of {HOLDS}, got {self.hold!r}')
        if self.base_pose not in BASE_POSES:
            raise ValueError(f'base_pose must be one of {BASE_POSES}, got {self.base_pose!r}')
        self.floating_base = _bool_or_auto(self.floating_base, 'floating_base')
        traj = dict(_TRAJECTORY)
        unknown = sorted(set(self.trajectory or {}) - set(traj))
        if unknown:
            raise ValueError(f'trajectory: unknown keys {unknown}; known: {sorted(traj)}')
        traj.update(self.trajectory or {})
        if traj['mode'] not in ('interpolate', 'hold'):
            raise ValueError(f"trajectory.mode must be 'interpolate' or 'hold', got "
                             f"{traj['mode']!r}")
        for key in ('allow_partial_joints_goal', 'allow_nonzero_velocity_at_trajectory_end'):
            if not isinstance(traj[key], bool):
                raise ValueError(f'trajectory.{key} must be true or false')
        self.trajectory = traj
        frames = {'parent': 'odom', 'child': None}
        unknown = sorted(set(self.tf_frames or {}) - set(frames))
        if unknown:
            raise ValueError(f'tf_frames: unknown keys {unknown}; known: parent, child')
        frames.update(self.tf_frames or {})
        self.tf_frames = frames
        floor = dict(_CALIBRATION_FLOOR)
        unknown = sorted(set(self.calibration_floor or {}) - set(floor))
        if unknown:
            raise ValueError(f'calibration_floor: unknown keys {unknown}; known: position, '
                             'velocity')
        floor.update(self.calibration_floor or {})
        for key, value in floor.items():
            try:
                floor[key] = float(value)
            except (TypeError, ValueError):
                raise ValueError(f'calibration_floor.{key} must be a number, got '
                                 f'{value!r}') from None
            if not (math.isfinite(floor[key]) and floor[key] >= 0.0):
                raise ValueError(f'calibration_floor.{key} must be finite and >= 0, got '
                                 f'{value!r}')
        self.calibration_floor = floor
        if self.command_joints is not None and self.command_joints != 'model':
            if isinstance(self.command_joints, str):  # (a comma-separated list)
                self.command_joints = [j.strip() for j in self.command_joints.split(',')
                                       if j.strip()]
            self.command_joints = [str(j) for j in self.command_joints]
        if self.controllers is not None:
            self.controllers = str(self.controllers)
        self.horizon = float(self.horizon)
        if not self.horizon > 0:
            raise ValueError('horizon must be positive')
        for name in ('every', 'horizon_every', 'min_bin_samples'):
            setattr(self, name, int(getattr(self, name)))
            if getattr(self, name) < 1:
                raise ValueError(f'{name} must be >= 1')
        self.reorder_window = int(self.reorder_window)
        if self.reorder_window < 0:
            raise ValueError('reorder_window must be >= 0')
        cps = sorted({float(c) for c in self.checkpoints if 0 < float(c) < self.horizon})
        self.checkpoints = cps + [self.horizon]
        if not isinstance(self.overlap, bool):
            raise ValueError(f'overlap must be true or false, got {self.overlap!r}')
        if not isinstance(self.method, dict) or 'name' not in self.method:
            raise ValueError("method must be a mapping with a 'name'")

    def to_dict(self):
        """Return a JSON-ready dict."""
        return asdict(self)

    def replace(self, **changes):
        """Return a copy with ``changes`` applied (None values are ignored)."""
        changes = {k: v for k, v in changes.items() if v is not None}
        for key in ('topics', 'tf_frames', 'trajectory', 'calibration_floor'):
            if key in changes:
                merged = dict(getattr(self, key))
                merged.update(changes[key])
                changes[key] = merged
        return replace(self, **changes)


def load_config(path=None, **overrides):
    """Load a replay YAML (``None``: the defaults) and apply ``overrides``.

    Unknown keys raise ``ValueError`` (a typo must not silently fall back to a default).
    """
    import yaml

    data = {}
    if path is not None:
        with open(Path(path)) as fh:
            data = yaml.safe_load(fh) or {}
        if not isinstance(data, dict):
            raise ValueError(f'{path}: a replay config must be a mapping')
    known = {f.name for f in fields(ReplayConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f'{path}: unknown replay config keys {unknown}; known: {sorted(known)}')
    return ReplayConfig(**data).replace(**overrides)


def load_robot(config):
    """Build the :class:`~dynamic_predictor.model.RobotModel` named by ``config.robot``.

    ``robot: auto`` needs the bag: :func:`dynamic_predictor.replay.robot.resolve_robot`.
    """
    from dynamic_predictor.model import RobotModel

    robot = str(config.robot)
    if robot == 'auto':
        raise ValueError('robot: auto is chosen from the bag (replay.robot.resolve_robot)')
    if robot.endswith('.urdf'):
        if config.floating_base == 'auto':
            raise ValueError(f'{robot}: say floating_base: true or false for a URDF path')
        model = RobotModel.from_urdf(robot, floating_base=config.floating_base)
    else:
        model = RobotModel.from_config(robot)
    extra = dict(config.model or {})
    unknown = sorted(set(extra) - {'springs', 'actuators', 'armature'})
    if unknown:
        raise ValueError(f'model: unknown keys {unknown}; known: actuators, armature, springs')
    model.apply_parameters(extra)
    return model


def make_predictor(model, method):
    """Return the predictor named by ``method`` (the ``method`` mapping of the config).

    ``{name: hop, p, q, integrals, step}`` -> ``dynamic_predictor.predictor.Predictor`` (imported
    lazily); ``{name: dop853 | radau | rk45 | bdf | lsoda, rtol, atol, max_step}`` ->
    :class:`~dynamic_predictor.baseline.ScipyPredictor`. A predictor that cannot be imported
    is an error (its ``ImportError`` propagates: it names the missing module).

    Raises
    ------
    ValueError
        For an unknown method name or parameter.
    """
    spec = dict(method)
    name = str(spec.pop('name')).lower()
    if name == 'hop':
        from dynamic_predictor.predictor import Predictor, PredictorConfig

        allowed = {'p', 'q', 'integrals', 'step'}
        bad = sorted(set(spec) - allowed)
        if bad:
            raise ValueError(f'unknown hop parameters {bad}; known: {sorted(allowed)}')
        return Predictor(model, PredictorConfig(**spec))
    if name in _SCIPY:
        from dynamic_predictor.baseline import ScipyPredictor

        allowed = {'rtol', 'atol', 'max_step'}
        bad = sorted(set(spec) - allowed)
        if bad:
            raise ValueError(f'unknown {name} parameters {bad}; known: {sorted(allowed)}')
        return ScipyPredictor(model, method=_SCIPY[name], **spec)
    raise ValueError(f'unknown method {name!r}; known: hop, {", ".join(_SCIPY)}')
