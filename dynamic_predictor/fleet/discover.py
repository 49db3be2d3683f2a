# SPDX-License-Identifier: Apache-2.0
"""Finding the bags of a fleet run: files, directories searched recursively, globs.

A bag is a bare ``.mcap`` file or a rosbag2 directory (one with ``metadata.yaml``; it is not
searched further). An argument that is a directory without ``metadata.yaml`` is searched
recursively for both; an argument that is a file is taken as a bag whatever its name (the
replay then says whether it is one); an argument with ``*``, ``?`` or ``[`` that is no existing
path is a glob (``**`` matches directories at any depth). Paths inside ``exclude`` (the run's
output directory, whose prediction bags are bags too) are left out.

Each bag gets a NAME, the name of its directory under ``DIR/bags/``: its path relative to the
argument it was found under (``/`` -> ``__``, ``.mcap`` dropped; the argument's own name when
it is the bag), characters other than letters, digits, ``.``, ``_`` and ``-`` replaced by
``_``. Names are stable across runs with the same arguments, so that a rerun finds the
summaries of an earlier one; when two bags would share a name, each of them gets a suffix from
its absolute path's hash.
"""

from dataclasses import dataclass
import glob
import hashlib
import os
from pathlib import Path
import re

__all__ = ['BagSpec', 'bag_stat', 'find_bags']

_GLOB = re.compile(r'[*?\[]')
_UNSAFE = re.compile(r'[^A-Za-z0-9._-]')
METADATA = 'metadata.yaml'


@dataclass(frozen=True)
class BagSpec:
    """One bag of a fleet run.

    ``name`` (its output directory), absolute ``path``, ``size`` (bytes; a rosbag2
    directory: its files) and ``mtime_ns`` (the latest of its files).
    """

    name: str
    path: str
    size: int
    mtime_ns: int

    def identity(self):
        """Return what a rerun compares to decide whether the bag changed."""
        return {'path': self.path, 'size': self.size, 'mtime_ns': self.mtime_ns}


def bag_stat(path):
    """Return ``(size, mtime_ns)`` of a bag file, or of the files of a bag directory."""
    p = Path(path)
    if p.is_dir():
        size, mtime = 0, 0
        for f in sorted(p.iterdir()):
            if f.is_file():
                st = f.stat()
                size += st.st_size
                mtime = max(mtime, st.st_mtime_ns)
        return size, mtime
    st = p.stat()
    return st.st_size, st.st_mtime_ns


def _inside(path, roots):
    return any(path == r or r in path.parents for r in roots)


def _name(rel):
    text = str(rel)
    if text.endswith('.mcap'):
        text = text[:-len('.mcap')]
    text = text.replace(os.sep, '__')
    return _UNSAFE.sub('_', text) or 'bag'


def _walk(root, exclude):
    """Bags under the directory ``root``: ``(path, name)`` in sorted order."""
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        dirnames[:] = sorted(d for d in dirnames if not _inside((here / d).resolve(), exclude))
        if METADATA in filenames and here != root:
            out.append((here, _name(here.relative_to(root))))
            dirnames[:] = []  # a rosbag2 directory is one bag
            continue
        for f in sorted(filenames):
            if f.endswith('.mcap'):
                out.append((here / f, _name((here / f).relative_to(root))))
    return out


def find_bags(inputs, exclude=()):
    """Return ``(bags, missing)`` of the ``inputs`` (see the module docstring).

    ``bags``: the :class:`BagSpec` of every bag the inputs name, sorted by name; ``missing``:
    the inputs that name nothing, each ``'<input>: <why>'``.
    """
    exclude = [Path(e).resolve() for e in exclude]
    found = {}    # resolved path -> name
    missing = []

    def add(path, name):
        rp = path.resolve()
        if _inside(rp, exclude):
            return
        found.setdefault(rp, name)

    def take(p):
        if p.is_file():
            add(p, _name(p.name))
        elif p.is_dir():
            rp = p.resolve()
            if (rp / METADATA).is_file():
                add(rp, _name(rp.name))
                return
            bags = _walk(rp, exclude)
            if not bags and not _inside(rp, exclude):
                missing.append(f'{p}: no bag in this directory (no .mcap file, no rosbag2 '
                               'directory)')
            for path, name in bags:
                add(path, name)
        else:
            missing.append(f'{p}: no such file or directory')

    for arg in inputs:
        text = str(arg)
        if _GLOB.search(text) and not Path(text).exists():
            matches = sorted(glob.glob(text, recursive=True))
            if not matches:
                missing.append(f'{text}: no path matches')
            for m in matches:
                take(Path(m))
        else:
            take(Path(text))
    by_name = {}
    for path, name in found.items():
        by_name.setdefault(name, []).append(path)
    bags = []
    for name, paths in by_name.items():
        for path in paths:
            unique = name
            if len(paths) > 1:
                unique = f'{name}-{hashlib.sha1(str(path).encode()).hexdigest()[:8]}'
            size, mtime = bag_stat(path)
            bags.append(BagSpec(unique, str(path), size, mtime))
    bags.sort(key=lambda b: b.name)
    return bags, missing
