# SPDX-License-Identifier: Apache-2.0
"""docs/node.md's parameter table is the one generated from the node's declarations."""

import subprocess

from conftest import PYTHON, ROOT


def test_parameter_table_of_the_node_docs_matches_the_declarations():
    r = subprocess.run([PYTHON, str(ROOT / 'scripts' / 'gen_node_docs.py'), '--check'],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def test_the_check_fails_on_a_table_that_differs(tmp_path):
    text = (ROOT / 'docs' / 'node.md').read_text()
    changed = text.replace('| `max_error` | double | 0.001 |', '| `max_error` | double | 0.01 |')
    assert changed != text
    doc = tmp_path / 'node.md'
    doc.write_text(changed)
    r = subprocess.run([PYTHON, str(ROOT / 'scripts' / 'gen_node_docs.py'), '--check',
                        '--path', str(doc)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and 'differs' in r.stderr
    r = subprocess.run([PYTHON, str(ROOT / 'scripts' / 'gen_node_docs.py'), '--path', str(doc)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and doc.read_text() == text
