# SPDX-License-Identifier: Apache-2.0
"""HOP predictor vs Taylor / Runge-Kutta / SciPy baselines: max trajectory error vs CPU time.

    python benchmarks/bench_predictor.py [--quick] [--out benchmarks/results]

Writes ``predictor.md`` and ``predictor_*.png`` into ``--out``. Three parts (issue 5):

1. Machado & Galhano (1994), "Customized direct dynamics of mechanical manipulators": on their
   RR manipulator (case ``rr_free``) the maximum joint-angle error over the whole run against a
   tight reference versus CPU time, for explicit Taylor series of several orders (on the Taylor
   kernel), fixed-step RK1-RK5 and RK8 (DOP853's 8th-order tableau), embedded RK (own RKF45,
   SciPy RK45, DOP853), SciPy Radau/BDF/LSODA at several tolerances, and HOP for several
   (p, q, g) and steps (fixed and adaptive).
2. The same on the stiff ``ur5_k1e6`` and ``solo12_k1e4`` cases (lightly damped springs, as
   defined in :mod:`dynamic_predictor.reference.cases`), on realistically damped variants of
   them (damping ratio ZETA on every joint spring, ``d = 2 zeta sqrt(k M_ii(q0))``; labelled
   ``*_damped``) and on the non-stiff ``ur5_free``: CPU time to reach max error <= 1e-8 rad
   (stiff) / 1e-9 rad (non-stiff) per method, ratios HOP/DOP853 and HOP/Radau and the
   issue's targets.
3. Per-step cost of a fixed 5 ms step (p = 2, q = 3) on solo12, go2 and ur5 as a ratio to
   ``pin.rnea`` measured in the same run, the wall time of a 0.5 s horizon (100 steps) and the
   share of the time spent inside the kernel calls, for the compiled stepper
   (``PredictorConfig.engine='compiled'``, what the default ``'auto'`` runs here) and the Python
   path (``engine='python'``, exact and frozen Jacobians), and their speed ratio.

Parts 1 and 2 pass smooth (jet) torques and commands: those predictions are not eligible for
the compiled stepper (it needs inputs piecewise constant over each segment) and run on the
Python path, as before.

Measurement: CPU time of this process (``time.process_time``; BLAS threads pinned to 1), median
of repeats (runs shorter than REPEAT_BELOW seconds are repeated, see ``--quick``). Every run
gets a CPU budget; a run over it counts as not finished. The error is
``max_t max_i |pin.difference(q_ref(t), q(t))_i|`` over samples every SAMPLE_DT seconds; the
reference is SciPy DOP853 on ``pin.aba`` at rtol = atol = 1e-13 (its own accuracy is estimated
against DOP853 at 1e-12 and reported). Times are also given in units of one right-hand-side
evaluation (``pin.aba`` + joint force law, what every RK/SciPy step pays per stage), measured
in the same run.
"""

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import datetime  # noqa: E402
import pathlib  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
import scipy  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))
sys.path.insert(0, str(ROOT / 'benchmarks'))

import baselines as bl  # noqa: E402
from predictor_cases import max_position_error, model_from_case  # noqa: E402

from dynamic_predictor.model import RobotModel  # noqa: E402
from dynamic_predictor.predictor import Predictor, PredictorConfig  # noqa: E402
from dynamic_predictor.reference import get_case  # noqa: E402

SAMPLE_DT = 0.01          # s: error samples (every fixed step divides it)
ZETA = 0.7                # damping ratio of the damped stiff variants
REF_TOL = 1e-13           # reference DOP853 rtol = atol
TARGETS = {               # case kind -> (max error [rad], min HOP speed-up vs DOP853, vs Radau)
    'stiff': (1e-8, 10.0, 50.0),
    'nonstiff': (1e-9, 3.0, None),
}
STEP_TARGETS = {'solo12_step_vs_rnea': 100.0, 'horizon_wall_ms': 15.0}


# ------------------------------------------------------------------------------ cases
@dataclasses.dataclass
class Problem:
    """A benchmark problem: a reference case (possibly with re-damped springs) and a duration."""

    key: str
    case: object
    duration: float
    kind: str            # 'paper', 'stiff' or 'nonstiff'
    label: str


def damped_case(case, zeta):
    """The case with spring damping ``d_i = 2 zeta sqrt(k M_ii(q0))`` (armature included)."""
    pm = case.pinocchio_model()
    data = pm.createData()
    M = pin.crba(pm, data, case.q0)
    model, _, _ = model_from_case(case)
    idx = np.array([j.idx_v for j in model.joints])
    k = np.broadcast_to(np.asarray(case.springs['k'], float), idx.shape)
    d = 2.0 * zeta * np.sqrt(k * np.diag(M)[idx])
    springs = dict(case.springs, d=d)
    return dataclasses.replace(case, name=case.name + '_damped', springs=springs)


def problems(quick):
    if quick:
        return [Problem('rr_free', get_case('rr_free'), 0.2, 'paper',
                        'RR manipulator (Machado & Galhano), free, smooth torque'),
                Problem('ur5_free', get_case('ur5_free'), 0.2, 'nonstiff', 'ur5, no springs')]
    ur5 = get_case('ur5_k1e6')
    solo = get_case('solo12_k1e4')
    return [
        Problem('rr_free', get_case('rr_free'), 1.0, 'paper',
                'RR manipulator (Machado & Galhano), free, smooth torque'),
        Problem('ur5_free', get_case('ur5_free'), 1.0, 'nonstiff', 'ur5, no springs'),
        Problem('ur5_k1e6', ur5, 1.0, 'stiff',
                'ur5, joint springs k = 1e6 N m/rad, d = 10 N m s/rad (lightly damped)'),
        Problem('ur5_k1e6_damped', damped_case(ur5, ZETA), 1.0, 'stiff',
                f'ur5, k = 1e6, damping ratio {ZETA} (d = 2 zeta sqrt(k M_ii))'),
        Problem('solo12_k1e4', solo, 1.0, 'stiff',
                'solo12 free-floating, k = 1e4 N m/rad, d = 0.02 N m s/rad (lightly damped)'),
        Problem('solo12_k1e4_damped', damped_case(solo, ZETA), 1.0, 'stiff',
                f'solo12 free-floating, k = 1e4, damping ratio {ZETA}'),
    ]


def stiffness_summary(case):
    """(max natural frequency sqrt(k / M_ii) [rad/s], min damping ratio) of the springs."""
    if not case.springs:
        return None
    pm = case.pinocchio_model()
    M = pin.crba(pm, pm.createData(), case.q0)
    model, _, _ = model_from_case(case)
    idx = np.array([j.idx_v for j in model.joints])
    k = np.broadcast_to(np.asarray(case.springs['k'], float), idx.shape)
    d = np.broadcast_to(np.asarray(case.springs.get('d', 0.0), float), idx.shape)
    m = np.diag(M)[idx]
    return float(np.max(np.sqrt(k / m))), float(np.min(d / (2 * np.sqrt(k * m))))


# ------------------------------------------------------------------------------ method lists
def _plan(prob, quick):
    """Settings per method family for a problem: dict family-kind -> list of settings."""
    if quick:
        return dict(taylor={4: [2, 8], 8: [2, 8]}, rk={'RK4': [2, 8], 'RK8': [2, 8]},
                    rkf45=[1e-6, 1e-10],
                    scipy={m: [1e-6, 1e-10] for m in ('RK45', 'DOP853', 'Radau', 'BDF',
                                                       'LSODA')},
                    hop_fixed={(2, 3, 0): [0.01, 0.0025], (3, 4, 0): [0.01, 0.0025]},
                    hop_adaptive={(2, 3, 0): [1e-6, 1e-10]})
    if prob.kind == 'paper':
        return dict(
            taylor={2: [1, 2, 4, 8, 16], 3: [1, 2, 4, 8, 16], 4: [1, 2, 4, 8, 16],
                    6: [1, 2, 4, 8], 8: [1, 2, 4, 8]},
            taylor_heuristic={3: [1, 2, 4, 8, 16], 5: [1, 2, 4, 8]},
            rk={'RK1': [4, 8, 16, 32], 'RK2': [2, 4, 8, 16, 32], 'RK3': [1, 2, 4, 8, 16],
                'RK4': [1, 2, 4, 8, 16], 'RK5': [1, 2, 4, 8], 'RK8': [1, 2, 4]},
            rkf45=[1e-4, 1e-6, 1e-8, 1e-10, 1e-12],
            scipy={m: [1e-4, 1e-6, 1e-8, 1e-10, 1e-12]
                   for m in ('RK45', 'DOP853', 'Radau', 'BDF', 'LSODA')},
            hop_fixed={(2, 3, 0): [0.01, 0.005, 0.0025, 0.002, 0.001],
                       (3, 4, 0): [0.02, 0.0125, 0.01, 0.008, 0.005, 0.0025, 0.002],
                       (4, 5, 0): [0.02, 0.0125, 0.01, 0.008, 0.005, 0.0025],
                       (2, 3, 2): [0.01, 0.005, 0.0025, 0.002, 0.001]},
            hop_float_torque={(3, 4, 0): [0.01, 0.005, 0.0025]},
            hop_adaptive={(2, 3, 0): [1e-6, 1e-8, 1e-10, 1e-12],
                          (4, 5, 0): [1e-6, 1e-8, 1e-10, 1e-12],
                          (4, 5, 4): [1e-8, 1e-10, 1e-12]})
    if prob.kind == 'nonstiff':
        return dict(
            taylor={4: [1, 2, 4, 8, 16], 6: [1, 2, 4, 8], 8: [1, 2, 4]},
            rk={'RK4': [1, 2, 4, 8, 16], 'RK8': [1, 2, 4]},
            rkf45=[1e-6, 1e-8, 1e-10, 1e-12],
            scipy={'RK45': [1e-6, 1e-8, 1e-10, 1e-12],
                   'DOP853': [1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12],
                   'Radau': [1e-6, 1e-8, 1e-9, 1e-10, 1e-12],
                   'BDF': [1e-6, 1e-8, 1e-10, 1e-12], 'LSODA': [1e-6, 1e-8, 1e-10, 1e-12]},
            scipy_jac={'Radau': [1e-8, 1e-9, 1e-10]},
            hop_fixed={(2, 3, 0): [0.01, 0.005, 0.0025],
                       (3, 4, 0): [0.05, 0.025, 0.02, 0.0125, 0.01, 0.008, 0.005],
                       (4, 5, 0): [0.05, 0.025, 0.02, 0.0125, 0.01, 0.008],
                       (2, 3, 2): [0.01, 0.005, 0.0025]},
            hop_float_torque={(3, 4, 0): [0.0125, 0.01, 0.008, 0.005]},
            hop_adaptive={(2, 3, 0): [1e-6, 1e-8, 1e-10, 1e-12],
                          (4, 5, 0): [1e-6, 1e-8, 1e-10, 1e-12],
                          (4, 5, 4): [1e-8, 1e-10, 1e-12]})
    damped = prob.key.endswith('_damped')
    solo = prob.key.startswith('solo12')
    if damped:
        return dict(
            rk={'RK4': [50, 100], 'RK8': [25, 50]},
            rkf45=[1e-6, 1e-8, 1e-10],
            scipy={'RK45': [1e-6, 1e-8, 1e-10], 'DOP853': [1e-4, 1e-6, 1e-8, 1e-10],
                   'Radau': [1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-10],
                   'BDF': [1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-10],
                   'LSODA': [1e-6, 1e-8, 1e-10]},
            scipy_jac={} if solo else {'Radau': [1e-6, 1e-7, 1e-8], 'BDF': [1e-6, 1e-7, 1e-8]},
            hop_fixed={(2, 3, 0): [0.01, 0.005, 0.002, 0.001],
                       (4, 5, 0): [0.01, 0.005, 0.002, 0.001],
                       (2, 3, 2): [0.005, 0.002, 0.001]},
            hop_adaptive={(2, 3, 0): [1e-6, 1e-8, 1e-10],
                          (3, 4, 0): [1e-4, 1e-5, 1e-6, 1e-8, 1e-10],
                          (4, 5, 0): [1e-3, 1e-4, 1e-5, 1e-6, 1e-8, 1e-10],
                          (4, 5, 4): [1e-4, 1e-6, 1e-8]})
    # lightly damped stiff springs: the oscillation must be resolved; runs are expensive
    if solo:
        return dict(
            rk={'RK4': [50, 100], 'RK8': [25, 50]},
            rkf45=[1e-8],
            scipy={'DOP853': [1e-6, 1e-7, 1e-8, 1e-9], 'Radau': [1e-6, 1e-7],
                   'BDF': [1e-7], 'LSODA': [1e-8]},
            budget={('SciPy Radau', 1e-7): 30.0},
            hop_fixed={(4, 5, 0): [0.0005, 0.00025]},
            hop_adaptive={(3, 4, 0): [1e-8], (4, 5, 0): [1e-7, 1e-8, 1e-9]})
    return dict(
        rk={'RK4': [50, 100, 200], 'RK8': [25, 50, 100]},
        rkf45=[1e-6, 1e-8, 1e-10],
        scipy={'RK45': [1e-6, 1e-8], 'DOP853': [1e-6, 1e-7, 1e-8, 1e-9, 1e-10],
               'Radau': [1e-6, 1e-7, 1e-8], 'BDF': [1e-6, 1e-8], 'LSODA': [1e-6, 1e-8, 1e-10]},
        scipy_jac={'Radau': [1e-6, 1e-7]},
        hop_fixed={(2, 3, 0): [0.0005, 0.00025], (4, 5, 0): [0.001, 0.0005, 0.00025]},
        hop_adaptive={(2, 3, 0): [1e-6, 1e-8], (3, 4, 0): [1e-6, 1e-8, 1e-10],
                      (4, 5, 0): [1e-6, 1e-7, 1e-8, 1e-9, 1e-10]})


def _h_label(h):
    return f'h={h * 1e3:.3g}ms'


def method_list(prob, quick):
    """List of (family, label, kind, params) to run on a problem (see :func:`_plan`)."""
    plan = _plan(prob, quick)
    out = []
    for N, subs in plan.get('taylor', {}).items():
        for m in subs:
            out.append((f'Taylor T{N},{N - 1}', _h_label(SAMPLE_DT / m), 'taylor',
                        dict(N=N, Nv=N - 1, m=m)))
    for N, subs in plan.get('taylor_heuristic', {}).items():
        for m in subs:
            out.append((f'Taylor T{N},{N} (heuristic)', _h_label(SAMPLE_DT / m), 'taylor',
                        dict(N=N, Nv=N, m=m)))
    for name, subs in plan.get('rk', {}).items():
        for m in subs:
            out.append((name, _h_label(SAMPLE_DT / m), 'rk', dict(name=name, m=m)))
    for tol in plan.get('rkf45', []):
        out.append(('RKF45 (own)', f'tol={tol:g}', 'rkf45', dict(tol=tol)))
    for meth, tols in plan.get('scipy', {}).items():
        for tol in tols:
            par = dict(method=meth, tol=tol)
            if (f'SciPy {meth}', tol) in plan.get('budget', {}):
                par['budget'] = plan['budget'][(f'SciPy {meth}', tol)]
            out.append((f'SciPy {meth}', f'tol={tol:g}', 'scipy', par))
    for meth, tols in plan.get('scipy_jac', {}).items():
        for tol in tols:
            out.append((f'SciPy {meth} (analytic Jacobian)', f'tol={tol:g}', 'scipy',
                        dict(method=meth, tol=tol, jac=True)))
    for (p, q, g), steps in plan.get('hop_fixed', {}).items():
        for h in steps:
            out.append((f'HOP p={p} q={q} g={g}', _h_label(h), 'hop',
                        dict(p=p, q=q, g=g, step=h, tol=None)))
    for (p, q, g), steps in plan.get('hop_float_torque', {}).items():
        for h in steps:
            out.append((f'HOP p={p} q={q} g={g} (float-only torque)', _h_label(h), 'hop',
                        dict(p=p, q=q, g=g, step=h, tol=None, float_torque=True)))
    for (p, q, g), tols in plan.get('hop_adaptive', {}).items():
        for tol in tols:
            out.append((f'HOP p={p} q={q} g={g} adaptive', f'tol={tol:g}', 'hop',
                        dict(p=p, q=q, g=g, step=None, tol=tol)))
    return out


# ------------------------------------------------------------------------------ running
class _GuardedTorque:
    """The predictor's torque callable with a CPU budget check every 128 calls."""

    def __init__(self, fun, budget):
        self.fun, self.budget, self.n = fun, budget, 0

    def __call__(self, t):
        self.n += 1
        if not self.n & 127:
            self.budget.check()
        return self.fun(t)


class Runner:
    """Runs the methods of one problem against its reference."""

    def __init__(self, prob, budget_s):
        self.prob = prob
        self.case = prob.case
        self.budget_s = budget_s
        self.ts = np.linspace(0.0, prob.duration, int(round(prob.duration / SAMPLE_DT)) + 1)
        self.model, self.torque_float, self.command = model_from_case(self.case)
        # HOP gets the torque's exact Taylor coefficients (jet-capable callable, as the
        # predictor documents); one family runs with the float-only callable for comparison
        self.torque = self.torque_float
        if self.case.torque is not None:
            idx = [self.model.joint(n).idx_v for n in self.model.joint_names]
            self.torque = bl.JetTorque(self.case.torque, idx, self.model.nv)
        self.rhs = bl.make_rhs(self.case)
        self.y0 = np.concatenate([self.case.q0, self.case.v0])
        self.predictors = {}

    def reference(self):
        t0 = time.process_time()
        ok, q_ref, nfev = bl.scipy_run(self.rhs, 'DOP853', self.y0, self.ts, REF_TOL, REF_TOL,
                                       bl.Budget(600))
        self.ref_time = time.process_time() - t0
        if not ok:
            raise RuntimeError(f'reference failed on {self.prob.key}')
        self.q_ref, self.ref_nfev = q_ref, nfev
        self.ref_check_method = 'Radau' if self.prob.key.endswith('_damped') else 'DOP853'
        ok, q12, _ = bl.scipy_run(self.rhs, self.ref_check_method, self.y0, self.ts, 1e-12,
                                  1e-12, bl.Budget(600))
        self.ref_check = self.error(q12) if ok else np.nan

    def rhs_cost(self, repeats=7, number=2000):
        """Median CPU seconds of one right-hand-side evaluation (pin.aba + force law)."""
        y = self.y0.copy()
        times = []
        for _ in range(repeats):
            t0 = time.process_time()
            for i in range(number):
                self.rhs(1e-4 * i, y)
            times.append((time.process_time() - t0) / number)
        return float(np.median(times))

    def error(self, q):
        return max_position_error(self.model, self.q_ref, q)

    def _predictor(self, p, q, g, step, tol):
        key = (p, q, g, step, tol)
        if key not in self.predictors:
            if tol is None:     # fixed steps: the default Newton tolerances
                cfg = PredictorConfig(p=p, q=q, integrals=g, step=step)
            else:
                cfg = PredictorConfig(p=p, q=q, integrals=g, step=step, rtol=tol, atol=tol)
            self.predictors[key] = Predictor(self.model, cfg)
        return self.predictors[key]

    def run_once(self, kind, par):
        """One run; returns (ok, q_samples or None, info dict)."""
        budget = bl.Budget(par.get('budget', self.budget_s))
        if kind == 'taylor':
            ts_ = bl.TaylorSeries(self.model, self.case.torque, par['N'], par['Nv'])
            ok, q = ts_.run(self.case.q0, self.case.v0, self.ts, par['m'], budget)
            return ok, q, {'steps': par['m'] * (len(self.ts) - 1)}
        if kind == 'rk':
            ok, q = bl.fixed_rk(self.rhs, par['name'], self.y0, self.ts, par['m'], budget)
            return ok, q, {'steps': par['m'] * (len(self.ts) - 1)}
        if kind == 'rkf45':
            ok, q, ns, nf = bl.rkf45(self.rhs, self.y0, self.ts, par['tol'], budget)
            return ok, q, {'steps': ns, 'failed': nf}
        if kind == 'scipy':
            jac = bl.AbaJacobian(self.rhs) if par.get('jac') else None
            ok, q, nfev = bl.scipy_run(self.rhs, par['method'], self.y0, self.ts, par['tol'],
                                       par['tol'], budget, jac=jac)
            info = {'nfev': nfev}
            if jac is not None:
                info['njev'] = jac.njev
            return ok, q, info
        if kind == 'hop':
            pred = self._predictor(par['p'], par['q'], par['g'], par['step'], par['tol'])
            torque = self.torque_float if par.get('float_torque') else self.torque
            torque = None if torque is None else _GuardedTorque(torque, budget)
            try:
                traj = pred.predict(self.case.q0, self.case.v0, self.prob.duration,
                                    torque=torque, command=self.command)
            except bl.BudgetExceeded:
                return False, None, {}
            info = {'steps': traj.info['steps'], 'newton': traj.info['newton_iterations']}
            if not traj.success:
                info['message'] = traj.message
                return False, None, info
            q, _ = traj.at(self.ts)
            return True, q, info
        raise ValueError(kind)

    def run(self, family, label, kind, par, repeats, repeat_below):
        times = []
        ok, q, info = False, None, {}
        n_rep = 1
        while len(times) < n_rep:
            t0 = time.process_time()
            ok, q, info = self.run_once(kind, par)
            times.append(time.process_time() - t0)
            if not ok:
                break
            if len(times) == 1:     # more repeats for short (noisier) runs
                n_rep = (repeats + 2 if times[0] < repeat_below / 3 else
                         repeats if times[0] < repeat_below else 1)
        err = self.error(q) if ok else np.nan
        if 'budget' in par:
            info = dict(info, budget=f"{par['budget']:g} s")
        return dict(family=family, label=label, kind=kind, ok=ok, err=err,
                    time=float(np.median(times)), n_timed=len(times), info=info)


# ------------------------------------------------------------------------------ analysis
def pareto(runs):
    """Runs sorted by time, keeping only those more accurate than every cheaper run."""
    good = sorted((r for r in runs if r['ok'] and np.isfinite(r['err'])),
                  key=lambda r: r['time'])
    front, best = [], np.inf
    for r in good:
        if r['err'] < best:
            front.append(r)
            best = r['err']
    return front


def time_to_accuracy(runs, target):
    """(cheapest run meeting target or None, log-log interpolated time on the Pareto front)."""
    meet = [r for r in runs if r['ok'] and r['err'] <= target]
    cheapest = min(meet, key=lambda r: r['time']) if meet else None
    front = pareto(runs)
    interp = None
    for i, r in enumerate(front):
        if r['err'] <= target:
            if i == 0:
                interp = r['time']
            else:
                a = front[i - 1]
                la, lb = np.log(a['err']), np.log(r['err'])
                s = (np.log(target) - la) / (lb - la)
                interp = float(np.exp(np.log(a['time']) + s * (np.log(r['time'])
                                                              - np.log(a['time']))))
            break
    return cheapest, interp


def families(runs):
    out = {}
    for r in runs:
        out.setdefault(r['family'], []).append(r)
    return out


def hop_runs(runs):
    return [r for r in runs if r['kind'] == 'hop']


# ------------------------------------------------------------------------------ plots
CLASSES = [   # (label, predicate on family) for the "best of each class" panel
    ('Taylor (best order)', lambda f: f.startswith('Taylor')),
    ('fixed-step RK (best order)', lambda f: f.startswith('RK') and 'RKF' not in f),
    ('RKF45 (own)', lambda f: f.startswith('RKF')),
    ('SciPy RK45', lambda f: f == 'SciPy RK45'),
    ('SciPy DOP853', lambda f: f == 'SciPy DOP853'),
    ('SciPy Radau (either Jacobian)', lambda f: f.startswith('SciPy Radau')),
    ('SciPy BDF (either Jacobian)', lambda f: f.startswith('SciPy BDF')),
    ('SciPy LSODA', lambda f: f == 'SciPy LSODA'),
    ('HOP fixed step (best)', lambda f: f.startswith('HOP') and 'adaptive' not in f),
    ('HOP adaptive (best)', lambda f: f.startswith('HOP') and 'adaptive' in f),
]


def plot_problem(prob, runs, path, target=None, ref_check=None):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fam = families(runs)
    groups = [
        ('Taylor series (paper Fig. 2)', lambda f: f.startswith('Taylor')),
        ('fixed-step RK (Fig. 3)', lambda f: f.startswith('RK') and 'RKF' not in f),
        ('embedded RK / SciPy (Figs. 4-7)', lambda f: f.startswith(('RKF', 'SciPy'))),
        ('HOP (this package)', lambda f: f.startswith('HOP')),
    ]
    groups = [g for g in groups if any(g[1](f) for f in fam)]
    npan = len(groups) + 1
    ncol = 3
    nrow = (npan + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 4.3 * nrow), sharex=True,
                             sharey=True, squeeze=False)
    axes = axes.ravel()
    floor = 1e-15
    for ax, (title, sel) in zip(axes, groups):
        for f, rs in fam.items():
            if not sel(f):
                continue
            rs = [r for r in rs if r['ok']]     # in run order: decreasing step / tolerance
            if rs:
                ax.loglog([r['time'] for r in rs], [max(r['err'], floor) for r in rs], 'o-',
                          ms=3, lw=1, label=f)
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=6)
    ax = axes[len(groups)]
    for label, sel in CLASSES:
        rs = [r for f, rr in fam.items() if sel(f) for r in rr]
        front = pareto(rs)
        if front:
            hop = label.startswith('HOP')
            ax.loglog([r['time'] for r in front], [max(r['err'], floor) for r in front],
                      'o-' if hop else '.--', ms=4 if hop else 3, lw=2 if hop else 1,
                      label=label)
    ax.set_title('Pareto front of each class (lower left is better)', fontsize=9)
    ax.legend(fontsize=6)
    for ax in axes[npan:]:
        ax.set_visible(False)
    for ax in axes[:npan]:
        ax.tick_params(labelbottom=True, labelleft=True)
        ax.grid(True, which='both', alpha=0.3)
        ax.set_xlabel('CPU time [s]')
        ax.set_ylabel('max joint error [rad]')
        if target is not None:
            ax.axhline(target, color='k', lw=0.8, ls=':')
        if ref_check is not None and np.isfinite(ref_check):
            ax.axhline(ref_check, color='0.6', lw=0.8, ls='-.')
    fig.suptitle(f'{prob.key}: {prob.label}, {prob.duration:g} s '
                 '(dotted: target; dash-dot: reference accuracy)', fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ------------------------------------------------------------------------------ part 3
KERNEL_METHODS = ('residual', 'residual_and_partials', 'frozen_partials')


def _instrument(kern, originals, acc, on):
    """Wrap (on) or unwrap the kernel methods with CPU timers accumulating into ``acc``."""
    for m, fn in originals.items():
        if not on:
            setattr(kern, m, fn)
            continue

        def timed(*a, _fn=fn, _acc=acc[m], **k):
            t0 = time.process_time()
            try:
                return _fn(*a, **k)
            finally:
                _acc[0] += time.process_time() - t0
                _acc[1] += 1
        setattr(kern, m, timed)


STEP_VARIANTS = (('exact', 'python'), ('exact', 'compiled'), ('frozen', 'python'))
DEFAULT_VARIANT = 'exact/compiled'   # what PredictorConfig() runs on these (held-input) cases
COMPILED_KERNEL_KEYS = ('kernel_residual_seconds', 'kernel_partials_seconds',
                        'residual_evaluations', 'jacobian_evaluations')


def step_cost(name, repeats, horizon=0.5, h=0.005):
    """Per-step cost of a fixed-step (p=2, q=3) prediction and its kernel share.

    Per variant (Jacobian, engine) and repeat (interleaved, so all see the same machine
    load): one horizon without instrumentation (CPU and wall time), one with CPU timers around
    the Python-side kernel calls, and a batch of ``pin.rnea`` calls. Medians over the repeats.
    The compiled stepper calls the kernel from C++ (only the inverse start procedure calls it
    from Python) and times those calls itself (steady clock, its ``counters``).
    """
    model = RobotModel.from_config(name)
    pm = model.pin_model
    data = pm.createData()
    rng = np.random.default_rng(0)
    q0, v0, a0 = model.random_state(rng, scale_v=0.5)
    if model.floating_base:
        q0[:3] = (0.0, 0.0, 0.5)
    res = {'name': name, 'nv': model.nv}
    for jac, engine in STEP_VARIANTS:
        var = f'{jac}/{engine}'
        pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=0, step=h, jacobian=jac,
                                                engine=engine))
        kern = pred.kernel
        originals = {m: getattr(kern, m) for m in KERNEL_METHODS}
        acc = {m: [0.0, 0] for m in KERNEL_METHODS}

        warm = pred.predict(q0, v0, horizon)      # warm-up
        if not warm.success:
            res[var] = dict(failed=warm.message, steps=warm.info['steps'])
            continue
        cpu, wall, cpu_instr, rnea, kern_t = [], [], [], [], {m: [] for m in KERNEL_METHODS}
        wall_instr, compiled_kern = [], []     # compiled: C++ kernel time and calls per run
        calls = {}
        number = 20000
        traj = None
        for _ in range(repeats):
            c0, w0 = time.process_time(), time.perf_counter()
            traj = pred.predict(q0, v0, horizon)
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - w0)
            _instrument(kern, originals, acc, True)
            for m in KERNEL_METHODS:
                acc[m][:] = [0.0, 0]
            before = None if pred._stepper is None else dict(pred._stepper.counters)
            c0, w0 = time.process_time(), time.perf_counter()
            pred.predict(q0, v0, horizon)
            cpu_instr.append(time.process_time() - c0)
            wall_instr.append(time.perf_counter() - w0)
            if before is not None:
                after = pred._stepper.counters
                compiled_kern.append({k: after[k] - before[k] for k in COMPILED_KERNEL_KEYS})
            _instrument(kern, originals, acc, False)
            for m in KERNEL_METHODS:
                kern_t[m].append(acc[m][0])
                calls[m] = acc[m][1]
            t0 = time.process_time()
            for _ in range(number):
                pin.rnea(pm, data, q0, v0, a0)
            rnea.append((time.process_time() - t0) / number)
        steps = traj.info['steps']
        t_rnea = float(np.median(rnea))
        c = float(np.median(cpu))
        kmed = {m: float(np.median(kern_t[m])) for m in KERNEL_METHODS}
        share = sum(kmed.values()) / float(np.median(cpu_instr))
        kernel_us = {m: (1e6 * kmed[m] / calls[m] if calls[m] else 0.0)
                     for m in KERNEL_METHODS}
        compiled = engine == 'compiled'
        if compiled:
            # the stepper's own kernel timers (steady clock) plus the Python-side calls of
            # the inverse start procedure; share of the instrumented run's wall time
            ck = {k: float(np.median([d[k] for d in compiled_kern]))
                  for k in COMPILED_KERNEL_KEYS}
            last = compiled_kern[-1]
            n_res = last['residual_evaluations'] - last['jacobian_evaluations']
            n_jac = last['jacobian_evaluations']
            kernel_us = {'residual': 1e6 * ck['kernel_residual_seconds'] / max(n_res, 1),
                         'residual_and_partials':
                             1e6 * ck['kernel_partials_seconds'] / max(n_jac, 1),
                         'frozen_partials': 0.0}
            info = traj.info
            calls = {'residual': info['residual_evaluations'] - info['jacobian_evaluations'],
                     'residual_and_partials': info['jacobian_evaluations'],
                     'frozen_partials': 0}
            kmed = {'residual': kmed['residual'] + ck['kernel_residual_seconds'],
                    'residual_and_partials': kmed['residual_and_partials']
                    + ck['kernel_partials_seconds'], 'frozen_partials': 0.0}
            share = sum(kmed.values()) / float(np.median(wall_instr))
        res[var] = dict(steps=steps, newton=traj.info['newton_iterations'],
                        lu=traj.info['lu_decompositions'], cpu=c,
                        wall=float(np.median(wall)), share=share, rnea=t_rnea,
                        step_ratio=c / steps / t_rnea, calls=calls, kernel_us=kernel_us,
                        kernel_calls=sum(calls.values()), compiled=compiled,
                        kernel_ratio=sum(kmed.values()) / steps / t_rnea)
    return res


# ------------------------------------------------------------------------------ report
def git_commit():
    try:
        out = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', '--short', 'HEAD'],
                             capture_output=True, text=True, check=True)
        used = ['dynamic_predictor/predictor.py', 'dynamic_predictor/inputs.py',
                'dynamic_predictor/core', 'dynamic_predictor/model',
                'dynamic_predictor/reference', 'test/predictor_cases.py',
                'benchmarks/bench_predictor.py', 'benchmarks/baselines.py']
        dirty = subprocess.run(['git', '-C', str(ROOT), 'status', '--porcelain', '--', *used],
                               capture_output=True, text=True).stdout
        files = ', '.join(line[3:] for line in dirty.splitlines())
        return out.stdout.strip() + (f' (+ uncommitted changes in {files})' if files else '')
    except (OSError, subprocess.CalledProcessError):
        return 'unknown'


def fmt_t(t):
    return '—' if t is None else f'{t:.3g}'


def fmt_e(e):
    return 'fail' if not np.isfinite(e) else f'{e:.2e}'


def _work(r, rhs_cost):
    """What a run spent its time on (steps / RHS evaluations), from its counters."""
    info, t = r['info'], r['time']
    if r['kind'] == 'hop' and info.get('steps'):
        n = info['steps']
        extra = (' (adaptive: each accepted step also solves two half steps for its error '
                 'estimate)' if 'adaptive' in r['family'] else '')
        return (f'HOP took {n} steps, {info.get("newton", 0) / n:.1f} Newton iterations per '
                f'step, {t / n * 1e6:.0f} us = {t / n / rhs_cost:.0f} RHS-evaluation '
                f'equivalents per step{extra}')
    if r['kind'] == 'scipy' and info.get('nfev'):
        n = info['nfev']
        fd = (' (finite-difference Jacobians included)'
              if r['family'].endswith(('Radau', 'BDF', 'LSODA')) else '')
        return (f'{r["family"]} made {n} RHS evaluations{fd}, {t / n / rhs_cost:.2f} '
                'RHS-evaluation equivalents each with its overhead')
    if info.get('steps'):
        return f'{r["family"]} took {info["steps"]} steps'
    return f'{r["family"]}: no counters'


def verdict_lines(prob, runs, rhs_cost):
    """Time-to-accuracy table and target sentences of a problem."""
    if prob.kind == 'paper':
        target, need_dop, need_radau = 1e-9, None, None
    else:
        target, need_dop, need_radau = TARGETS[prob.kind]
    lines = [f'Time to reach max error <= {target:g} rad ("cheapest run" = cheapest measured '
             'run meeting it; "interpolated" = log-log interpolation on the family\'s Pareto '
             'front between the last run above and the first run below the target):', '',
             '| method family | cheapest run | its error | CPU [s] | CPU [RHS evals] | '
             'interpolated CPU [s] |', '|---|---|---|---|---|---|']
    fam = families(runs)
    best = {}
    for f, rs in fam.items():
        cheapest, interp = time_to_accuracy(rs, target)
        best[f] = (cheapest, interp)
        if cheapest is None:
            front = pareto(rs)
            b = front[-1] if front else None
            what = f'not reached (best {fmt_e(b["err"])})' if b else 'all runs failed'
            lines.append(f'| {f} | {what} | | | | |')
        else:
            lines.append(f'| {f} | {cheapest["label"]} | {fmt_e(cheapest["err"])} | '
                         f'{cheapest["time"]:.3g} | {cheapest["time"] / rhs_cost:.3g} | '
                         f'{fmt_t(interp)} |')
    hop_c, hop_i = time_to_accuracy(hop_runs(runs), target)
    lines.append(f'| **HOP (best of all configs)** | '
                 f'{"not reached" if hop_c is None else hop_c["family"] + " " + hop_c["label"]}'
                 f' | {fmt_e(hop_c["err"]) if hop_c else ""} | '
                 f'{fmt_t(hop_c["time"] if hop_c else None)} | '
                 f'{fmt_t(hop_c["time"] / rhs_cost if hop_c else None)} | {fmt_t(hop_i)} |')
    lines.append('')
    sentences = []
    for ref_name, need in (('SciPy DOP853', need_dop), ('SciPy Radau', need_radau)):
        # the strongest variant of the baseline (e.g. Radau with the analytic Jacobian)
        ref_rs = [r for f, rs in fam.items() if f.startswith(ref_name) for r in rs]
        ref_c, ref_i = time_to_accuracy(ref_rs, target)
        if ref_c is not None and ref_c['family'] != ref_name:
            ref_name = ref_c['family']
        if hop_c is None:
            sentences.append(f'- HOP vs {ref_name}: HOP never reached {target:g} rad in this '
                             'run, so the speed-up is undefined'
                             + (f' (target >= {need:g}x: **missed**).' if need else '.'))
            continue
        if ref_c is None:
            longest = max((r['time'] for r in ref_rs), default=np.nan)
            sentences.append(
                f'- HOP vs {ref_name}: {ref_name} never reached {target:g} rad within the '
                f'measured tolerances / CPU budget (its longest run {longest:.3g} s), so the '
                f'speed-up is > {longest / hop_c["time"]:.3g}x (lower bound; cheapest runs)'
                + (f'; target >= {need:g}x: '
                   f'{"**met**" if longest / hop_c["time"] >= need else "undetermined"}.'
                   if need else '.'))
            continue
        r_c = ref_c['time'] / hop_c['time']
        r_i = (ref_i / hop_i) if (ref_i and hop_i) else np.nan
        speed = (f'{r_c:.3g}x faster' if r_c >= 1 else
                 f'{1 / r_c:.3g}x slower (speed-up {r_c:.3g}x)')
        s = (f'- HOP vs {ref_name}: {ref_name} needs {ref_c["time"]:.3g} s (cheapest run, '
             f'{ref_c["label"]}), HOP {hop_c["time"]:.3g} s ({hop_c["family"]}, '
             f'{hop_c["label"]}): HOP is {speed}; interpolated speed-up {r_i:.3g}x')
        if need:
            met = r_c >= need
            s += (f'; target >= {need:g}x: **{"met" if met else "missed"}**'
                  + ('' if met else f' (by a factor {need / r_c:.3g})') + '.')
        else:
            s += '.'
        s += f' Why: {_work(hop_c, rhs_cost)}; {_work(ref_c, rhs_cost)}.'
        sentences.append(s)
    return lines, sentences, (hop_c, hop_i, best)


def anomaly_lines(probs, results):
    """Generated list of HOP runs that failed or missed their tolerance badly."""
    out = ['## HOP failures and anomalies (generated from the runs above)', '']
    for prob in probs:
        runs = [r for r in results[prob.key]['runs'] if r['kind'] == 'hop']
        failed = [r for r in runs if not r['ok']]
        for r in failed:
            msg = r['info'].get('message', 'over the CPU budget')
            out.append(f'- {prob.key}: {r["family"]} {r["label"]} failed after '
                       f'{r["info"].get("steps", "?")} steps: {msg}')
        sc = [r['err'] / float(r['label'].split('=')[1])
              for r in results[prob.key]['runs'] if r['kind'] == 'scipy' and r['ok']]
        scipy_ratio = max(sc) if sc else np.nan
        for r in runs:
            if not r['ok'] or 'adaptive' not in r['family']:
                continue
            tol = float(r['label'].split('=')[1])
            if r['err'] > 100 * tol:
                out.append(f'- {prob.key}: {r["family"]} {r["label"]} reported success but its '
                           f'max error {r["err"]:.2e} is {r["err"] / tol:.0f}x the tolerance '
                           f'(SciPy\'s adaptive methods on this problem: at most '
                           f'{scipy_ratio:.0f}x)')
        for r in runs:
            if r['ok'] and 'adaptive' not in r['family'] and r['err'] > 1e-2:
                out.append(f'- {prob.key}: {r["family"]} {r["label"]} reported success with '
                           f'max error {r["err"]:.2e} rad')
    if len(out) == 2:
        out.append('- none')
    return out + ['']


def write_report(out, probs, results, step_results, args, t_total, commit):
    lines = ['# HOP predictor vs Taylor / Runge-Kutta / SciPy baselines', '',
             'Generated by `python benchmarks/bench_predictor.py'
             f'{" --quick" if args.quick else ""}`'
             f' on {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, commit '
             f'{commit} (at the start of the run); {platform.machine()}, {os.cpu_count()} '
             'cores (shared: other jobs '
             f'were running, load average at the end {os.getloadavg()[0]:.1f}), '
             f'Python {platform.python_version()}, NumPy {np.__version__}, SciPy '
             f'{scipy.__version__}, Pinocchio {pin.__version__}. Total benchmark time '
             f'{t_total / 60:.1f} min.', '']
    if args.quick:
        lines += ['**Quick smoke mode: short runs, few methods, single timings — numbers are '
                  'not meaningful.**', '']
    lines += [
        '## Method',
        '',
        f'- Error: max over samples every {SAMPLE_DT * 1e3:g} ms of the max-norm of '
        '`pin.difference(q_ref, q)` (joint angles; for solo12 also the base pose) over the '
        'whole run. Reference: SciPy DOP853 on `pin.aba` at rtol = atol = '
        f'{REF_TOL:g}; its accuracy is estimated by the difference to DOP853 at 1e-12 (to '
        'Radau at 1e-12 for the `*_damped` variants, an independent implicit method; column '
        '"ref check" below — errors below it are not resolved).',
        '- Time: CPU time of this process (`time.process_time`, BLAS threads pinned to 1), '
        f'median of {args.repeats + 2} repeats for runs shorter than '
        f'{args.repeat_below / 3:.2g} s, of {args.repeats} for runs shorter than '
        f'{args.repeat_below:g} s, single run otherwise (column "timed runs"); every run '
        'has a CPU budget '
        f'({args.budget:g} s unless the run table says otherwise) and counts as failed past '
        'it. "RHS evals" = time in units of one '
        'evaluation of the baselines\' right-hand side (`pin.aba` plus the joint force law, '
        'the same `AbaDynamics` object SciPy integrates), measured in the same run.',
        '- All baselines integrate `pin.aba` under the case\'s joint force law '
        '(`dynamic_predictor.reference.aba.AbaDynamics`); the explicit Taylor series '
        '(Machado & Galhano\'s "customized Taylor") runs on the Taylor-mode RNEA kernel, '
        'solving E[k] = 0 order by order (`A[k] = -M0^{-1} E[k]|A[k]=0`); T_{N,N-1} has a '
        'degree-N position and degree-(N-1) velocity polynomial, T_{N,N} is their heuristic '
        '(degree N for both). Fixed-step RK: RK1 Euler, RK2 midpoint, RK3 Kutta, RK4 classical, '
        'RK5 Dormand-Prince 5th-order weights, RK8 the 12-stage 8th-order DOP853 tableau '
        '(`scipy.integrate._ivp.dop853_coefficients`). RKF45: own Fehlberg 4(5), error '
        'control per component tol·(1+|y|), sigma = 0.9, failed steps repeated (paper Eq. 14). '
        'SciPy methods: rtol = atol = tol; Radau/BDF use finite-difference Jacobians, and '
        'for the fixed-base robots also run as "(analytic Jacobian)" with '
        '`pin.computeABADerivatives` plus the force law\'s linear terms (the comparison '
        'with Radau takes the faster variant). HOP: `Predictor` with fixed steps (default '
        '`PredictorConfig` Newton tolerances rtol = 1e-8, atol = 1e-10) or adaptive steps '
        '(rtol = atol = tol); the torque is passed as a jet-capable callable (exact Taylor '
        'coefficients, the predictor\'s documented input path; the Taylor baseline gets the '
        'same exact series); the "float-only torque" family passes the case\'s plain callable '
        '(Chebyshev-interpolated by the predictor) for comparison; its time '
        'is `predict()` only (the dense output `traj.at` for the error samples is not timed; '
        'SciPy\'s `t_eval` interpolation is inside its timing).',
        '- Fixed-step methods take h = '
        f'{SAMPLE_DT * 1e3:g} ms / m; explicit methods are listed only at steps where they can '
        'be stable for the stiff cases.',
        f'- Stiff cases: the reference cases\' springs are lightly damped (damping ratio '
        f'~0.01), so the spring oscillation (hundreds of Hz) persists through the whole run and '
        f'must be resolved for 1e-8 rad accuracy. The `*_damped` variants set a damping ratio '
        f'of {ZETA} on every spring (`d_i = 2 zeta sqrt(k_i M_ii(q0))`, armature included), the '
        'realistic case for a stiff joint with a transmission; both are reported.',
        '',
        '## Problems',
        '',
        '| problem | description | duration [s] | max spring freq sqrt(k/M_ii) [rad/s] | '
        'min damping ratio | reference CPU [s] (nfev) | ref check [rad] | RHS eval [us] |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for prob in probs:
        R = results[prob.key]
        st = stiffness_summary(prob.case)
        lines.append(f'| {prob.key} | {prob.label} | {prob.duration:g} | '
                     f'{"—" if st is None else f"{st[0]:.3g}"} | '
                     f'{"—" if st is None else f"{st[1]:.2g}"} | '
                     f'{R["ref_time"]:.3g} ({R["ref_nfev"]}) | {fmt_e(R["ref_check"])} | '
                     f'{R["rhs_cost"] * 1e6:.2f} |')
    lines.append('')
    summary = []
    for prob in probs:
        R = results[prob.key]
        runs = R['runs']
        lines += [f'## {prob.key}: {prob.label}', '',
                  f'![{prob.key}](predictor_{prob.key}.png)', '']
        if prob.kind == 'paper':
            lines += ['Reproduction of Machado & Galhano (1994) Figs. 2-7 on the bundled RR '
                      'manipulator: maximum trajectory error versus computing time per method '
                      'family (panels) and the Pareto front of every family (last panel).', '']
        vl, sent, _ = verdict_lines(prob, runs, R['rhs_cost'])
        lines += vl
        if prob.kind != 'paper':
            lines += ['Targets (issue 5):', ''] + sent + ['']
            summary += [f'- **{prob.key}**: ' + s[2:] for s in sent]
        else:
            lines += sent + ['']
        lines += ['<details><summary>All runs</summary>', '',
                  '| family | setting | error [rad] | CPU [s] | CPU [RHS evals] | timed runs | '
                  'work |', '|---|---|---|---|---|---|---|']
        for r in runs:
            info = ', '.join(f'{k} {v}' for k, v in r['info'].items() if k != 'message')
            if not r['ok']:
                info = (info + ' ' + r['info'].get('message', 'failed / over budget')).strip()
            lines.append(f'| {r["family"]} | {r["label"]} | {fmt_e(r["err"])} | '
                         f'{r["time"]:.3g} | {r["time"] / R["rhs_cost"]:.3g} | {r["n_timed"]} | '
                         f'{info} |')
        lines += ['', '</details>', '']
    lines += anomaly_lines(probs, results)
    # part 3
    lines += ['## Per-step cost (fixed h = 5 ms, p = 2, q = 3, g = 0)', '',
              'Passive robot from `RobotModel.from_config` (random state, seed 0, velocities '
              '~0.5 rad/s, no torque; floating bases in free fall), horizon 0.5 s = 100 steps. '
              'Engine `compiled` = the compiled fixed-step stepper (`kernel/hop_stepper.cpp`, '
              'what the default `engine=\'auto\'` runs for these inputs), `python` = the '
              'Python `HOPSolver` path (same algorithm, same Newton work). '
              'Step cost = median CPU time of the horizon / steps, as a ratio to `pin.rnea` '
              '(from Python, same robot, measured in the same run, interleaved with the '
              'horizons). Horizon wall time is `time.perf_counter` around `predict` on this '
              'shared machine (inflated by the other jobs; the CPU time is what an idle core '
              'would need). Kernel share = CPU time inside the `TaylorKernel` calls '
              '(`residual`, `residual_and_partials` = exact sensitivities, `frozen_partials`) '
              '/ CPU time of an instrumented `predict`; the rest is the step overhead '
              '(HOP algebra, Newton iterations, LU solves, charts, inputs, dense output). The '
              'compiled stepper calls the kernel from C++ and times those calls itself (steady '
              'clock); its rows (*) give the C++ per-call times and the kernel share of the '
              'instrumented run\'s wall time (C++ kernel time plus the Python-side calls of '
              'the start procedure).', '',
              '| robot | nv | Jacobian / engine | pin.rnea [us] | step CPU [us] | step / rnea | '
              'horizon CPU [ms] | horizon wall [ms] | Newton it. / step | LU / step | '
              'kernel calls / step (residual, exact partials, frozen) | us per call | '
              'kernel share |', '|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for s in step_results:
        for jac, engine in STEP_VARIANTS:
            d = s[f'{jac}/{engine}']
            n = d['steps']
            if 'failed' in d:
                lines.append(f'| {s["name"]} | {s["nv"]} | {jac} / {engine} | prediction '
                             f'**failed** after {n} steps: {d["failed"]} |' + ' |' * 9)
                continue
            cps = ', '.join(f'{d["calls"][m] / n:.2f}' for m in KERNEL_METHODS)
            ups = ', '.join(f'{d["kernel_us"][m]:.0f}' if d['calls'][m] else '—'
                            for m in KERNEL_METHODS)
            est = '*' if d['compiled'] else ''
            lines.append(f'| {s["name"]} | {s["nv"]} | {jac} / {engine} | '
                         f'{d["rnea"] * 1e6:.2f} | '
                         f'{d["cpu"] / n * 1e6:.0f} | {d["step_ratio"]:.0f}x | '
                         f'{d["cpu"] * 1e3:.1f} | {d["wall"] * 1e3:.1f} | '
                         f'{d["newton"] / n:.2f} | {d["lu"] / n:.2f} | {cps} | {ups} '
                         f'| {100 * d["share"]:.0f} %{est} |')
    lines.append('')
    lines += ['Compiled vs Python path (exact Jacobian, same Newton work):', '']
    for s in step_results:
        dc, dp = s['exact/compiled'], s['exact/python']
        if 'failed' in dc or 'failed' in dp:
            lines.append(f'- {s["name"]}: a prediction failed (see the table).')
            continue
        lines.append(f'- {s["name"]}: step {dc["cpu"] / dc["steps"] * 1e6:.0f} us compiled vs '
                     f'{dp["cpu"] / dp["steps"] * 1e6:.0f} us Python: **'
                     f'{dp["cpu"] / dc["cpu"]:.1f}x** faster ({dc["step_ratio"]:.0f}x vs '
                     f'{dp["step_ratio"]:.0f}x `pin.rnea`); 0.5 s horizon '
                     f'{dc["wall"] * 1e3:.1f} ms vs {dp["wall"] * 1e3:.1f} ms wall; Newton '
                     f'iterations {dc["newton"]} vs {dp["newton"]}, LUs {dc["lu"]} vs '
                     f'{dp["lu"]}.')
    lines.append('')
    summary += [line for line in lines[-len(step_results) - 1:-1]]
    solo = next((s for s in step_results if s['name'] == 'solo12'), None)
    if solo is not None and 'failed' in solo[DEFAULT_VARIANT]:
        sent = [f'- solo12 step / 0.5 s horizon: the prediction **failed** '
                f'({solo[DEFAULT_VARIANT]["failed"]}): targets **missed**.']
        lines += ['Targets (issue 5):', '', *sent, '']
        summary += sent
    elif solo is not None:
        d = solo[DEFAULT_VARIANT]
        r = d['step_ratio']
        tgt = STEP_TARGETS['solo12_step_vs_rnea']
        step_s = (f'- solo12 step (exact Jacobian, default engine: compiled stepper): {r:.0f}x '
                  f'`pin.rnea` (target <= {tgt:g}x: **{"met" if r <= tgt else "missed"}**'
                  + ('' if r <= tgt else f', by a factor {r / tgt:.3g}') + f'); '
                  f'{100 * d["share"]:.0f} % of it is inside the kernel (the kernel calls '
                  f'alone cost {d["kernel_ratio"]:.0f}x `pin.rnea` per step), the rest is '
                  'the compiled Newton/LU work and the Python around the runs (start '
                  'procedure, dense output, charts).')
        wms = d['wall'] * 1e3
        cms = d['cpu'] * 1e3
        tw = STEP_TARGETS['horizon_wall_ms']
        hor_s = (f'- solo12 0.5 s horizon: {wms:.1f} ms wall, {cms:.1f} ms CPU (target <= '
                 f'{tw:g} ms: **{"met" if wms <= tw else "missed"}**'
                 + ('' if wms <= tw else f', by a factor {wms / tw:.3g}; CPU alone '
                    f'{"meets" if cms <= tw else "misses"} it') + f'): 100 steps at '
                 f'{d["cpu"] / d["steps"] * 1e6:.0f} us CPU each; the wall time also '
                 'includes waiting for the shared cores.')
        lines += ['Targets (issue 5):', '', step_s, hor_s, '']
        summary += [step_s, hor_s]
    for s in step_results:
        if s['name'] == 'solo12':
            continue
        for jac, engine in STEP_VARIANTS:
            var = f'{jac}/{engine}'
            d = s[var]
            if 'failed' in d:
                summary.append(f'- {s["name"]} ({jac} Jacobian, {engine}): prediction failed '
                               f'after {d["steps"]} steps: {d["failed"]}.')
            elif var == DEFAULT_VARIANT:
                summary.append(f'- {s["name"]}: step {d["step_ratio"]:.0f}x `pin.rnea`, 0.5 s '
                               f'horizon {d["wall"] * 1e3:.1f} ms wall / {d["cpu"] * 1e3:.1f} ms '
                               f'CPU, kernel share {100 * d["share"]:.0f} %.')
    head = lines[:4]
    body = lines[4:]
    summ = ['## Summary of the targets', '', *summary, '']
    out.write_text('\n'.join(head + summ + body) + '\n')


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='short smoke run (< 1 min)')
    ap.add_argument('--out', default=str(ROOT / 'benchmarks' / 'results'))
    ap.add_argument('--only', default=None, help='comma-separated problem keys (debugging)')
    args = ap.parse_args()
    args.repeats = 1 if args.quick else 3
    args.repeat_below = 0.0 if args.quick else 0.3
    args.budget = 5.0 if args.quick else 6.0
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    commit = git_commit()
    probs = problems(args.quick)
    if args.only:
        keep = set(args.only.split(','))
        probs = [p for p in probs if p.key in keep]
    results = {}
    for prob in probs:
        t_p = time.time()
        runner = Runner(prob, args.budget)
        runner.reference()
        rhs_cost = runner.rhs_cost(repeats=3 if args.quick else 7,
                                   number=300 if args.quick else 2000)
        runs = []
        for family, label, kind, par in method_list(prob, args.quick):
            r = runner.run(family, label, kind, par, args.repeats, args.repeat_below)
            runs.append(r)
            print(f'{prob.key:20s} {family:28s} {label:14s} err {fmt_e(r["err"]):>9s} '
                  f'cpu {r["time"]:.3g} s', flush=True)
        results[prob.key] = dict(runs=runs, rhs_cost=rhs_cost, ref_time=runner.ref_time,
                                 ref_nfev=runner.ref_nfev, ref_check=runner.ref_check)
        target = TARGETS[prob.kind][0] if prob.kind in TARGETS else None
        plot_problem(prob, runs, out / f'predictor_{prob.key}.png', target, runner.ref_check)
        print(f'{prob.key}: {time.time() - t_p:.0f} s', flush=True)
    robots = ['solo12'] if args.quick else ['solo12', 'go2', 'ur5']
    step_results = []
    if not args.only:
        for name in robots:
            step_results.append(step_cost(name, repeats=2 if args.quick else 7))
            print(name, step_results[-1], flush=True)
    write_report(out / 'predictor.md', probs, results, step_results, args,
                 time.time() - t_start, commit)
    print(f'wrote {out / "predictor.md"} in {time.time() - t_start:.0f} s')


if __name__ == '__main__':
    main()
