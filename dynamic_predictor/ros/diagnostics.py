# SPDX-License-Identifier: Apache-2.0
"""``/diagnostics`` of the node: its level, its counters, inputs nobody can send to.

The level comes from the counters' increase over the last ``diagnostics_window`` seconds
(:class:`~dynamic_predictor.online.DiagnosticsWindow`); a change of level is logged once.
Publishers whose QoS an input cannot match are found in the ROS graph
(``Node.get_publishers_info_by_topic`` and ``rclpy.qos.qos_check_compatible``) on every
diagnostics period: no QoS event handler waits beside the inputs.
"""

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import (DurabilityPolicy, qos_check_compatible, QoSCompatibility,
                       ReliabilityPolicy)

from dynamic_predictor.online import DiagnosticsWindow, LEVEL_NAMES, OK


def incompatible_policy(publisher, subscription):
    """Return the name of the first QoS policy that keeps ``publisher`` from ``subscription``."""
    if (publisher.reliability == ReliabilityPolicy.BEST_EFFORT
            and subscription.reliability == ReliabilityPolicy.RELIABLE):
        return 'RELIABILITY'
    if (publisher.durability == DurabilityPolicy.VOLATILE
            and subscription.durability == DurabilityPolicy.TRANSIENT_LOCAL):
        return 'DURABILITY'
    if publisher.deadline > subscription.deadline:
        return 'DEADLINE'
    return 'LIVELINESS'


class IncompatibleQos:
    """Publishers on the node's input topics whose QoS the input's reader cannot match.

    ``inputs``: ``(fully qualified topic, QoSProfile of the reader)``. :meth:`poll` logs each
    new incompatible publisher once and returns how many were new.
    """

    def __init__(self, node, inputs):
        self.node = node
        self.inputs = list(inputs)
        self.count = 0
        self._seen = set()

    def poll(self):
        """Look for new incompatible publishers; return their number."""
        new = 0
        for topic, qos in self.inputs:
            for info in self.node.get_publishers_info_by_topic(topic):
                key = (topic, bytes(info.endpoint_gid))
                if key in self._seen:
                    continue
                compatibility, reason = qos_check_compatible(info.qos_profile, qos)
                if compatibility != QoSCompatibility.ERROR:
                    continue
                self._seen.add(key)
                new += 1
                node = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                self.node.get_logger().warn(
                    f"publisher(s) on '{topic}' offer QoS this input cannot match "
                    f"({incompatible_policy(info.qos_profile, qos)}: {reason.strip('; ')}; "
                    f'from {node}): no messages from them are received')
        self.count += new
        return new


class Diagnostics:
    """The node's ``/diagnostics`` status.

    ``core``: the node (``lock``, ``online``, ``model``, ``get_name()``); ``counters``: more
    counters to report (callables returning dicts: the receiver's, the service's).
    """

    def __init__(self, core, publisher, values, qos_inputs, counters=()):
        self.core = core
        self.publisher = publisher
        self.window = DiagnosticsWindow(values['diagnostics_window'],
                                        values['diagnostics_warn_ratio'])
        self.level = None
        self.qos = IncompatibleQos(core, qos_inputs)
        self._counters = tuple(counters)

    def set_window(self, values):
        """Start a new window (its length or warn ratio changed)."""
        self.window = DiagnosticsWindow(values['diagnostics_window'],
                                        values['diagnostics_warn_ratio'])

    def status(self, now=None):
        """Return ``(status, level, message)`` at ``now`` (steady seconds)."""
        core = self.core
        now = time.monotonic() if now is None else now
        extra = {}
        for provider in self._counters:
            extra.update(provider())
        with core.lock:
            core.online.set_dropped(extra.pop('dropped_joint_states', 0))
            counters = dict(core.online.counters)
            stats = core.online.statistics()
            level, message, _ = self.window.update(now, counters)
        stats.update(extra)
        stats['incompatible_qos'] = self.qos.count
        status = DiagnosticStatus()
        status.name = f'{core.get_name()}: prediction'
        status.hardware_id = core.model.name
        status.level = bytes([level])
        status.message = message
        status.values = [KeyValue(key=k, value=f'{v:.6g}' if isinstance(v, float) else str(v))
                         for k, v in stats.items()]
        return status, level, message

    def publish(self):
        """Poll the graph for incompatible publishers, then publish the status."""
        self.qos.poll()
        status, level, message = self.status()
        if level != self.level:        # a change of level is logged once
            log = self.core.get_logger()
            if level == OK:
                log.info(f'diagnostics OK: {message}')
            else:
                log.warn(f'diagnostics {LEVEL_NAMES[level]}: {message}')
            self.level = level
        msg = DiagnosticArray()
        msg.header.stamp = self.core.get_clock().now().to_msg()
        msg.status = [status]
        self.publisher.publish(msg)
