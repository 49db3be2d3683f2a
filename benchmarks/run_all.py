#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Run every benchmark and assemble BENCHMARKS.md from their results.

Usage: python benchmarks/run_all.py [--quick] [--only NAME ...] [--assemble-only]

Each benchmark writes ``benchmarks/results/<name>.md`` (and PNGs); BENCHMARKS.md is their
concatenation in the order below, so every figure in it comes from a run of the script named
in its section. Times are ratios to baselines measured in the same run (this machine is
noisy); absolute times are given for orientation only.
"""

import argparse
import datetime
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


def assemble():
    """Write BENCHMARKS.md from the result files present."""
    parts = ['# Benchmarks', '',
             'Produced by `make bench` (`python benchmarks/run_all.py`); each section names the '
             'script and the commit it ran on. Ratios are against baselines measured in the '
             'same run on this 2-core machine.', '']
    missing = []
    for script, result in BENCHMARKS.values():
        path = RESULTS / result
        if path.exists():
            # one level down: each result file's title becomes a section of BENCHMARKS.md
            text = path.read_text().strip()
            # figures sit next to the result file: make their links relative to the root
            text = re.sub(r'\]\((?!https?:|/)([^)/]+\.png)\)', r'](benchmarks/results/\1)', text)
            parts += ['#' + line if line.startswith('#') else line
                      for line in text.splitlines()] + ['']
        else:
            missing.append(f'`{script}`')
    if missing:
        parts += ['Not run yet: ' + ', '.join(missing) + '.', '']
    parts.append(f'_Assembled {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} '
                 'UTC._')
    (ROOT / 'BENCHMARKS.md').write_text('\n'.join(parts) + '\n')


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
