# SPDX-License-Identifier: Apache-2.0
"""The joint-state path of the node: its inputs, predictions and the horizon between them.

A :class:`Receiver` owns a hidden node of its own (``_<node>_receiver``, the same namespace)
that subscribes the joint states, the JointCommands and (floating base) the odometry -- topic
names resolved, remappings applied, by the node -- and an executor that only this receiver's
thread spins: no other callback (trajectory commands, parameters, the lifecycle services,
diagnostics, the service) stands between a joint state and its prediction. Each round
(:meth:`Receiver.work`) takes every message waiting, in order -- commands and odometry are
stored, of the joint states the newest is kept, the others are dropped and counted -- then
predicts the newest joint state, or, when none arrived, computes one step of the trajectory in
progress (:class:`~dynamic_predictor.online.RestOfHorizon`): a joint state waits at most one
step of another input's horizon, and every input gets its predicted state even when the
horizon takes longer than the input period. The trajectory in progress is finished; of the
inputs that arrive meanwhile the newest is next, the others' trajectories are skipped and
counted (``skipped_trajectories``). The feed-forward is solved in a process of its own
(:class:`~dynamic_predictor.online.ModelProcess`), fed by a second thread with the newest
commanded job (ones overwritten before they started: ``skipped_feedforwards``).
"""

from dataclasses import dataclass
import threading

from dynamic_predictor_interfaces.msg import JointCommand
from nav_msgs.msg import Odometry
import rclpy
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, qos_profile_sensor_data
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from dynamic_predictor.online import NS_PER_S
from dynamic_predictor.msgs.codecs import (FastJointCommand, JointStateDecoder,
                                           odometry_fields_from_cdr)
from dynamic_predictor.msgs.conversions import (InvalidInput, joint_command_to_arrays,
                                                JointStateMatcher, stamp_to_ns)

RECEIVE_TIMEOUT_S = 0.1     # the node's threads look for a stop this often (s)
ERROR_BACKOFF_S = 0.01      # after an unexpected error in a thread, before its next round (s)
LOG_THROTTLE_S = 1.0        # the same kind of warning is logged at most this often (s)
CLOSE_TIMEOUT_S = 5.0       # a thread or process is given this long to end on close (s)
# Reader history of joint_states and JointCommand (best effort: accepts best-effort and
# reliable publishers): each round takes every queued message (commands all, in order; of the
# joint states the newest), so the depth bounds what can be counted while a prediction holds
# the thread, not the latency.
INPUT_DEPTH = 100
INPUT_QOS = QoSProfile(depth=INPUT_DEPTH, history=HistoryPolicy.KEEP_LAST,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
ODOMETRY_QOS = qos_profile_sensor_data
# The receiver's executor. Measured here (ur5, 30 joint states waiting): the events executor
# takes each in ~45 us and looks for inputs in ~70 us when none wait; the single-threaded one
# needs ~140 us per look and two looks per message (its own guard condition wakes every
# other one).
RECEIVER_EXECUTOR = 'events'


@dataclass(frozen=True)
class PublishFlags:
    """Which outputs a prediction publishes (the ``publish.*`` parameters)."""

    joint_states: bool
    trajectory: bool
    feedforward: bool
    odometry: bool


def make_executor(kind, context):
    """Return a single-threaded (``single``) or events (``events``) executor."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    return rclpy.executors.SingleThreadedExecutor(context=context)


def hidden_node(core, role):
    """Return a node of the node's own (``_<name>_<role>``, hidden from node lists).

    It takes no command-line arguments (the node resolves its topic and service names) and
    has no parameters or rosout of its own.
    """
    return rclpy.create_node(f'_{core.get_name()}_{role}', namespace=core.get_namespace(),
                             context=core.context, use_global_arguments=False,
                             enable_rosout=False, start_parameter_services=False)


class Mailbox:
    """One-slot hand-over between threads; counts what it overwrites."""

    def __init__(self):
        self._cond = threading.Condition()
        self._item = None
        self.dropped = 0
        self.closed = False

    def put(self, item):
        """Hand ``item`` over, replacing (and counting) one not yet taken."""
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
                self._cond.wait(timeout=RECEIVE_TIMEOUT_S)
            item, self._item = self._item, None
            return item

    def close(self):
        """Wake every waiting taker; ``get`` returns None from now on."""
        with self._cond:
            self.closed = True
            self._cond.notify_all()


class Receiver:
    """Joint states, JointCommands and odometry in; predicted states, trajectories out.

    ``core``: the node (its ``lock``, ``active``, ``online``, ``model``, ``outputs``,
    ``publish_flags``, ``now_ns()``, ``log_error()``); ``ff_process``: the feed-forward's
    :class:`~dynamic_predictor.online.ModelProcess`. :meth:`start` starts the threads;
    without them :meth:`work` and the ``on_*`` callbacks can be driven directly.
    """

    def __init__(self, core, values, ff_process):
        self.core = core
        model = core.model
        self.node = hidden_node(core, 'receiver')
        no_events = SubscriptionEventCallbacks(use_default_callbacks=False)
        resolve = core.resolve_topic_name
        self.inputs = [(resolve(values['topics.joint_states']), INPUT_QOS),
                       (resolve(values['topics.joint_command']), INPUT_QOS)]
        self.node.create_subscription(JointState, self.inputs[0][0], self.on_joint_state,
                                      INPUT_QOS, raw=True, event_callbacks=no_events)
        self.node.create_subscription(JointCommand, self.inputs[1][0], self.on_joint_command,
                                      INPUT_QOS, raw=True, event_callbacks=no_events)
        if model.floating_base:
            self.inputs.append((resolve(values['topics.odom']), ODOMETRY_QOS))
            self.node.create_subscription(Odometry, self.inputs[2][0], self.on_odometry,
                                          ODOMETRY_QOS, raw=True, event_callbacks=no_events)
        self._decode_js = JointStateDecoder()
        self._decode_jcmd = JointStateDecoder(FastJointCommand)
        self._match = JointStateMatcher(model.joint_names)
        self._pending = None         # the newest joint state taken, not yet predicted
        self._took = False           # a callback of this round took an input
        self.dropped = 0             # joint states overwritten by a newer one before their turn
        self._rest_current = None    # (item, RestOfHorizon) of the trajectory in progress
        self._rest_next = None       # the newest input whose trajectory is still to start
        self.skipped_trajectories = 0
        self._ff_box = Mailbox()
        self.ff_process = ff_process
        self._executor = make_executor(RECEIVER_EXECUTOR, core.context)
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._threads = []

    # ------------------------------------------------------------------ threads
    def start(self):
        """Start the receiver thread and the feed-forward thread."""
        # Not daemons (a daemon thread inside rcl_wait when the interpreter exits aborts the
        # process): they end on stop() or when the context shuts down.
        self._threads = [
            threading.Thread(target=self._run, name='dynamic_predictor_receiver'),
            threading.Thread(target=self._run_feedforward, name='dynamic_predictor_feedforward')]
        for t in self._threads:
            t.start()

    def request_stop(self):
        """Ask the threads to end (within RECEIVE_TIMEOUT_S)."""
        self._stop.set()
        self._ff_box.close()

    def close(self, timeout=CLOSE_TIMEOUT_S):
        """Stop the threads, then release the executor, the node and the process."""
        self.request_stop()
        for t in self._threads:
            t.join(timeout)
        self._threads = []
        self._executor.shutdown(timeout_sec=timeout)
        self.node.destroy_node()
        self.ff_process.close()

    def counters(self):
        """Return the receiver's own counters (for diagnostics)."""
        return {'skipped_trajectories': self.skipped_trajectories,
                'skipped_feedforwards': self._ff_box.dropped}

    def _alive(self):
        return not self._stop.is_set() and self.core.context.ok()

    def _run(self):
        core = self.core
        while self._alive():
            try:
                self.work(0.0 if self.busy else RECEIVE_TIMEOUT_S)
            except Exception as exc:    # a shut-down context ends the thread; else report
                if self._stop.is_set() or not core.context.ok():
                    return
                self._rest_current = None
                with core.lock:
                    core.online.fail('failed_predictions', f'receiver: {exc!r}')
                core.log_error()
                self._stop.wait(ERROR_BACKOFF_S)

    # ------------------------------------------------------------------ rounds
    @property
    def busy(self):
        """True while a trajectory is in progress or waiting to start."""
        return self._rest_current is not None or self._rest_next is not None

    def work(self, timeout_sec=0.0):
        """One round: take the inputs waiting, then predict or step; True if it did.

        Waits up to ``timeout_sec`` for a first input. Then the newest joint state taken is
        predicted (its state published, its horizon queued, its feed-forward handed on);
        without a new joint state, one step of the trajectory in progress.
        """
        self._took = False
        self._executor.spin_once(timeout_sec=timeout_sec)
        while self._took:            # every message already waiting, in order
            self._took = False
            self._executor.spin_once(timeout_sec=0.0)
        data, self._pending = self._pending, None
        if data is not None:
            self.predict(data)
            return True
        if self.busy:
            self._trajectory_slice()
            return True
        return False

    # ------------------------------------------------------------------ inputs
    def on_joint_state(self, data):
        """Keep a serialized JointState as the newest; the one it replaces is dropped."""
        if self._pending is not None:
            self.dropped += 1
        self._pending = data
        self._took = True

    def on_joint_command(self, data):
        """Validate and store a serialized JointCommand (decoded here, no rclpy message)."""
        self._took = True
        core = self.core
        try:
            msg = self._decode_jcmd(data)
            if msg is None:              # an encoding the decoder does not read
                msg = deserialize_message(data, JointCommand)
        except Exception as exc:         # MalformedMessage (names the type), rclpy's RMWError
            text = (str(exc) if isinstance(exc, InvalidInput)
                    else f'JointCommand: cannot deserialize: {exc}')
            with core.lock:
                if core.active:
                    core.online.invalid_command(text)
                    core.log_error()
            return
        with core.lock:
            if not core.active:
                return
            try:
                arrays = joint_command_to_arrays(msg.name, msg.position, msg.velocity, msg.kp,
                                                 msg.kd, msg.effort_ff, core.model.joint_names)
            except InvalidInput as exc:
                core.online.invalid_command(str(exc))
                core.log_error()
                return
            if not core.online.set_command(stamp_to_ns(msg.header.stamp) or core.now_ns(),
                                           *arrays):
                core.log_error()

    def on_odometry(self, data):
        """Store the base state of serialized Odometry (its few fields read from the bytes)."""
        self._took = True
        core = self.core
        with core.lock:
            if not core.active:
                return
            try:
                fields = odometry_fields_from_cdr(data)
                if fields is None:       # an encoding the reader does not handle
                    fields = _odometry_fields(data)
            except InvalidInput as exc:
                core.online.invalid_odometry(str(exc))
                core.log_error()
                return
            sec, nanosec, frame_id, child, pose, twist = fields
            stamp_ns = sec * NS_PER_S + nanosec or core.now_ns()     # 0: now
            if not core.online.set_odometry(stamp_ns, pose, twist):
                core.log_error()
            else:
                core.outputs.set_odometry_frames(frame_id, child)

    # ------------------------------------------------------------------ predictions
    def predict(self, data):
        """Predict a serialized joint state; an unexpected error is counted, never raised."""
        try:
            self._predict(data)
        except Exception as exc:
            if self._stop.is_set():
                return
            with self.core.lock:
                self.core.online.fail('failed_predictions', f'internal error: {exc!r}')
            self.core.log_error()

    def _decode_joint_state(self, data):
        try:
            msg = self._decode_js(data)
            if msg is None:              # an encoding the decoder does not read
                msg = deserialize_message(data, JointState)
        except InvalidInput:             # MalformedMessage: the text says what is wrong
            raise
        except Exception as exc:         # rclpy's RMWError
            raise InvalidInput(f'cannot deserialize: {exc}') from exc
        return msg

    def _predict(self, data):
        core = self.core
        # Only validation and bookkeeping hold the lock: the solve runs outside it, so
        # trajectory commands and the service are never blocked by it.
        with core.lock:
            if not core.active:
                return
            online = core.online
            online.set_dropped(self.dropped)
            try:
                msg = self._decode_joint_state(data)
                qj, vj, eff = self._match(msg.name, msg.position, msg.velocity, msg.effort)
            except InvalidInput as exc:
                online.invalid_joint_state(f'joint_states: {exc}')
                core.log_error()
                return
            now_ns = core.now_ns()
            stamp = msg.header.stamp
            stamp_ns = stamp.sec * NS_PER_S + stamp.nanosec or now_ns     # 0: now
            job = online.prepare(stamp_ns, qj, vj, eff, now_ns=now_ns)
            if job is None:
                core.log_error()
                return
            flags = core.publish_flags
        # the first output point first: the rest of the horizon continues its step grid
        outcome = online.run_first(job)
        with core.lock:
            result = core.online.finish(job, outcome)
            if result is None:
                core.log_error()
                return
        frame_id = msg.header.frame_id
        core.outputs.publish_state(result, frame_id, flags.joint_states, flags.odometry)
        if not result.complete:
            if self._rest_next is not None:
                self.skipped_trajectories += 1
            self._rest_next = (online, job, result, frame_id, flags.trajectory)
        elif flags.trajectory:
            with core.lock:
                accepted = core.online.accept_trajectory(result)
                if accepted is None:
                    core.log_error()
            if accepted is not None:
                core.outputs.publish_trajectory(accepted, frame_id)
        # the feed-forward: solved for a command, zero for a stale one (no command: none)
        if (flags.feedforward and online.config.feedforward
                and (job.source == 'command' or job.commanded)):
            self._ff_box.put((online, job))

    def _trajectory_slice(self):
        """One step of the trajectory in progress, or its start, or its end."""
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
        _, _, first, frame_id, publish = item
        core = self.core
        with core.lock:
            result = core.online.finish_rest(first, rest.result())
        if result is None:
            core.log_error()
        elif publish:
            core.outputs.publish_trajectory(result, frame_id)

    # ------------------------------------------------------------------ feed-forward
    def _run_feedforward(self):
        """Run the second thread: the feed-forward of the newest commanded input.

        The solve runs in the feed-forward process; this thread waits for it with the GIL
        released, then records and publishes.
        """
        core = self.core
        while True:
            item = self._ff_box.get(self._alive)
            if item is None:
                return
            online, job = item
            try:
                if job.source == 'command':
                    outcome = self.ff_process.solve('feedforward', online.predictor.config,
                                                     online.config, job)
                    with core.lock:
                        tau = core.online.finish_feedforward(outcome)
                    if tau is None:
                        core.log_error()
                        continue
                else:                    # a stale command: zero torque (counted)
                    with core.lock:
                        tau = core.online.stale_feedforward()
                core.outputs.publish_feedforward(job.stamp_ns, tau)
            except Exception as exc:    # never let the thread die: count and report
                if self._stop.is_set():
                    return
                with core.lock:
                    core.online.fail('feedforward_failures', f'internal error: {exc!r}')
                core.log_error()


def _odometry_fields(data):
    """Return the fields :func:`odometry_fields_from_cdr` reads, from a deserialized message."""
    try:
        msg = deserialize_message(data, Odometry)
    except Exception as exc:     # rclpy raises its RMWError
        raise InvalidInput(f'Odometry: cannot deserialize: {exc}') from exc
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    return (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
            msg.child_frame_id, (p.x, p.y, p.z, o.x, o.y, o.z, o.w),
            (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z))
