# SPDX-License-Identifier: Apache-2.0
"""HOP core: Hermite-Obreshkov-Pade multi-derivative / multi-integral ODE solver.

Independent of ROS and of robots.  Layers:

1. :mod:`.jets` - truncated Taylor arithmetic with directional sensitivities;
2. :mod:`.hermite` - exact algebra: Pade coefficients, end-condition maps
   (Eq. 41), the integral-derivative pairing map (Eqs. 36/39), shifts (Eq. 18);
3. :mod:`.newton` - Newton-Raphson on a generic residual callback;
4. :mod:`.hop` / :mod:`.ivp` - the solver object and :func:`solve_ivp`;
   :mod:`.models` defines the residual-model interface used by the step.
"""
from .hermite import pade_coefficients, pade_value
from .hop import HOPMethod, HOPSolver
from .ivp import HOPResult, HOPSolution, solve_ivp
from .jets import Jet, cos, exp, log, sin, sqrt, stack, tanh
from .models import JetFirstOrderModel, JetSecondOrderModel, ResidualModel
from .newton import newton_solve

__all__ = [
    'Jet', 'sin', 'cos', 'exp', 'log', 'tanh', 'sqrt', 'stack',
    'pade_coefficients', 'pade_value', 'newton_solve',
    'HOPMethod', 'HOPSolver', 'HOPResult', 'HOPSolution', 'solve_ivp',
    'ResidualModel', 'JetFirstOrderModel', 'JetSecondOrderModel',
]
