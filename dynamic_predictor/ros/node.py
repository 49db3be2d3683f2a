# SPDX-License-Identifier: Apache-2.0
"""The ``dynamic_predictor_node``: the predictor beside a controller.

Every ``joint_states`` message triggers one prediction, event-driven, in the node's receiver
thread (:mod:`~dynamic_predictor.ros.receiver`); ``~/predict`` is served by a thread of its own
(:mod:`~dynamic_predictor.ros.service`); the node's executor keeps the trajectory commands,
the robot description, parameters, the lifecycle services and ``/diagnostics``
(:mod:`~dynamic_predictor.ros.diagnostics`). Parameters: :mod:`~dynamic_predictor.ros.parameters`.
The numerics are :class:`dynamic_predictor.online.OnlinePredictor`; this module wires the
parts, follows parameter changes and the node's clock, and runs the node.

The managed variant :class:`ManagedDynamicPredictorNode` (``dynamic_predictor_managed_node``)
is the same node under the ROS 2 lifecycle: configure loads the model and creates the
topics, activate starts predicting, deactivate stops, cleanup releases everything.

Topics, parameters and semantics: docs/node.md.
Run: ``dynamic_predictor_node --ros-args --params-file config/dynamic_predictor.yaml``
(or ``python -m dynamic_predictor.ros.node``).
"""

from dataclasses import dataclass
import signal
import sys
import threading

import numpy as np
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from dynamic_predictor.online import ModelProcess, NS_PER_S, OnlinePredictor, to_ns
from dynamic_predictor.ros import parameters
from dynamic_predictor.ros.diagnostics import Diagnostics
from dynamic_predictor.ros.outputs import Outputs
from dynamic_predictor.ros.receiver import (CLOSE_TIMEOUT_S, LOG_THROTTLE_S, make_executor,
                                            PublishFlags, RECEIVE_TIMEOUT_S, Receiver)
from dynamic_predictor.ros.service import PredictService, trajectory_points
from dynamic_predictor.trajectory_command import InvalidTrajectory, trajectory_command
from dynamic_predictor.msgs.conversions import stamp_to_ns

# GIL switch interval of the node process (console script): a thread that wants the GIL waits
# at most about this long for one computing in Python (default 5 ms). The receiver thread
# re-takes the GIL after every call that releases it (the wait, the compiled step, publish);
# with another Python thread computing beside it, each hand-over costs up to the interval
# (measured with the whole horizon in a second thread, solo12 at 1 kHz: 2e-4 s gave 1.9 ms at
# p50 from joint state to predicted state, 2e-5 s 0.8-1.8 ms). The node's other threads
# mostly wait: the feed-forward's and the service's solves run in processes of their own.
SWITCH_INTERVAL = 2e-5             # s
# ~/command as joint_trajectory_controller subscribes its trajectories (reliable, volatile)
TRAJECTORY_DEPTH = 10
TRAJECTORY_QOS = QoSProfile(depth=TRAJECTORY_DEPTH, history=HistoryPolicy.KEEP_LAST,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
# /robot_description as robot_state_publisher publishes it (reliable, transient local)
DESCRIPTION_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
URDF_ON_COMMAND_LINE = 2           # exit status: rcl cannot parse the command line
START_UP_ERROR = 1                 # exit status: invalid parameters, no model, ...
CLI_ERROR_CHARS = 200              # of rcl's message about an unparsable command line


@dataclass(frozen=True)
class Snapshot:
    """What a service request is served with (taken under the node's lock)."""

    active: bool
    values: dict
    online: OnlinePredictor
    kp: np.ndarray
    kd: np.ndarray


class _PredictorNodeCore:
    """What the plain and the managed node share (mixed into a ``Node`` class).

    ``_init_core`` declares and checks the parameters; ``_configure`` loads the model and
    creates the topics, the receiver, the service and the diagnostics; ``_activate`` /
    ``_deactivate`` start and stop predicting (inputs arriving while inactive are discarded,
    the service refuses); ``_cleanup`` releases what ``_configure`` created. ``threads``
    False: the receiver and the service are created but their threads not started (tests
    drive :meth:`Receiver.work` themselves).

    Public to the parts: ``lock`` (held for bookkeeping, never for a solve), ``active``,
    ``model``, ``online``, ``outputs``, ``publish_flags``, ``now_ns()``, ``log_error()``,
    ``snapshot()``.
    """

    # ------------------------------------------------------------------ set-up
    def _init_core(self, threads=True):
        values = parameters.declare(self)
        reason = parameters.check(values)
        if reason:
            raise ValueError(f'invalid parameters: {reason}')
        self.values = values
        self.lock = threading.Lock()
        self._threads_enabled = threads
        self._configured = False
        self.active = False
        self.model = self.online = self.outputs = None
        self.receiver = self.service = self.diagnostics = None
        self._description = None
        self._sub_description = None
        self._jump_handle = None
        self._make_jump_handler(values)
        self.context.on_shutdown(self._request_stop)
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
        with self.lock:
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
        values = self.values
        if values['model_source'] == 'topic' and self._description is None:
            return f'no robot_description received on {values["topics.robot_description"]} yet'
        try:
            model = parameters.load_robot(values, self._description)
            parameters.apply_springs(model, values)
            ff_index, ff_names = parameters.feedforward_joints(model, values)
            self._kp, self._kd = parameters.gains(model, values)
        except (ValueError, RuntimeError, OSError) as exc:
            return str(exc)
        self.model = model
        self.online = self._make_online(values)
        self.outputs = Outputs(self, model, values, ff_index, ff_names)
        executor = values['executor']
        # The feed-forward and the service solve in processes of their own, each with the
        # model as configured here (springs applied), pickled to the process when it starts.
        self.receiver = Receiver(self, values, ModelProcess(model))
        self.service = PredictService(self, executor, model)
        no_events = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._sub_command = self.create_subscription(
            JointTrajectory, values['topics.command'], self._on_trajectory_command,
            TRAJECTORY_QOS, event_callbacks=no_events)
        qos_inputs = list(self.receiver.inputs) + [(self._sub_command.topic_name,
                                                    TRAJECTORY_QOS)]
        if self._sub_description is not None:
            qos_inputs.append((self._sub_description.topic_name, DESCRIPTION_QOS))
        self.diagnostics = Diagnostics(
            self, self.outputs.diagnostics, values, qos_inputs,
            counters=(self._receiver_counters, lambda: dict(self.service.counters)))
        # on the steady clock: diagnostics (STALE included) go on while a simulated /clock
        # stands still
        self._diag_timer = self.create_timer(values['diagnostics_period'],
                                             self._publish_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        if self._threads_enabled:
            self.receiver.start()
            self.service.start()
        self._configured = True
        self.get_logger().info(
            f'robot {model.name!r}: nq={model.nq} nv={model.nv}, '
            f'{len(model.joint_names)} joints, floating_base={model.floating_base}; '
            f'method p={values["method.p"]} q={values["method.q"]} '
            f'g={values["method.integrals"]} h={values["method.step"]}; '
            f'listening on {self.receiver.inputs[0][0]}')
        return ''

    def _receiver_counters(self):
        counters = self.receiver.counters()
        counters['dropped_joint_states'] = self.receiver.dropped
        return counters

    def _activate(self):
        self.active = True

    def _deactivate(self):
        self.active = False

    def _request_stop(self):
        """Ask the node's threads to end (the context shuts down, or the node goes)."""
        for part in (self.receiver, self.service):
            if part is not None:
                part.request_stop()

    def _cleanup(self):
        """Release what :meth:`_configure` created (threads, processes, entities)."""
        if not self._configured:
            return
        self.active = False
        self._request_stop()
        self.receiver.close(CLOSE_TIMEOUT_S)
        self.service.close(CLOSE_TIMEOUT_S)
        self.destroy_subscription(self._sub_command)
        for pub in self.outputs.all():
            self.destroy_publisher(pub)
        self.destroy_timer(self._diag_timer)
        self._configured = False
        self.model = self.online = self.outputs = None
        self.receiver = self.service = self.diagnostics = None

    # ------------------------------------------------------------------ for the parts
    @property
    def publish_flags(self):
        """The outputs a prediction publishes (``publish.*``)."""
        return self._publish_flags

    def now_ns(self):
        """Return the node clock's now (integer ns): the stamp of inputs stamped 0."""
        return self.get_clock().now().nanoseconds

    def log_error(self):
        """Log the online predictor's last error (throttled)."""
        self.get_logger().warn(self.online.last_error, throttle_duration_sec=LOG_THROTTLE_S)

    def snapshot(self):
        """Return what a request is served with; call with ``lock`` held."""
        return Snapshot(self.active, dict(self.values), self.online, self._kp, self._kd)

    # ------------------------------------------------------------------ parameters
    def _make_online(self, v):
        self._publish_flags = PublishFlags(
            v['publish.predicted_joint_states'], v['publish.predicted_trajectory'],
            v['publish.feedforward'], v['publish.predicted_odometry'])
        online = OnlinePredictor(self.model, parameters.predictor_config(v),
                                 parameters.online_config(v))
        if self.online is not None:   # keep counters, the latest inputs and the time line
            online.adopt_inputs(self.online)
        return online

    def _on_set_parameters(self, params):
        values = dict(self.values)
        for p in params:
            values[p.name] = p.value
        reason = parameters.check(values)
        if not reason and self.model is not None:
            try:
                parameters.gains(self.model, values)
            except ValueError as exc:
                reason = str(exc)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        names = {p.name for p in params}
        with self.lock:
            self.values = values
            if self.model is not None:
                self._kp, self._kd = parameters.gains(self.model, values)
                self.online = self._make_online(values)
                if names & {'diagnostics_window', 'diagnostics_warn_ratio'}:   # else it goes on
                    self.diagnostics.set_window(values)
        if 'diagnostics_period' in names and self._configured:
            self._diag_timer.timer_period_ns = int(values['diagnostics_period'] * NS_PER_S)
            self._diag_timer.reset()
        if 'max_stamp_jump' in names:
            self._make_jump_handler(values)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ executor callbacks
    def _on_trajectory_command(self, msg):
        """~/command: a JointTrajectory as joint_trajectory_controller executes it.

        Received now, on the joint states' time line: the stamp of the last joint state is the
        receipt, that state the one the spline starts from
        (:func:`~dynamic_predictor.trajectory_command.trajectory_command`).
        """
        with self.lock:
            if not self.active:
                return
            state = self.online.last_state
            values, kp, kd = self.values, self._kp, self._kd
            if state is None:
                self.online.invalid_command('JointTrajectory: no joint state received yet (a '
                                            'trajectory starts from the current state)')
                self.log_error()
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
            with self.lock:
                self.online.invalid_command(str(exc))
                self.log_error()
            return
        with self.lock:
            if self.active:
                self.online.set_trajectory(tc)

    def _publish_diagnostics(self):
        if self.active:
            self.diagnostics.publish()


class DynamicPredictorNode(_PredictorNodeCore, Node):
    """Predicts joint states and feed-forward torques for every joint-state message.

    Configured and active from construction (with ``model_source:=topic``: from the first
    robot_description received).
    """

    def __init__(self, threads=True, **kwargs):
        Node.__init__(self, 'dynamic_predictor', **kwargs)
        self._init_core(threads)
        if self.values['model_source'] != 'topic':
            reason = self._configure()
            if reason:
                raise ValueError(reason)
            self._activate()
        else:
            self.get_logger().info(f'waiting for the robot model on '
                                   f'{self._sub_description.topic_name}')

    def destroy_node(self):
        """Stop the node's threads and processes, then destroy the node."""
        self._cleanup()
        super().destroy_node()


class ManagedDynamicPredictorNode(_PredictorNodeCore, LifecycleNode):
    """The node under the ROS 2 lifecycle (``rclpy.lifecycle``).

    configure: load the model (``model_source``; with ``topic`` the robot_description received
    so far, else the transition fails and can be retried) and create the topics, the service,
    threads and processes; activate: predict; deactivate: stop predicting (inputs are
    discarded, the service refuses, no diagnostics); cleanup / shutdown: release everything.
    """

    def __init__(self, threads=True, **kwargs):
        LifecycleNode.__init__(self, 'dynamic_predictor', **kwargs)
        self._init_core(threads)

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
    except RuntimeError as exc:     # rcl cannot parse the command line
        text = str(exc)
        print(f'{name}: error: cannot read the command line: '
              f'{text[:CLI_ERROR_CHARS]}{"..." if len(text) > CLI_ERROR_CHARS else ""}\n'
              f'{name}: a URDF cannot be given as -p robot_description:=...; put it in a '
              'parameters file, give a path with robot:=FILE.urdf, or publish it on '
              '/robot_description with model_source:=topic', file=sys.stderr)
        return URDF_ON_COMMAND_LINE
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    status = 0
    sys.setswitchinterval(SWITCH_INTERVAL)     # this process runs the node alone
    try:
        node = node_class()
        executor = make_executor(node.get_parameter('executor').value, node.context)
        executor.add_node(node)
        # spin_once with a timeout: EventsExecutor.spin() without one ignores signals
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=RECEIVE_TIMEOUT_S)
    except ExternalShutdownException:
        pass
    except Exception as err:   # start-up errors: clear message, non-zero exit status
        print(f'{name}: error: {err}', file=sys.stderr)
        status = START_UP_ERROR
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
