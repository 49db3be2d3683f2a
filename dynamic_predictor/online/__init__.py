# SPDX-License-Identifier: Apache-2.0
"""The predictor beside a controller, without ROS: validation, commands, time, counters.

* :mod:`~dynamic_predictor.online.config`: :class:`OnlineConfig`, units, the counters;
* :mod:`~dynamic_predictor.online.limits`: :class:`StateLimits` (plausibility of states);
* :mod:`~dynamic_predictor.online.jobs`: :class:`PredictionJob`, :class:`StoredCommand`,
  :class:`OnlineResult`, :class:`RequestResult`;
* :mod:`~dynamic_predictor.online.predictor`: :class:`OnlinePredictor` (one prediction per
  measured state) and :class:`RestOfHorizon` (the horizon one step at a time);
* :mod:`~dynamic_predictor.online.diagnostics`: :class:`DiagnosticsWindow` (health level);
* :mod:`~dynamic_predictor.online.process`: :class:`ModelProcess` (solves in a process of
  their own).
"""

from dynamic_predictor.online.config import (all_finite, COMMAND_HISTORY, COUNTERS,
                                             FEEDFORWARD_MODES, NS_PER_S, OnlineConfig,
                                             PLAUSIBLE_POSITION, QUATERNION_NORM_TOL,
                                             SOLVE_TIME_WINDOW, to_ns, TORQUE_SOURCES)
from dynamic_predictor.online.diagnostics import (DiagnosticsWindow, ERROR, LEVEL_NAMES, OK,
                                                  PROBLEMS, STALE, WARN)
from dynamic_predictor.online.jobs import (OnlineResult, PredictionJob, RequestResult,
                                           StoredCommand)
from dynamic_predictor.online.limits import StateLimits
from dynamic_predictor.online.predictor import OnlinePredictor, RestOfHorizon, step_end
from dynamic_predictor.online.process import ModelProcess, SOLVES

__all__ = [
    'all_finite', 'COMMAND_HISTORY', 'COUNTERS', 'DiagnosticsWindow', 'ERROR',
    'FEEDFORWARD_MODES', 'LEVEL_NAMES', 'ModelProcess', 'NS_PER_S', 'OK', 'OnlineConfig',
    'OnlinePredictor', 'OnlineResult', 'PLAUSIBLE_POSITION', 'PredictionJob', 'PROBLEMS',
    'QUATERNION_NORM_TOL', 'RequestResult', 'RestOfHorizon', 'SOLVE_TIME_WINDOW', 'SOLVES',
    'STALE', 'StateLimits', 'step_end', 'StoredCommand', 'to_ns', 'TORQUE_SOURCES', 'WARN',
]
