# SPDX-License-Identifier: Apache-2.0
"""Code style: ruff (ament-like settings, ruff.toml) and a licence header on each source file."""

import pathlib
import re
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


#: what the repository must not point at: files outside it and the tracker of its history
OUTSIDE_REFERENCES = re.compile(
    r"\.\./shared|/work/|\bnotes/|\bissues? #?\d+|\bthe issue's\b|\bthe team\b|\bbriefing\b",
    re.IGNORECASE)
#: the text files held to it: documentation, configuration, build files, scripts, C++ sources,
#: result tables (Python sources are not scanned)
REFERENCE_CHECKED = ('.md', '.yaml', '.yml', '.txt', '.in', '.cfg', '.toml', '.xml', '.sh',
                     '.cpp', '.hpp', '.h', '.msg', '.srv', '.json', 'Makefile', 'CMakeLists.txt',
                     '.ci/run', '.py')


def _outside_references(paths):
    hits = []
    for path in paths:
        for number, line in enumerate(path.read_text(errors='replace').splitlines(), 1):
            if OUTSIDE_REFERENCES.search(line):
                hits.append(f'{path.relative_to(ROOT)}:{number}: {line.strip()[:120]}')
    return hits


def test_no_reference_outside_the_repository():
    """Code, docs, configs, build files and results speak of the repository itself."""
    this = pathlib.Path(__file__).resolve()     # (its patterns and their examples)
    hits = _outside_references(p for p in source_files(REFERENCE_CHECKED) if p != this)
    assert not hits, 'references to files outside the repository or to issues:\n' + \
        '\n'.join(hits)


def test_outside_reference_pattern():
    # (the examples are assembled so that this file does not itself hold what it forbids)
    up, work = '/'.join(['..', 'shared']), '/'.join(['', 'work', ''])
    for text in (f'see {up}/notes/x.md', 'as in issue' + ' 5', 'the issue' + "'s criterion",
                 "the " + "team's note", f'{work}main/README.md'):
        assert OUTSIDE_REFERENCES.search(text), text
    for text in ('issue tracking systems', 'a notes.mcap file', 'Apache License'):
        assert not OUTSIDE_REFERENCES.search(text), text
