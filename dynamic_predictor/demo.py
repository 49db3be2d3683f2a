# SPDX-License-Identifier: Apache-2.0
"""``dynamic-predictor demo``: the main job on the bundled default.

Replays the bundled bag ``bags/ur5_stiff_pd`` (a UR5 with stiff joint springs and PD actuators
following a commanded trajectory, recorded from MuJoCo at 1 kHz; the simulated robot held each
500 Hz command until the next, as the replay does, so the inputs are exactly those of the
recording) through the HOP predictor, compares every prediction with what the simulated robot
did, prints the error table (and, when the predictions carry error estimates, how well the
estimates bound the errors) and writes ``summary.json``, the predictions bag and PNG figures
into ``--out`` (default ``demo_out``).
"""

import argparse
import json
from pathlib import Path
import sys

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BAG = ROOT / 'bags' / 'ur5_stiff_pd'
DEFAULT_CONFIG = ROOT / 'config' / 'replay_ur5_stiff_pd.yaml'


def robot_summary(model):
    """Return a printable summary of a RobotModel (springs and actuator gains per joint)."""
    pm = model.pin_model
    mass = sum(inertia.mass for inertia in pm.inertias)
    lines = [f'robot {model.name}: nq={model.nq} nv={model.nv} '
             f'floating_base={model.floating_base} total mass={mass:.3f} kg',
             f'  {"joint":<24}{"spring k":>12}{"damper d":>10}{"kp":>10}{"kd":>8}']
    for j in model.joints:
        i = j.idx_v
        lines.append(f'  {j.name:<24}{model.stiffness[i]:>12.4g}{model.damping[i]:>10.4g}'
                     f'{model.kp[i]:>10.4g}{model.kd[i]:>8.4g}')
    return '\n'.join(lines)


ERROR_LEGEND = ('each cell: RMS / max over all comparisons in the lead bin of |predicted - '
                'recorded| joint position (rad), the prediction started from the recorded '
                'state with the recorded inputs, compared at the recorded sample times')
CALIBRATION_LEGEND = ('each row: actual / estimated error of the predictions in the lead bin '
                      '(max-norm over the joints; <= 1: the estimate bounds the error): '
                      'median, p95, max, and the share of comparisons underestimated, over '
                      'the comparisons whose actual error is above the calibration floor '
                      '(below it the recording cannot resolve the error: counted, not judged)')


def error_table(summary):
    """Return the per-joint error table (RMSE / max position error per lead bin) of a summary.

    The column heads are the lead bins' checkpoints (their comparisons' mean lead may differ
    a little: every recorded sample in the bin is compared).
    """
    names = summary['coordinates']
    leads = [h for h in summary['horizon'] if h['position']['count']]
    header = f'  {"joint":<24}' + ''.join(f'{"lead " + format(h["checkpoint"] * 1e3, "g"):>18}'
                                           for h in leads)
    unit = f'  {"(rad: rmse / max)":<24}' + ''.join(f'{"ms":>18}' for _ in leads)
    rows = [header, unit]
    for i, name in enumerate(names):
        cells = ''.join(f'{h["position"]["rmse"][i]:>9.1e}/{h["position"]["max_abs"][i]:<8.1e}'
                        for h in leads)
        rows.append(f'  {name:<24}{cells}')
    counts = ''.join(f'{h["count"]:>18}' for h in leads)
    rows.append(f'  {"(comparisons)":<24}{counts}')
    return '\n'.join(rows)


def calibration_table(summary):
    """Return the calibration table (position error / estimate per lead bin) or None.

    None when the predictions carried no error estimate.
    """
    rows = []
    entries = [('one step', summary['one_step'])] + [
        (f'lead {h["checkpoint"] * 1e3:g} ms', h) for h in summary['horizon']]
    for label, h in entries:
        c = h['calibration']['position']
        below = c.get('below_floor', 0)
        if c['count']:
            rows.append(f'  {label:<14}{c["ratio_median"]:>10.2g}{c["ratio_p95"]:>10.2g}'
                        f'{c["ratio_max"]:>10.2g}{100 * c["fraction_underestimated"]:>14.1f} %'
                        f'{c["count"]:>10}{below:>13}')
        elif below:
            rows.append(f'  {label:<14}{"-":>10}{"-":>10}{"-":>10}{"-":>16}{0:>10}{below:>13}')
    if not rows:
        return None
    head = (f'  {"":<14}{"median":>10}{"p95":>10}{"max":>10}{"underestimated":>16}'
            f'{"judged":>10}{"below floor":>13}')
    return '\n'.join([head] + rows)


def main(argv=None):
    """Run the demo; return the process exit status."""
    parser = argparse.ArgumentParser(prog='dynamic-predictor demo', description=__doc__)
    parser.add_argument('--bag', type=Path, default=DEFAULT_BAG)
    parser.add_argument('--config', type=Path, default=DEFAULT_CONFIG)
    parser.add_argument('--out', type=Path, default=Path('demo_out'))
    parser.add_argument('--every', type=int, default=None,
                        help='predict at every K-th sample (default: the config)')
    parser.add_argument('--max-samples', type=int, default=None,
                        help='replay the first N joint-state samples only (default: all)')
    args = parser.parse_args(argv)
    from dynamic_predictor import cli
    from dynamic_predictor.replay import load_config, load_robot

    model = load_robot(load_config(args.config))
    print(robot_summary(model))
    print(f'replaying {args.bag} with {args.config} ...', flush=True)
    replay_args = ['replay', str(args.bag), '--config', str(args.config), '--out',
                   str(args.out), '--force', '--plot']
    if args.every:
        replay_args += ['--every', str(args.every)]
    if args.max_samples:
        replay_args += ['--max-samples', str(args.max_samples)]
    status = cli.main(replay_args)
    summary_path = args.out / 'summary.json'
    if not summary_path.exists():
        return status or 1
    summary = json.loads(summary_path.read_text())
    print('\nposition error of the predictions against the recording, per joint and lead bin')
    print(f'({ERROR_LEGEND}):')
    print(error_table(summary))
    table = calibration_table(summary)
    if table is None:
        print('\nerror estimates: none (the predictions carry no error estimate)')
    else:
        print(f'\nerror estimate calibration ({CALIBRATION_LEGEND}):')
        print(table)
    solve = summary['solve_time']
    print(f'\nsolve time per prediction: one step {solve["one_step"]["median"] * 1e3:.2f} ms, '
          f'{summary["config"]["horizon"] * 1e3:.0f} ms horizon '
          f'{solve["horizon"]["median"] * 1e3:.2f} ms (medians); the replay ran at '
          f'{summary["real_time_factor"]:.2g}x real time')
    print(f'outputs in {args.out}/: summary.json, predictions/ (MCAP), plots/*.png')
    return status


if __name__ == '__main__':
    sys.exit(main())
