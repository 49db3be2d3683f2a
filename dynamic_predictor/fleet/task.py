# SPDX-License-Identifier: Apache-2.0
"""The task of one bag, run on a Dask worker: replay it, write its outputs, return a small row.

:func:`replay_bag` runs :func:`dynamic_predictor.replay.replay` on one bag with the fleet's
configuration and writes, under ``DIR/bags/<name>/``:

* ``summary.json`` -- the replay's summary (as ``dynamic-predictor replay`` writes it, with
  ``statistics_state``) plus a ``fleet`` block: the configuration digest, the bag's size and
  mtime, the outputs written, the status and the attempts. It is written last, atomically
  (a temporary file renamed): a bag whose summary exists is done. A bag that could not be
  replayed gets a summary with its status and reason only;
* ``predictions/`` (with ``predictions``) -- the bag of predicted topics;
* ``plots/`` (with ``plots``) -- the replay's figures;
* ``attempts.json`` while the task runs: one entry per attempt (run id, worker, pid). A
  worker that dies (killed, out of memory) leaves its entry behind, so the attempt Dask
  retries on another worker knows it is a retry and says so; the file is removed when the
  summary is written.

The row returned to the client is a few kB (:func:`row_from_summary`): status, robot,
duration, samples, failures, the error per lead and the calibration, compacted to the
maximum over coordinates -- never the predictions, nor the statistics state (the fleet
aggregate reads that from the summaries).

Statuses: ``ok`` (replayed completely), ``damaged`` (part of the bag lost to damage; the rest
replayed), ``unusable`` (no usable joint-state sample; ``reason`` says why), ``unreadable``
(no bag: :class:`~dynamic_predictor.replay.BagError`), ``unreplayable`` (a bag this
configuration cannot replay: no robot for it, topics missing, ...), ``failed`` (an unexpected
error, or the worker died running it more often than the scheduler allows). Only ``failed``
bags are tried again by a rerun; the others have the same outcome for the same bag and
configuration.
"""

import json
import math
import os
from pathlib import Path
import resource
import shutil
import socket
import time
import traceback

__all__ = ['FLEET_FORMAT', 'STATUSES', 'DONE_STATUSES', 'STATISTICS_STATUSES',
           'config_digest', 'failed_summary', 'lost_bag', 'read_attempts', 'replay_bag',
           'row_from_summary', 'worker_versions', 'write_json']

FLEET_FORMAT = 'dynamic_predictor.fleet.bag/1'
STATUSES = ('ok', 'damaged', 'unusable', 'unreadable', 'unreplayable', 'failed')
#: statuses a rerun keeps (the same bag and configuration give the same outcome)
DONE_STATUSES = ('ok', 'damaged', 'unusable', 'unreadable', 'unreplayable')
#: statuses whose summary has statistics that enter the fleet aggregate
STATISTICS_STATUSES = ('ok', 'damaged', 'unusable')
ATTEMPTS = 'attempts.json'
SUMMARY = 'summary.json'


#: configuration keys that do not change a replay's results (left out of the digest):
#: ``overlap`` only moves one-step batches to a thread, with the same results
NOT_IN_DIGEST = ('overlap',)


def config_digest(config_dict):
    """Return the digest (16 hex digits) of a replay configuration dict (its JSON, sorted).

    Keys of :data:`NOT_IN_DIGEST` are left out.
    """
    import hashlib

    body = {k: v for k, v in config_dict.items() if k not in NOT_IN_DIGEST}
    text = json.dumps(body, sort_keys=True, separators=(',', ':'))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def write_json(path, body):
    """Write ``body`` as JSON to ``path`` atomically (a temporary file renamed)."""
    path = Path(path)
    tmp = path.with_name(path.name + f'.tmp{os.getpid()}')
    with open(tmp, 'w') as fh:
        json.dump(body, fh, indent=1, allow_nan=False)
        fh.write('\n')
    os.replace(tmp, path)
    return path


def read_attempts(bag_dir):
    """Return the attempt entries left in ``bag_dir`` (unfinished attempts), [] if none."""
    try:
        with open(Path(bag_dir) / ATTEMPTS) as fh:
            entries = json.load(fh)
        return entries if isinstance(entries, list) else []
    except (OSError, ValueError):
        return []


def _worker_address():
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):  # (not on a Dask worker: called directly)
        return None


def _start_attempt(bag_dir, run_id):
    """Record this attempt; return ``(this run's attempts before it, earlier runs' ones)``."""
    bag_dir.mkdir(parents=True, exist_ok=True)
    entries = read_attempts(bag_dir)
    before = [e for e in entries if e.get('run') == run_id]
    earlier = [e for e in entries if e.get('run') != run_id]
    entries.append({'run': run_id, 'worker': _worker_address(), 'host': socket.gethostname(),
                    'pid': os.getpid(), 'started_unix': time.time()})
    write_json(bag_dir / ATTEMPTS, entries)
    return before, earlier


def _clean(bag_dir):
    """Remove what an earlier attempt or run left (all but the attempts file)."""
    for p in bag_dir.iterdir():
        if p.name == ATTEMPTS:
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def _rss_max_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # (kB on Linux)


def _fleet_block(task, status, reason, outputs, lost, earlier, wall, finished=True, cpu=None):
    """Return the ``fleet`` block of a summary.

    ``lost``: this run's attempts whose worker died; ``finished``: this process ran the last
    attempt (False: the client writes the block of a bag every attempt of which was lost);
    ``wall``, ``cpu``: the task's wall and CPU time (s; CPU: of the worker process, the
    replay's own thread included).
    """
    here = {'worker': _worker_address(), 'host': socket.gethostname(), 'pid': os.getpid(),
            'rss_max_mb': _rss_max_mb()} if finished else {
                'worker': None, 'host': None, 'pid': None, 'rss_max_mb': None}
    return {'format': FLEET_FORMAT, 'name': task['name'], 'run': task['run'],
            'config_digest': task['config_digest'], 'bag': dict(task['bag']),
            'outputs': outputs, 'status': status, 'reason': reason,
            'attempts': len(lost) + (1 if finished else 0),
            'lost_attempts': [{k: e.get(k) for k in ('worker', 'host', 'pid')} for e in lost],
            'interrupted_earlier_runs': len(earlier), **here, 'task_wall_time': wall,
            'task_cpu_time': cpu}


def failed_summary(task, status, reason, lost=(), earlier=(), wall=0.0, finished=True,
                   cpu=None):
    """Return the summary of a bag without replay result (not replayable, failed)."""
    from dynamic_predictor.replay.outputs import versions

    return {'format': 'dynamic_predictor.replay.summary/1', 'versions': versions(),
            'created_unix': time.time(), 'bag': task['bag']['path'], 'usable': False,
            'complete': False, 'reason': reason,
            'fleet': _fleet_block(task, status, reason, {'summary': SUMMARY}, list(lost),
                                  list(earlier), wall, finished, cpu)}


def replay_bag(task):
    """Replay one bag (a task of :func:`~dynamic_predictor.fleet.run_fleet`); return its row.

    ``task``: ``name``, ``bag`` (:meth:`~.discover.BagSpec.identity`), ``out`` (the fleet's
    directory), ``config`` (:meth:`ReplayConfig.to_dict`), ``config_digest``, ``run`` (the
    run id), ``outputs`` (``predictions``, ``plots``: booleans). Never raises for a bad bag:
    the row's status says what happened.
    """
    from dynamic_predictor.replay import (BagError, make_predictor, prepare, replay,
                                          ReplayConfig, ReplayInputError)
    from dynamic_predictor.replay.outputs import PredictionBagSink, make_plots, write_summary

    start, cpu0 = time.perf_counter(), time.process_time()
    bag_dir = Path(task['out']) / 'bags' / task['name']
    before, earlier = _start_attempt(bag_dir, task['run'])
    _clean(bag_dir)
    path = task['bag']['path']
    want = task.get('outputs') or {}

    def done(summary):
        write_json(bag_dir / SUMMARY, summary)
        try:
            (bag_dir / ATTEMPTS).unlink()
        except FileNotFoundError:
            pass
        return row_from_summary(summary)

    def not_replayed(status, err):
        reason = str(err) if status != 'failed' else (
            f'{type(err).__name__}: {err} | '
            + ' / '.join(traceback.format_exception(err)[-3:]).replace('\n', ' ').strip())
        return done(failed_summary(task, status, reason, before, earlier,
                                   time.perf_counter() - start, cpu=time.process_time() - cpu0))

    try:
        cfg = ReplayConfig(**task['config'])
        try:
            _, model, choice = prepare(path, cfg)
            predictor = make_predictor(model, cfg.method)
        except BagError as err:
            return not_replayed('unreadable', err)
        except (ReplayInputError, ValueError, OSError) as err:
            return not_replayed('unreplayable', err)
        outputs = {'summary': SUMMARY}
        sink = PredictionBagSink(bag_dir / 'predictions', model) if want.get('predictions') \
            else None
        try:
            result = replay(path, cfg, predictor=predictor, sink=sink, robot_choice=choice)
        except BagError as err:
            return not_replayed('unreadable', err)
        except ReplayInputError as err:
            return not_replayed('unreplayable', err)
        finally:
            if sink is not None:
                sink.close()
        if sink is not None:
            outputs['predictions_bag'] = 'predictions'
            outputs['predicted_messages'] = sink.counts
        if want.get('plots'):
            paths = make_plots(result, bag_dir / 'plots')
            outputs['plots'] = [str(p.relative_to(bag_dir)) for p in paths]
        if not result.usable:
            status, reason = 'unusable', result.reason
        elif not result.complete:
            status, reason = 'damaged', result.error
        else:
            status, reason = 'ok', ''
        tmp = bag_dir / (SUMMARY + f'.tmp{os.getpid()}')
        write_summary(tmp, result, {'outputs': outputs, 'fleet': _fleet_block(
            task, status, reason, outputs, before, earlier, time.perf_counter() - start,
            cpu=time.process_time() - cpu0)})
        with open(tmp) as fh:
            summary = json.load(fh)
        os.replace(tmp, bag_dir / SUMMARY)
        try:
            (bag_dir / ATTEMPTS).unlink()
        except FileNotFoundError:
            pass
        return row_from_summary(summary)
    except Exception as err:  # a bug or an unforeseen input: this bag fails, the run goes on
        return not_replayed('failed', err)


def lost_bag(task, reason):
    """Record a bag whose every attempt was lost (its workers died; called by the client).

    Writes its ``failed`` summary (the attempts read from ``attempts.json``) and returns the
    row.
    """
    bag_dir = Path(task['out']) / 'bags' / task['name']
    bag_dir.mkdir(parents=True, exist_ok=True)
    entries = read_attempts(bag_dir)
    lost = [e for e in entries if e.get('run') == task['run']]
    earlier = [e for e in entries if e.get('run') != task['run']]
    summary = failed_summary(task, 'failed', reason, lost, earlier, finished=False)
    write_json(bag_dir / SUMMARY, summary)
    try:
        (bag_dir / ATTEMPTS).unlink()
    except FileNotFoundError:
        pass
    return row_from_summary(summary)


def worker_versions():
    """Return the software versions on this worker (run on every worker before the run)."""
    from dynamic_predictor.replay.outputs import versions

    return versions()


# ------------------------------------------------------------------ rows
def _max(values):
    vals = [v for v in (values or []) if v is not None and not (isinstance(v, float)
                                                                and math.isnan(v))]
    return max(vals) if vals else None


def _compact(entry):
    """Error and calibration of one lead (one step or lead bin), maxima over coordinates."""
    out = {'count': entry.get('count', entry.get('position', {}).get('count', 0)),
           'mean_lead': entry.get('mean_lead')}
    for what in ('position', 'velocity'):
        s = entry.get(what) or {}
        out[what] = {'rmse': _max(s.get('rmse')), 'median': _max(s.get('median_abs')),
                     'p95': _max(s.get('p95_abs')), 'max': _max(s.get('max_abs'))}
    cal = entry.get('calibration') or {}
    out['calibration'] = {what: {k: (cal.get(what) or {}).get(k) for k in (
        'count', 'below_floor', 'no_estimate', 'ratio_median', 'ratio_p95', 'ratio_max',
        'fraction_underestimated')} for what in ('position', 'velocity')}
    return out


def row_from_summary(summary):
    """Return the fleet's row of a bag from its ``summary.json`` (a dict): small, JSON-ready.

    Errors per lead (``one_step`` and each lead bin of ``horizon``) are the maxima over the
    coordinates of the per-coordinate statistics (RMS, median, p95, max of |error|).
    """
    fl = summary.get('fleet') or {}
    counts = summary.get('counts') or {}
    span = summary.get('time_span') or [None, None]
    duration = (span[1] - span[0]) if None not in span else None
    row = {
        'name': fl.get('name'), 'path': (fl.get('bag') or {}).get('path', summary.get('bag')),
        'status': fl.get('status'), 'reason': fl.get('reason', summary.get('reason', '')),
        'robot': summary.get('robot'),
        'robot_note': (summary.get('robot_source') or {}).get('note'),
        'coordinates': len(summary.get('coordinates') or []),
        'duration': duration, 'samples': counts.get('samples', 0),
        'joint_states': counts.get('joint_states', 0),
        'predictions_one_step': counts.get('predictions_one_step', 0),
        'predictions_horizon': counts.get('predictions_horizon', 0),
        'failed_one_step': counts.get('failed_one_step', 0),
        'failed_horizon': counts.get('failed_horizon', 0),
        'failures': counts.get('failed_one_step', 0) + counts.get('failed_horizon', 0),
        'warnings': len(summary.get('warnings') or []),
        'wall_time': summary.get('wall_time'),
        'samples_per_second': summary.get('samples_per_second'),
        'attempts': fl.get('attempts', 1), 'lost_attempts': fl.get('lost_attempts', []),
        'interrupted_earlier_runs': fl.get('interrupted_earlier_runs', 0),
        'worker': fl.get('worker'), 'pid': fl.get('pid'), 'rss_max_mb': fl.get('rss_max_mb'),
        'task_wall_time': fl.get('task_wall_time'), 'task_cpu_time': fl.get('task_cpu_time'),
        'run': fl.get('run'),
        'resumed': False,
    }
    if 'one_step' in summary:
        row['one_step'] = _compact(summary['one_step'])
        row['horizon'] = [dict(_compact(h), checkpoint=h['checkpoint'],
                               lead_range=h['lead_range']) for h in summary['horizon']]
    return row
