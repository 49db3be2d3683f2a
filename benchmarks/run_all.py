#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Run every benchmark and assemble BENCHMARKS.md from their results.

Usage: python benchmarks/run_all.py [--quick] [--only NAME ...] [--assemble-only]

Each benchmark writes its full tables into ``benchmarks/results/<name>.md`` (and PNGs);
BENCHMARKS.md is one page of headline ratios read from those tables, each with the commit,
machine and command its table states. Times are ratios to baselines measured in the same run
(a shared machine is noisy); absolute times are in the tables.
"""

import argparse
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / 'benchmarks' / 'results'
# name: (script, result file)
BENCHMARKS = {
    'engine': ('benchmarks/bench_engine.py', 'engine.md'),
    'calibration': ('benchmarks/bench_calibration.py', 'calibration.md'),
    'hop_core': ('benchmarks/bench_hop_core.py', 'hop_core.md'),
    'kernel': ('benchmarks/bench_kernel.py', 'kernel.md'),
    'replay': ('benchmarks/bench_replay.py', 'replay.md'),
    'fleet': ('benchmarks/bench_fleet.py', 'fleet.md'),
    'node': ('benchmarks/bench_node.py', 'node.md'),
}


def _tables(text):
    """Every markdown table of ``text``: a list of (heading, columns, rows of cells)."""
    out, heading, lines = [], '', text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith('#'):
            heading = line.lstrip('#').strip()
        if (line.startswith('|') and i + 1 < len(lines)
                and lines[i + 1].replace('|', '').strip().strip('-') == ''):
            cols = [c.strip() for c in line.strip().strip('|').split('|')]
            rows, i = [], i + 2
            while i < len(lines) and lines[i].startswith('|'):
                rows.append([c.strip() for c in lines[i].strip().strip('|').split('|')])
                i += 1
            out.append((heading, cols, [dict(zip(cols, r)) for r in rows]))
            continue
        i += 1
    return out


def _table(text, heading_start, column):
    """Rows of the first table under a heading starting with ``heading_start`` with ``column``."""
    for heading, cols, rows in _tables(text):
        if heading.startswith(heading_start) and column in cols:
            return rows
    raise LookupError(f'no table "{heading_start}..." with column "{column}"')


def _num(cell):
    """The leading number of a table cell ('6.98 (p3q4g3 1 ms)' -> 6.98; '<=0.1' -> 0.1)."""
    m = re.search(r'[-+]?\d+(?:\.\d*)?(?:e[-+]?\d+)?', cell.replace('<=', ''))
    if m is None:
        raise ValueError(f'no number in {cell!r}')
    return float(m.group())


def _span(values, spec='.2g'):
    lo, hi = min(values), max(values)
    return format(lo, spec) if format(lo, spec) == format(hi, spec) else \
        f'{lo:{spec}}-{hi:{spec}}'


def provenance(text):
    """Commit, date, machine and command that a result file states in its first lines."""
    head = '\n'.join(text.splitlines()[:4])
    commit = re.search(r'commit `?([0-9a-f]{7,40}(?:\+dirty)?)', head)
    date = re.search(r'\d{4}-\d{2}-\d{2}', head)
    command = re.search(r'`(python benchmarks/[^`]+)`', head)
    cores = re.search(r'(\d+) (?:cores|CPUs)', head)
    arch = re.search(r'\b(x86_64|aarch64|arm64)\b', head)
    machine = ', '.join(filter(None, [arch and arch.group(1),
                                      cores and f'{cores.group(1)} cores']))
    return {'commit': commit.group(1) if commit else 'not recorded',
            'date': date.group() if date else 'not recorded',
            'machine': machine or 'not recorded',
            'command': command.group(1) if command else None}


# Each headline: (result name, what it measures, function(text) -> (value, meaning)).
def _engine_hold(text):
    rows = _table(text, '1 kHz held torque', 'HOP/MuJoCo')
    parts = []
    for problem in dict.fromkeys(r['problem'] for r in rows):
        cells = [f"{r['target']} {_ratio_cell(r['HOP/MuJoCo'], 'MuJoCo missed it')}"
                 for r in rows if r['problem'] == problem]
        parts.append(f"{problem}: {', '.join(cells)}")
    return ('; '.join(parts),
            f'CPU of HOP-best / CPU of the cheapest MuJoCo integrator at equal max position '
            f'error (per target), {rows[0]["T (s)"]} s of 1 kHz held torques; < 1: HOP is '
            'cheaper')


def _ratio_cell(cell, missed):
    """A ratio cell as 2 digits, or what a dash in it means."""
    return missed if cell.strip() in ('–', '-', '') else f'{_num(cell):.2g}'


def _engine_scipy(text):
    rows = _table(text, '1 kHz held torque', 'HOP/MuJoCo')
    parts = []
    for name, col in (('DOP853', 'DOP853/HOP'), ('Radau', 'Radau/HOP'),
                      ('CVODE BDF', 'CVODE/HOP')):
        vals = [_num(r[col]) for r in rows if r[col] not in ('–', '-', '')]
        missed = sum(r[col] in ('–', '-', '') for r in rows)
        if vals:
            parts.append(f'{name} {_span(vals, ".3g")}' + (f' (missed {missed} of {len(rows)} '
                                                         'targets)' if missed else ''))
    return ('; '.join(parts), 'their CPU / HOP-best CPU on the same problem and targets; '
            '> 1: HOP is cheaper')


def _engine_smooth(text):
    rows = _table(text, 'Smooth torques', 'DOP853 / HOP')
    return (', '.join(f"{r['case']} {_ratio_cell(r['DOP853 / HOP'], 'neither reached 1e-7')}"
                      for r in rows),
            'DOP853 CPU / adaptive HOP CPU at equal error with a smooth callable torque; '
            '< 1: DOP853 is cheaper')


def _hop_core(text):
    rows = _table(text, 'Summary', 'HOP / Radau')
    by_target = {}
    for r in rows:
        by_target.setdefault(r['target'], []).append(_num(r['HOP / Radau']))
    return ('; '.join(f'at {t}: {_span(v)}' for t, v in by_target.items()),
            'generic `solve_ivp` (Python) CPU / SciPy Radau CPU to the same final error on '
            'Van der Pol, ROBER, HIRES; < 1: HOP is cheaper')


def _kernel(text):
    row = next(r for r in _table(text, 'Taylor-mode', 'residual')
               if r['robot'] == 'solo12' and r['N'] == '8')
    return (f"residual {row['residual']}, exact Jacobian {row['exact Jacobian']}",
            'cost of the Taylor-mode residual (order 8) and its exact Jacobian / `pin.rnea`, '
            'solo12')


def _calibration_pass(text):
    m = re.search(r'(\d+) predictions; \*\*(\d+) pass\*\*', text)
    rows = _table(text, 'Calibration', 'worst actual/estimated')
    worst = max(_num(r['worst actual/estimated']) for r in rows)
    return (f'{m.group(2)} of {m.group(1)}; worst actual/estimated {worst:.3g}',
            'predictions whose estimate meets actual/estimated <= 3 at p95 and <= 10 at most '
            'against SciPy/MuJoCo references, over the case matrix')


def _calibration_cost(text):
    rows = _table(text, 'What the estimate costs', 'estimate')
    vals = [_num(r['estimate'].strip('*')) for r in rows]
    return (f'{_span(vals, ".0f")} %', 'CPU share of the error estimate in a fixed-step '
            'prediction (' + ', '.join(dict.fromkeys(r['case'] for r in rows)) + ')')


def _node(text):
    rows = _table(text, 'ROS node latency', 'added at p50 (ms)')
    parts = []
    for outputs in dict.fromkeys(r['outputs'] for r in rows):
        for robot in dict.fromkeys(r['robot'] for r in rows):
            vals = [_num(r['added at p50 (ms)']) for r in rows
                    if r['outputs'] == outputs and r['robot'] == robot]
            parts.append(f'{outputs} {robot} {_span(vals)}')
    return ('; '.join(parts) + ' ms',
            'latency added at p50 to the predicted state over a plain republish node, over '
            '500/1000 Hz and both executors')


def _replay(text):
    rows = _table(text, 'The default configuration', 'x real time (best)')
    return (', '.join(f"{r['bag']} {r['x real time (best)']}x" for r in rows),
            'replay speed (bag time / wall time) of `config/replay.yaml` on the bundled 2 s '
            '1 kHz bags')


def _fleet(text):
    rows = _table(text, 'Fleet replay', 'samples/s')
    parts = []
    for overlap in dict.fromkeys(r['config'] for r in rows if 'LocalCluster' in r['how']):
        # samples/s: the same ratio as bags/s (the same bags), printed to more digits
        rate = {r['how']: _num(r['samples/s']) for r in rows if r['config'] == overlap}
        one, two = rate.get('LocalCluster, 1 worker'), rate.get('LocalCluster, 2 workers')
        if one and two:
            parts.append(f'{two / one:.2f} ({overlap})')
    return (', '.join(parts), 'throughput on 2 Dask LocalCluster workers / on 1 worker (2 is '
            'ideal on 2 free cores; the machine was shared with other work)')


HEADLINES = [
    ('engine', 'HOP vs MuJoCo (best integrator)', _engine_hold),
    ('engine', 'SciPy DOP853, Radau, SUNDIALS CVODE vs HOP', _engine_scipy),
    ('engine', 'Smooth torques: DOP853 vs adaptive HOP', _engine_smooth),
    ('hop_core', 'Generic HOP solver vs SciPy Radau', _hop_core),
    ('kernel', 'Kernel cost vs `pin.rnea`', _kernel),
    ('calibration', 'Error estimate: calibration pass rate', _calibration_pass),
    ('calibration', 'Error estimate: its cost', _calibration_cost),
    ('node', 'Node: latency added', _node),
    ('replay', 'Replay speed vs real time', _replay),
    ('fleet', 'Fleet throughput, 2 vs 1 worker', _fleet),
]


def assemble(results=RESULTS, out=ROOT / 'BENCHMARKS.md'):
    """Write BENCHMARKS.md: the headline ratios of the result files present, with provenance.

    The page is a function of the result files alone (no date, no commit of its own), so a
    test can check that the committed page is the one its tables give.
    """
    texts = {name: (results / result).read_text() for name, (_, result) in BENCHMARKS.items()
             if (results / result).exists()}
    parts = ['# Benchmarks', '',
             'Headline ratios of the full tables in `benchmarks/results/`. `make bench` '
             '(`python benchmarks/run_all.py`) reruns every benchmark, regenerating those '
             'tables and this page; `python benchmarks/run_all.py --assemble-only` regenerates '
             'this page from the tables as they are. Each line names the table it comes from, '
             'the commit and machine it was measured on and the command that reproduces it. '
             'Every ratio compares measurements of one run on one machine; absolute times are '
             'in the tables.', '']
    for name, title, headline in HEADLINES:
        if name not in texts:
            continue
        try:
            value, meaning = headline(texts[name])
        except (LookupError, ValueError, AttributeError, StopIteration) as exc:
            raise SystemExit(f'benchmarks/results/{BENCHMARKS[name][1]}: cannot read the '
                             f'headline "{title}" ({exc}); rerun `{BENCHMARKS[name][0]}`') from exc
        prov = provenance(texts[name])
        command = prov['command'] or f'python {BENCHMARKS[name][0]}'
        parts.append(f'- **{title}**: {value}. {meaning[0].upper() + meaning[1:]}. '
                     f'[{BENCHMARKS[name][1]}](benchmarks/results/{BENCHMARKS[name][1]}); '
                     f'commit {prov["commit"]}, {prov["machine"]}; `{command}`.')
    parts += ['', '## Where each table comes from', '',
              'Each table measures the code of its commit; where that is not the commit you '
              'read, `make bench` measures the code as it is. `--quick` marks a short run '
              '(fewer repeats, shorter problems).', '',
              '| table | commit | date | machine | command |', '|---|---|---|---|---|']
    missing = []
    for name, (script, result) in BENCHMARKS.items():
        if name not in texts:
            missing.append(f'`{script}`')
            continue
        prov = provenance(texts[name])
        command = prov['command'] or f'python {script}'
        parts.append(f'| [{result}](benchmarks/results/{result}) | {prov["commit"]} | '
                     f'{prov["date"]} | {prov["machine"]} | `{command}` |')
    if missing:
        parts += ['', 'Not run yet: ' + ', '.join(missing) + '.']
    out.write_text('\n'.join(parts) + '\n')


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='short smoke runs')
    parser.add_argument('--only', nargs='*', choices=sorted(BENCHMARKS), default=None)
    parser.add_argument('--assemble-only', action='store_true')
    args = parser.parse_args()
    if not args.assemble_only:
        for name in args.only or BENCHMARKS:
            script = BENCHMARKS[name][0]
            quick = args.quick and '--quick' in (ROOT / script).read_text()
            cmd = [sys.executable, script] + (['--quick'] if quick else [])
            print('$', ' '.join(cmd), flush=True)
            subprocess.run(cmd, cwd=ROOT, check=True)
    assemble()
    print(f'wrote {ROOT / "BENCHMARKS.md"}')


if __name__ == '__main__':
    main()
