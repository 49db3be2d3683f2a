# SPDX-License-Identifier: Apache-2.0
"""``~/predict``: a prediction over a requested horizon from a given state.

The service lives on a hidden node of its own (``_<node>_service``, the name resolved by the
node) spun by an executor in a thread of its own; its solves run in a
:class:`~dynamic_predictor.online.ModelProcess`. A long request blocks neither the node's
executor (trajectory commands, parameters, lifecycle services) nor the predictions. Requests
are answered in arrival order.
"""

import dataclasses
import math
import threading

from dynamic_predictor_interfaces.srv import Predict
from nav_msgs.msg import Odometry
import numpy as np

from dynamic_predictor.online import ModelProcess, NS_PER_S, StoredCommand
from dynamic_predictor.msgs.conversions import (InvalidInput, joint_state_to_arrays,
                                                ns_to_stamp_fields, stamp_to_ns)
from dynamic_predictor.ros.outputs import trajectory_msg
from dynamic_predictor.ros.receiver import (CLOSE_TIMEOUT_S, ERROR_BACKOFF_S, hidden_node,
                                            LOG_THROTTLE_S, make_executor, RECEIVE_TIMEOUT_S)
from dynamic_predictor.trajectory_command import trajectory_command, TrajectoryPoint

COUNTERS = ('requests', 'invalid_requests', 'failed_requests')


def trajectory_points(points):
    """Return a JointTrajectory's points as ``trajectory_command.TrajectoryPoint`` (ns)."""
    return [TrajectoryPoint(p.time_from_start.sec * NS_PER_S + p.time_from_start.nanosec,
                            p.positions, p.velocities, p.accelerations, p.effort)
            for p in points]


class PredictService:
    """The ``~/predict`` service of the node ``core``.

    ``core.snapshot()`` gives what a request is served with (active, parameter values, the
    online predictor, the gains); the solve runs in ``process`` (a copy of the model).
    """

    def __init__(self, core, executor_kind, model):
        self.core = core
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.process = ModelProcess(model, failure='failed_requests')
        self.node = hidden_node(core, 'service')
        self.service = self.node.create_service(
            Predict, core.resolve_service_name('~/predict'), self.on_request)
        self._executor = make_executor(executor_kind, core.context)
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = None

    def start(self):
        """Start the service thread (not a daemon: see ``Receiver.start``)."""
        self._thread = threading.Thread(target=self._run, name='dynamic_predictor_service')
        self._thread.start()

    def request_stop(self):
        """Ask the thread to end (within RECEIVE_TIMEOUT_S)."""
        self._stop.set()

    def close(self, timeout=CLOSE_TIMEOUT_S):
        """Stop the thread, then release the executor, the node and the process."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._executor.shutdown(timeout_sec=timeout)
        self.node.destroy_node()
        self.process.close()

    def _run(self):
        core = self.core
        while not self._stop.is_set() and core.context.ok():
            try:
                self._executor.spin_once(timeout_sec=RECEIVE_TIMEOUT_S)
            except Exception as exc:    # a shut-down context ends the thread; else report
                if self._stop.is_set() or not core.context.ok():
                    return
                core.get_logger().error(f'~/predict: {exc!r}',
                                        throttle_duration_sec=LOG_THROTTLE_S)
                self._stop.wait(ERROR_BACKOFF_S)

    def on_request(self, request, response):
        """Answer one request (the service callback)."""
        core = self.core
        with core.lock:
            snap = core.snapshot()
            self.counters['requests'] += 1
        if not snap.active:
            response.success = False
            response.message = 'refused: the node is not active'
            return response
        try:
            response = self._serve(request, response, snap)
            counter = None if response.success else 'failed_requests'
        except (InvalidInput, ValueError) as exc:
            response.success = False
            response.message = f'invalid request: {exc}'
            counter = 'invalid_requests'
        if counter:
            with core.lock:
                self.counters[counter] += 1
            core.get_logger().warn(f'~/predict: {response.message}',
                                   throttle_duration_sec=LOG_THROTTLE_S)
        return response

    def _serve(self, request, response, snap):
        values, online, model = snap.values, snap.online, snap.online.model
        horizon = float(request.horizon)
        step = float(request.step) if request.step > 0 else values['output_step']
        if not (math.isfinite(horizon) and 0 < horizon <= values['service.max_horizon']):
            raise ValueError(f'horizon {horizon} not in (0, {values["service.max_horizon"]}]')
        n_points = int(round(horizon / step))
        if n_points > values['service.max_points']:
            raise ValueError(f'{n_points} points requested, limit '
                             f'{values["service.max_points"]}')
        # a request's own configuration: its horizon and step, the node's limits
        config = dataclasses.replace(online.config, horizon=horizon, output_step=step)
        js = request.initial_state
        qj, vj, _ = joint_state_to_arrays(js.name, js.position, js.velocity, js.effort,
                                          model.joint_names)
        stamp_ns = stamp_to_ns(js.header.stamp) or self.core.now_ns()      # 0: now
        command = None
        cmd = request.command
        if cmd.points:     # as ~/command, received at the initial state
            tc = trajectory_command(
                cmd.joint_names, trajectory_points(cmd.points), stamp_to_ns(cmd.header.stamp),
                stamp_ns, model.joint_names, qj, np.zeros_like(qj) if vj is None else vj,
                snap.kp, snap.kd, mode=values['trajectory.mode'],
                allow_partial_joints_goal=values['trajectory.allow_partial_joints_goal'],
                allow_nonzero_velocity_at_trajectory_end=values[
                    'trajectory.allow_nonzero_velocity_at_trajectory_end'])
            command = StoredCommand(tc.receipt_ns, tc.start_ns, tc.end_ns, None, tc.command)
        pose = twist = None
        base = request.initial_base_state
        if model.floating_base and base.header.frame_id:
            p, o = base.pose.pose.position, base.pose.pose.orientation
            lin, ang = base.twist.twist.linear, base.twist.twist.angular
            pose = (p.x, p.y, p.z, o.x, o.y, o.z, o.w)
            twist = (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
        job, reason = online.request_job(stamp_ns, qj, vj, pose, twist, command)
        if job is None:
            if model.floating_base and pose is None:
                reason += (' (initial_base_state.header.frame_id is empty: a floating-base '
                           'request carries the base state in the odometry frame)')
            raise InvalidInput(reason)
        outcome = self.process.solve('predict_request', online.predictor.config, config, job)
        if isinstance(outcome, tuple):
            response.success = False
            response.message = outcome[1]
            return response
        response.trajectory = trajectory_msg(
            stamp_ns, outcome.stamps_ns, model.joint_names, outcome.joint_q,
            outcome.joint_v, outcome.joint_a, outcome.joint_tau, js.header.frame_id)
        if model.floating_base:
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
