# SPDX-License-Identifier: Apache-2.0
"""Smoke tests of the engine and calibration benchmarks: their --quick runs as a user runs them.

Each runs ``python benchmarks/<script> --quick --out <tmp>`` (well under 60 s here) and checks
the report's structure and that its numbers are finite -- never a timing outcome: whether a
target is met depends on the machine's load, the benchmark reports it either way.
"""

import json
import math
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
QUICK_TIMEOUT = 180   # s: the quick runs take 10-40 s on the shared 2-core machine


def _run(script, out):
    proc = subprocess.run([sys.executable, str(ROOT / 'benchmarks' / script), '--quick',
                           '--out', str(out)], cwd=ROOT, capture_output=True, text=True,
                          timeout=QUICK_TIMEOUT)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc


def _finite(x):
    return isinstance(x, (int, float)) and math.isfinite(x)


@pytest.mark.slow
def test_bench_engine_quick(tmp_path):
    _run('bench_engine.py', tmp_path)
    md = (tmp_path / 'engine.md').read_text()
    for heading in ('## 1 kHz held torque', '## Restart at an input breakpoint',
                    '## A step against `pin.rnea`', "## The node's configuration",
                    '## Smooth torques:', '## Adaptive 0.5 s solo12', '## Summary of the targets'):
        assert heading in md, heading
    assert 'on commit ' in md
    res = json.loads((tmp_path / 'engine.json').read_text())
    for png in res['figures']:
        assert (tmp_path / png).stat().st_size > 1000
    hold = res['hold'][0]
    assert {'MuJoCo RK4', 'SciPy DOP853', 'HOP default (p2q3g2, 5 ms)'} <= set(hold['curves'])
    # every contender point that ran has a finite CPU time and a positive error
    for fam, pts in hold['curves'].items():
        for err, cpu, _ in pts:
            assert err > 0, fam
            assert _finite(cpu) or not math.isfinite(err), fam
    assert [row['target'] for row in hold['targets']] == [1e-6, 1e-8, 1e-10]
    assert _finite(hold['forward_check']) and hold['forward_check'] < 1e-9
    assert _finite(res['restart']['ratio_per_step'])
    assert res['restart']['constant']['restarts'] == 0
    assert res['restart']['held, changing every 1 ms']['restarts'] > 0
    assert all(_finite(r['ratio']) and r['ratio'] > 0 for r in res['per_step'])
    assert all(_finite(r['hop_error']) and _finite(r['hop_cpu']) for r in res['node'])
    assert all(_finite(r['hop_cpu']) or _finite(r['hop_best_error']) for r in res['smooth'])
    assert all(_finite(r['cpu']) and r['steps'] > 0 for r in res['adaptive'])
    assert res['verdicts']['all'] and all(('met' in v) or ('MISSED' in v)
                                         for v in res['verdicts']['all'])


@pytest.mark.slow
def test_bench_calibration_quick(tmp_path):
    _run('bench_calibration.py', tmp_path)
    md = (tmp_path / 'calibration.md').read_text()
    assert '# Calibration of the error estimate' in md and '## What the estimate costs' in md
    res = json.loads((tmp_path / 'calibration.json').read_text())
    rows = res['rows']
    assert {r['config'] for r in rows} == {'default 1 ms', 'default 5 ms', 'p3q4g3 1 ms',
                                           'p3q4g3 5 ms', 'adaptive 1e-6', 'adaptive 1e-9'}
    assert any(r['case'].endswith('_stand') for r in rows)     # a contact case is in it
    for r in rows:
        assert r['success'], r
        s = r['summary']
        assert _finite(s['max_actual']) and _finite(s['max_estimated']), r
        assert s['samples'] > 0 and 0 <= s['judged'] <= s['samples']
        if s['judged']:
            assert all(_finite(s[k]) for k in ('median', 'p95', 'max', 'overestimate_median'))
        assert isinstance(r['ok'], bool)
        if r['config'].startswith('adaptive'):
            assert _finite(r['tolerance']) and isinstance(r['tolerance_ok'], bool)
    # one line per prediction in the table
    assert md.count('\n| ') >= len(rows)
    for c in res['cost']:
        for key in ('cpu', 'residual_share', 'companion_cpu_share', 'estimate_share'):
            assert _finite(c[key]) and c[key] >= 0, key
        # the propagation's timing is a difference of timings: NaN when it resolves nothing
        assert c['propagation_cpu_share'] >= 0 or math.isnan(c['propagation_cpu_share'])
        assert 0 < c['residual_share'] < 1
