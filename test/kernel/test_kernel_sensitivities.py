# SPDX-License-Identifier: Apache-2.0
"""Exact sensitivities dE[k]/dX[j], dE[k]/dV[j] and the frozen alternative.

The exact sensitivities are checked against central finite differences of the residual
coefficients (which are themselves checked against an independent exact computation in
test_kernel_residual.py) and against finite differences of the independent numpy reference.
"""

import numpy as np
import pytest

from dynamic_predictor.model import RobotModel, TaylorKernel, dense_sensitivities
from test_kernel_taylor_reference import reference_residual


def _setup(name, N, seed):
    rng = np.random.default_rng(seed)
    model = RobotModel.from_config(name)
    names = model.joint_names
    model.set_joint_spring(names[0], stiffness=500.0, damping=3.0, rest_position=0.2)
    model.set_actuator(names[-1], kp=80.0, kd=4.0)
    kern = TaylorKernel(model)
    q0, _, _ = model.random_state(rng)
    X = np.zeros((N + 1, model.nv))
    X[1:] = 0.5 * rng.normal(size=(N, model.nv))
    V = 0.5 * rng.normal(size=(N + 1, model.nv))
    return model, kern, q0, X, V


@pytest.mark.parametrize("name", ["rr_manipulator", "ur5", "solo12"])
def test_exact_sensitivities_against_finite_differences(name):
    N, K = 4, 5
    model, kern, q0, X, V = _setup(name, N, 20)
    E, P = kern.residual_and_partials(q0, X, V, order=K)
    assert np.array_equal(E, kern.residual(q0, X, V, order=K))  # same sweep, same numbers
    dX, dV = dense_sensitivities(P, N + 1, N + 1)
    # central differences with h = 1e-6: truncation h^2 |E'''| ~ 1e-12 |E|, round-off
    # eps |E| / h ~ 2e-10 |E|; the bound 1e-7 relative to max(1, |dE|) leaves a 100x margin
    # over the measured worst case (~1e-9) and is far below every nonzero sensitivity.
    h = 1e-6
    worst = 0.0
    for which, C, D in (("X", X, dX), ("V", V, dV)):
        for j in range(1 if which == "X" else 0, N + 1):
            for i in range(model.nv):
                Cp, Cm = C.copy(), C.copy()
                Cp[j, i] += h
                Cm[j, i] -= h
                if which == "X":
                    fd = (kern.residual(q0, Cp, V, order=K) - kern.residual(q0, Cm, V, order=K))
                else:
                    fd = (kern.residual(q0, X, Cp, order=K) - kern.residual(q0, X, Cm, order=K))
                fd /= 2 * h
                err = np.max(np.abs(fd - D[:, :, j, i])) / max(1.0, np.max(np.abs(fd)))
                worst = max(worst, err)
    assert worst <= 1e-7


def test_sensitivities_against_reference_finite_differences():
    """Directional derivative of the independent reference equals the kernel's partials."""
    N, K = 4, 6
    model, kern, q0, X, V = _setup("solo12", N, 21)
    model.stiffness[:] = 0.0
    model.damping[:] = 0.0
    model.kp[:] = 0.0
    model.kd[:] = 0.0
    _, P = kern.residual_and_partials(q0, X, V, order=K)
    dX, dV = dense_sensitivities(P, N + 1, N + 1)
    rng = np.random.default_rng(22)
    dirX = np.zeros_like(X)
    dirX[1:] = rng.normal(size=(N, model.nv))
    dirV = rng.normal(size=V.shape)
    h = 1e-5
    fd = (reference_residual(model.pin_model, q0, X + h * dirX, V + h * dirV, K)
          - reference_residual(model.pin_model, q0, X - h * dirX, V - h * dirV, K)) / (2 * h)
    lin = np.einsum("kijl,jl->ki", dX, dirX) + np.einsum("kijl,jl->ki", dV, dirV)
    # central differences, h = 1e-5: truncation ~h^2 |d3E| ~ 1e-10, round-off eps|E|/h ~ 1e-10
    for k in range(K + 1):
        scale = max(1.0, np.max(np.abs(fd[k])))
        assert np.max(np.abs(fd[k] - lin[k])) <= 1e-7 * scale, k


def test_toeplitz_structure_and_causality():
    """E[k] does not depend on X[j] for j > k nor on V[j] for j > k + 1 (exact zeros)."""
    N, K = 6, 3
    model, kern, q0, X, V = _setup("ur5", N, 23)
    base = kern.residual(q0, X, V, order=K)
    for k in range(K + 1):
        Xp = X.copy()
        Xp[k + 1:] += 1.0
        Vp = V.copy()
        Vp[k + 2:] += 1.0
        assert np.array_equal(kern.residual(q0, Xp, Vp, order=K)[k], base[k])
    _, P = kern.residual_and_partials(q0, X, V, order=K)
    dX, dV = dense_sensitivities(P, N + 1, N + 1)
    assert np.all(dX[:, :, 0, :] == P.dq)  # X[0] acts like a constant chart offset
    for k in range(K + 1):
        assert np.all(dX[k, :, k + 1:, :] == 0.0)
        assert np.all(dV[k, :, k + 2:, :] == 0.0)
        # dE[k]/dV[k+1] = (k+1) M(q0): the leading block is the mass matrix
        assert np.allclose(dV[k, :, k + 1, :], (k + 1) * P.da[0], rtol=0, atol=0)


@pytest.mark.parametrize("name", ["rr_manipulator", "ur5", "solo12", "go2"])
def test_frozen_equals_exact_leading_blocks(name):
    """One computeRNEADerivatives (+ chart terms for a free-flyer) = the exact k = 0 blocks."""
    model, kern, q0, X, V = _setup(name, 3, 24)
    _, P = kern.residual_and_partials(q0, X, V, order=3)
    dq, dv, da = kern.frozen_partials(q0, V[0], V[1])
    # Pinocchio's analytic derivatives vs the kernel's tangents: round-off only (measured
    # <= 1e-14 relative); a missing chart term would be O(1) (e.g. 17 N m/rad on solo12)
    for A, B in ((dq, P.dq[0]), (dv, P.dv[0]), (da, P.da[0])):
        assert np.max(np.abs(A - B)) <= 1e-12 * max(1.0, np.max(np.abs(B)))
    # the same from Pinocchio's state at the step start
    q, v, a = model.chart_to_pin(q0, np.zeros(model.nv), V[0], V[1])
    for A, B in zip(kern.frozen_partials(q, v, a, pinocchio_state=True), (dq, dv, da)):
        assert np.max(np.abs(A - B)) <= 1e-12 * max(1.0, np.max(np.abs(B)))
