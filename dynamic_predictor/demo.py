# SPDX-License-Identifier: Apache-2.0
"""``dynamic-predictor demo``: the main job on the bundled default.

Replays the bundled bag ``bags/ur5_stiff_pd`` (a UR5 with stiff joint springs and PD actuators
following a commanded trajectory, recorded from MuJoCo at 1 kHz) through the HOP predictor,
compares every prediction with what the simulated robot did, prints the error table and writes
``summary.json``, the predictions bag and PNG figures into ``--out`` (default ``demo_out``).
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


def error_table(summary):
    """Return the per-joint error table (RMSE / max position error per lead) of a summary."""
    names = summary['coordinates']
    leads = [h for h in summary['horizon'] if h['position']['count']]
    header = f'  {"joint":<24}' + ''.join(f'{"lead " + format(h["mean_lead"] * 1e3, ".0f"):>18}'
                                           for h in leads)
    unit = f'  {"(rad: rmse / max)":<24}' + ''.join(f'{"ms":>18}' for _ in leads)
    rows = [header, unit]
    for i, name in enumerate(names):
        cells = ''.join(f'{h["position"]["rmse"][i]:>9.1e}/{h["position"]["max_abs"][i]:<8.1e}'
                        for h in leads)
        rows.append(f'  {name:<24}{cells}')
    return '\n'.join(rows)


def main(argv=None):
    """Run the demo; return the process exit status."""
    parser = argparse.ArgumentParser(prog='dynamic-predictor demo', description=__doc__)
    parser.add_argument('--bag', type=Path, default=DEFAULT_BAG)
    parser.add_argument('--config', type=Path, default=DEFAULT_CONFIG)
    parser.add_argument('--out', type=Path, default=Path('demo_out'))
    parser.add_argument('--every', type=int, default=None,
                        help='predict at every K-th sample (default: the config)')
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
    status = cli.main(replay_args)
    summary_path = args.out / 'summary.json'
    if not summary_path.exists():
        return status or 1
    summary = json.loads(summary_path.read_text())
    print('\nposition error of the predictions against the recording, per joint and lead:')
    print(error_table(summary))
    solve = summary['solve_time']
    print(f'\nsolve time per prediction: one step {solve["one_step"]["median"] * 1e3:.2f} ms, '
          f'{summary["config"]["horizon"] * 1e3:.0f} ms horizon '
          f'{solve["horizon"]["median"] * 1e3:.2f} ms (medians)')
    print(f'outputs in {args.out}/: summary.json, predictions/ (MCAP), plots/*.png')
    return status


if __name__ == '__main__':
    sys.exit(main())
