# SPDX-License-Identifier: Apache-2.0
"""Standard stiff test problems, written once for floats, arrays and jets.

Each right-hand side returns a list, so it works with
:func:`dynamic_predictor.core.solve_ivp` and (through :func:`as_array_fun`)
with :func:`scipy.integrate.solve_ivp`.

References
----------
.. [1] E. Hairer, G. Wanner, "Solving Ordinary Differential Equations II",
       2nd ed., Springer, 1996, Sec. IV.10 (VDPOL, ROBER, HIRES).
.. [2] F. Mazzia, C. Magherini, "Test Set for Initial Value Problem Solvers",
       release 2.4, Univ. of Bari, 2008 (HIRES data).
"""
from dataclasses import dataclass, field

import numpy as np

__all__ = ['Problem', 'van_der_pol', 'robertson', 'hires', 'as_array_fun', 'PROBLEMS']


@dataclass
class Problem:
    """An initial value problem ``dy/dt = fun(t, y)``, ``y(t_span[0]) = y0``."""

    name: str
    fun: object
    t_span: tuple
    y0: np.ndarray
    atol_scale: np.ndarray = field(default=None)


def van_der_pol(mu):
    """Van der Pol oscillator in the scaled form ``y2' = mu ((1 - y1**2) y2 - y1)`` ([1]_)."""
    def fun(t, y):
        return [y[1], mu * ((1 - y[0] ** 2) * y[1] - y[0])]
    return Problem(f'vdp_mu{mu:.0e}', fun, (0.0, 2.0), np.array([2.0, -2.0 / 3.0]))


def robertson(t_end=40.0):
    """Robertson's chemical kinetics (ROBER, [1]_)."""
    def fun(t, y):
        return [-0.04 * y[0] + 1e4 * y[1] * y[2],
                0.04 * y[0] - 1e4 * y[1] * y[2] - 3e7 * y[1] ** 2,
                3e7 * y[1] ** 2]
    return Problem('rober', fun, (0.0, t_end), np.array([1.0, 0.0, 0.0]),
                   atol_scale=np.array([1.0, 1e-4, 1.0]))


def hires():
    """High Irradiance RESponse (HIRES, [1]_, [2]_), 8 equations on ``[0, 321.8122]``."""
    def fun(t, y):
        r = 280.0 * y[5] * y[7]
        return [-1.71 * y[0] + 0.43 * y[1] + 8.32 * y[2] + 0.0007,
                1.71 * y[0] - 8.75 * y[1],
                -10.03 * y[2] + 0.43 * y[3] + 0.035 * y[4],
                8.32 * y[1] + 1.71 * y[2] - 1.12 * y[3],
                -1.745 * y[4] + 0.43 * y[5] + 0.43 * y[6],
                -r + 0.69 * y[3] + 1.71 * y[4] - 0.43 * y[5] + 0.69 * y[6],
                r - 1.81 * y[6],
                -r + 1.81 * y[6]]
    y0 = np.array([1.0, 0, 0, 0, 0, 0, 0, 0.0057])
    return Problem('hires', fun, (0.0, 321.8122), y0)


def as_array_fun(fun):
    """Wrap a list-returning right-hand side for SciPy (returns an ndarray)."""
    def f(t, y):
        return np.array(fun(t, y), dtype=float)
    return f


def PROBLEMS():
    """Return the stiff benchmark set used by the tests and the benchmark script."""
    return [van_der_pol(1e3), van_der_pol(1e6), robertson(), hires()]
