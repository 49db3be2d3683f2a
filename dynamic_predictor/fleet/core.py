# SPDX-License-Identifier: Apache-2.0
"""The fleet replay: every bag of a fleet replayed on a Dask cluster, one task per bag.

:func:`run_fleet` finds the bags (:func:`~.discover.find_bags`), skips those an earlier run
of the same output directory already replayed with the same configuration (and unchanged
size and mtime), submits one task per remaining bag (:func:`~.task.replay_bag`) to a Dask
``distributed`` cluster -- a :class:`~distributed.LocalCluster` of ``workers`` processes with
one thread each by default, or the scheduler at an address -- and merges the replays'
streaming statistics per robot into the fleet aggregate. It returns a :class:`FleetResult`;
:mod:`.report` writes ``fleet.json``, ``fleet.md``, the figures and comparisons.

Tasks
-----
One task per bag, longest bags first (the last tasks of a run are the short ones), at most
``IN_FLIGHT_PER_THREAD`` tasks per worker thread submitted at a time (the scheduler and the
client hold a window of the fleet, not all of it). Each task runs the replay without its own
worker thread (``overlap`` off unless asked for): one thread per worker process. A bag is
never split: its replay streams it with memory independent of its length, so a long bag
costs time, not memory, and the fleet's parallelism is over bags. A task returns a row of a
few kB; its outputs (summary, optional prediction bag and figures) are written by the worker
under ``DIR/bags/<name>/``, so ``DIR`` must be a file system the workers and the client
share.

Failures
--------
A bag that cannot be read or replayed is a row with its status and reason, never an
exception of the run. A worker that dies while it runs a task (killed, out of memory: the
nanny restarts it) is Dask's to handle: the scheduler gives the task to another worker, up to
its ``allowed-failures`` (``distributed.scheduler.allowed-failures``, 3 by default) times; the
task finds the attempt the dead worker left (``attempts.json``) and its row says how many
attempts it took (``attempts``, ``lost_attempts``). A bag whose workers died more often than
that is a ``failed`` row (Dask's ``KilledWorker``), and the run goes on.

Memory per worker: the replay keeps a window of samples around its horizon and streaming
statistics; a row is small; the nanny restarts a worker that exceeds ``memory_limit``.

The aggregate
-------------
After the tasks, the statistics of every bag that has them (``statistics_state`` of its
``summary.json``, those of the bags skipped because they were done included) are merged per
robot, ONE BAG AT A TIME, in the order of the bags' names: the aggregate does not depend on
the order in which tasks finished nor on the number of workers, and equals the merge of the
bags' :class:`~dynamic_predictor.replay.ReplayResult` statistics in that order exactly. Bags
of one robot name with different coordinates (e.g. two URDFs of that name) are separate
groups.
"""

from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import sys
import time
import uuid

from .discover import find_bags
from .task import (config_digest, DONE_STATUSES, lost_bag, replay_bag, row_from_summary,
                   STATISTICS_STATUSES, SUMMARY, worker_versions)

__all__ = ['FleetError', 'FleetProgress', 'FleetResult', 'aggregate', 'local_cluster',
           'open_cluster', 'run_fleet', 'CONNECT_TIMEOUT', 'DEFAULT_MEMORY_LIMIT',
           'IN_FLIGHT_PER_THREAD', 'WORKER_TIMEOUT']

#: memory limit of each LocalCluster worker (the nanny restarts a worker above it); a replay
#: streams its bag: ~150-250 MB resident per worker process on the bundled bags
DEFAULT_MEMORY_LIMIT = '4GiB'
#: tasks submitted per worker thread at a time. One: the next is submitted when a task's
#: row arrives (an idle gap of a round trip, milliseconds, against seconds per bag). The
#: scheduler hands tasks without dependencies to workers at once, so a second one would wait
#: on a worker, and a worker that dies counts against every task it holds
#: (allowed-failures): with one, only against the task it was running.
IN_FLIGHT_PER_THREAD = 1
#: s, time an existing scheduler gets to have a worker connected
WORKER_TIMEOUT = 60.0
#: s, time to connect to the scheduler at an address (Dask retries until then)
CONNECT_TIMEOUT = 15.0


class FleetError(RuntimeError):
    """The fleet run cannot start (no bag found, no cluster, workers without the package)."""


@dataclass
class FleetResult:
    """What a fleet run found and measured (``to_dict()``: the body of ``fleet.json``).

    ``rows``: one dict per bag (:func:`~.task.row_from_summary`), sorted by name, with
    ``resumed`` True for bags an earlier run had done. ``groups``: the aggregate per robot
    (:func:`aggregate`), each with its merged ``statistics``
    (:class:`~dynamic_predictor.replay.ReplayStatistics`). ``missing``: inputs that named no
    bag. ``cluster``: where it ran. ``wall_time``: the whole run; ``task_time``: from the
    first submission to the last result.
    """

    out: str
    config: dict
    config_digest: str
    run_id: str
    rows: list
    groups: dict
    missing: list = field(default_factory=list)
    cluster: dict = field(default_factory=dict)
    worker_versions: dict = field(default_factory=dict)
    versions: dict = field(default_factory=dict)
    wall_time: float = 0.0
    task_time: float = 0.0
    warnings: list = field(default_factory=list)

    @property
    def replayed(self):
        """Rows of the bags this run replayed (not resumed)."""
        return [r for r in self.rows if not r['resumed']]

    @property
    def problems(self):
        """Rows of bags that were not replayed completely."""
        return [r for r in self.rows if r['status'] != 'ok']

    @property
    def retried(self):
        """Rows of bags that took more than one attempt in this run (a worker died)."""
        return [r for r in self.replayed if r['lost_attempts']]

    @property
    def bags_per_second(self):
        """Bags replayed by this run per second of task time."""
        return len(self.replayed) / self.task_time if self.task_time > 0 else 0.0

    @property
    def samples_per_second(self):
        """Joint-state samples replayed by this run per second of task time."""
        n = sum(r['samples'] or 0 for r in self.replayed)
        return n / self.task_time if self.task_time > 0 else 0.0

    def status_counts(self):
        """Bags per status."""
        out = {}
        for r in self.rows:
            out[r['status']] = out.get(r['status'], 0) + 1
        return out

    def to_dict(self, state=True):
        """Return a JSON-ready dict; ``state``: the groups' ``statistics_state`` included."""
        from dynamic_predictor.replay.result import json_ready as _json_ready

        groups = {}
        for key, g in self.groups.items():
            body = {k: v for k, v in g.items() if k != 'statistics'}
            if state:
                body['statistics_state'] = g['statistics'].to_state()
            groups[key] = body
        replayed = self.replayed
        return _json_ready({
            'format': 'dynamic_predictor.fleet/1', 'out': self.out, 'run': self.run_id,
            'created_unix': time.time(), 'config': self.config,
            'config_digest': self.config_digest, 'versions': self.versions,
            'worker_versions': self.worker_versions, 'cluster': self.cluster,
            'totals': {
                'bags': len(self.rows), 'statuses': self.status_counts(),
                'replayed': len(replayed), 'resumed': len(self.rows) - len(replayed),
                'retried': len(self.retried),
                'samples': sum(r['samples'] or 0 for r in self.rows),
                'samples_replayed': sum(r['samples'] or 0 for r in replayed),
                'bag_seconds': sum(r['duration'] or 0.0 for r in self.rows),
                'wall_time': self.wall_time, 'task_time': self.task_time,
                'bags_per_second': self.bags_per_second,
                'samples_per_second': self.samples_per_second,
                'rss_max_mb': max((r['rss_max_mb'] or 0.0 for r in replayed), default=None),
                'task_cpu_time': sum(r['task_cpu_time'] or 0.0 for r in replayed),
            },
            'missing_inputs': self.missing, 'warnings': self.warnings,
            'groups': groups, 'bags': self.rows,
            'note': ('errors at recorded sample times (the replay\'s: position error = '
                     'pin.difference(recorded, predicted), velocity error = predicted - '
                     'recorded); per-bag rows and the per-lead numbers of the groups are '
                     'maxima over the coordinates of the per-coordinate statistics; groups '
                     'merge the bags\' streaming statistics exactly, in the order of the '
                     'bags\' names; calibration: actual / estimated max-norm error'),
        })


class FleetProgress:
    """A progress bar over the bags on stderr (only when stderr is a TTY, unless ``enabled``).

    Shows the bags done of all, the bags replayed per second, the samples replayed per second
    (both over the bags this run replayed), the problems so far and an estimate of the time
    left.
    """

    def __init__(self, stream=None, enabled=None, width=30, min_interval=0.2):
        self.stream = stream or sys.stderr
        if enabled is None:
            enabled = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.enabled = enabled
        self.width = width
        self.min_interval = min_interval
        self.total = self.done = self.resumed = self.samples = self.problems = 0
        self._start = time.perf_counter()
        self._last = -math.inf

    def start(self, total, resumed):
        """Begin: the run has ``total`` bags, ``resumed`` of them done already."""
        self.total, self.resumed = total, resumed
        self.done = resumed
        self._start = time.perf_counter()
        self._draw(force=True)

    def update(self, row):
        """Count a bag whose row arrived."""
        self.done += 1
        self.samples += row.get('samples') or 0
        if row.get('status') != 'ok':
            self.problems += 1
        self._draw(force=self.done == self.total)

    def line(self):
        """Return the progress line's text."""
        elapsed = max(time.perf_counter() - self._start, 1e-9)
        new = self.done - self.resumed
        rate = new / elapsed
        n = int(round(self.width * self.done / self.total)) if self.total else self.width
        left = (self.total - self.done) / rate if rate > 0 else math.nan
        eta = f', {left:.0f} s left' if math.isfinite(left) and self.done < self.total else ''
        resumed = f', {self.resumed} resumed' if self.resumed else ''
        return (f'[{"#" * n}{"." * (self.width - n)}] {self.done}/{self.total} bags '
                f'{rate:.2f} bags/s {self.samples / elapsed:.0f} samples/s, '
                f'{self.problems} problems{resumed}{eta}')

    def _draw(self, force=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < self.min_interval:
            return
        self._last = now
        self.stream.write('\r' + self.line())
        if self.done >= self.total:
            self.stream.write('\n')
        self.stream.flush()


def _resumable(task, bag_dir, outputs):
    """Return the summary of a bag done by an earlier run with this configuration, or None."""
    try:
        with open(bag_dir / SUMMARY) as fh:
            summary = json.load(fh)
    except (OSError, ValueError):
        return None
    fl = summary.get('fleet') or {}
    bag = fl.get('bag') or {}
    have = fl.get('outputs') or {}
    if (fl.get('config_digest') != task['config_digest'] or fl.get('status') not in DONE_STATUSES
            or bag.get('size') != task['bag']['size']
            or bag.get('mtime_ns') != task['bag']['mtime_ns']):
        return None
    if outputs.get('predictions') and 'predictions_bag' not in have:
        return None
    if outputs.get('plots') and 'plots' not in have:
        return None
    if fl['status'] in STATISTICS_STATUSES and 'statistics_state' not in summary:
        return None
    return summary


def local_cluster(workers, memory_limit=DEFAULT_MEMORY_LIMIT, **scheduler_kwargs):
    """Return the fleet's :class:`~distributed.LocalCluster`.

    ``workers`` processes, one thread and ``memory_limit`` each, no dashboard (the
    scheduler's HTTP server on a free port). ``scheduler_kwargs`` go to the scheduler (e.g.
    ``allowed_failures``).
    """
    from distributed import LocalCluster

    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                        memory_limit=memory_limit, dashboard_address=None,
                        scheduler_kwargs={'dashboard_address': ':0', **scheduler_kwargs})


def open_cluster(cluster=None, workers=None, memory_limit=DEFAULT_MEMORY_LIMIT):
    """Return ``(client, owned, info)`` for ``cluster``.

    ``None``: a new :class:`~distributed.LocalCluster` of ``workers`` processes (default: the
    number of CPUs) with one thread each and ``memory_limit`` each; a string: the address of
    a running scheduler (its workers need this package installed, and the bags' and the
    output directory's paths); a :class:`~distributed.Client` or a cluster object: used as
    is. ``owned``: what :func:`close_cluster` closes (what this function created).
    """
    from distributed import Client

    t0 = time.perf_counter()
    owned = []
    if cluster is None:
        n = int(workers or os.cpu_count() or 1)
        if n < 1:
            raise FleetError('workers must be >= 1')
        lc = local_cluster(n, memory_limit)
        owned.append(lc)
        client = Client(lc)
        owned.insert(0, client)
        kind, expected = 'local', n
    elif isinstance(cluster, str):
        try:
            client = Client(cluster, timeout=CONNECT_TIMEOUT)
        except OSError as err:
            raise FleetError(f'no scheduler at {cluster} ({type(err).__name__}: {err})') \
                from None
        owned.append(client)
        kind, expected = 'scheduler', 1
    elif isinstance(cluster, Client):
        client, kind, expected = cluster, 'client', 1
    else:
        client = Client(cluster)
        owned.append(client)
        kind, expected = 'cluster', 1
    try:
        client.wait_for_workers(expected, timeout=WORKER_TIMEOUT)
    except TimeoutError:
        close_cluster(owned)
        raise FleetError(f'no worker connected to the scheduler {client.scheduler.address} '
                         f'within {WORKER_TIMEOUT:g} s') from None
    info = {'kind': kind, 'address': client.scheduler.address,
            'startup_seconds': time.perf_counter() - t0}
    return client, owned, info


def close_cluster(owned):
    """Close what :func:`open_cluster` created."""
    for obj in owned:
        try:
            obj.close()
        except Exception:  # (closing a cluster whose scheduler is gone: nothing to keep)
            pass


def _describe_workers(client, info):
    sched = client.scheduler_info()
    workers = sched.get('workers', {})
    info['workers'] = len(workers)
    info['threads'] = sum(w.get('nthreads', 0) for w in workers.values())
    limits = sorted({w.get('memory_limit') for w in workers.values()})
    info['memory_limit_per_worker'] = limits[0] if len(limits) == 1 else limits
    try:
        info['allowed_failures'] = client.run_on_scheduler(_allowed_failures)
    except Exception:  # (a scheduler that does not let clients run code on it)
        info['allowed_failures'] = None
    return info


def _allowed_failures(dask_scheduler=None):
    return dask_scheduler.allowed_failures


def _check_workers(client):
    """Return the workers' software versions; FleetError when they lack the package."""
    try:
        return client.run(worker_versions)
    except Exception as err:
        raise FleetError(f'the workers cannot run the replay ({type(err).__name__}: {err}); '
                         'install dynamic_predictor (and its requirements) on every worker') \
            from None


def aggregate(out, rows, min_bin_samples=1):
    """Merge the statistics of the bags of ``rows`` per robot, one bag at a time in name order.

    Reads each bag's ``statistics_state`` from ``out/bags/<name>/summary.json``. Returns
    ``{group: {'robot', 'coordinates', 'bags', 'bag_names', 'statuses', 'samples',
    'bag_seconds', 'counts', 'one_step', 'horizon', 'work', 'statistics'}}`` -- ``one_step``
    and ``horizon`` as the replay's summary of the merged statistics.
    """
    from dynamic_predictor.replay import ReplayStatistics

    groups = {}
    coords_of = {}
    for row in sorted(rows, key=lambda r: r['name']):
        if row['status'] not in STATISTICS_STATUSES:
            continue
        with open(Path(out) / 'bags' / row['name'] / SUMMARY) as fh:
            summary = json.load(fh)
        st = ReplayStatistics.from_state(summary['statistics_state'])
        robot = summary['robot']
        key = robot
        known = coords_of.setdefault(robot, [])
        if st.coordinates not in known:
            known.append(st.coordinates)
        i = known.index(st.coordinates)
        if i:
            key = f'{robot} #{i + 1} ({len(st.coordinates)} coordinates)'
        g = groups.get(key)
        if g is None:
            g = groups[key] = {
                'robot': robot, 'coordinates': list(st.coordinates), 'bags': 0,
                'bag_names': [], 'statuses': {}, 'samples': 0, 'bag_seconds': 0.0,
                'statistics': ReplayStatistics(st.coordinates, st.checkpoints, st.horizon,
                                               st.calibration_floor)}
        g['statistics'].merge(st)
        g['bags'] += 1
        g['bag_names'].append(row['name'])
        g['statuses'][row['status']] = g['statuses'].get(row['status'], 0) + 1
        g['samples'] += row['samples'] or 0
        g['bag_seconds'] += row['duration'] or 0.0
    for g in groups.values():
        st = g['statistics']
        summary = st.summary(min_bin_samples)
        g['counts'] = dict(st.counts)
        g['one_step'] = summary['one_step']
        g['horizon'] = summary['horizon']
        g['work'] = summary['work']
        g['solve_time'] = summary['solve_time']
    return dict(sorted(groups.items()))


def run_fleet(inputs, config=None, out='fleet_out', *, cluster=None, workers=None,
              memory_limit=DEFAULT_MEMORY_LIMIT, force=False, predictions=False,
              bag_plots=False, overlap=False, progress=None):
    """Replay every bag ``inputs`` name with ``config`` on a Dask cluster; return the result.

    Parameters
    ----------
    inputs : list of path or str
        Bags (MCAP files, rosbag2 directories), directories searched recursively, globs
        (:func:`~.discover.find_bags`).
    config : ReplayConfig, optional
        The replay configuration of every bag (default ``ReplayConfig()``); ``robot: auto``
        resolves each bag's robot as the replay does. Paths it names (robot files,
        ``controllers``) must be readable by the workers.
    out : path
        The output directory: ``out/bags/<name>/`` per bag. A bag whose summary there
        matches the configuration and the bag's size and mtime is not replayed again
        (``force``: every bag is).
    cluster : None, str, distributed.Client or cluster
        None: a LocalCluster of ``workers`` processes, one thread each (default: one per
        CPU), ``memory_limit`` each; str: a scheduler's address (see :func:`open_cluster`).
    predictions, bag_plots : bool
        Also write each bag's prediction bag / the replay's figures under its directory.
    overlap : bool
        The replay's worker thread in each task (``ReplayConfig.overlap``, which this sets;
        the results are the same either way, and it is not part of the configuration
        digest): off by default -- one thread per worker process, the cluster's processes
        use the cores.
    progress : FleetProgress, optional
        Receives ``start(total, resumed)`` when the cluster is up (or when every bag was
        done already) and ``update(row)`` for every bag replayed.

    Raises
    ------
    FleetError
        No bag found, no cluster, workers without the package.
    """
    from dynamic_predictor.replay import ReplayConfig
    from dynamic_predictor.replay.outputs import versions

    t_start = time.perf_counter()
    cfg = (config if config is not None else ReplayConfig()).replace(overlap=bool(overlap))
    cfg_dict = cfg.to_dict()
    digest = config_digest(cfg_dict)
    out = Path(out).resolve()
    bags, missing = find_bags(inputs, exclude=[out])
    if not bags:
        raise FleetError('no bag found in ' + ', '.join(map(str, inputs))
                         + (f' ({"; ".join(missing)})' if missing else ''))
    (out / 'bags').mkdir(parents=True, exist_ok=True)
    run_id = uuid.uuid4().hex
    outputs = {'predictions': bool(predictions), 'plots': bool(bag_plots)}
    rows, todo = {}, []
    for spec in bags:
        task = {'name': spec.name, 'bag': spec.identity(), 'out': str(out), 'config': cfg_dict,
                'config_digest': digest, 'run': run_id, 'outputs': outputs}
        summary = None if force else _resumable(task, out / 'bags' / spec.name, outputs)
        if summary is not None:
            row = row_from_summary(summary)
            row['resumed'] = True
            rows[spec.name] = row
        else:
            todo.append(task)
    cluster_info, wversions, warnings = {'kind': 'none (every bag resumed)'}, {}, []
    t_tasks = time.perf_counter()
    task_time = 0.0
    if todo:
        client, owned, cluster_info = open_cluster(cluster, workers, memory_limit)
        try:
            wversions = _check_workers(client)
            mine = versions()
            for addr, v in wversions.items():
                if v != mine:
                    warnings.append(f'worker {addr} runs other software versions than the '
                                    f'client: {v} vs {mine}')
            _describe_workers(client, cluster_info)
            if progress is not None:
                progress.start(len(bags), len(rows))
            t_tasks = time.perf_counter()
            for row in _run_tasks(client, todo, cluster_info, progress):
                rows[row['name']] = row
            task_time = time.perf_counter() - t_tasks
        finally:
            close_cluster(owned)
    elif progress is not None:
        progress.start(len(bags), len(rows))
    ordered = [rows[b.name] for b in bags]
    groups = aggregate(out, ordered, cfg.min_bin_samples)
    return FleetResult(out=str(out), config=cfg_dict, config_digest=digest, run_id=run_id,
                       rows=ordered, groups=groups, missing=missing, cluster=cluster_info,
                       worker_versions=wversions, versions=versions(),
                       wall_time=time.perf_counter() - t_start, task_time=task_time,
                       warnings=warnings)


def _run_tasks(client, todo, cluster_info, progress):
    """Submit the tasks in a window, yield their rows as they finish."""
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    queue = sorted(todo, key=lambda t: -t['bag']['size'])  # longest first
    window = max(1, IN_FLIGHT_PER_THREAD * max(1, cluster_info.get('threads') or 1))
    running = {}
    done = as_completed()
    run8 = todo[0]['run'][:8]

    def submit():
        task = queue.pop(0)
        fut = client.submit(replay_bag, task, key=f'replay-{task["name"]}-{run8}', pure=False)
        running[fut.key] = task
        done.add(fut)

    for _ in range(min(window, len(queue))):
        submit()
    for fut in done:
        task = running.pop(fut.key)
        try:
            row = fut.result()
        except KilledWorker as err:
            allowed = cluster_info.get('allowed_failures')
            row = lost_bag(task, f'the scheduler gave up on it after losing the workers it '
                                 f'was given to ({type(err).__name__}: more than '
                                 f'allowed-failures = {allowed})')
        except Exception as err:  # (no row: lost scheduler, cancelled, output not writable)
            row = lost_bag(task, f'the task ended without a row: {type(err).__name__}: {err}')
        fut.release()
        if progress is not None:
            progress.update(row)
        yield row
        if queue:
            submit()
