# SPDX-License-Identifier: Apache-2.0
"""The feed-forward torque that takes the joints to a target (patent claim 1).

Solved in the compiled engine (``Engine.feedforward``, kernel/engine.cpp): S multi-integral
HOP steps (``g = p``: the start needs no derivatives) jointly with a linear actuator torque
``c0 + c1 (t - t0)`` on the actuated joints, so that the predicted end state of the actuated
joints is the target (the patent's model-predictive-control section). Unknowns: the velocity
free parameters of every sub-step and ``c0, c1``; equations: every sub-step's end conditions
(Eq. 41) and the target. The Jacobian is exact (the kernel's sensitivity series, chained
through the sub-steps); Newton with LU (Eq. 42), the Jacobian re-evaluated only when the
iteration slows.
"""

import dataclasses

import numpy as np

from .results import Feedforward

__all__ = ['solve_feedforward', 'FEEDFORWARD_MAXITER', 'FEEDFORWARD_TOL',
           'FEEDFORWARD_MAX_SUBSTEPS', 'FEEDFORWARD_DIVERGENCE']

FEEDFORWARD_MAXITER = 12       # Newton iterations of the joint feed-forward solve
FEEDFORWARD_TOL = 1e-10        # converged when the scaled update is below this
FEEDFORWARD_MAX_SUBSTEPS = 20  # sub-steps of the feed-forward horizon (config.step each)
FEEDFORWARD_DIVERGENCE = 1e3   # an update this many times the previous one is divergence


def feedforward_engine(pred):
    """Return the engine of ``pred``'s multi-integral variant (its own when ``g = p``)."""
    cfg = pred.config
    if cfg.integrals == cfg.p:
        return pred.engine
    if getattr(pred, '_ff_engine', None) is None:
        from .engine import Engine
        pred._ff_engine = Engine(pred.model, dataclasses.replace(cfg, integrals=cfg.p))
    return pred._ff_engine


def solve_feedforward(pred, q0, v0, q_target, v_target, dt, t0, pieces):
    """Feed-forward of :meth:`Predictor.feedforward` (validated arguments)."""
    cfg = pred.config
    n_sub = 1 if cfg.step is None else max(1, min(FEEDFORWARD_MAX_SUBSTEPS,
                                                   int(np.ceil(dt / cfg.step - 1e-9))))
    engine = feedforward_engine(pred)
    pred.kernel._sync()
    res = engine._impl.feedforward(
        pred.kernel._impl, q0, v0, q_target, v_target, float(t0), float(dt), int(n_sub),
        pieces.breaks, pieces.B, pieces.A, pieces.stiffness, pieces.damping, pieces.kp,
        pieces.kd, pieces.extra, FEEDFORWARD_MAXITER, FEEDFORWARD_TOL, FEEDFORWARD_DIVERGENCE)
    return Feedforward(coefficients=res['c'], t0=t0, dt=dt, success=bool(res['ok']),
                       message=res['message'], mismatch_q=res['mismatch_q'],
                       mismatch_v=res['mismatch_v'], iterations=int(res['iterations']))
