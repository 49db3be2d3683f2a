# SPDX-License-Identifier: Apache-2.0
"""The ``dynamic_predictor_node``: the predictor beside a controller.

Every ``joint_states`` message triggers one prediction (event-driven; a 1 kHz rclpy timer does
not hold its rate on a loaded machine). Where it runs is ``prediction_thread``:

* ``receiver`` (default): a thread of its own waits on the joint_states and JointCommand
  readers (and, for a floating base, the odometry reader) directly, outside the executor, and
  predicts. Joint states that queued up while it predicted are taken at once: the newest is
  predicted, the older ones are dropped and counted (``dropped_joint_states``). The executor
  keeps trajectory commands, parameters, the lifecycle services and diagnostics; no executor
  wake-up stands between a joint state and its prediction. The rest of the trajectory's
  horizon is computed by the same thread one step at a time
  (:class:`~dynamic_predictor.online.RestOfHorizon`), looking for new inputs between the
  steps: a joint state waits at most one step of another input's horizon, and the predicted
  state is published for every input even when the horizon takes longer than the input
  period. The trajectory in progress is finished; of the inputs that arrive meanwhile the
  newest is next, the others' trajectories are skipped and counted
  (``skipped_trajectories``). The feed-forward (commands only) is solved in a process of its
  own (:class:`~dynamic_predictor.online.ModelProcess`, on a copy of the robot model: no GIL
  shared with the receiver), fed by a second thread with the newest commanded job (ones
  overwritten before they started: ``skipped_feedforwards``).
* ``inline``: the prediction runs in the executor's joint_states callback (queued states as
  above), the slower outputs after it in the same callback.
* ``worker``: the callback hands each message to a worker thread through a one-slot mailbox
  (the older one dropped and counted), which predicts and publishes all outputs.

In every mode the ``~/predict`` service is served by a thread of its own (outside the
executor), its predictions solved in a process of their own: a long request blocks neither
the commands nor the predictions.

Time is integer nanoseconds end to end: a predicted state is stamped exactly ``input stamp +
output_step``. Stamps follow one time line (:meth:`OnlinePredictor._check_stamp`): a jump is
taken when the next state confirms it (a bag loop, a simulation reset), an isolated one is an
outlier; a jump of the node's clock (``use_sim_time`` with a looping ``/clock``) starts a new
time line at once. Commands: the newest one stamped at or before the state (up to
``command_tolerance`` after it) applies while it is fresh.

The numerics live in :class:`dynamic_predictor.online.OnlinePredictor`; this node only
converts messages (:mod:`dynamic_predictor.msgs`), publishes and reports. The
managed variant :class:`ManagedDynamicPredictorNode` (``dynamic_predictor_managed_node``) is
the same node under the ROS 2 lifecycle: configure loads the model and creates the topics,
activate starts predicting, deactivate stops, cleanup releases everything.

Topics, parameters and semantics: README.md ("The ROS 2 node") and docs/node.md.

Run: ``dynamic_predictor_node --ros-args --params-file config/dynamic_predictor.yaml``
(or ``python -m dynamic_predictor.ros.node``).
"""

import contextlib
import copy
import math
import signal
import sys
import threading
import time

from builtin_interfaces.msg import Duration as DurationMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from dynamic_predictor_interfaces.msg import JointCommand, PredictionError
from dynamic_predictor_interfaces.srv import Predict
from nav_msgs.msg import Odometry
import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
import rclpy
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import (PublisherEventCallbacks, qos_policy_name_from_kind,
                                 QoSSubscriptionEventType, SubscriptionEventCallbacks)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dynamic_predictor.model import RobotModel
from dynamic_predictor.online import (DiagnosticsWindow, FEEDFORWARD_MODES, LEVEL_NAMES,
                                      ModelProcess, NS_PER_S, OnlineConfig, OnlinePredictor,
                                      StoredCommand, to_ns, TORQUE_SOURCES)
from dynamic_predictor.predictor import PredictorConfig
from dynamic_predictor.trajectory_command import (InvalidTrajectory, MODES as TRAJECTORY_MODES,
                                                  trajectory_command, TrajectoryPoint)
from dynamic_predictor.msgs.codecs import (
    FastJointCommand, JointStateDecoder, JointStateEncoder, odometry_fields_from_cdr,
    OdometryEncoder, PredictionErrorEncoder)
from dynamic_predictor.msgs.conversions import (
    InvalidInput, joint_command_to_arrays, joint_state_to_arrays, JointStateMatcher,
    ns_to_stamp_fields, stamp_to_ns)

PREDICTION_THREADS = ('receiver', 'inline', 'worker')
MODEL_SOURCES = ('robot', 'robot_description', 'topic')
RECEIVE_TIMEOUT_NS = 100_000_000   # the node's threads check for shutdown every 0.1 s
# GIL switch interval of the node process (console script): a thread that wants the GIL waits
# at most about this long for one computing in Python (default 5 ms). The receiver thread
# re-takes the GIL after every call that releases it (the wait, the compiled step, publish);
# with a second Python thread computing beside it each such hand-over costs up to the
# interval (measured with the whole horizon in a second thread, solo12 at 1 kHz: 2e-4 s gave
# 1.9 ms at p50 from joint state to predicted state, 2e-5 s 0.8-1.8 ms). Now the threads
# beside the receiver only wait (the feed-forward's and the service's solves run in
# processes of their own).
SWITCH_INTERVAL = 2e-5             # s
# Reader history of joint_states and JointCommand (best effort: accepts best-effort and
# reliable publishers): the receiver takes every queued message at once (commands all, in
# order; of the joint states the newest), so the depth bounds what can be counted while a
# prediction holds the thread, not the latency.
INPUT_DEPTH = 100
INPUT_QOS = QoSProfile(depth=INPUT_DEPTH, history=HistoryPolicy.KEEP_LAST,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
# ~/command as joint_trajectory_controller subscribes its trajectories (reliable, volatile)
TRAJECTORY_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
# /robot_description as robot_state_publisher publishes it (reliable, transient local)
DESCRIPTION_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
INF = float('inf')


def _floats(lo, hi):
    return FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)


def _ints(lo, hi):
    return IntegerRange(from_value=int(lo), to_value=int(hi), step=1)


# Empty-array defaults need their type (rclpy cannot tell it from []): declared typed and
# set to [] unless overridden. An empty list means what each description says.
EMPTY_DOUBLES = Parameter.Type.DOUBLE_ARRAY
EMPTY_STRINGS = Parameter.Type.STRING_ARRAY

# name: (default, description, read_only, range)
PARAMETERS = {
    'model_source': ('robot', f'where the robot model comes from: one of {MODEL_SOURCES} '
                     '(`robot`; the `robot_description` parameter; the robot_description '
                     'topic, transient local, as robot_state_publisher publishes it)', True,
                     None),
    'robot': ('ur5', 'bundled robot config name (config/robots/NAME.yaml), a robot YAML or a '
              'URDF path (model_source robot)', True, None),
    'robot_description': ('', 'URDF XML of the robot (model_source robot_description)', True,
                          None),
    'floating_base': (False, 'add a free-flyer base to a URDF (robot_description, the topic or '
                      'a .urdf path); a robot config says it itself (true for a fixed-base '
                      'config is refused)', True, None),
    'method.p': (2, 'Hermite/Pade order p', False, _ints(0, 12)),
    'method.q': (3, 'free parameters q (q = p+1 or p+2 is L-stable)', False, _ints(1, 12)),
    'method.integrals': (2, 'integrations g, 0 <= g <= p (0: multi-derivative, p: '
                         'multi-integral)', False, _ints(0, 12)),
    'method.step': (0.005, 'step size (s)', False, _floats(1e-6, 1.0)),
    'method.recompute_rate': (1e-2, 'simplified Newton re-evaluates its matrix after a solve '
                              'slower than this rate (SciPy Radau: 1e-3, which re-factors '
                              'nearly every commanded one-step prediction for no fewer '
                              'iterations)', False, _floats(1e-9, 1.0)),
    'horizon': (0.05, 'prediction horizon (s; see horizon_steps)', False, _floats(1e-6, 60.0)),
    'horizon_steps': (0, 'prediction horizon in steps of method.step; 0: use `horizon`', False,
                      _ints(0, 1_000_000)),
    'output_step': (0.005, 'seconds between predicted points (<= horizon, taken to the ns); '
                    '~/predicted_joint_states is the first', False, _floats(1e-6, 1.0)),
    'torque_source': ('auto', f'torque the model applies: one of {TORQUE_SOURCES}', False, None),
    'command_timeout': (0.1, 'a JointCommand older than this is stale (s)', False,
                        _floats(1e-6, 3600.0)),
    'trajectory.mode': ('interpolate', f'how ~/command is followed: one of {TRAJECTORY_MODES} '
                        "(interpolate: joint_trajectory_controller's splines from the state "
                        'at receipt; hold: each point held until the next)', False, None),
    'trajectory.timeout': (INF, 'a trajectory is stale this long after its last point (s; '
                           "inf: its last point held until the next trajectory, as "
                           "joint_trajectory_controller with cmd_timeout 0)", False,
                           _floats(0.0, INF)),
    'trajectory.allow_partial_joints_goal': (False, "joint_trajectory_controller's parameter: "
                                             'accept trajectories naming some joints (the '
                                             'others held where they are)', False, None),
    'trajectory.allow_nonzero_velocity_at_trajectory_end': (
        False, "joint_trajectory_controller's parameter: accept a last point that moves",
        False, None),
    'command_tolerance': (0.001, 'a command stamped up to this after a joint state still '
                          'applies to it (s)', False, _floats(0.0, 1.0)),
    'max_future': (1.0, 'joint states stamped more than this ahead of the node clock are '
                   'rejected (s)', False, _floats(1e-6, 3600.0)),
    'max_stamp_jump': (0.5, 'a joint-state stamp further than this from the previous one '
                       '(either way) is held until the next state confirms the jump (s)',
                       False, _floats(1e-6, 3600.0)),
    'odom_timeout': (0.1, 'largest distance of the base odometry stamp from the joint '
                     "state's (s, floating base)", False, _floats(1e-6, 60.0)),
    'limits.position_margin': (0.2, 'joint positions beyond the URDF limits by more than this '
                               '(rad or m) are implausible', False, _floats(0.0, 1e3)),
    'limits.velocity_scale': (2.0, 'joint velocities beyond this times the URDF velocity limit '
                              'are implausible', False, _floats(1e-3, 1e3)),
    'limits.max_velocity': (100.0, 'velocity bound where the URDF has none, and of the base '
                            'twist (rad/s or m/s)', False, _floats(1e-3, 1e6)),
    'springs.stiffness': (EMPTY_DOUBLES, 'joint spring stiffness (N m/rad): one value for all '
                          'joints or one per joint; []: the robot config', True, None),
    'springs.damping': (EMPTY_DOUBLES, 'joint damper (N m s/rad; as springs.stiffness)', True,
                        None),
    'springs.rest_position': (EMPTY_DOUBLES, 'spring rest position (rad; as springs.stiffness)',
                              True, None),
    'gains.kp': (EMPTY_DOUBLES, 'PD position gain for ~/command: one value for all joints or '
                 'one per joint; []: the robot config', False, None),
    'gains.kd': (EMPTY_DOUBLES, 'PD velocity gain for ~/command (as gains.kp)', False, None),
    'feedforward.mode': ('tau_ff', f'what ~/feedforward carries: one of {FEEDFORWARD_MODES} '
                         '(tau_ff: the torque on top of the command\'s PD term; total: with '
                         'the PD term at the measured state, for an effort controller)', False,
                         None),
    'feedforward.joints': (EMPTY_STRINGS, 'joint order of ~/feedforward (a controller\'s '
                           '`joints`, any subset of the model\'s); []: the model\'s order',
                           True, None),
    'max_error': (1e-3, 'a prediction (predicted state, trajectory, ~/predict answer) whose '
                  'estimated position error (max-norm over pinocchio.difference coordinates, '
                  'rad or m) exceeds this at any of its points is not published, but counted '
                  '(inaccurate_predictions) and logged', False, _floats(1e-12, 1.0)),
    'publish.predicted_joint_states': (True, 'publish ~/predicted_joint_states (and its error '
                                       'estimate on ~/prediction_error)', False, None),
    'publish.predicted_trajectory': (True, 'publish ~/predicted_trajectory and its error '
                                     'estimate on ~/predicted_trajectory_error (false: predict '
                                     'only output_step ahead, not the horizon)', False, None),
    'publish.feedforward': (True, 'compute and publish ~/feedforward for commands', False,
                            None),
    'publish.predicted_odometry': (True, 'publish ~/predicted_odometry (floating base)', False,
                                   None),
    'topics.joint_states': ('joint_states', 'joint state input topic', True, None),
    'topics.command': ('~/command', 'JointTrajectory command topic', True, None),
    'topics.joint_command': ('~/joint_command', 'JointCommand command topic', True, None),
    'topics.odom': ('odom', 'base odometry topic (floating base)', True, None),
    'topics.robot_description': ('/robot_description', 'URDF topic (model_source topic)',
                                 True, None),
    'qos.depth': (10, 'history depth of the output publishers', True, _ints(1, 10000)),
    'qos.reliable_outputs': (True, 'reliable (true) or best-effort output publishers', True,
                             None),
    'service.max_horizon': (2.0, 'longest horizon (s) ~/predict serves', False,
                            _floats(1e-6, 600.0)),
    'service.max_points': (2000, 'most trajectory points ~/predict returns', False,
                           _ints(1, 1_000_000)),
    'executor': ('single', "executor of the node's callbacks: 'single' (SingleThreadedExecutor) "
                 "or 'events' (rclpy.experimental.EventsExecutor)", True, None),
    'prediction_thread': ('receiver', "where predictions run: 'receiver' (a thread of its own "
                          "reads joint_states, ~/joint_command and odometry outside the "
                          "executor and computes the horizon step by step between inputs; "
                          "the feed-forward in a process of its own; lowest latency), "
                          "'inline' (in the executor's joint_states callback) or 'worker' "
                          "(the callback hands each message to a worker thread)", True, None),
    'diagnostics_period': (1.0, 'seconds between /diagnostics messages', False,
                           _floats(0.1, 1.0)),
    'diagnostics_window': (5.0, 'the diagnostics level reflects the inputs of this many last '
                           'seconds', False, _floats(0.1, 600.0)),
    'diagnostics_warn_ratio': (0.05, 'WARN when more than this share of the joint states in '
                               'the window were dropped, invalid, had a stale command or '
                               'failed', False, _floats(1e-6, 1.0)),
}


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


def trajectory_points(points):
    """Return a JointTrajectory's points as ``trajectory_command.TrajectoryPoint`` (ns)."""
    return [TrajectoryPoint(p.time_from_start.sec * NS_PER_S + p.time_from_start.nanosec,
                            p.positions, p.velocities, p.accelerations, p.effort)
            for p in points]


def trajectory_msg(stamp_ns, stamps_ns, names, q, v, a, tau, frame_id):
    """JointTrajectory of predicted points (rows of q, v, a, tau) at ``stamps_ns``."""
    traj = JointTrajectory()
    traj.header.stamp.sec, traj.header.stamp.nanosec = ns_to_stamp_fields(stamp_ns)
    traj.header.frame_id = frame_id
    traj.joint_names = list(names)
    for k, t in enumerate(stamps_ns):
        point = JointTrajectoryPoint()
        point.positions = q[k].tolist()
        point.velocities = v[k].tolist()
        point.accelerations = a[k].tolist()
        point.effort = tau[k].tolist()
        sec, nanosec = ns_to_stamp_fields(int(t) - stamp_ns)
        point.time_from_start = DurationMsg(sec=sec, nanosec=nanosec)
        traj.points.append(point)
    return traj


class _Mailbox:
    """One-slot hand-over between threads; counts what it overwrites."""

    def __init__(self):
        self._cond = threading.Condition()
        self._item = None
        self.dropped = 0
        self.closed = False

    def put(self, item):
        with self._cond:
            if self._item is not None:
                self.dropped += 1
            self._item = item
            self._cond.notify()

    def get(self, alive=lambda: True):
        """Return the item (waiting for one), or None once closed or ``alive()`` is False."""
        with self._cond:
            while self._item is None and not self.closed:
                if not alive():
                    return None
                self._cond.wait(timeout=RECEIVE_TIMEOUT_NS * 1e-9)
            item, self._item = self._item, None
            return item

    def close(self):
        with self._cond:
            self.closed = True
            self._cond.notify_all()


class _PredictorNodeCore:
    """What the plain and the managed node share (mixed into a ``Node`` class).

    ``_init_core`` declares and checks the parameters; ``_configure`` loads the model and
    creates the topics, the service, the threads and processes; ``_activate`` /
    ``_deactivate`` start and stop predicting (inputs arriving while inactive are discarded,
    the service refuses); ``_cleanup`` releases what ``_configure`` created.
    """

    _readers = ()            # the receiver thread's subscriptions (no executor serves them)
    _hidden_services = ()    # the service thread's service (no executor serves it)

    # ------------------------------------------------------------------ set-up
    def _init_core(self):
        for name, (default, description, read_only, rng) in PARAMETERS.items():
            typed_empty = isinstance(default, Parameter.Type)
            descriptor = ParameterDescriptor(description=description,
                                             read_only=read_only and not typed_empty)
            if isinstance(rng, FloatingPointRange):
                descriptor.floating_point_range = [rng]
            elif isinstance(rng, IntegerRange):
                descriptor.integer_range = [rng]
            self.declare_parameter(name, default, descriptor)
            if typed_empty:
                try:
                    self.get_parameter(name)
                except ParameterUninitializedException:
                    # not overridden, or overridden with [] (which rcl reads as no value):
                    # the typed empty array, then read-only as declared
                    self.set_parameters([Parameter(name, default, [])])
                self._descriptors[name].read_only = read_only
        values = {name: self.get_parameter(name).value for name in PARAMETERS}
        reason = self._check(values)
        if reason:
            raise ValueError(f'invalid parameters: {reason}')
        self._values = values
        self._lock = threading.Lock()
        self._configured = self._active = False
        self.model = self.online = None
        self._threads = []
        self._stop = threading.Event()
        self._description = None
        self._sub_description = None
        self._jump_handle = None
        self._make_jump_handler(values)
        self.context.on_shutdown(self._stop_threads)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if values['model_source'] == 'topic':
            self._sub_description = self.create_subscription(
                String, values['topics.robot_description'], self._on_robot_description,
                DESCRIPTION_QOS)

    def _make_jump_handler(self, values):
        """Reset the time line when the node's clock jumps (ROS time: /clock)."""
        threshold = JumpThreshold(
            min_forward=Duration(nanoseconds=to_ns(values['max_stamp_jump'])),
            min_backward=Duration(nanoseconds=-1), on_clock_change=True)
        self._jump_handle = self.get_clock().create_jump_callback(
            threshold, post_callback=self._on_clock_jump)

    def _on_clock_jump(self, jump):
        with self._lock:
            if self.online is None:
                return
            self.online.reset_time('clock_jumps')
        self.get_logger().info(
            f'clock jumped {jump.delta.nanoseconds / NS_PER_S:+.3f} s'
            + (' (time source changed)' if jump.clock_change else '')
            + ': a new time line starts, stored commands and odometry dropped')

    def _on_robot_description(self, msg):
        xml = msg.data
        if self._configured:
            if xml != self._description:
                self.get_logger().warn('robot_description changed: the model loaded at '
                                       'configuration is kept (reconfigure to load it)')
            return
        self._description = xml
        if isinstance(self, LifecycleNode):
            self.get_logger().info('robot_description received: configure to load it')
            return
        reason = self._configure()
        if reason:
            self._description = None
            self.get_logger().error(f'robot_description: {reason}; waiting for another')
            return
        self._activate()

    def _configure(self):
        """Load the model and create everything; '' or the reason it cannot."""
        values = self._values
        if values['model_source'] == 'topic' and self._description is None:
            return f'no robot_description received on {values["topics.robot_description"]} yet'
        try:
            self.model = load_robot(values, self._description)
            self._apply_springs(values)
            self._ff_index, self._ff_names = self._feedforward_joints(values)
            self._kp, self._kd = self._gains(values)
        except (ValueError, RuntimeError, OSError) as exc:
            self.model = None
            return str(exc)
        model = self.model
        thread = values['prediction_thread']
        self.online = self._make_online(values)
        # The feed-forward (receiver mode) and the service's solves run in processes of their
        # own, each on a copy of the model taken now (a prediction sets its model's gains to
        # its command's while it runs).
        self._ff_process = (ModelProcess(copy.deepcopy(model)) if thread == 'receiver'
                            else None)
        self._request_process = ModelProcess(copy.deepcopy(model), failure='failed_requests')
        self._requests = dict.fromkeys(('requests', 'invalid_requests', 'failed_requests'), 0)
        self._window = DiagnosticsWindow(values['diagnostics_window'],
                                         values['diagnostics_warn_ratio'])
        self._level = None
        self._create_publishers(values)
        self._match_joints = JointStateMatcher(model.joint_names)
        # joint states in and predicted states out as serialized bytes (raw subscription,
        # Publisher.publish(bytes)): decoding only the newest of the queued messages, and no
        # Python message built and converted to C for either
        self._decode_js = JointStateDecoder()
        self._decode_jcmd = JointStateDecoder(FastJointCommand)
        self._encode_state = JointStateEncoder(model.joint_names)
        self._encode_ff = JointStateEncoder(self._ff_names)
        self._encode_error = PredictionErrorEncoder()
        self._encode_odom = None
        self._odom_frames = ('', '')
        self._dropped = 0                          # inline/receiver: queued states not predicted
        self._mailbox = self._outputs_box = None
        self._rest_current = self._rest_next = None   # receiver: trajectory in progress, next
        self._skipped_trajectories = 0
        self._stop = threading.Event()
        self._threads = []
        if thread == 'worker':
            self._mailbox = _Mailbox()
            self._threads.append(threading.Thread(target=self._work, daemon=False,
                                                  name='dynamic_predictor_worker'))
        self._create_subscriptions(values)
        self._input_readers = ()
        if thread == 'receiver':
            # the receiver thread reads joint states, odometry and JointCommands itself:
            # hidden from executors (subscriptions); odometry and commands are taken before
            # each joint state. (A command handled by the executor beside the receiver costs
            # both threads GIL hand-overs; JointTrajectory commands stay with the executor.)
            self._input_readers = tuple(
                (sub, handler) for sub, handler in ((self._sub_odom, self._on_odometry),
                                                    (self._sub_jcmd, self._on_joint_command))
                if sub is not None)
            self._readers = tuple(sub for sub, _ in self._input_readers) + (self._sub_js,)
            self._outputs_box = _Mailbox()
            self._threads += [
                threading.Thread(target=self._receive, daemon=False,
                                 name='dynamic_predictor_receiver'),
                threading.Thread(target=self._outputs_worker, daemon=False,
                                 name='dynamic_predictor_outputs')]
        # ~/predict: a thread of its own takes the requests (hidden from executors)
        self._srv = self.create_service(Predict, '~/predict', self._on_predict)
        self._hidden_services = (self._srv,)
        self._threads.append(threading.Thread(target=self._serve_requests, daemon=False,
                                              name='dynamic_predictor_service'))
        # on the steady clock: diagnostics (STALE included) go on while a simulated /clock
        # stands still
        self._diag_timer = self.create_timer(values['diagnostics_period'],
                                             self._publish_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        # Not daemons (a daemon thread inside rcl_wait when the interpreter exits aborts the
        # process): they end on cleanup/destroy_node() or when the context shuts down.
        for t in self._threads:
            t.start()
        self._configured = True
        self.get_logger().info(
            f'robot {model.name!r}: nq={model.nq} nv={model.nv}, '
            f'{len(model.joint_names)} joints, floating_base={model.floating_base}; '
            f'method p={values["method.p"]} q={values["method.q"]} '
            f'g={values["method.integrals"]} h={values["method.step"]}; '
            f'predictions {thread}; listening on {self._sub_js.topic_name}')
        return ''

    def _create_publishers(self, values):
        out_qos = QoSProfile(
            depth=values['qos.depth'], history=HistoryPolicy.KEEP_LAST,
            reliability=ReliabilityPolicy.RELIABLE if values['qos.reliable_outputs']
            else ReliabilityPolicy.BEST_EFFORT)
        # No QoS event handlers on the outputs: a subscriber with incompatible QoS or type is
        # reported on its side too, and each handler is a waitable the single-threaded
        # executor polls on every wake-up (8 of them: ~15 us per wake-up here).
        events = PublisherEventCallbacks(use_default_callbacks=False)
        pubs = {
            '_pub_state': (JointState, '~/predicted_joint_states'),
            '_pub_state_error': (PredictionError, '~/prediction_error'),
            '_pub_traj': (JointTrajectory, '~/predicted_trajectory'),
            '_pub_traj_error': (PredictionError, '~/predicted_trajectory_error'),
            '_pub_ff': (Float64MultiArray, '~/feedforward'),
            '_pub_ff_stamped': (JointState, '~/feedforward_stamped'),
        }
        if self.model.floating_base:
            pubs['_pub_odom'] = (Odometry, '~/predicted_odometry')
        self._pub_odom = None
        for attr, (msg_type, topic) in pubs.items():
            setattr(self, attr, self.create_publisher(msg_type, topic, out_qos,
                                                      event_callbacks=events))
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10,
                                               event_callbacks=events)
        self._publishers_own = [getattr(self, a) for a in pubs] + [self._pub_diag]

    def _create_subscriptions(self, values):
        """Create the inputs, without QoS event handlers on the executor.

        Their incompatible-QoS events are polled by the diagnostics timer instead
        (:meth:`_poll_qos_events`).

        An event handler is a waitable the executor waits on: measured with a command per
        joint state (solo12, 250 Hz), handlers on the JointCommand reader woke the executor at
        the input rate (11-14 % of a core, the GIL taken from the receiver: 1.1-1.3 ms at p50
        instead of 0.87). Polled, an incompatible publisher is logged within one diagnostics
        period and costs nothing per message.
        """
        no_events = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._sub_js = self.create_subscription(JointState, values['topics.joint_states'],
                                                self._on_joint_state, INPUT_QOS, raw=True,
                                                event_callbacks=no_events)
        self._sub_cmd = self.create_subscription(JointTrajectory, values['topics.command'],
                                                 self._on_trajectory_command, TRAJECTORY_QOS,
                                                 event_callbacks=no_events)
        self._sub_jcmd = self.create_subscription(JointCommand, values['topics.joint_command'],
                                                  self._on_joint_command, INPUT_QOS, raw=True,
                                                  event_callbacks=no_events)
        self._sub_odom = None
        if self.model.floating_base:
            self._sub_odom = self.create_subscription(Odometry, values['topics.odom'],
                                                      self._on_odometry, qos_profile_sensor_data,
                                                      raw=True, event_callbacks=no_events)
        self._inputs = [s for s in (self._sub_js, self._sub_cmd, self._sub_jcmd, self._sub_odom,
                                    self._sub_description) if s is not None]
        self._qos_events = []
        for sub in self._inputs:
            with sub.handle:
                ev = _rclpy.EventHandle(
                    sub.handle,
                    QoSSubscriptionEventType.RCL_SUBSCRIPTION_REQUESTED_INCOMPATIBLE_QOS)
            self._qos_events.append((sub.topic_name, ev))
        self._incompatible_qos = 0

    def _poll_qos_events(self):
        """Log publishers whose QoS an input cannot match (every new one, once)."""
        for topic, ev in self._qos_events:
            with ev:
                status = ev.take_event()
            if status is not None and status.total_count_change > 0:
                self._incompatible_qos += status.total_count_change
                self.get_logger().warn(
                    f"{status.total_count_change} publisher(s) on '{topic}' offer QoS this "
                    f'input cannot match (last incompatible policy: '
                    f'{qos_policy_name_from_kind(status.last_policy_kind)}): no messages '
                    'from them are received')

    def _activate(self):
        self._active = True

    def _deactivate(self):
        self._active = False

    def _cleanup(self):
        """Release what :meth:`_configure` created (threads, processes, entities)."""
        if not self._configured:
            return
        self._active = False
        self._stop_threads()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout=5.0)
        self._threads = []
        for proc in (self._ff_process, self._request_process):
            if proc is not None:
                proc.close()
        for _, ev in self._qos_events:
            ev.destroy_when_not_in_use()
        self._qos_events = []
        for sub in (self._sub_js, self._sub_cmd, self._sub_jcmd, self._sub_odom):
            if sub is not None:
                self.destroy_subscription(sub)
        self._readers = self._hidden_services = ()
        for pub in self._publishers_own:
            self.destroy_publisher(pub)
        self.destroy_service(self._srv)
        self.destroy_timer(self._diag_timer)
        self._configured = False
        self.model = self.online = None

    @property
    def subscriptions(self):
        """The subscriptions an executor serves: all but the receiver thread's readers."""
        return (s for s in super().subscriptions if s not in self._readers)

    @property
    def services(self):
        """The services an executor serves: all but the service thread's own."""
        return (s for s in super().services if s not in self._hidden_services)

    # ------------------------------------------------------------------ parameters
    @staticmethod
    def _check(v):
        """Return '' if the parameter set is valid, else the reason."""
        try:
            PredictorConfig(p=v['method.p'], q=v['method.q'], integrals=v['method.integrals'],
                            step=v['method.step'], recompute_rate=v['method.recompute_rate'])
            _PredictorNodeCore._online_config(v)
        except (ValueError, TypeError) as exc:
            return str(exc)
        for key, allowed in (('model_source', MODEL_SOURCES), ('executor', ('single', 'events')),
                             ('prediction_thread', PREDICTION_THREADS),
                             ('trajectory.mode', TRAJECTORY_MODES)):
            if v[key] not in allowed:
                return f'{key} must be one of {allowed}'
        for key in ('gains.kp', 'gains.kd', 'springs.stiffness', 'springs.damping'):
            arr = np.asarray(v[key], dtype=float)
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                return f'{key} must be finite and non-negative'
        if not np.all(np.isfinite(np.asarray(v['springs.rest_position'], dtype=float))):
            return 'springs.rest_position must be finite'
        return ''

    @staticmethod
    def _horizon(v):
        return v['horizon_steps'] * v['method.step'] if v['horizon_steps'] > 0 else v['horizon']

    @staticmethod
    def _online_config(v):
        return OnlineConfig(
            horizon=_PredictorNodeCore._horizon(v), output_step=v['output_step'],
            torque_source=v['torque_source'], command_timeout=v['command_timeout'],
            trajectory_timeout=v['trajectory.timeout'],
            command_tolerance=v['command_tolerance'], max_future=v['max_future'],
            max_stamp_jump=v['max_stamp_jump'], odom_timeout=v['odom_timeout'],
            feedforward=v['publish.feedforward'], feedforward_mode=v['feedforward.mode'],
            trajectory=v['publish.predicted_trajectory'],
            position_margin=v['limits.position_margin'],
            velocity_scale=v['limits.velocity_scale'], max_velocity=v['limits.max_velocity'],
            max_error=v['max_error'])

    def _apply_springs(self, values):
        """Override the robot config's joint springs/dampers with the parameters given."""
        joints = self.model.joints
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
        k = arrays.get('springs.stiffness', self.model.stiffness[iv])
        d = arrays.get('springs.damping', self.model.damping[iv])
        r = arrays.get('springs.rest_position', self.model.rest_position[iv])
        for i, j in enumerate(joints):
            self.model.set_joint_spring(j.name, stiffness=float(k[i]), damping=float(d[i]),
                                        rest_position=float(r[i]))

    def _gains(self, values):
        n = len(self.model.joint_names)
        out = []
        for key, config_value in (('gains.kp', self.model.kp), ('gains.kd', self.model.kd)):
            arr = np.asarray(values[key], dtype=float)
            if arr.size == 0:                       # []: the robot config's
                out.append(config_value[[j.idx_v for j in self.model.joints]].copy())
            elif arr.size in (1, n):
                out.append(np.broadcast_to(arr, (n,)).copy())
            else:
                raise ValueError(f'{key}: {arr.size} values for {n} joints')
        return out

    def _feedforward_joints(self, values):
        """``(index into model joint order, names)`` of ~/feedforward's joint order."""
        names = list(values['feedforward.joints']) or list(self.model.joint_names)
        index = {j: i for i, j in enumerate(self.model.joint_names)}
        unknown = [j for j in names if j not in index]
        if unknown or len(set(names)) != len(names):
            raise ValueError(f'feedforward.joints must be distinct joints of the model '
                             f'(unknown: {unknown})')
        return np.array([index[j] for j in names], dtype=int), names

    def _make_online(self, v):
        pcfg = PredictorConfig(p=v['method.p'], q=v['method.q'],
                               integrals=v['method.integrals'], step=v['method.step'],
                               recompute_rate=v['method.recompute_rate'])
        self._outputs = (v['publish.predicted_joint_states'], v['publish.predicted_trajectory'],
                         v['publish.feedforward'], v['publish.predicted_odometry'])
        online = OnlinePredictor(self.model, pcfg, self._online_config(v))
        if self.online is not None:   # keep counters, the latest inputs and the time line
            online.adopt_inputs(self.online)
        return online

    def _on_set_parameters(self, params):
        values = dict(self._values)
        for p in params:
            values[p.name] = p.value
        reason = self._check(values)
        if not reason and self.model is not None:
            try:
                self._gains(values)
            except ValueError as exc:
                reason = str(exc)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        names = {p.name for p in params}
        with self._lock:
            self._values = values
            if self.model is not None:
                self._kp, self._kd = self._gains(values)
                self.online = self._make_online(values)
                if names & {'diagnostics_window', 'diagnostics_warn_ratio'}:   # else it goes on
                    self._window = DiagnosticsWindow(values['diagnostics_window'],
                                                     values['diagnostics_warn_ratio'])
        if 'diagnostics_period' in names and self._configured:
            self._diag_timer.timer_period_ns = int(values['diagnostics_period'] * 1e9)
            self._diag_timer.reset()
        if 'max_stamp_jump' in names:
            self._make_jump_handler(values)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ inputs
    def _log_error(self):
        self.get_logger().warn(self.online.last_error, throttle_duration_sec=1.0)

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def _on_joint_state(self, msg):
        if self._mailbox is not None:
            self._mailbox.put(msg)
            return
        # Inline: states that queued up while the executor was busy are taken now; only the
        # newest is predicted, the older ones (``msg`` among them) are dropped and counted.
        newest, taken = self._take_queued()
        if taken:
            self._dropped += taken
            msg = newest
        self._predict_safely(msg)

    def _take_queued(self):
        """Take every joint state waiting in the reader: ``(newest or None, how many)``."""
        sub = self._sub_js
        newest, taken = None, 0
        with sub.handle:
            while True:
                item = sub.handle.take_message(sub.msg_type, sub.raw)
                if item is None:
                    return newest, taken
                newest, taken = item[0], taken + 1

    def _on_trajectory_command(self, msg):
        """~/command: a JointTrajectory as joint_trajectory_controller executes it.

        Received now, on the joint states' time line: the stamp of the last joint state is the
        receipt, that state the one the spline starts from
        (:func:`~dynamic_predictor.trajectory_command.trajectory_command`).
        """
        with self._lock:
            if not self._active:
                return
            state = self.online.last_state
            values, kp, kd = self._values, self._kp, self._kd
            if state is None:
                self.online.invalid_command('JointTrajectory: no joint state received yet (a '
                                            'trajectory starts from the current state)')
                self._log_error()
                return
        receipt_ns, q_now, v_now = state
        try:
            tc = trajectory_command(
                msg.joint_names, trajectory_points(msg.points), stamp_to_ns(msg.header.stamp),
                receipt_ns, self.model.joint_names, q_now, v_now, kp, kd,
                mode=values['trajectory.mode'],
                allow_partial_joints_goal=values['trajectory.allow_partial_joints_goal'],
                allow_nonzero_velocity_at_trajectory_end=values[
                    'trajectory.allow_nonzero_velocity_at_trajectory_end'])
        except InvalidTrajectory as exc:
            with self._lock:
                self.online.invalid_command(str(exc))
                self._log_error()
            return
        with self._lock:
            if self._active:
                self.online.set_trajectory(tc)

    def _on_joint_command(self, data):
        # a raw subscription: decoded here (JointStateDecoder's layout), no rclpy message
        try:
            msg = self._decode_jcmd(data)
            if msg is None:              # an encoding the decoder does not read
                msg = deserialize_message(data, JointCommand)
        except Exception as exc:         # MalformedMessage (names the type), rclpy's RMWError
            text = (str(exc) if isinstance(exc, InvalidInput)
                    else f'JointCommand: cannot deserialize: {exc}')
            with self._lock:
                if self._active:
                    self.online.invalid_command(text)
                    self._log_error()
            return
        with self._lock:
            if not self._active:
                return
            try:
                arrays = joint_command_to_arrays(msg.name, msg.position, msg.velocity, msg.kp,
                                                 msg.kd, msg.effort_ff, self.model.joint_names)
            except InvalidInput as exc:
                self.online.invalid_command(str(exc))
                self._log_error()
                return
            if not self.online.set_command(stamp_to_ns(msg.header.stamp) or self._now_ns(),
                                           *arrays):
                self._log_error()

    def _on_odometry(self, data):
        # a raw subscription: the few fields needed are read from the serialized message
        # (building the nested rclpy message costs more than the rest of this callback)
        with self._lock:
            if not self._active:
                return
            try:
                fields = odometry_fields_from_cdr(data)
                if fields is None:       # an encoding the reader does not handle
                    try:
                        msg = deserialize_message(data, Odometry)
                    except Exception as exc:     # rclpy raises its RMWError
                        raise InvalidInput(f'Odometry: cannot deserialize: {exc}') from exc
                    p, o = msg.pose.pose.position, msg.pose.pose.orientation
                    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
                    fields = (msg.header.stamp.sec, msg.header.stamp.nanosec,
                              msg.header.frame_id, msg.child_frame_id,
                              (p.x, p.y, p.z, o.x, o.y, o.z, o.w),
                              (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z))
            except InvalidInput as exc:
                self.online.invalid_odometry(str(exc))
                self._log_error()
                return
            sec, nanosec, frame_id, child, pose, twist = fields
            stamp_ns = sec * NS_PER_S + nanosec or self._now_ns()     # 0: now
            if not self.online.set_odometry(stamp_ns, pose, twist):
                self._log_error()
            elif (frame_id, child) != self._odom_frames:
                self._odom_frames = (frame_id, child)
                self._encode_odom = None

    # ------------------------------------------------------------------ prediction
    def _dropped_total(self):
        return self._dropped + (self._mailbox.dropped if self._mailbox is not None else 0)

    def _alive(self):
        """Return True while the node's threads should run (not stopped, context up)."""
        return not self._stop.is_set() and self.context.ok()

    def _work(self):
        while True:
            msg = self._mailbox.get(self._alive)
            if msg is None:
                return
            self._predict_safely(msg)

    def _receive(self):
        """Run the receiver thread: wait on its readers (GIL released), take and predict.

        Odometry and JointCommands first, every message in order (each is validated and
        counted), then the joint states: the newest is predicted, the others are dropped and
        counted. While a trajectory is being computed the thread does not wait: it looks for
        new inputs between the steps of the horizon (:meth:`_trajectory_slice`), so a joint
        state waits at most one step for its prediction.
        """
        readers = self._readers
        with self.context.handle:
            wait_set = _rclpy.WaitSet(len(readers), 0, 0, 0, 0, 0, self.context.handle)
        while self._alive():
            try:
                busy = self._rest_current is not None or self._rest_next is not None
                if not busy:
                    with contextlib.ExitStack() as stack:
                        stack.enter_context(self.context.handle)
                        wait_set.clear_entities()
                        for sub in readers:
                            stack.enter_context(sub.handle)
                            wait_set.add_subscription(sub.handle)
                        wait_set.wait(RECEIVE_TIMEOUT_NS)
                    if self._stop.is_set():
                        return
                if not self._take_inputs() and busy:
                    self._trajectory_slice()
            except Exception as exc:    # a shut-down context ends the thread; else report
                if self._stop.is_set() or not self.context.ok():
                    return
                self._rest_current = None
                with self._lock:
                    self.online._fail('failed_predictions', f'receiver: {exc!r}')
                self._log_error()
                self._stop.wait(0.01)

    def _take_inputs(self):
        """Take the inputs waiting, joint states last; True if a joint state was taken.

        Odometry and JointCommands: every message in order (each validated and counted).
        """
        for sub, handler in self._input_readers:
            while True:
                with sub.handle:
                    item = sub.handle.take_message(sub.msg_type, sub.raw)
                if item is None:
                    break
                handler(item[0])
        msg, taken = self._take_queued()
        if msg is None:
            return False
        self._dropped += taken - 1
        self._predict_safely(msg)
        return True

    def _trajectory_slice(self):
        """One step of the trajectory in progress (receiver mode), or its start or its end."""
        if self._rest_current is None:
            item, self._rest_next = self._rest_next, None
            online, job, first = item[:3]
            self._rest_current = (item, online.rest_of_horizon(job, first))
            return
        item, rest = self._rest_current
        if not rest.done:
            rest.step()
            return
        self._rest_current = None
        online, job, first, frame_id, publish_traj = item
        with self._lock:
            result = self.online.finish_rest(first, rest.result())
        if result is None:
            self._log_error()
        elif publish_traj:
            self._publish_trajectory(result, frame_id)

    def _outputs_worker(self):
        """Run the receiver mode's second thread: the feed-forward of the newest input.

        The solve itself runs in the feed-forward process; this thread waits for it with the
        GIL released, then records and publishes.
        """
        while True:
            item = self._outputs_box.get(self._alive)
            if item is None:
                return
            online, job = item
            try:
                if job.source == 'command':
                    outcome = self._ff_process.solve('feedforward', online.predictor.config,
                                                     online.config, job)
                    self._publish_feedforward(online, job, outcome)
                else:
                    self._publish_stale_feedforward(job)
            except Exception as exc:    # never let the thread die: count and report
                if self._stop.is_set():
                    return
                with self._lock:
                    self.online._fail('feedforward_failures', f'internal error: {exc!r}')
                self._log_error()

    def _predict_safely(self, msg):
        try:
            self._predict_and_publish(msg)
        except Exception as exc:   # never let a callback or the worker die: count and report
            if self._stop.is_set():
                return
            with self._lock:
                self.online._fail('failed_predictions', f'internal error: {exc!r}')
            self._log_error()

    def _decode_joint_state(self, data):
        """Return the JointState of serialized ``data``; InvalidInput if unreadable."""
        try:
            msg = self._decode_js(data)
            if msg is None:              # an encoding the decoder does not read
                msg = deserialize_message(data, JointState)
        except InvalidInput:             # MalformedMessage: the text says what is wrong
            raise
        except Exception as exc:         # rclpy's RMWError
            raise InvalidInput(f'cannot deserialize: {exc}') from exc
        return msg

    def _predict_and_publish(self, data):
        # Only validation and bookkeeping hold the lock: the prediction itself runs outside
        # it, so command/odometry callbacks and the service are never blocked by a solve.
        with self._lock:
            if not self._active:
                return
            online = self.online
            online.counters['dropped_joint_states'] = self._dropped_total()
            try:
                msg = self._decode_joint_state(data)
                qj, vj, eff = self._match_joints(msg.name, msg.position, msg.velocity,
                                                 msg.effort)
            except InvalidInput as exc:
                online.invalid_joint_state(f'joint_states: {exc}')
                self._log_error()
                return
            now_ns = self._now_ns()
            stamp = msg.header.stamp
            stamp_ns = stamp.sec * NS_PER_S + stamp.nanosec or now_ns     # 0: now
            job = online.prepare(stamp_ns, qj, vj, eff, now_ns=now_ns)
            if job is None:
                self._log_error()
                return
            publish_state, publish_traj, publish_ff, publish_odom = self._outputs
        # the first output point first: with the trajectory on, the rest of the horizon is
        # solved after the predicted state is out (where it continues the same step grid)
        outcome = online.run_first(job)
        with self._lock:
            result = self.online.finish(job, outcome)
            if result is None:
                self._log_error()
                return
        frame_id = msg.header.frame_id
        sec, nanosec = divmod(int(result.stamps_ns[0]), NS_PER_S)
        if publish_state:
            self._pub_state.publish(self._encode_state(
                sec, nanosec, frame_id, result.joint_q[0], result.joint_v[0],
                result.joint_tau[0]))
        publish_odom = publish_odom and self._pub_odom is not None
        if publish_odom:
            self._publish_odometry(sec, nanosec, result.q[0], result.v[0])
        if publish_state or publish_odom:     # the estimate of the state (and base state)
            self._pub_state_error.publish(self._encode_error(
                sec, nanosec, frame_id, (0,), result.error_q[:1], result.error_v[:1]))
        # the feed-forward: solved for a command, zero for a stale one (no command: none)
        feedforward = (publish_ff and online.config.feedforward
                       and (job.source == 'command' or job.commanded))
        if self._outputs_box is None:        # inline and worker: the rest here, in order
            if not result.complete:
                result = self._finish_horizon(online, job, result)
            elif publish_traj:
                result = self._accept_trajectory(result)
            if publish_traj and result is not None:
                self._publish_trajectory(result, frame_id)
            if feedforward and job.source == 'command':
                self._publish_feedforward(online, job)
            elif feedforward:
                self._publish_stale_feedforward(job)
            return
        # receiver: the rest of the horizon between the next inputs (_trajectory_slice),
        # the feed-forward through the second thread to the feed-forward process
        if not result.complete:
            if self._rest_next is not None:
                self._skipped_trajectories += 1
            self._rest_next = (online, job, result, frame_id, publish_traj)
        elif publish_traj and self._accept_trajectory(result) is not None:
            self._publish_trajectory(result, frame_id)
        if feedforward:
            self._outputs_box.put((online, job))

    def _publish_odometry(self, sec, nanosec, q, v):
        """~/predicted_odometry: the predicted base pose (world frame) and twist (base frame)."""
        if self._encode_odom is None:
            self._encode_odom = OdometryEncoder(*self._odom_frames)
        self._pub_odom.publish(self._encode_odom(sec, nanosec, q[:7], v[:6]))

    def _finish_horizon(self, online, job, first):
        """Return the complete result of an incomplete first one, recorded; None on failure."""
        rest = online.run_rest(job, first)
        with self._lock:
            result = self.online.finish_rest(first, rest)
        if result is None:        # counted; the feed-forward does not depend on it
            self._log_error()
        return result

    def _accept_trajectory(self, result):
        """Return a complete result if every point is within max_error, else None (counted)."""
        with self._lock:
            accepted = self.online.accept_trajectory(result)
            if accepted is None:
                self._log_error()
        return accepted

    def _publish_trajectory(self, result, frame_id):
        """~/predicted_trajectory and its error estimate (~/predicted_trajectory_error)."""
        self._pub_traj.publish(trajectory_msg(
            result.stamp_ns, result.stamps_ns, self.model.joint_names, result.joint_q,
            result.joint_v, result.joint_a, result.joint_tau, frame_id))
        sec, nanosec = divmod(result.stamp_ns, NS_PER_S)
        self._pub_traj_error.publish(self._encode_error(
            sec, nanosec, frame_id, result.stamps_ns - result.stamp_ns, result.error_q,
            result.error_v))

    def _publish_feedforward(self, online, job, outcome=None):
        """Solve (unless solved) and publish the feed-forward of a commanded job."""
        if outcome is None:
            outcome = online.feedforward(job)
        with self._lock:
            tau = self.online.finish_feedforward(outcome)
            if tau is None:
                self._log_error()
                return
        self._send_feedforward(job, tau)

    def _publish_stale_feedforward(self, job):
        """Publish the feed-forward of a state whose command is stale: zero torque (counted)."""
        with self._lock:
            tau = self.online.stale_feedforward()
        self._send_feedforward(job, tau)

    def _send_feedforward(self, job, tau):
        """~/feedforward (Float64MultiArray, feedforward.joints order) and its stamped twin."""
        tau = np.asarray(tau, dtype=float)[self._ff_index]
        ff = Float64MultiArray()
        n = len(self._ff_names)
        ff.layout.dim = [MultiArrayDimension(label='joints', size=n, stride=n)]
        ff.data = tau.tolist()
        self._pub_ff.publish(ff)
        sec, nanosec = divmod(job.stamp_ns, NS_PER_S)
        self._pub_ff_stamped.publish(self._encode_ff(sec, nanosec, '', (), (), tau))

    # ------------------------------------------------------------------ service
    def _serve_requests(self):
        """Run the service thread: wait on ~/predict (GIL released), answer each request."""
        srv = self._srv
        with self.context.handle:
            wait_set = _rclpy.WaitSet(0, 0, 0, 0, 1, 0, self.context.handle)
        while self._alive():
            try:
                with self.context.handle, srv.handle:
                    wait_set.clear_entities()
                    wait_set.add_service(srv.handle)
                    wait_set.wait(RECEIVE_TIMEOUT_NS)
                if self._stop.is_set():
                    return
                while True:
                    with srv.handle:
                        item = srv.handle.service_take_request(srv.srv_type.Request)
                    request, header = item if item is not None else (None, None)
                    if request is None:
                        break
                    srv.send_response(self._on_predict(request, Predict.Response()), header)
            except Exception as exc:    # a shut-down context ends the thread; else report
                if self._stop.is_set() or not self.context.ok():
                    return
                self.get_logger().error(f'~/predict: {exc!r}', throttle_duration_sec=1.0)
                self._stop.wait(0.01)

    def _on_predict(self, request, response):
        with self._lock:
            active = self._active
            values = dict(self._values)
            online = self.online
            kp, kd = self._kp, self._kd
            self._requests['requests'] += 1
        if not active:
            response.success = False
            response.message = 'refused: the node is not active'
            return response
        try:
            response = self._serve(request, response, values, online, kp, kd)
            counter = None if response.success else 'failed_requests'
        except (InvalidInput, ValueError) as exc:
            response.success = False
            response.message = f'invalid request: {exc}'
            counter = 'invalid_requests'
        if counter:
            with self._lock:
                self._requests[counter] += 1
            self.get_logger().warn(f'~/predict: {response.message}', throttle_duration_sec=1.0)
        return response

    def _serve(self, request, response, values, online, kp, kd):
        horizon = float(request.horizon)
        step = float(request.step) if request.step > 0 else values['output_step']
        if not (math.isfinite(horizon) and 0 < horizon <= values['service.max_horizon']):
            raise ValueError(f'horizon {horizon} not in (0, {values["service.max_horizon"]}]')
        n_points = int(round(horizon / step))
        if n_points > values['service.max_points']:
            raise ValueError(f'{n_points} points requested, limit '
                             f'{values["service.max_points"]}')
        # a request's own configuration: its horizon and step, the node's limits
        import dataclasses
        config = dataclasses.replace(online.config, horizon=horizon, output_step=step)
        js = request.initial_state
        qj, vj, _ = joint_state_to_arrays(js.name, js.position, js.velocity, js.effort,
                                          self.model.joint_names)
        stamp_ns = stamp_to_ns(js.header.stamp) or self._now_ns()      # 0: now
        command = None
        cmd = request.command
        if cmd.points:     # as ~/command, received at the initial state
            tc = trajectory_command(
                cmd.joint_names, trajectory_points(cmd.points), stamp_to_ns(cmd.header.stamp),
                stamp_ns, self.model.joint_names, qj, np.zeros_like(qj) if vj is None else vj,
                kp, kd, mode=values['trajectory.mode'],
                allow_partial_joints_goal=values['trajectory.allow_partial_joints_goal'],
                allow_nonzero_velocity_at_trajectory_end=values[
                    'trajectory.allow_nonzero_velocity_at_trajectory_end'])
            command = StoredCommand(tc.receipt_ns, tc.start_ns, tc.end_ns, None, tc.command)
        pose = twist = None
        base = request.initial_base_state
        if self.model.floating_base and base.header.frame_id:
            p, o = base.pose.pose.position, base.pose.pose.orientation
            lin, ang = base.twist.twist.linear, base.twist.twist.angular
            pose = (p.x, p.y, p.z, o.x, o.y, o.z, o.w)
            twist = (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
        job, reason = online.request_job(stamp_ns, qj, vj, pose, twist, command)
        if job is None:
            if self.model.floating_base and pose is None:
                reason += (' (initial_base_state.header.frame_id is empty: a floating-base '
                           'request carries the base state in the odometry frame)')
            raise InvalidInput(reason)
        outcome = self._request_process.solve('predict_request', online.predictor.config,
                                              config, job)
        if isinstance(outcome, tuple):
            response.success = False
            response.message = outcome[1]
            return response
        response.trajectory = trajectory_msg(
            stamp_ns, outcome.stamps_ns, self.model.joint_names, outcome.joint_q,
            outcome.joint_v, outcome.joint_a, outcome.joint_tau, js.header.frame_id)
        if self.model.floating_base:
            for k, t in enumerate(outcome.stamps_ns):
                odom = Odometry()
                odom.header.stamp.sec, odom.header.stamp.nanosec = ns_to_stamp_fields(int(t))
                odom.header.frame_id = base.header.frame_id
                odom.child_frame_id = base.child_frame_id
                p, o = odom.pose.pose.position, odom.pose.pose.orientation
                p.x, p.y, p.z = (float(x) for x in outcome.q[k, :3])
                o.x, o.y, o.z, o.w = (float(x) for x in outcome.q[k, 3:7])
                lin, ang = odom.twist.twist.linear, odom.twist.twist.angular
                lin.x, lin.y, lin.z = (float(x) for x in outcome.v[k, :3])
                ang.x, ang.y, ang.z = (float(x) for x in outcome.v[k, 3:6])
                response.base_trajectory.append(odom)
        error = response.error_estimate
        error.header = response.trajectory.header
        error.time_from_start = [p.time_from_start for p in response.trajectory.points]
        error.position_error = outcome.error_q.tolist()
        error.velocity_error = outcome.error_v.tolist()
        response.success = True
        response.message = outcome.message
        return response

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self):
        if not self._active:
            return
        self._poll_qos_events()
        with self._lock:
            self.online.counters['dropped_joint_states'] = self._dropped_total()
            counters = dict(self.online.counters)
            stats = self.online.statistics()
            level, message, _ = self._window.update(time.monotonic(), counters)
        if self._outputs_box is not None:
            stats['skipped_trajectories'] = self._skipped_trajectories
            stats['skipped_feedforwards'] = self._outputs_box.dropped
        stats.update(self._requests)
        stats['incompatible_qos'] = self._incompatible_qos
        if level != self._level:        # a change of level is logged once
            if level == 0:
                self.get_logger().info(f'diagnostics OK: {message}')
            else:
                self.get_logger().warn(f'diagnostics {LEVEL_NAMES[level]}: {message}')
            self._level = level
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: prediction'
        status.hardware_id = self.model.name
        status.level = bytes([level])
        status.message = message
        status.values = [KeyValue(key=k, value=f'{v:.6g}' if isinstance(v, float) else str(v))
                         for k, v in stats.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        self._pub_diag.publish(msg)

    def _stop_threads(self):
        """Ask the node's threads to end (within RECEIVE_TIMEOUT_NS)."""
        self._stop.set()
        for box in (getattr(self, '_mailbox', None), getattr(self, '_outputs_box', None)):
            if box is not None:
                box.close()


class DynamicPredictorNode(_PredictorNodeCore, Node):
    """Predicts joint states and feed-forward torques for every joint-state message.

    Configured and active from construction (with ``model_source:=topic``: from the first
    robot_description received).
    """

    def __init__(self, **kwargs):
        Node.__init__(self, 'dynamic_predictor', **kwargs)
        self._init_core()
        if self._values['model_source'] != 'topic':
            reason = self._configure()
            if reason:
                raise ValueError(reason)
            self._activate()
        else:
            self.get_logger().info(f'waiting for the robot model on '
                                   f'{self._sub_description.topic_name}')

    def destroy_node(self):
        """Stop the node's threads and processes, then destroy the node."""
        self._stop_threads()
        self._cleanup()
        super().destroy_node()


class ManagedDynamicPredictorNode(_PredictorNodeCore, LifecycleNode):
    """The node under the ROS 2 lifecycle (``rclpy.lifecycle``).

    configure: load the model (``model_source``; with ``topic`` the robot_description received
    so far, else the transition fails and can be retried) and create the topics, the service,
    threads and processes; activate: predict; deactivate: stop predicting (inputs are
    discarded, the service refuses, no diagnostics); cleanup / shutdown: release everything.
    """

    def __init__(self, **kwargs):
        LifecycleNode.__init__(self, 'dynamic_predictor', **kwargs)
        self._init_core()

    def on_configure(self, state):
        """Load the model and create the topics (the ``configure`` transition)."""
        reason = self._configure()
        if reason:
            self.get_logger().error(f'configure: {reason}')
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Start predicting (``activate``)."""
        self._activate()
        return super().on_activate(state)

    def on_deactivate(self, state):
        """Stop predicting (``deactivate``)."""
        self._deactivate()
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        """Release what configure created (``cleanup``)."""
        self._cleanup()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        """Release everything (``shutdown``)."""
        self._cleanup()
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self):
        """Stop the node's threads and processes, then destroy the node."""
        self._stop_threads()
        self._cleanup()
        super().destroy_node()


def _run(node_class, args=None):
    """Run one node until SIGINT/SIGTERM; returns the exit status.

    rclpy's own signal handlers are off: a signal only asks the loop to stop, then the node's
    threads are joined and the node destroyed while the context is still valid (nothing
    publishes on a shut-down context) and the context is shut down last.
    """
    name = 'dynamic_predictor_node'
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:
        text = str(exc)
        print(f'{name}: error: cannot read the command line: '
              f'{text[:200]}{"..." if len(text) > 200 else ""}\n'
              f'{name}: a URDF cannot be given as -p robot_description:=...; put it in a '
              'parameters file, give a path with robot:=FILE.urdf, or publish it on '
              '/robot_description with model_source:=topic', file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    status = 0
    sys.setswitchinterval(SWITCH_INTERVAL)     # this process runs the node alone
    try:
        node = node_class()
        if node.get_parameter('executor').value == 'events':
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor()
        else:
            executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        # spin_once with a timeout: EventsExecutor.spin() without one ignores signals here
        # (ros2-wheels.md).
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    except Exception as err:   # start-up errors: clear message, non-zero exit status
        print(f'{name}: error: {err}', file=sys.stderr)
        status = 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return status


def main(args=None):
    """Entry point of ``dynamic_predictor_node``; returns the exit status."""
    return _run(DynamicPredictorNode, args)


def main_managed(args=None):
    """Entry point of ``dynamic_predictor_managed_node`` (the lifecycle variant)."""
    return _run(ManagedDynamicPredictorNode, args)


if __name__ == '__main__':
    sys.exit(main())
