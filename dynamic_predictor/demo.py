# SPDX-License-Identifier: Apache-2.0
"""``dynamic-predictor demo``: the main job on the bundled default robot.

Loads the bundled default robot config and prints a summary of the model.
"""

import argparse

import numpy as np

DEFAULT_ROBOT = 'ur5'


def robot_summary(model):
    """Return a printable summary of a RobotModel."""
    import pinocchio as pin
    pm = model.pin_model
    q = pin.neutral(pm)
    gravity_torque = pin.rnea(pm, pm.createData(), q, np.zeros(pm.nv), np.zeros(pm.nv))
    mass = sum(inertia.mass for inertia in pm.inertias)
    lines = [f'robot {model.name}: nq={model.nq} nv={model.nv} '
             f'floating_base={model.floating_base} total mass={mass:.3f} kg',
             f'{"joint":<28}{"spring k":>12}{"damper d":>12}{"kp":>10}{"kd":>10}'
             f'{"gravity torque at q=neutral":>30}']
    for j in model.joints:
        i = j.idx_v
        lines.append(f'{j.name:<28}{model.stiffness[i]:>12.4g}{model.damping[i]:>12.4g}'
                     f'{model.kp[i]:>10.4g}{model.kd[i]:>10.4g}{gravity_torque[i]:>30.6f}')
    return '\n'.join(lines)


def main(argv=None):
    """Run the demo; return the process exit status."""
    parser = argparse.ArgumentParser(prog='dynamic-predictor demo', description=__doc__)
    parser.add_argument('--robot', default=DEFAULT_ROBOT,
                        help='bundled robot config name or robot YAML (default: %(default)s)')
    args = parser.parse_args(argv)
    from dynamic_predictor.model import RobotModel
    model = RobotModel.from_config(args.robot)
    print(robot_summary(model))
    return 0
