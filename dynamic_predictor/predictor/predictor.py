# SPDX-License-Identifier: Apache-2.0
"""The robot predictor: HOP predictions of a :class:`~dynamic_predictor.model.RobotModel`.

The state of a step is the robot's chart position ``x`` and chart velocity ``v`` (see
:mod:`dynamic_predictor.model.chart`: ``dx/dt = v`` exactly; joint angles and, for a
free-flyer, three translations and three X-Y-Z rotations of the base in the frame of the
chart centre, re-centred at every step). The ODE residual is the inverse-dynamics torque
residual

    E(t) = RNEA(q(x), v, dv/dt) + k (q - q_rest) + d v - tau_act(t) - tau(t)

with its Taylor coefficients and exact sensitivities from the compiled kernel
(:class:`dynamic_predictor.model.TaylorKernel`, patent US 9,260,147 Appendix I). Every
prediction runs in the compiled engine (:mod:`dynamic_predictor.predictor.engine`), which
also estimates every prediction's error. The model is only read: gains and springs come from
the model and the inputs at each call, so one model can serve predictors in several threads.
"""

import math
import time
import warnings

import numpy as np

from .config import PredictorConfig
from .engine import Engine
from .feedforward import solve_feedforward
from .inputs import encode_inputs
from .results import StepBatch, StepResult, Trajectory

__all__ = ['Predictor']

QUATERNION_NORM_TOL = 1e-6   # |norm - 1| of a base quaternion accepted as a unit quaternion


class Predictor:
    """Predict robot motion with the HOP method (see the module docstring).

    Parameters
    ----------
    model : RobotModel
        The robot (springs, dampers and actuator gains are read at every call, never written).
    config : PredictorConfig, optional
    """

    def __init__(self, model, config=None):
        from dynamic_predictor.model import TaylorKernel
        self.model = model
        self.config = config or PredictorConfig()
        model.check_predictable()
        self.kernel = TaylorKernel(model)
        self.engine = Engine(model, self.config)
        self._act_idx = np.array([j.idx_v for j in model.joints], dtype=int)
        cfg = self.config
        if model.floating_base and cfg.integrals == 0:
            warnings.warn(
                'integrals=0 on a floating base: the multi-derivative end conditions do not '
                'contain the residual\'s integral, so the impulse-momentum balance of the base '
                'holds only as far as the error estimate checks it (use integrals >= 1)',
                stacklevel=2)

    # ------------------------------------------------------------------ validation
    def _check_state(self, q0, v0):
        m = self.model
        q0 = np.asarray(q0, dtype=float).reshape(-1)
        v0 = np.asarray(v0, dtype=float).reshape(-1)
        if q0.shape != (m.nq,) or v0.shape != (m.nv,):
            raise ValueError(f'q0 must have {m.nq} and v0 {m.nv} entries, got '
                             f'{q0.size} and {v0.size}')
        if not (np.isfinite(q0).all() and np.isfinite(v0).all()):
            raise ValueError('q0/v0 contain NaN or Inf')
        if m.floating_base:
            norm = math.sqrt(q0[3:7] @ q0[3:7])
            if not abs(norm - 1.0) < QUATERNION_NORM_TOL:
                raise ValueError(f'base quaternion has norm {norm:.6g}, not 1')
        return q0, v0

    def _run(self, q0, v0, t0, t1, torque, command, step, error0=None, start_acceleration=True):
        pieces = encode_inputs(self.model, self._act_idx, t0, t1, torque, command)
        self.kernel._sync()
        start = time.perf_counter()
        if error0 is not None:
            error0 = np.asarray(error0, dtype=float).reshape(-1)
            if error0.shape != (2 * self.model.nv,) or not np.all(np.isfinite(error0)):
                raise ValueError(f'error0 must be {2 * self.model.nv} finite values')
        res = self.engine.run(self.kernel._impl, q0, v0, t0, t1, pieces, step=step,
                              error0=error0, start_acceleration=start_acceleration)
        info = dict(res['work'])
        del info['kernel_seconds']        # a timing (Engine.counters keeps the total)
        info['max_error_norm'] = res['max_error_norm']
        info['max_root_distance'] = res['max_root_distance']
        info['solve_time'] = time.perf_counter() - start
        return res, pieces, info

    # ------------------------------------------------------------------ prediction
    def predict(self, q0, v0, horizon, t0=0.0, torque=None, command=None):
        """Predict the motion over ``[t0, t0 + horizon]`` from ``(q0, v0)``.

        ``torque``: None, a TorqueSchedule, a PiecewisePolynomial, a SciPy PPoly or a
        callable ``t -> (nv,)`` (zero on the base of a floating-base robot); ``command``:
        None, a CommandSchedule, a CommandSpline or a FunctionCommand over the actuated
        joints (``model.joint_names`` order). Returns a :class:`Trajectory` with its error
        estimate; a failed solve is reported there (``success`` False, arrays truncated),
        never returned as a state.
        """
        q0, v0 = self._check_state(q0, v0)
        if not (np.isfinite(horizon) and horizon > 0):
            raise ValueError('horizon must be positive')
        if not np.isfinite(t0):
            raise ValueError('t0 must be finite')
        res, pieces, info = self._run(q0, v0, float(t0), float(t0 + horizon), torque, command,
                                      self.config.step)
        return Trajectory(res, self.model, pieces, info)

    def predict_step(self, q0, v0, dt, t0=0.0, torque=None, command=None, error0=None):
        """Predict ``dt`` ahead: a :class:`StepResult` (end state, error estimate, work).

        One output step of ``dt`` (sub-stepped as the error control needs); with adaptive
        steps (``config.step`` None) adaptive steps to ``t0 + dt``. A failed solve is
        reported in ``success`` / ``message`` with NaN state, never as a state.
        ``error0``: the ``error_vector`` of a previous step ending at ``(q0, v0)`` -- a chain
        of one-step predictions then carries the same global error estimate as one
        prediction over the chain.
        """
        q0, v0 = self._check_state(q0, v0)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError('dt must be positive')
        step = None if self.config.step is None else float(dt)
        res, _, info = self._run(q0, v0, float(t0), float(t0 + dt), torque, command, step,
                                 error0, start_acceleration=False)
        return self._step_result(res, info, float(t0 + dt))

    def _step_result(self, res, info, t1):
        m = self.model
        if res['ok']:
            return StepResult(t1, res['q'][-1], res['v'][-1], res['a'][-1], res['tau'][-1],
                              True, 'ok', info, float(res['error_q'][-1]),
                              float(res['error_v'][-1]), res['error_end'])
        nan = np.full(m.nv, np.nan)
        return StepResult(t1, np.full(m.nq, np.nan), nan, nan.copy(), nan.copy(), False,
                          res['message'], info, np.nan, np.nan, np.full(2 * m.nv, np.nan))

    def predict_steps(self, q0, v0, dt, t0, torque=None, command=None):
        """Many independent one-step predictions: from each row's state, ``dt`` ahead.

        ``q0`` (N, nq), ``v0`` (N, nv), ``dt`` float or (N,), ``t0`` (N,) on the inputs'
        time axis. Returns a :class:`StepBatch` (per-row success, message, error estimate and
        work counters); rows that fail are NaN there.
        """
        m = self.model
        q0 = np.array(q0, dtype=float, ndmin=2)
        v0 = np.array(v0, dtype=float, ndmin=2)
        t0 = np.asarray(t0, dtype=float).reshape(-1)
        N = t0.size
        if q0.shape != (N, m.nq) or v0.shape != (N, m.nv):
            raise ValueError(f'q0 must be ({N}, {m.nq}) and v0 ({N}, {m.nv}), got '
                             f'{q0.shape} and {v0.shape}')
        dt = np.broadcast_to(np.asarray(dt, dtype=float), (N,))
        if not np.all(np.isfinite(dt) & (dt > 0)):
            raise ValueError('dt must be positive')
        if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(v0)) and np.all(np.isfinite(t0))):
            raise ValueError('q0/v0/t0 contain NaN or Inf')
        if m.floating_base:
            norm = np.linalg.norm(q0[:, 3:7], axis=1)
            bad = np.flatnonzero(~(np.abs(norm - 1.0) < QUATERNION_NORM_TOL))
            if bad.size:
                raise ValueError(f'base quaternion of row {bad[0]} has norm {norm[bad[0]]:.6g}, '
                                 'not 1')
        out = StepBatch.empty(N, m.nq, m.nv)
        out.t[:] = t0 + dt
        if not N:
            return out
        pieces = encode_inputs(m, self._act_idx, float(t0.min()), float((t0 + dt).max()),
                               torque, command)
        if pieces.extra is not None or self.config.step is None:
            # a callable input is evaluated in Python at every step, adaptive steps need the
            # general path: one prediction per row
            for i in range(N):
                self._batch_row(out, i, self.predict_step(q0[i], v0[i], dt[i], t0=t0[i],
                                                          torque=torque, command=command))
            return out
        self.kernel._sync()
        start = time.perf_counter()
        res = self.engine.run_rows(self.kernel._impl, q0, v0, t0, dt, pieces)
        ok = res['ok']
        out.success[:] = ok
        out.q[ok], out.v[ok], out.a[ok], out.tau[ok] = (res[k][ok] for k in ('q', 'v', 'a', 'tau'))
        out.error_q[ok], out.error_v[ok] = res['error_q'][ok], res['error_v'][ok]
        out.message[:] = [msg if not good else '' for msg, good in zip(res['message'], ok)]
        for key in StepBatch.COUNTERS:
            out.info[key][:] = res[key]
        overhead = (time.perf_counter() - start - float(np.sum(res['seconds']))) / N
        out.info['solve_time'][:] = res['seconds'] + overhead
        return out

    @staticmethod
    def _batch_row(out, i, r):
        out.success[i] = r.success
        out.message[i] = r.message if not r.success else ''
        if r.success:
            out.q[i], out.v[i], out.a[i], out.tau[i] = r.q, r.v, r.a, r.tau
            out.error_q[i], out.error_v[i] = r.error_q, r.error_v
        for key in StepBatch.COUNTERS:
            out.info[key][i] = int(r.info.get(key, 0))
        out.info['solve_time'][i] = r.info['solve_time']

    def feedforward(self, q0, v0, q_target, v_target, dt, t0=0.0, torque=None, command=None):
        """Feed-forward torque reaching ``(q_target, v_target)`` at ``t0 + dt``.

        Targets are given for the actuated joints (``model.joint_names``). The horizon is cut
        into sub-steps of ``config.step`` (one step when adaptive), solved jointly with a
        linear torque ``c0 + c1 (t - t0)`` on the actuated joints (patent claim 1). Returns
        :class:`~dynamic_predictor.predictor.results.Feedforward`; check ``success`` and the
        reported mismatch.
        """
        q0, v0 = self._check_state(q0, v0)
        na = self._act_idx.size
        q_target = np.asarray(q_target, dtype=float).reshape(-1)
        v_target = np.asarray(v_target, dtype=float).reshape(-1)
        if q_target.size != na or v_target.size != na:
            raise ValueError(f'targets need {na} entries (actuated joints)')
        if not (np.all(np.isfinite(q_target)) and np.all(np.isfinite(v_target))):
            raise ValueError('targets contain NaN or Inf')
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError('dt must be positive')
        pieces = encode_inputs(self.model, self._act_idx, t0, t0 + dt, torque, command)
        return solve_feedforward(self, q0, v0, q_target, v_target, float(dt), float(t0), pieces)

