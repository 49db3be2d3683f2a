#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Write the parameter table of docs/node.md from the node's declarations.

The table between the ``<!-- parameters:begin -->`` and ``<!-- parameters:end -->`` markers
is :func:`dynamic_predictor.ros.parameters.markdown_table`. ``--check``: exit 1 (and say so)
when the file's table differs, write nothing.

Usage: python scripts/gen_node_docs.py [--check] [--path docs/node.md]
"""

import argparse
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
BEGIN, END = '<!-- parameters:begin -->', '<!-- parameters:end -->'


def render(text):
    """Return ``text`` with the table between the markers generated anew."""
    from dynamic_predictor.ros.parameters import markdown_table
    head, sep, rest = text.partition(BEGIN)
    if not sep or END not in rest:
        raise ValueError(f'the markers {BEGIN} and {END} are missing')
    _, _, tail = rest.partition(END)
    return f'{head}{BEGIN}\n{markdown_table()}{END}{tail}'


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--check', action='store_true',
                        help='only check that the table is up to date')
    parser.add_argument('--path', default=str(ROOT / 'docs' / 'node.md'))
    args = parser.parse_args(argv)
    path = pathlib.Path(args.path)
    text = path.read_text()
    new = render(text)
    if args.check:
        if new != text:
            print(f'{path}: the parameter table differs from the declarations; run '
                  'python scripts/gen_node_docs.py', file=sys.stderr)
            return 1
        return 0
    path.write_text(new)
    return 0


if __name__ == '__main__':
    sys.exit(main())
