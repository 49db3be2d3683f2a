# SPDX-License-Identifier: Apache-2.0
"""Method settings of a :class:`~dynamic_predictor.predictor.Predictor`."""

from dataclasses import dataclass
import math

from dynamic_predictor.core.hop import RECOMPUTE_RATE

__all__ = ['PredictorConfig', 'SERIES_EXTRA_ORDERS']

#: Orders of the residual's Taylor series beyond the method's own ``p + q + 1``. The end
#: conditions read the series up to ``N``; what a cut at ``p + q + 1`` drops dominated the
#: local error on robot problems (measured: step-doubling estimates 80x too small, adaptive
#: runs 100-1000x above tolerance), two more orders make the tail at least an order below the
#: method's error at the step sizes the error control accepts (the companion estimate reads
#: two orders further still and so sees what remains).
SERIES_EXTRA_ORDERS = 2


@dataclass
class PredictorConfig:
    """Method settings of a :class:`~dynamic_predictor.predictor.Predictor`.

    Parameters
    ----------
    p, q : int
        Orders of the Hermite polynomial / Pade approximant; ``q = p + 1`` or ``p + 2`` is
        A- and L-stable.
    integrals : int or None
        Number of integrations ``g`` (0: multi-derivative, ``p``: multi-integral). ``None``
        means ``p``: the multi-integral method needs no start derivatives, stays accurate on
        stiff joints where the multi-derivative one loses precision (patent Sec. 2.2), and
        its end conditions contain the residual's integral, so the impulse-momentum balance
        of a floating base holds over every step. ``g = 0`` on a floating base is allowed
        but warned about: its steps are checked by the error estimate only.
    step : float or None
        Fixed output step in seconds (control loops): outputs at ``t0 + k step``; a step
        whose estimated local error exceeds the tolerance is taken as 2, 4, ... equal
        sub-steps (``Trajectory.info['split_steps']``). ``None`` selects adaptive steps.
    rtol, atol : float
        Tolerances of the local error estimate (both modes): a step is accepted when the
        root-mean-square of ``error / (atol + rtol |state|)`` over positions and velocities
        at its end is at most 1. Newton's convergence test is a fraction of the same scale.
    dense_control : bool or None
        Also test the error at each step's mid-point (the dense output between step ends,
        of lower order for ``g = p``, patent Sec. 2.2). ``None``: with adaptive steps (whose
        output is the dense polynomial) but not with fixed steps (outputs on the grid). The
        dense output's estimate (``Trajectory.error_at``) is reported either way.
    newton : {'simplified', 'full'}
        Reuse factorisations across steps and predictions, or re-factor at every iteration.
    recompute_rate : float
        Simplified Newton drops a cached factorisation when a solve needed more than two
        iterations at a convergence rate above this (SciPy's Radau rule, 1e-3). The node
        uses 1e-2: its one-step predictions start from a zero guess, so their rate reflects
        the guess more than a stale matrix.
    max_sub_levels : int
        Fixed steps: at most ``2**max_sub_levels`` sub-steps per output step. A sub-step
        still above tolerance at that level ends the prediction (``success`` False, the
        outputs so far kept): outside its asymptotic range the local estimate, and so the
        prediction's error, is not known.
    error_control : bool
        Fixed steps: sub-steps and the accuracy test above (default). False takes plain
        steps of ``step`` whatever their local error -- the method itself, e.g. to measure
        its order; the estimate is still computed and reported.
    max_step : float or None
        Adaptive steps: largest step (None: the horizon).
    first_step : float or None
        Adaptive steps: first step size (None: ``min(1 ms, horizon)``).
    max_error : float
        Largest estimated position error (max-norm over ``pinocchio.difference``, rad or m)
        a prediction may publish: it stops before the first output whose estimate exceeds
        this, with ``success`` False and the reason in ``message``. The default 1.0 is where
        a linearised error estimate stops meaning anything (and no controller can use the
        state); ``math.inf`` publishes whatever the estimate says.
    """

    p: int = 2
    q: int = 3
    integrals: int | None = None
    step: float | None = 0.005
    rtol: float = 1e-6
    atol: float = 1e-8
    newton: str = 'simplified'
    recompute_rate: float = RECOMPUTE_RATE
    max_sub_levels: int = 10
    max_step: float | None = None
    first_step: float | None = None
    dense_control: bool | None = None
    max_error: float = 1.0
    error_control: bool = True

    def __post_init__(self):
        if self.integrals is None:
            self.integrals = self.p
        if not (self.p >= 0 and self.q >= 1 and 0 <= self.integrals <= self.p):
            raise ValueError('need p >= 0, q >= 1 and 0 <= integrals <= p')
        for name in ('step', 'max_step', 'first_step'):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be positive (or None)')
        for name in ('rtol', 'atol'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be positive')
        if self.newton not in ('simplified', 'full'):
            raise ValueError("newton must be 'simplified' or 'full'")
        if not (math.isfinite(self.recompute_rate) and self.recompute_rate > 0):
            raise ValueError('recompute_rate must be positive')
        if not (self.max_error > 0):
            raise ValueError('max_error must be positive (math.inf: no limit)')
        if not (isinstance(self.max_sub_levels, int) and 0 <= self.max_sub_levels <= 12):
            raise ValueError('max_sub_levels must be an integer in [0, 12]')
