# SPDX-License-Identifier: Apache-2.0
"""
recover: rewrite a truncated MCAP bag (e.g. a killed recorder's) into a complete one.

``recover BROKEN.mcap [-o FIXED.mcap | --in-place] [--quiet]``

A writer that dies before ``finish()`` leaves a file without its summary section, footer and
end magic, which indexed readers (rosbags, ``mcap.reader.make_reader``, ``ros2 bag``) refuse.
Its records up to the cut are intact, though: every record is framed by an opcode and a byte
length, so the last complete record is found by walking the frames alone, and mcap's
sequential :class:`~mcap.stream_reader.StreamReader` reads everything before it. Those
records (header, schemas, channels, the messages of every complete chunk or unchunked
message, attachments and metadata) are written again with mcap's ``Writer``, which adds the
message indexes, the summary section and the end magic. A complete chunk whose data is
corrupted (its CRC or its compression fails) is skipped and named; the chunks after it are
kept.

The output is written to ``<output>.partial`` and renamed when complete, so an interrupted
recover never leaves a half-written file under the output name; the input is never
overwritten unless ``--in-place``. Exit codes: 0 recovered, 1 nothing readable (not an MCAP
file, or not one complete message), 2 bad arguments. Nothing here imports rclpy.
"""

import argparse
from dataclasses import dataclass, field
import io
import os
import struct
import sys
from typing import BinaryIO, Dict, List, Optional, Tuple

MAGIC = b'\x89MCAP0\r\n'
_FRAME = struct.Struct('<BQ')  # opcode, record length [bytes]
_OPCODE_NAMES = {0x01: 'header', 0x02: 'footer', 0x03: 'schema', 0x04: 'channel',
                 0x05: 'message', 0x06: 'chunk', 0x07: 'message index', 0x08: 'chunk index',
                 0x09: 'attachment', 0x0A: 'attachment index', 0x0B: 'statistics',
                 0x0C: 'metadata', 0x0D: 'metadata index', 0x0E: 'summary offset',
                 0x0F: 'data end'}


@dataclass
class Recovery:
    """
    What :func:`recover_bag` read and wrote.

    ``size``: the input's length [bytes]; ``readable_end``: where its last complete record
    ends [bytes], equal to ``size`` for a complete file; ``cut_record``: the kind of the
    incomplete record found there (e.g. ``chunk record``), None when the file ends on a record
    boundary; ``complete``: the input already had its footer and end magic.
    """

    source: str
    output: Optional[str]
    size: int
    readable_end: int
    cut_record: Optional[str]
    complete: bool
    profile: str = ''
    messages: Dict[str, int] = field(default_factory=dict)  # per topic
    error: str = ''

    @property
    def total(self) -> int:
        """Messages kept, all topics together."""
        return sum(self.messages.values())

    def summary(self) -> str:
        """Return a few lines for a terminal: where the file was cut, what was kept per topic."""
        if self.complete:
            where = f'{self.source} is complete ({self.size} bytes, footer and end magic)'
        elif self.cut_record:
            where = (f'{self.source} was cut at byte {self.readable_end} of {self.size} inside '
                     f'a {self.cut_record}: its {self.size - self.readable_end} bytes dropped')
        else:
            where = (f'{self.source} was cut at byte {self.readable_end} of {self.size}, after '
                     'its last complete record (no summary, footer or end magic)')
        lines = [where]
        if self.error:
            lines.append(f'reading stopped there: {self.error}')
        lines.append(f'kept {self.total} messages on {len(self.messages)} topics'
                     + (f' in {self.output}' if self.output else ''))
        lines.extend(f'  {topic}: {count}' for topic, count in sorted(self.messages.items()))
        return '\n'.join(lines)


class _Prefix(io.RawIOBase):
    """The first ``limit`` bytes of a binary file, as a read-only stream."""

    def __init__(self, f: BinaryIO, limit: int) -> None:
        super().__init__()
        self._f = f
        self._left = limit

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        n = min(len(buffer), self._left)
        data = self._f.read(n) if n > 0 else b''
        buffer[:len(data)] = data
        self._left -= len(data)
        return len(data)


def _complete_records_end(f: BinaryIO, size: int) -> Tuple[int, Optional[str]]:
    """
    Walk the record frames after the magic; return (end of the last complete one, cut kind).

    A record is complete when its whole declared length is in the file. The walk stops at the
    footer (a complete file), at the first frame that does not fit, or at the file's end.
    """
    f.seek(len(MAGIC))
    position = len(MAGIC)
    while position < size:
        frame = f.read(_FRAME.size)
        if len(frame) < _FRAME.size:
            return position, 'record frame (opcode and length)'
        opcode, length = _FRAME.unpack(frame)
        end = position + _FRAME.size + length
        if end > size:
            return position, _OPCODE_NAMES.get(opcode, f'opcode 0x{opcode:02x}') + ' record'
        position = end
        f.seek(position)
        if opcode == 0x02:  # footer: the end magic follows
            return position, None
    return position, None


def recover_bag(source: str, output: str) -> Recovery:
    """
    Write every complete record of ``source`` (an MCAP file, possibly truncated) to ``output``.

    Returns what was kept; ``output`` is None in the result (and nothing is written) when
    not one message could be read. Raises OSError when a file cannot be read or written.
    """
    from mcap.exceptions import EndOfFile, McapError
    from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
    from mcap.stream_reader import breakup_chunk, StreamReader
    from mcap.writer import CompressionType, Writer
    import zstandard

    size = os.path.getsize(source)
    result = Recovery(source, None, size, 0, None, False)
    with open(source, 'rb') as f:
        if f.read(len(MAGIC)) != MAGIC:
            result.error = 'no MCAP magic at the start: not an MCAP file'
            return result
        result.readable_end, result.cut_record, result.complete = _layout(f, size)
        f.seek(0)
        limit = size if result.complete else result.readable_end
        records = StreamReader(io.BufferedReader(_Prefix(f, limit)), emit_chunks=True).records
        header: Optional[Header] = None
        schemas: Dict[int, Schema] = {}
        channels: Dict[int, Channel] = {}
        kept: List[object] = []  # messages, attachments and metadata in file order
        bad_chunks = []

        def unchunked(record):
            if not isinstance(record, Chunk):
                return [record]
            try:
                return breakup_chunk(record, validate_crc=True)
            except (McapError, EOFError, struct.error, zstandard.ZstdError, ValueError) as err:
                bad_chunks.append(f'{type(err).__name__}: {err}')  # complete but corrupted
                return []
        try:
            for record in (r for chunk in records for r in unchunked(chunk)):
                if isinstance(record, Header):
                    header = record
                elif isinstance(record, Schema):
                    schemas.setdefault(record.id, record)
                elif isinstance(record, Channel):
                    channels.setdefault(record.id, record)
                elif isinstance(record, Message):
                    if record.channel_id in channels:
                        kept.append(record)
                elif isinstance(record, (Attachment, Metadata)):
                    kept.append(record)
        except EndOfFile:
            pass  # the readable end of a truncated file: the expected way out
        except (McapError, EOFError, struct.error, zstandard.ZstdError, ValueError) as err:
            result.error = f'{type(err).__name__}: {err}'  # a complete but unreadable record
        if bad_chunks:
            result.error = '; '.join(filter(None, [result.error, f'{len(bad_chunks)} corrupted '
                                                   f'chunk(s) skipped ({bad_chunks[0]})']))
    if header is None or not any(isinstance(r, Message) for r in kept):
        result.error = result.error or 'not one complete message before the cut'
        return result
    result.profile = header.profile
    partial = output + '.partial'
    with open(partial, 'wb') as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile=header.profile, library=header.library or 'pegflex recover')
        schema_ids = {0: 0}
        for old_id, schema in schemas.items():
            schema_ids[old_id] = writer.register_schema(schema.name, schema.encoding,
                                                        schema.data)
        channel_ids = {}
        for old_id, channel in channels.items():
            channel_ids[old_id] = writer.register_channel(
                channel.topic, channel.message_encoding,
                schema_ids.get(channel.schema_id, 0), dict(channel.metadata))
        for record in kept:
            if isinstance(record, Message):
                topic = channels[record.channel_id].topic
                result.messages[topic] = result.messages.get(topic, 0) + 1
                writer.add_message(channel_ids[record.channel_id], record.log_time,
                                   bytes(record.data), record.publish_time, record.sequence)
            elif isinstance(record, Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name,
                                      record.media_type, bytes(record.data))
            else:
                writer.add_metadata(record.name, dict(record.metadata))
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(partial, output)
    result.output = output
    return result


def _layout(f: BinaryIO, size: int) -> Tuple[int, Optional[str], bool]:
    """Return (end of the last complete record, cut kind, complete) of an MCAP after its magic."""
    end, cut = _complete_records_end(f, size)
    return end, cut, cut is None and end + len(MAGIC) == size and f.read(len(MAGIC)) == MAGIC


def is_complete(path: str) -> bool:
    """Whether ``path`` is an MCAP file that ends with its footer and end magic."""
    size = os.path.getsize(path)
    with open(path, 'rb') as f:
        return f.read(len(MAGIC)) == MAGIC and _layout(f, size)[2]


def default_output(source: str) -> str:
    """``run.mcap`` -> ``run.recovered.mcap`` (next to it)."""
    root, ext = os.path.splitext(source)
    return f'{root}.recovered{ext or ".mcap"}'


def free_output(source: str) -> str:
    """Return :func:`default_output`, or ``run.recovered-2.mcap`` etc. when it exists."""
    candidate = default_output(source)
    root, ext = os.path.splitext(candidate)
    index = 2
    while os.path.exists(candidate):
        candidate = f'{root}-{index}{ext}'
        index += 1
    return candidate


def main(argv: Optional[List[str]] = None) -> int:
    """Run ``recover``; return the exit code (0 recovered, 1 nothing readable, 2 bad usage)."""
    parser = argparse.ArgumentParser(prog='recover', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', help='MCAP file to recover (read only unless --in-place)')
    target = parser.add_mutually_exclusive_group()
    target.add_argument('-o', '--output', help='file to write; default BAG.recovered.mcap '
                        '(BAG.recovered-2.mcap, ... when it exists)')
    target.add_argument('--in-place', action='store_true',
                        help='replace BAG by the recovered file')
    parser.add_argument('--quiet', action='store_true', help='print nothing but errors')
    options = parser.parse_args(argv)  # exits 2 on bad arguments
    source = options.bag
    if not os.path.isfile(source):
        parser.error(f'{source} is not a file')
    if is_complete(source) and not options.output:
        # nothing to recover: no copy (an -o asks for one, e.g. to re-index)
        print(f'recover: {source} is complete (footer and end magic): nothing to do')
        return 0
    # the default name is never overwritten: run.recovered-2.mcap etc. when it exists
    output = source if options.in_place else options.output or free_output(source)
    if not options.in_place and os.path.abspath(output) == os.path.abspath(source):
        parser.error('the output is the input; pass --in-place to replace it')
    try:
        result = recover_bag(source, output)
    except OSError as err:
        print(f'recover: {err}', file=sys.stderr)
        return 1
    if result.output is None:
        print(f'recover: nothing readable in {source}: {result.error}', file=sys.stderr)
        return 1
    if not options.quiet:
        print(result.summary())
    return 0


if __name__ == '__main__':
    sys.exit(main())
