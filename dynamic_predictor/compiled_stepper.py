# SPDX-License-Identifier: Apache-2.0
"""The compiled fixed-step HOP stepper (``_kernel.HopStepper``, kernel/hop_stepper.hpp).

It runs the fixed-step path of :class:`dynamic_predictor.core.HOPSolver` on the robot residual
of :class:`dynamic_predictor.predictor._RobotResidual` -- second order, integral-derivative
pairing (patent US 9,260,147 Eqs. 36/39), end conditions of Eq. 41, exact Jacobian from the
kernel's partial series (Appendix I), simplified Newton with the factorisation reused across
steps and predictions (Eq. 42; cached LU -> fresh LU -> exact Newton), start data and guess
continued by Eq. 18 -- for a whole input segment in C++, with the GIL released.

Nothing numerical is defined twice: the method's matrices (``L``, ``M``, the ``C``
tensors, the shift matrix's binomial table) come from the Python
:class:`~dynamic_predictor.core.hop.HOPMethod` (exact, :mod:`dynamic_predictor.core.hermite`),
Newton's constants from :mod:`dynamic_predictor.core.newton` and
:mod:`dynamic_predictor.core.hop`, and the first step of every run (its size, start data --
including the inverse start procedure for ``p - g > 0`` -- and guess) from
:meth:`HOPSolver.next_fixed_step`. The solver object keeps the state between runs
(:meth:`HOPSolver.adopt_fixed_steps`), so restarts at input breakpoints are the Python ones.
"""

import numpy as np

from dynamic_predictor.core import hermite
from dynamic_predictor.core import hop as _hop
from dynamic_predictor.core import newton as _newton

__all__ = ['CompiledStepper', 'compiled_available', 'ineligibility']

STEP_LIMIT_MARGIN = 2   # steps beyond ceil(remaining / h) before a run is declared runaway


def _kernel_module():
    from dynamic_predictor.model import kernel as _kmod
    return getattr(_kmod, '_kernel', None)


def compiled_available():
    """Return True if the kernel extension is built with the compiled stepper."""
    mod = _kernel_module()
    return mod is not None and hasattr(mod, 'HopStepper')


def ineligibility(config, model=None, inputs=None):
    """Why the compiled stepper cannot run this prediction, or ``None`` if it can.

    Needs fixed steps, the exact Jacobian, pairing, inputs that are piecewise constant over
    each input segment (then the applied torque ``B`` is one constant row per segment) and
    the built extension. A contact model needs nothing more: the contact terms are part of
    the kernel's residual and partial series that the stepper calls.
    """
    if config.step is None:
        return 'adaptive steps (config.step is None)'
    if config.jacobian != 'exact':
        return f"jacobian={config.jacobian!r} (needs 'exact')"
    if not config.pairing:
        return 'pairing=False'
    if inputs is not None and inputs._piecewise_key(0.0) is None:
        return 'inputs are not piecewise constant (a callable torque or FunctionCommand)'
    if not compiled_available():
        return 'the kernel extension has no HopStepper (rebuild: scripts/build_kernel.sh)'
    return None


class CompiledStepper:
    """One compiled stepper per predictor configuration (it owns the LU cache by step size).

    Parameters
    ----------
    method : HOPMethod
        Second-order method with pairing (the solver's ``method``).
    nv : int
        Number of chart coordinates.
    """

    def __init__(self, method, nv, recompute_rate=_hop.RECOMPUTE_RATE):
        if method.kind != 'second' or not method.pairing:
            raise ValueError('the compiled stepper needs a second-order method with pairing')
        self.method = method
        self.nv = nv
        self._impl = _kernel_module().HopStepper(
            nv, method.p, method.q, method.g, method.pp, method.D, method.L, method.M,
            method.C_y_pair,
            method.C_sel, method.C_a, hermite.shift_matrix(method.D + 1, 1.0),
            max_iter=_newton.NEWTON_MAXITER, max_rate=_newton.NEWTON_MAX_RATE,
            first_update_factor=_newton.NEWTON_FIRST_UPDATE_FACTOR,
            full_iter_factor=_hop.FULL_NEWTON_ITER_FACTOR,
            recompute_rate=float(recompute_rate),
            lu_keep=np.asarray(_hop.LU_CACHE_KEEP_FACTORS, dtype=float),
            last_step_tol=_hop.FIXED_LAST_STEP_TOL, t_bound_tol=_hop.T_BOUND_TOL,
            lu_key_digits=_hop.LU_KEY_DIGITS)

    @property
    def counters(self):
        """Work of every run so far (same keys as ``Trajectory.info``)."""
        return self._impl.counters

    @property
    def lu_cache_size(self):
        """Number of factorisations kept (by step size) for the next run."""
        return self._impl.lu_cache_size

    def clear_lu_cache(self):
        """Forget the kept factorisations."""
        self._impl.clear_lu_cache()

    def set_chart_layout(self, model):
        """Give the compiled stepper ``model``'s chart layout (for ``_impl.run_step``).

        ``run_step`` (one fixed step, :meth:`Predictor.predict_step`) maps the step's end to
        Pinocchio's ``(q, v, a)`` in C++ with :meth:`RobotModel.chart_to_pin`'s conventions
        and computes the inputs on the actuated joints (``model.joints``); the joints of a
        model are fixed after construction, so this is set once.
        """
        self._impl.set_chart_layout(model.nq, model.floating_base, model._lin_q,
                                    model._lin_v, model._cont_q, model._cont_v,
                                    np.array([j.idx_v for j in model.joints], dtype=int))

    def advance(self, solver, kernel, q_centre, B, stiffness, damping, max_chart_angle=None,
                defer_failure=False):
        """Run ``solver`` (fixed steps) to its ``t_bound`` or to an early stop.

        ``kernel``: the :class:`~dynamic_predictor.model.TaylorKernel` (its chart is centred on
        ``q_centre``); ``B`` (1, nv): the segment's applied-torque coefficients;
        ``stiffness``, ``damping`` (nv): the model's feedback terms; ``max_chart_angle``:
        stop after a step (not the last) whose ``max |y[3:6]|`` exceeds it (free-flyer chart
        re-centring), ``None`` for no check. The solver adopts the accepted steps; returns the
        run's dict (``status`` 'finished', 'recentre' or 'failed', ``t0``, ``h``, ``coeffs``
        (steps, D+1, 2 nv), ``message`` and the counters). ``defer_failure``: a failed solve
        leaves the solver running at the start of the failed step (status 'failed' in the
        returned dict only), for the caller to retry that step (``solver.step(split_only=True)``).
        """
        impl = _fresh_impl(kernel)
        h, (Yf, Vf), guess = solver.next_fixed_step()
        remaining = solver.t_bound - solver.t
        max_steps = int(np.ceil(remaining / solver.fixed_step)) + STEP_LIMIT_MARGIN
        out = self._impl.run(
            impl, q_centre, stiffness, damping, B, solver.t, solver.t_bound,
            solver.fixed_step, h, Yf, Vf, guess, solver.y, float(np.min(solver.rtol)),
            solver.atol, solver.newton_tol, solver.newton_full, max_chart_angle, max_steps)
        status = out['status']
        message = out['message'] if status == 'failed' else None
        if status == 'step_limit':   # cannot happen with the step rule; never silently
            message = f'compiled stepper exceeded {max_steps} steps at t={out["t"]:.6g}'
            out['status'], out['message'] = 'failed', message
        n_steps = out['steps']
        solver.adopt_fixed_steps(out['t'], out['y'], out['h'][-1] if n_steps else None,
                                 out['coeffs'][-1] if n_steps else None, n_steps, out,
                                 None if defer_failure and status == 'failed' else message)
        return out


def _fresh_impl(kernel):
    """Return the compiled object of a TaylorKernel, synchronised with its model.

    Rebuilt if the model's inertias changed, the contact re-sent if it changed (what
    ``TaylorKernel.residual`` does at every call).
    """
    kernel._sync()
    return kernel._impl
