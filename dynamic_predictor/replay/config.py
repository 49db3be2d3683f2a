# SPDX-License-Identifier: Apache-2.0
"""Replay configuration (``config/replay*.yaml``) and the predictor it names.

Schema (all keys optional; defaults in :class:`ReplayConfig`)::

    robot: ur5                        # bundled robot config, a robot YAML or a URDF path
    floating_base: false              # only for a URDF path
    model:                            # optional additions to the robot config, same schema
      springs: {joint: {stiffness:, damping:, rest_position:}}   # as config/robots/*.yaml
      actuators: {default: {kp:, kd:}, joint: {kp:, kd:}}
      armature: {joint: value}
    method: {name: hop, p: 2, q: 3, integrals: 0, step: 0.001}
                                      # or {name: dop853 | radau, rtol:, atol:, max_step:}
    topics: {joint_states: /joint_states, command: /dynamic_predictor/command, odom: /odom}
    torque_source: command            # command | effort | zero
    horizon: 0.05                     # s, the long prediction
    checkpoints: [0.001, 0.005, 0.01, 0.02, 0.05]   # s, leads at which errors are binned
    every: 1                          # predict at every k-th sample
    time_source: header               # header (stamp; 0 -> log time) | log
    odom_max_gap: 0.02                # s, longest odometry gap interpolated over
    trace_samples: 2000               # one-step traces kept for the plots
    max_samples: null                 # stop after this many joint-state samples
    overlap: true                     # one-step batches computed in a worker thread while
                                      # the next samples are read (same results either way)
"""

from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

__all__ = ['ReplayConfig', 'load_config', 'make_predictor', 'PredictorUnavailable',
           'TORQUE_SOURCES']

TORQUE_SOURCES = ('command', 'effort', 'zero')
_SCIPY = {'dop853': 'DOP853', 'radau': 'Radau', 'rk45': 'RK45', 'bdf': 'BDF', 'lsoda': 'LSODA'}


class PredictorUnavailable(RuntimeError):
    """The configured predictor cannot be built here."""


def _default_topics():
    return {'joint_states': '/joint_states', 'command': '/dynamic_predictor/command',
            'odom': '/odom'}


@dataclass
class ReplayConfig:
    """Everything a replay needs besides the bag (see the module docstring)."""

    robot: str = 'ur5'
    floating_base: bool = False
    model: dict = field(default_factory=dict)
    method: dict = field(default_factory=lambda: {'name': 'hop', 'p': 2, 'q': 3,
                                                  'integrals': 0, 'step': 0.001})
    topics: dict = field(default_factory=_default_topics)
    torque_source: str = 'command'
    horizon: float = 0.05
    checkpoints: list = field(default_factory=lambda: [0.001, 0.005, 0.01, 0.02, 0.05])
    every: int = 1
    time_source: str = 'header'
    odom_max_gap: float = 0.02
    trace_samples: int = 2000
    max_samples: int | None = None
    overlap: bool = True

    def __post_init__(self):
        topics = _default_topics()
        topics.update(self.topics or {})
        self.topics = topics
        if self.torque_source not in TORQUE_SOURCES:
            raise ValueError(f'torque_source must be one of {TORQUE_SOURCES}, '
                             f'got {self.torque_source!r}')
        if self.time_source not in ('header', 'log'):
            raise ValueError("time_source must be 'header' or 'log'")
        self.horizon = float(self.horizon)
        if not self.horizon > 0:
            raise ValueError('horizon must be positive')
        self.every = int(self.every)
        if self.every < 1:
            raise ValueError('every must be >= 1')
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
        if 'topics' in changes:
            topics = dict(self.topics)
            topics.update(changes['topics'])
            changes['topics'] = topics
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
    """Build the :class:`~dynamic_predictor.model.RobotModel` named by ``config.robot``."""
    from dynamic_predictor.model import RobotModel

    robot = str(config.robot)
    if robot.endswith('.urdf'):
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
    :class:`~dynamic_predictor.baseline.ScipyPredictor`.

    Raises
    ------
    PredictorUnavailable
        For ``hop`` when the module ``dynamic_predictor.predictor`` itself is missing (any
        other import error of the predictor propagates unchanged: it names the real cause).
    ValueError
        For an unknown method name or parameter.
    """
    spec = dict(method)
    name = str(spec.pop('name')).lower()
    if name == 'hop':
        try:
            from dynamic_predictor.predictor import Predictor, PredictorConfig
        except ModuleNotFoundError as err:
            if err.name != 'dynamic_predictor.predictor':
                raise  # a dependency of the predictor is missing: its own error says which
            raise PredictorUnavailable(
                'dynamic_predictor.predictor is not installed (a partial install); use '
                'method {name: dop853} (config/replay_dop853.yaml)') from None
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
