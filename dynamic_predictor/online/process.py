# SPDX-License-Identifier: Apache-2.0
"""Solves of the online predictor in a process of their own."""

import collections

from dynamic_predictor.online.predictor import OnlinePredictor

PROCESS_POLL = 0.1     # s between checks that the worker process is alive
PROCESS_NICE = 10      # niceness of the worker processes
PROCESS_CACHE = 8      # online predictors (one per configuration) kept by a worker process


class ModelProcess:
    """Solves of :class:`OnlinePredictor` in a process of its own.

    :meth:`OnlinePredictor.feedforward` or :meth:`OnlinePredictor.predict_request`.

    These are Python-heavy solves (milliseconds to seconds); in a thread beside a
    latency-critical one (the node's receiver) they hold the GIL for most of that time and
    every hand-over of the GIL delays the other thread. In a process of their own they share
    nothing but the CPUs. The process (``multiprocessing`` spawn context: no fork of a process
    running DDS threads) is started at the first :meth:`solve`, with a copy of the model, at
    niceness ``PROCESS_NICE`` (below the predictions and the controller); each request
    carries the configurations, so parameter changes apply. One request at a time (the
    caller's thread waits, GIL released, for the answer). ``failure``: the counter a failure
    of the process itself is reported in.
    """

    def __init__(self, model, failure='feedforward_failures'):
        self.model = model
        self.failure = failure
        self._proc = self._conn = None

    def solve(self, kind, predictor_config, config, job):
        """Return what ``OnlinePredictor.<kind>(job)`` returns (``kind`` in :data:`SOLVES`).

        A failure of the process itself (it ended, or cannot be started) is returned as a
        ``(failure, reason)`` pair; the next call starts a new process.
        """
        try:
            if self._proc is None or not self._proc.is_alive():
                self._start()
            self._conn.send((kind, predictor_config, config, job))
            while not self._conn.poll(PROCESS_POLL):      # GIL released while it waits
                if not self._proc.is_alive():
                    raise EOFError(f'ended with exit code {self._proc.exitcode}')
            return self._conn.recv()
        except (EOFError, OSError) as exc:
            self.close()
            return self.failure, f'{kind} process: {exc!r}'

    def _start(self):
        import multiprocessing
        ctx = multiprocessing.get_context('spawn')
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_model_server, args=(child, self.model, self.failure),
                                 name='dynamic_predictor_worker', daemon=True)
        self._proc.start()
        child.close()

    def close(self, timeout=5.0):
        """End the process (if started)."""
        proc, conn, self._proc, self._conn = self._proc, self._conn, None, None
        if proc is None:
            return
        try:
            conn.send(None)
        except (OSError, ValueError):
            pass
        proc.join(timeout)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout)
        conn.close()


SOLVES = ('feedforward', 'predict_request')


def _model_server(conn, model, failure):
    """Serve :class:`ModelProcess` requests in its process: requests in, outcomes out."""
    import os
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # the parent ends it (close, or exit)
    try:
        os.nice(PROCESS_NICE)
    except OSError:
        pass
    online = collections.OrderedDict()
    while True:
        try:
            item = conn.recv()
        except (EOFError, OSError):
            return
        if item is None:
            return
        kind, predictor_config, config, job = item
        key = repr((predictor_config, config))
        op = online.pop(key, None)
        if op is None:
            op = OnlinePredictor(model, predictor_config, config)
        online[key] = op
        while len(online) > PROCESS_CACHE:
            online.popitem(last=False)
        try:
            if kind not in SOLVES:
                raise ValueError(f'unknown request {kind!r}')
            out = getattr(op, kind)(job)
        except Exception as exc:        # reported to the caller, the process keeps serving
            out = (failure, f'{kind}: {exc!r}')
        conn.send(out)
