# SPDX-License-Identifier: Apache-2.0
"""Piecewise-polynomial inputs against SciPy's splines and against their own Taylor jets."""
import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from dynamic_predictor.core import Jet
from dynamic_predictor.inputs import CommandSpline, PiecewisePolynomial


@pytest.fixture
def spline():
    x = np.array([0.0, 0.1, 0.25, 0.4])
    return CubicSpline(x, np.sin(np.outer(x, [1.0, 2.0])))


def test_values_and_derivatives_match_scipy(spline):
    pp = PiecewisePolynomial.from_ppoly(spline)
    for t in np.linspace(0.0, 0.4, 17)[:-1]:   # the last break starts the held end
        # same pieces, coefficients copied: agreement to rounding of Horner's rule
        np.testing.assert_allclose(pp(t), spline(t), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(pp.derivative()(t), spline(t, 1), rtol=1e-12, atol=1e-14)
        tc = pp.taylor(t, 3)
        np.testing.assert_allclose(tc[1], spline(t, 1), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(tc[2], spline(t, 2) / 2, rtol=1e-12, atol=1e-13)


def test_end_values_are_held(spline):
    pp = PiecewisePolynomial.from_ppoly(spline)
    np.testing.assert_array_equal(pp(-1.0), pp(0.0))
    np.testing.assert_allclose(pp(7.0), spline(0.4), rtol=1e-14)
    np.testing.assert_array_equal(pp.derivative()(7.0), 0.0)


def test_jet_gives_the_taylor_coefficients(spline):
    pp = PiecewisePolynomial.from_ppoly(spline)
    jet = pp(Jet(np.array([0.2, 1.0, 0.0, 0.0])))
    np.testing.assert_allclose(jet.c, pp.taylor(0.2, 3), rtol=1e-13, atol=1e-15)


def test_breakpoints_and_bad_input(spline):
    pp = PiecewisePolynomial.from_ppoly(spline)
    np.testing.assert_array_equal(pp.breakpoints(0.0, 0.4), [0.1, 0.25])
    with pytest.raises(ValueError, match='strictly increasing'):
        PiecewisePolynomial([0.0, 0.0], np.zeros((1, 1, 1)))
    with pytest.raises(ValueError, match='finite'):
        PiecewisePolynomial([0.0, 1.0], np.full((1, 1, 1), np.nan))


def test_command_spline_tracks_the_derivative():
    q = PiecewisePolynomial([0.0, 1.0], np.array([[[0.0], [2.0], [3.0]]]))   # 2 t + 3 t^2
    cmd = CommandSpline(q, kp=10.0, kd=1.0)
    q_des, v_des, tau_ff, kp, kd = cmd(0.5)
    assert q_des[0] == pytest.approx(1.75) and v_des[0] == pytest.approx(5.0)
    assert tau_ff[0] == 0.0 and kp[0] == 10.0 and kd[0] == 1.0
    assert cmd.torque(0.5, np.array([1.0]), np.array([4.0]))[0] == pytest.approx(8.5)
