#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Fleet replay throughput: bags/s and samples/s on a Dask LocalCluster of 1 and 2 workers.

A fleet of ``--bags`` bags of the bundled size (default 20: the four bundled bags of
``bags/``, 1 kHz joint states, 1.1-2 s each, five times each -- hard links in a temporary
directory, each its own bag) is replayed by :func:`dynamic_predictor.fleet.run_fleet` with the
default configuration (``config/replay.yaml``: robot from the bag, HOP, a one step at every
sample, a 50 ms horizon at every 250th) on a new LocalCluster of 1 and of 2 worker processes
(one thread each), ``--repeat`` times each (best and median reported; the machine is shared).

Measured: the cluster's start-up (``LocalCluster`` + ``Client`` until the workers are
connected), the task time (first submission to last result; the workers have imported the
replay before, as every fleet run does), bags/s and samples/s over the task time, the
replayed bag time per task second, the peak resident memory of a worker process, and the
ratio of the 2-worker to the 1-worker throughput (target >= 1.7 on this 2-core machine).
For reference, the same bags replayed one after another in this process without Dask
(``replay()`` in a loop, the replay's default ``overlap: true``). The fleet runs its tasks
with ``overlap: false`` (no replay worker thread: the processes use the cores); the rows with
``overlap: true`` (``--overlap``) keep the thread, which computes one-step batches while the
next samples are read (the same results either way) and on a 1-worker cluster uses part of
the second core.

``--quick``: 8 bags, one run each. Load averages of the machine before and after are
recorded (other jobs share the 2 cores).

Usage: python benchmarks/bench_fleet.py [--quick] [--bags N] [--repeat R]
       [--out benchmarks/results]
"""

import argparse
import datetime
import os
import pathlib
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dynamic_predictor.fleet import run_fleet  # noqa: E402
from dynamic_predictor.fleet.core import close_cluster, open_cluster  # noqa: E402
from dynamic_predictor.replay import load_config, replay  # noqa: E402

BUNDLED = ['ur5_stiff_pd', 'solo12_float_pd', 'solo12_stand_pd', 'solo12_trot_pd']
TARGET_RATIO = 1.7


def git_commit():
    try:
        return subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=ROOT,
                              capture_output=True, text=True, check=True).stdout.strip()
    except Exception:
        return 'unknown'


def make_fleet(root, n):
    """``n`` bags in ``root``: the bundled bags in turn, each a directory of its own."""
    for i in range(n):
        src = ROOT / 'bags' / BUNDLED[i % len(BUNDLED)]
        dst = root / f'{src.name}_{i:02d}'
        dst.mkdir(parents=True)
        for f in src.iterdir():
            try:
                os.link(f, dst / f.name)
            except OSError:  # (another file system: a copy)
                shutil.copy2(f, dst / f.name)
    return root


def run_cluster(fleet, cfg, workers, out, overlap):
    """One fleet run on a new LocalCluster: its measurements."""
    load = os.getloadavg()[0]
    client, owned, info = open_cluster(None, workers)
    try:
        res = run_fleet([fleet], cfg, out, cluster=client, force=True, overlap=overlap)
    finally:
        close_cluster(owned)
    assert not res.problems, [(r['name'], r['status'], r['reason']) for r in res.problems]
    samples = sum(r['samples'] for r in res.rows)
    bag_s = sum(r['duration'] for r in res.rows)
    return {'startup': info['startup_seconds'], 'task_time': res.task_time,
            'bags': len(res.rows), 'samples': samples, 'bag_seconds': bag_s,
            'bags_per_s': res.bags_per_second, 'samples_per_s': res.samples_per_second,
            'rss_mb': max(r['rss_max_mb'] for r in res.rows),
            'cores': sum(r['task_cpu_time'] for r in res.rows) / res.task_time,
            'workers': res.cluster['workers'], 'load': (load, os.getloadavg()[0])}


def run_sequential(fleet, cfg):
    bags = sorted(p for p in fleet.iterdir() if p.is_dir())
    load = os.getloadavg()[0]
    start = time.perf_counter()
    cpu = time.process_time()
    samples = 0
    for b in bags:
        samples += replay(b, cfg).counts['samples']
    wall = time.perf_counter() - start
    return {'startup': 0.0, 'task_time': wall, 'bags': len(bags), 'samples': samples,
            'bags_per_s': len(bags) / wall, 'samples_per_s': samples / wall,
            'cores': (time.process_time() - cpu) / wall, 'load': (load, os.getloadavg()[0])}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='8 bags, one run each')
    parser.add_argument('--bags', type=int, default=None)
    parser.add_argument('--repeat', type=int, default=None)
    parser.add_argument('--out', type=pathlib.Path, default=ROOT / 'benchmarks' / 'results')
    args = parser.parse_args()
    n = args.bags or (8 if args.quick else 20)
    repeat = args.repeat or (1 if args.quick else 3)
    cfg = load_config(ROOT / 'config' / 'replay.yaml')
    load_before = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory(prefix='bench_fleet_') as tmp:
        tmp = pathlib.Path(tmp)
        fleet = make_fleet(tmp / 'fleet', n)
        seq = [run_sequential(fleet, cfg) for _ in range(repeat)]
        rows.append(('sequential replay() loop, no Dask', 'overlap: true (replay\'s default)',
                     seq))
        print('sequential', [f'{s["bags_per_s"]:.3f}' for s in seq], flush=True)
        for overlap in (False, True):
            for workers in (1, 2):
                runs = []
                for r in range(repeat):
                    runs.append(run_cluster(fleet, cfg, workers,
                                            tmp / f'out_{workers}_{overlap}_{r}', overlap))
                    print(f'workers {workers} overlap {overlap}: '
                          f'{runs[-1]["bags_per_s"]:.3f} bags/s, start-up '
                          f'{runs[-1]["startup"]:.2f} s', flush=True)
                rows.append((f'LocalCluster, {workers} worker{"s" if workers > 1 else ""}',
                             f'overlap: {str(overlap).lower()}', runs))
    load_after = os.getloadavg()
    write_md(args, n, repeat, rows, load_before, load_after)


def _best(runs, key):
    return max(r[key] for r in runs)


def _median(runs, key):
    return statistics.median(r[key] for r in runs)


def write_md(args, n, repeat, rows, load_before, load_after):
    today = datetime.date.today().isoformat()
    lines = [
        '# Fleet replay throughput',
        '',
        f'Generated by `python benchmarks/bench_fleet.py{" --quick" if args.quick else ""}` on '
        f'{today} (commit {git_commit()}), {platform.machine()}, Python '
        f'{platform.python_version()}, {os.cpu_count()} CPUs; a shared machine: load average '
        f'{load_before[0]:.2f} (1 min) before, {load_after[0]:.2f} after -- other jobs ran, '
        'wall times are noisy.',
        '',
        f'{n} bags of the bundled size (the four bundled bags in turn: ur5_stiff_pd, '
        'solo12_float_pd, solo12_stand_pd 2 s each, solo12_trot_pd 1.1 s; 1 kHz joint states), '
        'replayed by `dynamic_predictor.fleet.run_fleet` with `config/replay.yaml` (robot from '
        'the bag, HOP, a one step at every sample, a 50 ms horizon at every 250th) on a new '
        'LocalCluster (processes, one thread each); one task per bag. *start-up*: '
        'LocalCluster and Client until the workers are connected; *task time*: first '
        'submission to last result; rates over the task time; *x real time*: replayed bag time '
        'per task second; *cores used*: CPU time of the tasks (of the loop: of this process) '
        'per second of task time -- what the workers got of the 2 cores; *peak RSS*: the '
        'largest resident memory of a worker process; *load*: the 1-minute load average '
        'of the machine before and after the run. '
        f'Best (and median) of {repeat} run(s). *overlap*: the replay\'s own worker thread '
        '(one-step batches computed while the next samples are read; same results); the '
        'fleet\'s default is `overlap: false`.',
        '',
        '| how | config | bags | samples | start-up [s] | task time [s] | bags/s | samples/s '
        '| x real time | cores used | peak RSS [MB] | load before / after |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    best = {}
    for how, conf, runs in rows:
        b = max(runs, key=lambda r: r['bags_per_s'])
        best[(how, conf)] = b
        xrt = (f'{b["bag_seconds"] / b["task_time"]:.2f}' if 'bag_seconds' in b else '-')
        rss = f'{b["rss_mb"]:.0f}' if 'rss_mb' in b else '-'
        lines.append(
            f'| {how} | {conf} | {b["bags"]} | {b["samples"]} | {b["startup"]:.2f} | '
            f'{b["task_time"]:.2f} (median {_median(runs, "task_time"):.2f}) | '
            f'{b["bags_per_s"]:.3f} (median {_median(runs, "bags_per_s"):.3f}) | '
            f'{b["samples_per_s"]:.0f} | {xrt} | {b["cores"]:.2f} | {rss} | '
            f'{b["load"][0]:.1f} / {b["load"][1]:.1f} |')
    lines.append('')
    for conf in ('overlap: false', 'overlap: true'):
        one = best.get(('LocalCluster, 1 worker', conf))
        two = best.get(('LocalCluster, 2 workers', conf))
        if one and two:
            ratio = two['bags_per_s'] / one['bags_per_s']
            verdict = 'met' if ratio >= TARGET_RATIO else '**missed**'
            per_core = ((two['bags_per_s'] / two['cores'])
                        / (one['bags_per_s'] / one['cores']))
            lines.append(f'Ratio 2 workers / 1 worker ({conf}, best runs): bags/s '
                         f'{ratio:.2f}, samples/s '
                         f'{two["samples_per_s"] / one["samples_per_s"]:.2f}; target >= '
                         f'{TARGET_RATIO}: {verdict}. The workers got {one["cores"]:.2f} '
                         f'and {two["cores"]:.2f} cores; per core used (bags/s / cores '
                         f'used) the ratio is {per_core:.2f}.')
    startups = [r['startup'] for how, _, runs in rows if how.startswith('Local')
                for r in runs]
    lines += ['', f'Cluster start-up: {min(startups):.2f} s best, '
              f'{statistics.median(startups):.2f} s median of {len(startups)} clusters '
              '(1 and 2 workers).', '']
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / 'fleet.md'
    path.write_text('\n'.join(lines))
    print(path.read_text())


if __name__ == '__main__':
    main()
