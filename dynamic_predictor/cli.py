# SPDX-License-Identifier: Apache-2.0
"""The ``dynamic-predictor`` command line (console script; also ``python -m``).

Subcommands:

* ``replay BAG`` -- offline replay of a recorded bag (:func:`dynamic_predictor.replay.replay`):
  predictions along the bag compared with the recording; writes ``summary.json`` and a bag of
  the predicted topics into ``--out``, PNG figures with ``--plot``.
* ``fleet BAGS... --out DIR`` -- every bag of a fleet replayed on a Dask cluster
  (:func:`dynamic_predictor.fleet.run_fleet`): per-bag summaries, ``fleet.json`` and
  ``fleet.md`` with the statistics merged per robot and lead, ``--plot`` figures,
  ``--compare`` with another run.
* ``demo`` -- the demonstration of :mod:`dynamic_predictor.demo` (arguments passed through).

Layers: the parser (:func:`build_parser`), the glue (:func:`run_replay`: output directory,
sink, summary, plots, progress bar) and the pure function
:func:`dynamic_predictor.replay.replay` that returns a result object.
"""

import argparse
from pathlib import Path
import shutil
import sys

__all__ = ['build_parser', 'main', 'run_fleet', 'run_replay']

EXIT_OK = 0
EXIT_ERROR = 1        # unusable input: nothing replayed (no usable sample: summary written)
EXIT_INCOMPLETE = 3   # the bag was damaged: results of what could be read written


def _config_dir():
    return Path(__file__).resolve().parents[1] / 'config'


def _add_replay_options(parser):
    """Add the replay's configuration, prediction and topic options (replay and fleet)."""
    g = parser.add_argument_group('configuration')
    g.add_argument('--config', type=Path, default=None,
                   help='replay YAML (see config/replay*.yaml); command-line options override '
                        'it (default: config/replay.yaml)')
    g.add_argument('--robot', default=None,
                   help='robot config name, robot YAML or URDF path, or auto: from the bag\'s '
                        '/robot_description, else the bundled robot whose joints the bag '
                        'names (overrides the config; default of config/replay.yaml: auto)')
    g.add_argument('--floating-base', choices=('auto', 'true', 'false'), default=None,
                   help='for a URDF path or /robot_description: auto -- floating when the '
                        'bag carries the base pose (odometry or /tf)')
    g.add_argument('--method', default=None,
                   help='predictor name: hop, dop853, radau (overrides method.name; other '
                        'method parameters of the config are kept when the name is unchanged)')
    g = parser.add_argument_group('prediction')
    g.add_argument('--horizon', type=float, default=None, metavar='S',
                   help='horizon of the long prediction in seconds')
    g.add_argument('--every', type=int, default=None, metavar='K',
                   help='one-step prediction at every K-th sample')
    g.add_argument('--horizon-every', type=int, default=None, metavar='M',
                   help='horizon prediction at every M-th sample')
    g.add_argument('--torque-source', choices=('command', 'effort', 'zero'), default=None,
                   help='inputs applied: commands through the actuator model, the recorded '
                        'joint-state effort (held over each sample interval) or none')
    g.add_argument('--hold', choices=('zero', 'first_order'), default=None,
                   help='recorded inputs between their samples: held (zero) or linear to the '
                        'next sample (first_order: for plants that followed continuous set '
                        'points)')
    g.add_argument('--trajectory-mode', choices=('interpolate', 'hold'), default=None,
                   help='JointTrajectory commands as joint_trajectory_controller executes '
                        'them: its splines (interpolate) or each point held')
    g.add_argument('--command-joints', default=None, metavar='J1,J2,...',
                   help='joint order of std_msgs/Float64MultiArray effort commands '
                        '(ros2_control forward controllers), or "model"')
    g.add_argument('--controllers', default=None, metavar='YAML',
                   help='ros2_control parameters file: the joints of the controller whose '
                        '/<controller>/commands is the command topic')
    g.add_argument('--base-pose', choices=('auto', 'odom', 'tf'), default=None,
                   help='floating-base pose: nav_msgs/Odometry, /tf (twist derived), or auto')
    g.add_argument('--tf-frames', default=None, metavar='PARENT[,CHILD]',
                   help='the /tf transform of the base (default odom and the model\'s root '
                        'link)')
    g.add_argument('--reorder-window', type=int, default=None, metavar='N',
                   help='joint-state samples a message may be logged late and still be put '
                        'in stamp order (0: none)')
    g.add_argument('--min-bin-samples', type=int, default=None, metavar='N',
                   help='flag lead bins with fewer comparisons')
    g.add_argument('--max-samples', type=int, default=None, metavar='N',
                   help='stop after N joint-state samples')
    g = parser.add_argument_group('topics')
    g.add_argument('--joint-states-topic', default=None, metavar='TOPIC')
    g.add_argument('--command-topic', default=None, metavar='TOPIC',
                   help='trajectory_msgs/JointTrajectory or '
                        'dynamic_predictor_interfaces/JointCommand')
    g.add_argument('--odom-topic', default=None, metavar='TOPIC',
                   help='nav_msgs/Odometry of the floating base')
    g.add_argument('--tf-topic', default=None, metavar='TOPIC',
                   help='tf2_msgs/TFMessage with the floating base\'s transform')


def build_parser():
    """Return the argparse parser of ``dynamic-predictor``."""
    parser = argparse.ArgumentParser(
        prog='dynamic-predictor',
        description='Hermite-Obreshkov-Pade dynamic predictor for legged robots: tools.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)

    rp = sub.add_parser(
        'replay', help='replay a recorded bag and measure the prediction error',
        description='Stream a bag (MCAP file or rosbag2 directory), predict one step ahead at '
                    'every (k-th) joint-state sample and a horizon ahead at every m-th, with '
                    'the recorded inputs, and compare with the recorded states at the recorded '
                    'sample times.')
    rp.add_argument('bag', type=Path, help='MCAP file or rosbag2 directory')
    _add_replay_options(rp)
    g = rp.add_argument_group('output')
    g.add_argument('--out', type=Path, default=None, metavar='DIR',
                   help='output directory (summary.json, predictions/ bag, plots/)')
    g.add_argument('--force', action='store_true', help='overwrite an existing --out')
    g.add_argument('--plot', action='store_true', help='write PNG figures into DIR/plots')
    g.add_argument('--no-bag', action='store_true', help='do not write the predictions bag')
    g.add_argument('--quiet', action='store_true', help='no progress bar, no report')
    rp.set_defaults(func=run_replay)

    fp = sub.add_parser(
        'fleet', help='replay every bag of a fleet on a Dask cluster; report per robot and lead',
        description='Replay every bag (MCAP files, rosbag2 directories, directories searched '
                    'recursively, globs) with one configuration -- each bag\'s robot resolved '
                    'as replay does -- one Dask task per bag, on a LocalCluster of --workers '
                    'processes (one thread each) or the scheduler at --scheduler. Writes '
                    'DIR/bags/<name>/summary.json per bag, DIR/fleet.json and DIR/fleet.md '
                    '(per-bag rows, statistics merged per robot and lead), figures with --plot. '
                    'A rerun skips the bags whose summary matches the configuration and the '
                    'bag\'s size and mtime.')
    fp.add_argument('bags', nargs='*', metavar='BAGS',
                    help='bags, directories (searched recursively) or globs; none with '
                         '--compare: compare the report already in DIR')
    _add_replay_options(fp)
    g = fp.add_argument_group('cluster')
    g.add_argument('--workers', type=int, default=None, metavar='N',
                   help='LocalCluster worker processes, one thread each (default: the number '
                        'of CPUs)')
    g.add_argument('--scheduler', default=None, metavar='ADDRESS',
                   help='the address of a running Dask scheduler (e.g. tcp://host:8786) '
                        'instead of a LocalCluster: its workers need dynamic_predictor and its '
                        'requirements installed, and the bags and DIR at the same paths')
    g.add_argument('--overlap', action='store_true',
                   help="keep the replay's own worker thread in each task (config overlap; "
                        'off in a fleet by default: one thread per worker process; the same '
                        'results)')
    g.add_argument('--memory-limit', default=None, metavar='BYTES',
                   help='memory limit of each LocalCluster worker, e.g. 4GiB (the nanny '
                        'restarts a worker above it and Dask retries its task; default 4GiB)')
    g = fp.add_argument_group('output')
    g.add_argument('--out', type=Path, required=True, metavar='DIR',
                   help='output directory (fleet.json, fleet.md, bags/<name>/, plots/)')
    g.add_argument('--force', action='store_true',
                   help='replay every bag, also those an earlier run in DIR did')
    g.add_argument('--plot', action='store_true',
                   help='fleet figures into DIR/plots (error vs lead per robot, the worst '
                        'bags, the distribution of actual / estimated error)')
    g.add_argument('--bag-plots', action='store_true',
                   help="each bag's replay figures into DIR/bags/<name>/plots")
    g.add_argument('--predictions', action='store_true',
                   help="each bag's predicted topics into DIR/bags/<name>/predictions")
    g.add_argument('--compare', type=Path, default=None, metavar='OTHER_DIR',
                   help='compare with the fleet report in OTHER_DIR (another configuration or '
                        'version), per robot and lead: DIR/compare.md and compare.json')
    g.add_argument('--quiet', action='store_true', help='no progress bar, no report')
    fp.set_defaults(func=run_fleet)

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
                                ('odom', args.odom_topic), ('tf', args.tf_topic)) if v}
    method = None
    if args.method:
        same = str(cfg.method.get('name', '')).lower() == args.method.lower()
        method = dict(cfg.method) if same else {'name': args.method}
    frames = None
    if args.tf_frames:
        parts = [x.strip() for x in args.tf_frames.split(',')]
        frames = {'parent': parts[0]}
        if len(parts) > 1 and parts[1]:
            frames['child'] = parts[1]
    trajectory = None if args.trajectory_mode is None else {'mode': args.trajectory_mode}
    floating = None if args.floating_base is None else (
        args.floating_base if args.floating_base == 'auto' else args.floating_base == 'true')
    return cfg.replace(robot=args.robot, method=method, horizon=args.horizon,
                       every=args.every, horizon_every=args.horizon_every,
                       torque_source=args.torque_source, max_samples=args.max_samples,
                       topics=topics or None, hold=args.hold, floating_base=floating,
                       command_joints=args.command_joints, controllers=args.controllers,
                       base_pose=args.base_pose, tf_frames=frames,
                       reorder_window=args.reorder_window, trajectory=trajectory,
                       min_bin_samples=args.min_bin_samples)


LEGEND = ('errors are predicted minus recorded at the recorded sample times (position: '
          'pin.difference, rad or m; velocity: rad/s or m/s); a lead bin holds every '
          'comparison whose lead (time since the prediction start) lies in its range; '
          'calibration ratio = actual / estimated error (<= 1: the estimate bounds the error) '
          'of the comparisons whose actual error is above the calibration floor')


def _report(result, stream):
    one = result.one_step
    c = result.counts

    def out(text):
        print(text, file=stream)

    inputs = ', '.join(f'{k}: {v}' for k, v in result.inputs.items() if k != 'trajectory')
    out(f'{result.robot_source.get("note", result.robot)} | {result.predictor}')
    out(f'inputs: {inputs}')
    out(f'samples {c["samples"]} of {c["joint_states"]} joint states, one-step predictions '
        f'{c["predictions_one_step"]} (failed {c["failed_one_step"]}), horizon predictions '
        f'{c["predictions_horizon"]} (failed {c["failed_horizon"]})')
    if not result.usable:
        out(f'NOT USABLE: {result.reason}')
    out(LEGEND)
    if one['position']['count']:
        out(f'one step (mean lead {one["mean_lead"] * 1e3:.3g} ms, {one["position"]["count"]} '
            f'predictions): max |position error| {max(one["position"]["max_abs"]):.3e}, '
            f'max |velocity error| {max(one["velocity"]["max_abs"]):.3e}')
    for h in result.horizon:
        lo, hi = (x * 1e3 for x in h['lead_range'])
        head = (f'lead bin {h["checkpoint"] * 1e3:g} ms ({lo:.3g}, {hi:.3g}] ms: '
                f'{h["count"]} comparisons')
        if h['count']:
            out(f'{head}, mean lead {h["mean_lead"] * 1e3:.3g} ms: max RMS position error '
                f'{max(h["position"]["rmse"]):.3e}, velocity {max(h["velocity"]["rmse"]):.3e}'
                + (' (too few)' if h['too_few'] else ''))
        elif result.counts['predictions_horizon']:
            out(f'{head} (empty)')
    if result.calibrated:
        for label, cal in [('one step', one['calibration'])] + [
                (f'lead bin {h["checkpoint"] * 1e3:g} ms', h['calibration'])
                for h in result.horizon]:
            q = cal['position']
            below = (f'{q["below_floor"]} at or below the floor {q["floor"]:.0e} not judged'
                     if q.get('below_floor') else '')
            if q['count']:
                out(f'calibration {label}: position error / estimate median '
                    f'{q["ratio_median"]:.2g}, p95 {q["ratio_p95"]:.2g}, max '
                    f'{q["ratio_max"]:.2g}, underestimated '
                    f'{100 * q["fraction_underestimated"]:.1f} % of {q["count"]} judged'
                    + (f'; {below}' if below else ''))
            elif below:
                out(f'calibration {label}: nothing judged, {below} (the recording cannot '
                    'resolve such errors)')
    elif c['predictions_one_step'] or c['predictions_horizon']:
        out('calibration: none (the predictions carry no error estimate)')
    out(f'{result.samples_per_second:.0f} samples/s, {result.real_time_factor:.3g} x real time')
    nonzero = [f'{k} {v}' for k, v in c.items() if v and k not in (
        'messages', 'joint_states', 'samples', 'predictions_one_step', 'predictions_horizon',
        'failed_one_step', 'failed_horizon')]
    if nonzero:
        out('counters: ' + ', '.join(nonzero))
    for w in result.warnings:
        out(f'warning: {w}')


def run_replay(args):
    """Glue of ``replay``: config, output directory, sink, summary, plots; return exit code."""
    from dynamic_predictor.replay import (BagError, make_predictor, prepare, replay,
                                          ReplayInputError)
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
        _, model, choice = prepare(args.bag, cfg)
        predictor = make_predictor(model, cfg.method)
    except (BagError, ReplayInputError) as err:
        print(f'dynamic-predictor replay: {err}', file=sys.stderr)
        return EXIT_ERROR
    except (ValueError, OSError, ImportError) as err:  # (ImportError: the predictor missing)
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
        result = replay(args.bag, cfg, predictor=predictor, sink=sink, progress=progress,
                        robot_choice=choice)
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
    if not result.usable:
        print(f'dynamic-predictor replay: {result.reason}', file=sys.stderr)
        return EXIT_ERROR
    if not result.complete:
        print(f'dynamic-predictor replay: the bag is damaged ({result.error}); the results '
              'cover what could be read (counters in the summary)', file=sys.stderr)
        return EXIT_INCOMPLETE
    return EXIT_OK


def run_fleet(args):
    """Glue of ``fleet``: config, cluster, run, report, figures, comparison; return exit code.

    Exit codes: 0 every bag replayed completely, 3 the report is written but some bags had
    problems (damaged, unreadable, failed: listed in fleet.md), 1 nothing could be done.
    """
    from dynamic_predictor import fleet

    prog = 'dynamic-predictor fleet'
    if args.scheduler and (args.workers is not None or args.memory_limit is not None):
        print(f'{prog}: --workers and --memory-limit are for the LocalCluster, not for '
              '--scheduler', file=sys.stderr)
        return EXIT_ERROR
    if args.workers is not None and args.workers < 1:
        print(f'{prog}: --workers must be >= 1', file=sys.stderr)
        return EXIT_ERROR
    old = None
    if args.compare is not None:
        try:
            old = fleet.load(args.compare)
        except (OSError, ValueError) as err:
            print(f'{prog}: --compare: {err}', file=sys.stderr)
            return EXIT_ERROR
    if not args.bags:
        if old is None:
            print(f'{prog}: name the bags (or --compare OTHER_DIR to compare the report in '
                  '--out)', file=sys.stderr)
            return EXIT_ERROR
        try:
            body = fleet.load(args.out)
        except (OSError, ValueError) as err:
            print(f'{prog}: {err}', file=sys.stderr)
            return EXIT_ERROR
        cmp = fleet.write_comparison(body, old, args.out)
        if not args.quiet:
            print(fleet.report.compare_markdown(cmp), end='')
        return EXIT_OK
    try:
        cfg = _load(args)
    except (OSError, ValueError) as err:
        print(f'{prog}: bad configuration: {err}', file=sys.stderr)
        return EXIT_ERROR
    progress = None if args.quiet else fleet.FleetProgress()
    try:
        result = fleet.run_fleet(
            args.bags, cfg, args.out, cluster=args.scheduler, workers=args.workers,
            memory_limit=args.memory_limit or fleet.DEFAULT_MEMORY_LIMIT, force=args.force,
            predictions=args.predictions, bag_plots=args.bag_plots, overlap=args.overlap,
            progress=progress)
    except fleet.FleetError as err:
        print(f'{prog}: {err}', file=sys.stderr)
        return EXIT_ERROR
    _, mpath, body = fleet.write_report(result)
    if args.plot:
        fleet.make_plots(result, Path(result.out) / 'plots')
    cmp = fleet.write_comparison(body, old, result.out) if old is not None else None
    if not args.quiet:
        print(mpath.read_text(), end='')
        if cmp is not None:
            print(fleet.report.compare_markdown(cmp), end='')
    if result.problems or result.missing:
        print(f'{prog}: {len(result.problems)} of {len(result.rows)} bags not replayed '
              'completely' + (f', {len(result.missing)} inputs named no bag' if result.missing
                              else '') + f' (listed in {mpath})', file=sys.stderr)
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
