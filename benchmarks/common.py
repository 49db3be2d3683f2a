# SPDX-License-Identifier: Apache-2.0
"""Helpers shared by ``bench_engine.py`` and ``bench_calibration.py`` (not a benchmark itself).

* :func:`pin_blas_threads` -- one BLAS/OpenMP thread (call before NumPy is imported);
* :func:`cpu_seconds` -- process CPU time of a call, repeated until the clock resolves it;
* :func:`interleaved_medians` -- interleaved repeats of several runs, median CPU per run;
* :func:`cost_at` -- the CPU a work-precision curve needs for an error target (log-log
  interpolation on its lower envelope);
* :func:`damping_for_ratio` -- joint damping of a given damping ratio for joint springs;
* :func:`max_position_error` -- the error measure of both benchmarks (``pin.difference``);
* :func:`run_header` -- the line every result file starts with (commit, date, machine).
"""

import datetime
import os
import pathlib
import platform
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / 'benchmarks' / 'results'
DATA = ROOT / 'benchmarks' / 'data'

#: environment variables that pin BLAS / OpenMP pools to one thread
THREAD_VARIABLES = ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS',
                    'BLIS_NUM_THREADS', 'NUMEXPR_NUM_THREADS')
#: a CPU measurement is repeated until it covers at least this long (process_time is only
#: good to a few microseconds and noisy at that scale)
MIN_MEASURE_SECONDS = 0.02


def pin_blas_threads():
    """Pin BLAS and OpenMP to one thread; must run before NumPy is first imported."""
    if 'numpy' in sys.modules:
        raise RuntimeError('pin_blas_threads() must run before numpy is imported')
    for var in THREAD_VARIABLES:
        os.environ[var] = '1'


def put_repo_on_path():
    """Make ``dynamic_predictor`` and the test helpers (``test/predictor_cases.py``) importable."""
    for path in (ROOT, ROOT / 'test'):
        if str(path) not in sys.path:
            sys.path.insert(0, str(path))


def cpu_seconds(fn, min_seconds=MIN_MEASURE_SECONDS, max_calls=100_000):
    """Return ``(seconds per call, calls, last result)`` of ``fn()`` in process CPU time.

    ``fn`` is called until the calls together took at least ``min_seconds``.
    """
    calls = 0
    start = time.process_time()
    while True:
        out = fn()
        calls += 1
        elapsed = time.process_time() - start
        if elapsed >= min_seconds or calls >= max_calls:
            return elapsed / calls, calls, out


def interleaved_medians(runs, repeats, min_seconds=MIN_MEASURE_SECONDS, single_above=None):
    """Median CPU seconds per call of every ``runs[key]()``, repeats interleaved.

    Each repeat measures every run once (:func:`cpu_seconds`), so slow drifts of the machine's
    load hit all of them alike. A run whose first measurement took more than
    ``single_above`` seconds is not repeated (its one measurement is its median).
    Returns ``{key: median seconds}``.
    """
    import numpy as np

    times = {key: [] for key in runs}
    for r in range(repeats):
        for key, fn in runs.items():
            if r and single_above is not None and times[key][0] > single_above:
                continue
            times[key].append(cpu_seconds(fn, min_seconds)[0])
    return {key: float(np.median(v)) for key, v in times.items()}


def lower_envelope(points):
    """The Pareto points of ``[(error, cpu), ...]``: each cheaper than every more accurate one.

    Sorted by decreasing error; non-finite errors are dropped.
    """
    import math

    pts = sorted((e, c) for e, c in points if math.isfinite(e) and e > 0 and math.isfinite(c))
    out = []
    best = math.inf
    for e, c in pts:                      # increasing error
        if c < best:
            out.append((e, c))
            best = c
    return out[::-1]


def cost_at(points, target):
    """CPU a work-precision curve needs to reach ``error <= target``.

    ``points``: ``[(error, cpu), ...]`` of one method over its parameter (step, tolerance).
    Returns ``(cpu, reached, best_error)``: on the curve's lower envelope, the CPU
    interpolated log-log between the two points bracketing ``target`` (the cheapest point
    itself when every point is below it); ``reached`` False (cpu NaN) when no point reaches
    ``target``, ``best_error`` the curve's smallest error (the miss factor is
    ``best_error / target``).
    """
    import math

    env = lower_envelope(points)
    if not env:
        return math.nan, False, math.nan
    best_error = env[-1][0]
    if best_error > target:
        return math.nan, False, best_error
    if env[0][0] <= target:
        return env[0][1], True, best_error
    for (e1, c1), (e2, c2) in zip(env[:-1], env[1:]):
        if e1 >= target >= e2:
            if e1 == e2:
                return min(c1, c2), True, best_error
            w = (math.log(target) - math.log(e1)) / (math.log(e2) - math.log(e1))
            return math.exp(math.log(c1) + w * (math.log(c2) - math.log(c1))), True, best_error
    return math.nan, False, best_error  # pragma: no cover - the loop always brackets


def damping_for_ratio(pin_model, q0, stiffness, ratio):
    """Per-joint damping ``d_j = 2 ratio sqrt(k M_jj(q0))`` of the actuated joints.

    ``M_jj`` is the joint's diagonal entry of the mass matrix at ``q0`` (``pin.crba``): the
    damping ratio of each joint's spring with the rest of the robot held still.
    """
    import numpy as np
    import pinocchio as pin

    from dynamic_predictor.reference import actuated_joints

    M = pin.crba(pin_model, pin_model.createData(), np.asarray(q0, dtype=float))
    _, _, iv = actuated_joints(pin_model)
    return 2.0 * ratio * np.sqrt(stiffness * np.diag(M)[iv])


def max_position_error(pin_model, q_ref, q):
    """Per sample, the max-norm of ``pin.difference(q_ref, q)`` (rad or m), shape (n,)."""
    import numpy as np
    import pinocchio as pin

    return np.array([np.abs(pin.difference(pin_model, a, b)).max() for a, b in zip(q_ref, q)])


def git_commit():
    """Short commit of the measured code, with ``+dirty`` for uncommitted changes."""
    try:
        out = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', '--short', 'HEAD'],
                             capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(['git', '-C', str(ROOT), 'status', '--porcelain', '--',
                                'dynamic_predictor', 'kernel', 'benchmarks/*.py'],
                               capture_output=True, text=True, check=True).stdout.strip()
        return out + ('+dirty' if dirty else '')
    except (OSError, subprocess.CalledProcessError):
        return 'unknown'


def command_line(script, quick=False):
    """The command that ran ``script``, as run (its options decide what was measured)."""
    args = ' '.join(sys.argv[1:]) if sys.argv and sys.argv[0].endswith(script) else (
        '--quick' if quick else '')
    return f'python benchmarks/{script}' + (f' {args}' if args else '')


def run_header(script, quick):
    """The provenance line of a result file: script, mode, commit, date, machine, versions."""
    import mujoco
    import numpy as np
    import pinocchio
    import scipy

    return (f'Generated by `{command_line(script, quick)}` on commit {git_commit()}, '
            f'{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, '
            f'{platform.machine()} ({os.cpu_count()} cores, load average '
            f'{os.getloadavg()[0]:.2f} at the start), Python {platform.python_version()}, '
            f'NumPy {np.__version__}, SciPy {scipy.__version__}, Pinocchio '
            f'{pinocchio.__version__}, MuJoCo {mujoco.__version__}.')


def fmt(x, spec='.3g'):
    """A number for a table: NaN as an en dash."""
    import math

    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return '–'
    return format(x, spec)
