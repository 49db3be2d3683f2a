# SPDX-License-Identifier: Apache-2.0
"""The compiled fixed-step HOP stepper against the Python path it implements.

The Python fixed-step path (:class:`dynamic_predictor.core.HOPSolver` on the robot residual) is
the reference: it is itself checked against SciPy and MuJoCo in test_predictor_reference.py.
The compiled stepper runs the same algorithm, so the two must agree to rounding: the only
differences are the order of floating-point operations (BLAS summation in NumPy's matmul and
einsum vs. plain loops; LAPACK's blocked getrf vs. the stepper's own unblocked LU with the
same partial pivoting). Those are ~1e-16 relative per operation; Newton takes the same
iterates on both sides (same start data, guesses, tests and factorisation reuse), so they do
not grow to Newton's tolerance, only through the step map over the horizon; they are largest
where the Newton matrix is worst conditioned (stiff springs). Measured on the cases below: at
most 6e-13 of the quantity's magnitude over the trajectory (the step polynomials' coefficients
of rr_k1e4 over 40 steps with 9 restarts; states 4e-13); AGREE_RTOL leaves a factor ~3.
"""

import numpy as np
import pytest

from predictor_cases import model_from_case

from dynamic_predictor import Predictor, PredictorConfig, RobotModel
from dynamic_predictor.compiled_stepper import compiled_available, ineligibility
from dynamic_predictor.core.hop import FIXED_STEP_MAX_SPLITS
from dynamic_predictor.inputs import CommandSchedule, TorqueSchedule
from dynamic_predictor.reference import get_case


AGREE_RTOL = 2e-12      # relative to max(1, max |quantity|) over the trajectory (see docstring)
WORK_COUNTERS = ('newton_iterations', 'residual_evaluations', 'jacobian_evaluations',
                 'lu_decompositions', 'failed_solves')
# A convergence test landing within rounding of its threshold may go either way: Newton's
# rate test (WORK_MARGIN iterations/evaluations over a prediction) and, for p - g > 0, the
# stagnation test of the inverse start procedure (Python on both paths, but run from either
# path's step-end state at every restart), whose last iteration only sees round-off: one
# evaluation with Jacobian and LU more or less per inverse start.
WORK_MARGIN = 2
EVALUATION_COUNTERS = ('residual_evaluations', 'jacobian_evaluations', 'lu_decompositions')
SAMPLE_DT = 0.02        # s: zero-order-hold interval of the inputs (restarts every 4 steps)
STEP = 0.005
HORIZON = 0.2


def test_compiled_stepper_is_built():
    # the build (make kernel) always includes it: its absence is a failure, not a skip
    assert compiled_available()


def _zoh_inputs(case, model, torque, dt=SAMPLE_DT, horizon=HORIZON):
    """The case's smooth inputs sampled and held (TorqueSchedule / CommandSchedule)."""
    times = np.arange(0.0, horizon, dt)
    sched_t = None if torque is None else TorqueSchedule(times, [torque(t) for t in times])
    sched_c = None
    if case.actuator:
        act = case.actuator
        n = len(model.joints)

        def rows(key):
            f = act.get(key)
            return np.array([np.broadcast_to(np.asarray(0.0 if f is None else f(t), float),
                                             (n,)) for t in times])

        gains = {key: np.broadcast_to(np.asarray(act.get(key, 0.0), float), (times.size, n))
                 for key in ('kp', 'kd')}
        sched_c = CommandSchedule(times, rows('q_des'), rows('v_des'), rows('tau_ff'),
                                  gains['kp'], gains['kd'])
    return sched_t, sched_c


def _predict_both(model, q0, v0, horizon, cfg_kw, **inputs):
    out = {}
    for engine in ('python', 'compiled'):
        pred = Predictor(model, PredictorConfig(engine=engine, **cfg_kw))
        out[engine] = (pred, pred.predict(q0, v0, horizon, **inputs))
    return out


def _rel_err(a, b):
    return float(np.max(np.abs(a - b))) / max(1.0, float(np.max(np.abs(a))))


def _assert_same_trajectory(ref, traj, inverse_starts=False, work=True):
    assert traj.success == ref.success
    assert traj.message == ref.message
    np.testing.assert_array_equal(traj.t, ref.t)      # same step sizes, same additions
    for name in ('q', 'v', 'a'):
        err = _rel_err(getattr(ref, name), getattr(traj, name))
        assert err <= AGREE_RTOL, f'{name}: {err:.3g}'
    assert len(traj._pieces) == len(ref._pieces)
    for (t0a, ha, _, qa), (t0b, hb, _, qb) in zip(ref._pieces, traj._pieces):
        assert (t0a, ha) == (t0b, hb)
        assert _rel_err(qa, qb) <= AGREE_RTOL          # same chart centres (re-centred)
    if ref._pieces:
        coeffs = [np.array([piece[2] for piece in tr._pieces]) for tr in (ref, traj)]
        assert _rel_err(*coeffs) <= AGREE_RTOL
    tt = np.linspace(ref.t[0], ref.t[-1], 37)
    for a, b in zip(ref.at(tt, acceleration=True), traj.at(tt, acceleration=True)):
        assert _rel_err(a, b) <= AGREE_RTOL
    assert set(traj.info) == set(ref.info)
    for key in ('steps', 'rejected_steps', 'restarts', 'recentred'):
        assert traj.info.get(key) == ref.info.get(key), key
    n_inverse = 1 + ref.info['restarts'] + ref.info.get('recentred', 0)
    for key in WORK_COUNTERS if work else ():
        margin = WORK_MARGIN + (n_inverse if inverse_starts and key in EVALUATION_COUNTERS
                                else 0)
        assert abs(traj.info[key] - ref.info[key]) <= margin, (key, traj.info, ref.info)


CASES = [
    ('rr_k1e4', (2, 3, 2)),
    ('rr_pd', (2, 3, 0)),
    ('double_pendulum_pd', (3, 4, 3)),
    ('double_pendulum_k1e4', (2, 3, 2)),
    ('ur5_k1e6', (2, 3, 2)),
    ('ur5_pd', (2, 3, 0)),
    ('ur5_pd', (3, 4, 1)),
    ('solo12_k1e4', (2, 3, 2)),
    ('solo12_pd', (2, 3, 0)),
]


@pytest.mark.parametrize('name,pqg', CASES, ids=[f'{c}-{p}{q}{g}' for c, (p, q, g) in CASES])
def test_compiled_agrees_with_python(name, pqg):
    """Springs, PD actuators, held inputs with restarts, g = p and p - g > 0."""
    case = get_case(name)
    model, torque, _ = model_from_case(case)
    sched_t, sched_c = _zoh_inputs(case, model, torque)
    p, q, g = pqg
    res = _predict_both(model, case.q0, case.v0, HORIZON, dict(p=p, q=q, integrals=g, step=STEP),
                        torque=sched_t, command=sched_c)
    (_, ref), (pred, traj) = res['python'], res['compiled']
    assert ref.success, ref.message
    assert ref.info['restarts'] == round(HORIZON / SAMPLE_DT) - 1
    _assert_same_trajectory(ref, traj, inverse_starts=p > g)
    # the compiled stepper did the work (all Newton iterations are its own or the inverse
    # start's, which runs in Python and is counted with them)
    assert pred._stepper is not None
    assert pred._stepper.counters['newton_iterations'] > 0
    assert res['python'][0]._stepper is None


# case, (p, q, g), base angular velocity (rad/s): ~2.7-3.6 rad of base rotation in 0.4 s
SPIN_CASES = [('solo12_k1e4', (2, 3, 2), (0.0, 4.0, 8.0)),
              ('solo12_pd', (2, 3, 0), (6.0, 0.0, 3.0))]


@pytest.mark.parametrize('name,pqg,spin', SPIN_CASES, ids=[c[0] for c in SPIN_CASES])
def test_compiled_floating_base_recentres(name, pqg, spin):
    """A spinning solo12 base crosses MAX_CHART_ANGLE: the compiled run stops and re-centres."""
    case = get_case(name)
    model, torque, _ = model_from_case(case)
    sched_t, sched_c = _zoh_inputs(case, model, torque, horizon=0.4)
    v0 = case.v0.copy()
    v0[3:6] = spin
    p, q, g = pqg
    res = _predict_both(model, case.q0, v0, 0.4, dict(p=p, q=q, integrals=g, step=STEP),
                        torque=sched_t, command=sched_c)
    ref, traj = res['python'][1], res['compiled'][1]
    assert ref.success, ref.message
    assert ref.info.get('recentred', 0) >= 2
    _assert_same_trajectory(ref, traj, inverse_starts=p > g)


def test_compiled_full_newton_agrees():
    """newton='full' (exact Newton every iteration, no factorisation cache) on both paths."""
    case = get_case('ur5_pd')
    model, torque, _ = model_from_case(case)
    _, sched_c = _zoh_inputs(case, model, torque)
    res = _predict_both(model, case.q0, case.v0, HORIZON,
                        dict(p=2, q=3, integrals=2, step=STEP, newton='full'), command=sched_c)
    _assert_same_trajectory(res['python'][1], res['compiled'][1])
    assert res['compiled'][0]._stepper.lu_cache_size == 0


def _ur5_state():
    model = RobotModel.from_config('ur5')
    q0, v0, _ = model.random_state(np.random.default_rng(0), scale_v=0.5)
    return model, q0, v0


@pytest.mark.parametrize('amplitude,reason', [(1e6, 'iteration limit reached'),
                                              (1e200, 'non-finite residual')])
def test_compiled_failure_reported_without_nan(amplitude, reason):
    """A torque jump Newton cannot follow, even in 2**FIXED_STEP_MAX_SPLITS sub-steps: the
    prediction stops at the last accepted step."""
    model, q0, v0 = _ur5_state()
    t_jump = 0.1
    sched = TorqueSchedule([0.0, t_jump], [np.zeros(model.nv), np.full(model.nv, amplitude)])
    res = _predict_both(model, q0, v0, 0.3, dict(p=2, q=3, integrals=2, step=STEP),
                        torque=sched)
    ref, traj = res['python'][1], res['compiled'][1]
    assert not ref.success
    n_sub = 2 ** FIXED_STEP_MAX_SPLITS
    assert traj.message == ref.message == (
        f'Newton solve failed at t={t_jump:.6g} (h={STEP:.3g}, also in {n_sub} sub-steps): '
        f'{reason}')
    assert traj.t[-1] == pytest.approx(t_jump)
    for arr in (traj.q, traj.v, traj.a, traj.at(traj.t)[0]):
        assert np.all(np.isfinite(arr))
    # the sub-step retries run in Python on both paths, but the compiled path's factorisation
    # cache lives in C++: the retries' Newton work differs, the accepted steps do not
    _assert_same_trajectory(ref, traj, work=False)
    assert res['compiled'][0]._stepper.counters['failed_solves'] >= 2


def test_compiled_failure_at_first_step():
    """Absurd stiffness: the first residual overflows; nothing is accepted, nothing is NaN."""
    model, q0, v0 = _ur5_state()
    for name in model.joint_names:
        model.set_joint_spring(name, stiffness=1e300, damping=0.0, rest_position=0.0)
    traj = Predictor(model, PredictorConfig(step=STEP, engine='compiled')).predict(q0, v0, 0.1)
    assert not traj.success
    assert traj.message == (f'Newton solve failed at t=0 (h={STEP:.3g}, also in '
                            f'{2 ** FIXED_STEP_MAX_SPLITS} sub-steps): non-finite residual')
    assert traj.info['steps'] == 0 and len(traj.t) == 1
    t, q, v = traj.final_state()
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(v))


def test_compiled_reuses_lu_across_predictions():
    """The factorisation of a step size survives the prediction (control-loop use)."""
    model, q0, v0 = _ur5_state()
    cfg = dict(p=2, q=3, integrals=2, step=STEP)
    preds = {e: Predictor(model, PredictorConfig(engine=e, **cfg)) for e in ('python', 'compiled')}
    infos = {e: [] for e in preds}
    for k in range(4):                   # one-step predictions from slowly moving states
        for e, pred in preds.items():
            tr = pred.predict(q0, v0 * (1.0 + 0.01 * k), STEP)
            assert tr.success
            infos[e].append(tr.info)
    lus = [info['lu_decompositions'] for info in infos['compiled']]
    assert lus[0] == 1 and sum(lus[1:]) == 0      # factored once, then reused
    assert preds['compiled']._stepper.lu_cache_size == 1
    for a, b in zip(infos['python'], infos['compiled']):
        for key in WORK_COUNTERS:
            assert a[key] == b[key], key
    preds['compiled']._stepper.clear_lu_cache()
    assert preds['compiled']._stepper.lu_cache_size == 0
    assert preds['compiled'].predict(q0, v0, STEP).info['lu_decompositions'] == 1


def test_compiled_sees_model_changes():
    """Gains, springs (read per run) and inertias (kernel rebuilt) changed between calls."""
    model, q0, v0 = _ur5_state()
    preds = {e: Predictor(model, PredictorConfig(step=STEP, engine=e))
             for e in ('python', 'compiled')}
    for e in preds:
        preds[e].predict(q0, v0, 0.05)
    model.set_joint_spring(model.joint_names[1], stiffness=2e3, damping=3.0, rest_position=0.05)
    model.set_armature(model.joint_names[2], 0.3)
    ref, traj = (preds[e].predict(q0, v0, 0.1) for e in ('python', 'compiled'))
    assert ref.success, ref.message
    _assert_same_trajectory(ref, traj)


def test_ineligible_predictions_fall_back():
    """Smooth (callable) inputs run on the Python path under 'auto'; 'compiled' refuses."""
    case = get_case('ur5_k1e4')
    model, torque, _ = model_from_case(case)
    auto = Predictor(model, PredictorConfig(step=STEP))
    python = Predictor(model, PredictorConfig(step=STEP, engine='python'))
    a = auto.predict(case.q0, case.v0, 0.05, torque=torque)
    b = python.predict(case.q0, case.v0, 0.05, torque=torque)
    np.testing.assert_array_equal(a.q, b.q)            # the very same computation
    assert auto._stepper is None
    strict = Predictor(model, PredictorConfig(step=STEP, engine='compiled'))
    with pytest.raises(ValueError, match='not piecewise constant'):
        strict.predict(case.q0, case.v0, 0.05, torque=torque)
    assert strict.predict(case.q0, case.v0, 0.05).success     # no inputs: eligible


@pytest.mark.parametrize('kw,match', [(dict(step=None), 'adaptive'),
                                      (dict(jacobian='frozen'), 'frozen'),
                                      (dict(pairing=False), 'pairing')])
def test_ineligible_configs(kw, match):
    """Configurations the stepper does not implement: fallback under 'auto', error otherwise."""
    model, q0, v0 = _ur5_state()
    pred = Predictor(model, PredictorConfig(**kw))
    assert pred.predict(q0, v0, 0.02).success
    assert pred._stepper is None
    with pytest.raises(ValueError, match=match):
        Predictor(model, PredictorConfig(engine='compiled', **kw))


def test_contact_model_agrees_with_python_path():
    """Foot contact is part of the kernel's residual: compiled and Python paths agree on the
    solo12 stand case through touch-down (0.1 s at 0.25 ms, with the contact step limiter);
    at 1 ms without the limiter the touch-down step fails in Newton on both and is retried in
    sub-steps (Python on both paths; with the limiter no step fails:
    test/test_contact_fixed_step.py)."""
    from dynamic_predictor.reference.contact_cases import get_contact_case
    case = get_contact_case('solo12_stand')
    model = case.robot_model()
    assert ineligibility(PredictorConfig(), model) is None
    out = _predict_both(model, case.q0, case.v0, 0.1, dict(p=3, q=4, integrals=3, step=2.5e-4),
                        command=case.command)
    (_, ref), (pred, traj) = out['python'], out['compiled']
    assert pred._stepper is not None and ref.success
    _assert_same_trajectory(ref, traj)
    out = _predict_both(model, case.q0, case.v0, 0.05, dict(p=2, q=3, integrals=2, step=1e-3,
                                                           contact_limit=False),
                        command=case.command)
    (_, ref), (_, traj) = out['python'], out['compiled']
    assert ref.success and traj.success
    assert ref.info['split_steps'] == traj.info['split_steps'] >= 1
    # the retries start from different factorisation caches (Python dict / C++), so Newton's
    # iterates may differ within its tolerance; measured 1.4e-16 relative (2 iterations more
    # on the compiled path), bound at Newton's scaled tolerance level
    assert _rel_err(ref.q, traj.q) < 1e-8


def test_engine_validated():
    with pytest.raises(ValueError, match='engine'):
        PredictorConfig(engine='fast')


def test_stepper_checks_shapes():
    """The binding refuses inconsistent method data and start data of the wrong size."""
    from dynamic_predictor.compiled_stepper import CompiledStepper
    from dynamic_predictor.core.hop import HOPMethod
    meth = HOPMethod(2, 3, 0, 'second', True)
    st = CompiledStepper(meth, 6)
    model, q0, v0 = _ur5_state()
    pred = Predictor(model, PredictorConfig(step=STEP))
    impl = pred.kernel._impl
    z = np.zeros
    args = dict(q_centre=q0, stiffness=z(6), damping=z(6), B=z((1, 6)), t=0.0, t_bound=0.1,
                h_fixed=STEP, h_first=STEP, Yf=z((meth.pp + 1, 6)), Vf=z((meth.pp + 1, 6)),
                guess=z(meth.q * 6), y=z(12), rtol=1e-8, atol=np.full(12, 1e-10),
                newton_tol=1e-4, full_newton=False, max_chart_angle=None, max_steps=30)
    assert st._impl.run(impl, **args)['status'] == 'finished'
    with pytest.raises(ValueError, match='Yf'):
        st._impl.run(impl, **dict(args, Yf=z((1, 6))))
    with pytest.raises(ValueError, match='guess'):
        st._impl.run(impl, **dict(args, guess=z(5)))
    with pytest.raises(ValueError, match='C_sel'):
        type(st._impl)(6, 2, 3, 0, meth.pp, meth.D, meth.L, meth.M, meth.C_y_pair,
                       meth.C_sel[:-1], meth.C_a, np.eye(meth.D + 1), 7, 0.9, 1e-3, 2, 1e-3,
                       np.ones(3), 1e-9, 1e-12, 12)
    with pytest.raises(ValueError, match='pp = p - g'):
        type(st._impl)(6, 2, 3, 0, meth.pp - 1, meth.D - 1, meth.L, meth.M, meth.C_y_pair,
                       meth.C_sel, meth.C_a, np.eye(meth.D), 7, 0.9, 1e-3, 2, 1e-3,
                       np.ones(3), 1e-9, 1e-12, 12)




GIL_MAX_GAP_SHARE = 0.5     # longest main-thread stall inside the run / its duration
GIL_GAP_RECORD = 1e-3       # s: main-thread gaps longer than this are recorded


def _longest_stall(fn):
    """Run ``fn`` in a thread: ``(stall, duration, result)``.

    ``stall`` is the longest time within the call during which the main thread ran no Python.
    """
    import threading
    import time
    state = {'done': False}

    def worker():
        state['enter'] = time.perf_counter()
        state['out'] = fn()
        state['exit'] = time.perf_counter()
        state['done'] = True

    thread = threading.Thread(target=worker)
    gaps, first = [], None
    thread.start()
    last = time.perf_counter()
    while not state['done']:
        now = time.perf_counter()
        if now - last > GIL_GAP_RECORD:
            gaps.append((last, now))
        first = now if first is None else first
        last = now
    thread.join()
    t0, t1 = state['enter'], state['exit']
    # main-thread gaps clipped to the call, plus the call's parts before the first and after
    # the last main-thread iteration
    edges = [(t0, first if first is not None else t1), (last, t1)] + gaps
    stall = max(max(0.0, min(b, t1) - max(a, t0)) for a, b in edges)
    return stall, t1 - t0, state['out']


def test_compiled_run_releases_the_gil():
    """Python threads keep running while a compiled run computes (the GIL is released).

    With the GIL held for the C++ call the main thread could not execute anything during it
    (stall = the whole call, as for a GIL-holding builtin such as ``math.factorial``, checked
    here too so that the measurement itself is shown to detect it); released, the stalls are
    scheduling noise (milliseconds) against a call of a few tenths of a second.
    """
    import math

    from dynamic_predictor.compiled_stepper import CompiledStepper
    from dynamic_predictor.core.hop import HOPMethod
    model = RobotModel.from_config('solo12')
    q0, v0, _ = model.random_state(np.random.default_rng(0), scale_v=0.2)
    q0[:3] = (0.0, 0.0, 0.5)
    pred = Predictor(model, PredictorConfig(step=STEP))
    meth = HOPMethod(2, 3, 2, 'second', True)
    st = CompiledStepper(meth, model.nv)
    n = model.nv
    y = np.concatenate([np.zeros(n), model.pin_to_chart(q0, q0, v0)[1]])
    n_steps = 3000
    args = (pred.kernel._impl, q0, model.feedback_stiffness, model.feedback_damping,
            np.zeros((1, n)), 0.0, n_steps * STEP, STEP, STEP, y[None, :n], y[None, n:],
            np.zeros(meth.q * n), y, 1e-8, np.full(2 * n, 1e-10), 1e-4, False, None,
            n_steps + 2)
    stall, duration, out = _longest_stall(lambda: st._impl.run(*args))
    assert out['status'] == 'finished' and out['steps'] == n_steps
    assert stall < GIL_MAX_GAP_SHARE * duration, (stall, duration)
    stall, duration, _ = _longest_stall(lambda: math.factorial(100_000))   # holds the GIL
    assert stall > GIL_MAX_GAP_SHARE * duration, (stall, duration)


@pytest.mark.parametrize('engine', ['python', 'compiled'])
def test_factorisation_survives_breakpoint_restarts(engine):
    """Steps that land on a command sample (h = t_bound - t) differ from the fixed step by
    rounding; the factorisation cache is keyed by h to LU_KEY_DIGITS digits, so a 1 kHz
    command schedule does not refactor at every sample (it did: 10 LUs in 10 steps)."""
    import pinocchio as pin
    model, _, _ = _ur5_state()
    for name in model.joint_names:
        model.set_actuator(name, kp=100.0, kd=2.0)
    # near rest: Newton converges fast, so the rate rule (RECOMPUTE_RATE) keeps the LU and
    # only the cache key decides (measured with 17 digits, i.e. exact keys: 10 LUs per run)
    q0, v0 = pin.neutral(model.pin_model), np.zeros(model.nv)
    n = len(model.joint_names)
    times = 1.0 + 1e-3 * np.arange(12)
    rows = np.full((12, n), 0.1)   # one sample per ms, all equal: restarts, no input jumps
    cmd = CommandSchedule(times, rows, np.zeros((12, n)), np.zeros((12, n)),
                          np.full((12, n), 100.0), np.full((12, n), 2.0))
    pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=1e-3, engine=engine))
    first = pred.predict(q0, v0, 0.01, t0=1.0, command=cmd)
    again = pred.predict(q0, v0, 0.01, t0=1.0, command=cmd)
    assert first.success and again.success and again.info['restarts'] == 9
    assert first.info['lu_decompositions'] == 1, first.info   # not one per sample
    assert again.info['lu_decompositions'] == 0, again.info
