#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Replay throughput: joint-state samples per second and x real time, per predictor.

Replays the bundled bags (``bags/``, 1 kHz joint states, 2 s) with ``dynamic_predictor.replay``
and, in the same run:

* ``read only`` -- streaming and decoding, no prediction (``every`` larger than the bag);
* ``harness double`` -- a HARNESS TEST DOUBLE predictor (constant-velocity extrapolation, no
  dynamics): the cost of the harness itself (inputs, dense-output lookups, statistics);
* ``dop853`` -- the SciPy baseline ``ScipyPredictor`` (``solve_ivp`` DOP853 on ``pin.aba``,
  rtol = atol = 1e-10), what a user would compare against;
* ``hop`` -- the HOP predictor of the bag's config, when ``dynamic_predictor.predictor`` exists.

Each predictor runs with the one-step prediction only (horizon = one sample) and with a 20 ms
horizon, at every ``--every``-th sample (default 20: DOP853 on the stiff bags is slow). Reported:
samples/s (all samples of the bag streamed), predictions/s, x real time (bag time / wall
time), median solve time per prediction (one step, horizon), and the errors reached (max
one-step position error; RMS position error at the horizon). Wall times on this shared 2-core
machine are noisy (other jobs run); compare columns of the same run.

Usage: python benchmarks/bench_replay.py [--quick] [--every K] [--out benchmarks/results]
"""

import argparse
import datetime
import pathlib
import platform
import subprocess
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dynamic_predictor.replay import (load_config, load_robot, make_predictor,  # noqa: E402
                                      replay)
from dynamic_predictor.replay.core import STEP_BATCH  # noqa: E402

BAGS = {'ur5_stiff_pd': 'config/replay_ur5_stiff_pd.yaml',
        'solo12_float_pd': 'config/replay_solo12_float_pd.yaml'}


class ConstantVelocityTestDouble:
    """HARNESS TEST DOUBLE: q(t) = integrate(q0, (t - t0) v0) (no dynamics; not a method)."""

    def __init__(self, model):
        self.model = model

    def __repr__(self):
        return 'harness test double (constant velocity)'

    def predict(self, q0, v0, horizon, t0=0.0, torque=None, command=None):
        import pinocchio as pin

        pm = self.model.pin_model
        q0, v0 = np.asarray(q0), np.asarray(v0)

        class Traj:
            success, message, info = True, '', {}
            t = np.array([t0, t0 + horizon])
            q = np.array([q0, pin.integrate(pm, q0, horizon * v0)])
            v = np.array([v0, v0])
            a = np.zeros((2, v0.size))
            tau = np.zeros((2, v0.size))

            def at(self, times):
                return (np.array([pin.integrate(pm, q0, (t - t0) * v0) for t in times]),
                        np.repeat(v0[None], len(times), 0))

        return Traj()


def git_commit():
    try:
        return subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=ROOT,
                              capture_output=True, text=True, check=True).stdout.strip()
    except Exception:
        return 'unknown'


def run_case(bag, cfg, predictor):
    start = time.perf_counter()
    res = replay(ROOT / 'bags' / bag, cfg, predictor=predictor)
    total = time.perf_counter() - start
    wall = res.wall_time  # streaming + predictions; opening the bag is `startup`
    c = res.counts
    preds = c['predictions_one_step'] + c['predictions_horizon']
    span = res.time_span[1] - res.time_span[0]
    st = res.solve_time
    one_err = res.one_step['position']['max_abs']
    hz = [h for h in res.horizon if h['position']['count']]
    return {
        'samples': c['samples'], 'predictions': preds, 'wall': wall, 'startup': total - wall,
        'samples_per_s': c['samples'] / wall, 'predictions_per_s': preds / wall,
        'x_real_time': span / wall if span > 0 else float('nan'),
        'one_ms': st['one_step'].get('median', float('nan')) * 1e3,
        'hz_ms': st['horizon'].get('median', float('nan')) * 1e3,
        'one_err': max(one_err) if c['predictions_one_step'] else float('nan'),
        'hz_err': max(hz[-1]['position']['rmse']) if hz else float('nan'),
        'failed': c['failed_one_step'] + c['failed_horizon'],
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='first 300 samples only')
    parser.add_argument('--every', type=int, default=20)
    parser.add_argument('--out', type=pathlib.Path, default=ROOT / 'benchmarks' / 'results')
    args = parser.parse_args()
    max_samples = 300 if args.quick else None
    rows = []
    warm = True
    for bag, cfg_path in BAGS.items():
        if not (ROOT / 'bags' / bag).exists():
            print(f'skipping {bag}: not bundled', file=sys.stderr)
            continue
        base = load_config(ROOT / cfg_path, max_samples=max_samples)
        model = load_robot(base)
        preds = [('read only', None), ('harness double', ConstantVelocityTestDouble(model)),
                 ('dop853', make_predictor(model, {'name': 'dop853', 'rtol': 1e-10,
                                                   'atol': 1e-10}))]
        try:
            m = base.method
            label = (f'hop p={m.get("p")} q={m.get("q")} integrals={m.get("integrals")} '
                     f'step={m.get("step")}')
            preds.append((label, make_predictor(model, m)))
        except Exception as err:  # before issue 5: no HOP row
            print(f'no HOP predictor: {err}', file=sys.stderr)
        if warm:  # one-time costs (lazy imports, typestore) out of the first measurement
            replay(ROOT / 'bags' / bag, base.replace(every=10 ** 9, max_samples=50),
                   predictor=ConstantVelocityTestDouble(model))
            warm = False
        for label, pred in preds:
            if pred is None:
                runs = [(0.001, 10 ** 9)]
            elif label.startswith('hop'):   # the target: one step at every sample
                runs = [(0.001, 1), (0.001, args.every), (0.02, args.every)]
            else:
                runs = [(0.001, args.every), (0.02, args.every)]
            for horizon, every in runs:
                cfg = base.replace(horizon=horizon, every=every, trace_samples=1,
                                   checkpoints=[0.001, 0.005, 0.01],
                                   max_samples=None if pred is None else max_samples)
                p = pred if pred is not None else ConstantVelocityTestDouble(model)
                r = run_case(bag, cfg, p)
                r.update(bag=bag, label=label, horizon=horizon, every=every)
                rows.append(r)
                print(f'{bag:16} {label:36.36} H={horizon * 1e3:4.0f} ms: '
                      f'{r["samples_per_s"]:9.0f} samples/s, {r["x_real_time"]:7.3f} x rt, '
                      f'one {r["one_ms"]:.3f} ms, hz {r["hz_ms"]:.3f} ms', flush=True)
    write_md(args, rows)


def write_md(args, rows):
    import pinocchio

    today = datetime.date.today().isoformat()
    lines = [
        '# Offline replay throughput',
        '',
        f'Generated by `python benchmarks/bench_replay.py{" --quick" if args.quick else ""}` '
        f'on {today} (commit {git_commit()}), {platform.machine()}, Python '
        f'{platform.python_version()}, Pinocchio {pinocchio.__version__}; a shared 2-core '
        'machine (other jobs ran: wall times are noisy).',
        '',
        'Bundled bags (1 kHz joint states, 500 Hz JointTrajectory commands, '
        f'{"first 300 samples" if args.quick else "2 s"}), torque source `command` (recorded '
        'commands, zero-order hold, through the actuator model). Predictions at every k-th '
        f'sample (column *every*; {args.every} by default, and every sample for the HOP '
        'one-step row the target refers to): one step (to the next sample, 1 ms) and a '
        'horizon (H); with '
        'H = 1 ms the one-step prediction serves as the horizon prediction. *read only*: stream '
        'and decode, no prediction. *harness double*: a constant-velocity HARNESS TEST DOUBLE '
        '(no dynamics) -- the harness\'s own cost, not a prediction result. *samples/s* counts '
        'every streamed sample; *x real time* = bag time / wall time (both without *startup*: '
        'opening the bag, building the typestore); solve times are medians per prediction '
        f'(histogram, 2.3 % resolution; HOP one steps run in batches of up to {STEP_BATCH} '
        'through `Predictor.predict_steps`, one call into C++: a one step\'s time is its '
        'row\'s C++ time plus its share of the batch\'s Python set-up; with the replay\'s '
        'default `overlap` a batch is computed in a worker thread while the next samples are '
        'read, using the second core). *read only* always streams the whole bag.',
        '',
        '| bag | predictor | every | H [ms] | samples/s | predictions/s | x real time | one '
        'step [ms] | horizon [ms] | max one-step pos. error [rad] | RMS pos. error at H [rad] | '
        'failed | startup [s] |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    for r in rows:
        if r['label'] == 'read only':  # its single prediction (sample 0) is not a result
            lines.append(f'| {r["bag"]} | read only | - | - | {r["samples_per_s"]:.0f} | - | '
                         f'{r["x_real_time"]:.3g} | - | - | - | - | - | {r["startup"]:.2f} |')
            continue
        lines.append(
            f'| {r["bag"]} | {r["label"]} | {r["every"]} | {r["horizon"] * 1e3:.0f} | '
            f'{r["samples_per_s"]:.0f} | {r["predictions_per_s"]:.1f} | '
            f'{r["x_real_time"]:.3g} | {r["one_ms"]:.3g} | {r["hz_ms"]:.3g} | '
            f'{r["one_err"]:.2e} | {r["hz_err"]:.2e} | {r["failed"]} | {r["startup"]:.2f} |')
    target = [r for r in rows if r['bag'].startswith('solo12') and r['label'].startswith('hop')
              and r['every'] == 1 and r['horizon'] == 0.001]
    if target:
        xrt = target[0]['x_real_time']
        lines += ['', f'Target (issue 7): >= 5x real time on solo12 with one-step predictions '
                  f'(at every sample): {xrt:.2f}x, **{"met" if xrt >= 5 else "missed"}**.']
    lines += [
        '',
        'The errors are against the recording, whose plant followed the *continuous* set points '
        'while the replay holds each 500 Hz command for 2 ms: they include that hold and are '
        'not the predictors\' integration error (see `test/test_replay_correctness.py` for '
        'bags recorded with held inputs, where DOP853 agrees with the MuJoCo recording to '
        '2e-14 rad / 2e-11 rad/s per 2 ms step).',
        '',
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / 'replay.md'
    path.write_text('\n'.join(lines))
    print(f'wrote {path}')


if __name__ == '__main__':
    main()
