# SPDX-License-Identifier: Apache-2.0
"""``dynamic-predictor fleet`` end to end, as a subprocess: its own LocalCluster (2 worker
processes), the report files and figures, exit codes, a rerun that resumes, ``--scheduler``
of a running cluster and ``--compare``."""

import json
from pathlib import Path
import shutil
import subprocess
import sys

from distributed import LocalCluster
import pytest

from conftest import child_env, ROOT
import fleet_cases
from fleet_cases import ALL

EXE = Path(sys.executable).parent / 'dynamic-predictor'
OPTIONS = ['--config', ROOT / 'config' / 'replay.yaml', '--horizon', '0.02',
           '--horizon-every', '25']


def run(*args, timeout=300):
    cmd = [str(EXE)] if EXE.exists() else [sys.executable, '-m', 'dynamic_predictor.cli']
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=child_env())


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    return fleet_cases.shared_fleet_dir(tmp_path_factory)


@pytest.fixture(scope='module')
def first(bags, tmp_path_factory):
    out = tmp_path_factory.mktemp('fleet_cli') / 'out'
    r = run('fleet', bags, '--out', out, '--workers', '2', '--plot', *OPTIONS)
    return out, r


def test_fleet_help():
    r = run('fleet', '--help')
    assert r.returncode == 0
    for opt in ('--out', '--workers', '--scheduler', '--memory-limit', '--force', '--plot',
                '--bag-plots', '--predictions', '--compare', '--config', '--robot',
                '--horizon', '--quiet'):
        assert opt in r.stdout, opt
    assert 'fleet' in run('--help').stdout


def test_fleet_end_to_end(first):
    out, r = first
    # some bags could not be replayed: the report is written, the exit code says so
    assert r.returncode == 3, r.stderr
    assert '3 of 6 bags not replayed completely' in r.stderr
    body = json.loads((out / 'fleet.json').read_text())
    assert [b['name'] for b in body['bags']] == ALL
    assert body['cluster']['kind'] == 'local' and body['cluster']['workers'] == 2
    assert body['cluster']['threads'] == 2
    assert body['config']['horizon'] == 0.02 and body['config']['horizon_every'] == 25
    assert sorted(body['groups']) == ['solo12', 'ur5']
    md = (out / 'fleet.md').read_text()
    assert r.stdout == md  # the report printed is fleet.md
    assert '6 bags (damaged 1, ok 3, unreadable 1, unreplayable 1): 6 replayed' in md
    assert sorted(p.name for p in (out / 'plots').glob('*.png')) == [
        'calibration_ratio.png', 'calibration_solo12.png', 'calibration_ur5.png',
        'error_vs_lead.png', 'worst_bags.png']
    for name in ALL:
        assert (out / 'bags' / name / 'summary.json').is_file()


def test_fleet_rerun_resumes_and_bag_outputs(first, bags, tmp_path):
    out = tmp_path / 'out'
    shutil.copytree(first[0], out)
    r = run('fleet', bags, '--out', out, '--quiet', *OPTIONS)
    assert r.returncode == 3 and r.stdout == ''
    body = json.loads((out / 'fleet.json').read_text())
    assert body['totals']['resumed'] == 6 and body['totals']['replayed'] == 0
    assert body['cluster']['kind'].startswith('none')
    # asking for per-bag outputs the earlier run did not write: those bags are replayed
    r = run('fleet', bags / 'arm', '--out', out, '--quiet', '--workers', '1',
            '--predictions', '--bag-plots', *OPTIONS)
    assert r.returncode == 0, r.stderr
    body = json.loads((out / 'fleet.json').read_text())
    assert [b['name'] for b in body['bags']] == ['ur5_a', 'ur5_b']  # named under 'arm'
    assert body['totals']['replayed'] == 2 and body['cluster']['workers'] == 1
    pred = out / 'bags' / 'ur5_a' / 'predictions'
    assert (pred / 'metadata.yaml').is_file()
    assert (out / 'bags' / 'ur5_a' / 'plots' / 'error_vs_horizon.png').is_file()


def test_fleet_on_a_running_scheduler_and_compare(first, bags, tmp_path):
    old, _ = first
    out = tmp_path / 'other'
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        r = run('fleet', bags, '--out', out, '--scheduler', cluster.scheduler_address,
                '--compare', old, *OPTIONS, '--horizon-every', '50')
    assert r.returncode == 3, r.stderr
    body = json.loads((out / 'fleet.json').read_text())
    assert body['cluster']['kind'] == 'scheduler'
    assert body['cluster']['address'] == cluster.scheduler_address
    cmp = json.loads((out / 'compare.json').read_text())
    assert cmp['config_changes'] == {'horizon_every': {'old': 25, 'new': 50}}
    assert cmp['bags']['compared'] == 6
    md = (out / 'compare.md').read_text()
    assert '## ur5' in md and 'horizon_every: 25 -> 50' in md
    assert md in r.stdout
    # a comparison of two reports alone (no bags)
    r = run('fleet', '--out', out, '--compare', old, '--quiet')
    assert r.returncode == 0, r.stderr
    assert json.loads((out / 'compare.json').read_text()) == cmp


def test_fleet_errors(tmp_path):
    r = run('fleet', tmp_path, '--out', tmp_path / 'out', '--workers', '1')
    assert r.returncode == 1 and 'no bag found' in r.stderr
    r = run('fleet', tmp_path, '--out', tmp_path / 'out', '--workers', '2', '--scheduler',
            'tcp://127.0.0.1:1')
    assert r.returncode == 1 and 'are for the LocalCluster' in r.stderr
    r = run('fleet', '--out', tmp_path / 'out')
    assert r.returncode == 1 and 'name the bags' in r.stderr
    r = run('fleet', tmp_path, '--out', tmp_path / 'out', '--compare', tmp_path / 'none')
    assert r.returncode == 1 and '--compare' in r.stderr
    r = run('fleet', tmp_path, '--out', tmp_path / 'out', '--horizon', '-1')
    assert r.returncode == 1 and 'bad configuration' in r.stderr
