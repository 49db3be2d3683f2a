# SPDX-License-Identifier: Apache-2.0
"""A small fleet of bags for the fleet tests, recorded by the project's own MuJoCo scripts.

``fleet_dir(base)`` makes (once per process and ``base``; :func:`shared_fleet_dir` once per
test session) the directory ``base/fleet``::

    arm/ur5_a/                rosbag2 (MCAP, ZSTD): scripts/make_bags.py's ur5_stiff_pd plant,
    arm/ur5_b/                  0.25 s; ur5_b with other command sines (seed 21)
    legged/solo12_a/          rosbag2: make_bags.py's solo12_float_pd plant, 0.2 s
    damaged/ur5_a_damaged.mcap  ur5_a written uncompressed, 64 bytes of the record of its
                                middle joint state zeroed: the reader skips it and goes on
    odd/two_link/             a two-link arm no bundled robot config describes (MuJoCo run of
                                test/replay_cases.py): no robot for it
    odd/notes.mcap            a text file: not a bag

The bags are recorded with the plant of ``scripts/make_bags.py`` (MuJoCo RK4, commands held),
only shorter than the bundled ones.
"""

import functools
import importlib.util
from pathlib import Path
import struct

import numpy as np

from replay_cases import ns, TWO_LINK_URDF, two_link_run

ROOT = Path(__file__).resolve().parents[1]
ARM_DURATION = 0.25     # s
LEGGED_DURATION = 0.2   # s
#: bag names (as the fleet names them) by kind
REPLAYED = ['arm__ur5_a', 'arm__ur5_b', 'damaged__ur5_a_damaged', 'legged__solo12_a']
UNKNOWN_ROBOT = 'odd__two_link'
NOT_A_BAG = 'odd__notes'
MCAP_MESSAGE_OPCODE = 0x05
ALL = sorted(REPLAYED + [UNKNOWN_ROBOT, NOT_A_BAG])


@functools.lru_cache(maxsize=None)
def make_bags_module():
    """Import scripts/make_bags.py (a script, not a package module)."""
    spec = importlib.util.spec_from_file_location('make_bags', ROOT / 'scripts' / 'make_bags.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _damage(mcap, stamp_ns):
    """Zero 64 bytes from the opcode of the message record logged at ``stamp_ns`` (the only
    one then): the reader loses that message and resynchronises after it."""
    data = bytearray(mcap.read_bytes())
    rec = data.find(struct.pack('<Q', stamp_ns)) - 15  # opcode, length, channel, sequence
    assert rec > 0 and data[rec] == MCAP_MESSAGE_OPCODE
    assert data.find(struct.pack('<Qq', stamp_ns, stamp_ns)) == rec + 15  # log, publish time
    data[rec:rec + 64] = bytes(64)
    return bytes(data)


@functools.lru_cache(maxsize=None)
def fleet_dir(base):
    """Make the fleet directory under ``base`` (a str); return its path."""
    from dynamic_predictor.replay.writer import BagWriter, joint_state_msg

    mb = make_bags_module()
    Path(base).mkdir(parents=True, exist_ok=True)
    root = Path(base) / 'fleet'
    rng = np.random.default_rng(mb.SEED)
    ur5_a = dict(mb.UR5, name='ur5_a')
    for rel, cfg, duration in (('arm/ur5_a', ur5_a, ARM_DURATION),
                               ('arm/ur5_b', dict(mb.UR5, name='ur5_b', cmd_seed=21),
                                ARM_DURATION),
                               ('legged/solo12_a', dict(mb.SOLO12, name='solo12_a'),
                                LEGGED_DURATION)):
        names, t, mj, commands, _ = mb.simulate(cfg, duration=duration)
        mb.write_bag(cfg, names, t, mj, commands, root / rel, False, rng)
        if cfg is ur5_a:
            plain = Path(base) / 'ur5_a_uncompressed'
            mb.write_bag(cfg, names, t, mj, commands, plain, False, rng, compress=False)
            (root / 'damaged').mkdir(parents=True)
            k = len(t) // 2  # 125 ms: an odd millisecond, no command then (500 Hz)
            assert round(t[k] * 1e3) % 2 == 1
            (root / 'damaged' / 'ur5_a_damaged.mcap').write_bytes(
                _damage(next(plain.glob('*.mcap')), mb.START_NS + int(round(t[k] * 1e9))))
    urdf = Path(base) / 'two_link.urdf'
    urdf.write_text(TWO_LINK_URDF)
    t, q, v, tau = two_link_run(str(urdf), n=60)
    names = ['shoulder_hinge', 'elbow_hinge']
    with BagWriter(root / 'odd' / 'two_link', {'/joint_states': 'sensor_msgs/msg/JointState'}
                   ) as w:
        for k in range(len(t)):
            w.write('/joint_states', ns(t[k]),
                    joint_state_msg(w.store, ns(t[k]), names, q[k], v[k], tau[k]))
    (root / 'odd' / 'notes.mcap').write_text('not a bag: notes of the test drive\n')
    return root


def shared_fleet_dir(tmp_path_factory):
    """The fleet directory of this test session (made once for every test module)."""
    return fleet_dir(str(tmp_path_factory.getbasetemp() / 'fleet_bags'))
