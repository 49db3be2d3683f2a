# SPDX-License-Identifier: Apache-2.0
"""The ``dynamic-predictor`` command line (console script; also ``python -m``).

Subcommands:

* ``replay BAG`` -- offline replay of a recorded bag (:func:`dynamic_predictor.replay.replay`):
  predictions along the bag compared with the recording; writes ``summary.json`` and a bag of
  the predicted topics into ``--out``, PNG figures with ``--plot``.
* ``demo`` -- the demonstration of :mod:`dynamic_predictor.demo` (arguments passed through).

Layers: the parser (:func:`build_parser`), the glue (:func:`run_replay`: output directory,
sink, summary, plots, progress bar) and the pure function
:func:`dynamic_predictor.replay.replay` that returns a result object.
"""

import argparse
from pathlib import Path
import shutil
import sys

__all__ = ['build_parser', 'main', 'run_replay']

EXIT_OK = 0
EXIT_ERROR = 1        # unusable input: nothing replayed
EXIT_INCOMPLETE = 3   # the bag was damaged: results of the part before the damage written


def _config_dir():
    return Path(__file__).resolve().parents[1] / 'config'


def build_parser():
    """Return the argparse parser of ``dynamic-predictor``."""
    parser = argparse.ArgumentParser(
        prog='dynamic-predictor',
        description='Hermite-Obreshkov-Pade dynamic predictor for legged robots: tools.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)

    rp = sub.add_parser(
        'replay', help='replay a recorded bag and measure the prediction error',
        description='Stream a bag (MCAP file or rosbag2 directory), predict one step and a '
                    'horizon ahead at every (k-th) joint-state sample with the recorded inputs '
                    '(zero-order hold), and compare with the recorded states.')
    rp.add_argument('bag', type=Path, help='MCAP file or rosbag2 directory')
    g = rp.add_argument_group('configuration')
    g.add_argument('--config', type=Path, default=None,
                   help='replay YAML (see config/replay*.yaml); command-line options override '
                        'it (default: config/replay.yaml)')
    g.add_argument('--robot', default=None,
                   help='robot config name, robot YAML or URDF path (overrides the config)')
    g.add_argument('--method', default=None,
                   help='predictor name: hop, dop853, radau (overrides method.name; other '
                        'method parameters of the config are kept when the name is unchanged)')
    g = rp.add_argument_group('prediction')
    g.add_argument('--horizon', type=float, default=None, metavar='S',
                   help='horizon of the long prediction in seconds')
    g.add_argument('--every', type=int, default=None, metavar='K',
                   help='predict at every K-th sample only')
    g.add_argument('--torque-source', choices=('command', 'effort', 'zero'), default=None,
                   help='inputs applied: commands through the actuator model, the recorded '
                        'joint-state effort (held over each sample interval) or none')
    g.add_argument('--max-samples', type=int, default=None, metavar='N',
                   help='stop after N joint-state samples')
    g = rp.add_argument_group('topics')
    g.add_argument('--joint-states-topic', default=None, metavar='TOPIC')
    g.add_argument('--command-topic', default=None, metavar='TOPIC',
                   help='trajectory_msgs/JointTrajectory or '
                        'dynamic_predictor_interfaces/JointCommand')
    g.add_argument('--odom-topic', default=None, metavar='TOPIC',
                   help='nav_msgs/Odometry of the floating base')
    g = rp.add_argument_group('output')
    g.add_argument('--out', type=Path, default=None, metavar='DIR',
                   help='output directory (summary.json, predictions/ bag, plots/)')
    g.add_argument('--force', action='store_true', help='overwrite an existing --out')
    g.add_argument('--plot', action='store_true', help='write PNG figures into DIR/plots')
    g.add_argument('--no-bag', action='store_true', help='do not write the predictions bag')
    g.add_argument('--quiet', action='store_true', help='no progress bar, no report')
    rp.set_defaults(func=run_replay)

    # 'demo' is dispatched by main() before parsing (all its arguments are the demo's own);
    # registered here for the help text
    sub.add_parser('demo', help='run the demonstration (options: demo --help)',
                   add_help=False)
    return parser


def _run_demo(argv):
    from dynamic_predictor import demo

    return demo.main(list(argv))


def _load(args):
    from dynamic_predictor.replay import load_config

    path = args.config
    if path is None:
        default = _config_dir() / 'replay.yaml'
        path = default if default.is_file() else None
    cfg = load_config(path)
    topics = {k: v for k, v in (('joint_states', args.joint_states_topic),
                                ('command', args.command_topic),
                                ('odom', args.odom_topic)) if v}
    method = None
    if args.method:
        same = str(cfg.method.get('name', '')).lower() == args.method.lower()
        method = dict(cfg.method) if same else {'name': args.method}
    return cfg.replace(robot=args.robot, method=method, horizon=args.horizon,
                       every=args.every, torque_source=args.torque_source,
                       max_samples=args.max_samples, topics=topics or None)


def _report(result, stream):
    one = result.one_step
    c = result.counts
    print(f'{result.robot} | {result.predictor} | torque: {result.torque_source}', file=stream)
    print(f'samples {c["samples"]}, one-step predictions {c["predictions_one_step"]} '
          f'(failed {c["failed_one_step"]}), horizon predictions {c["predictions_horizon"]} '
          f'(failed {c["failed_horizon"]})', file=stream)
    if one['position']['count']:
        print(f'one step: max |position error| {max(one["position"]["max_abs"]):.3e}, '
              f'max |velocity error| {max(one["velocity"]["max_abs"]):.3e}', file=stream)
    for h in result.horizon:
        if h['position']['count']:
            print(f'lead {h["mean_lead"]:.4f} s: max RMS position error '
                  f'{max(h["position"]["rmse"]):.3e}, velocity {max(h["velocity"]["rmse"]):.3e}',
                  file=stream)
    print(f'{result.samples_per_second:.0f} samples/s, {result.real_time_factor:.3g} x real '
          'time', file=stream)
    for w in result.warnings:
        print(f'warning: {w}', file=stream)


def run_replay(args):
    """Glue of ``replay``: config, output directory, sink, summary, plots; return exit code."""
    from dynamic_predictor.replay import (BagError, PredictorUnavailable, ReplayInputError,
                                          load_robot, make_predictor, replay)
    from dynamic_predictor.replay.outputs import (PredictionBagSink, ProgressBar, make_plots,
                                                  write_summary)

    try:
        cfg = _load(args)
    except (OSError, ValueError) as err:
        print(f'dynamic-predictor replay: bad configuration: {err}', file=sys.stderr)
        return EXIT_ERROR
    out = args.out
    if out is not None and out.exists():
        if not args.force:
            print(f'dynamic-predictor replay: {out} exists; use --force to overwrite',
                  file=sys.stderr)
            return EXIT_ERROR
    if args.plot and out is None:
        print('dynamic-predictor replay: --plot needs --out', file=sys.stderr)
        return EXIT_ERROR
    try:
        model = load_robot(cfg)
        predictor = make_predictor(model, cfg.method)
    except (PredictorUnavailable, ValueError, OSError) as err:
        print(f'dynamic-predictor replay: {err}', file=sys.stderr)
        return EXIT_ERROR
    if out is not None:
        if out.exists():
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        out.mkdir(parents=True)
    sink = None
    if out is not None and not args.no_bag:
        sink = PredictionBagSink(out / 'predictions', model)
    progress = None if args.quiet else ProgressBar()
    try:
        result = replay(args.bag, cfg, predictor=predictor, sink=sink, progress=progress)
    except (BagError, ReplayInputError) as err:
        print(f'dynamic-predictor replay: {err}', file=sys.stderr)
        return EXIT_ERROR
    finally:
        if sink is not None:
            sink.close()
    if out is not None:
        extra = {'outputs': {'summary': 'summary.json'}}
        if sink is not None:
            extra['outputs']['predictions_bag'] = 'predictions'
            extra['outputs']['predicted_messages'] = sink.counts
        if args.plot:
            paths = make_plots(result, out / 'plots')
            extra['outputs']['plots'] = [str(p.relative_to(out)) for p in paths]
        write_summary(out / 'summary.json', result, extra)
    if not args.quiet:
        _report(result, sys.stdout)
    if not result.complete:
        print(f'dynamic-predictor replay: the bag is damaged ({result.error}); the results '
              'cover only the part read before the damage', file=sys.stderr)
        return EXIT_INCOMPLETE
    return EXIT_OK


def main(argv=None):
    """Entry point of the ``dynamic-predictor`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == 'demo':
        return _run_demo(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == '__main__':
    sys.exit(main())
