#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""The HOP engine side by side with MuJoCo, SciPy and SUNDIALS CVODE: CPU for an error target.

    python benchmarks/bench_engine.py [--quick] [--out DIR] [--problems NAME ...]
                                      [--horizons T ...]

Writes ``DIR/engine.md`` (default ``benchmarks/results``), ``engine.json`` (every number of
the tables) and the work-precision figures ``engine_wp_<horizon>.png``.

Hold problems. A torque sampled at 1 kHz from the reference cases' smooth random torque
(``get_case('<robot>_free').torque``) and held (zero-order hold) drives

* ur5 with joint springs k = 1e4 and 1e6 N m/rad at damping ratio 0.7 (per joint, from the
  mass matrix's diagonal at the start, ``common.damping_for_ratio``), rest pose = start pose;
* ur5 with k = 1e6 lightly damped (d = 10 N m s/rad);
* solo12 floating (free fall, no contact) with k = 1e4 at damping ratio 0.7;

over 0.5 s and 2 s. The error of a run is the max over the hold boundaries (every 1 ms) of the
max-norm of ``pin.difference`` (joint angles and base pose) against SciPy DOP853 at
rtol = atol = 1e-12 restarted at every hold (so no step straddles a jump of the input).

Contenders, all on the same URDF, springs and holds: MuJoCo RK4 / Euler / implicitfast /
discrete at every dt in :data:`MUJOCO_DTS` (native joint springs and dampers, ``springref`` at
the rest pose, ``qfrc_applied`` set at each hold, ``mj_step(nstep)``; its forward dynamics is
checked against ``pin.aba`` first), SciPy DOP853 and Radau (analytic Jacobian from
``pin.computeABADerivatives`` on the fixed-base ur5, finite differences on solo12) and
SUNDIALS CVODE BDF (``scikit-sundae``) restarted at every hold with a Python right-hand side
on ``pin.aba``, and HOP (``Predictor.predict`` with the default engine) over (p, q, g, h) and
adaptive steps, each over its tolerances. A work-precision curve per contender; the CPU to
reach 1e-6, 1e-8 and 1e-10 is interpolated log-log on its lower envelope
(``common.cost_at``); a target a contender does not reach is marked with its best error.

Also: the restart cost at an input breakpoint against a plain step; a HOP step against
``pin.rnea`` (held input, smooth torque callable); the node's configuration (held input, 50 ms
horizon, 5 ms output steps) against MuJoCo at the same error; adaptive HOP against DOP853 on
2 s smooth-torque cases; the CPU of an adaptive 0.5 s solo12 prediction.

Run time: ``--quick`` ~10 s; ``--horizons 0.5`` took 33 min (niced, on the shared machine at a
load of 3-5), the 2 s horizon about four times its hold part (the SciPy and CVODE runs restarted
2000 times dominate) -- plan on about 1.5 h for a full run.

Timing: process CPU time (``time.process_time``) of the integration call only (the models are
built before), BLAS/OpenMP pinned to one thread, every run of a problem measured once per
repeat with the repeats interleaved, medians. Only ratios within one run mean much on this
shared 2-core machine.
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
import time
import warnings

import numpy as np

from common import (RESULTS, cost_at, cpu_seconds, damping_for_ratio, fmt, interleaved_medians,
                    lower_envelope, max_position_error, put_repo_on_path, run_header)

put_repo_on_path()

import mujoco
import pinocchio as pin
from scipy.integrate import solve_ivp

from dynamic_predictor.inputs import TorqueSchedule
from dynamic_predictor.predictor import Predictor, PredictorConfig
from dynamic_predictor.reference import (AbaDynamics, JointForceLaw, MujocoRobot, get_case)
from dynamic_predictor.reference.mujoco_sim import _mujoco_warnings_to_python
from predictor_cases import model_from_case

from sksundae.cvode import CVODE  # SUNDIALS CVODE through scikit-sundae (requirements.in)

# ---------------------------------------------------------------------------- parameters
HOLD_RATE = 1000.0                 # Hz, the torque samples
DAMPING_RATIO = 0.7
TARGETS = (1e-6, 1e-8, 1e-10)      # rad / m: max position error
REFERENCE_TOL = 1e-12              # DOP853 rtol = atol of the reference
MUJOCO_INTEGRATORS = {'RK4': mujoco.mjtIntegrator.mjINT_RK4,
                      'Euler': mujoco.mjtIntegrator.mjINT_EULER,
                      'implicitfast': mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
                      'discrete': mujoco.mjtIntegrator.mjINT_DISCRETE}
MUJOCO_DTS = (1e-3, 5e-4, 2.5e-4, 1e-4, 5e-5, 2e-5)   # s, each divides the 1 ms hold
SCIPY_TOLS = (1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11)  # rtol = atol
#: the implicit SciPy and SUNDIALS runs cost 10-100x more: enough points to bracket the targets
RADAU_TOLS = (1e-6, 1e-8, 1e-10)
CVODE_TOLS = (1e-6, 1e-8, 1e-10, 1e-11)
#: rtol; atol = HOP_ATOL_RATIO rtol (at 1e-10 HOP's errors are already at round-off, ~1e-15);
#: a point per decade from 1e-4 to 1e-8, where the errors cross the 1e-8 and 1e-10 targets
HOP_TOLS = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-10)
HOP_ATOL_RATIO = 1e-2              # the defaults' ratio (rtol 1e-6, atol 1e-8)
#: HOP configurations: label -> PredictorConfig keywords (the defaults are p2q3g2, 5 ms)
HOP_CONFIGS = {'HOP default (p2q3g2, 5 ms)': {},
               'HOP p2q3g2 1 ms': dict(step=1e-3),
               'HOP p3q4g3 1 ms': dict(p=3, q=4, step=1e-3),
               'HOP p4q5g4 1 ms': dict(p=4, q=5, step=1e-3),
               'HOP adaptive p2q3g2': dict(step=None),
               'HOP adaptive p3q4g3': dict(p=3, q=4, step=None)}
#: a contender's tighter tolerances / smaller steps are skipped once one run took this long
RUN_BUDGET = 20.0                  # s CPU
REPEATS = 3
SINGLE_ABOVE = 1.0                 # s: runs longer than this are measured once
#: MuJoCo's forward dynamics must match pin.aba (+ springs) to this relative error
FORWARD_CHECK_RTOL = 1e-9
NODE_HORIZON, NODE_STEP = 0.05, 0.005   # s, the node's configuration
NODE_STIFFNESS = (1e4, 1e5, 1e6)
SMOOTH_TARGET = 1e-7               # max error of the smooth-torque comparison
SMOOTH_DURATION = 2.0
SMOOTH_SAMPLE = 0.01               # s, error samples of the smooth cases
SMOOTH_CASES = {'free': ('double_pendulum_free', 'ur5_free', 'solo12_free'),
                'stiff': ('double_pendulum_k1e4', 'ur5_k1e4', 'solo12_k1e4')}
SMOOTH_DOP_TOLS = (1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11)
SMOOTH_HOP_TOLS = (1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
STEP_DT = 0.005                    # s, the one-step prediction of the per-step section
ADAPTIVE_HORIZON = 0.5             # s, the adaptive solo12 prediction
ADAPTIVE_COUNTERS = ('steps', 'rejected_steps', 'residual_evaluations', 'jacobian_evaluations',
                     'lu_decompositions', 'newton_iterations')


@dataclasses.dataclass
class HoldProblem:
    """A 1 kHz held-torque prediction problem (module docstring)."""

    name: str
    robot: str
    stiffness: float
    ratio: float | None = DAMPING_RATIO   # damping ratio, or
    damping: float | None = None          # ... an absolute damping (N m s/rad)

    def case(self):
        """The reference case (start state, smooth torque) with this problem's springs."""
        case = get_case(f'{self.robot}_free')
        n = len(case.joint_names())
        d = (damping_for_ratio(case.pinocchio_model(), case.q0, self.stiffness, self.ratio)
             if self.ratio is not None else np.full(n, float(self.damping)))
        return dataclasses.replace(case, springs=dict(k=self.stiffness, d=d,
                                                      q_rest=case.q0[-n:].copy()))

    @property
    def label(self):
        damp = f'damping ratio {self.ratio:g}' if self.ratio is not None else \
            f'd = {self.damping:g}'
        return f'{self.robot}, k = {self.stiffness:.0e}, {damp}'


PROBLEMS = (HoldProblem('ur5_k1e4', 'ur5', 1e4), HoldProblem('ur5_k1e6', 'ur5', 1e6),
            HoldProblem('ur5_k1e6_d10', 'ur5', 1e6, ratio=None, damping=10.0),
            HoldProblem('solo12_k1e4', 'solo12', 1e4))
HORIZONS = (0.5, 2.0)


# ---------------------------------------------------------------------------- set-up
class Setup:
    """Everything a problem's contenders share: models, start state, the held samples."""

    def __init__(self, case, horizon, hold_rate=HOLD_RATE, constant=False):
        self.case = case
        self.horizon = horizon
        self.pin_model = case.pinocchio_model()
        self.model, self.smooth_torque, _ = model_from_case(case)
        self.names, _, self.iv = _actuated(self.pin_model)
        self.q0, self.v0 = case.q0, case.v0
        m = int(round(horizon * hold_rate))
        self.edges = np.arange(m + 1) / hold_rate                 # hold boundaries
        self.values = np.array([case.torque(t) for t in self.edges[:-1]])   # (m, n joints)
        if constant:
            self.values[:] = self.values[0]
        full = np.zeros((m, self.pin_model.nv))
        full[:, self.iv] = self.values
        # a constant input is one sample (no breaks), a held one a sample per hold
        self.schedule = (TorqueSchedule.constant(full[0]) if constant else
                         TorqueSchedule(self.edges[:-1], full))
        self.springs = case.springs


def _actuated(pin_model):
    from dynamic_predictor.reference import actuated_joints
    return actuated_joints(pin_model)


class HeldTorque:
    """The torque of the hold in effect (set before each interval's integration)."""

    def __init__(self, n):
        self.value = np.zeros(n)

    def __call__(self, t):
        return self.value


def aba_dynamics(setup, torque=None):
    """``AbaDynamics`` of the setup with a settable held torque (or another torque)."""
    held = HeldTorque(len(setup.names)) if torque is None else torque
    law = JointForceLaw(setup.names, torque=held, springs=setup.springs)
    return AbaDynamics(setup.pin_model, law), held


def _q_of(dyn, Y):
    q = np.array(Y)[:, :dyn.nq]
    if dyn.floating:
        q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1)[:, None]
    return q


class AbaJacobian:
    """Analytic Jacobian of ``AbaDynamics`` for a fixed-base robot (``nq == nv``).

    ``d/dy [v, a] = [[0, I], [da/dq, da/dv]]`` from ``pin.computeABADerivatives`` plus the
    springs' linear terms through ``M^{-1}``: ``dtau/dq = -k``, ``dtau/dv = -d``.
    """

    def __init__(self, dyn):
        if dyn.floating or dyn.nq != dyn.nv:
            raise ValueError('AbaJacobian supports fixed-base robots with nq == nv only')
        self.dyn = dyn
        self.data = dyn.model.createData()
        n = dyn.nv
        law = dyn.law
        self.Kq = np.zeros((n, n))
        self.Kv = np.zeros((n, n))
        self.Kq[dyn.iv, dyn.iv] = -(law.k + law.kp)
        self.Kv[dyn.iv, dyn.iv] = -(law.d + law.kd)

    def __call__(self, t, y):
        dyn, n = self.dyn, self.dyn.nv
        q, v = y[:n], y[n:]
        tau, _, _ = dyn.generalized_force(t, q, v)
        dq, dv, minv = pin.computeABADerivatives(dyn.model, self.data, q, v, tau)
        minv = np.triu(minv) + np.triu(minv, 1).T
        J = np.zeros((2 * n, 2 * n))
        J[:n, n:] = np.eye(n)
        J[n:, :n] = dq + minv @ self.Kq
        J[n:, n:] = dv + minv @ self.Kv
        return J


def scipy_held(setup, method, rtol, atol, jacobian=False):
    """A ``solve_ivp`` run restarted at every hold; a function returning q at the edges."""
    dyn, held = aba_dynamics(setup)
    jac = AbaJacobian(dyn) if (jacobian and not dyn.floating) else None
    kw = {} if jac is None else {'jac': jac}
    y0 = np.concatenate([setup.q0, setup.v0])

    def run():
        y = y0.copy()
        out = [y]
        for k in range(len(setup.values)):
            held.value = setup.values[k]
            sol = solve_ivp(dyn, (setup.edges[k], setup.edges[k + 1]), y, method=method,
                            rtol=rtol, atol=atol, **kw)
            if not sol.success:
                return None
            y = sol.y[:, -1].copy()
            if dyn.floating:
                y[3:7] /= np.linalg.norm(y[3:7])
            out.append(y)
        return _q_of(dyn, out)
    return run


def cvode_held(setup, rtol, atol, jacobian=True):
    """CVODE BDF restarted at every hold (Python right-hand side on ``pin.aba``)."""
    dyn, held = aba_dynamics(setup)
    y0 = np.concatenate([setup.q0, setup.v0])
    opts = dict(method='BDF', rtol=rtol, atol=atol, max_num_steps=100_000)
    if jacobian and not dyn.floating:
        jac = AbaJacobian(dyn)

        def jacfn(t, y, yp, JJ):
            JJ[:, :] = jac(t, y)
        opts['jacfn'] = jacfn

    def rhs(t, y, yp):
        yp[:] = dyn(t, y)

    solver = CVODE(rhs, **opts)

    def run():
        y = y0.copy()
        out = [y]
        for k in range(len(setup.values)):
            held.value = setup.values[k]
            sol = solver.solve(np.array([setup.edges[k], setup.edges[k + 1]]), y)
            if not sol.success:
                return None
            y = np.array(sol.y[-1], dtype=float)
            if dyn.floating:
                y[3:7] /= np.linalg.norm(y[3:7])
            out.append(y)
        return _q_of(dyn, out)
    return run


def scipy_smooth(case, t, tol):
    """DOP853 at rtol = atol = ``tol`` on a smooth-input case (model built once, outside)."""
    dyn = AbaDynamics(case.pinocchio_model(), case.force_law())
    y0 = np.concatenate([case.q0, case.v0])

    def run():
        sol = solve_ivp(dyn, (t[0], t[-1]), y0, method='DOP853', t_eval=t, rtol=tol, atol=tol)
        return _q_of(dyn, sol.y.T) if sol.success else None
    return run


def reference_held(setup):
    """DOP853 at :data:`REFERENCE_TOL` restarted at every hold: q at the edges."""
    q = scipy_held(setup, 'DOP853', REFERENCE_TOL, REFERENCE_TOL)()
    if q is None:
        raise RuntimeError('the DOP853 reference failed')
    return q


class MujocoHeld:
    """The setup in MuJoCo: native joint springs and dampers, the held torque in qfrc_applied."""

    def __init__(self, setup):
        case = setup.case
        self.setup = setup
        self.robot = MujocoRobot(case.urdf(), case.floating, gravity=case.gravity,
                                 joint_names=setup.names)
        m = self.robot.model
        sp = setup.springs
        n = len(setup.names)
        k, d, rest = (np.broadcast_to(np.asarray(sp[key], float), (n,)) for key in
                      ('k', 'd', 'q_rest'))
        for i, name in enumerate(setup.names):
            j = m.joint(name).id
            m.jnt_stiffness[j] = k[i]
            m.qpos_spring[m.jnt_qposadr[j]] = rest[i]
            m.dof_damping[m.jnt_dofadr[j]] = d[i]
        m.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_SPRING
                                   | mujoco.mjtDisableBit.mjDSBL_DAMPER)
        self.data = mujoco.MjData(m)

    def check_forward(self, seed=0, samples=10):
        """Max relative difference of MuJoCo's qacc and ``pin.aba`` + springs (random states)."""
        rng = np.random.default_rng(seed)
        s = self.setup
        dyn, held = aba_dynamics(s)
        r, m, d = self.robot, self.robot.model, self.data
        worst = 0.0
        for _ in range(samples):
            q = pin.randomConfiguration(s.pin_model, -np.ones(s.pin_model.nq),
                                        np.ones(s.pin_model.nq))
            v = rng.uniform(-1, 1, s.pin_model.nv)
            held.value = rng.uniform(-1, 1, len(s.names))
            a_pin = dyn.acceleration(0.0, q, v)
            qpos, qvel = r.to_mujoco(q, v)
            d.qpos[:], d.qvel[:] = qpos, qvel
            d.qfrc_applied[:] = 0.0
            d.qfrc_applied[r.vadr] = held.value
            mujoco.mj_forward(m, d)
            a_mj = r.from_mujoco(d.qpos, d.qvel, d.qacc)[2]
            worst = max(worst, np.abs(a_mj - a_pin).max() / max(1.0, np.abs(a_pin).max()))
        return worst

    def runner(self, integrator, dt):
        """A function running the whole horizon; returns q (Pinocchio) at the edges."""
        s, r, m, d = self.setup, self.robot, self.robot.model, self.data
        nstep = int(round(1.0 / (HOLD_RATE * dt)))
        qpos0, qvel0 = r.to_mujoco(s.q0, s.v0)
        vadr = r.vadr
        values = s.values
        out = np.empty((len(values) + 1, m.nq))

        def run():
            m.opt.integrator = integrator
            m.opt.timestep = dt
            mujoco.mj_resetData(m, d)
            d.qpos[:], d.qvel[:] = qpos0, qvel0
            out[0] = qpos0
            frc = d.qfrc_applied
            for k in range(len(values)):
                frc[vadr] = values[k]
                mujoco.mj_step(m, d, nstep)
                out[k + 1] = d.qpos
            return out
        return run

    def to_pin(self, qpos):
        """Pinocchio configurations of MuJoCo qpos rows (NaN rows stay NaN)."""
        zero = np.zeros(self.robot.model.nv)
        return np.array([self.robot.from_mujoco(row, zero)[0] if np.all(np.isfinite(row))
                         else np.full(self.robot.nq, np.nan) for row in qpos])


def hop_runner(setup, config, torque=None, times=None):
    """``Predictor.predict`` over the horizon; returns q at ``times`` (default: the edges)."""
    pred = Predictor(setup.model, config)
    torque = setup.schedule if torque is None else torque
    times = setup.edges if times is None else times
    state = {}

    def run():
        traj = pred.predict(setup.q0, setup.v0, setup.horizon, torque=torque)
        state['traj'] = traj
        return traj
    run.state = state
    run.times = times
    return run


# ---------------------------------------------------------------------------- measuring
@dataclasses.dataclass
class Run:
    """One point of a work-precision curve."""

    family: str
    param: float
    fn: object                # () -> q samples (or a Trajectory)
    to_q: object = None       # converts fn's result to q samples
    error: float = math.nan
    cpu: float = math.nan
    note: str = ''


def _errors(run, out, q_ref, pin_model):
    if out is None:
        return math.inf, 'failed'
    if run.to_q is not None:
        out = run.to_q(out)
    if out is None or not np.all(np.isfinite(out)):
        return math.inf, 'diverged'
    return float(max_position_error(pin_model, q_ref, out).max()), ''


def hop_to_q(run_fn):
    """The converter of a HOP run's Trajectory to q at the run's sample times."""
    def to_q(traj):
        if not traj.success:
            return None
        return traj.at(run_fn.times)[0]
    return to_q


def measure(runs, q_ref, pin_model, repeats, log=print):
    """Errors (first call; also a warm-up) and interleaved median CPU of ``runs``.

    Within a family the runs go from loose to tight: once one took more than
    :data:`RUN_BUDGET`, the tighter ones are skipped (noted). Failed or diverged runs keep an
    infinite error and are not timed.
    """
    over = set()
    timed = {}
    with warnings.catch_warnings(), _mujoco_warnings_to_python():
        warnings.simplefilter('ignore')
        for i, r in enumerate(runs):
            if r.family in over:
                r.note = 'skipped (budget)'
                continue
            start = time.process_time()
            try:
                out = r.fn()
            except Exception as exc:  # a contender's failure is a result, not a crash
                out, r.note = None, f'error: {type(exc).__name__}'
            first = time.process_time() - start
            r.error, note = _errors(r, out, q_ref, pin_model)
            r.note = r.note or note
            if first > RUN_BUDGET:
                over.add(r.family)
            if math.isfinite(r.error):
                timed[i] = r.fn
                r.cpu = first
        medians = interleaved_medians(timed, repeats, single_above=SINGLE_ABOVE) \
            if repeats > 1 else {i: runs[i].cpu for i in timed}
    for i, cpu in medians.items():
        runs[i].cpu = cpu
    for r in runs:
        log(f'    {r.family:28s} {r.param:9.3g}  error {r.error:9.2e}  cpu {r.cpu * 1e3:9.2f} ms'
            f'  {r.note}')
    return runs


def curves(runs):
    """``{family: [(error, cpu, param), ...]}`` of the measured runs."""
    out = {}
    for r in runs:
        out.setdefault(r.family, []).append((r.error, r.cpu, r.param))
    return out


def best_at(curve_map, target, families):
    """Cheapest of ``families`` at ``target``: ``(cpu, family)`` or ``(nan, None, best err)``."""
    best = (math.nan, None)
    best_err = math.inf
    for fam in families:
        if fam not in curve_map:
            continue
        cpu, ok, err = cost_at([(e, c) for e, c, _ in curve_map[fam]], target)
        best_err = min(best_err, err) if math.isfinite(err) else best_err
        if ok and not cpu >= best[0]:
            best = (cpu, fam)
    return best[0], best[1], best_err


# ---------------------------------------------------------------------------- sections
def hold_runs(setup, quick):
    """Every contender's runs on one hold problem (loose to tight within a family)."""
    runs = []
    mj = MujocoHeld(setup)
    integrators = ('RK4', 'implicitfast') if quick else tuple(MUJOCO_INTEGRATORS)
    dts = (1e-3, 2.5e-4, 5e-5) if quick else MUJOCO_DTS
    for name in integrators:
        for dt in dts:
            runs.append(Run(f'MuJoCo {name}', dt, mj.runner(MUJOCO_INTEGRATORS[name], dt),
                            to_q=mj.to_pin))
    tols = (1e-6, 1e-9) if quick else SCIPY_TOLS
    for tol in tols:
        runs.append(Run('SciPy DOP853', tol, scipy_held(setup, 'DOP853', tol, tol)))
    for tol in tols[:1] if quick else RADAU_TOLS:
        runs.append(Run('SciPy Radau', tol, scipy_held(setup, 'Radau', tol, tol, jacobian=True)))
    for tol in (1e-8,) if quick else CVODE_TOLS:
        runs.append(Run('CVODE BDF', tol, cvode_held(setup, tol, tol)))
    configs = {k: HOP_CONFIGS[k] for k in ('HOP default (p2q3g2, 5 ms)', 'HOP p3q4g3 1 ms',
                                           'HOP adaptive p2q3g2')} if quick else HOP_CONFIGS
    for label, kw in configs.items():
        for tol in (1e-6, 1e-10) if quick else HOP_TOLS:
            fn = hop_runner(setup, PredictorConfig(rtol=tol, atol=HOP_ATOL_RATIO * tol, **kw))
            runs.append(Run(label, tol, fn, to_q=hop_to_q(fn)))
    return runs, mj


def families_of(curve_map, prefix):
    return [f for f in curve_map if f.startswith(prefix)]


def hold_section(quick, repeats, log, problems=None, horizons=None):
    """Work-precision curves of the hold problems; the target table rows."""
    problems = PROBLEMS[:1] if quick else (problems or PROBLEMS)
    horizons = (0.1,) if quick else (horizons or HORIZONS)
    results = []
    for horizon in horizons:
        for prob in problems:
            setup = Setup(prob.case(), horizon)
            log(f'  {prob.name} {horizon:g} s: reference ...')
            start = time.process_time()
            q_ref = reference_held(setup)
            ref_cpu = time.process_time() - start
            runs, mj = hold_runs(setup, quick)
            fwd = mj.check_forward()
            if fwd > FORWARD_CHECK_RTOL:
                raise RuntimeError(f'MuJoCo forward dynamics differ from pin.aba by {fwd:.1e}')
            measure(runs, q_ref, setup.pin_model, repeats, log)
            cm = curves(runs)
            results.append(dict(problem=prob.name, label=prob.label, horizon=horizon,
                                reference_cpu=ref_cpu, forward_check=fwd,
                                curves={f: [list(p) for p in c] for f, c in cm.items()},
                                notes={f'{r.family} {r.param:g}': r.note for r in runs
                                       if r.note},
                                targets=target_rows(cm)))
    return results


def target_rows(cm):
    """Per target: MuJoCo-best, HOP-best, SciPy and CVODE CPU and the ratios."""
    rows = []
    mj_f, hop_f = families_of(cm, 'MuJoCo'), families_of(cm, 'HOP')
    for target in TARGETS:
        row = dict(target=target)
        for key, fams in (('mujoco', mj_f), ('hop', hop_f), ('dop853', ['SciPy DOP853']),
                          ('radau', ['SciPy Radau']), ('cvode', ['CVODE BDF']),
                          ('hop_default', ['HOP default (p2q3g2, 5 ms)'])):
            cpu, fam, err = best_at(cm, target, fams)
            row[key] = dict(cpu=cpu, family=fam, best_error=err)
        rows.append(row)
    return rows


def restart_section(quick, log):
    """Restart at an input breakpoint vs a plain step (ur5, k = 1e4, h = 1 ms)."""
    horizon = 0.1 if quick else 0.5
    prob = PROBLEMS[0]
    out = {}
    runs = {}
    for kind, constant in (('held, changing every 1 ms', False), ('constant', True)):
        setup = Setup(prob.case(), horizon, constant=constant)
        fn = hop_runner(setup, PredictorConfig(step=1e-3))
        fn()
        runs[kind] = (fn, setup)
    medians = interleaved_medians({k: v[0] for k, v in runs.items()}, 1 if quick else REPEATS)
    for kind, (fn, setup) in runs.items():
        info = fn.state['traj'].info
        n_out = len(setup.edges) - 1
        out[kind] = dict(cpu=medians[kind], per_output_step=medians[kind] / n_out,
                         per_step=medians[kind] / info['steps'], steps=info['steps'],
                         restarts=info['restarts'], split_steps=info['split_steps'],
                         residual_evaluations=info['residual_evaluations'],
                         jacobian_evaluations=info['jacobian_evaluations'],
                         lu_decompositions=info['lu_decompositions'],
                         newton_iterations=info['newton_iterations'])
        log(f'  restart: {kind}: {out[kind]}')
    a, b = out['held, changing every 1 ms'], out['constant']
    out['ratio_per_step'] = a['per_step'] / b['per_step']
    out['ratio_per_output_step'] = a['per_output_step'] / b['per_output_step']
    out['horizon'] = horizon
    return out


def sinusoid_series(s, t0, order):
    """Exact Taylor coefficients in ``t - t0`` of a :class:`Sinusoid`, shape (order+1, n)."""
    out = np.zeros((order + 1, s.amp.shape[1]))
    arg = s.omega * t0 + s.phase
    fact = 1.0
    for k in range(order + 1):
        if k:
            fact *= k
        out[k] = np.sum(s.amp * s.omega ** k * np.sin(arg + 0.5 * np.pi * k), axis=0) / fact
    out[0] += s.offset
    return out


class JetTorque:
    """A case's smooth torque as a callable that also accepts the engine's time jet.

    Called with ``Jet([t0, 1, 0, ...])`` it returns the exact Taylor coefficients in
    ``t - t0`` (the documented fast path of :mod:`dynamic_predictor.predictor.inputs`); with
    a float, the value.
    """

    def __init__(self, sinusoid, idx, nv):
        self.s, self.idx, self.nv = sinusoid, np.asarray(idx), int(nv)

    def __call__(self, t):
        from dynamic_predictor.core import Jet

        if isinstance(t, Jet):
            c = np.asarray(t.c, dtype=float)
            if c.ndim != 1 or (c.size > 1 and (c[1] != 1.0 or np.any(c[2:]))):
                raise TypeError('only the time jet t0 + (t - t0) is supported')
            out = np.zeros((c.size, self.nv))
            out[:, self.idx] = sinusoid_series(self.s, float(c[0]), c.size - 1)
            return Jet(out)
        out = np.zeros(self.nv)
        out[self.idx] = self.s(t)
        return out


def step_breakdown(pred, q0, v0, torque, quick):
    """Where a ``predict_step`` call's CPU goes: input encoding, engine, outputs, wrapper."""
    from dynamic_predictor.predictor.inputs import encode_inputs

    eng, impl = pred.engine, pred.kernel._impl
    pieces = encode_inputs(pred.model, pred._act_idx, 0.0, STEP_DT, torque, None)
    fns = {'predict_step': lambda: pred.predict_step(q0, v0, STEP_DT, torque=torque),
           'encode_inputs (Python)': lambda: encode_inputs(pred.model, pred._act_idx, 0.0,
                                                           STEP_DT, torque, None),
           'engine, with output accelerations': lambda: eng.run(impl, q0, v0, 0.0, STEP_DT,
                                                                pieces, step=STEP_DT),
           'engine, no output accelerations': lambda: eng.run(impl, q0, v0, 0.0, STEP_DT, pieces,
                                                              step=STEP_DT,
                                                              accelerations=False)}
    for fn in fns.values():
        fn()
    med = interleaved_medians(fns, 1 if quick else REPEATS, min_seconds=0.05)
    total = med['predict_step']
    parts = {'input encoding (Python)': med['encode_inputs (Python)'],
             'engine: the step, its estimate and propagation': med[
                 'engine, no output accelerations'],
             'engine: ABA accelerations at the two outputs': med[
                 'engine, with output accelerations'] - med['engine, no output accelerations'],
             'validation, result objects (Python)': total - med['encode_inputs (Python)']
             - med['engine, with output accelerations']}
    return total, parts


def per_step_section(quick, log):
    """A HOP step against ``pin.rnea`` (ur5, solo12), and MuJoCo's steps for context."""
    rows, breakdown = [], []
    for robot in ('ur5', 'solo12'):
        case = get_case(f'{robot}_free')
        model, smooth, _ = model_from_case(case)
        pm = model.pin_model
        data = pm.createData()
        q0, v0 = case.q0, case.v0
        a0 = np.zeros(pm.nv)
        rnea = cpu_seconds(functools.partial(pin.rnea, pm, data, q0, v0, a0), 0.05)[0]
        _, _, iv = _actuated(pm)
        jet = JetTorque(case.torque, iv, pm.nv)
        held = TorqueSchedule.constant(smooth(0.0))
        pred = Predictor(model, PredictorConfig())
        calls = {'held input': held, 'smooth callable (values)': smooth,
                 'smooth callable (jets)': jet}
        fns = {k: functools.partial(pred.predict_step, q0, v0, STEP_DT, torque=tq)
               for k, tq in calls.items()}
        info = {k: fn().info for k, fn in fns.items()}
        med = interleaved_medians(fns, 1 if quick else REPEATS, min_seconds=0.05)
        for k in calls:
            rows.append(dict(robot=robot, kind=f'predict_step {STEP_DT * 1e3:g} ms, {k}',
                             cpu=med[k], ratio=med[k] / rnea, steps=info[k]['steps'],
                             rnea=rnea, work={key: info[k][key] for key in (
                                 'residual_evaluations', 'jacobian_evaluations',
                                 'lu_decompositions', 'newton_iterations')}))
        total, parts = step_breakdown(pred, q0, v0, held, quick)
        breakdown.append(dict(robot=robot, total=total, parts=parts, rnea=rnea))
        # the hold problem's plain steps: CPU per accepted step of a 1 ms fixed-step run
        prob = next(p for p in PROBLEMS if p.robot == robot)
        setup = Setup(prob.case(), 0.1 if quick else 0.5)
        fn = hop_runner(setup, PredictorConfig(step=1e-3))
        fn()
        steps = fn.state['traj'].info['steps']
        cpu = interleaved_medians({'h': fn}, 1 if quick else REPEATS)['h']
        rows.append(dict(robot=robot, kind=f'step of predict() on {prob.name} (1 ms holds)',
                         cpu=cpu / steps, ratio=cpu / steps / rnea, steps=1, rnea=rnea))
        mj = MujocoHeld(setup)
        for name in ('RK4', 'Euler'):
            dt = 1e-4
            run = mj.runner(MUJOCO_INTEGRATORS[name], dt)
            cpu = interleaved_medians({'m': run}, 1 if quick else REPEATS)['m']
            n = setup.horizon / dt
            rows.append(dict(robot=robot, kind=f'MuJoCo {name} step (mj_step, nstep)',
                             cpu=cpu / n, ratio=cpu / n / rnea, steps=1, rnea=rnea))
    for r in rows:
        log(f"  per step: {r['robot']} {r['kind']}: {r['cpu'] * 1e6:.1f} us = "
            f"{r['ratio']:.1f}x rnea")
    return rows, breakdown


def node_section(quick, repeats, log):
    """The node's configuration: held input, 50 ms horizon, 5 ms outputs; HOP vs MuJoCo."""
    rows = []
    robots = ('ur5',) if quick else ('ur5', 'solo12')
    stiff = (1e4,) if quick else NODE_STIFFNESS
    for robot in robots:
        for k in stiff:
            prob = HoldProblem(f'{robot}_k{k:.0e}', robot, k)
            setup = Setup(prob.case(), NODE_HORIZON, constant=True)
            times = np.round(np.arange(int(round(NODE_HORIZON / NODE_STEP)) + 1) * NODE_STEP,
                             12)
            idx = np.rint(times * HOLD_RATE).astype(int)
            q_ref = reference_held(setup)[idx]
            mj = MujocoHeld(setup)
            runs = []
            for name in (('RK4', 'implicitfast') if quick else MUJOCO_INTEGRATORS):
                for dt in ((1e-3, 1e-4) if quick else MUJOCO_DTS):
                    runs.append(Run(f'MuJoCo {name}', dt,
                                    mj.runner(MUJOCO_INTEGRATORS[name], dt),
                                    to_q=lambda qpos, i=idx, mj=mj: mj.to_pin(qpos[i])))
            for label, kw in (('HOP default (p2q3g2, 5 ms)', {}),
                              ('HOP p3q4g3 5 ms', dict(p=3, q=4))):
                for tol in ((1e-6,) if quick else (1e-4, 1e-6, 1e-8, 1e-10)):
                    fn = hop_runner(setup, PredictorConfig(rtol=tol, atol=HOP_ATOL_RATIO * tol,
                                                           **kw), times=times)
                    runs.append(Run(label, tol, fn, to_q=hop_to_q(fn)))
            log(f'  node: {robot} k = {k:.0e}')
            measure(runs, q_ref, setup.pin_model, repeats, log)
            cm = curves(runs)
            default = next(r for r in runs if r.family.startswith('HOP default')
                           and r.param == 1e-6)
            mj_cpu, mj_fam, mj_err = best_at(cm, default.error, families_of(cm, 'MuJoCo'))
            rows.append(dict(robot=robot, stiffness=k, hop_error=default.error,
                             hop_cpu=default.cpu, mujoco_cpu=mj_cpu, mujoco_family=mj_fam,
                             mujoco_best_error=mj_err, ratio=mj_cpu / default.cpu,
                             curves={f: [list(p) for p in c] for f, c in cm.items()}))
    return rows


def smooth_section(quick, repeats, log):
    """2 s smooth-torque cases: adaptive HOP vs DOP853 at max error <= SMOOTH_TARGET."""
    rows = []
    groups = {'free': ('ur5_free',), 'stiff': ('ur5_k1e4',)} if quick else SMOOTH_CASES
    duration = 0.2 if quick else SMOOTH_DURATION
    for kind, names in groups.items():
        for name in names:
            case = dataclasses.replace(get_case(name), duration=duration)
            t = np.round(np.arange(int(round(duration / SMOOTH_SAMPLE)) + 1) * SMOOTH_SAMPLE, 12)
            log(f'  smooth: {name} reference ...')
            ref = case.run_aba(t, rtol=REFERENCE_TOL, atol=REFERENCE_TOL)
            model, torque, command = model_from_case(case)
            runs = []
            for tol in ((1e-7, 1e-9) if quick else SMOOTH_DOP_TOLS):
                runs.append(Run('SciPy DOP853', tol, scipy_smooth(case, t, tol)))
            for tol in ((1e-6, 1e-8) if quick else SMOOTH_HOP_TOLS):
                pred = Predictor(model, PredictorConfig(step=None, rtol=tol,
                                                        atol=HOP_ATOL_RATIO * tol))
                fn = functools.partial(pred.predict, case.q0, case.v0, duration,
                                       torque=torque, command=command)
                fn.times = t
                runs.append(Run('HOP adaptive p2q3g2', tol, fn, to_q=hop_to_q(fn)))
            measure(runs, ref.q, case.pinocchio_model(), repeats, log)
            cm = curves(runs)
            hop_cpu, _, hop_err = best_at(cm, SMOOTH_TARGET, ['HOP adaptive p2q3g2'])
            dop_cpu, _, dop_err = best_at(cm, SMOOTH_TARGET, ['SciPy DOP853'])
            rows.append(dict(case=name, kind=kind, duration=duration, hop_cpu=hop_cpu,
                             hop_best_error=hop_err, dop_cpu=dop_cpu, dop_best_error=dop_err,
                             ratio=dop_cpu / hop_cpu,
                             curves={f: [list(p) for p in c] for f, c in cm.items()}))
    return rows


def adaptive_section(quick, log):
    """CPU of an adaptive 0.5 s solo12 prediction (default tolerances)."""
    case = get_case('solo12_free')
    model, torque, _ = model_from_case(case)
    pred = Predictor(model, PredictorConfig(step=None))
    held = TorqueSchedule.constant(torque(0.0))
    fns = {'smooth callable': lambda: pred.predict(case.q0, case.v0, ADAPTIVE_HORIZON,
                                                   torque=torque),
           'held input': lambda: pred.predict(case.q0, case.v0, ADAPTIVE_HORIZON, torque=held)}
    info = {k: fn().info for k, fn in fns.items()}
    med = interleaved_medians(fns, 1 if quick else REPEATS)
    rows = [dict(kind=k, cpu=med[k], **{key: info[k][key] for key in ADAPTIVE_COUNTERS})
            for k in fns]
    for r in rows:
        log(f"  adaptive solo12 0.5 s, {r['kind']}: {r['cpu'] * 1e3:.2f} ms, {r}")
    return rows


# ---------------------------------------------------------------------------- report
def _ms(x):
    return fmt(x * 1e3, '.3g') if math.isfinite(x) else '–'


def _cell(entry, target):
    """CPU (ms) of a contender at a target, or how far it stayed from it."""
    if entry['family'] is None:
        if math.isfinite(entry['best_error']):
            return f"missed (best {entry['best_error']:.1e}, {entry['best_error'] / target:.3g}x)"
        return 'not run'
    return _ms(entry['cpu'])


def _ratio(a, b):
    return a['cpu'] / b['cpu'] if (a['family'] and b['family']) else math.nan


def figure(hold, path, horizon):
    """Work-precision curves (error vs CPU) of every problem at one horizon."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    rows = [r for r in hold if r['horizon'] == horizon]
    if not rows:
        return None
    fig, axes = plt.subplots(1, len(rows), figsize=(4.2 * len(rows), 4.6), squeeze=False)
    families = list(dict.fromkeys(f for r in rows for f in r['curves']))
    colors = {f: plt.cm.tab20(i % 20) for i, f in enumerate(families)}
    for ax, r in zip(axes[0], rows):
        for fam, pts in r['curves'].items():
            env = lower_envelope([(e, c) for e, c, _ in pts])
            if not env:
                continue
            e, c = zip(*env)
            style = '-o' if fam.startswith('HOP') else ('--s' if fam.startswith('MuJoCo')
                                                         else ':^')
            ax.loglog(np.array(c) * 1e3, e, style, ms=3, lw=1, label=fam, color=colors[fam])
        for tgt in TARGETS:
            ax.axhline(tgt, color='0.8', lw=0.6)
        ax.set_title(r['label'], fontsize=8)
        ax.set_xlabel('CPU (ms)')
        ax.set_ylabel('max position error')
        ax.grid(True, which='major', lw=0.3)
    handles = [plt.Line2D([], [], color=colors[f], marker='o' if f.startswith('HOP') else (
        's' if f.startswith('MuJoCo') else '^'), ms=3, lw=1) for f in families]
    fig.legend(handles, families, loc='lower center', ncol=min(5, len(families)), fontsize=6)
    fig.suptitle(f'1 kHz held torque, {horizon:g} s prediction (lower envelopes)', fontsize=9)
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    fig.savefig(path, dpi=70)
    plt.close(fig)
    return path.name


def report(res, out_dir, quick):
    lines = ['# HOP engine vs MuJoCo, SciPy and CVODE', '', res['header'], '',
             'Every time is process CPU of the integration call, BLAS pinned to one thread, '
             'runs interleaved over the repeats, medians (see the script\'s docstring). '
             'Ratios compare runs of the same problem in this run.', '']
    lines += ['## 1 kHz held torque: CPU (ms) to reach a max position error', '',
              'Error: max over the 1 ms hold boundaries of the max-norm of `pin.difference` '
              'against DOP853 at 1e-12 restarted at every hold. *MuJoCo-best* / *HOP-best*: '
              'the cheapest integrator and dt / configuration at that target '
              '(interpolated on its work-precision curve); *missed*: the contender\'s best '
              'error and its factor over the target. Ratios: CPU / HOP-best CPU '
              '(*HOP/MuJoCo* < 1 means HOP is cheaper).', '',
              '| problem | T (s) | target | MuJoCo-best | HOP-best | HOP/MuJoCo | DOP853 '
              '| DOP853/HOP | Radau | Radau/HOP | CVODE BDF | CVODE/HOP | HOP default |',
              '|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for r in res['hold']:
        for row in r['targets']:
            tgt = row['target']
            mjc, hop = row['mujoco'], row['hop']
            lines.append(
                f"| {r['label']} | {r['horizon']:g} | {tgt:.0e} | {_cell(mjc, tgt)}"
                f"{' (' + mjc['family'][7:] + ')' if mjc['family'] else ''} | {_cell(hop, tgt)}"
                f"{' (' + hop['family'][4:] + ')' if hop['family'] else ''} | "
                f"{fmt(_ratio(hop, mjc))} | {_cell(row['dop853'], tgt)} | "
                f"{fmt(_ratio(row['dop853'], hop))} | {_cell(row['radau'], tgt)} | "
                f"{fmt(_ratio(row['radau'], hop))} | {_cell(row['cvode'], tgt)} | "
                f"{fmt(_ratio(row['cvode'], hop))} | {_cell(row['hop_default'], tgt)} |")
    lines += ['', 'MuJoCo\'s forward dynamics (native springs and dampers) agree with `pin.aba` '
              'plus the springs to ' + ', '.join(f"{r['problem']} {r['forward_check']:.1e}"
                                                for r in res['hold'][:len(PROBLEMS)])
              + ' (max relative difference of the accelerations at random states).', '']
    for png in res['figures']:
        lines += [f'![work-precision]({png})', '']
    lines += ['### Targets', ''] + [f'- {t}' for t in res['verdicts']['hold']] + ['']
    # per step
    rs = res['restart']
    a, b = rs['held, changing every 1 ms'], rs['constant']
    lines += ['## Restart at an input breakpoint vs a plain step', '',
              f"ur5, k = 1e4, `PredictorConfig(step=1e-3)`, {rs['horizon']:g} s: the same "
              'prediction with the torque held at 1 kHz (every step starts at a break) and '
              'with a constant torque.', '',
              '| input | CPU (ms) | per output step (us) | per accepted step (us) | steps | '
              'restarts | split | residual evals | Jacobians | LU | Newton |',
              '|---|---|---|---|---|---|---|---|---|---|---|']
    for kind, e in (('held, changing every 1 ms', a), ('constant', b)):
        lines.append(f"| {kind} | {_ms(e['cpu'])} | {e['per_output_step'] * 1e6:.1f} | "
                     f"{e['per_step'] * 1e6:.1f} | {e['steps']} | {e['restarts']} | "
                     f"{e['split_steps']} | {e['residual_evaluations']} | "
                     f"{e['jacobian_evaluations']} | {e['lu_decompositions']} | "
                     f"{e['newton_iterations']} |")
    lines += ['', f"Restart / plain, per accepted step: **{rs['ratio_per_step']:.2f}x**, per "
              f"output step {rs['ratio_per_output_step']:.2f}x (target <= 1.2x).", '',
              '## A step against `pin.rnea`', '',
              '| robot | what | CPU per step (us) | / pin.rnea | (sub-)steps |',
              '|---|---|---|---|---|']
    for r in res['per_step']:
        lines.append(f"| {r['robot']} | {r['kind']} | {r['cpu'] * 1e6:.1f} | "
                     f"{r['ratio']:.1f}x | {r['steps']} |")
    lines += ['', f'Where a {STEP_DT * 1e3:g} ms `predict_step` with a held input goes (us, and '
              'as multiples of `pin.rnea`; the engine parts timed through its Python binding):',
              '', '| robot | part | CPU (us) | / pin.rnea |', '|---|---|---|---|']
    for b in res['step_breakdown']:
        for part, t in b['parts'].items():
            lines.append(f"| {b['robot']} | {part} | {t * 1e6:.1f} | {t / b['rnea']:.1f}x |")
        lines.append(f"| {b['robot']} | **total** | {b['total'] * 1e6:.1f} | "
                     f"{b['total'] / b['rnea']:.1f}x |")
    lines += ['', '`pin.rnea` from Python: ' + ', '.join(
        f"{r['robot']} {r['rnea'] * 1e6:.2f} us" for r in res['per_step']
        if r['kind'].startswith('MuJoCo RK4')) + '.', '']
    lines += ['## The node\'s configuration: held input, 50 ms horizon, 5 ms outputs', '',
              'Error at the 5 ms outputs against DOP853 at 1e-12; HOP with the defaults '
              '(p2q3g2, 5 ms, rtol 1e-6, atol 1e-8); MuJoCo-best: the cheapest MuJoCo '
              'integrator and dt at HOP\'s error (interpolated).', '',
              '| robot | k (damping ratio 0.7) | HOP error | HOP CPU (ms) | MuJoCo-best CPU (ms) '
              '| MuJoCo / HOP |', '|---|---|---|---|---|---|']
    for r in res['node']:
        mj = _ms(r['mujoco_cpu']) + (f" ({r['mujoco_family'][7:]})" if r['mujoco_family'] else
                                     f" missed (best {r['mujoco_best_error']:.1e})")
        lines.append(f"| {r['robot']} | {r['stiffness']:.0e} | {r['hop_error']:.1e} | "
                     f"{_ms(r['hop_cpu'])} | {mj} | {fmt(r['ratio'])} |")
    lines += ['', 'Target: MuJoCo / HOP >= 3.', '',
              '## Smooth torques: adaptive HOP vs DOP853 at max error <= '
              f'{SMOOTH_TARGET:g}', '',
              f'Predictions over T = {SMOOTH_DURATION:g} s ({res["smooth"][0]["duration"]:g} s '
              'in this run); stiff: the reference cases\' joint springs k = 1e4 (light '
              'damping), free: no springs.', '',
              'The reference cases\' smooth torques as a plain Python callable (the engine '
              'samples it per step); DOP853 with the same torque function on `pin.aba`; error '
              f'every {SMOOTH_SAMPLE * 1e3:g} ms against DOP853 at 1e-12.', '',
              '| case | kind | T (s) | HOP CPU (ms) | DOP853 CPU (ms) | DOP853 / HOP | target |',
              '|---|---|---|---|---|---|---|']
    for r in res['smooth']:
        hop = _ms(r['hop_cpu']) if math.isfinite(r['hop_cpu']) else \
            f"missed (best {r['hop_best_error']:.1e})"
        dop = _ms(r['dop_cpu']) if math.isfinite(r['dop_cpu']) else \
            f"missed (best {r['dop_best_error']:.1e})"
        lines.append(f"| {r['case']} | {r['kind']} | {r['duration']:g} | {hop} | {dop} | "
                     f"{fmt(r['ratio'])} | >= {10 if r['kind'] == 'stiff' else 3} |")
    lines += ['', '## Adaptive 0.5 s solo12 prediction', '',
              '| torque | CPU (ms) | ' + ' | '.join(k.replace('_', ' ') for k in ADAPTIVE_COUNTERS)
              + ' |', '|---|---|' + '---|' * len(ADAPTIVE_COUNTERS)]
    for r in res['adaptive']:
        lines.append(f"| {r['kind']} | {_ms(r['cpu'])} | "
                     + ' | '.join(str(r[k]) for k in ADAPTIVE_COUNTERS) + ' |')
    lines += ['', 'Target: <= 10 ms (default tolerances rtol 1e-6, atol 1e-8).', '']
    lines += ['## Summary of the targets', ''] + [f'- {t}' for t in res['verdicts']['all']]
    (out_dir / 'engine.md').write_text('\n'.join(lines) + '\n')


def verdicts(res):
    """One line per performance target: met, or by how much not."""
    hold_lines, all_lines = [], []
    for r in res['hold']:
        for row in r['targets']:
            tgt, hop, mjc = row['target'], row['hop'], row['mujoco']
            where = f"{r['problem']} {r['horizon']:g} s at {tgt:.0e}"
            if tgt in (1e-8, 1e-10):
                limit = 1.0 if tgt == 1e-8 else 0.5
                ratio = _ratio(hop, mjc)
                if hop['family'] is None:
                    hold_lines.append(f"{where}: HOP missed the target (best "
                                      f"{hop['best_error']:.1e}) -- MISSED")
                elif mjc['family'] is None:
                    hold_lines.append(f'{where}: MuJoCo missed the target, HOP reached it -- met')
                else:
                    ok = ratio <= limit
                    hold_lines.append(f"{where}: HOP/MuJoCo-best {ratio:.2f} (target <= {limit:g})"
                                      f" -- {'met' if ok else f'MISSED by {ratio / limit:.2f}x'}")
            for key in ('dop853', 'radau', 'cvode'):
                other = row[key]
                if hop['family'] is None or other['family'] is None:
                    continue
                ratio = _ratio(other, hop)
                if ratio < 10:
                    hold_lines.append(f'{where}: {key}/HOP {ratio:.2f} (target >= 10) -- '
                                      f'MISSED by {10 / ratio:.2f}x')
    all_lines += hold_lines
    rs = res['restart']
    all_lines.append(f"restart / plain step {rs['ratio_per_step']:.2f} (target <= 1.2) -- "
                     + ('met' if rs['ratio_per_step'] <= 1.2 else
                        f"MISSED by {rs['ratio_per_step'] / 1.2:.2f}x"))
    for r in res['per_step']:
        if r['kind'].startswith('step of predict'):
            lim = 10
        elif r['robot'] == 'solo12' and 'callable' in r['kind']:
            lim = 60
        elif r['robot'] == 'solo12' and 'held' in r['kind']:
            lim = 30
        else:
            continue
        ok = r['ratio'] <= lim
        all_lines.append(f"{r['robot']} {r['kind']}: {r['ratio']:.1f}x rnea (target <= {lim}x) -- "
                         + ('met' if ok else f"MISSED by {r['ratio'] / lim:.2f}x"))
    for r in res['node']:
        where = f"node config {r['robot']} k = {r['stiffness']:.0e}"
        if r['mujoco_family'] is None:
            # MuJoCo does not reach the error of HOP's default configuration at any dt
            all_lines.append(f"{where}: MuJoCo's best error {r['mujoco_best_error']:.1e} is above "
                             f"HOP's {r['hop_error']:.1e} (target >= 3x less CPU at the same "
                             'error) -- met')
            continue
        ok = r['ratio'] >= 3
        all_lines.append(f"{where}: MuJoCo/HOP {fmt(r['ratio'])} (target >= 3) -- "
                         + ('met' if ok else f"MISSED by {3 / r['ratio']:.2f}x"))
    for r in res['smooth']:
        lim = 10 if r['kind'] == 'stiff' else 3
        where = f"smooth {r['case']} ({r['kind']})"
        if not math.isfinite(r['hop_cpu']):
            all_lines.append(f"{where}: HOP does not reach {SMOOTH_TARGET:g} (best "
                             f"{r['hop_best_error']:.1e}; DOP853 best {r['dop_best_error']:.1e}"
                             ') -- MISSED')
            continue
        if not math.isfinite(r['dop_cpu']):
            all_lines.append(f"{where}: DOP853 does not reach {SMOOTH_TARGET:g}, HOP does -- met")
            continue
        ok = r['ratio'] >= lim
        all_lines.append(f"{where}: DOP853/HOP {fmt(r['ratio'])} (target >= {lim}) -- "
                         + ('met' if ok else f"MISSED by {lim / r['ratio']:.2f}x"))
    for r in res['adaptive']:
        if r['kind'] == 'smooth callable':
            ok = r['cpu'] <= 0.010
            all_lines.append(f"adaptive 0.5 s solo12: {r['cpu'] * 1e3:.2f} ms (target <= 10 "
                             'ms) -- ' + ('met' if ok else f"MISSED by {r['cpu'] / 0.010:.2f}x"))
    return dict(hold=hold_lines, all=all_lines)


def run(quick=False, out_dir=RESULTS, log=print, problems=None, horizons=None):
    """Run every section; write the report; return the results dict.

    ``problems`` (names of :data:`PROBLEMS`) and ``horizons`` restrict the hold section.
    """
    import pathlib

    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    repeats = 1 if quick else REPEATS
    res = dict(header=run_header('bench_engine.py', quick), quick=quick)
    log('hold problems')
    chosen = None if problems is None else [p for p in PROBLEMS if p.name in problems]
    res['hold'] = hold_section(quick, repeats, log, chosen, horizons)
    res['figures'] = [f for h in sorted({r['horizon'] for r in res['hold']})
                      if (f := figure(res['hold'], out_dir / f'engine_wp_{h:g}s.png', h))]
    log('restart cost')
    res['restart'] = restart_section(quick, log)
    log('per step')
    res['per_step'], res['step_breakdown'] = per_step_section(quick, log)
    log('node configuration')
    res['node'] = node_section(quick, repeats, log)
    log('smooth torques')
    res['smooth'] = smooth_section(quick, repeats, log)
    log('adaptive solo12')
    res['adaptive'] = adaptive_section(quick, log)
    res['verdicts'] = verdicts(res)
    report(res, out_dir, quick)
    (out_dir / 'engine.json').write_text(json.dumps(res, default=float))
    return res


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true',
                        help='smoke test: one problem over 0.1 s, few points (< 60 s)')
    parser.add_argument('--out', default=str(RESULTS), help='result directory')
    parser.add_argument('--problems', nargs='*', choices=[p.name for p in PROBLEMS],
                        help='hold problems to run (default: all)')
    parser.add_argument('--horizons', nargs='*', type=float, help='hold horizons in s '
                        f'(default: {" ".join(f"{h:g}" for h in HORIZONS)})')
    args = parser.parse_args()
    start = time.time()
    run(args.quick, args.out, problems=args.problems, horizons=args.horizons)
    print(f'wrote {args.out}/engine.md in {time.time() - start:.0f} s')


if __name__ == '__main__':
    sys.exit(main())
