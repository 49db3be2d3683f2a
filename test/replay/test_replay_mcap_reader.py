# SPDX-License-Identifier: Apache-2.0
"""The replay's hand-written MCAP reader (reader.iter_mcap) against the ``mcap`` package's.

Bags written by the project's writer (rosbags, uncompressed and zstd chunks, no CRCs) and by
``mcap``'s own writer (zstd, lz4 and uncompressed chunks with CRCs; no chunks at all) are read
by both readers and compared record by record: schemas (id, name, encoding, text), channels
(id, schema, topic), messages (channel, log time, data bytes), in file order. Each file is
then cut at the first and last bytes and at seeded random positions: the hand-written reader
must yield exactly the complete records ``mcap``'s reader yields before the cut -- no fewer,
no partial or invented one -- and then raise McapStreamError saying the file is truncated.
(The reader yields no publish times or sequence numbers: the replay uses log times only.)
"""

import io

import numpy as np
import pytest

from dynamic_predictor.replay.reader import (iter_mcap, make_typestore, McapStreamError,
                                              ros2_type_name)

from dynamic_predictor.replay.writer import BagWriter, joint_state_msg, odometry_msg

STORE = make_typestore()
JS, ODOM = 'sensor_msgs/msg/JointState', 'nav_msgs/msg/Odometry'
NAMES = ['j1', 'joint_two', 'j3']


def _messages(count, seed):
    """``(topic, type, log_time_ns, rosbags message)`` of two topics, interleaved."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        t = 1_767_225_600_000_000_000 + 1_000_000 * k
        out.append(('/joint_states', JS, t, joint_state_msg(STORE, t, NAMES, rng.normal(size=3),
                                                            rng.normal(size=3))))
        if k % 3 == 0:
            out.append(('/odom', ODOM, t + 1, odometry_msg(STORE, t, rng.normal(size=7),
                                                           rng.normal(size=6))))
    return out


def project_bag(tmp_path, compression):
    path = tmp_path / f'project_{compression}'
    with BagWriter(path, {'/joint_states': JS, '/odom': ODOM}, store=STORE,
                   compression=compression) as w:
        for topic, _, t, msg in _messages(120, 1):
            w.write(topic, t, msg)
    (mcap,) = path.glob('*.mcap')
    return mcap.read_bytes()


def mcap_package_bag(compression, chunked=True):
    from mcap.writer import CompressionType, Writer

    fh = io.BytesIO()
    w = Writer(fh, chunk_size=2048, use_chunking=chunked, enable_crcs=True,
               compression={'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                            None: CompressionType.NONE}[compression])
    w.start(profile='ros2', library='test_replay_mcap_reader')
    channels = {}
    for seq, (topic, name, t, msg) in enumerate(_messages(120, 2)):
        if topic not in channels:
            sid = w.register_schema(name=name, encoding='ros2msg',
                                    data=f'# the definition of {name}\n'.encode())
            channels[topic] = w.register_channel(topic=topic, message_encoding='cdr',
                                                 schema_id=sid)
        w.add_message(channel_id=channels[topic], log_time=t, publish_time=t - 5,
                      sequence=seq, data=bytes(STORE.serialize_cdr(msg, name)))
    w.finish()
    return fh.getvalue()


def reference_records(data):
    """The schema/channel/message records ``mcap``'s reader yields, and whether it failed."""
    from mcap.records import Channel, DataEnd, Message, Schema
    from mcap.reader import StreamReader

    out = []
    try:
        for rec in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            if isinstance(rec, Schema):
                out.append(('schema', rec.id, rec.name, rec.encoding,
                            rec.data.decode('utf-8', 'replace')))
            elif isinstance(rec, Channel):
                out.append(('channel', rec.id, rec.schema_id, rec.topic))
            elif isinstance(rec, Message):
                out.append(('message', rec.channel_id, rec.log_time, bytes(rec.data)))
            elif isinstance(rec, DataEnd):
                return out, False
    except Exception:             # mcap raises its own errors, EOFError, struct.error, ...
        return out, True
    return out, True              # (no DataEnd: the data section did not end)


def own_records(data):
    """The records of iter_mcap, and its McapStreamError (None when it read to the end)."""
    out = []
    try:
        for rec in iter_mcap(io.BytesIO(data)):
            out.append(rec[:3] + (bytes(rec[3]),) if rec[0] == 'message' else rec)
    except McapStreamError as err:
        return out, err
    return out, None


BAGS = {'project, uncompressed': lambda tmp: project_bag(tmp, None),
        'project, zstd': lambda tmp: project_bag(tmp, 'zstd'),
        'mcap, zstd': lambda tmp: mcap_package_bag('zstd'),
        'mcap, lz4': lambda tmp: mcap_package_bag('lz4'),
        'mcap, uncompressed': lambda tmp: mcap_package_bag(None),
        'mcap, no chunks': lambda tmp: mcap_package_bag(None, chunked=False)}


@pytest.mark.parametrize('kind', list(BAGS))
def test_records_equal_the_mcap_readers(tmp_path, kind):
    data = BAGS[kind](tmp_path)
    want, failed = reference_records(data)
    got, err = own_records(data)
    assert not failed and err is None, err
    assert got == want
    kinds = [r[0] for r in got]
    assert kinds.count('message') == 160 and kinds.count('channel') >= 2, kinds
    assert {ros2_type_name(r[2]) for r in got if r[0] == 'schema'} == {JS, ODOM}


@pytest.mark.parametrize('kind', list(BAGS))
def test_truncated_files_yield_the_complete_records_and_say_so(tmp_path, kind):
    data = BAGS[kind](tmp_path)
    full, _ = reference_records(data)
    rng = np.random.default_rng(3)
    cuts = sorted(set(range(0, 24)) | set(range(len(data) - 40, len(data)))
                  | {int(c) for c in rng.integers(0, len(data), size=150)})
    truncated = 0
    for cut in cuts:
        part = data[:cut]
        want, _ = reference_records(part)
        got, err = own_records(part)
        assert got == want, cut
        assert got == full[:len(got)]
        if len(got) < len(full):
            assert err is not None, cut            # records lost: the reader says so
        if err is not None:
            text = str(err)
            assert 'truncated' in text or (cut < 8 and text == 'bad MCAP magic'), (cut, text)
            truncated += 1
    assert truncated > 100
