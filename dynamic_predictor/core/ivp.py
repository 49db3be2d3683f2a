# SPDX-License-Identifier: Apache-2.0
"""SciPy-shaped convenience front end: :func:`solve_ivp` for the HOP solver."""
import numpy as np

from .hop import HOPSolver
from .models import JetFirstOrderModel, JetSecondOrderModel, ResidualModel

__all__ = ['solve_ivp', 'HOPResult', 'HOPSolution']


class HOPSolution:
    """Piecewise dense output: the Hermite polynomial of every step.

    ``sol(t)`` returns shape ``(m,)`` for scalar ``t`` and ``(m, len(t))`` for
    arrays, like SciPy's ``OdeSolution``.
    """

    def __init__(self, segments):
        self.segments = list(segments)
        self.ts = np.array([s.t0 for s in self.segments] +
                           [self.segments[-1].t0 + self.segments[-1].h]) if segments else None

    def __call__(self, t):
        """Evaluate the dense output at ``t`` (scalar or array)."""
        t = np.asarray(t, dtype=float)
        if t.ndim == 0:
            i = int(np.clip(np.searchsorted(self.ts, t, side='right') - 1,
                            0, len(self.segments) - 1))
            return self.segments[i](t)
        idx = np.clip(np.searchsorted(self.ts, t, side='right') - 1, 0,
                      len(self.segments) - 1)
        m = self.segments[0].coeffs.shape[1]
        out = np.empty((m, t.size))
        for i in np.unique(idx):
            sel = idx == i
            out[:, sel] = self.segments[i](t[sel])
        return out


class HOPResult(dict):
    """Result of :func:`solve_ivp` (attribute access like SciPy's ``OdeResult``).

    Attributes: ``t``, ``y`` (shape ``(m, len(t))``), ``sol``, ``success``,
    ``status`` (0 finished, -1 failed), ``message``, and work counters
    ``nfev`` (residual-model evaluations), ``njev`` (those with
    sensitivities), ``nlu``, ``nnewton`` (Newton iterations), ``nsteps``,
    ``nrejected``, ``nfailed`` (failed Newton solves).
    """

    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError as exc:
            raise AttributeError(name) from exc

    def __repr__(self):
        keys = ['success', 'status', 'message', 'nsteps', 'nrejected', 'nfev', 'njev',
                'nlu', 'nnewton', 'nfailed']
        return 'HOPResult(' + ', '.join(f'{k}={self.get(k)!r}' for k in keys) + ')'


def solve_ivp(fun, t_span, y0, p=2, q=3, integrals=0, step=None, rtol=1e-6, atol=1e-9,
              form='first', pairing=True, t_eval=None, args=(), N=None,
              newton='simplified', first_step=None, max_step=np.inf, reuse_lu=None):
    """Solve an initial value problem with the HOP method of US 9,260,147.

    Parameters
    ----------
    fun : callable or ResidualModel
        ``form='first'``: ``fun(t, y, *args)`` returns ``dy/dt`` (a list/tuple or
        array; written with ordinary arithmetic and :mod:`~dynamic_predictor.core.jets`
        functions, so it also works on jets).  ``form='second'``:
        ``fun(t, y, v, a, *args)`` returns the residual ``E`` of the implicit
        system ``E(t, y, v, a) = 0`` with ``dy/dt = v``, ``a = dv/dt``.  A
        :class:`~dynamic_predictor.core.models.ResidualModel` is used as is.
    t_span : (float, float)
        Integration interval.
    y0 : array_like
        Initial state (``form='second'``: ``[y0, v0]``).
    p, q, integrals : int
        Pade order ``(p, q)`` and number of integrations ``g`` (0..p).
    step : float, optional
        Fixed step size; ``None`` means adaptive with ``rtol``/``atol``.
    rtol, atol : float or array_like
        Tolerances (also used for Newton's convergence test).
    form : {'first', 'second'}
    pairing : bool
        Integral-derivative pairing (second-order form).
    t_eval : array_like, optional
        Times at which to report the solution (from the dense output).
    args : tuple
        Extra arguments for ``fun``.
    N : int, optional
        Truncation order of the residual Taylor series (default ``p + q + 1``).
    newton : {'simplified', 'full'}
    first_step, max_step : float, optional
    reuse_lu : bool, optional
        See :class:`~dynamic_predictor.core.hop.HOPSolver`.

    Returns
    -------
    HOPResult
        ``success`` is false (and the state is not advanced) if a Newton solve
        failed; ``message`` says why.  ``sol`` is the piecewise Hermite
        polynomial; for ``integrals > 0`` it has degree ``p - g + q`` and is
        less accurate between step ends than at them.
    """
    y0 = np.atleast_1d(np.asarray(y0, dtype=float))
    t0, tf = map(float, t_span)
    if isinstance(fun, ResidualModel) or hasattr(fun, 'evaluate'):
        model = fun
    elif form == 'first':
        model = JetFirstOrderModel(fun, y0.size, args)
    elif form == 'second':
        if y0.size % 2:
            raise ValueError("form='second' needs y0 = [positions, velocities]")
        model = JetSecondOrderModel(fun, y0.size // 2, args)
    else:
        raise ValueError("form must be 'first' or 'second'")
    solver = HOPSolver(model, t0, y0, tf, p=p, q=q, integrals=integrals, step=step,
                       rtol=rtol, atol=atol, pairing=pairing, N=N, newton=newton,
                       first_step=first_step, max_step=max_step, reuse_lu=reuse_lu)
    ts = [solver.t]
    ys = [solver.y.copy()]
    while solver.status == 'running':
        msg = solver.step()
        if msg is not None:
            break
        ts.append(solver.t)
        ys.append(solver.y.copy())
    success = solver.status == 'finished'
    sol = HOPSolution(solver.segments) if solver.segments else None
    t_arr = np.array(ts)
    y_arr = np.array(ys).T
    if t_eval is not None and sol is not None:
        t_eval = np.asarray(t_eval, dtype=float)
        t_eval = t_eval[t_eval <= solver.t + 1e-12 * max(1.0, abs(solver.t))]
        t_arr = t_eval
        y_arr = sol(t_eval)
    return HOPResult(
        t=t_arr, y=y_arr, sol=sol, success=success, status=0 if success else -1,
        message=solver.message, nfev=solver.nfev, njev=solver.njev, nlu=solver.nlu,
        nnewton=solver.nnewton, nsteps=solver.nsteps, nrejected=solver.nrejected,
        nfailed=solver.nfailed, solver=solver)
