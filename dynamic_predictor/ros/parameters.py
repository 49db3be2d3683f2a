# SPDX-License-Identifier: Apache-2.0
"""The node's parameters: one table, declared from it, checked, documented from it.

:data:`PARAMETERS` is the single declaration of every parameter of ``dynamic_predictor_node``
(name, default, description, range or allowed values, read-only), in the manner of
``generate_parameter_library``: :func:`declare` declares them on a node with descriptors
(ranges are enforced by ROS itself), :func:`check` validates a whole set (what a range cannot
say), :func:`markdown_table` renders the table of ``docs/node.md``
(``scripts/gen_node_docs.py``). The helpers below turn checked values into the model, the
predictor's configurations and the gains.
"""

from dataclasses import dataclass
import math

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

from dynamic_predictor.model import RobotModel
from dynamic_predictor.online import FEEDFORWARD_MODES, OnlineConfig, TORQUE_SOURCES
from dynamic_predictor.predictor import PredictorConfig
from dynamic_predictor.trajectory_command import MODES as TRAJECTORY_MODES

MODEL_SOURCES = ('robot', 'robot_description', 'topic')
EXECUTORS = ('single', 'events')
INF = math.inf


@dataclass(frozen=True)
class Spec:
    """One parameter: its name, default, description and what values it takes.

    ``bounds``: inclusive ``(low, high)`` of a number (a descriptor range: ROS refuses values
    outside it); ``choices``: the allowed strings (checked by :func:`check`); ``type``: the
    type of an empty-array default (rclpy cannot tell it from ``[]``), declared typed and set
    to ``[]`` unless overridden. ``read_only``: fixed after start-up.
    """

    name: str
    default: object
    description: str
    read_only: bool = False
    bounds: tuple | None = None
    choices: tuple | None = None
    type: Parameter.Type | None = None

    @property
    def type_name(self):
        """Return the ROS type of the parameter, as docs/node.md names it."""
        if self.type is not None:
            return {Parameter.Type.DOUBLE_ARRAY: 'double[]',
                    Parameter.Type.STRING_ARRAY: 'string[]'}[self.type]
        return {bool: 'bool', int: 'int', float: 'double', str: 'string'}[type(self.default)]

    def descriptor(self):
        """Return the ``ParameterDescriptor`` it is declared with."""
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.bounds is not None and isinstance(self.default, float):
            d.floating_point_range = [FloatingPointRange(
                from_value=float(self.bounds[0]), to_value=float(self.bounds[1]), step=0.0)]
        elif self.bounds is not None:
            d.integer_range = [IntegerRange(from_value=int(self.bounds[0]),
                                            to_value=int(self.bounds[1]), step=1)]
        if self.choices:
            d.additional_constraints = 'one of ' + ', '.join(self.choices)
        return d


PARAMETERS = (
    Spec('model_source', 'robot', 'where the robot model comes from: `robot`; the '
         '`robot_description` parameter; the robot_description topic (transient local, as '
         'robot_state_publisher publishes it)', True, choices=MODEL_SOURCES),
    Spec('robot', 'ur5', 'bundled robot config name (config/robots/NAME.yaml), a robot YAML or '
         'a URDF path (model_source robot)', True),
    Spec('robot_description', '', 'URDF XML of the robot (model_source robot_description)',
         True),
    Spec('floating_base', False, 'add a free-flyer base to a URDF (robot_description, the '
         'topic or a .urdf path); a robot config says it itself (true for a fixed-base config '
         'is refused)', True),
    Spec('method.p', 2, 'Hermite/Pade order p', bounds=(0, 12)),
    Spec('method.q', 3, 'free parameters q (q = p+1 or p+2 is L-stable)', bounds=(1, 12)),
    Spec('method.integrals', 2, 'integrations g, 0 <= g <= p (0: multi-derivative, p: '
         'multi-integral)', bounds=(0, 12)),
    Spec('method.step', 0.005, 'step size (s)', bounds=(1e-6, 1.0)),
    Spec('method.recompute_rate', 1e-2, 'simplified Newton re-evaluates its matrix after a '
         'solve slower than this rate (SciPy Radau: 1e-3, which re-factors nearly every '
         'commanded one-step prediction for no fewer iterations)', bounds=(1e-9, 1.0)),
    Spec('horizon', 0.05, 'prediction horizon (s; see horizon_steps)', bounds=(1e-6, 60.0)),
    Spec('horizon_steps', 0, 'prediction horizon in steps of method.step; 0: use `horizon`',
         bounds=(0, 1_000_000)),
    Spec('output_step', 0.005, 'seconds between predicted points (<= horizon, taken to the '
         'ns); ~/predicted_joint_states is the first', bounds=(1e-6, 1.0)),
    Spec('torque_source', 'auto', 'torque the model applies: the command in effect, the '
         "state's effort, zero; auto: command, else effort, else zero",
         choices=TORQUE_SOURCES),
    Spec('max_error', 1e-3, 'a prediction (predicted state, trajectory, ~/predict answer) '
         'whose estimated position error (max-norm over pinocchio.difference coordinates, rad '
         'or m) exceeds this at any of its points is not published, but counted '
         '(inaccurate_predictions) and logged', bounds=(1e-12, 1.0)),
    Spec('command_timeout', 0.1, 'a JointCommand older than this is stale (s)',
         bounds=(1e-6, 3600.0)),
    Spec('trajectory.mode', 'interpolate', "how ~/command is followed: interpolate "
         "(joint_trajectory_controller's splines from the state at receipt) or hold (each "
         'point held until the next)', choices=TRAJECTORY_MODES),
    Spec('trajectory.timeout', INF, 'a trajectory is stale this long after its last point '
         '(s; inf: its last point held until the next trajectory, as '
         'joint_trajectory_controller with cmd_timeout 0)', bounds=(0.0, INF)),
    Spec('trajectory.allow_partial_joints_goal', False, "joint_trajectory_controller's "
         'parameter: accept trajectories naming some joints (the others held where they are)'),
    Spec('trajectory.allow_nonzero_velocity_at_trajectory_end', False,
         "joint_trajectory_controller's parameter: accept a last point that moves"),
    Spec('command_tolerance', 0.001, 'a command stamped up to this after a joint state still '
         'applies to it (s)', bounds=(0.0, 1.0)),
    Spec('max_future', 1.0, 'joint states stamped more than this ahead of the node clock are '
         'rejected (s)', bounds=(1e-6, 3600.0)),
    Spec('max_stamp_jump', 0.5, 'a joint-state stamp further than this from the previous one '
         '(either way) is held until the next state confirms the jump (s)',
         bounds=(1e-6, 3600.0)),
    Spec('odom_timeout', 0.1, "largest distance of the base odometry stamp from the joint "
         "state's (s, floating base)", bounds=(1e-6, 60.0)),
    Spec('limits.position_margin', 0.2, 'joint positions beyond the URDF limits by more than '
         'this (rad or m) are implausible', bounds=(0.0, 1e3)),
    Spec('limits.velocity_scale', 2.0, 'joint velocities beyond this times the URDF velocity '
         'limit are implausible', bounds=(1e-3, 1e3)),
    Spec('limits.max_velocity', 100.0, 'velocity bound where the URDF has none, and of the '
         'base twist (rad/s or m/s)', bounds=(1e-3, 1e6)),
    Spec('springs.stiffness', [], 'joint spring stiffness (N m/rad): one value for all joints '
         'or one per joint; []: the robot config', True, type=Parameter.Type.DOUBLE_ARRAY),
    Spec('springs.damping', [], 'joint damper (N m s/rad; as springs.stiffness)', True,
         type=Parameter.Type.DOUBLE_ARRAY),
    Spec('springs.rest_position', [], 'spring rest position (rad; as springs.stiffness)', True,
         type=Parameter.Type.DOUBLE_ARRAY),
    Spec('gains.kp', [], 'PD position gain for ~/command: one value for all joints or one per '
         'joint; []: the robot config', type=Parameter.Type.DOUBLE_ARRAY),
    Spec('gains.kd', [], 'PD velocity gain for ~/command (as gains.kp)',
         type=Parameter.Type.DOUBLE_ARRAY),
    Spec('feedforward.mode', 'tau_ff', "what ~/feedforward carries: tau_ff (the torque on top "
         "of the command's PD term) or total (with the PD term at the measured state, for an "
         'effort controller)', choices=FEEDFORWARD_MODES),
    Spec('feedforward.joints', [], "joint order of ~/feedforward (a controller's `joints`, "
         "any subset of the model's); []: the model's order", True,
         type=Parameter.Type.STRING_ARRAY),
    Spec('publish.predicted_joint_states', True, 'publish ~/predicted_joint_states (and its '
         'error estimate on ~/prediction_error)'),
    Spec('publish.predicted_trajectory', True, 'publish ~/predicted_trajectory and its error '
         'estimate on ~/predicted_trajectory_error (false: predict only output_step ahead, '
         'not the horizon)'),
    Spec('publish.feedforward', True, 'compute and publish ~/feedforward for commands'),
    Spec('publish.predicted_odometry', True, 'publish ~/predicted_odometry (floating base)'),
    Spec('topics.joint_states', 'joint_states', 'joint state input topic', True),
    Spec('topics.command', '~/command', 'JointTrajectory command topic', True),
    Spec('topics.joint_command', '~/joint_command', 'JointCommand command topic', True),
    Spec('topics.odom', 'odom', 'base odometry topic (floating base)', True),
    Spec('topics.robot_description', '/robot_description', 'URDF topic (model_source topic)',
         True),
    Spec('qos.depth', 10, 'history depth of the output publishers', True, bounds=(1, 10000)),
    Spec('qos.reliable_outputs', True, 'reliable (true) or best-effort output publishers',
         True),
    Spec('service.max_horizon', 2.0, 'longest horizon (s) ~/predict serves',
         bounds=(1e-6, 600.0)),
    Spec('service.max_points', 2000, 'most trajectory points ~/predict returns',
         bounds=(1, 1_000_000)),
    Spec('executor', 'single', "executor of the node's own callbacks (trajectory commands, "
         'parameters, lifecycle, diagnostics) and of the ~/predict thread: single '
         '(SingleThreadedExecutor) or events (rclpy.experimental.EventsExecutor); the '
         'receiver thread always spins an events executor', True, choices=EXECUTORS),
    Spec('diagnostics_period', 1.0, 'seconds between /diagnostics messages',
         bounds=(0.1, 1.0)),
    Spec('diagnostics_window', 5.0, 'the diagnostics level reflects the inputs of this many '
         'last seconds', bounds=(0.1, 600.0)),
    Spec('diagnostics_warn_ratio', 0.05, 'WARN when more than this share of the joint states '
         'in the window were dropped, invalid, had a stale command or failed',
         bounds=(1e-6, 1.0)),
)
BY_NAME = {spec.name: spec for spec in PARAMETERS}


def declare(node):
    """Declare every parameter on ``node``; return their values (a dict by name)."""
    for spec in PARAMETERS:
        if spec.type is None:
            node.declare_parameter(spec.name, spec.default, spec.descriptor())
            continue
        # an empty array: declared by its type, writable until set, then read-only as said
        descriptor = spec.descriptor()
        descriptor.read_only = False
        node.declare_parameter(spec.name, spec.type, descriptor)
        try:
            node.get_parameter(spec.name)
        except ParameterUninitializedException:
            # not overridden, or overridden with [] (which rcl reads as no value)
            node.set_parameters([Parameter(spec.name, spec.type, [])])
        if spec.read_only:
            descriptor = spec.descriptor()
            descriptor.type = spec.type.value
            node.set_descriptor(spec.name, descriptor)
    values = {spec.name: node.get_parameter(spec.name).value for spec in PARAMETERS}
    return values


def horizon(v):
    """Return the prediction horizon (s) the values give."""
    return v['horizon_steps'] * v['method.step'] if v['horizon_steps'] > 0 else v['horizon']


def predictor_config(v):
    """Return the ``PredictorConfig`` of the ``method.*`` values."""
    return PredictorConfig(p=v['method.p'], q=v['method.q'], integrals=v['method.integrals'],
                           step=v['method.step'], recompute_rate=v['method.recompute_rate'])


def online_config(v):
    """Return the ``OnlineConfig`` of the values."""
    return OnlineConfig(
        horizon=horizon(v), output_step=v['output_step'], torque_source=v['torque_source'],
        command_timeout=v['command_timeout'], trajectory_timeout=v['trajectory.timeout'],
        command_tolerance=v['command_tolerance'], max_future=v['max_future'],
        max_stamp_jump=v['max_stamp_jump'], odom_timeout=v['odom_timeout'],
        feedforward=v['publish.feedforward'], feedforward_mode=v['feedforward.mode'],
        trajectory=v['publish.predicted_trajectory'],
        position_margin=v['limits.position_margin'],
        velocity_scale=v['limits.velocity_scale'], max_velocity=v['limits.max_velocity'],
        max_error=v['max_error'])


def check(v):
    """Return '' if the parameter set is valid, else the reason."""
    for spec in PARAMETERS:
        if spec.choices and v[spec.name] not in spec.choices:
            return f'{spec.name} must be one of {spec.choices}'
    try:
        predictor_config(v)
        online_config(v)
    except (ValueError, TypeError) as exc:
        return str(exc)
    for key in ('gains.kp', 'gains.kd', 'springs.stiffness', 'springs.damping'):
        arr = np.asarray(v[key], dtype=float)
        if not np.all(np.isfinite(arr)) or np.any(arr < 0):
            return f'{key} must be finite and non-negative'
    if not np.all(np.isfinite(np.asarray(v['springs.rest_position'], dtype=float))):
        return 'springs.rest_position must be finite'
    return ''


def load_robot(values, description=None):
    """Build the RobotModel the parameters name (``description``: URDF of the topic)."""
    source, floating = values['model_source'], values['floating_base']
    if source == 'robot_description':
        if not values['robot_description']:
            raise ValueError('model_source is robot_description but the robot_description '
                             'parameter is empty')
        return RobotModel.from_urdf(values['robot_description'], floating_base=floating)
    if source == 'topic':
        return RobotModel.from_urdf(description, floating_base=floating)
    if values['robot_description']:
        raise ValueError('the robot_description parameter is set but model_source is robot: '
                         'set model_source:=robot_description to use it')
    robot = values['robot']
    if robot.endswith('.urdf'):
        return RobotModel.from_urdf(robot, floating_base=floating)
    model = RobotModel.from_config(robot)
    if floating and not model.floating_base:
        raise ValueError(f'floating_base is true but the robot config {robot!r} is fixed-base '
                         '(its floating_base decides for a robot config; give a URDF to add a '
                         'free-flyer)')
    return model


def apply_springs(model, values):
    """Override the robot config's joint springs/dampers with the parameters given."""
    joints = model.joints
    n = len(joints)
    arrays = {}
    for key in ('springs.stiffness', 'springs.damping', 'springs.rest_position'):
        arr = np.asarray(values[key], dtype=float)
        if arr.size == 0:                       # []: the robot config's
            continue
        if arr.size not in (1, n):
            raise ValueError(f'{key}: need 1 or {n} values, got {arr.size}')
        arrays[key] = np.broadcast_to(arr, (n,))
    iv = [j.idx_v for j in joints]
    k = arrays.get('springs.stiffness', model.stiffness[iv])
    d = arrays.get('springs.damping', model.damping[iv])
    r = arrays.get('springs.rest_position', model.rest_position[iv])
    for i, j in enumerate(joints):
        model.set_joint_spring(j.name, stiffness=float(k[i]), damping=float(d[i]),
                               rest_position=float(r[i]))


def gains(model, values):
    """``(kp, kd)`` per joint (model joint order) for ~/command; ValueError on a bad length."""
    n = len(model.joint_names)
    out = []
    for key, config_value in (('gains.kp', model.kp), ('gains.kd', model.kd)):
        arr = np.asarray(values[key], dtype=float)
        if arr.size == 0:                       # []: the robot config's
            out.append(config_value[[j.idx_v for j in model.joints]].copy())
        elif arr.size in (1, n):
            out.append(np.broadcast_to(arr, (n,)).copy())
        else:
            raise ValueError(f'{key}: {arr.size} values for {n} joints')
    return out


def feedforward_joints(model, values):
    """``(index into model joint order, names)`` of ~/feedforward's joint order."""
    names = list(values['feedforward.joints']) or list(model.joint_names)
    index = {j: i for i, j in enumerate(model.joint_names)}
    unknown = [j for j in names if j not in index]
    if unknown or len(set(names)) != len(names):
        raise ValueError(f'feedforward.joints must be distinct joints of the model '
                         f'(unknown: {unknown})')
    return np.array([index[j] for j in names], dtype=int), names


def _format(value):
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float) and math.isinf(value):
        return '.inf'
    if isinstance(value, str):
        return f'`{value}`' if value else '`""`'
    if isinstance(value, list):
        return '`[]`'
    return f'{value:g}' if isinstance(value, float) else str(value)


def markdown_table():
    """Return the parameter table of docs/node.md (Markdown), from :data:`PARAMETERS`."""
    rows = ['| name | type | default | values | read-only | description |',
            '|---|---|---|---|---|---|']
    for spec in PARAMETERS:
        if spec.bounds is not None:
            values = f'[{_format(spec.bounds[0])}, {_format(spec.bounds[1])}]'
        elif spec.choices:
            values = ', '.join(f'`{c}`' for c in spec.choices)
        else:
            values = ''
        rows.append(f'| `{spec.name}` | {spec.type_name} | {_format(spec.default)} | {values} '
                    f'| {"yes" if spec.read_only else ""} | {spec.description} |')
    return '\n'.join(rows) + '\n'
