#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""How well every prediction's error estimate tracks its actual error: the calibration matrix.

    python benchmarks/bench_calibration.py [--quick] [--out DIR]

Writes ``DIR/calibration.md`` (default ``benchmarks/results``) and ``calibration.json``.

Matrix: the cases of ``calibration_cases.py`` (rr, double pendulum, ur5, solo12, go2 x free /
k = 1e4 and 1e6 at damping ratio 0.7 / k = 1e6 lightly damped / PD; and the contact cases
solo12 and go2 stand and trot) x the configurations of :data:`CONFIGS` (fixed h = 1 and 5 ms
with the defaults and with p3q4g3; adaptive rtol 1e-6 and 1e-9) x the horizons of
:data:`HORIZONS`. Each prediction is ``Predictor.predict`` (default engine) from the case's
start state; its ``Trajectory.error_at`` at the reference samples inside the horizon is
compared with the actual error (max-norm of ``pin.difference`` against SciPy DOP853) by
:func:`dynamic_predictor.reference.calibration.calibrate`, judged only where the actual error
exceeds 1e-12 and 10x the DOP853-MuJoCo disagreement. Bounds (``calibration.BOUNDS``):
actual/estimated <= 3 at 95 % and <= 10 at every judged sample, estimated/actual <= 100 at the
median. Adaptive runs: max actual error <= 10x the tolerance on horizons <= 0.5 s; over 2 s
(where the free and PD cases are chaotic) no worse than DOP853 at the same rtol/atol in the
same run.

Pruned combinations (and why): contact only on the legged robots (the arms have no feet);
k = 1e6 on the floating robots (solo12, go2) over 50 ms and 0.5 s only (their explicit
reference costs ~2 min per simulated second); the contact cases' longest horizon is their
scenario (solo12_stand 2 s, go2_stand 1 s, trots 1.1 s); DOP853 at the adaptive tolerance only
on the 2 s free and PD cases (the spring cases are damped, not chaotic, and are held to 10x the
tolerance like the shorter horizons).

Run time: ``--quick`` ~15 s; the whole matrix 25 min (niced, on the shared machine at a load of
3-5).

References: ``benchmarks/data/calibration_<case>.npz`` (``python
scripts/make_calibration_data.py``) and ``test/data/contact_reference_<case>.npz`` (``python
scripts/make_contact_data.py``).

What the estimate costs. The engine solves a companion method (one simplified-Newton
iteration, one residual evaluation two orders longer, on every attempted step) and propagates
the global error through every accepted step's linearised map; it has no timer of its own for
these. Measured here: (1) the companion's share of the residual evaluations (one per attempt:
``steps + rejected_steps``, from ``Trajectory.info``); (2) an upper bound of its share of the
prediction's CPU: those evaluations times the kernel's own time of a residual of the
companion's length (``TaylorKernel.residual`` from Python, so the binding's glue is included);
(3) the propagation's time per accepted step, from the engine's ``step_map`` (one step and
2 nv propagations) minus the marginal cost of one more step of a prediction (a two-step minus
a one-step prediction: one step and one propagation), divided by 2 nv - 1, times the accepted
steps. Not resolved without an engine timer: the companion's LU
factorisations (one per base factorisation; half of ``lu_decompositions``) and the start
sensitivities assembled with each factorisation.
"""

import sys

from common import pin_blas_threads

pin_blas_threads()

# ruff: noqa: E402  (the imports below must follow pin_blas_threads)
import argparse
import dataclasses
import functools
import json
import math
import pathlib
import time

import numpy as np

from common import (DATA, RESULTS, cpu_seconds, fmt, max_position_error, put_repo_on_path,
                    run_header)

put_repo_on_path()

from calibration_cases import CONTACT_CASES, matrix_case, matrix_case_names
from dynamic_predictor.predictor import Predictor, PredictorConfig
from dynamic_predictor.predictor.engine import methods
from dynamic_predictor.predictor.inputs import encode_inputs
from dynamic_predictor.reference.calibration import BOUNDS, calibrate
from dynamic_predictor.reference.contact_cases import get_contact_case
from predictor_cases import model_from_case

CONFIGS = {
    'default 1 ms': dict(step=1e-3),
    'default 5 ms': dict(),
    'p3q4g3 1 ms': dict(p=3, q=4, step=1e-3),
    'p3q4g3 5 ms': dict(p=3, q=4),
    'adaptive 1e-6': dict(step=None, rtol=1e-6, atol=1e-8),
    'adaptive 1e-9': dict(step=None, rtol=1e-9, atol=1e-11),
}
HORIZONS = (0.05, 0.5, 2.0)          # s
ADAPTIVE_SPAN = 0.5                  # s: adaptive runs within TOLERANCE_FACTOR x tol up to here
TOLERANCE_FACTOR = 10.0
CHAOTIC_VARIANTS = ('free', 'pd')    # 2 s adaptive rows compared with DOP853
CONTACT_DATA = pathlib.Path(__file__).resolve().parents[1] / 'test' / 'data'
QUICK_CASES = ('rr_free', 'double_pendulum_pd', 'ur5_k1e4', 'solo12_pd', 'go2_k1e6',
               'solo12_stand')
QUICK_HORIZONS = (0.05, 0.5)
COST_CASES = ('ur5_k1e4', 'solo12_free', 'solo12_stand')   # the estimate-cost rows
COST_CONFIGS = ('default 5 ms', 'p3q4g3 1 ms', 'adaptive 1e-6')
COST_HORIZON = 0.5
#: s: the step of the propagation timing, short enough that neither step is sub-stepped (the
#: propagation's cost does not depend on the step size)
PROPAGATION_STEP = 1e-4


#: combinations of the matrix not run, and why (also in the module docstring)
PRUNED = ('contact only on the legged robots (solo12, go2)',
          'k = 1e6 on the floating robots over 50 ms and 0.5 s only (their DOP853 reference costs '
          '~2 min per simulated second)',
          'the contact cases\' longest horizon is their scenario (solo12_stand 2 s, go2_stand '
          '1 s, trots 1.1 s)',
          'DOP853 at the adaptive tolerance only on the 2 s free and PD cases; the damped spring '
          'and the contact cases are held to 10x the tolerance over every horizon')


@dataclasses.dataclass
class Problem:
    """One case with its model, inputs and reference samples."""

    name: str
    variant: str
    model: object
    q0: np.ndarray
    v0: np.ndarray
    torque: object
    command: object
    duration: float
    t: np.ndarray          # reference sample times
    q_ref: np.ndarray      # DOP853 positions there
    gap: np.ndarray        # the references' disagreement there
    dop853: object = None  # (t_eval, rtol, atol) -> q, None for the contact cases


def load_problem(name):
    """The :class:`Problem` of a matrix or contact case (its reference loaded)."""
    if name in CONTACT_CASES:
        path = CONTACT_DATA / f'contact_reference_{name}.npz'
        if not path.exists():
            raise FileNotFoundError(f'{path} missing: run python scripts/make_contact_data.py '
                                    f'{name}')
        case = get_contact_case(name)
        model = case.robot_model()
        with np.load(path) as ref:
            t, q_ref, q_mj = ref['t'], ref['dop_q'], ref['mj_q']
        return Problem(name, name.rpartition('_')[2], model, case.q0, case.v0, None,
                       case.command, case.duration, t, q_ref,
                       max_position_error(model.pin_model, q_ref, q_mj))
    path = DATA / f'calibration_{name}.npz'
    if not path.exists():
        raise FileNotFoundError(f'{path} missing: run python scripts/make_calibration_data.py '
                                f'{name}')
    case = matrix_case(name)
    model, torque, command = model_from_case(case)
    with np.load(path) as ref:
        t, q_ref, gap = ref['t'], ref['dop_q'], ref['gap']

    def dop853(t_eval, rtol, atol):
        res = case.run_aba(t_eval, rtol=rtol, atol=atol)
        return res.q if res.success else None
    return Problem(name, name.rpartition('_')[2], model, case.q0, case.v0, torque, command,
                   case.duration, t, q_ref, gap, dop853)


def horizons_of(prob, horizons):
    """The matrix's horizons for a problem: those its reference covers, its duration last."""
    out = [h for h in horizons if h < prob.duration - 1e-9]
    if max(horizons) >= prob.duration - 1e-9:
        out.append(prob.duration)
    return out


def run_one(prob, label, horizon):
    """One prediction of the matrix: calibration summary, bounds, adaptive checks, work."""
    kw = CONFIGS[label]
    cfg = PredictorConfig(**kw)
    pred = Predictor(prob.model, cfg)
    start = time.process_time()
    traj = pred.predict(prob.q0, prob.v0, horizon, torque=prob.torque, command=prob.command)
    cpu = time.process_time() - start
    row = dict(case=prob.name, config=label, horizon=horizon, cpu=cpu, success=traj.success,
               message=traj.message, info={k: v for k, v in traj.info.items()
                                           if isinstance(v, (int, float))})
    if not traj.success:
        row.update(ok=False, why=f'prediction failed: {traj.message}')
        return row
    inside = prob.t <= horizon + 1e-12
    cal = calibrate(prob.model, traj, prob.t[inside], prob.q_ref[inside], prob.gap[inside])
    s = cal.summary()
    ok, why = cal.within_bounds()
    row.update(summary=s, bounds_ok=ok, why=why, ok=ok)
    if cfg.step is None:
        early = prob.t[inside] <= ADAPTIVE_SPAN + 1e-12
        tol = cfg.atol + cfg.rtol * max(1.0, float(np.abs(prob.q_ref[inside][early]).max()))
        row['tolerance'] = tol
        if horizon <= ADAPTIVE_SPAN + 1e-12 or prob.dop853 is None \
                or prob.variant not in CHAOTIC_VARIANTS:
            worst = float(cal.actual.max())
            row['tolerance_ok'] = worst <= TOLERANCE_FACTOR * tol
            row['adaptive_check'] = f'{worst:.1e} vs 10 tol {TOLERANCE_FACTOR * tol:.1e}'
        else:
            q_dop = prob.dop853(prob.t[inside], cfg.rtol, cfg.atol)
            dop_err = (math.inf if q_dop is None else
                       float(max_position_error(prob.model.pin_model, prob.q_ref[inside],
                                                q_dop).max()))
            worst = float(cal.actual.max())
            row['dop853_error'] = dop_err
            row['tolerance_ok'] = worst <= max(dop_err, TOLERANCE_FACTOR * tol)
            row['adaptive_check'] = (f'{worst:.1e} vs DOP853 {dop_err:.1e} (10 tol '
                                     f'{TOLERANCE_FACTOR * tol:.1e})')
        row['ok'] = ok and row['tolerance_ok']
    return row


# ---------------------------------------------------------------------------- estimate cost
def _residual_seconds(pred, order):
    """CPU of one kernel residual of ``order`` from Python (glue included: an upper bound)."""
    import pinocchio as pin

    m = pred.model
    rng = np.random.default_rng(0)
    q = pin.neutral(m.pin_model)
    X = np.zeros((order + 1, m.nv))
    X[1:] = 1e-3 * rng.normal(size=(order, m.nv))
    V = 0.1 * rng.normal(size=(order + 1, m.nv))
    return cpu_seconds(lambda: pred.kernel.residual(q, X, V, order=order), 0.05)[0]


def _propagation_seconds(pred, prob, h):
    """Time of one error propagation through a step's linearised map (module docstring, (3)).

    ``step_map`` takes polynomial inputs only: a torque callable is held at its start value
    (the propagation's cost does not depend on the input's kind).
    """
    from dynamic_predictor.inputs import FunctionCommand, TorqueSchedule
    from dynamic_predictor.predictor.engine import NEWTON_TOL

    if isinstance(prob.command, FunctionCommand):
        raise ValueError('the propagation timing needs a polynomial command')
    torque = prob.torque
    if callable(torque) and not hasattr(torque, 'times'):
        torque = TorqueSchedule.constant(torque(0.0))
    eng, cfg = pred.engine, pred.config
    pieces = encode_inputs(prob.model, pred._act_idx, 0.0, 2 * h, torque, prob.command)

    def step_map():
        return eng._impl.step_map(pred.kernel._impl, prob.q0, prob.v0, h, cfg.rtol, cfg.atol,
                                  NEWTON_TOL, pieces.breaks, pieces.B, pieces.A,
                                  pieces.stiffness, pieces.damping, pieces.kp, pieces.kd)

    def steps(n):
        return lambda: eng.run(pred.kernel._impl, prob.q0, prob.v0, 0.0, n * h, pieces, step=h,
                               accelerations=False)
    one, two = steps(1), steps(2)
    for fn in (step_map, one, two):
        fn()
    t_map, t_one, t_two = (cpu_seconds(fn, 0.1)[0] for fn in (step_map, one, two))
    # t_two - t_one: one more step of a prediction (with its one propagation); a difference
    # below zero (the second step cost more than the first, e.g. a retried Newton solve)
    # resolves nothing: NaN
    diff = t_map - (t_two - t_one)
    return diff / (2 * prob.model.nv - 1) if diff > 0 else math.nan


def cost_rows(quick, log):
    """The estimate's cost on a few representative predictions (module docstring)."""
    rows = []
    cases = COST_CASES
    configs = COST_CONFIGS[:1] if quick else COST_CONFIGS
    for name in cases:
        prob = load_problem(name)
        for label in configs:
            cfg = PredictorConfig(**CONFIGS[label])
            pred = Predictor(prob.model, cfg)
            base, comp = methods(cfg)
            horizon = min(COST_HORIZON, prob.duration)
            traj = pred.predict(prob.q0, prob.v0, horizon, torque=prob.torque,
                                command=prob.command)
            k0 = pred.engine.counters['kernel_seconds']
            cpu, calls, traj = cpu_seconds(functools.partial(
                pred.predict, prob.q0, prob.v0, horizon, torque=prob.torque,
                command=prob.command), 0.2)
            kernel = (pred.engine.counters['kernel_seconds'] - k0) / calls
            info = traj.info
            attempts = info['steps'] + info['rejected_steps']
            t_comp = _residual_seconds(pred, comp.K - 1)
            t_base = _residual_seconds(pred, base.K - 1)
            t_prop = _propagation_seconds(pred, prob, PROPAGATION_STEP)
            comp_cpu = attempts * t_comp
            prop_cpu = info['steps'] * t_prop if math.isfinite(t_prop) else 0.0
            rows.append(dict(
                case=name, config=label, horizon=horizon, cpu=cpu, kernel=kernel,
                steps=info['steps'], attempts=attempts,
                residual_evaluations=info['residual_evaluations'],
                jacobian_evaluations=info['jacobian_evaluations'],
                lu_decompositions=info['lu_decompositions'],
                residual_share=attempts / max(info['residual_evaluations'], 1),
                companion_residual_us=t_comp * 1e6, base_residual_us=t_base * 1e6,
                companion_cpu_share=comp_cpu / cpu, propagation_us=t_prop * 1e6,
                propagation_cpu_share=prop_cpu / cpu if math.isfinite(t_prop) else math.nan,
                estimate_share=(comp_cpu + prop_cpu) / cpu))
            log(f"  cost {name} {label}: {rows[-1]['estimate_share']:.1%} of {cpu * 1e3:.1f} ms")
    return rows


# ---------------------------------------------------------------------------- report
def _fmt_row(r):
    if 'summary' not in r:
        return (f"| {r['case']} | {r['config']} | {r['horizon']:g} | – | – | – | – | – | – | – "
                f"| – | FAIL ({r['why']}) | – |")
    s = r['summary']
    verdict = 'pass' if r['bounds_ok'] else f"FAIL ({r['why']})"
    adaptive = '–'
    if 'tolerance_ok' in r:
        adaptive = ('ok: ' if r['tolerance_ok'] else 'FAIL: ') + r['adaptive_check']
    return (f"| {r['case']} | {r['config']} | {r['horizon']:g} | {s['max_actual']:.1e} | "
            f"{s['max_estimated']:.1e} | {s['judged']}/{s['samples']} | {fmt(s['median'])} | "
            f"{fmt(s['p95'])} | {fmt(s['max'])} | {fmt(s['overestimate_median'])} | {verdict} "
            f"| {adaptive} |")


def _pct(x):
    return f'{x:.0%}' if math.isfinite(x) else 'not resolved'


def summary_rows(rows):
    """One table row per configuration: how many pass, the worst ratios over its rows."""
    out = []
    for label in dict.fromkeys(r['config'] for r in rows):
        mine = [r for r in rows if r['config'] == label]
        judged = [r['summary'] for r in mine if r.get('summary', {}).get('judged')]
        worst = max((s['max'] for s in judged), default=math.nan)
        over = max((s['overestimate_median'] for s in judged), default=math.nan)
        out.append(f"| {label} | {len(mine)} | {sum(r['ok'] for r in mine)} | "
                   f"{sum(s['judged'] for s in judged)} | {fmt(worst)} | {fmt(over)} |")
    return out


def report(res, out_dir):
    rows = res['rows']
    n_ok = sum(r['ok'] for r in rows)
    lines = ['# Calibration of the error estimate: the case matrix', '', res['header'], '',
             f'{len(rows)} predictions; **{n_ok} pass** every check, {len(rows) - n_ok} fail '
             '(listed first below). Bounds on the judged samples (actual error > 1e-12 and > '
             '10x the DOP853-MuJoCo disagreement): actual/estimated p95 <= '
             f'{BOUNDS[0]:g} and max <= {BOUNDS[1]:g}, estimated/actual median <= '
             f'{BOUNDS[2]:g}. Adaptive: max actual <= 10x tol up to 0.5 s; over 2 s on the '
             'free and PD cases no worse than DOP853 at the same tolerances (same run).', '',
             'Columns: *max actual* / *max estimated* (rad or m over the horizon), *judged* '
             'samples / samples in the horizon, actual/estimated *median*, *p95*, *max*, '
             '*est/act med* = estimated/actual at the median.', '',
             'Pruned: ' + '; '.join(PRUNED) + '.', '',
             '| configuration | predictions | pass | judged samples | worst actual/estimated '
             '| largest est/act median |', '|---|---|---|---|---|---|'] + summary_rows(rows) + [
             '', '| case | config | T (s) | max actual | max estimated | judged | median | p95 '
             '| max | est/act med | bounds | adaptive |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for r in sorted(rows, key=lambda r: r['ok']):
        lines.append(_fmt_row(r))
    lines += ['', '## What the estimate costs', '',
              'Per prediction: CPU (ms, mean of repeated calls over >= 0.2 s), '
              '*companion evals* = attempted steps / all residual evaluations, *companion CPU* '
              '<= attempts x one companion-length residual (from Python, glue included), '
              '*propagation* = per accepted step (step_map differencing) x steps; *estimate* '
              '= their sum / prediction CPU; *kernel*: the engine\'s own timer of its kernel '
              'calls (wall clock, so above the CPU on a loaded machine). Not included: the '
              'companion\'s LU factorisations (half of the LU count) and the start '
              'sensitivities assembled with each factorisation (no engine timer; see the '
              'script\'s docstring).', '',
              '| case | config | T (s) | CPU (ms) | kernel (ms) | steps | residual evals | '
              'Jacobians | LU | companion evals | companion residual (us) | base residual (us) '
              '| companion CPU | propagation (us/step) | propagation CPU | estimate |',
              '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for c in res['cost']:
        lines.append(
            f"| {c['case']} | {c['config']} | {c['horizon']:g} | {c['cpu'] * 1e3:.2f} | "
            f"{c['kernel'] * 1e3:.2f} | {c['steps']} | {c['residual_evaluations']} | "
            f"{c['jacobian_evaluations']} | {c['lu_decompositions']} | "
            f"{c['residual_share']:.0%} | {c['companion_residual_us']:.1f} | "
            f"{c['base_residual_us']:.1f} | {c['companion_cpu_share']:.0%} | "
            f"{fmt(c['propagation_us'], '.1f')} | {_pct(c['propagation_cpu_share'])} | "
            f"**{c['estimate_share']:.0%}** |")
    lines += ['', 'Target: the estimate costs <= 25 % of the prediction\'s CPU.', '']
    (out_dir / 'calibration.md').write_text('\n'.join(lines) + '\n')


def run(quick=False, out_dir=RESULTS, log=print):
    """Run the matrix and the cost measurement; write the report; return the results."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = QUICK_CASES if quick else matrix_case_names() + list(CONTACT_CASES)
    configs = tuple(CONFIGS)
    horizons = QUICK_HORIZONS if quick else HORIZONS
    res = dict(header=run_header('bench_calibration.py', quick), quick=quick, rows=[])
    for name in names:
        prob = load_problem(name)
        for h in horizons_of(prob, horizons):
            for label in configs:
                row = run_one(prob, label, h)
                res['rows'].append(row)
                s = row.get('summary', {})
                log(f"{name:22s} {label:14s} {h:5g} s  {'ok ' if row['ok'] else 'BAD'} "
                    f"{row['cpu']:7.3f} s  actual {s.get('max_actual', math.nan):.1e} est "
                    f"{s.get('max_estimated', math.nan):.1e} p95 {s.get('p95', math.nan):.3g} "
                    f"max {s.get('max', math.nan):.3g} over "
                    f"{s.get('overestimate_median', math.nan):.3g}"
                    f"  {row.get('adaptive_check', '')} {'' if row['ok'] else row['why']}")
    log('estimate cost')
    res['cost'] = cost_rows(quick, log)
    report(res, out_dir)
    (out_dir / 'calibration.json').write_text(json.dumps(res, default=float))
    return res


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true',
                        help='smoke test: six cases, every configuration, 50 ms and 0.5 s')
    parser.add_argument('--out', default=str(RESULTS), help='result directory')
    args = parser.parse_args()
    start = time.time()
    run(args.quick, args.out)
    print(f'wrote {args.out}/calibration.md in {time.time() - start:.0f} s')


if __name__ == '__main__':
    sys.exit(main())
