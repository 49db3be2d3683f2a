# SPDX-License-Identifier: Apache-2.0
"""Build the predictor's model and inputs from a reference case (shared by predictor tests)."""

import numpy as np

from dynamic_predictor import RobotModel
from dynamic_predictor.inputs import FunctionCommand


def model_from_case(case):
    """Return ``(model, torque, command)`` for :class:`dynamic_predictor.reference.ReferenceCase`.

    The model is built from the same URDF as the reference, with the case's springs; the
    torque is expanded to ``nv`` and the actuator becomes a :class:`FunctionCommand`.
    """
    model = RobotModel.from_urdf(case.urdf(), floating_base=case.floating, gravity=case.gravity)
    names = case.joint_names()
    assert names == model.joint_names, (names, model.joint_names)
    idx = np.array([model.joint(n).idx_v for n in names])
    n = len(names)
    if case.springs:
        par = {key: np.broadcast_to(np.asarray(case.springs.get(key, 0.0), float), (n,))
               for key in ('k', 'd', 'q_rest')}
        for i, name in enumerate(names):
            model.set_joint_spring(name, stiffness=par['k'][i], damping=par['d'][i],
                                   rest_position=par['q_rest'][i])
    torque = None
    if case.torque is not None:
        def torque(t, f=case.torque):
            out = np.zeros(model.nv)
            out[idx] = f(t)
            return out
    command = None
    if case.actuator:
        a = case.actuator
        command = FunctionCommand(a.get('q_des'), a.get('v_des'), a.get('tau_ff'),
                                  kp=a.get('kp', 0.0), kd=a.get('kd', 0.0), n=n)
    return model, torque, command


def max_position_error(model, q_ref, q):
    """Max over samples of the max-norm of ``pin.difference`` (radians / metres)."""
    import pinocchio as pin
    return max(float(np.abs(pin.difference(model.pin_model, a, b)).max())
               for a, b in zip(q_ref, q))


def sprung_actuated_model(robot):
    """``ur5``, ``solo12`` or ``double_pendulum_continuous`` with PD actuators and springs.

    Every joint: kp 50, kd 1, a spring of 200 N m/rad (rest 0.1 rad) and damping 0.05: the
    one-step tests exercise every input term (test_predict_steps.py, test_fast_step.py).
    """
    if robot == 'double_pendulum_continuous':
        from dynamic_predictor.model import example_robot_data_dir
        path = example_robot_data_dir() / 'double_pendulum_description' / 'urdf'
        model = RobotModel.from_urdf(str(path / 'double_pendulum_continuous.urdf'))
    else:
        model = RobotModel.from_config(robot)
    for name in model.joint_names:
        model.set_actuator(name, kp=50.0, kd=1.0)
        model.set_joint_spring(name, stiffness=200.0, damping=0.05, rest_position=0.1)
    return model
