# SPDX-License-Identifier: Apache-2.0
"""Residual models: the interface between the HOP step and a system's equations.

The HOP step (:mod:`dynamic_predictor.core.hop`) never evaluates a right-hand
side itself.  It asks a *residual model* for truncated Taylor series, in the
step's scaled time ``tau = (t - t0)/h``, of a pointwise function of the
trajectory, together with the Taylor series of that function's partial
derivatives ("generators").  Because the function is pointwise in time, the
exact sensitivity of output coefficient ``m`` to argument coefficient ``l`` is
the generator's coefficient ``m - l`` (chain rule for series composition), so
the whole coefficient Jacobian is block lower-triangular Toeplitz and is fixed
by ``K`` blocks per argument.

Interface (duck-typed; see :class:`ResidualModel`)
--------------------------------------------------
``model.kind``
    ``'first'`` for ``dY/dt = F(t, Y)``: one argument ``Y``, output ``F``.
    ``'second'`` for the implicit second-order form ``E(t, y, v, a) = 0`` with
    ``dy/dt = v`` and ``a = dv/dt`` (inverse-dynamics form
    ``E = M(y) a + h(y, v) - tau(t)``): arguments ``(Y, V, A)``, output ``E``.
``model.n``
    Dimension of ``Y`` (and of ``V``, ``A``, ``E`` for ``'second'``).
``model.evaluate(t0, h, args, jac)``
    ``args``: tuple of arrays ``(K, n)``, the scaled Taylor coefficients
    ``xhat[k] = x[k] h**k`` of each argument.  Returns ``(out, gens)`` with
    ``out`` of shape ``(K, n)``, the scaled coefficients of ``F`` (or ``E``)
    truncated to the same ``K``, and, if ``jac`` is true, ``gens``: a tuple
    with one array ``(K, n, n)`` per argument, ``gens[a][r, i, j]`` the scaled
    coefficient ``r`` of ``d out_i / d arg_j`` — equivalently
    ``d out[m, i] / d args[a][m - r, j]`` for every ``m >= r``.  If ``jac`` is
    false, ``gens`` is ``None``.

The robot predictor implements the same ``evaluate`` with a compiled
Taylor-mode inverse-dynamics kernel; :class:`JetFirstOrderModel` and
:class:`JetSecondOrderModel` implement it for Python callables written with
:mod:`dynamic_predictor.core.jets`.
"""
import numpy as np

from .jets import Jet, as_jet, stack

__all__ = ['ResidualModel', 'JetFirstOrderModel', 'JetSecondOrderModel']


class ResidualModel:
    """Base class documenting the residual-model interface (see module docstring)."""

    kind = 'first'
    n = 0

    def evaluate(self, t0, h, args, jac):  # pragma: no cover - interface only
        """Return ``(out, gens)`` (see module docstring)."""
        raise NotImplementedError


def _as_output(value, K, n):
    """Convert a user function's return value to a Jet of shape ``(n,)``."""
    if isinstance(value, (list, tuple)):
        value = stack(list(value))
    if not isinstance(value, Jet):
        value = as_jet(np.asarray(value, dtype=float), K)
    if value.shape != (n,):
        value = Jet(np.broadcast_to(value.c, (K, n)),
                    None if value.d is None else np.broadcast_to(value.d, (K, value.nd, n)))
    return value


class _JetModel(ResidualModel):
    n_args = 1

    def __init__(self, fun, n, args=()):
        self.fun = fun
        self.n = n
        self.extra_args = tuple(args)

    def evaluate(self, t0, h, args, jac):
        """Evaluate ``fun`` on jets; tangents seeded at order 0, one per component."""
        K = args[0].shape[0]
        n = self.n
        t = Jet(np.zeros(K))
        t.c[0] = t0
        if K > 1:
            t.c[1] = h
        nd = self.n_args * n if jac else 0
        jets = []
        for a, x in enumerate(args):
            d = None
            if jac:
                d = np.zeros((K, nd, n))
                d[0, a * n + np.arange(n), np.arange(n)] = 1.0
            jets.append(Jet(np.array(x, dtype=float), d))
        out = _as_output(self.fun(t, *jets, *self.extra_args), K, n)
        if not jac:
            return out.c, None
        d = out.d if out.d is not None else np.zeros((K, nd, n))
        # d[r, a*n + j, i] -> gens[a][r, i, j]
        gens = tuple(np.transpose(d[:, a * n:(a + 1) * n, :], (0, 2, 1))
                     for a in range(self.n_args))
        return out.c, gens


class JetFirstOrderModel(_JetModel):
    """Residual model for ``dy/dt = fun(t, y)`` written with jets-compatible code.

    ``fun(t, y, *args)`` receives jets for ``t`` and ``y`` and returns the
    right-hand side (a Jet, or a list/tuple of jets and numbers).
    """

    kind = 'first'
    n_args = 1


class JetSecondOrderModel(_JetModel):
    """Residual model for the implicit form ``fun(t, y, v, a, *args) = 0``, ``dy/dt = v``."""

    kind = 'second'
    n_args = 3
