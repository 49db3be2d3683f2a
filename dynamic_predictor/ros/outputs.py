# SPDX-License-Identifier: Apache-2.0
"""The node's output topics: their publishers and the messages of a prediction."""

from builtin_interfaces.msg import Duration as DurationMsg
from diagnostic_msgs.msg import DiagnosticArray
from dynamic_predictor_interfaces.msg import PredictionError
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dynamic_predictor.online import NS_PER_S
from dynamic_predictor.msgs.codecs import (JointStateEncoder, OdometryEncoder,
                                           PredictionErrorEncoder)
from dynamic_predictor.msgs.conversions import ns_to_stamp_fields

DIAGNOSTICS_DEPTH = 10     # /diagnostics history (diagnostic_aggregator subscribes reliably)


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


class Outputs:
    """The publishers of one configured node and what each prediction publishes on them.

    Predicted states, errors and the stamped feed-forward go out serialized
    (``Publisher.publish(bytes)``, :mod:`~dynamic_predictor.msgs.codecs`' encoders): no
    Python message is built and converted for them.
    """

    def __init__(self, node, model, values, ff_index, ff_names):
        self.model = model
        self.ff_index, self.ff_names = ff_index, ff_names
        qos = QoSProfile(
            depth=values['qos.depth'], history=HistoryPolicy.KEEP_LAST,
            reliability=ReliabilityPolicy.RELIABLE if values['qos.reliable_outputs']
            else ReliabilityPolicy.BEST_EFFORT)
        # No QoS event handlers on the outputs: a subscriber with incompatible QoS or type is
        # reported on its side too, and each handler is a waitable the single-threaded
        # executor polls on every wake-up.
        events = PublisherEventCallbacks(use_default_callbacks=False)

        def publisher(msg_type, topic, profile=qos):
            return node.create_publisher(msg_type, topic, profile, event_callbacks=events)
        self.state = publisher(JointState, '~/predicted_joint_states')
        self.state_error = publisher(PredictionError, '~/prediction_error')
        self.trajectory = publisher(JointTrajectory, '~/predicted_trajectory')
        self.trajectory_error = publisher(PredictionError, '~/predicted_trajectory_error')
        self.feedforward = publisher(Float64MultiArray, '~/feedforward')
        self.feedforward_stamped = publisher(JointState, '~/feedforward_stamped')
        self.odometry = (publisher(Odometry, '~/predicted_odometry') if model.floating_base
                         else None)
        self.diagnostics = publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_DEPTH)
        self._encode_state = JointStateEncoder(model.joint_names)
        self._encode_ff = JointStateEncoder(ff_names)
        self._encode_error = PredictionErrorEncoder()
        self._encode_odom = None
        self._odom_frames = ('', '')

    def all(self):
        """Every publisher (to destroy them)."""
        return [p for p in (self.state, self.state_error, self.trajectory,
                            self.trajectory_error, self.feedforward, self.feedforward_stamped,
                            self.odometry, self.diagnostics) if p is not None]

    def set_odometry_frames(self, frame_id, child_frame_id):
        """Use the frames of the input odometry for ~/predicted_odometry."""
        if (frame_id, child_frame_id) != self._odom_frames:
            self._odom_frames = (frame_id, child_frame_id)
            self._encode_odom = None

    def publish_state(self, result, frame_id, joint_states=True, odometry=True):
        """Publish the first point of ``result``: the state, the base odometry, their estimate."""
        sec, nanosec = divmod(int(result.stamps_ns[0]), NS_PER_S)
        if joint_states:
            self.state.publish(self._encode_state(
                sec, nanosec, frame_id, result.joint_q[0], result.joint_v[0],
                result.joint_tau[0]))
        odometry = odometry and self.odometry is not None
        if odometry:
            if self._encode_odom is None:
                self._encode_odom = OdometryEncoder(*self._odom_frames)
            self.odometry.publish(self._encode_odom(sec, nanosec, result.q[0][:7],
                                                    result.v[0][:6]))
        if joint_states or odometry:
            self.state_error.publish(self._encode_error(
                sec, nanosec, frame_id, (0,), result.error_q[:1], result.error_v[:1]))

    def publish_trajectory(self, result, frame_id):
        """~/predicted_trajectory and its error estimate (~/predicted_trajectory_error)."""
        self.trajectory.publish(trajectory_msg(
            result.stamp_ns, result.stamps_ns, self.model.joint_names, result.joint_q,
            result.joint_v, result.joint_a, result.joint_tau, frame_id))
        sec, nanosec = divmod(result.stamp_ns, NS_PER_S)
        self.trajectory_error.publish(self._encode_error(
            sec, nanosec, frame_id, result.stamps_ns - result.stamp_ns, result.error_q,
            result.error_v))

    def publish_feedforward(self, stamp_ns, tau):
        """~/feedforward (Float64MultiArray, feedforward.joints order) and its stamped twin."""
        tau = np.asarray(tau, dtype=float)[self.ff_index]
        ff = Float64MultiArray()
        n = len(self.ff_names)
        ff.layout.dim = [MultiArrayDimension(label='joints', size=n, stride=n)]
        ff.data = tau.tolist()
        self.feedforward.publish(ff)
        sec, nanosec = divmod(stamp_ns, NS_PER_S)
        self.feedforward_stamped.publish(self._encode_ff(sec, nanosec, '', (), (), tau))
