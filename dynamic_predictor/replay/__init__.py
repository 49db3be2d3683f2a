# SPDX-License-Identifier: Apache-2.0
"""Offline bag replay harness: predict along a recorded bag and compare with the recording.

Layers (evo style): :mod:`dynamic_predictor.cli` parses arguments and does the glue (output
directory, bag writer, summary, plots, progress bar); :func:`replay` is the pure function
returning a :class:`ReplayResult`. Modules: :mod:`.replayer` (:func:`replay`, the
streaming loop), :mod:`.intake` (stamps, reorder window, base states), :mod:`.schedules` (the
recorded inputs of a prediction), :mod:`.batches` (one-step batches), :mod:`.accounting`
(counters, failures, the comparisons entered into the statistics), :mod:`.stats`,
:mod:`.result`, :mod:`.outputs` (bag writer sink, plots), :mod:`.config`, :mod:`.robot`.
No rclpy here: bags are read and written with ``rosbags`` (and ``mcap`` for streaming
reads).
"""

from .reader import BagError, BagSource
from .writer import BagWriter
from .config import load_config, load_robot, make_predictor, ReplayConfig
from .replayer import prepare, replay, ReplayInputError
from .result import PredictionRecord, ReplayResult
from .stats import merge_counts, ReplayStatistics

__all__ = ['BagError', 'BagSource', 'BagWriter', 'PredictionRecord',
           'ReplayConfig', 'ReplayInputError', 'ReplayResult', 'ReplayStatistics',
           'load_config', 'load_robot', 'make_predictor', 'merge_counts', 'prepare',
           'replay']
