# SPDX-License-Identifier: Apache-2.0
"""The ``dynamic_predictor_node``: the predictor beside a controller.

Every ``joint_states`` message triggers one prediction (event-driven; a 1 kHz rclpy timer does
not hold its rate on a loaded machine). Where it runs is ``prediction_thread``:

* ``receiver`` (default): a thread of its own waits on the joint_states and JointCommand
  readers (and, for a floating base, the odometry reader) directly, outside the executor, and
  predicts. Joint
  states that queued up while it predicted are taken at once: the newest is predicted, the
  older ones are dropped and counted (``dropped_joint_states``). The executor keeps
  trajectory commands, the service, parameters and diagnostics; no executor wake-up stands
  between a joint state
  and its prediction. The rest of the trajectory's horizon is computed by the same thread
  one step at a time (:class:`~dynamic_predictor.online.RestOfHorizon`), looking for new
  inputs between the steps: a joint state waits at most one step of another input's
  horizon, and the predicted state is published for every input even when the horizon takes
  longer than the input period. The trajectory in progress is finished; of the inputs that
  arrive meanwhile the newest is next, the others' trajectories are skipped and counted
  (``skipped_trajectories``). The feed-forward (commands only) is solved in a process of its
  own (:class:`~dynamic_predictor.online.FeedforwardProcess`, on a copy of the robot model:
  no GIL shared with the receiver), fed by a second thread with the newest commanded job
  (ones overwritten before they started: ``skipped_feedforwards``).
* ``inline``: the prediction runs in the executor's joint_states callback (queued states as
  above), the slower outputs after it in the same callback.
* ``worker``: the callback hands each message to a worker thread through a one-slot mailbox
  (the older one dropped and counted), which predicts and publishes all outputs.

The numerics live in :class:`dynamic_predictor.online.OnlinePredictor`; this node only
converts messages (:mod:`dynamic_predictor.ros.conversions`), publishes and reports.

Topics (names are parameters; ``~/`` is the node's private namespace):

* in: ``joint_states`` (sensor_msgs/JointState, sensor-data QoS), ``~/command``
  (trajectory_msgs/JointTrajectory: each point's positions, velocities, effort = q_des, v_des,
  tau_ff from ``stamp + time_from_start``, held to the next point; gains from parameters),
  ``~/joint_command`` (dynamic_predictor_interfaces/JointCommand), ``odom`` (nav_msgs/Odometry,
  floating base: pose of the base in the world frame, twist in the base frame -- REP 105).
* out: ``~/predicted_joint_states`` (JointState at ``t0 + output_step``),
  ``~/predicted_trajectory`` (JointTrajectory over the horizon; effort = torque the model
  applied; with ``publish.predicted_trajectory`` false the node predicts only the first
  output step, not the horizon), ``~/feedforward`` (std_msgs/Float64MultiArray, joint order
  of the model) when a command with a target is present, ``/diagnostics``.
* service: ``~/predict`` (dynamic_predictor_interfaces/srv/Predict).

Run: ``dynamic_predictor_node --ros-args --params-file config/dynamic_predictor.yaml``
(or ``python -m dynamic_predictor.ros.node``).
"""

import contextlib
import copy
import dataclasses
import math
import sys
import threading

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from dynamic_predictor_interfaces.msg import JointCommand
from dynamic_predictor_interfaces.srv import Predict
from nav_msgs.msg import Odometry
import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dynamic_predictor.inputs import CommandSchedule
from dynamic_predictor.model import RobotModel
from dynamic_predictor.online import (FeedforwardProcess, OnlineConfig, OnlinePredictor,
                                      TORQUE_SOURCES)
from dynamic_predictor.predictor import Predictor, PredictorConfig
from dynamic_predictor.ros.conversions import (
    base_state_from_arrays, InvalidInput, joint_command_to_arrays, joint_state_to_arrays,
    FastJointCommand, joint_trajectory_to_commands, JointStateDecoder, JointStateEncoder,
    JointStateMatcher,
    odometry_fields_from_cdr, odometry_to_base_state, seconds_to_stamp_fields,
    stamp_to_seconds)

PREDICTION_THREADS = ('receiver', 'inline', 'worker')
RECEIVE_TIMEOUT_NS = 100_000_000   # the receiver thread checks for shutdown every 0.1 s
# GIL switch interval of the node process (console script): a thread that wants the GIL waits
# at most about this long for one computing in Python (default 5 ms). The receiver thread
# re-takes the GIL after every call that releases it (the wait, the compiled step, publish);
# with a second Python thread computing beside it each such hand-over costs up to the
# interval (measured with the whole horizon in a second thread, solo12 at 1 kHz: 2e-4 s gave
# 1.9 ms at p50 from joint state to predicted state, 2e-5 s 0.8-1.8 ms). Now the threads
# beside the receiver only wait (the feed-forward's solve runs in a process of its own).
SWITCH_INTERVAL = 2e-5             # s
MIN_DIAGNOSTICS_PERIOD = 0.1   # s; /diagnostics at 1-10 Hz
MAX_DIAGNOSTICS_PERIOD = 1.0
# Reader history of joint_states (sensor-data QoS otherwise): the inline path takes every
# queued message at once and counts all but the newest as dropped, so the depth bounds what
# can be counted while a prediction (or the service) holds the executor, not the latency.
JOINT_STATE_DEPTH = 100
JOINT_STATE_QOS = QoSProfile(depth=JOINT_STATE_DEPTH, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)

# name: (default, description, read_only)
PARAMETERS = {
    'robot': ('ur5', 'bundled robot config name (config/robots/NAME.yaml), a robot YAML or a '
              'URDF path', True),
    'robot_description': ('', 'URDF XML of the robot; when set it is used instead of `robot`',
                          True),
    'floating_base': (False, 'add a free-flyer base to a URDF given by robot_description or '
                      'path', True),
    'method.p': (2, 'Hermite/Pade order p (>= 0)', False),
    'method.q': (3, 'free parameters q (>= 1; q = p+1 or p+2 is L-stable)', False),
    'method.integrals': (2, 'integrations g, 0 <= g <= p (0: multi-derivative, p: '
                         'multi-integral)', False),
    'method.step': (0.005, 'step size in seconds (> 0)', False),
    'method.recompute_rate': (1e-2, 'simplified Newton re-evaluates its matrix after a solve '
                              'slower than this rate (> 0; SciPy Radau: 1e-3, which '
                              're-factors nearly every commanded one-step prediction for no '
                              'fewer iterations)', False),
    'horizon': (0.05, 'prediction horizon in seconds (see horizon_steps)', False),
    'horizon_steps': (0, 'prediction horizon in steps of method.step; 0: use `horizon`',
                      False),
    'output_step': (0.005, 'seconds between predicted trajectory points (<= horizon)', False),
    'torque_source': ('auto', f'torque the model applies: one of {TORQUE_SOURCES}', False),
    'command_timeout': (0.1, 'seconds after which a command is no longer applied', False),
    'max_future': (1.0, 'joint states stamped more than this many seconds ahead are rejected',
                   False),
    'odom_timeout': (0.1, 'maximum age (s) of the base state for a floating-base robot', False),
    'springs.stiffness': ([-1.0], 'joint spring stiffness per joint (N m/rad; one value: all '
                          'joints; [-1.0]: the robot config)', True),
    'springs.damping': ([-1.0], 'joint damper per joint (N m s/rad; as springs.stiffness)',
                        True),
    'springs.rest_position': ([-1.0e9], 'spring rest position per joint (rad; [-1e9]: the '
                              'robot config)', True),
    'gains.kp': ([0.0], 'PD position gain per joint for ~/command (one value: all joints; '
                 '[] or [0.0]: the robot config)', False),
    'gains.kd': ([0.0], 'PD velocity gain per joint for ~/command (as gains.kp)', False),
    'publish.predicted_joint_states': (True, 'publish ~/predicted_joint_states', False),
    'publish.predicted_trajectory': (True, 'publish ~/predicted_trajectory (false: predict '
                                     'only output_step ahead, not the horizon)', False),
    'publish.feedforward': (True, 'compute and publish ~/feedforward for commands', False),
    'topics.joint_states': ('joint_states', 'joint state input topic', True),
    'topics.command': ('~/command', 'JointTrajectory command topic', True),
    'topics.joint_command': ('~/joint_command', 'JointCommand command topic', True),
    'topics.odom': ('odom', 'base odometry topic (floating base)', True),
    'qos.depth': (10, 'history depth of the output publishers', True),
    'qos.reliable_outputs': (True, 'reliable (true) or best-effort output publishers', True),
    'service.max_horizon': (2.0, 'longest horizon (s) ~/predict serves', False),
    'service.max_points': (2000, 'most trajectory points ~/predict returns', False),
    'executor': ('single', "executor of the node's callbacks: 'single' (SingleThreadedExecutor) "
                 "or 'events' (rclpy.experimental.EventsExecutor)", True),
    'prediction_thread': ('receiver', "where predictions run: 'receiver' (a thread of its own "
                          "reads joint_states, ~/joint_command and odometry outside the "
                          "executor and computes the horizon step by step between inputs; "
                          "the feed-forward in a process of its own; lowest latency), "
                          "'inline' (in the executor's joint_states callback) or 'worker' "
                          "(the callback hands each message to a worker thread)", True),
    'diagnostics_period': (1.0, f'seconds between /diagnostics messages '
                           f'[{MIN_DIAGNOSTICS_PERIOD}, {MAX_DIAGNOSTICS_PERIOD}]', False),
}


def load_robot(robot, robot_description, floating_base):
    """Build the RobotModel named by the node's parameters (URDF string wins over a name)."""
    if robot_description:
        return RobotModel.from_urdf(robot_description, floating_base=floating_base)
    if robot.endswith('.urdf'):
        return RobotModel.from_urdf(robot, floating_base=floating_base)
    return RobotModel.from_config(robot)


def pin_difference(model, q_a, q_b):
    """Tangent-space difference of two configurations (``pinocchio.difference``)."""
    import pinocchio as pin
    return pin.difference(model.pin_model, q_a, q_b)


def _positive(value):
    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0


def trajectory_msg(t0, times, names, q, v, a, tau, frame_id):
    """JointTrajectory of predicted points (rows of q, v, a, tau) at absolute ``times``."""
    traj = JointTrajectory()
    traj.header.stamp.sec, traj.header.stamp.nanosec = seconds_to_stamp_fields(t0)
    traj.header.frame_id = frame_id
    traj.joint_names = list(names)
    for k, t in enumerate(times):
        point = JointTrajectoryPoint()
        point.positions = q[k].tolist()
        point.velocities = v[k].tolist()
        point.accelerations = a[k].tolist()
        point.effort = tau[k].tolist()
        sec, nanosec = seconds_to_stamp_fields(float(t - t0))
        point.time_from_start = Duration(sec=sec, nanosec=nanosec)
        traj.points.append(point)
    return traj


class _Mailbox:
    """One-slot hand-over from the subscription to the worker; counts what it overwrites."""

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


class DynamicPredictorNode(Node):
    """Predicts joint states and feed-forward torques for every joint-state message."""

    _readers = ()     # the receiver thread's subscriptions (no executor serves them)

    def __init__(self, **kwargs):
        super().__init__('dynamic_predictor', **kwargs)
        for name, (default, description, read_only) in PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(
                description=description, read_only=read_only))
        values = {name: self.get_parameter(name).value for name in PARAMETERS}
        reason = self._check(values)
        if reason:
            raise ValueError(f'invalid parameters: {reason}')
        self.model = load_robot(values['robot'], values['robot_description'],
                                values['floating_base'])
        self._apply_springs(values)
        thread = values['prediction_thread']
        # the receiver mode's feed-forward runs in a process of its own (FeedforwardProcess,
        # started at the first command), on a copy of the model taken now: a prediction sets
        # its model's gains to its command's while it runs
        self._ff_process = (FeedforwardProcess(copy.deepcopy(self.model))
                            if thread == 'receiver' else None)
        self._lock = threading.Lock()
        self._values = values
        self.online = self._make_online(values)
        # the service predicts on a model of its own: a prediction sets the model's gains to
        # its command's (apply_gains), and a service call runs beside the prediction threads
        self._service_model = copy.deepcopy(self.model)
        self._service_predictor = Predictor(self._service_model, self.online.predictor.config)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        depth = values['qos.depth']
        out_qos = QoSProfile(
            depth=depth, history=HistoryPolicy.KEEP_LAST,
            reliability=ReliabilityPolicy.RELIABLE if values['qos.reliable_outputs']
            else ReliabilityPolicy.BEST_EFFORT)
        # No QoS event handlers on the outputs: a subscriber with incompatible QoS or type is
        # reported on its side too, and each handler is a waitable the single-threaded
        # executor polls on every wake-up (8 of them: ~15 us per wake-up here).
        events = PublisherEventCallbacks(use_default_callbacks=False)
        self._pub_state = self.create_publisher(JointState, '~/predicted_joint_states', out_qos,
                                                event_callbacks=events)
        self._pub_traj = self.create_publisher(JointTrajectory, '~/predicted_trajectory',
                                               out_qos, event_callbacks=events)
        self._pub_ff = self.create_publisher(Float64MultiArray, '~/feedforward', out_qos,
                                             event_callbacks=events)
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10,
                                               event_callbacks=events)
        self._match_joints = JointStateMatcher(self.model.joint_names)
        # joint states in and predicted states out as serialized bytes (raw subscription,
        # Publisher.publish(bytes)): decoding only the newest of the queued messages, and no
        # Python message built and converted to C for either
        self._decode_js = JointStateDecoder()
        self._decode_jcmd = JointStateDecoder(FastJointCommand)
        self._encode_state = JointStateEncoder(self.model.joint_names)
        self._dropped = 0                          # inline/receiver: queued states not predicted
        self._mailbox = self._worker = self._outputs_box = None
        self._rest_current = self._rest_next = None   # receiver: trajectory in progress, next
        self._skipped_trajectories = 0
        self._threads = []
        self._stop = threading.Event()
        if thread == 'worker':
            self._mailbox = _Mailbox()
            self._threads.append(threading.Thread(target=self._work, daemon=False,
                                                  name='dynamic_predictor_worker'))
        # best-effort volatile sensor inputs accept any publisher's QoS: no QoS event handlers
        # (waitables polled on every wake-up, see above); the trajectory command keeps them
        sensor_events = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._sub_js = self.create_subscription(JointState, values['topics.joint_states'],
                                                self._on_joint_state, JOINT_STATE_QOS,
                                                raw=True, event_callbacks=sensor_events)
        self._sub_cmd = self.create_subscription(JointTrajectory, values['topics.command'],
                                                 self._on_trajectory_command, 10)
        # JointCommand: no QoS event handlers either. Measured with a command per joint state
        # (solo12, 250 Hz): with them the executor thread woke at the input rate (11-14 % of a
        # core, GIL taken from the receiver: 1.1-1.3 ms at p50), without it stays idle (0.87).
        self._sub_jcmd = self.create_subscription(JointCommand, values['topics.joint_command'],
                                                  self._on_joint_command, 10, raw=True,
                                                  event_callbacks=sensor_events)
        self._sub_odom = None
        if self.model.floating_base:
            self._sub_odom = self.create_subscription(Odometry, values['topics.odom'],
                                                      self._on_odometry, qos_profile_sensor_data,
                                                      raw=True, event_callbacks=sensor_events)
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
        self._srv = self.create_service(Predict, '~/predict', self._on_predict)
        self._diag_timer = self.create_timer(values['diagnostics_period'],
                                             self._publish_diagnostics)
        if self._threads:
            # Not daemons (a daemon thread inside rcl_wait when the interpreter exits aborts
            # the process): they end on destroy_node() or when the context shuts down (the
            # SIGINT handler's shutdown, e.g. before the constructor returned to main()).
            self.context.on_shutdown(self._stop_threads)
        for t in self._threads:
            t.start()
        self.get_logger().info(
            f'robot {self.model.name!r}: nq={self.model.nq} nv={self.model.nv}, '
            f'{len(self.model.joint_names)} joints, floating_base={self.model.floating_base}; '
            f'method p={values["method.p"]} q={values["method.q"]} '
            f'g={values["method.integrals"]} h={values["method.step"]}; '
            f'predictions {thread}; '
            f'listening on {self._sub_js.topic_name}')

    @property
    def subscriptions(self):
        """The subscriptions an executor serves: all but the receiver thread's readers."""
        return (s for s in super().subscriptions if s not in self._readers)

    # ------------------------------------------------------------------ parameters
    @staticmethod
    def _check(v):
        """Return '' if the parameter set is valid, else the reason."""
        try:
            PredictorConfig(p=v['method.p'], q=v['method.q'], integrals=v['method.integrals'],
                            step=v['method.step'], recompute_rate=v['method.recompute_rate'])
            if v['horizon_steps'] < 0:
                raise ValueError('horizon_steps must be >= 0')
            OnlineConfig(horizon=DynamicPredictorNode._horizon(v), output_step=v['output_step'],
                         torque_source=v['torque_source'],
                         command_timeout=v['command_timeout'], max_future=v['max_future'],
                         odom_timeout=v['odom_timeout'])
        except (ValueError, TypeError) as exc:
            return str(exc)
        if not MIN_DIAGNOSTICS_PERIOD <= v['diagnostics_period'] <= MAX_DIAGNOSTICS_PERIOD:
            return (f'diagnostics_period {v["diagnostics_period"]} outside '
                    f'[{MIN_DIAGNOSTICS_PERIOD}, {MAX_DIAGNOSTICS_PERIOD}]')
        if v['executor'] not in ('single', 'events'):
            return "executor must be 'single' or 'events'"
        if v['prediction_thread'] not in PREDICTION_THREADS:
            return f"prediction_thread must be one of {PREDICTION_THREADS}"
        if not _positive(v['service.max_horizon']) or v['service.max_points'] < 1:
            return 'service limits must be positive'
        for key in ('gains.kp', 'gains.kd'):
            arr = np.asarray(v[key], dtype=float)
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                return f'{key} must be finite and non-negative'
        return ''

    def _apply_springs(self, values):
        """Override the robot config's joint springs/dampers with the parameters given."""
        joints = self.model.joints
        n = len(joints)
        arrays = {}
        for key, unset in (('springs.stiffness', -1.0), ('springs.damping', -1.0),
                           ('springs.rest_position', -1.0e9)):
            arr = np.asarray(values[key], dtype=float)
            if arr.size == 0 or (arr.size == 1 and arr[0] == unset):
                continue
            if arr.size not in (1, n) or not np.all(np.isfinite(arr)):
                raise ValueError(f'{key}: need 1 or {n} finite values, got {arr.size}')
            arrays[key] = np.broadcast_to(arr, (n,))
        iv = [j.idx_v for j in joints]
        k = arrays.get('springs.stiffness', self.model.stiffness[iv])
        d = arrays.get('springs.damping', self.model.damping[iv])
        r = arrays.get('springs.rest_position', self.model.rest_position[iv])
        for i, j in enumerate(joints):
            self.model.set_joint_spring(j.name, stiffness=float(k[i]), damping=float(d[i]),
                                        rest_position=float(r[i]))

    @staticmethod
    def _horizon(v):
        return v['horizon_steps'] * v['method.step'] if v['horizon_steps'] > 0 else v['horizon']

    def _gains(self, values):
        n = len(self.model.joint_names)
        out = []
        for key, config_value in (('gains.kp', self.model.kp), ('gains.kd', self.model.kd)):
            arr = np.asarray(values[key], dtype=float)
            cfg = config_value[[j.idx_v for j in self.model.joints]]
            if arr.size == 0 or (arr.size == 1 and arr[0] == 0.0):
                out.append(cfg.copy())
            elif arr.size in (1, n):
                out.append(np.broadcast_to(arr, (n,)).copy())
            else:
                raise ValueError(f'{key}: {arr.size} values for {n} joints')
        return out

    def _make_online(self, v):
        pcfg = PredictorConfig(p=v['method.p'], q=v['method.q'],
                               integrals=v['method.integrals'], step=v['method.step'],
                               recompute_rate=v['method.recompute_rate'])
        ocfg = OnlineConfig(horizon=self._horizon(v), output_step=v['output_step'],
                            torque_source=v['torque_source'],
                            command_timeout=v['command_timeout'], max_future=v['max_future'],
                            odom_timeout=v['odom_timeout'],
                            feedforward=v['publish.feedforward'],
                            trajectory=v['publish.predicted_trajectory'])
        self._kp, self._kd = self._gains(v)
        self._outputs = (v['publish.predicted_joint_states'], v['publish.predicted_trajectory'],
                         v['publish.feedforward'])
        online = OnlinePredictor(self.model, pcfg, ocfg)
        old = getattr(self, 'online', None)
        if old is not None:   # keep counters and the latest inputs across a reconfiguration
            online.counters = old.counters
            online._command, online._odom = old._command, old._odom
            online._schedule = old._schedule
            online._last_stamp = old._last_stamp
        return online

    def _on_set_parameters(self, params):
        values = dict(self._values)
        for p in params:
            values[p.name] = p.value
        reason = self._check(values)
        if not reason:
            try:
                self._gains(values)
            except ValueError as exc:
                reason = str(exc)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        with self._lock:
            self._values = values
            self.online = self._make_online(values)
            self._service_predictor = Predictor(self._service_model,
                                                self.online.predictor.config)
        if any(p.name == 'diagnostics_period' for p in params):
            self._diag_timer.timer_period_ns = int(values['diagnostics_period'] * 1e9)
            self._diag_timer.reset()
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ inputs
    def _log_error(self):
        self.get_logger().warn(self.online.last_error, throttle_duration_sec=1.0)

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
        def convert():
            offsets, arrays = joint_trajectory_to_commands(
                msg.joint_names, msg.points, self.model.joint_names, self._kp, self._kd)
            return arrays, offsets
        self._store_command(msg.header.stamp, convert)

    def _on_joint_command(self, data):
        # a raw subscription: decoded here (JointStateDecoder's layout), no rclpy message
        try:
            msg = self._decode_jcmd(data)
            if msg is None:              # an encoding the decoder does not read
                msg = deserialize_message(data, JointCommand)
        except Exception as exc:         # struct.error, ValueError, rclpy's RMWError
            with self._lock:
                self.online.invalid_command(f'JointCommand: cannot deserialize: {exc}')
            self._log_error()
            return
        self._store_command(msg.header.stamp, lambda: (joint_command_to_arrays(
            msg.name, msg.position, msg.velocity, msg.kp, msg.kd, msg.effort_ff,
            self.model.joint_names), None))

    def _store_command(self, stamp, convert):
        """Convert a command message (``convert()``) and hand it to the online predictor."""
        with self._lock:
            try:
                arrays, offsets = convert()
            except InvalidInput as exc:
                self.online.invalid_command(str(exc))
                self._log_error()
                return
            if not self.online.set_command(self._stamp(stamp), *arrays, offsets=offsets):
                self._log_error()

    def _on_odometry(self, data):
        # a raw subscription: the few fields needed are read from the serialized message
        # (building the nested rclpy message costs more than the rest of this callback)
        with self._lock:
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
                              (p.x, p.y, p.z, o.x, o.y, o.z, o.w),
                              (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z))
                sec, nanosec, pose, twist = fields
                raw_norm = math.sqrt(sum(x * x for x in pose[3:]))
                q_base, v_base = base_state_from_arrays(pose, twist)
            except InvalidInput as exc:
                self.online.invalid_odometry(str(exc))
                self._log_error()
                return
            if not self.online.set_odometry(sec + 1e-9 * nanosec, q_base, v_base,
                                            raw_quaternion_norm=raw_norm):
                self._log_error()

    def _stamp(self, stamp):
        """Message stamp in seconds; a zero stamp means 'now'."""
        t = stamp_to_seconds(stamp)
        return t if t > 0.0 else self.get_clock().now().nanoseconds * 1e-9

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
        counted. While a
        trajectory is being computed the thread does not wait: it looks for new inputs
        between the steps of the horizon (:meth:`_trajectory_slice`), so a joint state waits
        at most one step for its prediction.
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
        """Run the receiver mode's second thread: the feed-forward of the newest command.

        The solve itself runs in the feed-forward process; this thread waits for it with the
        GIL released, then records and publishes.
        """
        while True:
            item = self._outputs_box.get(self._alive)
            if item is None:
                return
            online, job = item
            try:
                outcome = self._ff_process.solve(online.predictor.config, online.config, job)
                self._publish_feedforward(online, job, outcome)
            except Exception as exc:    # never let the thread die: count and report
                with self._lock:
                    self.online._fail('failed_predictions', f'internal error: {exc!r}')
                self._log_error()

    def _predict_safely(self, msg):
        try:
            self._predict_and_publish(msg)
        except Exception as exc:   # never let a callback or the worker die: count and report
            with self._lock:
                self.online._fail('failed_predictions', f'internal error: {exc!r}')
            self._log_error()

    def _decode_joint_state(self, data):
        """Return the JointState of serialized ``data``; InvalidInput if unreadable."""
        try:
            msg = self._decode_js(data)
            if msg is None:              # an encoding the decoder does not read
                msg = deserialize_message(data, JointState)
        except InvalidInput:
            raise
        except Exception as exc:         # struct.error, ValueError, rclpy's RMWError
            raise InvalidInput(f'cannot deserialize: {exc}') from exc
        return msg

    def _predict_and_publish(self, data):
        # Only validation and bookkeeping hold the lock: the prediction itself runs outside
        # it, so command/odometry callbacks and the service are never blocked by a solve.
        with self._lock:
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
            now = self.get_clock().now().nanoseconds * 1e-9
            job = online.prepare(self._stamp(msg.header.stamp), qj, vj, eff, now=now)
            if job is None:
                self._log_error()
                return
            publish_state, publish_traj, publish_ff = self._outputs
        # the first output point first: with the trajectory on, the rest of the horizon is
        # solved after the predicted state is out (where it continues the same step grid)
        outcome = online.run_first(job)
        with self._lock:
            result = self.online.finish(job, outcome)
            if result is None:
                self._log_error()
                return
        frame_id = msg.header.frame_id
        if publish_state:
            sec, nanosec = seconds_to_stamp_fields(float(result.times[0]))
            self._pub_state.publish(self._encode_state(
                sec, nanosec, frame_id, result.joint_q[0], result.joint_v[0],
                result.joint_tau[0]))
        feedforward = (job.source == 'command' and publish_ff and online.config.feedforward)
        if self._outputs_box is None:        # inline and worker: the rest here, in order
            if not result.complete:
                result = self._finish_horizon(online, job, result)
            if publish_traj and result is not None:
                self._publish_trajectory(result, frame_id)
            if feedforward:
                self._publish_feedforward(online, job)
            return
        # receiver: the rest of the horizon between the next inputs (_trajectory_slice),
        # the feed-forward through the second thread to the feed-forward process
        if not result.complete:
            if self._rest_next is not None:
                self._skipped_trajectories += 1
            self._rest_next = (online, job, result, frame_id, publish_traj)
        elif publish_traj:
            self._publish_trajectory(result, frame_id)
        if feedforward:
            self._outputs_box.put((online, job))

    def _finish_horizon(self, online, job, first):
        """Return the complete result of an incomplete first one, recorded; None on failure."""
        rest = online.run_rest(job, first)
        with self._lock:
            result = self.online.finish_rest(first, rest)
        if result is None:        # counted; the feed-forward does not depend on it
            self._log_error()
        return result

    def _publish_trajectory(self, result, frame_id):
        self._pub_traj.publish(trajectory_msg(
            result.t0, result.times, self.model.joint_names, result.joint_q, result.joint_v,
            result.joint_a, result.joint_tau, frame_id))

    def _publish_feedforward(self, online, job, ff_outcome=None):
        """Solve (unless solved) and publish the feed-forward of a commanded job."""
        if ff_outcome is None:
            ff_outcome = online.feedforward(job)
        with self._lock:
            tau0 = self.online.finish_feedforward(ff_outcome)
            if tau0 is None:
                self._log_error()
                return
        ff = Float64MultiArray()
        n = len(self.model.joint_names)
        ff.layout.dim = [MultiArrayDimension(label='joints', size=n, stride=n)]
        ff.data = tau0.tolist()
        self._pub_ff.publish(ff)

    # ------------------------------------------------------------------ service
    def _on_predict(self, request, response):
        with self._lock:
            values = dict(self._values)
            predictor = self._service_predictor
            kp, kd = self._kp, self._kd
        try:
            response = self._serve(request, response, values, predictor, kp, kd)
        except InvalidInput as exc:
            response.success = False
            response.message = f'invalid request: {exc}'
        except ValueError as exc:
            response.success = False
            response.message = f'refused: {exc}'
        if not response.success:
            self.get_logger().warn(f'~/predict: {response.message}',
                                   throttle_duration_sec=1.0)
        return response

    def _serve(self, request, response, values, predictor, kp, kd):
        horizon = float(request.horizon)
        step = float(request.step) if request.step > 0 else values['output_step']
        if not _positive(horizon) or horizon > values['service.max_horizon']:
            raise ValueError(f'horizon {horizon} not in (0, {values["service.max_horizon"]}]')
        n_points = int(math.ceil(horizon / step - 1e-9))
        if n_points > values['service.max_points']:
            raise ValueError(f'{n_points} points requested, limit '
                             f'{values["service.max_points"]}')
        js = request.initial_state
        qj, vj, _ = joint_state_to_arrays(js.name, js.position, js.velocity, js.effort,
                                          self.model.joint_names)
        vj = np.zeros_like(qj) if vj is None else vj
        t0 = stamp_to_seconds(js.header.stamp)
        model = predictor.model   # the service's own (see __init__)
        online = OnlinePredictor(model, predictor.config, OnlineConfig(
            horizon=horizon, output_step=step))
        if model.floating_base:
            b = request.initial_base_state
            q_base, v_base = odometry_to_base_state(b.pose.pose.position, b.pose.pose.orientation,
                                                    b.twist.twist.linear, b.twist.twist.angular)
            online.set_odometry(t0, q_base, v_base)
        q, v, err = online.configuration(t0, qj, vj)
        if q is None:
            raise InvalidInput(err)
        command = None
        cmd = request.command
        if cmd.points:
            offsets, arrays = joint_trajectory_to_commands(cmd.joint_names, cmd.points,
                                                           self.model.joint_names, kp, kd)
            command = CommandSchedule(t0 + offsets, *arrays)
        # Prediction at the configured step and at half of it: the half-step one is returned,
        # their difference is the per-point error estimate (conservative for the result).
        half = Predictor(model, dataclasses.replace(
            predictor.config, step=None if predictor.config.step is None
            else 0.5 * predictor.config.step))
        trajs = [pr.predict(q, v, horizon, t0=t0, command=command) for pr in (predictor, half)]
        failed = [tr for tr in trajs if not tr.success]
        if failed:
            response.success = False
            response.message = f'prediction failed: {failed[0].message}'
            return response
        traj = trajs[1]
        times = t0 + step * np.arange(1, n_points + 1)
        times[-1] = min(times[-1], traj.t_end, trajs[0].t_end)
        q_out, v_out, a_out = traj.at(times, acceleration=True)
        q_coarse, v_coarse = trajs[0].at(times)
        if not (np.all(np.isfinite(q_out)) and np.all(np.isfinite(v_out))):
            response.success = False
            response.message = 'prediction produced non-finite values'
            return response
        tau = np.array([traj.applied_torque(t, a, b) for t, a, b in zip(times, q_out, v_out)])
        iv = online.iv
        response.trajectory = trajectory_msg(t0, times, self.model.joint_names,
                                             online.joint_positions(q_out), v_out[:, iv],
                                             a_out[:, iv], tau[:, iv], js.header.frame_id)
        if self.model.floating_base:
            for k, t in enumerate(times):
                odom = Odometry()
                odom.header.stamp.sec, odom.header.stamp.nanosec = seconds_to_stamp_fields(t)
                odom.header.frame_id = request.initial_base_state.header.frame_id
                odom.child_frame_id = request.initial_base_state.child_frame_id
                p, o = odom.pose.pose.position, odom.pose.pose.orientation
                p.x, p.y, p.z = (float(x) for x in q_out[k, :3])
                o.x, o.y, o.z, o.w = (float(x) for x in q_out[k, 3:7])
                lin, ang = odom.twist.twist.linear, odom.twist.twist.angular
                lin.x, lin.y, lin.z = (float(x) for x in v_out[k, :3])
                ang.x, ang.y, ang.z = (float(x) for x in v_out[k, 3:6])
                response.base_trajectory.append(odom)
        diff = np.array([np.abs(pin_difference(self.model, a, b)).max()
                         for a, b in zip(q_coarse, q_out)])
        response.error_estimate = [float(x) for x in np.maximum(
            diff, np.abs(v_coarse - v_out).max(axis=1))]
        response.success = True
        response.message = (f'{traj.info["steps"]} steps, {traj.info["newton_iterations"]} '
                            f'Newton iterations, {traj.info["solve_time"] * 1e3:.2f} ms')
        return response

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self):
        with self._lock:
            self.online.counters['dropped_joint_states'] = self._dropped_total()
            stats = self.online.statistics()
            if self._outputs_box is not None:
                stats['skipped_trajectories'] = self._skipped_trajectories
                stats['skipped_feedforwards'] = self._outputs_box.dropped
            last_error = self.online.last_error
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: prediction'
        status.hardware_id = self.model.name
        bad = sum(stats[k] for k in stats if k.startswith(('invalid', 'failed', 'stale',
                                                            'missing', 'non_finite', 'stamp_',
                                                            'dropped', 'feedforward_f')))
        status.level = DiagnosticStatus.WARN if bad else DiagnosticStatus.OK
        status.message = last_error or 'ok'
        status.values = [KeyValue(key=k, value=f'{v:.6g}' if isinstance(v, float) else str(v))
                         for k, v in stats.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        self._pub_diag.publish(msg)

    def _stop_threads(self):
        """Ask the node's threads to end (the receiver within RECEIVE_TIMEOUT_NS)."""
        self._stop.set()
        for box in (self._mailbox, self._outputs_box):
            if box is not None:
                box.close()

    def destroy_node(self):
        """Stop the node's threads (if any), then destroy the node."""
        self._stop_threads()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout=5.0)
        if self._ff_process is not None:
            self._ff_process.close()
        super().destroy_node()


def main(args=None):
    """Entry point of ``dynamic_predictor_node``; returns the exit status."""
    rclpy.init(args=args)
    node = None
    status = 0
    sys.setswitchinterval(SWITCH_INTERVAL)     # this process runs the node alone
    try:
        node = DynamicPredictorNode()
        if node.get_parameter('executor').value == 'events':
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor()
        else:
            executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        # spin_once with a timeout: EventsExecutor.spin() without one ignores SIGINT here
        # (ros2-wheels.md).
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as err:   # start-up errors: clear message, non-zero exit status
        print(f'dynamic_predictor_node: error: {err}', file=sys.stderr)
        status = 1
    finally:
        if node is not None:
            node.destroy_node()
        try:
            rclpy.try_shutdown()
        except _rclpy.RCLError:
            # SIGINT's handler shut the context down between try_shutdown's check and its
            # call ("rcl_shutdown already called"): shut down is what was asked
            pass
    return status


if __name__ == '__main__':
    sys.exit(main())
