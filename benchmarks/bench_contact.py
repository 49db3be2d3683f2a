# SPDX-License-Identifier: Apache-2.0
"""Foot-ground contact (issue 8): HOP vs SciPy DOP853 / Radau work-precision, and step cost.

    python benchmarks/bench_contact.py [--quick] [--out benchmarks/results]

Writes ``contact.md`` and ``contact_<case>.png`` into ``--out``. Two parts:

1. Work-precision on the contact scenarios of
   :func:`dynamic_predictor.reference.contact_cases.get_contact_case` over a window
   (:data:`WINDOWS`) that contains their touch-downs (and, for the trot, a lift-off), restarted
   from the committed reference state at the window start (``test/data/
   contact_reference_<case>.npz``). Error = max over the reference's sample times (every 10 ms,
   the window end included) of the max-norm of ``pin.difference(q_ref, q)`` (base pose and
   joints, m / rad) against the committed SciPy DOP853 reference (rtol = atol = 1e-11); its own
   accuracy is estimated by its difference to the committed MuJoCo reference over the same
   window (errors below it are not resolved). The end error is reported too. Methods:
   SciPy DOP853 and Radau on ``pin.aba`` + ``contact_generalized_force`` (the committed
   reference's right-hand side, :func:`dynamic_predictor.reference.contact_reference.
   simulate_aba_contact`: restarted at every command sample, rtol = atol = tol) at several
   tolerances; HOP adaptive (``PredictorConfig(step=None, rtol=atol=tol)``) and HOP fixed steps
   (1, 0.5, 0.25 ms; ``engine='auto'``, i.e. the compiled stepper where eligible -- the engine
   actually used is reported). A run that fails (solver message, exception or CPU budget) is
   listed as failed with its message.
2. Per-step cost with four feet in contact: a fixed-step HOP prediction (compiled stepper)
   from the settled state at the end of the committed ``solo12_stand`` / ``go2_stand``
   reference (all feet loaded), CPU time per step as a ratio to ``pin.rnea`` measured in the
   same run, interleaved; the same prediction with the contact model removed; and the kernel
   residual / exact partial series (``TaylorKernel.residual`` / ``residual_and_partials``) with
   and without contact.

Measurement: CPU time of this process (``time.process_time``; BLAS threads pinned to 1), median
of repeats for short runs (:data:`REPEATS_BELOW`). The machine is shared and noisy, so times
are also given in units of one right-hand-side evaluation of the SciPy baselines (``pin.aba``
+ PD + contact), measured in the same run, and the comparisons are ratios of runs made in the
same process one after the other.
"""

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import datetime  # noqa: E402
import pathlib  # noqa: E402
import platform  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
import scipy  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))

from predictor_cases import max_position_error  # noqa: E402

from bench_predictor import pareto  # noqa: E402  (same Pareto front as the predictor benchmark)

from dynamic_predictor.model import TaylorKernel  # noqa: E402
from dynamic_predictor.predictor import Predictor, PredictorConfig  # noqa: E402
from dynamic_predictor.reference.contact_cases import get_contact_case  # noqa: E402
from dynamic_predictor.reference.contact_reference import (  # noqa: E402
    AbaContactDynamics,
    held_index,
    simulate_aba_contact,
)

DATA = ROOT / 'test' / 'data'
#: case -> (window start, window end) in s, full run (sized so that the whole benchmark
#: takes ~10 min on the shared 2-core machine). solo12_stand / go2_stand: release,
#: touch-down (~5-7 ms) and the first 0.1 s of the landing transient; solo12_trot:
#: touch-down of (FL, HR) at ~0.455 s, lift-off of (FR, HL) at ~0.505 s, their touch-down
#: at ~0.665 s.
WINDOWS = {'solo12_stand': (0.0, 0.1), 'solo12_trot': (0.4, 0.7), 'go2_stand': (0.0, 0.1)}
#: --quick: short windows (a smoke test; the stand window contains the touch-down)
QUICK_WINDOWS = {'solo12_stand': (0.0, 0.02), 'solo12_trot': (0.45, 0.47)}
#: Radau (finite-difference Jacobians, restarted at every 1 ms command sample) at 1e-10
#: would take minutes per run on the trot window: stopped at 1e-8
SCIPY_TOLS = {'DOP853': (1e-4, 1e-6, 1e-8, 1e-10), 'Radau': (1e-4, 1e-6, 1e-8)}
QUICK_SCIPY_TOLS = {'DOP853': (1e-4, 1e-8), 'Radau': (1e-4, 1e-6)}
#: HOP (p, q, g) -> adaptive tolerances
HOP_ADAPTIVE = {(2, 3, 2): (1e-4, 1e-6, 1e-8, 1e-10), (3, 4, 3): (1e-4, 1e-6, 1e-8, 1e-10)}
QUICK_HOP_ADAPTIVE = {(2, 3, 2): (1e-6,), (3, 4, 3): (1e-8,)}
#: HOP (p, q, g) of the fixed-step runs, and their steps (divide both command periods)
HOP_FIXED_METHODS = ((2, 3, 2), (3, 4, 3))
HOP_FIXED_STEPS = (1e-3, 5e-4, 2.5e-4)
CPU_BUDGET = 90.0         # s per run (full); a run over it is reported as failed
QUICK_CPU_BUDGET = 20.0
REPEATS_BELOW = 1.0       # s: runs shorter than this are repeated ...
REPEATS = 3               # ... this many times (median), 1 in --quick
ERROR_LEVELS = (1e-4, 1e-6, 1e-8, 1e-10)   # m / rad: equal-error comparison points
ANOMALY_ERROR = 1e-3      # m / rad: a successful run this far off is listed as an anomaly
ANOMALY_TOL_FACTOR = 100.0   # adaptive runs: max error / tol above this is listed too
RHS_CALLS = 300           # right-hand-side calls per timing batch
RNEA_CALLS = 5000         # pin.rnea calls per timing batch
#: part 2: steps, horizon (steps) and HOP methods of the per-step cost
STEP_COST_H = 1e-3
STEP_COST_STEPS = 100
QUICK_STEP_COST_STEPS = 20
#: the marginal step cost is measured between horizons of n and LONG_FACTOR * n steps (the
#: difference drops the per-prediction start procedure)
LONG_FACTOR = 3
STEP_COST_METHODS = ((2, 3, 2), (3, 4, 3))
STEP_COST_REPEATS = 5
KERNEL_ORDERS = (4, 8)    # polynomial degree N = order K of the kernel-residual timing
KERNEL_CALLS = 2000
STEP_ROBOTS = {'solo12': 'solo12_stand', 'go2': 'go2_stand'}   # robot -> settled reference


class BudgetExceeded(RuntimeError):
    """A run used more CPU time than its budget."""


def _on_budget(signum, frame):
    raise BudgetExceeded('CPU budget exceeded')


class cpu_budget:
    """Context manager: raise :class:`BudgetExceeded` after ``seconds`` of process CPU time.

    Uses ``ITIMER_PROF`` (process CPU time); the exception is raised in the Python code that
    runs when the timer fires (SciPy's right-hand side, the predictor's step loop).
    """

    def __init__(self, seconds):
        self.seconds = seconds

    def __enter__(self):
        self.old = signal.signal(signal.SIGPROF, _on_budget)
        signal.setitimer(signal.ITIMER_PROF, self.seconds)
        return self

    def __exit__(self, *exc):
        signal.setitimer(signal.ITIMER_PROF, 0.0)
        signal.signal(signal.SIGPROF, self.old)
        return False


# ------------------------------------------------------------------------------ problems
@dataclasses.dataclass
class Problem:
    """A case restricted to a window of its committed reference."""

    key: str
    case: object
    t0: float
    t1: float
    ref: dict      # arrays of the committed reference inside the window

    @property
    def duration(self):
        return self.t1 - self.t0


def load_problem(key, window):
    """The case ``key`` over ``window`` with the committed reference samples inside it."""
    case = get_contact_case(key)
    data = np.load(DATA / f'contact_reference_{key}.npz')
    t = data['t']
    t0, t1 = window
    sel = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
    if not (np.isclose(t[sel][0], t0) and np.isclose(t[sel][-1], t1)):
        raise ValueError(f'{key}: window {window} does not start and end on reference samples')
    ref = {k: data[k][sel] for k in ('t', 'dop_q', 'dop_v', 'mj_q', 'mj_force')}
    return Problem(key, case, float(t[sel][0]), float(t[sel][-1]), ref)


def contact_events(prob):
    """Text: which feet are loaded at the first sample and the changes inside the window."""
    fz = prob.ref['mj_force'][:, :, 2]
    loaded = fz > 1e-3 * max(float(fz.max()), 1e-12)
    names = [pt.frame for pt in prob.case.robot_model().contact.points]
    out = [f'{prob.ref["t"][0]:g} s: ' + (', '.join(n for n, on in zip(names, loaded[0]) if on)
                                          or 'none')]
    for i in range(1, len(loaded)):
        for n, a, b in zip(names, loaded[i - 1], loaded[i]):
            if a != b:
                out.append(f'{n} {"down" if b else "up"} in ({prob.ref["t"][i - 1]:g}, '
                           f'{prob.ref["t"][i]:g}] s')
    return '; '.join(out)


# ------------------------------------------------------------------------------ runs
def method_list(quick):
    """(family, label, kind, params) of every run on a problem."""
    out = []
    for meth, tols in (QUICK_SCIPY_TOLS if quick else SCIPY_TOLS).items():
        for tol in tols:
            out.append((f'SciPy {meth}', f'tol={tol:g}', 'scipy', dict(method=meth, tol=tol)))
    for (p, q, g), tols in (QUICK_HOP_ADAPTIVE if quick else HOP_ADAPTIVE).items():
        for tol in tols:
            out.append((f'HOP p={p} q={q} g={g} adaptive', f'tol={tol:g}', 'hop',
                        dict(p=p, q=q, g=g, step=None, tol=tol)))
    for p, q, g in HOP_FIXED_METHODS:
        for h in HOP_FIXED_STEPS:
            out.append((f'HOP p={p} q={q} g={g} fixed', f'h={h * 1e3:g}ms', 'hop',
                        dict(p=p, q=q, g=g, step=h, tol=None)))
    return out


class Runner:
    """Runs the methods of one problem and measures its baselines."""

    def __init__(self, prob, budget):
        self.prob = prob
        self.budget = budget
        self.model = prob.case.robot_model()
        self.q0 = prob.ref['dop_q'][0].copy()
        self.v0 = prob.ref['dop_v'][0].copy()
        self.ts = prob.ref['t']

    def error(self, q):
        """(max over samples, at the end) of the position error against the reference."""
        return (max_position_error(self.model, self.prob.ref['dop_q'], q),
                max_position_error(self.model, self.prob.ref['dop_q'][-1:], q[-1:]))

    def ref_floor(self):
        """The reference's own accuracy: DOP853 (1e-11) vs MuJoCo RK4 + Richardson."""
        return max_position_error(self.model, self.prob.ref['dop_q'], self.prob.ref['mj_q'])

    def rhs_cost(self, repeats):
        """Median CPU seconds of one SciPy right-hand side (pin.aba + PD + contact)."""
        dyn = AbaContactDynamics(self.model, self.prob.case.command)
        dyn.k = held_index(self.prob.case.command, self.prob.t0)
        y = np.concatenate([self.q0, self.v0])
        times = []
        for _ in range(repeats):
            c0 = time.process_time()
            for _ in range(RHS_CALLS):
                dyn(self.prob.t0, y)
            times.append((time.process_time() - c0) / RHS_CALLS)
        return float(np.median(times))

    def run_once(self, kind, par):
        """One run; returns (ok, q at the samples or None, info dict)."""
        if kind == 'scipy':
            res = simulate_aba_contact(self.model, self.q0, self.v0, self.prob.case.command,
                                       self.ts, method=par['method'], rtol=par['tol'],
                                       atol=par['tol'])
            info = {'nfev': res.nfev}
            if not res.success:
                info['message'] = res.message
                return False, None, info
            return True, res.q, info
        cfg = PredictorConfig(p=par['p'], q=par['q'], integrals=par['g'], step=par['step'],
                              **({} if par['tol'] is None else
                                 dict(rtol=par['tol'], atol=par['tol'])))
        pred = Predictor(self.model, cfg)
        traj = pred.predict(self.q0, self.v0, self.prob.duration, t0=self.prob.t0,
                            command=self.prob.case.command)
        info = {'steps': traj.info['steps'], 'newton': traj.info['newton_iterations'],
                'engine': 'compiled' if pred._stepper is not None else 'python'}
        if traj.info.get('rejected_steps'):
            info['rejected'] = traj.info['rejected_steps']
        for key, name in (('split_steps', 'split'), ('failed_solves', 'failed solves')):
            if traj.info.get(key):
                info[name] = traj.info[key]
        if not traj.success:
            info['message'] = traj.message
            return False, None, info
        q, _ = traj.at(self.ts)
        return True, q, info

    def run(self, family, label, kind, par, repeats):
        """Timed run(s): median CPU time; errors of the last run."""
        times, ok, q, info = [], False, None, {}
        n_rep = 1
        while len(times) < n_rep:
            c0 = time.process_time()
            try:
                with cpu_budget(self.budget):
                    ok, q, info = self.run_once(kind, par)
            except BudgetExceeded:
                ok, q, info = False, None, {'message': f'over the CPU budget ({self.budget:g} s)'}
            except Exception as exc:     # reported, not hidden
                ok, q, info = False, None, {'message': f'{type(exc).__name__}: {exc}'}
            times.append(time.process_time() - c0)
            if not ok:
                break
            if len(times) == 1 and times[0] < REPEATS_BELOW:
                n_rep = repeats
        err, err_end = self.error(q) if ok else (np.nan, np.nan)
        return dict(family=family, label=label, kind=kind, ok=ok, err=err, err_end=err_end,
                    time=float(np.median(times)), n_timed=len(times), info=info)


# ------------------------------------------------------------------------------ analysis
def time_at_error(runs, target):
    """CPU time to reach ``target`` on the runs' Pareto front, log-log interpolated.

    Returns ``(time or None, cheapest measured run meeting target or None)``; ``None`` when no
    run reaches the target. If the cheapest run already meets it, its own time (no
    extrapolation).
    """
    front = pareto(runs)
    for i, r in enumerate(front):
        if r['err'] <= target:
            if i == 0:
                return r['time'], r
            a = front[i - 1]
            s = (np.log(target) - np.log(a['err'])) / (np.log(r['err']) - np.log(a['err']))
            return float(np.exp(np.log(a['time']) + s * (np.log(r['time'])
                                                        - np.log(a['time'])))), r
    return None, None


GROUPS = (   # (name, predicate on family) compared at equal error
    ('HOP (best of all)', lambda f: f.startswith('HOP')),
    ('HOP fixed', lambda f: f.startswith('HOP') and f.endswith('fixed')),
    ('HOP adaptive', lambda f: f.startswith('HOP') and f.endswith('adaptive')),
    ('SciPy DOP853', lambda f: f == 'SciPy DOP853'),
    ('SciPy Radau', lambda f: f == 'SciPy Radau'),
)


def group_runs(runs, name):
    sel = dict(GROUPS)[name]
    return [r for r in runs if sel(r['family'])]


def fmt_e(e):
    return 'fail' if e is None or not np.isfinite(e) else f'{e:.2e}'


def fmt_t(t):
    return '—' if t is None else f'{t:.3g}'


def _names(runs):
    return ', '.join(f'{r["family"].replace("HOP ", "")} {r["label"]}' for r in runs)


def verdicts(runs, floor):
    """Equal-error table rows and verdict sentences (HOP vs DOP853 / Radau)."""
    levels = [e for e in ERROR_LEVELS if e > floor]
    rows = ['| method group | ' + ' | '.join(f'CPU [s] at {e:g}' for e in levels) + ' |',
            '|---|' + '---|' * len(levels)]
    at = {}
    for name, _ in GROUPS:
        rs = group_runs(runs, name)
        at[name] = [time_at_error(rs, e) for e in levels]
        cells = []
        for t, r in at[name]:
            cells.append('not reached' if t is None else
                         f'{t:.3g} ({r["family"].replace("HOP ", "")} {r["label"]})'
                         if name.startswith('HOP (best') else f'{t:.3g}')
        rows.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    sentences = []
    for base in ('SciPy DOP853', 'SciPy Radau'):
        parts = []
        for i, e in enumerate(levels):
            th, _ = at['HOP (best of all)'][i]
            tb, _ = at[base][i]
            if th is None and tb is None:
                parts.append(f'{e:g}: neither reached')
            elif th is None:
                parts.append(f'{e:g}: HOP not reached ({base} {tb:.3g} s)')
            elif tb is None:
                longest = max((r['time'] for r in group_runs(runs, base)), default=np.nan)
                parts.append(f'{e:g}: {base} not reached (its longest run {longest:.3g} s; '
                             f'HOP {th:.3g} s: > {longest / th:.3g}x)')
            else:
                parts.append(f'{e:g}: **{tb / th:.3g}x** ({base} {tb:.3g} s, HOP {th:.3g} s)')
        sentences.append(f'- HOP vs {base}, interpolated speed-up at equal max error '
                         f'(m / rad): ' + '; '.join(parts) + '.')
    fixed = [r for r in runs if r['family'].endswith('fixed')]
    failed = [r for r in fixed if not r['ok']]
    if fixed:
        off = [r for r in fixed if r['ok'] and r['err'] > ANOMALY_ERROR]
        sentences.append(f'- HOP fixed steps: {len(fixed) - len(failed)} of {len(fixed)} runs '
                         'reported success' + (f' (failed: {_names(failed)})' if failed else '')
                         + (f'; {len(off)} of those are off by more than {ANOMALY_ERROR:g} '
                            f'm / rad ({_names(off)}; see the anomalies)' if off else '') + '.')
    return rows, sentences


# ------------------------------------------------------------------------------ plot
def plot_problem(prob, runs, floor, path):
    """Work-precision plot: max error vs CPU time per family (failed runs omitted)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    fams = {}
    for r in runs:
        fams.setdefault(r['family'], []).append(r)
    floor_plot = 1e-15
    for fam, rs in fams.items():
        ok = [r for r in rs if r['ok']]
        if not ok:
            continue
        style = dict(marker='o', ms=4, lw=1.5) if fam.startswith('HOP') else \
            dict(marker='s', ms=4, lw=1, ls='--')
        ax.loglog([r['time'] for r in ok], [max(r['err'], floor_plot) for r in ok],
                  label=fam, **style)
        for r in ok:
            ax.annotate(r['label'].split('=')[1], (r['time'], max(r['err'], floor_plot)),
                        fontsize=5, alpha=0.7)
    if np.isfinite(floor) and floor > 0:
        ax.axhline(floor, color='0.5', lw=0.8, ls='-.', label='reference accuracy')
    ax.grid(True, which='both', alpha=0.3)
    ax.set_xlabel('CPU time [s]')
    ax.set_ylabel('max position error over samples [m / rad]')
    ax.set_title(f'{prob.key}, window [{prob.t0:g}, {prob.t1:g}] s (lower left is better)',
                 fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ------------------------------------------------------------------------------ part 2
def _settled_state(case_name):
    """The last sample of a committed stand reference (all four feet loaded)."""
    data = np.load(DATA / f'contact_reference_{case_name}.npz')
    fz = data['mj_force'][-1, :, 2]
    if not np.all(fz > 0):
        raise RuntimeError(f'{case_name}: not all feet loaded at the end of the reference')
    return float(data['t'][-1]), data['dop_q'][-1].copy(), data['dop_v'][-1].copy(), fz


COMMANDS = ('held', 'schedule')   # part 2: the command variants (see step_cost)


def step_cost(robot, n_steps, repeats):
    """Per-step cost of fixed-step HOP (compiled) with four feet in contact, vs ``pin.rnea``.

    From the settled state at the end of the robot's stand reference, ``n_steps`` and
    ``LONG_FACTOR * n_steps`` steps of ``STEP_COST_H`` (their difference gives the marginal
    cost of a step, without the start procedure of a prediction), with and without the
    contact model, under two commands: ``held`` = the
    case's last command sample held constant (one input segment: the steps run back to back in
    the compiled stepper) and ``schedule`` = the case's command schedule over its last
    ``n_steps * STEP_COST_H`` seconds (a new input segment at every command sample, 1 kHz for
    solo12, 500 Hz for go2). Repeats are interleaved with ``pin.rnea`` batches; medians. Also
    the kernel residual and exact partial series with and without contact, same state.
    """
    from dynamic_predictor.inputs import CommandSchedule

    case = get_contact_case(STEP_ROBOTS[robot])
    t_end, q0, v0, fz = _settled_state(case.name)
    horizons = (n_steps * STEP_COST_H, LONG_FACTOR * n_steps * STEP_COST_H)
    horizon = horizons[0]
    c = case.command
    held = CommandSchedule.hold(c.q_des[-1], c.v_des[-1], c.tau_ff[-1], c.kp[-1], c.kd[-1])
    # (command, t0) per variant and horizon: the schedule runs up to its last sample
    commands = {('held', H): (held, 0.0) for H in horizons}
    commands.update({('schedule', H): (c, t_end - H) for H in horizons})
    with_c = case.robot_model()
    without = case.robot_model()
    without.set_contact(None)
    pm = with_c.pin_model
    data = pm.createData()
    a0 = np.zeros(pm.nv)
    out = dict(robot=robot, nv=pm.nv, fz=fz.tolist(), horizon=horizon, runs={},
               command_rate=case.params['command_rate'])
    preds = {}
    for (p, q, g) in STEP_COST_METHODS:
        for contact, model in (('contact', with_c), ('no contact', without)):
            cfg = PredictorConfig(p=p, q=q, integrals=g, step=STEP_COST_H, engine='compiled')
            for cmd in COMMANDS:
                key = (p, q, g, contact, cmd)
                try:
                    preds[key] = Predictor(model, cfg)
                except ValueError as exc:
                    out['runs'][key] = dict(failed=str(exc))
    cpu = {(k, H): [] for k in preds for H in horizons}
    rnea = []
    info = {}
    for rep in range(repeats + 1):          # the first round is a warm-up
        for key, pred in preds.items():
            for H in horizons:
                if key in out['runs']:
                    continue
                command, t0 = commands[(key[4], H)]
                c0 = time.process_time()
                try:
                    traj = pred.predict(q0, v0, H, t0=t0, command=command)
                except Exception as exc:     # reported, not hidden
                    out['runs'][key] = dict(failed=f'{type(exc).__name__}: {exc}')
                    continue
                dt = time.process_time() - c0
                if not traj.success:
                    out['runs'][key] = dict(failed=traj.message, steps=traj.info['steps'])
                    continue
                if rep:
                    cpu[(key, H)].append(dt)
                info[(key, H)] = traj.info
        c0 = time.process_time()
        for _ in range(RNEA_CALLS):
            pin.rnea(pm, data, q0, v0, a0)
        if rep:
            rnea.append((time.process_time() - c0) / RNEA_CALLS)
    t_rnea = float(np.median(rnea))
    out['rnea'] = t_rnea
    for key in preds:
        if key in out['runs'] or not all(cpu[(key, H)] for H in horizons):
            continue
        short, long_ = ((info[(key, H)], float(np.median(cpu[(key, H)]))) for H in horizons)
        n = short[0]['steps']
        marginal = (long_[1] - short[1]) / (long_[0]['steps'] - n)
        out['runs'][key] = dict(steps=n, cpu=short[1], step=short[1] / n,
                                ratio=short[1] / n / t_rnea, marginal=marginal,
                                marginal_ratio=marginal / t_rnea,
                                newton=short[0]['newton_iterations'] / n,
                                lu=short[0]['lu_decompositions'] / n)
    # kernel residual / exact partials with and without contact
    rng = np.random.default_rng(0)
    kern = {'contact': TaylorKernel(with_c), 'no contact': TaylorKernel(without)}
    out['kernel'] = {}
    calls = {'residual': KERNEL_CALLS, 'residual_and_partials': KERNEL_CALLS // 10}
    for N in KERNEL_ORDERS:
        X = np.zeros((N + 1, pm.nv))
        X[1:] = 1e-3 * rng.normal(size=(N, pm.nv))
        V = 1e-2 * rng.normal(size=(N + 1, pm.nv))
        V[0] = v0
        for name, k in kern.items():
            for what in calls:
                fn = getattr(k, what)
                fn(q0, X, V, order=N)
                ts = []
                for _ in range(repeats):
                    c0 = time.process_time()
                    for _ in range(calls[what]):
                        fn(q0, X, V, order=N)
                    ts.append((time.process_time() - c0) / calls[what])
                out['kernel'][(N, what, name)] = float(np.median(ts))
    c0 = time.process_time()
    for _ in range(RNEA_CALLS):
        pin.rnea(pm, data, q0, v0, a0)
    out['rnea_kernel'] = (time.process_time() - c0) / RNEA_CALLS
    return out


# ------------------------------------------------------------------------------ report
USED = ['dynamic_predictor', 'test/predictor_cases.py', 'test/data', 'benchmarks/bench_contact.py']


def git_commit():
    """Short commit hash, with the files used by the benchmark that differ from it."""
    try:
        out = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', '--short', 'HEAD'],
                             capture_output=True, text=True, check=True)
        dirty = subprocess.run(['git', '-C', str(ROOT), 'status', '--porcelain', '--', *USED],
                               capture_output=True, text=True).stdout
        files = ', '.join(line[3:] for line in dirty.splitlines())
        return out.stdout.strip() + (f' (+ uncommitted changes in {files})' if files else '')
    except (OSError, subprocess.CalledProcessError):
        return 'unknown'


def _info_text(r):
    info = dict(r['info'])
    msg = info.pop('message', None)
    text = ', '.join(f'{k} {v}' for k, v in info.items())
    if not r['ok']:
        text = (text + '; **failed**: ' + (msg or 'no message')).strip('; ')
    return text


def write_report(path, args, probs, results, steps, t_total, commit):
    """Write contact.md."""
    now = datetime.datetime.now(datetime.timezone.utc)
    lines = ['# Foot-ground contact: HOP vs SciPy DOP853 / Radau, and step cost', '',
             f'Generated by `python benchmarks/bench_contact.py{" --quick" if args.quick else ""}`'
             f' on {now:%Y-%m-%d %H:%M} UTC, commit {commit} (at the start of the run); '
             f'{platform.machine()}, {os.cpu_count()} cores (shared: other jobs were running, '
             f'load average at the end {os.getloadavg()[0]:.1f}), Python '
             f'{platform.python_version()}, NumPy {np.__version__}, SciPy {scipy.__version__}, '
             f'Pinocchio {pin.__version__}. Total benchmark time {t_total / 60:.1f} min.', '']
    if args.quick:
        lines += ['**Quick smoke mode: short windows, few methods, single timings — numbers '
                  'are not meaningful.**', '']
    summary = []
    body = ['## Method', '',
            '- Problems: the contact cases of `dynamic_predictor/reference/contact_cases.py` '
            '(contact law of `dynamic_predictor/model/contact.py`, robot configs '
            '`solo12_ground` / `go2_ground`) over a window containing their touch-downs, every '
            'run restarted from the committed reference state (SciPy DOP853, rtol = atol = '
            '1e-11, `test/data/contact_reference_<case>.npz`) at the window start, under the '
            'case\'s zero-order-hold command schedule.',
            '- Error: max over the reference samples in the window (every 10 ms, end included) '
            'of the max-norm of `pin.difference(q_ref, q)` (base pose and joints, m / rad); '
            '"end error" the same at the window end only. "Reference accuracy" = the same '
            'measure between the committed DOP853 and MuJoCo (RK4 at 1e-5 s, Richardson) '
            'references: errors below it are not resolved.',
            '- SciPy: `simulate_aba_contact` (`pin.aba` + PD + `contact_generalized_force`, '
            'restarted at every command sample as the reference is; finite-difference '
            'Jacobians for Radau), rtol = atol = tol. HOP: `Predictor.predict` with the '
            'command schedule; adaptive: `PredictorConfig(step=None, rtol=tol, atol=tol)` '
            '(Python path); fixed: default Newton tolerances, `engine=\'auto\'` (the engine '
            'used is in the run table: the compiled stepper where eligible). HOP\'s time is '
            '`predict()` only (the dense output at the samples is not timed; SciPy\'s sample '
            'output is inside its timing).',
            f'- Time: CPU time of this process (`time.process_time`, BLAS threads pinned to 1); '
            f'runs shorter than {REPEATS_BELOW:g} s: median of {args.repeats} runs. CPU budget '
            f'{args.budget:g} s per run (a run over it is reported as failed). "RHS evals" = '
            'the time in units of one SciPy right-hand side (`pin.aba` + PD + contact, '
            'measured in the same run): the machine is shared and noisy, ratios within one '
            'run are what counts.',
            '- Equal-error comparison: CPU time to reach a max error on the Pareto front of a '
            'group of runs (log-log interpolation between the last run above and the first '
            'below the level; the cheapest run\'s own time if it already meets it), at the '
            'levels above the reference accuracy; speed-up = baseline time / HOP time.', '',
            '## Problems', '',
            '| case | window [s] | contact events (reference forces) | reference accuracy '
            '[m / rad] | RHS eval [us] | pin.rnea [us] |', '|---|---|---|---|---|---|']
    for prob in probs:
        R = results[prob.key]
        body.append(f'| {prob.key} | [{prob.t0:g}, {prob.t1:g}] | {R["events"]} | '
                    f'{fmt_e(R["floor"])} | {R["rhs"] * 1e6:.0f} | {R["rnea"] * 1e6:.2f} |')
    body.append('')
    for prob in probs:
        R = results[prob.key]
        rows, sent = verdicts(R['runs'], R['floor'])
        body += [f'## {prob.key}, window [{prob.t0:g}, {prob.t1:g}] s', '',
                 f'![{prob.key}](contact_{prob.key}.png)', '',
                 'CPU time to reach a max error (interpolated on each group\'s Pareto front):',
                 '', *rows, '', *sent, '',
                 '| family | setting | max error [m / rad] | end error | CPU [s] | '
                 'CPU [RHS evals] | timed runs | work |', '|---|---|---|---|---|---|---|---|']
        for r in R['runs']:
            body.append(f'| {r["family"]} | {r["label"]} | {fmt_e(r["err"])} | '
                        f'{fmt_e(r["err_end"])} | {r["time"]:.3g} | '
                        f'{r["time"] / R["rhs"]:.3g} | {r["n_timed"]} | {_info_text(r)} |')
        body.append('')
        summary += [f'- **{prob.key}** [{prob.t0:g}, {prob.t1:g}] s: ' + s[2:] for s in sent]
    # part 2
    body += anomaly_lines(probs, results)
    body += ['## Per-step cost with four feet in contact', '',
             f'Fixed-step HOP, h = {STEP_COST_H * 1e3:g} ms, `engine=\'compiled\'`, from the '
             'settled state at the end of the committed stand reference (all four feet '
             'loaded; vertical forces in the table). Command "held" = the case\'s last '
             'command sample held constant (one input segment: the steps run back to back in '
             'the compiled stepper; the pure per-step cost); "schedule" = the case\'s command '
             'schedule over its last horizon (a new input segment at every command sample, '
             'i.e. every step for solo12 at 1 kHz, every 2nd for go2 at 500 Hz). "no contact" '
             '= the same prediction with the contact model removed (the robot then falls: '
             'Newton work in the columns). Step cost = median CPU time of a prediction over the '
             'horizon / its steps (start procedure included); marginal step = (CPU of a '
             f'{LONG_FACTOR}x longer horizon - CPU of the horizon) / (difference of their '
             'steps): the cost of one more step. Ratios to `pin.rnea` (from Python, same '
             'robot and state) measured in the same run, interleaved.', '',
             '| robot | nv | foot forces z [N] | method | command | contact | steps | '
             'step CPU [us] | step / pin.rnea | marginal step [us] | marginal / pin.rnea | '
             'Newton it. / step | LU / step |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for s in steps:
        forces = ', '.join(f'{f:.1f}' for f in s['fz'])
        for (p, q, g) in STEP_COST_METHODS:
            for cmd in COMMANDS:
                for contact in ('contact', 'no contact'):
                    d = s['runs'].get((p, q, g, contact, cmd), dict(failed='not run'))
                    lead = (f'| {s["robot"]} | {s["nv"]} | {forces} | p={p} q={q} g={g} | '
                            f'{cmd} | {contact} |')
                    if 'failed' in d:
                        body.append(lead + f' **failed**: {d["failed"]} |' + ' |' * 6)
                        continue
                    body.append(lead + f' {d["steps"]} | {d["step"] * 1e6:.0f} | '
                                f'{d["ratio"]:.0f}x | {d["marginal"] * 1e6:.0f} | '
                                f'{d["marginal_ratio"]:.0f}x | {d["newton"]:.2f} | '
                                f'{d["lu"]:.2f} |')
    body += ['', 'Kernel series at the same state (CPU per call from Python, ratio to '
             '`pin.rnea` measured right after), with and without the four contacts:', '',
             '| robot | order N | call | no contact [us] | contact [us] | no contact / rnea | '
             'contact / rnea | contact / no contact |', '|---|---|---|---|---|---|---|---|']
    for s in steps:
        r0 = s['rnea_kernel']
        for N in KERNEL_ORDERS:
            for what in ('residual', 'residual_and_partials'):
                a = s['kernel'][(N, what, 'no contact')]
                b = s['kernel'][(N, what, 'contact')]
                body.append(f'| {s["robot"]} | {N} | {what} | {a * 1e6:.1f} | {b * 1e6:.1f} | '
                            f'{a / r0:.1f}x | {b / r0:.1f}x | {b / a:.2f} |')
    body.append('')
    for s in steps:
        for (p, q, g) in STEP_COST_METHODS:
            parts = []
            for cmd in COMMANDS:
                d = s['runs'].get((p, q, g, 'contact', cmd), {})
                d0 = s['runs'].get((p, q, g, 'no contact', cmd), {})
                what = ('held command' if cmd == 'held' else
                        f'{s["command_rate"]:g} Hz command schedule')
                if 'ratio' not in d:
                    parts.append(f'{what}: failed ({d.get("failed", "not run")})')
                    continue
                extra = (f'; without contact {d0["ratio"]:.0f}x, marginal '
                         f'{d0["marginal_ratio"]:.0f}x' if 'ratio' in d0 else '')
                parts.append(f'{what}: {d["step"] * 1e6:.0f} us = **{d["ratio"]:.0f}x '
                             f'`pin.rnea`** over {d["steps"]} steps, marginal step '
                             f'{d["marginal"] * 1e6:.0f} us = {d["marginal_ratio"]:.0f}x '
                             f'({d["newton"]:.2f} Newton it., {d["lu"]:.2f} LU per step'
                             f'{extra})')
            summary.append(f'- {s["robot"]} fixed step with four feet in contact (compiled, '
                           f'h = {STEP_COST_H * 1e3:g} ms, p={p} q={q} g={g}): '
                           + '; '.join(parts) + '.')
        N = max(KERNEL_ORDERS)
        a = s['kernel'][(N, 'residual', 'no contact')]
        b = s['kernel'][(N, 'residual', 'contact')]
        summary.append(f'- {s["robot"]} kernel residual at N = {N}: {b / s["rnea_kernel"]:.1f}x '
                       f'`pin.rnea` with contact vs {a / s["rnea_kernel"]:.1f}x without '
                       f'({b / a:.2f}x).')
    summary += [line for line in anomaly_lines(probs, results)[2:] if line.startswith('- ')
                and line != '- none']
    lines += ['## Summary', '', *summary, ''] + body
    path.write_text('\n'.join(lines) + '\n')


def anomaly_lines(probs, results):
    """HOP runs that reported success far from the reference, generated from the runs."""
    out = ['## HOP anomalies (generated from the runs above)', '']
    for prob in probs:
        for r in results[prob.key]['runs']:
            if r['kind'] != 'hop' or not r['ok']:
                continue
            name = f'{prob.key}: {r["family"]} {r["label"]}'
            if r['err'] > ANOMALY_ERROR:
                out.append(f'- {name} reported success with max error {r["err"]:.2e} m / rad '
                           f'({_info_text(r)}).')
            elif r['family'].endswith('adaptive'):
                tol = float(r['label'].split('=')[1])
                if r['err'] > ANOMALY_TOL_FACTOR * tol:
                    out.append(f'- {name}: max error {r["err"]:.2e} is {r["err"] / tol:.0f}x '
                               'the tolerance.')
    if len(out) == 2:
        out.append('- none')
    return out + ['']


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='short smoke run (~1 min)')
    ap.add_argument('--out', default=str(ROOT / 'benchmarks' / 'results'))
    ap.add_argument('--cases', default=None,
                    help='comma-separated case names (default: all of WINDOWS)')
    args = ap.parse_args()
    args.repeats = 1 if args.quick else REPEATS
    args.budget = QUICK_CPU_BUDGET if args.quick else CPU_BUDGET
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    commit = git_commit()
    windows = QUICK_WINDOWS if args.quick else WINDOWS
    keys = args.cases.split(',') if args.cases else list(windows)
    probs = [load_problem(k, windows[k]) for k in keys]
    results = {}
    for prob in probs:
        t_p = time.time()
        runner = Runner(prob, args.budget)
        rhs = runner.rhs_cost(3)
        runs = []
        for family, label, kind, par in method_list(args.quick):
            r = runner.run(family, label, kind, par, args.repeats)
            runs.append(r)
            print(f'{prob.key:14s} {family:28s} {label:10s} err {fmt_e(r["err"]):>9s} '
                  f'cpu {r["time"]:.3g} s {"" if r["ok"] else r["info"].get("message", "")}',
                  flush=True)
        rhs = 0.5 * (rhs + runner.rhs_cost(3))     # before and after the runs
        pm = runner.model.pin_model
        data = pm.createData()
        c0 = time.process_time()
        for _ in range(RNEA_CALLS):
            pin.rnea(pm, data, runner.q0, runner.v0, np.zeros(pm.nv))
        rnea = (time.process_time() - c0) / RNEA_CALLS
        floor = runner.ref_floor()
        results[prob.key] = dict(runs=runs, rhs=rhs, rnea=rnea, floor=floor,
                                 events=contact_events(prob))
        plot_problem(prob, runs, floor, out / f'contact_{prob.key}.png')
        print(f'{prob.key}: {time.time() - t_p:.0f} s', flush=True)
    steps = []
    n_steps = QUICK_STEP_COST_STEPS if args.quick else STEP_COST_STEPS
    for robot in (['solo12'] if args.quick else list(STEP_ROBOTS)):
        steps.append(step_cost(robot, n_steps, 2 if args.quick else STEP_COST_REPEATS))
        print(robot, {k: v.get('ratio', v.get('failed')) for k, v in steps[-1]['runs'].items()},
              flush=True)
    write_report(out / 'contact.md', args, probs, results, steps, time.time() - t_start, commit)
    print(f'wrote {out / "contact.md"} in {time.time() - t_start:.0f} s')


if __name__ == '__main__':
    main()
