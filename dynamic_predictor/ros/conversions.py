# SPDX-License-Identifier: Apache-2.0
"""Conversions between ROS messages and the arrays of the numerical core.

One implementation, shared by the node and the offline replay harness.
"""

import math

import numpy as np


class InvalidInput(ValueError):
    """A message that cannot be used; the text says why."""


def joint_state_to_arrays(names, positions, velocities, efforts, model_joints):
    """Match a JointState's joints to the model's joints by name.

    Parameters
    ----------
    names, positions, velocities, efforts : sequences
        The message fields. ``velocities`` and ``efforts`` may be empty.
    model_joints : sequence of str
        The joint names of the model, in model order.

    Returns
    -------
    q, v, tau : ndarray or None
        Arrays in model order; ``v``/``tau`` are None when the message carries none.
        Extra joints in the message are ignored.

    Raises
    ------
    InvalidInput
        On mismatched array lengths, duplicate names, missing model joints or non-finite values.
    """
    n = len(names)
    if len(positions) != n:
        raise InvalidInput(f'{len(positions)} positions for {n} names')
    for field, values in (('velocity', velocities), ('effort', efforts)):
        if len(values) not in (0, n):
            raise InvalidInput(f'{len(values)} {field} values for {n} names')
    index = {}
    for i, name in enumerate(names):
        if name in index:
            raise InvalidInput(f'duplicate joint name {name!r}')
        index[name] = i
    missing = [j for j in model_joints if j not in index]
    if missing:
        if len(missing) == len(model_joints):
            raise InvalidInput(f'no joint of the model in the message (got {list(names)[:5]}...)')
        raise InvalidInput(f'joints missing from the message: {missing}')
    order = np.fromiter((index[j] for j in model_joints), dtype=np.intp, count=len(model_joints))

    def pick(values, field):
        if len(values) == 0:
            return None
        out = np.asarray(values, dtype=float)[order]
        if not np.all(np.isfinite(out)):
            bad = [model_joints[i] for i in np.flatnonzero(~np.isfinite(out))]
            raise InvalidInput(f'non-finite {field} for joints {bad}')
        return out

    return pick(positions, 'position'), pick(velocities, 'velocity'), pick(efforts, 'effort')


def stamp_to_seconds(stamp):
    """Return a builtin_interfaces/Time as float seconds."""
    return stamp.sec + 1e-9 * stamp.nanosec


def seconds_to_stamp_fields(t):
    """Split float seconds into (sec, nanosec) for builtin_interfaces/Time."""
    sec = math.floor(t)
    nanosec = int(round((t - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return int(sec), nanosec
