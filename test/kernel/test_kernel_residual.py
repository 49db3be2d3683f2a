# SPDX-License-Identifier: Apache-2.0
"""Residual Taylor coefficients of the compiled kernel.

Checked against (1) ``pin.rnea`` plus the spring/damper/actuator torques at order 0,
(2) finite differences in time of ``pin.rnea`` along the same polynomial trajectory on the
configuration manifold at orders 1-3, and (3) the independent exact numpy Taylor computation
of ``test_kernel_taylor_reference.py`` at every order.
"""

import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor.model import RobotModel, TaylorKernel
from test_kernel_taylor_reference import reference_residual

ALL = ["rr_manipulator", "double_pendulum", "ur5", "solo12", "go2", "talos"]


def _with_compliance(model, rng):
    """Springs, dampers, actuators on a few joints (stiff up to 1e6 N m/rad)."""
    names = model.joint_names
    model.set_joint_spring(names[0], stiffness=1e6, damping=50.0, rest_position=0.1)
    if len(names) > 1:
        model.set_joint_spring(names[1], stiffness=30.0, damping=0.5, rest_position=-0.2)
        model.set_actuator(names[-1], kp=200.0, kd=5.0)
    return model


def _random_poly(model, rng, N, scale=0.5):
    X = np.zeros((N + 1, model.nv))
    X[1:] = scale * rng.normal(size=(N, model.nv))
    V = scale * rng.normal(size=(N + 1, model.nv))
    return X, V


@pytest.mark.parametrize("name", ALL)
def test_order0_equals_pin_rnea_plus_compliance(name):
    rng = np.random.default_rng(10)
    model = _with_compliance(RobotModel.from_config(name), rng)
    kern = TaylorKernel(model)
    worst = 0.0
    for _ in range(5):
        q, v, a = model.random_state(rng)
        q_des, v_des, tau_ff, tau_ext = (rng.normal(size=model.nv) for _ in range(4))
        _, xd, xdd = model.pin_to_chart(q, q, v, a)
        B = model.applied_torque_coefficients(0, tau_ff=tau_ff, q_des=q_des, v_des=v_des,
                                              tau_ext=tau_ext)
        E = kern.residual(q, np.zeros((1, model.nv)), np.vstack([xd, xdd]), B, order=0)
        ref = model.residual(q, v, a, q_des=q_des, v_des=v_des, tau_ff=tau_ff, tau_ext=tau_ext)
        scale = np.max(np.abs(ref))
        worst = max(worst, np.max(np.abs(E[0] - ref)) / scale)
    # same quantities by two O(n) recursions: round-off of a few ulps per body times depth;
    # measured <= 1e-15 without springs; 1e-14 relative to the largest torque leaves 10x of it
    assert worst <= 1e-14


def _manifold_residual(model, q0, X, V, B, t):
    """E(t) from pin.rnea at the state of the chart trajectory at time t (chart rows)."""
    N = X.shape[0] - 1
    pw = t ** np.arange(N + 1)
    x = pw @ X
    v = pw[: V.shape[0]] @ V
    a = (np.arange(1, V.shape[0]) * pw[: V.shape[0] - 1]) @ V[1:]
    if model.floating_base:
        q, vp, ap = model.chart_to_pin(q0, x, v, a)
    else:
        q = pin.integrate(model.pin_model, q0, x)  # fixed base: the chart is q0 (+) x
        vp, ap = v, a
    tau = pin.rnea(model.pin_model, model.pin_model.createData(), q, vp, ap)
    Jt = model.chart_velocity_jacobian(x).T
    th = model._joint_angles(q)
    pb = t ** np.arange(B.shape[0])
    return (Jt @ tau + model.feedback_stiffness * th + model.feedback_damping * v - pb @ B)


@pytest.mark.parametrize("name", ["rr_manipulator", "ur5", "solo12", "go2"])
def test_orders_1_to_3_against_finite_differences_of_pin_rnea(name):
    rng = np.random.default_rng(11)
    model = _with_compliance(RobotModel.from_config(name), rng)
    kern = TaylorKernel(model)
    q0, _, _ = model.random_state(rng)
    N = 5
    X, V = _random_poly(model, rng, N)
    B = rng.normal(size=(3, model.nv))
    E = kern.residual(q0, X, V, B, order=3)
    # Derivatives in t at 0 by the exact least-squares polynomial through 2M+1 equispaced
    # samples (= central FD stencils of order 2M): with M = 5, h = 0.02 the truncation error
    # of coefficient k is ~ |E^(11)| h^(11-k) / 11!, far below round-off, which is
    # ~ eps |E| / h^k * (stencil gain ~10): 2e-16 * 10 / 8e-6 ~ 3e-10 relative at k = 3.
    M, h = 5, 0.02
    ts = h * np.arange(-M, M + 1)
    samples = np.array([_manifold_residual(model, q0, X, V, B, t) for t in ts])
    coef = np.polynomial.polynomial.polyfit(ts, samples, 2 * M)
    # per coordinate: the 1e6 spring row must not mask errors in the other rows
    scale = np.max(np.abs(samples), axis=0)
    tol = {0: 1e-13, 1: 1e-11, 2: 1e-9, 3: 1e-7}  # ~100x the round-off estimate above
    for k in range(4):
        err = np.max(np.abs(coef[k] - E[k]) / scale)
        assert err <= tol[k], (k, err)


@pytest.mark.parametrize("name", ALL + ["double_pendulum_continuous"])
def test_all_orders_against_independent_reference(name):
    rng = np.random.default_rng(12)
    if name == "double_pendulum_continuous":
        from dynamic_predictor.model import example_robot_data_dir

        path = example_robot_data_dir() / "double_pendulum_description" / "urdf"
        model = RobotModel.from_urdf(str(path / "double_pendulum_continuous.urdf"))
    else:
        model = RobotModel.from_config(name)
    kern = TaylorKernel(model)
    q0, _, _ = model.random_state(rng)
    N, K = 10, 10  # p + q <= 10 needs orders up to 10
    X, V = _random_poly(model, rng, N, scale=0.4)
    E = kern.residual(q0, X, V, order=K)
    Er = reference_residual(model.pin_model, q0, X, V, K)
    # both exact; round-off grows with order through the Cauchy products (coefficients of
    # sin/cos grow ~ |X|^k / k!); measured <= 6e-14 relative per order up to K = 10
    for k in range(K + 1):
        scale = max(1e-300, np.max(np.abs(Er[k])))
        assert np.max(np.abs(E[k] - Er[k])) <= 1e-12 * scale, k


def test_springs_enter_every_order():
    """Linear spring/damper/actuator terms add (k+kp) X[k] + (d+kd) V[k] - B[k] at every k."""
    rng = np.random.default_rng(13)
    model = RobotModel.from_config("ur5")
    kern = TaylorKernel(model)
    q0, _, _ = model.random_state(rng)
    X, V = _random_poly(model, rng, 6)
    E0 = kern.residual(q0, X, V, order=6)
    _with_compliance(model, rng)
    B = model.applied_torque_coefficients(6, tau_ff=rng.normal(size=(7, 6)))
    E1 = kern.residual(q0, X, V, B, order=6)
    th = np.zeros_like(X)
    th[0] = q0
    th += X
    expected = model.feedback_stiffness * th + model.feedback_damping * V - B
    # difference of two evaluations containing the 1e6 spring: eps * 1e6 * |q| absolute
    assert np.max(np.abs((E1 - E0) - expected)) <= 1e-8


def test_floating_base_no_small_angle_branch_at_high_order():
    """A pure base rotation: the series must stay exact at orders 7-10 (see the note)."""
    rng = np.random.default_rng(14)
    model = RobotModel.from_config("solo12")
    kern = TaylorKernel(model)
    q0, _, _ = model.random_state(rng)
    N = 10
    X = np.zeros((N + 1, model.nv))
    V = np.zeros((N + 1, model.nv))
    X[1, 3:6] = [2.0, -1.5, 1.0]  # large base angular rate, no joint motion
    V[0, 3:6] = [2.0, -1.5, 1.0]
    E = kern.residual(q0, X, V, order=N)
    Er = reference_residual(model.pin_model, q0, X, V, N)
    for k in range(7, N + 1):
        scale = np.max(np.abs(Er[k]))
        assert scale > 1e-6  # the high orders are not trivially zero
        # exact vs exact, round-off only (see test_all_orders_against_independent_reference)
        assert np.max(np.abs(E[k] - Er[k])) <= 1e-12 * scale, k


def test_kernel_argument_checks():
    model = RobotModel.from_config("rr_manipulator")
    kern = TaylorKernel(model)
    q0 = np.zeros(2)
    with pytest.raises(ValueError):
        kern.residual(q0, np.zeros((3, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError):
        kern.residual(q0, np.zeros((3, 2)), np.zeros((3, 2)), order=-1)
    before = kern.work_counters["residual_sweeps"]
    kern.residual(q0, np.zeros((3, 2)), np.zeros((3, 2)))
    assert kern.work_counters["residual_sweeps"] == before + 1


def test_compiled_module_is_not_stale():
    """The built extension is newer than its sources (else run scripts/build_kernel.sh)."""
    from pathlib import Path

    from dynamic_predictor.model import _kernel

    so = Path(_kernel.__file__)
    sources = list((Path(__file__).resolve().parents[2] / "kernel").glob("*.[ch]pp"))
    assert sources, "kernel sources not found"
    newest = max(p.stat().st_mtime for p in sources)
    assert so.stat().st_mtime >= newest, f"{so.name} is older than kernel/*.cpp: rebuild"


def test_concurrent_calls_on_one_kernel_are_serialised():
    """The GIL is released inside the kernel; threads sharing one kernel must not race."""
    import threading

    rng = np.random.default_rng(15)
    model = RobotModel.from_config("talos")
    kern = TaylorKernel(model)
    jobs = []
    for _ in range(2):
        q0, _, _ = model.random_state(rng)
        X, V = _random_poly(model, rng, 10)
        jobs.append((q0, X, V))
    serial = [kern.residual_and_partials(q0, X, V, order=10) for q0, X, V in jobs]
    bad = []
    start = threading.Barrier(2)

    def work(j):
        start.wait()
        for _ in range(15):
            E, P = kern.residual_and_partials(*jobs[j], order=10)
            ok = np.array_equal(E, serial[j][0]) and np.array_equal(P.dq, serial[j][1].dq)
            if not ok:
                bad.append(j)

    threads = [threading.Thread(target=work, args=(j,)) for j in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not bad  # same arithmetic as the serial calls: bitwise equal


def test_armature_change_after_construction_is_picked_up():
    rng = np.random.default_rng(16)
    model = RobotModel.from_config("ur5")
    kern = TaylorKernel(model)
    q, v, a = model.random_state(rng)
    kern.residual(q, np.zeros((1, 6)), np.vstack([v, a]), order=0)
    model.set_armature("elbow_joint", 0.7)
    E = kern.residual(q, np.zeros((1, 6)), np.vstack([v, a]), order=0)
    ref = model.residual(q, v, a)
    assert abs(ref[2] - E[0][2]) <= 1e-13 * np.max(np.abs(ref))  # round-off only
    assert model.armature[2] == 0.7


def test_orders_beyond_the_unrolled_lengths():
    """K + 1 > 16 takes the runtime-length loops: still exact (against the reference)."""
    rng = np.random.default_rng(17)
    model = RobotModel.from_config("ur5")
    kern = TaylorKernel(model)
    q0, _, _ = model.random_state(rng)
    X, V = _random_poly(model, rng, 6, scale=0.3)
    K = 18
    E = kern.residual(q0, X, V, order=K)
    Er = reference_residual(model.pin_model, q0, X, V, K)
    for k in range(K + 1):
        scale = max(1e-300, np.max(np.abs(Er[k])))
        # exact vs exact; see test_all_orders_against_independent_reference
        assert np.max(np.abs(E[k] - Er[k])) <= 1e-11 * scale, k
    E16 = kern.residual(q0, X, V, order=15)  # unrolled path, same leading coefficients
    assert np.max(np.abs(E16 - E[:16])) <= 1e-14 * np.max(np.abs(E))
