# SPDX-License-Identifier: Apache-2.0
"""The compiled prediction engine (``_kernel.Engine``, kernel/engine.hpp) seen from Python.

Every robot prediction runs there, in C++ with the GIL released: HOP steps of the robot
residual (patent US 9,260,147: Hermite polynomials, end conditions of Eq. 41, pairing of
Eqs. 36/39, Newton with LU of Eq. 42, residual series and sensitivities from the Taylor-mode
kernel of Appendix I), a local error estimate for every step from the companion method
``(p + 1, q + 1, g + 1)`` on the same start data, a global estimate propagated through every
step's linearised map, fixed output grids with error-controlled sub-steps and adaptive
steps, inputs as polynomial pieces. This module builds the engine from the exact algebra of
:mod:`dynamic_predictor.core.hermite` (through :class:`~dynamic_predictor.core.HOPMethod`)
and the named constants of :mod:`dynamic_predictor.core.newton` and
:mod:`dynamic_predictor.core.hop`: nothing numerical is defined twice.
"""

import numpy as np

from dynamic_predictor.core import hermite
from dynamic_predictor.core import hop as _hop
from dynamic_predictor.core import newton as _newton
from .config import SERIES_EXTRA_ORDERS

__all__ = ['Engine', 'engine_available']

#: a proposed step increase below this factor keeps the step (its factorisation is reused)
KEEP_STEP_BAND = 1.2
#: Newton stops when its estimated remaining error is below this fraction of the error
#: control's scale (atol + rtol |v| per velocity coefficient), so its accuracy follows the
#: tolerance asked for. The local error estimate sees what Newton leaves (the companion is
#: solved from the base's iterate), so a loose fraction cannot hide an error; 0.03 is the
#: loosest that caused no extra rejected steps on the robot cases of
#: benchmarks/bench_calibration.py (0.2 did), and is Radau's largest Newton tolerance.
NEWTON_TOL = 0.03
#: ... and at most this fraction of the last accepted step's local error norm: what Newton
#: leaves is not in the error estimate, and over many steps far more accurate than the
#: tolerance (small fixed steps) it would dominate. On an RR arm with stiff undamped springs
#: at fixed 39 us steps (local error 0.07 x tolerance) the error was 2.4x its estimate at
#: 0.03 alone, within it at 0.1 x the local error.
NEWTON_LOCAL_FRACTION = 0.1
#: ... but not below this / rtol (scaled units): about 5e3 rounding units of the state, what
#: the iteration can still resolve.
NEWTON_ROUNDING = 1e-12
#: A simplified Newton solve with a kept factorisation stops after its first update when
#: the contraction rate last measured with that factorisation says the rest is below its
#: tolerance (RADAU5's carried rate; Hairer & Wanner, Solving ODEs II, Sec. IV.8); a rate
#: serves at most this many solves before one is measured again. Together with the first
#: iterate's extrapolated correction (what Newton added to the continued guess of the last
#: step of the same size), ur5 with k = 1e4 springs under a 1 kHz held torque at 1 ms steps:
#: 2.0 -> 1.3 Newton iterations per step, the same errors.
NEWTON_CARRIED_RATE_STEPS = 8
#: rad or m: the kept partial series (Newton matrix, and the error propagation's linearised
#: step map) are renewed after the configuration has moved this far (max-norm, summed over
#: steps) since they were taken. Newton's convergence test does not see their age where the
#: mass term dominates the Newton matrix (small steps), the propagated error does: on the
#: double pendulum over 1 s at 1 ms steps the estimate was 2-4x low without a limit. 0.02:
#: on an RR arm with undamped k = 1e6 springs ringing at 2.9e3 rad/s (0.3 rad amplitude) the
#: estimate was 6x low at 0.05 and within 1.5x at 0.02; renewed partials also let Newton
#: stop closer to the root (ur5 free at 5 ms: error 1.2e-7 -> 1.9e-9); 4-28 % more CPU on the
#: solo12 cases of the calibration matrix, none elsewhere.
PARTIALS_DRIFT = 0.02
#: The reported error estimate is at least this fraction of its largest value so far in the
#: prediction. The signed propagated estimate tracks the actual error's sign and phase, but
#: its zero crossings fall near, not at, the actual ones: on the stiff double pendulum with
#: adaptive steps the estimate crossed zero one sample (0.1 s) after the actual error, 4 % of
#: its peak there against an actual error at 56 % of it (13x too small); the estimate's own
#: relative error is of this order, so the floor is too. Where the actual error peaks as the
#: estimate crosses zero, actual/estimated is about 1/floor: at 0.1 the double pendulum with
#: k = 1e4 springs, adaptive at rtol 1e-6 over 2 s, reached 10.1 (the calibration bound is
#: 10); 0.15 keeps such samples near 6.7.
ESTIMATE_FLOOR = 0.15


def _kernel_module():
    from dynamic_predictor.model import kernel as _kmod
    return getattr(_kmod, '_kernel', None)


def engine_available():
    """Return True if the kernel extension is built with the engine."""
    mod = _kernel_module()
    return mod is not None and hasattr(mod, 'Engine')


def methods(config):
    """Return ``(base, companion)`` :class:`~dynamic_predictor.core.HOPMethod` of a config.

    The base is ``(p, q, g)`` with its series cut at ``p + q + 1 + SERIES_EXTRA_ORDERS``;
    the companion ``(p + 1, q + 1, g + 1)`` has the same start rows ``p - g`` and a series
    two orders longer.
    """
    p, q, g = config.p, config.q, config.integrals
    N = p + q + 1 + SERIES_EXTRA_ORDERS
    base = _hop._method(p, q, g, 'second', True, N)
    companion = _hop._method(p + 1, q + 1, g + 1, 'second', True, N + 2)
    return base, companion


class Engine:
    """One compiled engine per predictor (it keeps factorisations by step size)."""

    def __init__(self, model, config):
        mod = _kernel_module()
        if mod is None or not hasattr(mod, 'Engine'):
            raise ImportError('dynamic_predictor.model._kernel is not built with the engine; '
                              'run scripts/build_kernel.sh')
        self.config = config
        base, comp = methods(config)
        self.base, self.companion = base, comp
        constants = dict(
            max_iter=_newton.NEWTON_MAXITER, max_rate=_newton.NEWTON_MAX_RATE,
            first_update_factor=_newton.NEWTON_FIRST_UPDATE_FACTOR,
            carried_rate_steps=NEWTON_CARRIED_RATE_STEPS,
            full_iter_factor=_hop.FULL_NEWTON_ITER_FACTOR,
            recompute_rate=float(config.recompute_rate), lu_key_digits=_hop.LU_KEY_DIGITS,
            safety=_hop.SAFETY, min_factor=_hop.MIN_FACTOR, max_factor=_hop.MAX_FACTOR,
            keep_band=KEEP_STEP_BAND, newton_fail_factor=_hop.NEWTON_FAIL_FACTOR,
            max_sub_levels=int(config.max_sub_levels), break_merge=1e-12,
            t_end_tol=_hop.T_BOUND_TOL, partials_drift=PARTIALS_DRIFT,
            estimate_floor=ESTIMATE_FLOOR, newton_local_fraction=NEWTON_LOCAL_FRACTION,
            newton_rounding=NEWTON_ROUNDING)
        act = np.array([j.idx_v for j in model.joints], dtype=np.int64)
        self._impl = mod.Engine(
            model.nv, base, hermite.shift_matrix(base.D + 1, 1.0), comp,
            hermite.shift_matrix(comp.D + 1, 1.0), constants, model.nq, model.floating_base,
            model._lin_q, model._lin_v, model._cont_q, model._cont_v, act)
        self.newton_tol = NEWTON_TOL

    @property
    def counters(self):
        """Work of every prediction so far."""
        return self._impl.counters

    @property
    def lu_cache_size(self):
        """Number of factorisations kept (by step size)."""
        return self._impl.lu_cache_size

    def clear_lu_cache(self):
        """Forget the kept factorisations."""
        self._impl.clear_lu_cache()

    def run(self, kernel_impl, q0, v0, t0, t1, pieces, step=None, accelerations=True,
            max_steps=1_000_000, error0=None, start_acceleration=True):
        """Predict over ``[t0, t1]``; returns the engine's result dict.

        ``pieces``: :class:`~dynamic_predictor.predictor.inputs.InputPieces`; ``step``:
        the output step (fixed mode) or ``None`` (adaptive, the configuration's);
        ``error0``: the signed error vector (2 nv) the start state already carries (a chained
        prediction continues the previous one's ``error_end``), default zero;
        ``start_acceleration``: False leaves the acceleration at ``t0`` NaN (a one-step
        prediction reads only its end: one mass-matrix solve less).
        """
        cfg = self.config
        adaptive = step is None
        h = step if not adaptive else (cfg.first_step or 0.0)
        return self._impl.predict(
            kernel_impl, q0, v0, float(t0), float(t1), adaptive, float(h),
            float(cfg.max_step or 0.0), float(max(cfg.rtol, 100 * _newton.EPS)),
            float(cfg.atol), float(self.newton_tol), cfg.newton == 'full', pieces.breaks,
            pieces.B, pieces.A, pieces.stiffness, pieces.damping, pieces.kp, pieces.kd,
            pieces.extra, int(max_steps), bool(accelerations), error0, bool(
                adaptive if cfg.dense_control is None else cfg.dense_control),
            float(cfg.max_error), bool(cfg.error_control), bool(start_acceleration))

    def run_rows(self, kernel_impl, Q0, V0, T0, DT, pieces):
        """One output step of ``DT[i]`` from every row ``(Q0[i], V0[i])`` at ``T0[i]``.

        All rows in one call (the GIL released), on the shared input ``pieces`` (which must
        cover every row's span and carry no callable); a dict of per-row arrays.
        """
        cfg = self.config
        return self._impl.predict_rows(
            kernel_impl, np.ascontiguousarray(Q0, dtype=float),
            np.ascontiguousarray(V0, dtype=float), np.ascontiguousarray(T0, dtype=float),
            np.ascontiguousarray(DT, dtype=float), float(max(cfg.rtol, 100 * _newton.EPS)),
            float(cfg.atol), float(self.newton_tol), cfg.newton == 'full', pieces.breaks,
            pieces.B, pieces.A, pieces.stiffness, pieces.damping, pieces.kp, pieces.kd,
            float(cfg.max_error), bool(cfg.error_control))
