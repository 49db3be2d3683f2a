# SPDX-License-Identifier: Apache-2.0
"""ROS messages without ROS: the CDR codecs and the conversions to the core's arrays.

:mod:`.cdr` reads and writes the primitives of little-endian plain CDR; :mod:`.codecs`
decodes and encodes whole serialized messages (the node's raw subscriptions and publishers,
the replay's bag records); :mod:`.conversions` turns message fields into arrays in model
order and Pinocchio coordinates. Nothing here imports rclpy or rosbags: the node and the
replay share one implementation of each.
"""
