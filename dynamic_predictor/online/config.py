# SPDX-License-Identifier: Apache-2.0
"""Settings, units and counters of the online predictor."""

from dataclasses import dataclass
import math

import numpy as np

NS_PER_S = 1_000_000_000
TORQUE_SOURCES = ('auto', 'command', 'effort', 'zero')
# tau_ff: the solved feed-forward on top of the command's PD term (a controller adds it);
# total: that plus the PD term at the measured state (what an effort controller applies)
FEEDFORWARD_MODES = ('tau_ff', 'total')
QUATERNION_NORM_TOL = 1e-3   # |q| of a base quaternion must be within this of 1
SOLVE_TIME_WINDOW = 1000     # predictions kept for solve-time statistics
COMMAND_HISTORY = 32         # commands kept for the states that follow (newest at or before)
# bound on |q| (rad or m) of joints without finite URDF limits (continuous joints) and on the
# base position: an angle of 1e4 rad still has ~1e-12 rad resolution in a double
PLAUSIBLE_POSITION = 1.0e4

COUNTERS = (
    'joint_states', 'invalid_joint_states', 'implausible_joint_states', 'stamp_backwards',
    'stamp_future', 'stamp_jumps', 'stamp_outliers', 'time_resets', 'clock_jumps',
    'commands', 'invalid_commands', 'stale_commands', 'commands_ahead', 'odometry',
    'invalid_odometry', 'missing_odometry', 'predictions', 'failed_predictions',
    'non_finite_predictions', 'implausible_predictions', 'feedforwards',
    'feedforward_failures', 'stale_feedforwards', 'dropped_joint_states',
    'inaccurate_predictions')


def to_ns(seconds):
    """Integer nanoseconds of float seconds (rounded to the nearest)."""
    return int(round(seconds * NS_PER_S))


def all_finite(*arrays):
    """Return True when every entry of the float ndarrays is finite.

    Fast path: one finite sum of all entries (a NaN or an infinity makes the sum NaN or
    infinite); only a sum that overflows from large finite values needs the element-wise check.
    """
    total = 0.0
    for x in arrays:
        total += x.sum()
    return math.isfinite(total) or all(bool(np.isfinite(x).all()) for x in arrays)


@dataclass
class OnlineConfig:
    """Settings of the online predictor (validated on construction).

    Seconds unless said. ``horizon``, ``output_step``: output points at ``stamp + k
    output_step`` (``output_step`` taken to the nanosecond), ``k = 1 .. round(horizon /
    output_step)``. ``command_timeout``: a JointCommand set point older than this is stale;
    ``trajectory_timeout``: a trajectory is stale this long after its last point (default
    never: joint_trajectory_controller holds the last point until the next trajectory, its
    ``cmd_timeout`` 0); ``command_tolerance``: a command stamped up to this after a state
    still applies to it (a controller stamps the command it computed from a state a little
    after that state). ``max_future``: states stamped further than this ahead of the
    receiver's clock are rejected; ``max_stamp_jump``: a stamp further than this from the
    previous one (either way) is held until the next state confirms it; ``odom_timeout``:
    largest distance of the base state's stamp from the joint state's. ``position_margin``
    (rad or m) widens the URDF joint limits; the velocity bound is ``velocity_scale`` times
    the URDF velocity limit, or ``max_velocity`` (also the bound of the base twist) where the
    URDF gives none. ``feedforward_mode``: one of :data:`FEEDFORWARD_MODES`. ``max_error``
    (rad or m): a prediction whose estimated position error (the engine's estimate,
    max-norm over ``pinocchio.difference`` coordinates) exceeds this at any of its points is
    withheld (``inaccurate_predictions``): a predicted state on its own point, a trajectory
    on all of its points, a request's answer likewise; ``math.inf``: only the engine's own
    limit (``PredictorConfig.max_error``).
    """

    horizon: float = 0.05
    output_step: float = 0.005
    torque_source: str = 'auto'
    command_timeout: float = 0.1
    trajectory_timeout: float = math.inf
    command_tolerance: float = 0.001
    max_future: float = 1.0
    max_stamp_jump: float = 0.5
    odom_timeout: float = 0.1
    feedforward: bool = True
    feedforward_mode: str = 'tau_ff'
    trajectory: bool = True
    position_margin: float = 0.2
    velocity_scale: float = 2.0
    max_velocity: float = 100.0
    # 1 mrad (or mm): a joint encoder's order of resolution, far above what the default
    # method's 5 ms steps reach on the bundled robots (over a 50 ms horizon: < 1e-8 on ur5
    # and solo12, 5e-6 on solo12 with 1e4 N m/rad joint springs)
    max_error: float = 1e-3

    def __post_init__(self):
        for name in ('horizon', 'output_step', 'command_timeout', 'max_future',
                     'max_stamp_jump', 'odom_timeout', 'velocity_scale', 'max_velocity'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be a positive number, got {value!r}')
        for name in ('command_tolerance', 'position_margin'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f'{name} must be a non-negative number, got {value!r}')
        value = self.max_error
        if not (isinstance(value, (int, float)) and value > 0):      # inf: no limit here
            raise ValueError(f'max_error must be positive (inf: no limit), got {value!r}')
        value = self.trajectory_timeout
        if not (isinstance(value, (int, float)) and value >= 0):     # inf: never stale
            raise ValueError(f'trajectory_timeout must be >= 0 (inf: never), got {value!r}')
        if to_ns(self.output_step) < 1:
            raise ValueError('output_step must be at least 1 ns')
        if self.output_step > self.horizon * (1.0 + 1e-9):
            raise ValueError('output_step must not exceed the horizon')
        if self.torque_source not in TORQUE_SOURCES:
            raise ValueError(f'torque_source must be one of {TORQUE_SOURCES}')
        if self.feedforward_mode not in FEEDFORWARD_MODES:
            raise ValueError(f'feedforward_mode must be one of {FEEDFORWARD_MODES}')
