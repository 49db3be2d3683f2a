# SPDX-License-Identifier: Apache-2.0
"""The cases of the calibration matrix (``bench_calibration.py``, ``make_calibration_data.py``).

Robots ``rr``, ``double_pendulum``, ``ur5``, ``solo12`` (free-floating, in free fall) and
``go2`` (free-floating, in free fall) under the variants

* ``free`` -- a smooth random torque (the reference cases' ``Sinusoid``), no springs;
* ``k1e4`` / ``k1e6`` -- the same torque plus joint springs k = 1e4 / 1e6 N m/rad about the
  initial pose, damped at damping ratio :data:`DAMPING_RATIO` per joint
  (:func:`common.damping_for_ratio`);
* ``k1e6light`` -- k = 1e6 with the reference cases' light damping
  (``dynamic_predictor.reference.get_case('<robot>_k1e6')``);
* ``pd`` -- PD actuators tracking smooth set points (``get_case('<robot>_pd')``);

and the contact cases of :mod:`dynamic_predictor.reference.contact_cases` (``solo12_stand``,
``solo12_trot``, ``go2_stand``, ``go2_trot``: PD at 1 kHz / 500 Hz held commands, compliant
ground), whose references are committed under ``test/data``.

Durations: :data:`DURATION` (the longest horizon of the matrix), except the stiff springs on
the floating robots (:data:`SHORT_DURATION`): their explicit reference (DOP853, stability-bound
at joint modes up to ~7e4 rad/s) costs ~2 min per simulated second here.
"""

import dataclasses

import numpy as np

from dynamic_predictor.reference import ReferenceCase, Sinusoid, get_case, robots_dir
from dynamic_predictor.reference.cases import _initial_state
from dynamic_predictor.reference.urdf_tools import actuated_joints, load_pinocchio

from common import damping_for_ratio

__all__ = ['ROBOTS', 'VARIANTS', 'CONTACT_CASES', 'DAMPING_RATIO', 'DURATION', 'SHORT_DURATION',
           'matrix_case', 'matrix_case_names', 'sample_times']

ROBOTS = ('rr', 'double_pendulum', 'ur5', 'solo12', 'go2')
VARIANTS = ('free', 'k1e4', 'k1e6', 'k1e6light', 'pd')
CONTACT_CASES = ('solo12_stand', 'solo12_trot', 'go2_stand', 'go2_trot')
DAMPING_RATIO = 0.7
DURATION = 2.0          # s
SHORT_DURATION = 0.5    # s: k = 1e6 on the floating robots
#: the Go2's parameters in the reference cases' terms (the others are in cases.py):
#: torque amplitude N m (its joints carry ~1 kg links), light spring damping at k = 1e6,
#: PD gains of config/robots/go2_ground.yaml, commanded amplitude rad
GO2 = dict(tau_amp=0.1, d6=1.0, kp=40.0, kd=1.0, qd_amp=0.3)
GO2_URDF = 'go2_description/urdf/go2.urdf'
#: sample times of the references: dense over the shortest horizon, sparser after
SAMPLE_SPANS = ((0.05, 1e-3), (0.5, 5e-3), (DURATION, 2e-2))


def sample_times(duration):
    """Reference sample times over ``[0, duration]`` (:data:`SAMPLE_SPANS`)."""
    t, start = [], 0.0
    for end, dt in SAMPLE_SPANS:
        end = min(end, duration)
        if end > start:
            t.append(start + dt * np.arange(int(round((end - start) / dt))))
        start = max(start, end)
    t.append([duration])
    return np.round(np.concatenate(t), 12)


def _go2_case(variant):
    urdf = str(robots_dir() / GO2_URDF)
    names = actuated_joints(load_pinocchio(urdf, True))[0]
    n = len(names)
    q0, v0 = _initial_state('go2', True, n, seed=1)
    qj0 = np.asarray(q0[-n:], float)
    torque = Sinusoid.random(n, amplitude=GO2['tau_amp'], seed=3)
    springs = actuator = None
    if variant == 'k1e6light':
        springs = dict(k=1e6, d=GO2['d6'], q_rest=qj0.copy())
    elif variant == 'pd':
        q_des = Sinusoid.random(n, amplitude=GO2['qd_amp'], omega_range=(1.0, 6.0), seed=5,
                                offset=qj0)
        actuator = dict(kp=GO2['kp'], kd=GO2['kd'], q_des=q_des, v_des=q_des.derivative(),
                        tau_ff=Sinusoid.random(n, amplitude=0.1 * GO2['tau_amp'], seed=7))
        torque = None
    return ReferenceCase(name=f'go2_{variant}', robot='go2', floating=True,
                         q0=np.asarray(q0, float), v0=np.asarray(v0, float), torque=torque,
                         springs=springs, actuator=actuator, urdf_override=urdf)


def matrix_case(name):
    """The :class:`~dynamic_predictor.reference.ReferenceCase` ``'<robot>_<variant>'``."""
    robot, _, variant = name.rpartition('_')
    if robot not in ROBOTS or variant not in VARIANTS:
        raise KeyError(f'unknown matrix case {name!r}')
    if robot == 'go2':
        case = _go2_case('free' if variant in ('k1e4', 'k1e6') else variant)
    else:
        base = {'free': 'free', 'k1e4': 'free', 'k1e6': 'free', 'k1e6light': 'k1e6',
                'pd': 'pd'}[variant]
        case = get_case(f'{robot}_{base}')
    if variant in ('k1e4', 'k1e6'):
        k = 1e4 if variant == 'k1e4' else 1e6
        n = len(case.joint_names())
        d = damping_for_ratio(case.pinocchio_model(), case.q0, k, DAMPING_RATIO)
        case = dataclasses.replace(case, springs=dict(k=k, d=d, q_rest=case.q0[-n:].copy()))
    duration = SHORT_DURATION if (case.floating and variant.startswith('k1e6')) else DURATION
    return dataclasses.replace(case, name=name, duration=duration)


def matrix_case_names():
    """Every robot x variant of the matrix (the contact cases are :data:`CONTACT_CASES`)."""
    return [f'{r}_{v}' for r in ROBOTS for v in VARIANTS]
