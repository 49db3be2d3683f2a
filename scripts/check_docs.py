#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Check the documentation from the repository alone (``make docs``; standard library only).

The documentation is the Markdown of ``README.md``, ``BENCHMARKS.md``, ``docs/*.md`` and every
other ``*.md`` of the repository, read as it is on GitHub. Checked:

* every relative link and image target resolves to a file or directory of the repository
  (anchors and ``http(s)://``/``mailto:`` links are not followed);
* no link leaves the repository;
* every path written in backticks that starts with a top-level directory of the repository
  (``kernel/engine.cpp``, ``config/replay.yaml``) exists -- placeholders (``<name>``, ``*``,
  ``{...}``) excepted;
* every page of ``docs/`` is linked from ``docs/index.md``.

``docs/_*.md`` are material handed from one page to another, not pages, and are not checked.

Exit status 1 with one line per problem, 0 when all is well.
"""

import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
#: inline links and images: [text](target) / ![alt](target), target up to a space or ')'
LINK = re.compile(r'!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+"[^"]*")?\s*\)')
CODE_SPAN = re.compile(r'`([^`\n]+)`')
FENCE = re.compile(r'^(```|~~~)')
EXTERNAL = ('http://', 'https://', 'mailto:')
#: top-level directories whose paths, written in backticks, must exist
#: (not dynamic_predictor_interfaces: `dynamic_predictor_interfaces/msg/X` names a ROS type)
TOP_DIRS = ('bags', 'benchmarks', 'config', 'docs', 'dynamic_predictor', 'kernel', 'launch',
            'scripts', 'test')
PLACEHOLDER = re.compile(r'[<>*{}]|\.\.\.')
#: directories that hold no documentation: environments, build and run outputs
SKIP_DIRS = {'.venv', '.git', 'build', 'install', 'log', 'colcon_ws', '.pytest_cache',
             '.ruff_cache', 'demo_out', 'node_modules'}


def _markdown_files(root):
    """The repository's Markdown files: git's tracked and not ignored ones (so that the outputs
    of a run in the checkout are not read), every one under ``root`` outside a git checkout."""
    try:
        out = subprocess.run(['git', 'ls-files', '--cached', '--others', '--exclude-standard',
                              '--', '*.md'], cwd=root, capture_output=True, text=True,
                             check=True).stdout.split()
        if (root / '.git').exists():
            return [root / f for f in out]
    except (OSError, subprocess.CalledProcessError):
        pass
    return list(root.rglob('*.md'))


def pages(root=ROOT):
    """The documentation: README.md, BENCHMARKS.md, docs/*.md, then every other Markdown file
    of the repository (``kernel/README.md``, result tables, ...). ``docs/_*.md`` are notes for
    the pages' authors, not pages."""
    main = [root / 'README.md', root / 'BENCHMARKS.md'] + sorted((root / 'docs').glob('*.md'))
    rest = sorted(p for p in _markdown_files(root)
                  if not SKIP_DIRS.intersection(p.relative_to(root).parts[:-1])
                  and p.parent != root / 'docs' and p.parent != root)
    return [p for p in main + rest if p.exists() and not
            (p.parent == root / 'docs' and p.name.startswith('_'))]


def _prose_lines(text):
    """Lines outside fenced code blocks, with their numbers."""
    fenced = False
    for number, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line.strip()):
            fenced = not fenced
            continue
        if not fenced:
            yield number, line


def _resolves(base, target, root):
    path = (base.parent / target).resolve()
    inside = path == root or root in path.parents
    return inside, path.exists()


def check_page(page, root=ROOT):
    """Problems of one page: a list of 'file:line: message' strings."""
    problems = []
    rel = page.relative_to(root)
    for number, line in _prose_lines(page.read_text()):
        for target in LINK.findall(line):
            if target.startswith(EXTERNAL) or target.startswith('#'):
                continue
            target = target.split('#', 1)[0]
            inside, exists = _resolves(page, target, root)
            if not inside:
                problems.append(f'{rel}:{number}: link leaves the repository: {target}')
            elif not exists:
                problems.append(f'{rel}:{number}: broken link: {target}')
        for span in CODE_SPAN.findall(line):
            for word in span.split():
                word = word.strip('.,;:()')
                if '/' not in word or PLACEHOLDER.search(word):
                    continue
                if word.split('/', 1)[0] in TOP_DIRS and not (root / word).exists():
                    problems.append(f'{rel}:{number}: no such path in the repository: {word}')
    return problems


def check_index(root=ROOT):
    """Pages of docs/ that docs/index.md does not link."""
    index = root / 'docs' / 'index.md'
    if not index.exists():
        return ['docs/index.md: missing']
    linked = {(index.parent / t.split('#', 1)[0]).resolve()
              for t in LINK.findall(index.read_text()) if not t.startswith(EXTERNAL)}
    return [f'docs/index.md: does not link docs/{p.name}'
            for p in sorted((root / 'docs').glob('*.md'))
            if p.name != 'index.md' and not p.name.startswith('_') and p.resolve() not in linked]


def check(root=ROOT):
    """Every problem of the documentation."""
    problems = []
    for page in pages(root):
        problems += check_page(page, root)
    return problems + check_index(root)


def main():
    problems = check()
    for problem in problems:
        print(problem)
    checked = ', '.join(str(p.relative_to(ROOT)) for p in pages())
    print(f'{len(problems)} problem(s) in {checked}')
    return 1 if problems else 0


if __name__ == '__main__':
    sys.exit(main())
