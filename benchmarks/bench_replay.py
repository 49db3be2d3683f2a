#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Replay throughput: joint-state samples per second and x real time, per predictor.

Replays the bundled bags (``bags/``, 1 kHz joint states, 2 s) with ``dynamic_predictor.replay``
and, in the same run:

* ``read only`` -- streaming and decoding, the commands made set points (JointTrajectory:
  ``trajectory_command`` per message), no prediction (``every`` larger than the bag);
  ``read only, commands not read`` the same without the command topic;
* ``harness double`` -- a HARNESS TEST DOUBLE predictor (constant-velocity extrapolation, no
  dynamics): the cost of the harness itself (inputs, dense-output lookups, statistics);
* ``dop853`` -- the SciPy baseline ``ScipyPredictor`` (``solve_ivp`` DOP853 on ``pin.aba``,
  rtol = atol = 1e-10), what a user would compare against;
* ``hop`` -- the HOP predictor of the bag's config;
* ``default config`` -- the HOP predictor with the prediction settings of the default
  configuration ``config/replay.yaml`` (a one step at every sample, a 50 ms horizon at every
  250th, its lead bins; the bag's robot model from its config): what a user gets without
  options. Best of ``--repeat`` runs (the machine is shared), the median also reported.

Each predictor runs with the one-step prediction only (horizon = one sample) and with a 20 ms
horizon, at every ``--every``-th sample (default 20: DOP853 on the stiff bags is slow). Reported:
samples/s (all samples of the bag streamed), predictions/s, x real time (bag time / wall
time), median solve time per prediction (one step, horizon), and the errors reached (max
one-step position error; RMS position error at the horizon). Wall times on this shared 2-core
machine are noisy (other jobs run); compare columns of the same run.

``--quick``: the first 300 samples for the predictor rows (DOP853's 20 ms horizon skipped);
the default-config rows always replay the whole 2 s bags (the x-real-time target is theirs).

Usage: python benchmarks/bench_replay.py [--quick] [--every K] [--repeat N]
       [--out benchmarks/results]
"""

import argparse
import dataclasses
import datetime
import os
import pathlib
import platform
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dynamic_predictor.replay import (load_config, load_robot, make_predictor,  # noqa: E402
                                      replay)
from dynamic_predictor.replay.batches import STEP_BATCH  # noqa: E402
from common import command_line, git_commit  # noqa: E402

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


def run_case(bag, cfg, predictor, repeat=1):
    walls, cpus = [], []
    load = os.getloadavg()[0]
    for _ in range(repeat):
        start = time.perf_counter()
        main0, all0 = time.thread_time(), time.process_time()
        res = replay(ROOT / 'bags' / bag, cfg, predictor=predictor)
        total = time.perf_counter() - start
        main = time.thread_time() - main0
        cpus.append((main, time.process_time() - all0 - main))
        walls.append(res.wall_time)
    best = walls.index(min(walls))
    median = sorted(walls)[len(walls) // 2]
    wall = min(walls)  # streaming + predictions (best run); opening the bag is `startup`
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
        'x_real_time_median': span / median if span > 0 else float('nan'),
        'bins': [h['count'] for h in res.horizon],
        'one_ms': st['one_step'].get('median', float('nan')) * 1e3,
        'hz_ms': st['horizon'].get('median', float('nan')) * 1e3,
        'one_err': max(one_err) if c['predictions_one_step'] else float('nan'),
        'hz_err': max(hz[-1]['position']['rmse']) if hz else float('nan'),
        'failed': c['failed_one_step'] + c['failed_horizon'],
        'one_step_predictions': c['predictions_one_step'], 'commands': c['commands'],
        'span': span,
        'horizon_predictions': c['predictions_horizon'],
        # CPU seconds of the best run: the main thread (reading, inputs, statistics) and the
        # others (the worker thread's predictions with overlap); the larger one bounds the
        # wall time when two cores are free
        'cpu_main': cpus[best][0], 'cpu_worker': cpus[best][1],
        'load': (load, os.getloadavg()[0]),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='first 300 samples only')
    parser.add_argument('--every', type=int, default=20)
    parser.add_argument('--repeat', type=int, default=3,
                        help='runs of each default-config case (best and median reported)')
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
        preds = [('read only', None), ('read only, commands not read', None),
                 ('harness double', ConstantVelocityTestDouble(model)),
                 ('dop853', make_predictor(model, {'name': 'dop853', 'rtol': 1e-10,
                                                   'atol': 1e-10}))]
        m = base.method
        label = (f'hop p={m.get("p")} q={m.get("q")} integrals={m.get("integrals")} '
                 f'step={m.get("step")}')
        preds.append((label, make_predictor(model, m)))
        if warm:  # one-time costs (lazy imports, typestore) out of the first measurement
            replay(ROOT / 'bags' / bag, base.replace(every=10 ** 9, max_samples=50),
                   predictor=ConstantVelocityTestDouble(model))
            warm = False
        # the default configuration's prediction settings on the bag's robot (whole bag)
        default = load_config(ROOT / 'config' / 'replay.yaml')
        dcfg = load_config(ROOT / cfg_path).replace(
            horizon=default.horizon, checkpoints=default.checkpoints, every=default.every,
            horizon_every=default.horizon_every, min_bin_samples=default.min_bin_samples,
            method=default.method)
        r = run_case(bag, dcfg, make_predictor(model, dcfg.method), repeat=args.repeat)
        r.update(bag=bag, label='default config (replay.yaml)', horizon=dcfg.horizon,
                 every=dcfg.every, horizon_every=dcfg.horizon_every)
        rows.append(r)
        print(f'{bag:16} default config: {r["x_real_time"]:.2f} x rt (median '
              f'{r["x_real_time_median"]:.2f}), bins {r["bins"]}', flush=True)
        for label, pred in preds:
            if pred is None:
                runs = [(0.001, 10 ** 9)]
            elif label.startswith('hop'):   # one step at every sample
                runs = [(0.001, 1), (0.001, args.every), (0.02, args.every)]
            elif args.quick:  # (DOP853's 20 ms horizons on the stiff bags take minutes)
                runs = [(0.001, args.every)]
            else:
                runs = [(0.001, args.every), (0.02, args.every)]
            for horizon, every in runs:
                cfg = base.replace(horizon=horizon, every=every, horizon_every=every,
                                   trace_samples=1, checkpoints=[0.001, 0.005, 0.01])
                if pred is None:  # the whole bag (replace() ignores None: set it)
                    cfg = dataclasses.replace(cfg, max_samples=None)
                if label == 'read only, commands not read':
                    cfg = cfg.replace(torque_source='zero')
                p = pred if pred is not None else ConstantVelocityTestDouble(model)
                r = run_case(bag, cfg, p)
                r.update(bag=bag, label=label, horizon=horizon, every=every,
                         horizon_every=every)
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
        f'Generated by `{command_line("bench_replay.py", args.quick)}` '
        f'on {today} (commit {git_commit()}), {platform.machine()}, Python '
        f'{platform.python_version()}, Pinocchio {pinocchio.__version__}; a shared 2-core '
        'machine (other jobs ran: wall times are noisy).',
        '',
        'Bundled bags (1 kHz joint states, 500 Hz JointTrajectory commands, '
        f'{"first 300 samples" if args.quick else "2 s"}; in quick mode DOP853 without its '
        '20 ms horizon), torque source `command` (recorded '
        'commands, held, through the actuator model). Predictions at every k-th '
        f'sample (column *every*; {args.every} by default, and every sample for a HOP '
        'one-step row): one step (to the next sample, 1 ms) and a '
        'horizon (H); with '
        'H = 1 ms the one-step prediction serves as the horizon prediction. *read only*: stream '
        'and decode, and make every command message set points (JointTrajectory: '
        '`trajectory_command`, the trajectory controller\'s semantics, per message), no '
        'prediction; *read only, commands not read*: without the command topic -- the '
        'difference is the cost of the commands. *harness double*: a constant-velocity '
        'HARNESS TEST DOUBLE (no dynamics) -- the harness\'s own cost, not a prediction '
        'result. *samples/s* counts every streamed sample; *x real time* = bag time / wall '
        'time (both without *startup*: opening the bag, building the typestore); solve '
        'times are medians per prediction '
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
        if r['label'].startswith('default'):
            continue
        if r['label'].startswith('read only'):  # (its prediction at sample 0: no result)
            lines.append(f'| {r["bag"]} | {r["label"]} | - | - | {r["samples_per_s"]:.0f} | - | '
                         f'{r["x_real_time"]:.3g} | - | - | - | - | - | {r["startup"]:.2f} |')
            continue
        lines.append(
            f'| {r["bag"]} | {r["label"]} | {r["every"]} | {r["horizon"] * 1e3:.0f} | '
            f'{r["samples_per_s"]:.0f} | {r["predictions_per_s"]:.1f} | '
            f'{r["x_real_time"]:.3g} | {r["one_ms"]:.3g} | {r["hz_ms"]:.3g} | '
            f'{r["one_err"]:.2e} | {r["hz_err"]:.2e} | {r["failed"]} | {r["startup"]:.2f} |')
    defaults = [r for r in rows if r['label'].startswith('default')]
    if defaults:
        d0 = defaults[0]
        lines += [
            '',
            '## The default configuration',
            '',
            f'`config/replay.yaml`\'s prediction settings (HOP, a one step at every sample, a '
            f'{d0["horizon"] * 1e3:.0f} ms horizon at every {d0["horizon_every"]}th, lead '
            'bins centred on 2, 5, 10, 20, 50 ms) on the whole 2 s bag at 1 kHz, the robot '
            f'model of the bag\'s config; best and median of {args.repeat} runs. '
            '*comparisons per lead bin*: every recorded sample within a horizon is compared.',
            '',
            '*CPU*: CPU seconds of the best run in the main thread (reading, decoding, inputs, '
            'statistics) and in the worker thread (the predictions, with `overlap`); bag time '
            'over the larger one is the x real time two free cores would allow. *load*: the '
            '1-minute load average before and after the runs (2 cores).',
            '',
            '| bag | x real time (best) | x real time (median) | CPU main / worker [s] | '
            'bound: x real time on 2 free cores | load | one-step predictions | '
            'horizon predictions | comparisons per lead bin | max one-step pos. error | '
            'RMS pos. error at H |',
            '|---|---|---|---|---|---|---|---|---|---|---|',
        ]
        for r in defaults:
            lines.append(
                f'| {r["bag"]} | {r["x_real_time"]:.2f} | {r["x_real_time_median"]:.2f} | '
                f'{r["cpu_main"]:.3f} / {r["cpu_worker"]:.3f} | '
                f'{r["span"] / max(r["cpu_main"], r["cpu_worker"]):.1f} | '
                f'{r["load"][0]:.1f} / {r["load"][1]:.1f} | '
                f'{r["one_step_predictions"]} | {r["horizon_predictions"]} | '
                f'{", ".join(str(b) for b in r["bins"])} | {r["one_err"]:.2e} | '
                f'{r["hz_err"]:.2e} |')
        met = all(r['x_real_time'] >= 5 for r in defaults)
        lines += ['', 'Target: >= 5x real time with the default configuration on a 2 s 1 kHz '
                  'ur5 and solo12 bag: ' + ', '.join(f'{r["bag"]} {r["x_real_time"]:.2f}x'
                                                     for r in defaults)
                  + f' (best run): **{"met" if met else "missed"}**.']
        reads = {r['bag']: r for r in rows if r['label'] == 'read only'}
        bare = {r['bag']: r for r in rows if r['label'] == 'read only, commands not read'}
        parts = []
        for r in defaults:
            if r['bag'] in reads and r['bag'] in bare:
                cmd = reads[r['bag']]['wall'] - bare[r['bag']]['wall']
                n = reads[r['bag']]['commands']
                parts.append(f'{r["bag"]} {r["wall"]:.2f} s, of which turning the {n} '
                             f'JointTrajectory messages into set points {cmd:.2f} s '
                             f'({1e3 * cmd / n:.2f} ms per message)')
        if parts:
            lines += ['', 'Where the time goes (wall time of the default-configuration replay, '
                      'from the read-only rows of the same run): ' + '; '.join(parts) + '.']
    lines += [
        '',
        'The bundled bags\' plant held each 500 Hz command for 2 ms, as the replay does: the '
        'errors are the predictors\' own (DOP853 at rtol = atol = 1e-10 here; at 1e-12 it '
        'agrees with such recordings to ~1e-14 rad / 1e-11 rad/s per step, '
        '`test/replay/test_replay_correctness.py`).',
        '',
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / 'replay.md'
    path.write_text('\n'.join(lines))
    print(f'wrote {path}')


if __name__ == '__main__':
    main()
