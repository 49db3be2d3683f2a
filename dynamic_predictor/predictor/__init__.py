# SPDX-License-Identifier: Apache-2.0
"""Robot predictions with the HOP method (patent US 9,260,147), each with its error estimate.

- :mod:`.config` -- :class:`PredictorConfig`, the method settings.
- :mod:`.inputs` -- torques and commands as the polynomial pieces the engine applies.
- :mod:`.engine` -- the compiled engine: steps, error estimates, step control.
- :mod:`.feedforward` -- the torque that reaches a target (patent claim 1).
- :mod:`.results` -- :class:`Trajectory`, :class:`StepResult`, :class:`StepBatch`,
  :class:`Feedforward`.
- :mod:`.predictor` -- :class:`Predictor`, the public entry point.
"""

from .config import PredictorConfig
from .predictor import Predictor
from .results import Feedforward, PredictionError, StepBatch, StepResult, Trajectory

__all__ = ['Predictor', 'PredictorConfig', 'Trajectory', 'StepResult', 'StepBatch',
           'Feedforward', 'PredictionError']
