# SPDX-License-Identifier: Apache-2.0
"""Fixed steps whose Newton solve fails are retried in 2, 4, ..., 2**MAX_SPLITS sub-steps."""
import numpy as np

from dynamic_predictor.core import HOPSolver, JetFirstOrderModel, ResidualModel
from dynamic_predictor.core.hop import FIXED_STEP_MAX_SPLITS


class SmallStepsAt(ResidualModel):
    """y' = -y, but a step longer than ``h_ok`` that contains ``t_c`` gets a NaN residual.

    A stand-in for a residual whose Taylor series converges only over a short interval
    around an event (a foot touching down): Newton cannot solve the long step.
    """

    kind = 'first'
    n = 1

    def __init__(self, t_c, h_ok):
        self.t_c, self.h_ok = t_c, h_ok
        self.inner = JetFirstOrderModel(lambda t, y: [-y[0]], 1)

    def evaluate(self, t0, h, args, jac):
        out, gens = self.inner.evaluate(t0, h, args, jac)
        if h > self.h_ok and t0 <= self.t_c < t0 + h:
            out = out * np.nan
        return out, gens


def run(model, **kw):
    s = HOPSolver(model, 0.0, [1.0], 1.0, p=2, q=3, integrals=2, step=0.1, rtol=1e-12,
                  atol=1e-14, **kw)
    while s.status == 'running':
        s.step()
    return s


def test_failed_step_is_split_until_it_converges():
    s = run(SmallStepsAt(t_c=0.45, h_ok=0.03))   # h/2 = 0.05 fails, h/4 = 0.025 converges
    assert s.status == 'finished' and s.t == 1.0
    assert s.nsteps == 10 and s.nsplit == 1
    hs = [seg.h for seg in s.segments]
    assert len(hs) == 13 and sum(h == 0.025 for h in hs) == 4
    assert s.nfailed >= 2     # the whole step and the two half steps
    # the same accuracy as an unsplit run: R_{2,3} on y' = -y, error ~1e-9 at h = 0.1
    ref = run(SmallStepsAt(t_c=-1.0, h_ok=0.0))
    assert ref.nsplit == 0
    assert abs(s.y[0] - np.exp(-1.0)) < 2 * abs(ref.y[0] - np.exp(-1.0)) + 1e-15


def test_step_failing_at_every_split_level_is_reported_and_undone():
    h_ok = 0.1 / 2 ** (FIXED_STEP_MAX_SPLITS + 1)   # finer than the finest split
    s = run(SmallStepsAt(t_c=0.45, h_ok=h_ok))
    assert s.status == 'failed'
    assert s.message.startswith('Newton solve failed at t=0.4 (h=0.1, also in '
                                f'{2 ** FIXED_STEP_MAX_SPLITS} sub-steps)')
    # nothing of the failed step is kept: the state is the end of the last accepted step
    assert abs(s.t - 0.4) < 1e-15
    assert len(s.segments) == 4 and s.nsteps == 4
    assert np.all(np.isfinite(s.y))
