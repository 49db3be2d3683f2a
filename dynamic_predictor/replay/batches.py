# SPDX-License-Identifier: Apache-2.0
"""Predictions in progress: a sample's pending predictions and the one-step batch jobs.

One steps of up to :data:`STEP_BATCH` samples go to ``Predictor.predict_steps`` in one call
(:class:`StepBatchJob`), with ``overlap`` in a worker thread while the next samples are read;
a horizon submitted to that thread is a :class:`Deferred`.
"""

__all__ = ['Deferred', 'Pending', 'STEP_BATCH', 'StepBatchJob']

#: one-step predictions per predict_steps call (rows wait at most this many samples). With
#: ``overlap`` a batch is computed while the next one is read: a longer batch spreads the two
#: hand-overs of the GIL per batch (up to the 5 ms switch interval each) over more rows;
#: solo12 bag, every sample: 4.8x real time with 128, 6.0x with 256, 5.8x with 512 (2 s bag:
#: 1024 leaves two batches, 4.2x).
STEP_BATCH = 256


class Pending:
    """A sample's predictions in progress (the one step may wait for its batch)."""

    __slots__ = ('head', 'nxt', 'dt', 'full_horizon', 'targets', 'same', 'horizon', 'inputs',
                 'one', 'hz', 'step')

    def __init__(self, head, nxt, dt, full_horizon, targets, same, one, hz):
        self.head, self.nxt, self.dt = head, nxt, dt
        self.full_horizon, self.targets, self.same = full_horizon, targets, same
        self.one, self.hz = one, hz
        self.horizon = None
        self.inputs = None
        self.step = True  # a one step to predict (False: a horizon alone)


class Deferred:
    """A horizon prediction submitted to the worker thread (resolved in sample order)."""

    __slots__ = ('future', 't0')

    def __init__(self, future, t0):
        self.future, self.t0 = future, t0


class StepBatchJob:
    """One ``predict_steps`` call: run on ``worker`` (a one-thread executor) or at once.

    The predictor is called from one thread at a time: the replay waits for the job
    (:meth:`wait`) before any other prediction, so the calls happen in the same order with or
    without the worker thread, and the results are the same.
    """

    def __init__(self, rows, predict_steps, args, kwargs, worker):
        self.rows = rows
        if predict_steps is None:  # (rows without a one step: nothing to compute)
            self._future, self._value = None, None
            self.empty = True
            return
        self.empty = False
        if worker is None:
            self._future = None
            self._value = self._run(predict_steps, args, kwargs)
        else:
            self._future = worker.submit(self._run, predict_steps, args, kwargs)

    @staticmethod
    def _run(predict_steps, args, kwargs):
        try:
            return predict_steps(*args, **kwargs)
        except Exception:  # e.g. one bad row: every row on its own (failures counted there)
            return None

    def wait(self):
        """Wait until the batch is computed."""
        if self._future is not None:
            self._value = self._future.result()
            self._future = None

    def result(self):
        """Return the StepBatch (None: ``predict_steps`` raised), once computed."""
        self.wait()
        return self._value


