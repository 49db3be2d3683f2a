# SPDX-License-Identifier: Apache-2.0
"""Fleet replay on a real Dask LocalCluster (2 worker processes, one thread each) over a
directory of bags recorded by the project's MuJoCo scripts (test/fleet_cases.py): statuses
and reasons, the report against the per-bag replay() results exactly, a killed worker,
resumption."""

import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time

import cloudpickle
from distributed import Client
from distributed.diagnostics.plugin import WorkerPlugin
import pytest

from conftest import child_env, PYTHON, ROOT
from dynamic_predictor.fleet import find_bags, load, make_plots, run_fleet, write_report
from dynamic_predictor.fleet.core import local_cluster
from dynamic_predictor.fleet.report import compare, leads
from dynamic_predictor.replay import load_config, replay, ReplayStatistics
from dynamic_predictor.replay.result import json_ready as _json_ready
import fleet_cases
from fleet_cases import ALL, NOT_A_BAG, REPLAYED, UNKNOWN_ROBOT

# a 20 ms horizon at every 25th sample: ~10 horizons per 0.25 s bag, every lead bin filled
CFG = load_config(ROOT / 'config' / 'replay.yaml', horizon=0.02, horizon_every=25)
# statistics that are measured wall times (differ from run to run); all others are compared
TIMED_PARTS = ('time_one', 'time_h')


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    return fleet_cases.shared_fleet_dir(tmp_path_factory)


@pytest.fixture(scope='module')
def client():
    cluster = local_cluster(2)
    client = Client(cluster)
    yield client
    client.close()
    cluster.close()


@pytest.fixture(scope='module')
def first(bags, client, tmp_path_factory):
    out = tmp_path_factory.mktemp('fleet_run') / 'out'
    return run_fleet([bags], CFG, out, cluster=client)


def _state(st):
    """A statistics state without its measured wall times."""
    state = st.to_state()
    for part in TIMED_PARTS:
        state.pop(part)
    return state


def _row(result, name):
    return next(r for r in result.rows if r['name'] == name)


def test_every_bag_has_a_row_with_status_and_reason(first, bags):
    assert [r['name'] for r in first.rows] == ALL
    status = {r['name']: r['status'] for r in first.rows}
    assert status == {'arm__ur5_a': 'ok', 'arm__ur5_b': 'ok', 'legged__solo12_a': 'ok',
                      'damaged__ur5_a_damaged': 'damaged', UNKNOWN_ROBOT: 'unreplayable',
                      NOT_A_BAG: 'unreadable'}
    assert 'not an MCAP file' in _row(first, NOT_A_BAG)['reason']
    unknown = _row(first, UNKNOWN_ROBOT)['reason']
    assert 'shoulder_hinge' in unknown and 'ur5' in unknown  # the bag's joints, the robots
    damaged = _row(first, 'damaged__ur5_a_damaged')
    assert 'skipped' in damaged['reason'] and damaged['samples'] == 250  # one of 251 lost
    # every task ran on a worker of the cluster, once
    assert {r['worker'] for r in first.rows} <= set(first.worker_versions)
    assert all(r['attempts'] == 1 and not r['lost_attempts'] for r in first.rows)
    # memory: a replay streams its bag (~160 MB resident per worker here); a worker holding
    # bags or predictions would grow past this
    assert all(0 < r['rss_max_mb'] < 1024 for r in first.rows)
    assert first.cluster['workers'] == 2 and first.cluster['threads'] == 2
    assert not first.retried and len(first.replayed) == len(ALL)
    # the per-bag outputs are written by the workers under DIR/bags/<name>/
    for r in first.rows:
        bag_dir = Path(first.out) / 'bags' / r['name']
        assert sorted(p.name for p in bag_dir.iterdir()) == ['summary.json']
        assert json.loads((bag_dir / 'summary.json').read_text())['fleet']['pid'] == r['pid']


def test_report_equals_the_per_bag_replays_exactly(first, bags):
    by_path = {b.name: b.path for b in find_bags([bags])[0]}
    merged = {}
    for name in sorted(REPLAYED):  # the fleet merges in the order of the bags' names
        res = replay(by_path[name], CFG)
        d = res.to_dict(state=False)
        row = _row(first, name)
        assert row['robot'] == res.robot
        assert row['samples'] == res.counts['samples']
        assert row['failures'] == res.counts['failed_one_step'] + res.counts['failed_horizon']
        assert row['duration'] == res.time_span[1] - res.time_span[0]
        # the worker's summary is the replay's (apart from wall times)
        summary = json.loads((Path(first.out) / 'bags' / name / 'summary.json').read_text())
        for key in ('robot', 'counts', 'one_step', 'horizon', 'work', 'coordinates',
                    'warnings', 'complete', 'usable'):
            assert summary[key] == d[key], (name, key)
        assert row['horizon'][-1]['position']['rmse'] == max(d['horizon'][-1]['position']
                                                             ['rmse'])
        assert row['one_step']['calibration'] == {
            w: {k: d['one_step']['calibration'][w][k] for k in row['one_step']['calibration'][w]}
            for w in ('position', 'velocity')}
        st = merged.setdefault(res.robot, ReplayStatistics(
            res.coordinates, res.statistics.checkpoints, CFG.horizon,
            res.statistics.calibration_floor))
        st.merge(res.statistics)
    assert sorted(first.groups) == ['solo12', 'ur5']
    assert first.groups['ur5']['bag_names'] == ['arm__ur5_a', 'arm__ur5_b',
                                                'damaged__ur5_a_damaged']
    for robot, st in merged.items():
        g = first.groups[robot]
        assert _state(g['statistics']) == _state(st)  # bit for bit
        summary = _json_ready(st.summary(CFG.min_bin_samples))
        assert _json_ready(g['one_step']) == summary['one_step']
        assert _json_ready(g['horizon']) == summary['horizon']
        assert g['samples'] == st.counts['samples']
    # the groups hold real comparisons: every lead bin, every bag's one steps
    ur5 = first.groups['ur5']
    assert ur5['counts']['predictions_one_step'] == 250 + 250 + 249  # (the lost sample)
    assert all(h['count'] > 20 for h in ur5['horizon'])
    assert ur5['one_step']['calibration']['position']['count'] == 749


def test_fleet_json_md_and_figures(first, tmp_path):
    out = tmp_path / 'report'
    out.mkdir()
    jpath, mpath, body = write_report(first, out)
    assert load(out) == json.loads(jpath.read_text()) == body
    assert body['totals']['statuses'] == {'ok': 3, 'damaged': 1, 'unreplayable': 1,
                                          'unreadable': 1}
    assert body['totals']['samples'] == sum(r['samples'] for r in first.rows)
    # the group's state merges: rebuilt from fleet.json it equals the fleet's statistics
    st = ReplayStatistics.from_state(body['groups']['ur5']['statistics_state'])
    assert _state(st) == _state(first.groups['ur5']['statistics'])
    md = mpath.read_text()
    for text in ('## solo12', '## ur5', 'Bags with problems', 'not an MCAP file',
                 'unreplayable', 'Worst bags of ur5', 'No worker died'):
        assert text in md, text
    ur5_rows = [line for line in md.splitlines() if line.startswith('| one step |')]
    assert len(ur5_rows) == 2
    paths = make_plots(first, out / 'plots')
    names = sorted(p.name for p in paths)
    assert names == ['calibration_ratio.png', 'calibration_solo12.png', 'calibration_ur5.png',
                     'error_vs_lead.png', 'worst_bags.png']
    for p in paths:
        assert p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and p.stat().st_size > 10_000


def test_rerun_skips_what_is_done_and_redoes_what_changed(first, bags, client, tmp_path):
    out = tmp_path / 'out'
    shutil.copytree(first.out, out)
    again = run_fleet([bags], CFG, out, cluster=client)
    assert all(r['resumed'] for r in again.rows)
    assert again.cluster['kind'].startswith('none')  # no task ran
    for robot, g in first.groups.items():
        assert _state(again.groups[robot]['statistics']) == _state(g['statistics'])
    # a changed bag (its mtime) is replayed again, and only it
    victim = Path(next(r['path'] for r in first.rows if r['name'] == 'arm__ur5_b'))
    mcap = next(victim.glob('*.mcap'))
    st = mcap.stat()
    try:
        os.utime(mcap, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
        touched = run_fleet([bags], CFG, out, cluster=client)
    finally:
        os.utime(mcap, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert [r['name'] for r in touched.rows if not r['resumed']] == ['arm__ur5_b']
    for robot, g in first.groups.items():
        assert _state(touched.groups[robot]['statistics']) == _state(g['statistics'])
    # another configuration: every bag again; --force: every bag again
    other = run_fleet([bags], CFG.replace(horizon_every=50), out, cluster=client)
    assert not any(r['resumed'] for r in other.rows)
    assert (other.groups['ur5']['counts']['predictions_horizon']
            < first.groups['ur5']['counts']['predictions_horizon'])
    forced = run_fleet([bags], CFG.replace(horizon_every=50), out, cluster=client, force=True)
    assert not any(r['resumed'] for r in forced.rows)
    # a summary another run left half-written is not taken for done
    summary = out / 'bags' / 'arm__ur5_a' / 'summary.json'
    summary.write_text(summary.read_text()[:100])
    partial = run_fleet([bags], CFG.replace(horizon_every=50), out, cluster=client)
    assert [r['name'] for r in partial.rows if not r['resumed']] == ['arm__ur5_a']


class KillOnce(WorkerPlugin):
    """Kill (SIGKILL) the worker process running the task of bag ``victim``, once: as soon
    as the task has recorded its attempt (the replay has started)."""

    name = 'kill-once'

    def __init__(self, victim, bag_dir, flag):
        self.victim, self.bag_dir, self.flag = victim, str(bag_dir), str(flag)

    def transition(self, key, start, finish, **kwargs):
        if finish != 'executing' or not str(key).startswith(f'replay-{self.victim}-'):
            return
        try:
            fd = os.open(self.flag, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return  # killed once already: the retry runs
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        threading.Thread(target=self._kill, daemon=True).start()

    def _kill(self):
        marker = Path(self.bag_dir) / 'attempts.json'
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                entries = json.loads(marker.read_text())
            except (OSError, ValueError):
                entries = []
            if any(e.get('pid') == os.getpid() for e in entries):
                os.kill(os.getpid(), signal.SIGKILL)
            time.sleep(0.001)


def test_a_killed_worker_task_is_retried_and_reported(first, bags, client, tmp_path):
    victim = 'arm__ur5_b'
    out = tmp_path / 'out'
    flag = tmp_path / 'killed'
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    client.register_plugin(KillOnce(victim, out / 'bags' / victim, flag))
    try:
        res = run_fleet([bags], CFG, out, cluster=client)
    finally:
        client.unregister_worker_plugin(KillOnce.name)
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    killed_pid = int(flag.read_text())
    row = _row(res, victim)
    assert row['status'] == 'ok' and row['attempts'] == 2
    assert [a['pid'] for a in row['lost_attempts']] == [killed_pid]
    assert row['pid'] != killed_pid
    assert [r['name'] for r in res.retried] == [victim]
    assert all(r['attempts'] == 1 for r in res.rows if r['name'] != victim)
    # the run completed: every bag as in the undisturbed run, the same aggregate bit for bit
    assert [(r['name'], r['status']) for r in res.rows] == [(r['name'], r['status'])
                                                            for r in first.rows]
    for robot, g in first.groups.items():
        assert _state(res.groups[robot]['statistics']) == _state(g['statistics'])
    assert not (out / 'bags' / victim / 'attempts.json').exists()
    _, mpath, body = write_report(res)
    assert body['totals']['retried'] == 1
    assert f'{victim} (2 attempts)' in mpath.read_text()
    assert 'retried by Dask after their worker died' in mpath.read_text()


class KillAlways(KillOnce):
    """Kill the worker running the victim's task at every attempt (a bag that crashes)."""

    name = 'kill-always'

    def transition(self, key, start, finish, **kwargs):
        if finish == 'executing' and str(key).startswith(f'replay-{self.victim}-'):
            threading.Thread(target=self._kill, daemon=True).start()


def test_a_bag_whose_workers_always_die_fails_and_the_run_goes_on(first, bags, client,
                                                                   tmp_path):
    victim = 'legged__solo12_a'
    out = tmp_path / 'out'
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    # the scheduler gives up on the first lost worker (default 3: four deaths)
    with local_cluster(2, allowed_failures=0) as cluster, Client(cluster) as strict:
        strict.register_plugin(KillAlways(victim, out / 'bags' / victim, tmp_path / 'unused'))
        try:
            res = run_fleet([bags], CFG, out, cluster=strict)
        finally:
            cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert res.cluster['allowed_failures'] == 0
    row = _row(res, victim)
    assert row['status'] == 'failed' and 'KilledWorker' in row['reason']
    assert 'allowed-failures = 0' in row['reason']
    assert row['attempts'] == 1 and len(row['lost_attempts']) == 1
    assert not (out / 'bags' / victim / 'attempts.json').exists()
    # the others as in the undisturbed run; the robot of the failed bag has no group now
    assert [(r['name'], r['status']) for r in res.rows if r['name'] != victim] == [
        (r['name'], r['status']) for r in first.rows if r['name'] != victim]
    assert sorted(res.groups) == ['ur5']
    assert _state(res.groups['ur5']['statistics']) == _state(first.groups['ur5']['statistics'])
    # a rerun replays the failed bag (and only it)
    again = run_fleet([bags], CFG, out, cluster=client)
    assert [r['name'] for r in again.rows if not r['resumed']] == [victim]
    assert _row(again, victim)['status'] == 'ok'
    for robot, g in first.groups.items():
        assert _state(again.groups[robot]['statistics']) == _state(g['statistics'])


def test_compare_per_robot_and_lead(first, bags, client, tmp_path):
    other = run_fleet([bags], CFG.replace(method={'name': 'hop', 'p': 2, 'q': 3,
                                                  'integrals': 0, 'step': 0.001}),
                      tmp_path / 'other', cluster=client)
    new, old = other.to_dict(), first.to_dict()
    cmp = compare(new, old)
    assert cmp['config_changes'] == {'method.integrals': {'old': 2, 'new': 0}}
    assert sorted(cmp['groups']) == ['solo12', 'ur5']
    for robot, g in cmp['groups'].items():
        ln = {label: e for label, _, e in leads(new['groups'][robot])}
        lo = {label: e for label, _, e in leads(old['groups'][robot])}
        assert [r['lead'] for r in g['leads']] == list(lo)
        for r in g['leads']:
            a, b = ln[r['lead']]['position']['rmse'], lo[r['lead']]['position']['rmse']
            assert r['position_rmse'] == {'old': b, 'new': a}
            assert r['ratio'] == a / b
            assert r['verdict'] == ('better' if a / b < 0.95 else 'worse' if a / b > 1.05
                                    else 'same')
    assert cmp['bags']['compared'] == len(ALL)
    assert sum(cmp['bags']['tally'].values()) == len(ALL)
    assert cmp['bags']['tally']['n/a'] == 2  # the bags without comparisons
    for b in cmp['bags']['all']:
        if b['verdict'] != 'n/a':  # at the longest lead bin (both runs have the same bins)
            assert b['at'] == '20 ms'
            a = _row(other, b['name'])['horizon'][-1]['position']['rmse']
            o = _row(first, b['name'])['horizon'][-1]['position']['rmse']
            assert (b['new'], b['old'], b['ratio']) == (a, o, a / o)


def test_discovery(tmp_path):
    root = tmp_path / 'data'
    (root / 'robot_a' / 'day1' / 'run1').mkdir(parents=True)
    (root / 'robot_a' / 'day1' / 'run1' / 'metadata.yaml').write_text('x')
    (root / 'robot_a' / 'day1' / 'run1' / 'run1_0.mcap').write_bytes(b'x')  # (inside a bag)
    (root / 'robot_a' / 'day1' / 'loose.mcap').write_bytes(b'x')
    (root / 'robot_b').mkdir()
    (root / 'robot_b' / 'x.mcap').write_bytes(b'xy')
    (root / 'robot_b' / 'notes.txt').write_text('not a bag')
    out = root / 'robot_b' / 'out'  # an output directory inside the searched tree
    (out / 'bags' / 'x' / 'predictions').mkdir(parents=True)
    (out / 'bags' / 'x' / 'predictions' / 'p.mcap').write_bytes(b'x')
    bags, missing = find_bags([root, tmp_path / 'nothing', str(root / '*' / '*.none')],
                              exclude=[out])
    assert [b.name for b in bags] == ['robot_a__day1__loose', 'robot_a__day1__run1',
                                      'robot_b__x']
    assert len(missing) == 2 and 'no such file' in missing[0] and 'no path' in missing[1]
    assert bags[2].size == 2
    # a glob; a bag named directly; the same bag twice is one bag
    bags, _ = find_bags([str(root / '**' / 'x.mcap'), root / 'robot_b' / 'x.mcap'])
    assert [b.name for b in bags] == ['x']
    # two bags of the same name under different arguments: both kept, names made unique
    (tmp_path / 'other').mkdir()
    (tmp_path / 'other' / 'x.mcap').write_bytes(b'z')
    bags, _ = find_bags([root / 'robot_b', tmp_path / 'other'], exclude=[out])
    assert len(bags) == 2 and all(b.name.startswith('x-') for b in bags)
    assert len({b.name for b in bags}) == 2


def test_fleet_imports_no_ros():
    script = textwrap.dedent('''
        import importlib, importlib.abc, pkgutil, sys
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split('.')[0] in ('rclpy', 'rcl_interfaces',
                                          'dynamic_predictor_interfaces'):
                    raise ImportError('blocked ROS module: ' + name)
        sys.meta_path.insert(0, Block())
        import dynamic_predictor.fleet as fleet
        for info in pkgutil.walk_packages(fleet.__path__, 'dynamic_predictor.fleet.'):
            importlib.import_module(info.name)
        assert not [m for m in sys.modules if m.split('.')[0] == 'rclpy']
        print('ok')
    ''')
    out = subprocess.run([PYTHON, '-c', script], cwd=ROOT, env=child_env(),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == 'ok', out.stderr[-2000:]


def test_progress_bar_line():
    import io

    from dynamic_predictor.fleet import FleetProgress

    stream = io.StringIO()
    bar = FleetProgress(stream=stream, enabled=True, min_interval=0.0)
    bar.start(4, 1)
    bar.update({'samples': 2001, 'status': 'ok'})
    bar.update({'samples': 0, 'status': 'unreadable'})
    line = bar.line()
    assert '3/4 bags' in line and 'bags/s' in line and 'samples/s' in line
    assert '1 problems' in line and '1 resumed' in line and 's left' in line
    bar.update({'samples': 10, 'status': 'ok'})
    assert stream.getvalue().endswith('\n') and '4/4 bags' in stream.getvalue()
    quiet = io.StringIO()  # not a TTY: nothing drawn unless enabled
    bar = FleetProgress(stream=quiet)
    bar.start(1, 0)
    bar.update({'samples': 1, 'status': 'ok'})
    assert quiet.getvalue() == ''
