# SPDX-License-Identifier: Apache-2.0
"""dynamic_predictor: the Hermite-Obreshkov-Pade dynamic predictor for legged robots.

Layers (the numerical ones import no ROS and work from plain Python):

- :mod:`dynamic_predictor.core` -- the HOP method for general ODEs: Taylor jets, Pade and
  Hermite algebra, Newton, the solver and ``solve_ivp``.
- :mod:`dynamic_predictor.model` -- robot models (Pinocchio, from URDF) and the compiled
  Taylor-mode inverse-dynamics kernel.
- :mod:`dynamic_predictor.reference` -- independent reference simulators (SciPy on
  ``pinocchio.aba``, MuJoCo) used to verify predictions.
- :mod:`dynamic_predictor.ros` -- the ROS 2 node (thin; imports rclpy).

Top-level names are imported lazily so that ``import dynamic_predictor`` stays cheap.
"""

import importlib

__version__ = '0.1.0'

# public name -> module that defines it
_LAZY = {
    'RobotModel': 'dynamic_predictor.model',
    'Predictor': 'dynamic_predictor.predictor',
    'PredictorConfig': 'dynamic_predictor.predictor',
}

__all__ = ['__version__', *_LAZY]


def __getattr__(name):
    """Import the public classes on first use."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    return getattr(importlib.import_module(module), name)
