# SPDX-License-Identifier: Apache-2.0
"""Streaming bag input for the replay harness (``rosbags`` + ``mcap``; no rclpy).

:class:`BagSource` opens a bare ``.mcap`` file or a rosbag2 directory (``metadata.yaml`` plus
its MCAP or SQLite 3 files). MCAP files are streamed record by record by :func:`iter_mcap`
(one record or decompressed chunk in memory at a time; chunk CRCs checked when present), so
that a truncated or corrupt file yields every message before the damage and then reports the
error. (``rosbags``' own MCAP reader needs an intact footer and cannot do that; ``mcap``'s
non-seeking reader materializes every record of a chunk and its index; ``rosbags``'
``AnyReader`` cannot open a bare ``.mcap`` file, it needs ``metadata.yaml``.) The ``mcap``
package reads the summary (topics, time range) when there is one. SQLite 3 rosbag2
directories are read with ``AnyReader``. Messages are deserialized with a ``rosbags``
typestore (ROS 2 Jazzy) extended with every message definition stored in the bag and with
``dynamic_predictor_interfaces/msg/JointCommand``; the common types by the rosbags-free
decoders of :mod:`dynamic_predictor.msgs.codecs`.
"""

from pathlib import Path
import re
import struct
import zlib

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
import yaml

from dynamic_predictor.msgs.codecs import fast_decoders

__all__ = ['BagError', 'BagSource', 'JOINT_COMMAND', 'iter_mcap', 'make_typestore',
           'ros2_type_name']

JOINT_COMMAND = 'dynamic_predictor_interfaces/msg/JointCommand'

# A copy of dynamic_predictor_interfaces/msg/JointCommand.msg for installs without the source
# tree (test_replay_io checks that it equals the file).
JOINT_COMMAND_MSG = """\
std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] kp
float64[] kd
float64[] effort_ff
"""


class BagError(RuntimeError):
    """A bag that cannot be read (the text says why)."""


def joint_command_definition():
    """Return the JointCommand message definition (the interface package's file if present)."""
    path = (Path(__file__).resolve().parents[2] / 'dynamic_predictor_interfaces' / 'msg'
            / 'JointCommand.msg')
    if path.is_file():
        return path.read_text(encoding='utf-8')
    return JOINT_COMMAND_MSG


def make_typestore():
    """Return a ROS 2 Jazzy typestore with JointCommand registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(joint_command_definition(), JOINT_COMMAND))
    return store


def _register_schema(store, name, encoding, text):
    """Register a bag's ``ros2msg`` schema (with its dependencies) unless already known."""
    if name in store.types or encoding != 'ros2msg' or not text:
        return  # (a known type; other encodings: the typestore's own definition)
    sep = '=' * 80 + '\n'
    parts = text.split(sep)
    types = dict(get_types_from_msg(parts[0], name))
    for part in parts[1:]:
        head, _, body = part.partition('\n')
        if head.startswith('MSG: '):
            sub = head[5:].strip()
            if '/msg/' not in sub:
                sub = sub.replace('/', '/msg/', 1)
            if sub not in store.types:
                types.update(get_types_from_msg(body, sub))
    store.register(types)


MCAP_MAGIC = b'\x89MCAP0\r\n'
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_FOOTER, _OP_DATA_END = 0x02, 0x0F
_IN_CHUNK = (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE)  # the records a chunk may hold
#: the first damages kept as text (the counters count all of them)
MAX_DAMAGE_NOTES = 20


class McapStreamError(RuntimeError):
    """Damage found while streaming an MCAP file that ends the read (truncation, bad magic)."""


class _RecordError(ValueError):
    """A record that does not parse (the stream may continue after it)."""


def ros2_type_name(name):
    """Return the ROS 2 name of a message type: ``pkg/Type`` (ROS 1 style) -> ``pkg/msg/Type``."""
    if name and '/msg/' not in name and name.count('/') == 1:
        return name.replace('/', '/msg/', 1)
    return name


def _string(buf, pos, end):
    (n,) = struct.unpack_from('<I', buf, pos)
    pos += 4
    if pos + n > end:
        raise _RecordError('string runs past its record')
    return bytes(buf[pos:pos + n]).decode('utf-8'), pos + n


class McapDamage:
    """What :func:`iter_mcap` skipped: counters and the first few notes.

    ``damaged_chunks``: chunks whose CRC did not match or that did not decompress (skipped
    whole); ``resyncs``: places inside an unchecked chunk (CRC 0: not computed, as rosbags
    writes) or between records where a record did not parse and the reader searched forward
    for the next plausible record; ``skipped_bytes``: bytes passed over doing so.
    """

    def __init__(self):
        self.damaged_chunks = 0
        self.resyncs = 0
        self.skipped_bytes = 0
        self.notes = []

    def note(self, text):
        if len(self.notes) < MAX_DAMAGE_NOTES:
            self.notes.append(text)

    def __bool__(self):
        return bool(self.damaged_chunks or self.resyncs)


def _plausible(data, pos, end, channels):
    """Return True if a chunk record plausibly starts at ``pos``.

    That is: a known opcode whose record fits, a message on a known channel, and after it
    the chunk's end or another record header that fits.
    """
    if pos + 9 > end or data[pos] not in _IN_CHUNK:
        return False
    (length,) = struct.unpack_from('<Q', data, pos + 1)
    nxt = pos + 9 + length
    if nxt > end:
        return False
    if data[pos] == _OP_MESSAGE:
        if length < 22 or struct.unpack_from('<H', data, pos + 9)[0] not in channels:
            return False
    if nxt == end:
        return True
    if nxt + 9 > end or data[nxt] not in _IN_CHUNK:
        return False
    return nxt + 9 + struct.unpack_from('<Q', data, nxt + 1)[0] <= end


_CANDIDATE = re.compile(b'[\\x03\\x04\\x05]')  # the opcodes a chunk record may start with


def _resync(data, pos, end, channels):
    """Return the first position after ``pos`` where a plausible record starts (or ``end``)."""
    find = _CANDIDATE.search
    p = pos + 1
    while p < end:
        hit = find(data, p, end)
        if hit is None:
            return end
        p = hit.start()
        if _plausible(data, p, end, channels):
            return p
        p += 1
    return end


def iter_mcap(fh, damage=None, chunk_offsets=()):
    """Yield the schema, channel and message records of an MCAP stream, in file order.

    Records: ``('schema', id, name, encoding, text)``, ``('channel', id, schema_id, topic)``,
    ``('message', channel_id, log_time_ns, data)``. A lean streaming reader: one record (or
    one decompressed chunk) in memory at a time, chunk contents parsed lazily, index records
    skipped unparsed, chunk CRCs checked when the writer stored them (``rosbags`` stores 0:
    not computed).

    Damage does not end the read where the rest can be found (counted in ``damage``, a
    :class:`McapDamage`): a chunk whose CRC does not match or that does not decompress is
    skipped whole; inside an unchecked chunk a record that does not parse is passed over to
    the next plausible record (:func:`_plausible`); a record between chunks that does not
    parse continues at the next chunk start of ``chunk_offsets`` (from the file's summary,
    when it has one). Raises :class:`McapStreamError` at damage after which nothing can be
    read (truncation; a broken top-level record with no chunk start after it), after
    everything before it has been yielded.
    """
    if damage is None:
        damage = McapDamage()
    if fh.read(8) != MCAP_MAGIC:
        raise McapStreamError('bad MCAP magic')
    unpack = struct.unpack_from
    unpack_message = struct.Struct('<HIQ').unpack_from
    channels = set()
    size = _file_size(fh) if fh.seekable() else None
    offsets = sorted(chunk_offsets)

    def jump(where, why):
        """Continue at the next chunk start after ``where``, or raise."""
        nxt = next((o for o in offsets if o > where), None)
        if nxt is None or not fh.seekable():
            raise McapStreamError(f'{why} at byte {where}')
        damage.resyncs += 1
        damage.skipped_bytes += nxt - where
        damage.note(f'{why} at byte {where}: continued at the next chunk (byte {nxt})')
        fh.seek(nxt)

    while True:
        here = fh.tell() if size is not None else None
        head = fh.read(9)
        if not head:
            raise McapStreamError('truncated: no footer')
        if len(head) < 9:
            raise McapStreamError('truncated inside a record header')
        op = head[0]
        (length,) = unpack('<Q', head, 1)
        if op in (_OP_DATA_END, _OP_FOOTER):
            return
        if size is not None and here + 9 + length > size:
            if _mcap_opcode(op) and length <= 1 << 34 and not any(o > here for o in offsets):
                raise McapStreamError(f'truncated: record of {length} bytes at byte {here}')
            jump(here, f'record of implausible length {length}')
            continue
        if length > 1 << 34:
            if size is None:
                raise McapStreamError(f'implausible record length {length}')
            jump(here, f'record of implausible length {length}')
            continue
        if op not in _IN_CHUNK + (_OP_CHUNK,):
            if not _mcap_opcode(op):  # (0x80-0xFF: private records, skipped like the
                # index records): the structure is damaged
                if size is None:
                    raise McapStreamError(f'unknown record opcode {op:#x}')
                jump(here, f'unknown record opcode {op:#x}')
                continue
            if fh.seekable():
                fh.seek(length, 1)
            elif len(fh.read(length)) < length:
                raise McapStreamError('truncated inside a record')
            continue
        body = fh.read(length)
        if len(body) < length:
            raise McapStreamError(f'truncated: record of {length} bytes, {len(body)} read')
        if op != _OP_CHUNK:
            try:
                for rec in _records(body, op, 0, len(body)):
                    if rec[0] == 'channel':
                        channels.add(rec[1])
                    yield rec
            except (_RecordError, struct.error, UnicodeDecodeError) as err:
                damage.resyncs += 1
                damage.note(f'record at byte {here} skipped: {err}')
            continue
        try:
            data, checked = _chunk_data(body)
        except _RecordError as err:
            damage.damaged_chunks += 1
            damage.note(f'chunk at byte {here} skipped: {err}')
            continue
        del body
        view = memoryview(data)
        pos, end = 0, len(data)
        while pos < end:
            start = pos + 9
            op = data[pos] if pos < end else None
            length = unpack('<Q', data, pos + 1)[0] if start <= end else None
            if length is None or start + length > end or op not in _IN_CHUNK or (
                    op == _OP_MESSAGE and length < 22):
                nxt = _resync(data, pos, end, channels)
                damage.resyncs += 1
                damage.skipped_bytes += nxt - pos
                damage.note(f'chunk at byte {here}: no record at offset {pos} '
                            f'({"CRC checked" if checked else "no CRC"}); '
                            f'{nxt - pos} bytes skipped')
                pos = nxt
                continue
            pos = start + length
            if op == _OP_MESSAGE:  # (the common record, parsed here as _records does)
                channel_id, _, log_time = unpack_message(data, start)
                yield ('message', channel_id, log_time, data[start + 22:pos])
            else:
                try:
                    for rec in _records(view, op, start, pos):
                        if rec[0] == 'channel':
                            channels.add(rec[1])
                        yield rec
                except (_RecordError, struct.error, UnicodeDecodeError) as err:
                    damage.resyncs += 1
                    damage.note(f'chunk at byte {here}: record at offset {pos} skipped: '
                                f'{err}')


def _mcap_opcode(op):
    """Whether ``op`` opens an MCAP record: an opcode of the format, or a private one."""
    return 0 < op <= 0x0F or op >= 0x80


def _chunk_data(body):
    """Return ``(decompressed records, CRC checked)`` of a chunk record's body."""
    try:
        _, _, size, crc = struct.unpack_from('<QQQI', body, 0)
        comp, pos = _string(body, 28, len(body))
        (clen,) = struct.unpack_from('<Q', body, pos)
    except (struct.error, UnicodeDecodeError) as err:
        raise _RecordError(f'chunk header: {err}') from None
    pos += 8
    if pos + clen > len(body):
        raise _RecordError('chunk data runs past its record')
    data = body[pos:pos + clen]
    if comp == 'zstd':
        import zstandard

        try:
            data = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        except zstandard.ZstdError as err:
            raise _RecordError(f'decompression failed: {err}') from None
    elif comp == 'lz4':
        import lz4.frame

        try:
            data = lz4.frame.decompress(data)
        except RuntimeError as err:
            raise _RecordError(f'decompression failed: {err}') from None
    elif comp:
        raise _RecordError(f'unsupported compression {comp!r}')
    if len(data) != size:
        raise _RecordError(f'{len(data)} bytes, the header says {size}')
    if crc and zlib.crc32(data) != crc:
        raise _RecordError('CRC mismatch')
    return data, bool(crc)


def _file_size(fh):
    here = fh.tell()
    size = fh.seek(0, 2)
    fh.seek(here)
    return size


def _records(buf, op, start, end):
    """Parse one schema/channel/message record of ``buf[start:end]``."""
    unpack = struct.unpack_from
    if op == _OP_MESSAGE:
        if end - start < 22:
            raise _RecordError('message record too short')
        channel_id, _, log_time = unpack('<HIQ', buf, start)
        yield ('message', channel_id, log_time, bytes(buf[start + 22:end]))
    elif op == _OP_CHANNEL:
        cid, sid = unpack('<HH', buf, start)
        topic, _ = _string(buf, start + 4, end)
        yield ('channel', cid, sid, topic)
    else:
        (sid,) = unpack('<H', buf, start)
        name, pos = _string(buf, start + 2, end)
        encoding, pos = _string(buf, pos, end)
        (n,) = unpack('<I', buf, pos)
        if pos + 4 + n > end:
            raise _RecordError('schema data runs past its record')
        text = bytes(buf[pos + 4:pos + 4 + n]).decode('utf-8', 'replace')
        yield ('schema', sid, name, encoding, text)


class BagSource:
    """A bag to stream: a bare ``.mcap`` file or a rosbag2 directory.

    Attributes after construction: ``path``, ``files`` (MCAP files in order, or empty for a
    SQLite 3 bag), ``storage`` (``'mcap'``/``'sqlite3'``), ``topics`` (topic -> type from the
    bag's summary/metadata, ROS 2 names; None when the bag has no readable summary, e.g.
    truncated), ``start_ns``/``end_ns`` (None when unknown). While and after :meth:`messages`
    streams: ``complete`` (False when anything was lost to damage), ``error`` (why),
    ``topics_seen`` (topic -> type of every channel met), ``damage`` (the
    :class:`McapDamage` counters of all files), ``undecodable`` (topic -> messages that did
    not decode, skipped) and ``decode_errors`` (the first few reasons).

    Message type names are ROS 2 names: a schema named ``pkg/Type`` (ROS 1 style) is read as
    ``pkg/msg/Type``.

    Raises
    ------
    BagError
        When the path is neither an MCAP file nor a rosbag2 directory.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.store = make_typestore()
        self.complete = True
        self.error = ''
        self.topics = None
        self.topics_seen = {}
        self.start_ns = self.end_ns = None
        self.damage = McapDamage()
        self.undecodable = {}
        self.decode_errors = []
        self.unknown_channel = 0
        self._chunk_offsets = {}
        if not self.path.exists():
            raise BagError(f'{self.path}: no such file or directory')
        if self.path.is_dir():
            meta = self.path / 'metadata.yaml'
            if meta.is_file():
                try:
                    info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
                except Exception as err:
                    raise BagError(f'{meta}: unreadable rosbag2 metadata ({err})') from None
                self.storage = info.get('storage_identifier', 'mcap')
                self.files = [self.path / f for f in info.get('relative_file_paths', [])]
                self.topics = {t['topic_metadata']['name']:
                               ros2_type_name(t['topic_metadata']['type'])
                               for t in info.get('topics_with_message_count', [])}
                if self.storage != 'mcap':
                    self.files = []
            else:
                self.storage = 'mcap'
                self.files = sorted(self.path.glob('*.mcap'))
                if not self.files:
                    raise BagError(f'{self.path}: not a rosbag2 directory (no metadata.yaml, '
                                   'no .mcap file)')
        else:
            self.storage = 'mcap'
            self.files = [self.path]
        for f in self.files:
            with open(f, 'rb') as fh:
                if fh.read(8) != MCAP_MAGIC:
                    raise BagError(f'{f}: not an MCAP file (bad magic)')
        if self.storage == 'mcap':
            self._read_summaries()

    def _read_summaries(self):
        """Topics, time range and chunk offsets from the MCAP summaries (when there are)."""
        from mcap.reader import SeekingReader

        topics, start, end = {}, None, None
        complete = True
        for f in self.files:
            try:
                with open(f, 'rb') as fh:
                    summary = SeekingReader(fh).get_summary()
            except Exception:
                summary = None
            if summary is None:
                complete = False
                continue
            self._chunk_offsets[f] = [c.chunk_start_offset for c in summary.chunk_indexes]
            for ch in summary.channels.values():
                schema = summary.schemas.get(ch.schema_id)
                topics[ch.topic] = ros2_type_name(schema.name) if schema is not None else ''
            st = summary.statistics
            if st is not None and st.message_count:
                start = st.message_start_time if start is None else min(start,
                                                                        st.message_start_time)
                end = st.message_end_time if end is None else max(end, st.message_end_time)
        if not complete:
            self.topics = self.topics if self.topics else None
            return
        self.topics = topics
        self.start_ns, self.end_ns = start, end

    def _lost(self, where, text):
        self.complete = False
        if not self.error:
            self.error = f'{where}: {text}'

    def _undecodable(self, topic, name, err):
        self.undecodable[topic] = self.undecodable.get(topic, 0) + 1
        if len(self.decode_errors) < MAX_DAMAGE_NOTES:
            self.decode_errors.append(f'{topic} [{name}]: {type(err).__name__}: {err}')
        self._lost(topic, f'a message did not decode ({type(err).__name__}: {err})')

    def messages(self, topics):
        """Yield ``(topic, msgtype, log_time_ns, message)`` for ``topics``, in file order.

        Damage is skipped where the rest can be read (:func:`iter_mcap`): a message that
        does not decode is skipped and counted (``undecodable``); reading stops only where
        nothing after can be found (truncation), setting ``complete = False`` and ``error``;
        everything before has been yielded.
        """
        topics = set(topics)
        if self.storage != 'mcap':
            yield from self._messages_anyreader(topics)
            return
        fast = fast_decoders()
        deserialize = self.store.deserialize_cdr
        for f in self.files:
            schemas, channels, registered = {}, {}, set()
            damage = McapDamage()
            try:
                with open(f, 'rb') as fh:
                    for rec in iter_mcap(fh, damage, self._chunk_offsets.get(f, ())):
                        kind = rec[0]
                        if kind == 'message':
                            _, cid, log_time, data = rec
                            ch = channels.get(cid)
                            if ch is None:  # (a damaged channel id, or a missing record)
                                self.unknown_channel += 1
                                self._lost(f.name, f'message on unknown channel {cid}')
                                continue
                            topic, name = ch
                            if topic not in topics:
                                continue
                            decode = fast.get(name)
                            try:    # (a decoder declines an encoding it does not read: None)
                                msg = decode(data) if decode is not None else None
                                if msg is None:
                                    msg = deserialize(data, name)
                            except Exception as err:  # a damaged message: skipped, counted
                                self._undecodable(topic, name, err)
                                continue
                            yield topic, name, log_time, msg
                        elif kind == 'channel':
                            _, cid, sid, topic = rec
                            name, encoding, text = schemas.get(sid, ('', '', ''))
                            channels[cid] = (topic, name)
                            self.topics_seen.setdefault(topic, name)
                            if topic in topics and name not in registered:
                                try:
                                    _register_schema(self.store, name, encoding, text)
                                except Exception as err:  # its messages will not decode
                                    self._lost(topic, f'schema {name}: {err}')
                                registered.add(name)
                        else:
                            _, sid, name, encoding, text = rec
                            schemas[sid] = (ros2_type_name(name), encoding, text)
            except GeneratorExit:
                raise
            except Exception as err:  # nothing after this can be read (e.g. truncated)
                self._add_damage(damage, f)
                self.complete = False
                self.error = f'{f.name}: {type(err).__name__}: {err}'
                return
            self._add_damage(damage, f)

    def _add_damage(self, damage, f):
        d = self.damage
        d.damaged_chunks += damage.damaged_chunks
        d.resyncs += damage.resyncs
        d.skipped_bytes += damage.skipped_bytes
        for n in damage.notes:
            d.note(f'{f.name}: {n}')
        if damage:
            self._lost(f.name, damage.notes[0] if damage.notes else 'damaged records skipped')

    def _messages_anyreader(self, topics):
        from rosbags.highlevel import AnyReader

        try:
            with AnyReader([self.path], default_typestore=self.store) as reader:
                self.topics = {c.topic: ros2_type_name(c.msgtype) for c in reader.connections}
                self.topics_seen = dict(self.topics)
                self.start_ns, self.end_ns = reader.start_time, reader.end_time
                conns = [c for c in reader.connections if c.topic in topics]
                for conn, stamp, raw in reader.messages(connections=conns):
                    try:
                        msg = reader.deserialize(raw, conn.msgtype)
                    except Exception as err:  # a damaged message: skipped, counted
                        self._undecodable(conn.topic, conn.msgtype, err)
                        continue
                    yield conn.topic, ros2_type_name(conn.msgtype), stamp, msg
        except GeneratorExit:
            raise
        except Exception as err:
            self.complete = False
            self.error = f'{type(err).__name__}: {err}'

    def report(self):
        """Return the damage counters (JSON-ready) of what has been streamed."""
        return {'undecodable_messages': sum(self.undecodable.values()),
                'undecodable_by_topic': dict(self.undecodable),
                'unknown_channel_messages': self.unknown_channel,
                'damaged_chunks': self.damage.damaged_chunks,
                'resyncs': self.damage.resyncs,
                'skipped_bytes': self.damage.skipped_bytes}
