# SPDX-License-Identifier: Apache-2.0
"""Smoke tests of the benchmarks (``--quick``): bench_predictor.py and bench_contact.py write a
report with finite errors."""

import math
import subprocess

from conftest import PYTHON, ROOT


def _tables_after(text, marker):
    """Rows (lists of cells) of every markdown table that follows a line containing marker."""
    rows, inside = [], False
    for line in text.splitlines():
        if marker in line:
            inside = True
            continue
        if inside and line.startswith('|'):
            rows.append([c.strip() for c in line.strip().strip('|').split('|')])
        elif inside and rows and not line.startswith('|'):
            inside = False
    return rows


def test_bench_predictor_quick(tmp_path):
    out = subprocess.run([PYTHON, str(ROOT / 'benchmarks' / 'bench_predictor.py'), '--quick',
                          '--out', str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    report = tmp_path / 'predictor.md'
    assert report.exists()
    for key in ('rr_free', 'ur5_free'):
        png = tmp_path / f'predictor_{key}.png'
        assert png.exists() and png.stat().st_size > 1000, png
    text = report.read_text()
    assert '## Summary of the targets' in text
    rows = _tables_after(text, '<summary>All runs</summary>')
    header = rows[0]
    assert header[:3] == ['family', 'setting', 'error [rad]']
    data = [r for r in rows if r[0] not in ('family',) and not set(r[0]) <= set('-')]
    assert len(data) >= 20
    errors = [float(r[2]) for r in data]      # 'fail' would raise here
    assert all(math.isfinite(e) and e >= 0 for e in errors)
    # the fixed-step HOP runs are accurate on these smooth problems
    hop = [float(r[2]) for r in data if r[0].startswith('HOP') and 'adaptive' not in r[0]]
    assert hop and min(hop) < 1e-8
    # per-step cost table present with a finite ratio
    step_rows = _tables_after(text, 'kernel share')
    assert any(r[0] == 'solo12' and r[5].endswith('x') and math.isfinite(float(r[5][:-1]))
               for r in step_rows)


def test_bench_contact_quick(tmp_path):
    """benchmarks/bench_contact.py --quick: report, plots, finite errors, per-step ratios."""
    out = subprocess.run([PYTHON, str(ROOT / 'benchmarks' / 'bench_contact.py'), '--quick',
                          '--out', str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                         timeout=180)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    report = tmp_path / 'contact.md'
    assert report.exists()
    for key in ('solo12_stand', 'solo12_trot'):
        png = tmp_path / f'contact_{key}.png'
        assert png.exists() and png.stat().st_size > 1000, png
    text = report.read_text()
    assert '## Summary' in text and 'interpolated speed-up at equal max error' in text
    rows = [r for r in _tables_after(text, 'CPU [s] at ') if r[0] == 'SciPy DOP853']
    assert len(rows) == 2     # one equal-error table per case
    # the run tables of both cases (their header lines hold the marker)
    data = [r for r in _tables_after(text, '| end error |') if r[0].startswith(('SciPy', 'HOP'))]
    assert all(len(r) == 8 for r in data)
    scipy = [r for r in data if r[0].startswith('SciPy')]
    hop = [r for r in data if r[0].startswith('HOP')]
    assert len(scipy) >= 8 and len(hop) >= 16
    # every SciPy run finishes with a finite error; a failed HOP run says why
    assert all(math.isfinite(float(r[2])) for r in scipy)
    for r in hop:
        assert (r[2] == 'fail' and 'failed' in r[7]) or math.isfinite(float(r[2])), r
    # the adaptive HOP runs meet a loose bound on these short windows
    adaptive = [float(r[2]) for r in hop if r[0].endswith('adaptive') and r[2] != 'fail']
    assert len(adaptive) >= 4 and max(adaptive) < 1e-6
    steps = [r for r in _tables_after(text, 'step / pin.rnea') if r[0] == 'solo12']
    assert len(steps) == 8
    ratios = [float(r[8][:-1]) for r in steps if r[8].endswith('x')]
    assert ratios and all(math.isfinite(x) and x > 0 for x in ratios)
