#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Generate the bundled MCAP bags in bags/ from MuJoCo simulations (replay data).

Bags (ROS 2 Jazzy message types, rosbags pure-Python typestore, no rclpy):
  bags/ur5_stiff_pd/     fixed-base ur5, stiff joint springs + PD actuators, gravity on
  bags/solo12_float_pd/  solo12 free-floating in FREE FALL (gravity on, no contacts),
                         stiff joint springs + PD actuators
  bags/solo12_stand_pd/  solo12 on compliant ground (config/robots/solo12_ground.yaml):
                         released 2 mm above the ground, stands under PD for 2 s
  bags/solo12_trot_pd/   the same robot: stands, then trots in place (diagonal pairs, 1.1 s)
Topics:
  /joint_states               sensor_msgs/JointState at JOINT_RATE: name, position, velocity,
                              effort = actuator torque tau_ff + kp (q_des - q) + kd (v_des - v)
                              of the command in effect at that instant (springs are part of
                              the plant, not effort)
  /dynamic_predictor/command  trajectory_msgs/JointTrajectory at COMMAND_RATE, one point:
                              positions = q_des(t), velocities = v_des(t), effort = tau_ff(t)
  /odom                       nav_msgs/Odometry at JOINT_RATE (solo12 only): pose of base_link in
                              frame 'odom', twist in child frame 'base_link' (REP 105)
The free-space bags' plant applies the command messages ZERO-ORDER HELD: the samples of smooth
set points q_des(t), v_des(t), tau_ff(t) at COMMAND_RATE, each one from its stamp to the next
-- exactly the replay's input model, so that a replay's error is the predictor's own. The
joint force law of dynamic_predictor.reference.forces is integrated by MuJoCo RK4 at DT with
the law evaluated at every RK4 stage, one run per command interval (from the state the last
one ended in). Each bag is cross-checked against SciPy DOP853 on pin.aba, restarted at every
command the same way (printed and written to bags/<name>.json with all parameters).

The contact bags (CONTACT_BAGS) record a scenario of dynamic_predictor.reference.contact_cases:
the plant applies the scenario's command samples ZERO-ORDER HELD (1 kHz; sample k on
[t_k, t_k+1)) -- exactly what is written to the command topic -- with the contact law of
dynamic_predictor.model.contact applied in MuJoCo's passive-force callback
(dynamic_predictor.reference.contact_reference), RK4 at DT; cross-checked against SciPy DOP853
(rtol = atol = CONTACT_RTOL) on pin.aba + contact_generalized_force. Effort is the actuator
torque of the command in effect at the sample.

Usage: python scripts/make_bags.py [name ...] [--noise] [--out bags]   (default: all bags)
"""

import argparse
import json
import pathlib
import shutil
import sys
from types import SimpleNamespace

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dynamic_predictor.reference import (MujocoRobot, Sinusoid, load_pinocchio,  # noqa: E402
                                         robot_urdf, simulate_aba, simulate_mujoco)
from dynamic_predictor.reference.contact_cases import get_contact_case  # noqa: E402

# ---------------------------------------------------------------- parameters (all of them)
DURATION = 2.0          # s
DT = 1e-5               # MuJoCo RK4 step, s
JOINT_RATE = 1000.0     # Hz, /joint_states and /odom
COMMAND_RATE = 500.0    # Hz, /dynamic_predictor/command
START_NS = 1_767_225_600 * 10**9  # bag start time (2026-01-01T00:00:00Z), ns
SEED = 20260101         # measurement noise generator seed
NOISE_STD = dict(position=1e-4, velocity=1e-2, effort=1e-3)  # used only with --noise
COMPRESS = True         # MCAP STORAGE/ZSTD compression (readable by mcap-ros2-support)

UR5 = dict(
    name='ur5_stiff_pd', robot='ur5', floating=False, gravity=(0.0, 0.0, -9.81),
    q0=[0.0, -1.2, 1.0, -0.8, -1.4, 0.3],  # rad, also the spring rest position
    spring_k=1e4, spring_d=2.0,            # N m/rad, N m s/rad
    kp=1000.0, kd=20.0,                    # N m/rad, N m s/rad
    # q_des = q0 + sum of 2 sines per joint (rad, rad/s), seed 11; tau_ff(t) = 0
    cmd_amplitude=0.4, cmd_omega=(1.0, 6.0), cmd_seed=11, cmd_terms=2,
)
SOLO12 = dict(
    name='solo12_float_pd', robot='solo12', floating=True, gravity=(0.0, 0.0, -9.81),
    q0=[0.0, 0.8, -1.6, 0.0, 0.8, -1.6, 0.0, -0.8, 1.6, 0.0, -0.8, 1.6],  # joints, rad
    # p (m), quaternion x y z w (0.6 rad about (1, 1, 1) / sqrt(3): body and world frames differ)
    base_pose0=[0.0, 0.0, 0.3, 0.1706186708668983, 0.1706186708668983, 0.1706186708668983,
                0.955336489125606],
    base_twist0=[0.2, -0.1, 0.5, 0.3, -0.2, 0.4],    # body-frame linear (m/s), angular (rad/s)
    spring_k=1e3, spring_d=0.02,
    kp=50.0, kd=0.3,
    cmd_amplitude=0.6, cmd_omega=(2.0, 8.0), cmd_seed=12, cmd_terms=2,
)
# tau_ff = small smooth feed-forward (N m), seed cmd_seed + 100, amplitude TAU_FF_FRACTION * kp
TAU_FF_FRACTION = 0.005
# contact bags: scenario of dynamic_predictor.reference.contact_cases; robot config
CONTACT_BAGS = (
    dict(name='solo12_stand_pd', case='solo12_stand', robot='solo12_ground', floating=True),
    dict(name='solo12_trot_pd', case='solo12_trot', robot='solo12_ground', floating=True),
)
CONTACT_RTOL = 1e-11    # DOP853 rtol = atol of the contact cross-check


def command_signals(cfg, n):
    qj0 = np.asarray(cfg['q0'], float)
    q_des = Sinusoid.random(n, amplitude=cfg['cmd_amplitude'], n_terms=cfg['cmd_terms'],
                            omega_range=cfg['cmd_omega'], seed=cfg['cmd_seed'], offset=qj0)
    # shift the offset so that q_des(0) = q0 (v0 is set to v_des(0))
    q_des.offset = qj0 - (q_des(0.0) - qj0)
    tau_ff = Sinusoid.random(n, amplitude=TAU_FF_FRACTION * cfg['kp'], n_terms=1,
                             omega_range=cfg['cmd_omega'], seed=cfg['cmd_seed'] + 100)
    return q_des, q_des.derivative(), tau_ff


def _held(simulate, q0, v0, t, commands, **law):
    """Run ``simulate`` (simulate_mujoco / simulate_aba) over the sample times ``t`` with the
    ``commands`` (t_k, q_des, v_des, tau_ff) zero-order held: one run per command interval,
    each from the state the previous one ended in. Returns (q, v, effort, wall time)."""
    kp, kd = law.pop('kp'), law.pop('kd')
    stamps = np.array([c[0] for c in commands])
    q = np.empty((len(t), len(q0)))
    v = np.empty((len(t), len(v0)))
    eff = np.empty((len(t), len(commands[0][1])))
    wall = 0.0
    qk, vk = np.asarray(q0, float), np.asarray(v0, float)
    for k, (tc, qd, vd, ff) in enumerate(commands):
        t_next = stamps[k + 1] if k + 1 < len(stamps) else t[-1]
        idx = np.flatnonzero((t >= tc - 1e-12) & (t <= t_next + 1e-12))
        if len(idx) < 2:
            continue
        res = simulate(q0=qk, v0=vk, t_eval=t[idx], **law,
                       actuator=dict(kp=kp, kd=kd, q_des=qd, v_des=vd, tau_ff=ff))
        assert res.success, res.message
        wall += res.wall_time
        q[idx], v[idx], eff[idx[:-1]] = res.q, res.v, res.tau_actuator[:-1]
        qk, vk = res.q[-1], res.v[-1]
    # the last sample: the actuator torque of the command in effect there
    tc, qd, vd, ff = commands[-1]
    nb, nvb = len(q0) - eff.shape[1], len(v0) - eff.shape[1]  # (the base's coordinates)
    eff[-1] = ff + kp * (qd - q[-1, nb:]) + kd * (vd - v[-1, nvb:])
    return q, v, eff, wall


def simulate(cfg, duration=DURATION):
    urdf = robot_urdf(cfg['robot'])
    model = load_pinocchio(urdf, cfg['floating'])
    model.gravity.linear[:] = cfg['gravity']
    robot = MujocoRobot(urdf, cfg['floating'], gravity=cfg['gravity'])
    n = len(robot.joint_names)
    qj0 = np.asarray(cfg['q0'], float)
    signals = command_signals(cfg, n)
    q_des, v_des, tau_ff = signals
    if cfg['floating']:
        q0 = np.concatenate([cfg['base_pose0'], qj0])
        v0 = np.concatenate([cfg['base_twist0'], v_des(0.0)])
    else:
        q0, v0 = qj0, v_des(0.0)
    springs = dict(k=cfg['spring_k'], d=cfg['spring_d'], q_rest=qj0)
    t = np.arange(int(round(duration * JOINT_RATE)) + 1) / JOINT_RATE
    commands = sampled_commands(signals, t)
    mq, mv, meff, mwall = _held(lambda **kw: simulate_mujoco(robot, dt=DT, **kw), q0, v0, t,
                                commands, springs=springs, kp=cfg['kp'], kd=cfg['kd'])
    dq, dv, deff, dwall = _held(lambda **kw: simulate_aba(model, **kw), q0, v0, t, commands,
                                springs=springs, kp=cfg['kp'], kd=cfg['kd'])
    mj = SimpleNamespace(q=mq, v=mv, tau_actuator=meff, wall_time=mwall)
    dop = SimpleNamespace(q=dq, v=dv, tau_actuator=deff, wall_time=dwall)
    check = dict(max_abs_q_vs_dop853=float(np.max(np.abs(mj.q - dop.q))),
                 max_abs_v_vs_dop853=float(np.max(np.abs(mj.v - dop.v))),
                 max_abs_effort_vs_dop853=float(np.max(np.abs(mj.tau_actuator
                                                              - dop.tau_actuator))),
                 mujoco_wall_time=mj.wall_time, dop853_wall_time=dop.wall_time,
                 joint_motion_range=float(np.max(np.ptp(mj.q[:, -n:], axis=0))))
    return robot.joint_names, t, mj, commands, check


def simulate_contact(cfg):
    """Run a contact scenario in MuJoCo (recorded) and DOP853 (cross-check) at JOINT_RATE."""
    case = get_contact_case(cfg['case'])
    model = case.robot_model()
    cmd = case.command
    if not np.allclose(np.diff(cmd.times), 1.0 / JOINT_RATE):
        raise ValueError('contact bags expect commands at the joint-state rate')
    t = case.t_eval(JOINT_RATE)
    mj = case.run_mujoco(t, dt=DT, model=model)
    assert mj.success, mj.message
    dop = case.run_aba(t, method='DOP853', rtol=CONTACT_RTOL, atol=CONTACT_RTOL, model=model)
    assert dop.success, dop.message
    n = len(model.joint_names)
    fz = mj.extra['contact_force'][:, :, 2]
    check = dict(max_abs_q_vs_dop853=float(np.max(np.abs(mj.q - dop.q))),
                 max_abs_v_vs_dop853=float(np.max(np.abs(mj.v - dop.v))),
                 max_abs_effort_vs_dop853=float(np.max(np.abs(mj.tau_actuator
                                                              - dop.tau_actuator))),
                 mujoco_wall_time=mj.wall_time, dop853_wall_time=dop.wall_time,
                 joint_motion_range=float(np.max(np.ptp(mj.q[:, -n:], axis=0))),
                 base_z_range=[float(mj.q[:, 2].min()), float(mj.q[:, 2].max())],
                 max_normal_force=float(fz.max()),
                 max_abs_effort=float(np.max(np.abs(mj.tau_actuator))))
    commands = [(ti, cmd.q_des[k], cmd.v_des[k], cmd.tau_ff[k])
                for k, ti in enumerate(cmd.times)]
    extra = dict(case=cfg['case'], description=case.description, scenario=case.params,
                 duration=case.duration, kp=cmd.kp[0].tolist(), kd=cmd.kd[0].tolist(),
                 contact=dict(params=vars(model.contact.params), height=model.contact.height,
                              normal=list(model.contact.normal),
                              points=[[p.frame, list(p.offset)]
                                      for p in model.contact.points]),
                 command_hold='zero-order hold of each command sample until the next',
                 dop853_rtol=CONTACT_RTOL)
    return model.joint_names, t, mj, commands, check, extra


def stamp(ts, t_ns):
    return ts.types['builtin_interfaces/msg/Time'](sec=int(t_ns // 10**9),
                                                   nanosec=int(t_ns % 10**9))


def sampled_commands(signals, t):
    """Command messages (t, q_des, v_des, tau_ff) of smooth signals every JOINT/COMMAND rate."""
    q_des, v_des, tau_ff = signals
    cmd_every = int(round(JOINT_RATE / COMMAND_RATE))
    return [(ti, np.asarray(q_des(ti), float), np.asarray(v_des(ti), float),
             np.asarray(tau_ff(ti), float)) for i, ti in enumerate(t) if i % cmd_every == 0]


def write_bag(cfg, names, t, mj, commands, path, noise, rng, compress=COMPRESS):
    """Write joint states (and odometry) at the times ``t`` and the ``commands`` list.

    ``commands``: (t, q_des, v_des, tau_ff) in time order; a command is written before the
    joint state of the same stamp (it is what the controller sent at t). ``compress``: ZSTD
    chunk compression.
    """
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    header = T['std_msgs/msg/Header']
    nb, nvb = (7, 6) if cfg['floating'] else (0, 0)
    if path.exists():
        shutil.rmtree(path)
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compress:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    js_type = 'sensor_msgs/msg/JointState'
    cmd_type = 'trajectory_msgs/msg/JointTrajectory'
    odom_type = 'nav_msgs/msg/Odometry'
    with writer:
        c_js = writer.add_connection('/joint_states', js_type, typestore=ts)
        c_cmd = writer.add_connection('/dynamic_predictor/command', cmd_type, typestore=ts)
        c_odom = (writer.add_connection('/odom', odom_type, typestore=ts)
                  if cfg['floating'] else None)
        pending = list(commands)
        for i, ti in enumerate(t):
            t_ns = START_NS + int(round(ti * 1e9))
            pos = mj.q[i, nb:].copy()
            vel = mj.v[i, nvb:].copy()
            eff = mj.tau_actuator[i].copy()
            if noise:
                pos += rng.normal(0.0, NOISE_STD['position'], pos.shape)
                vel += rng.normal(0.0, NOISE_STD['velocity'], vel.shape)
                eff += rng.normal(0.0, NOISE_STD['effort'], eff.shape)
            # commands first: what the controller sent up to and at t
            while pending and START_NS + int(round(pending[0][0] * 1e9)) <= t_ns:
                tc, qd, vd, ff = pending.pop(0)
                tc_ns = START_NS + int(round(tc * 1e9))
                point = T['trajectory_msgs/msg/JointTrajectoryPoint'](
                    positions=np.asarray(qd, float), velocities=np.asarray(vd, float),
                    accelerations=np.zeros(0), effort=np.asarray(ff, float),
                    time_from_start=T['builtin_interfaces/msg/Duration'](sec=0, nanosec=0))
                msg = T[cmd_type](header=header(stamp=stamp(ts, tc_ns), frame_id=''),
                                  joint_names=list(names), points=[point])
                writer.write(c_cmd, tc_ns, ts.serialize_cdr(msg, cmd_type))
            msg = T[js_type](header=header(stamp=stamp(ts, t_ns), frame_id=''),
                             name=list(names), position=pos, velocity=vel, effort=eff)
            writer.write(c_js, t_ns, ts.serialize_cdr(msg, js_type))
            if c_odom is not None:
                q, v = mj.q[i], mj.v[i]
                pose = T['geometry_msgs/msg/PoseWithCovariance'](
                    pose=T['geometry_msgs/msg/Pose'](
                        position=T['geometry_msgs/msg/Point'](x=q[0], y=q[1], z=q[2]),
                        orientation=T['geometry_msgs/msg/Quaternion'](x=q[3], y=q[4], z=q[5],
                                                                      w=q[6])),
                    covariance=np.zeros(36))
                twist = T['geometry_msgs/msg/TwistWithCovariance'](
                    twist=T['geometry_msgs/msg/Twist'](
                        linear=T['geometry_msgs/msg/Vector3'](x=v[0], y=v[1], z=v[2]),
                        angular=T['geometry_msgs/msg/Vector3'](x=v[3], y=v[4], z=v[5])),
                    covariance=np.zeros(36))
                msg = T[odom_type](header=header(stamp=stamp(ts, t_ns), frame_id='odom'),
                                   child_frame_id='base_link', pose=pose, twist=twist)
                writer.write(c_odom, t_ns, ts.serialize_cdr(msg, odom_type))


def verify(path, cfg, names, t, mj):
    """Read the bag back with rosbags and with mcap-ros2-support; compare with the data."""
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    nb = 7 if cfg['floating'] else 0
    counts = {}
    with Reader(path) as reader:
        js = [ts.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages()
              if c.topic == '/joint_states']
        for c in reader.connections:
            counts[c.topic] = c.msgcount
    assert len(js) == len(t)
    assert list(js[0].name) == list(names)
    pos = np.array([m.position for m in js])
    max_dev = float(np.max(np.abs(pos - mj.q[:, nb:])))
    files = sorted(path.glob('*.mcap'))
    assert len(files) == 1, files
    n_mcap = {}
    last = {}
    for m in read_ros2_messages(str(files[0])):
        n_mcap[m.channel.topic] = n_mcap.get(m.channel.topic, 0) + 1
        last[m.channel.topic] = m.ros_msg
    assert n_mcap == counts, (n_mcap, counts)
    np.testing.assert_array_equal(np.asarray(last['/joint_states'].position), pos[-1])
    if cfg['floating']:
        o = last['/odom']
        assert o.header.frame_id == 'odom' and o.child_frame_id == 'base_link'
        assert o.pose.pose.position.z == mj.q[-1, 2]
    return counts, max_dev


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('names', nargs='*', help='bags to make (default: all)')
    parser.add_argument('--noise', action='store_true', help='add Gaussian measurement noise')
    parser.add_argument('--out', default=str(ROOT / 'bags'))
    args = parser.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(SEED)
    known = [UR5['name'], SOLO12['name']] + [c['name'] for c in CONTACT_BAGS]
    unknown = sorted(set(args.names) - set(known))
    if unknown:
        parser.error(f'unknown bags {unknown}; known: {known}')
    for cfg in (UR5, SOLO12, *CONTACT_BAGS):
        if args.names and cfg['name'] not in args.names:
            continue
        if 'case' in cfg:
            names, t, mj, commands, check, extra = simulate_contact(cfg)
            rates = dict(duration=extra.pop('duration'), command_rate=JOINT_RATE)
        else:
            names, t, mj, commands, check = simulate(cfg)
            extra = dict(tau_ff_fraction=TAU_FF_FRACTION,
                         command_hold='zero-order hold of each command sample until the next')
            rates = dict(duration=DURATION, command_rate=COMMAND_RATE)
        path = out / cfg['name']
        write_bag(cfg, names, t, mj, commands, path, args.noise, rng)
        counts, dev = verify(path, cfg, names, t, mj)
        size = sum(f.stat().st_size for f in path.iterdir())
        assert size <= 5 * 2**20, size
        meta = dict(cfg, **rates, dt=DT, joint_rate=JOINT_RATE, start_ns=START_NS,
                    noise=args.noise, noise_std=NOISE_STD if args.noise else None, seed=SEED,
                    **extra, joint_names=list(names),
                    message_counts=counts, size_bytes=size, verification=check,
                    readback_max_abs_position_deviation=dev)
        (out / f'{cfg["name"]}.json').write_text(json.dumps(meta, indent=2) + '\n')
        print(f'{cfg["name"]}: {size / 1e6:.2f} MB, {counts}, vs DOP853 |dq| '
              f'{check["max_abs_q_vs_dop853"]:.1e} |dv| {check["max_abs_v_vs_dop853"]:.1e}, '
              f'joint range {check["joint_motion_range"]:.3f} rad', flush=True)


if __name__ == '__main__':
    main()
