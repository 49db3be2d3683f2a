# SPDX-License-Identifier: Apache-2.0
"""Fleet replay: every bag a robot fleet recorded, replayed on a Dask cluster.

Layers (as the replay's): :mod:`dynamic_predictor.cli` (``dynamic-predictor fleet``) parses
arguments and does the glue; :func:`run_fleet` finds the bags, runs one task per bag
(:func:`~.task.replay_bag`: :func:`dynamic_predictor.replay.replay` on a Dask worker, which
writes the bag's outputs under ``DIR/bags/<name>/``) and merges the replays' statistics per
robot into a :class:`FleetResult`; :mod:`.report` writes ``fleet.json``, ``fleet.md``, the
figures and the comparison of two runs. No ROS: Dask ``distributed``, and the replay's bag
reading.
"""

from .core import (aggregate, DEFAULT_MEMORY_LIMIT, FleetError, FleetProgress, FleetResult,
                   open_cluster, run_fleet)
from .discover import BagSpec, find_bags
from .report import compare, load, make_plots, markdown, write_comparison, write_report
from .task import replay_bag, row_from_summary, STATUSES

__all__ = ['BagSpec', 'DEFAULT_MEMORY_LIMIT', 'FleetError', 'FleetProgress', 'FleetResult',
           'STATUSES', 'aggregate', 'compare', 'find_bags', 'load', 'make_plots', 'markdown',
           'open_cluster', 'replay_bag', 'row_from_summary', 'run_fleet', 'write_comparison',
           'write_report']
