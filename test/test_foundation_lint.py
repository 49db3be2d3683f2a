# SPDX-License-Identifier: Apache-2.0
"""Code style: ruff (ament-like settings, ruff.toml) and a licence header on each source file."""

import subprocess

from conftest import PYTHON, ROOT

HEADER = '# SPDX-License-Identifier: Apache-2.0'
SKIP_DIRS = {'.venv', 'build', 'install', 'log', 'colcon_ws', '.git', '.pytest_cache'}


def source_files(suffixes):
    out = subprocess.run(['git', 'ls-files', '--cached', '--others', '--exclude-standard'],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    return [ROOT / f for f in out
            if f.endswith(suffixes) and not SKIP_DIRS.intersection(f.split('/'))
            and (ROOT / f).exists()]


def test_ruff_clean():
    out = subprocess.run([PYTHON, '-m', 'ruff', 'check', '--no-cache', '.'], cwd=ROOT,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-6000:] + out.stderr[-2000:]


def test_licence_header_on_every_source_file():
    missing = []
    for path in source_files(('.py', '.sh', '.cpp', '.hpp', '.h')):
        head = path.read_text(errors='replace').splitlines()[:2]
        comment = '//' if path.suffix in ('.cpp', '.hpp', '.h') else '#'
        wanted = HEADER.replace('#', comment, 1)
        if wanted not in head:
            missing.append(str(path.relative_to(ROOT)))
    assert not missing, f'files without "{HEADER}" in their first two lines: {missing}'
